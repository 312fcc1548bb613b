import re

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from jointvision.camera.board import BoardSpec, load_board_spec, save_board_spec
from jointvision.camera.calibration import BoardDetector, ViewSelector, calibrate_views, collect_views
from jointvision.camera.checks import check_camera
from jointvision.camera.io import load_camera
from jointvision.camera.model import CameraModel
from jointvision.cli import app
from jointvision.errors import CalibrationError, ConfigError
from jointvision.sim.board import calibration_views

runner = CliRunner()
TUTORIAL_BOARD = BoardSpec(squares_x=5, squares_y=7, square_mm=40.0, marker_mm=20.0, dictionary="DICT_6X6_250")


def _tutorial_images(data_dir):
    return [(cv2.imread(str(data_dir / f"img_0{k}.jpg"), cv2.IMREAD_GRAYSCALE), f"img_0{k}") for k in range(4)]


class TestRealCalibration:
    def test_reproduces_reference(self, data_dir):
        views, size = collect_views(_tutorial_images(data_dir), TUTORIAL_BOARD)
        assert size == (640, 480) and len(views) == 4
        res = calibrate_views(views, size)
        ref = load_camera(data_dir / "tutorial_camera_charuco.yml")
        assert res.camera.fx == pytest.approx(ref.fx, rel=0.02)
        assert res.camera.fy == pytest.approx(ref.fy, rel=0.02)
        assert res.rms_px <= 0.25
        # four views of one tilt cannot pin the focal length: the verdict says so
        assert res.verdict != "good"
        assert any("corners of the image" in a for a in res.advice)

    def test_swapped_squares(self, data_dir):
        spec = BoardSpec(squares_x=7, squares_y=5, square_mm=40.0, marker_mm=20.0)
        with pytest.raises(CalibrationError, match="does not match the printed board"):
            collect_views(_tutorial_images(data_dir), spec)

    def test_wrong_dictionary(self, data_dir):
        spec = BoardSpec(squares_x=5, squares_y=7, square_mm=40.0, marker_mm=20.0, dictionary="DICT_4X4_50")
        with pytest.raises(CalibrationError, match="DICT_6X6_250 are visible"):
            collect_views(_tutorial_images(data_dir), spec)

    def test_no_board(self):
        blank = [(np.full((120, 160), 100, np.uint8), "a"), (None, "b")]
        with pytest.raises(CalibrationError, match="no ChArUco"):
            collect_views(blank, TUTORIAL_BOARD)
        with pytest.raises(CalibrationError, match="could be read"):
            collect_views([(None, "b")], TUTORIAL_BOARD)

    def test_too_few_views(self, data_dir):
        views, size = collect_views(_tutorial_images(data_dir)[:2], TUTORIAL_BOARD)
        with pytest.raises(CalibrationError, match="at least 4"):
            calibrate_views(views, size)


TRUE_CAM = CameraModel(np.array([[600.0, 0.0, 330.0], [0.0, 602.0, 236.0], [0.0, 0.0, 1.0]]),
                     np.array([-0.12, 0.05, 0.0005, -0.0003, 0.0]), 640, 480)
SIM_BOARD = BoardSpec(squares_x=12, squares_y=9, square_mm=15.0, marker_mm=11.0)
CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


@pytest.fixture(scope="module")
def sim_views():
    """24 views of a 12x9 board spread over the frame (as the calibration advice asks), 180-320 mm away."""
    return calibration_views(TRUE_CAM, SIM_BOARD, 24, np.random.default_rng(0), distance_mm=(180.0, 320.0),
                             spread=0.9)


