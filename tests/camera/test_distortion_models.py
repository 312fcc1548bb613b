"""Distortion models beyond 5 terms: the choice on held-out views, the camera files, the point mappings, and
tracking through such a camera."""

import cv2
import numpy as np
import pytest

from jointvision.camera.board import BoardSpec
from jointvision.camera.calibration import View, calibrate_views, collect_views, select_distortion
from jointvision.camera.io import load_camera, write_opencv_yaml, write_ros_yaml
from jointvision.camera.model import CameraModel
from jointvision.errors import CalibrationError, ConfigError
from jointvision.sim.board import board_corners_mm
from jointvision.sim.instrument import look_at

K = np.array([[600.0, 0.0, 330.0], [0.0, 602.0, 236.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
BOARD = BoardSpec(squares_x=12, squares_y=9, square_mm=15.0, marker_mm=11.0)
LENS5 = [-0.12, 0.05, 0.0005, -0.0003, 0.0]
# the 5-term lens plus thin prism terms of order r^4 (s2, s4), which no 5-term model can absorb: up to ~2 px
# at the frame's corners
LENS12 = np.array(LENS5 + [0.0, 0.0, 0.0, 0.0, 0.02, 0.0, -0.015])
NOISE_PX = 0.08  # per coordinate: a 2-D RMS of 0.08 * sqrt(2) = 0.113 px is the floor no model goes below
FLOOR_PX = NOISE_PX * np.sqrt(2.0)


def synthetic_views(dist: np.ndarray, n: int, seed: int) -> list[View]:
    """``n`` views of the board's corners projected by cv2.projectPoints through (K, dist), spread over the
    frame and tilted 10-45 deg, with Gaussian noise; no image and no detector in between."""
    rng = np.random.default_rng(seed)
    obj = board_corners_mm(BOARD)
    centre = np.array([BOARD.squares_x * BOARD.square_mm / 2, BOARD.squares_y * BOARD.square_mm / 2, 0.0])
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    size = np.array(SIZE, dtype=float)
    views = []
    for i in range(n):
        T = look_at(rng.uniform(180, 320), rng.uniform(10, 45), rng.uniform(0, 360), rng.uniform(-30, 30),
                    flip[:3, :3] @ centre) @ flip
        target = np.array([(i % 4 + 0.5) / 4 - 0.5, ((i // 4) % 3 + 0.5) / 3 - 0.5]) * size * 0.9
        depth = (T[:3, :3] @ centre + T[:3, 3])[2]
        T[:3, 3] += np.array([target[0] / K[0, 0], target[1] / K[1, 1], 0.0]) * depth
        rvec = cv2.Rodrigues(T[:3, :3])[0]
        img = cv2.projectPoints(obj, rvec, T[:3, 3], K, dist)[0].reshape(-1, 2)
        pin = cv2.projectPoints(obj, rvec, T[:3, 3], K, None)[0].reshape(-1, 2)
        img = img + rng.normal(0.0, NOISE_PX, img.shape)
        inside = np.all((img >= 0) & (img <= size - 1), 1) & np.all((pin > -0.05 * size) & (pin < 1.05 * size), 1)
        views.append(View(img[inside], obj[inside], str(i)))
    return views


@pytest.fixture(scope="module")
def prism_result():
    return calibrate_views(synthetic_views(LENS12, 16, 0), SIZE)


class TestModelChoice:
    def test_thin_prism_lens_gets_a_richer_model(self, prism_result):
        sel = prism_result.selection
        scores = {s.terms: s for s in sel.scores}
        assert sel.chosen in (12, 14) and not sel.forced
        assert prism_result.camera.dist.size == sel.chosen
        # measured: held-out RMS 0.169 px (5 terms), 0.111 px (12 terms) against the noise floor 0.113 px
        assert scores[5].held_out_rms_px > 1.25 * FLOOR_PX
        assert scores[sel.chosen].held_out_rms_px < 1.1 * FLOOR_PX
        assert scores[sel.chosen].held_out_rms_px < 0.8 * scores[5].held_out_rms_px
        assert scores[sel.chosen].p_value < 0.01  # measured: 1.5e-5 (16 of 16 views better)
        assert prism_result.rms_px < 1.1 * FLOOR_PX  # measured: 0.110 px
        # the recovered r^4 thin prism terms are the lens's (measured: s2 0.0194, s4 -0.0147)
        s = prism_result.camera.dist[8:12]
        assert s[1] == pytest.approx(0.02, abs=0.0012) and s[3] == pytest.approx(-0.015, abs=0.0012)
        report = prism_result.report(BoardSpec())
        assert "held-out RMS" in report and "12 (+ thin prism)" in report
        assert "distortion (12 terms)" in report or "distortion (14 terms)" in report

    @pytest.mark.slow

    @pytest.mark.slow
    @pytest.mark.parametrize("seed", [0, 1])
    def test_five_term_lens_keeps_five_terms(self, seed):
        sel = select_distortion(synthetic_views(np.array(LENS5), 16, seed), SIZE)
        assert sel.chosen == 5
        scores = {s.terms: s for s in sel.scores}
        # measured: 0.111 px for every model (0.123 px for 14 terms with seed 1): more terms fit the noise a
        # little better (fit RMS 0.109-0.110 px) and predict held-out views no better
        assert scores[5].held_out_rms_px < 1.05 * FLOOR_PX
        for t in (8, 12, 14):
            assert scores[t].held_out_rms_px > 0.97 * scores[5].held_out_rms_px
            assert scores[t].fit_rms_px <= scores[5].fit_rms_px + 1e-9
        assert "5 terms kept" in sel.note

    def test_four_real_photos_keep_five_terms(self, data_dir):
        spec = BoardSpec(squares_x=5, squares_y=7, square_mm=40.0, marker_mm=20.0, dictionary="DICT_6X6_250")
        images = [(cv2.imread(str(data_dir / f"img_0{k}.jpg"), cv2.IMREAD_GRAYSCALE), f"img_0{k}") for k in range(4)]
        views, size = collect_views(images, spec)
        res = calibrate_views(views, size)
        assert res.camera.dist.size == 5 and res.selection.chosen == 5
        assert "too few views (4)" in res.selection.note
        assert all(np.isnan(s.held_out_rms_px) for s in res.selection.scores)
        assert "too few views (4)" in res.report(spec)
        # four views of one tilt give the rational model's 3 more terms nothing to hold on to
        with pytest.raises(CalibrationError, match="8-term distortion model gives no valid camera"):
            calibrate_views(views, size, distortion="8")

    def test_forced_model(self):
        res = calibrate_views(synthetic_views(np.array(LENS5), 6, 2), SIZE, distortion=8)
        assert res.camera.dist.size == 8 and res.selection.forced and res.selection.chosen == 8
        report = res.report(BoardSpec())
        assert "yes (forced)" in report and "8 terms asked for; on held-out views" in report
        assert res.rms_px < 1.1 * FLOOR_PX  # measured: 0.112 px

    def test_bad_distortion_option(self):
        with pytest.raises(ConfigError, match="auto, 5, 8, 12, 14"):
            calibrate_views([], SIZE, distortion="9")


def rational_prism_reference(xn: np.ndarray, d: np.ndarray) -> np.ndarray:
    """OpenCV's rational + thin prism distortion of normalised points (n, 2), written out (no tilt)."""
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = np.concatenate([d, np.zeros(12 - d.size)])[:12]
    x, y = xn[:, 0], xn[:, 1]
    r2 = x * x + y * y
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r2**2
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r2**2
    return np.stack([xd, yd], 1)


DISTS = {
    8: np.array([0.8, 0.3, 0.0005, -0.0003, 0.01, 0.95, 0.45, 0.05]),
    12: LENS12,
    14: np.concatenate([LENS12, [0.02, -0.01]]),
}


class TestPointMappings:
    @pytest.mark.parametrize("terms", [8, 12, 14])
    def test_distort_and_undistort_are_inverses(self, terms):
        cam = CameraModel(K, DISTS[terms], *SIZE)
        u, v = np.meshgrid(np.linspace(0, 639, 33), np.linspace(0, 479, 25))
        px = np.stack([u.ravel(), v.ravel()], 1)
        ideal = cam.undistort_points(px)
        assert np.abs(cam.distort_points(ideal) - px).max() < 1e-6  # measured: 1e-9 px
        # against OpenCV's own undistortion (converged far further than the model's)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-15)
        ref = cv2.undistortPoints(px.reshape(-1, 1, 2), K, DISTS[terms], P=K, criteria=crit).reshape(-1, 2)
        assert np.abs(ideal - ref).max() < 1e-6
        # and the forward mapping against the written-out formula (8, 12) or cv2.projectPoints (14, the tilt)
        xn = (ideal - K[:2, 2]) / np.diag(K)[:2]
        if terms < 14:
            ref_px = rational_prism_reference(xn, DISTS[terms]) * np.diag(K)[:2] + K[:2, 2]
        else:
            ref_px = cv2.projectPoints(np.hstack([xn, np.ones((len(xn), 1))]), np.zeros(3), np.zeros(3), K,
                                       DISTS[terms])[0].reshape(-1, 2)
        assert np.abs(cam.distort_points(ideal) - ref_px).max() < 1e-6


class TestCameraFiles:
    @pytest.mark.parametrize("terms", [8, 12, 14])
    @pytest.mark.parametrize("suffix", [".yaml", ".xml", ".json"])
    def test_opencv_round_trip(self, tmp_path, terms, suffix):
        cam = CameraModel(K, DISTS[terms], *SIZE)
        write_opencv_yaml(cam, tmp_path / f"cam{suffix}")
        back = load_camera(tmp_path / f"cam{suffix}")
        assert back.dist.size == terms
        assert np.allclose(back.dist, cam.dist, rtol=1e-12, atol=0) and np.allclose(back.K, cam.K)

    @pytest.mark.parametrize("terms", [8, 12, 14])
    def test_camera_check(self, tmp_path, terms):
        from typer.testing import CliRunner

        from jointvision.cli import app

        write_opencv_yaml(CameraModel(K, DISTS[terms], *SIZE), tmp_path / "cam.yaml")
        r = CliRunner().invoke(app, ["camera-check", str(tmp_path / "cam.yaml")])
        assert r.exit_code == 0 and r.output.strip().endswith("ok"), r.output
        # a rational lens whose denominator reaches zero inside the frame folds it
        folding = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -3.0, 0.0, 0.0] + [0.0] * (terms - 8))
        write_opencv_yaml(CameraModel(K, folding, *SIZE), tmp_path / "bad.yaml")
        r = CliRunner().invoke(app, ["camera-check", str(tmp_path / "bad.yaml")])
        assert r.exit_code == 1 and "folds" in r.output

    def test_ros_rational_round_trip(self, tmp_path):
        write_ros_yaml(CameraModel(K, DISTS[8], *SIZE), tmp_path / "ros.yaml")
        assert "rational_polynomial" in (tmp_path / "ros.yaml").read_text()
        assert np.allclose(load_camera(tmp_path / "ros.yaml").dist, DISTS[8])

    @pytest.mark.parametrize("terms", [12, 14])
    def test_ros_refuses_thin_prism_and_tilt(self, tmp_path, terms):
        with pytest.raises(ConfigError, match=f"{terms} distortion coefficients.*no ROS distortion model"):
            write_ros_yaml(CameraModel(K, DISTS[terms], *SIZE), tmp_path / "ros.yaml")
        assert not (tmp_path / "ros.yaml").exists()


def test_tracker_with_a_fourteen_term_camera():
    """Frames rendered through a 14-term lens are tracked with that camera to the rendered angle."""
    from jointvision.joint import JointModel
    from jointvision.pipeline.track import Tracker
    from jointvision.sim.render import Imaging, render
    from jointvision.sim.scenes import GEOMETRIES, sim_camera

    base = sim_camera()
    cam = CameraModel(base.K, DISTS[14], base.width, base.height)
    pose = look_at(120.0, 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
    rng = np.random.default_rng(0)
    for angle in (0.0, 15.0, 30.0):
        img = render(cam, GEOMETRIES["y"], pose, angle, Imaging(), rng).image
        est = Tracker(JointModel(), cam).process(img, 0.0)
        assert est.angle_deg == pytest.approx(angle, abs=0.1)  # measured: 0.006, 0.044, 0.030 deg off


class TestCalibrateCommand:
    @pytest.mark.slow
    def test_rendered_thin_prism_lens(self, tmp_path):
        """Rendered board images through the 12-term lens: 'calibrate' (auto) writes a 12-term camera, and with
        --ros says why there is no ROS file."""
        from typer.testing import CliRunner

        from jointvision.camera.board import save_board_spec
        from jointvision.cli import app
        from jointvision.sim.board import calibration_views

        views = calibration_views(CameraModel(K, LENS12, *SIZE), BOARD, 10, np.random.default_rng(0),
                                  distance_mm=(180.0, 320.0), spread=0.9)
        (tmp_path / "imgs").mkdir()
        for i, (img, _) in enumerate(views):
            cv2.imwrite(str(tmp_path / "imgs" / f"{i:02d}.png"), img)
        save_board_spec(BOARD, tmp_path / "b.toml")
        r = CliRunner().invoke(app, ["calibrate", str(tmp_path / "imgs"), "--board", str(tmp_path / "b.toml"),
                                     "--out", str(tmp_path / "cam.json"), "--ros"])
        assert r.exit_code == 0, r.output
        cam = load_camera(tmp_path / "cam.json")
        assert cam.dist.size == 12
        # measured: s2 0.0199, s4 -0.0155 (the lens: 0.02, -0.015); held-out RMS 0.137 px (5 terms), 0.046 px
        assert cam.dist[9] == pytest.approx(0.02, abs=0.001) and cam.dist[11] == pytest.approx(-0.015, abs=0.001)
        report = (tmp_path / "cam_report.txt").read_text()
        assert "held-out RMS" in report and "ROS camera_info not written" in report
        assert "ROS camera_info not written" in r.output
        assert not (tmp_path / "cam_ros.yaml").exists()

    @pytest.mark.parametrize("args,message", [(["--distortion", "14", "--ros"], "no distortion model for 14 terms"),
                                              (["--distortion", "7"], "auto, 5, 8, 12, 14")])
    def test_refused_before_reading(self, data_dir, tmp_path, args, message):
        from typer.testing import CliRunner

        from jointvision.camera.board import save_board_spec
        from jointvision.cli import app

        save_board_spec(BoardSpec(squares_x=5, squares_y=7, square_mm=40.0, marker_mm=20.0), tmp_path / "b.toml")
        r = CliRunner().invoke(app, ["calibrate", str(data_dir / "img_0*.jpg"), "--board", str(tmp_path / "b.toml"),
                                     "--out", str(tmp_path / "cam.yaml"), *args])
        assert r.exit_code == 2 and message in r.output
        assert not (tmp_path / "cam.yaml").exists()