class TestSimulatedCalibration:
    @pytest.mark.slow
    def test_recovers_camera(self, sim_views):
        views, size = collect_views([(img, str(i)) for i, (img, _) in enumerate(sim_views)], SIM_BOARD)
        res = calibrate_views(views, size)
        K, K0 = res.camera.K, TRUE_CAM.K
        # measured: fx, fy within 5e-5, cx 1.1e-4, cy 5.3e-4 of the truth
        for idx, rel in (((0, 0), 1e-4), ((1, 1), 1e-4), ((0, 2), 1e-3), ((1, 2), 1e-3)):
            assert K[idx] == pytest.approx(K0[idx], rel=rel)
        # the recovered model puts every ray where the true one does, over the whole frame: compare the two
        # ray bundles of a pixel grid after the best common rotation (calibration cannot tell a small turn of
        # the camera from one of all board poses, and relative angles do not depend on it)
        u, v = np.meshgrid(np.linspace(0, 639, 17), np.linspace(0, 479, 13))
        px = np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2)

        def rays(K_, d_):
            r = cv2.undistortPoints(px, K_, d_, criteria=CRIT).reshape(-1, 2)
            r = np.hstack([r, np.ones((len(r), 1))])
            return r / np.linalg.norm(r, axis=1)[:, None]

        a, b = rays(K0, TRUE_CAM.dist), rays(K, res.camera.dist)
        U, _, Vt = np.linalg.svd(b.T @ a)
        R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
        back = cv2.projectPoints(a @ R.T, np.zeros(3), np.zeros(3), K, res.camera.dist)[0].reshape(-1, 2)
        assert np.linalg.norm(back - px.reshape(-1, 2), axis=1).max() < 0.04  # measured: 0.020 px
        assert res.rms_px < 0.09  # measured: 0.045 px

    def test_detected_corners_match_truth(self, sim_views):
        det = BoardDetector(SIM_BOARD)
        img, truth = sim_views[0]
        view = det.detect(img)
        obj = np.asarray(SIM_BOARD.charuco_board().getChessboardCorners()).reshape(-1, 3)
        idx = [int(np.argmin(np.linalg.norm(obj - o, axis=1))) for o in view.object_points]
        assert np.linalg.norm(view.image_points - truth[idx], axis=1).max() < 0.2  # measured: 0.093 px

    def test_selector_drops_repeats(self, sim_views):
        det = BoardDetector(SIM_BOARD)
        v = det.detect(sim_views[0][0])
        sel = ViewSelector((640, 480))
        assert sel.offer(v)
        assert not sel.offer(det.detect(sim_views[0][0]))  # the same view again
        assert sel.offer(det.detect(sim_views[5][0]))
        # too blurred to find the board at all (sigma 2.5 px) ...
        assert det.detect(cv2.GaussianBlur(sim_views[9][0], (0, 0), 2.5)) is None
        # ... found but blurred (sigma 1.5 px, 66 corners): refused for its blur, as the same view sharp is kept
        blurred = det.detect(cv2.GaussianBlur(sim_views[9][0], (0, 0), 1.5))
        assert blurred is not None and len(blurred.image_points) > 40
        assert not sel.offer(blurred)
        assert sel.offer(det.detect(sim_views[9][0]))

    def test_chessboard(self):
        spec = BoardSpec(kind="chessboard", squares_x=9, squares_y=6, square_mm=20.0)
        views = calibration_views(TRUE_CAM, spec, 8, np.random.default_rng(1))
        found, size = collect_views([(img, str(i)) for i, (img, _) in enumerate(views)], spec)
        assert len(found) >= 6
        res = calibrate_views(found, size)
        assert res.camera.fx == pytest.approx(600.0, rel=0.005)  # measured: 0.24 %


class TestCheckCamera:
    def test_reference_work_distortion_is_flagged(self):
        K = np.array([[748.0, 0.0, 317.0], [0.0, 749.0, 249.0], [0.0, 0.0, 1.0]])
        warnings = check_camera(CameraModel(K, np.array([1.90, -2.39, 2.05, -1.47, -1.15]), 640, 480))
        assert any("tangential" in w for w in warnings)
        assert any("folds" in w for w in warnings)

    def test_plausible_camera_passes(self):
        K = np.array([[748.0, 0.0, 317.0], [0.0, 749.0, 249.0], [0.0, 0.0, 1.0]])
        assert check_camera(CameraModel(K, np.array([-0.05, 0.02, 0.0, 0.0, 0.0]), 640, 480)) == []

    def test_implausible_intrinsics(self):
        K = np.array([[50.0, 0.0, 600.0], [0.0, 80.0, 20.0], [0.0, 0.0, 1.0]])
        w = check_camera(CameraModel(K, np.zeros(5), 640, 480))
        assert any("field of view" in x for x in w) and any("principal point" in x for x in w)
        assert any("fx/fy" in x for x in w)


class TestBoardSpec:
    def test_round_trip(self, tmp_path):
        spec = BoardSpec(squares_x=5, squares_y=7, square_mm=40.0, marker_mm=20.0, legacy=True)
        save_board_spec(spec, tmp_path / "b.toml")
        assert load_board_spec(tmp_path / "b.toml") == spec

    @pytest.mark.parametrize("kwargs", [dict(marker_mm=20.0, square_mm=10.0), dict(squares_x=1),
                                        dict(kind="circles"), dict(square_mm=-1.0)])
    def test_invalid(self, kwargs):
        with pytest.raises(ConfigError):
            BoardSpec(**kwargs)

    def test_too_many_squares_for_dictionary(self):
        with pytest.raises(ConfigError, match="markers"):
            BoardSpec(squares_x=20, squares_y=20, dictionary="DICT_4X4_50").charuco_board()


class TestCalibrateCommand:
    def test_images_to_camera_files(self, data_dir, tmp_path):
        save_board_spec(TUTORIAL_BOARD, tmp_path / "board.toml")
        r = runner.invoke(app, ["calibrate", str(data_dir / "img_0*.jpg"), "--board", str(tmp_path / "board.toml"),
                                "--out", str(tmp_path / "out" / "cam.yaml"), "--ros"])
        assert r.exit_code == 0, r.output
        cam = load_camera(tmp_path / "out" / "cam.yaml")
        ros = load_camera(tmp_path / "out" / "cam_ros.yaml")
        assert np.allclose(cam.K, ros.K) and cam.width == 640
        report = (tmp_path / "out" / "cam_report.txt").read_text()
        assert "RMS reprojection error" in report and "verdict" in report
        assert "held-out RMS" in report and "too few views (4)" in report  # 5 terms kept: nothing to hold out
        assert cam.dist.size == 5 and "too few views (4)" in r.output
        assert (tmp_path / "out" / "cam_coverage.png").stat().st_size > 5000

    def test_bad_board_nothing_written(self, data_dir, tmp_path):
        save_board_spec(BoardSpec(squares_x=7, squares_y=5, square_mm=40.0, marker_mm=20.0), tmp_path / "b.toml")
        r = runner.invoke(app, ["calibrate", str(data_dir / "img_0*.jpg"), "--board", str(tmp_path / "b.toml"),
                                "--out", str(tmp_path / "cam.yaml")])
        assert r.exit_code == 2 and "does not match" in r.output
        assert not (tmp_path / "cam.yaml").exists()

    @pytest.mark.slow
    def test_video_selects_views(self, sim_views, tmp_path):
        path = tmp_path / "board.avi"
        w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (640, 480), isColor=False)
        if not w.isOpened():
            pytest.skip("this OpenCV build cannot write MJPG video")
        for img, _ in sim_views:
            for _ in range(3):  # every view held for three frames
                w.write(img)
        w.release()
        save_board_spec(SIM_BOARD, tmp_path / "b.toml")
        r = runner.invoke(app, ["calibrate", str(path), "--board", str(tmp_path / "b.toml"), "--out",
                                str(tmp_path / "cam.yaml")])
        assert r.exit_code == 0, r.output
        used = int(re.search(r"views used: (\d+)", r.output).group(1))
        assert 20 <= used <= 24  # one per held view, not three

    def test_camera_check_command(self, tmp_path, data_dir):
        assert runner.invoke(app, ["camera-check", str(data_dir / "tutorial_camera_charuco.yml")]).exit_code == 0
        bad = tmp_path / "bad.yaml"
        from jointvision.camera.io import write_opencv_yaml

        K = np.array([[748.0, 0.0, 317.0], [0.0, 749.0, 249.0], [0.0, 0.0, 1.0]])
        write_opencv_yaml(CameraModel(K, np.array([1.90, -2.39, 2.05, -1.47, -1.15]), 640, 480), bad)
        r = runner.invoke(app, ["camera-check", str(bad)])
        assert r.exit_code == 1 and "tangential" in r.output
        assert runner.invoke(app, ["camera-check", str(tmp_path / "none.yaml")]).exit_code == 2


class TestCalibrateBadInput:
    def test_folder_without_board(self, tmp_path):
        for i in range(3):
            cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((120, 160), 90 + i, np.uint8))
        save_board_spec(TUTORIAL_BOARD, tmp_path / "b.toml")
        r = runner.invoke(app, ["calibrate", str(tmp_path), "--board", str(tmp_path / "b.toml"), "--out",
                                str(tmp_path / "cam.yaml")])
        assert r.exit_code == 2 and "found in any of the 3 image(s)" in r.output
        assert not (tmp_path / "cam.yaml").exists()

    def test_unreadable_images(self, tmp_path):
        (tmp_path / "imgs").mkdir()
        for i in range(2):
            (tmp_path / "imgs" / f"{i}.jpg").write_bytes(b"not a jpeg")
        save_board_spec(TUTORIAL_BOARD, tmp_path / "b.toml")
        r = runner.invoke(app, ["calibrate", str(tmp_path / "imgs"), "--board", str(tmp_path / "b.toml")])
        assert r.exit_code == 2 and "could be read" in r.output

    def test_too_few_views_cli(self, data_dir, tmp_path):
        save_board_spec(TUTORIAL_BOARD, tmp_path / "b.toml")
        r = runner.invoke(app, ["calibrate", str(data_dir / "img_0[01].jpg"), "--board", str(tmp_path / "b.toml"),
                                "--out", str(tmp_path / "cam.yaml")])
        assert r.exit_code == 2 and "at least 4" in r.output
        assert not (tmp_path / "cam.yaml").exists()

    @pytest.mark.parametrize("args,message", [(["--chessboard", "9x6"], "--square-mm"),
                                              (["--chessboard", "nine"], "COLSxROWS"), ([], "give the board")])
    def test_board_options(self, tmp_path, args, message):
        r = runner.invoke(app, ["calibrate", str(tmp_path), *args])
        assert r.exit_code == 2 and message in r.output

    def test_track_warns_about_a_folding_camera(self, tmp_path):
        from jointvision.camera.io import write_opencv_yaml

        K = np.array([[748.0, 0.0, 317.0], [0.0, 749.0, 249.0], [0.0, 0.0, 1.0]])
        write_opencv_yaml(CameraModel(K, np.array([1.90, -2.39, 2.05, -1.47, -1.15]), 640, 480), tmp_path / "c.yaml")
        cv2.imwrite(str(tmp_path / "a.png"), np.full((480, 640), 128, np.uint8))
        r = runner.invoke(app, ["track", str(tmp_path / "a.png"), "--camera", str(tmp_path / "c.yaml")])
        assert r.exit_code == 2 and "no marker" in r.output  # a blank image: the warning comes first all the same
        assert "warning" in r.output and "folds" in r.output
