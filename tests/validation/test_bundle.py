"""The bundle adjustment of a ChArUco board: synthetic views of a bent board with known truth, and real photos."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from jointvision.camera.model import CameraModel
from jointvision.errors import ConfigError
from jointvision.geometry import rotation_angle_deg
from jointvision.validation.bundle import (
    CHESS_CORNER,
    MARKER_CORNER,
    BoardView,
    bundle_adjust,
    charuco_points,
    detect_charuco_view,
    marker_frame,
)

REALSENSE = Path(__file__).resolve().parents[1] / "data" / "realsense_charuco"
TRUE_K = np.array([[900.0, 0.0, 645.0], [0.0, 902.0, 365.0], [0.0, 0.0, 1.0]])
TRUE_DIST = np.array([0.02, 0.6, 0.0004, -0.0003, -2.0])


def _board():
    return cv2.aruco.CharucoBoard((7, 5), 30.0, 21.0, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))


def _bent(nominal: np.ndarray) -> np.ndarray:
    """The board bent out of its plane by up to about 1.5 mm (a sag and a twist), as paper on a backing."""
    x, y = nominal[:, 0] - 105.0, nominal[:, 1] - 75.0
    out = nominal.copy()
    out[:, 2] += 1.2 * (x / 105.0) ** 2 - 0.6 + 0.4 * (x / 105.0) * (y / 75.0)
    return out


def _views(points_mm: np.ndarray, n: int, noise_px: float, seed: int = 3):
    """n views from various directions through the true camera, the projections with Gaussian noise."""
    rng = np.random.default_rng(seed)
    centre = np.array([105.0, 75.0, 0.0])
    views, poses = [], []
    for k in range(n):
        tilt, az = np.radians(15.0 + 30.0 * (k % 3) / 2), 2 * np.pi * k / n
        d = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])  # towards the camera
        cam_c = centre + (300.0 + 20.0 * (k % 4)) * d
        z = (centre - cam_c) / np.linalg.norm(centre - cam_c)
        x = np.cross(z, [0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        rvec = cv2.Rodrigues(R)[0]
        t = -R @ cam_c
        px = cv2.projectPoints(points_mm, rvec, t, TRUE_K, TRUE_DIST)[0].reshape(-1, 2)
        px = px + rng.normal(0.0, noise_px, px.shape)
        keep = rng.random(len(px)) > 0.1  # a few corners missed in each view
        views.append(BoardView(np.flatnonzero(keep), px[keep], f"v{k}"))
        poses.append((R, t))
    return views, poses


@pytest.fixture(scope="module")
def synthetic():
    pts = charuco_points(_board())
    true = _bent(pts.nominal_mm)
    views, poses = _views(true, 12, 0.05)
    start = CameraModel(np.array([[880.0, 0.0, 640.0], [0.0, 880.0, 360.0], [0.0, 0.0, 1.0]]), np.zeros(5), 1280, 720)
    return pts, true, views, poses, bundle_adjust(views, pts, start)


def _similarity_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The residuals (n,) of points a (n, 3) after the similarity that best maps them onto b (Umeyama)."""
    ma, mb = a.mean(0), b.mean(0)
    A, B = a - ma, b - mb
    U, S, Vt = np.linalg.svd(B.T @ A)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / np.sum(A**2)
    return np.linalg.norm(s * A @ R.T - B, axis=1)


class TestSynthetic:
    def test_points_recovered(self, synthetic):
        pts, true, _, _, res = synthetic
        assert res.success
        # the shape up to the gauge's similarity: measured 0.022 mm RMS, 0.045 max (noise 0.05 px; the depth
        # of a point is the least determined), against a bend of 1.5 mm
        err = _similarity_residual(res.points_mm, true)
        assert np.sqrt(np.mean(err**2)) < 0.045 and err.max() < 0.09
        # the flat board is far from it
        assert np.sqrt(np.mean(_similarity_residual(pts.nominal_mm, true) ** 2)) > 0.3

    def test_gauge_keeps_nominal_frame(self, synthetic):
        pts, true, _, _, res = synthetic
        # the weak prior picks the similarity closest to the nominal board: no net shift, turn or scale
        d = res.points_mm - pts.nominal_mm
        assert np.abs(d.mean(0)).max() < 0.02
        scale = np.sum((res.points_mm - res.points_mm.mean(0)) * (pts.nominal_mm - pts.nominal_mm.mean(0))) / \
            np.sum((pts.nominal_mm - pts.nominal_mm.mean(0)) ** 2)
        assert abs(scale - 1.0) < 1e-3

    def test_camera_recovered(self, synthetic):
        *_, res = synthetic
        fx, fy, cx, cy = res.camera_params[:4]
        # from a start 20 px off: measured within 0.31 px of the focal lengths, 0.55 of the principal point
        assert abs(fx - 900.0) < 0.7 and abs(fy - 902.0) < 0.7
        assert abs(cx - 645.0) < 1.1 and abs(cy - 365.0) < 1.1
        # the lens where the corners were seen (the middle of the frame, +-0.35 x +-0.25 in normalised
        # coordinates): measured within 0.69 px of the true one there
        grid = np.stack(np.meshgrid(np.linspace(-0.35, 0.35, 9), np.linspace(-0.25, 0.25, 7)), -1).reshape(-1, 2)
        rays = np.c_[grid, np.ones(len(grid))]
        a = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), TRUE_K, TRUE_DIST)[0].reshape(-1, 2)
        b = res.camera.project(rays)
        assert np.abs(a - b).max() < 1.4
        start = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), np.array([[880.0, 0, 640], [0, 880, 360], [0, 0, 1]]),
                                  np.zeros(5))[0].reshape(-1, 2)
        assert np.abs(a - start).max() > 10.0  # where it started: 15.6 px off

    def test_residuals_are_the_noise(self, synthetic):
        *_, res = synthetic
        # 0.05 px per coordinate: 0.07 px in length, less the degrees of freedom fitted
        assert 0.05 < res.rms_px < 0.075
        assert res.residual_px.shape == (res.obs_point.size, 2)
        assert set(np.unique(res.obs_kind)) == {MARKER_CORNER, CHESS_CORNER}

    def test_relative_rotation_of_markers(self, synthetic):
        pts, true, _, _, res = synthetic
        for a, b in ((0, 1), (7, 8), (14, 15), (3, 13)):
            Ra = marker_frame(res.points_mm[pts.marker_points(a)], 21.0)[:3, :3]
            Rb = marker_frame(res.points_mm[pts.marker_points(b)], 21.0)[:3, :3]
            Ta = marker_frame(true[pts.marker_points(a)], 21.0)[:3, :3]
            Tb = marker_frame(true[pts.marker_points(b)], 21.0)[:3, :3]
            truth = Ta.T @ Tb
            assert rotation_angle_deg(truth) > 0.1  # the bend tilts them
            assert rotation_angle_deg((Ra.T @ Rb) @ truth.T) < 0.18  # measured 0.05-0.09 deg (noise 0.05 px)

    def test_poses_recovered(self, synthetic):
        *_, poses, res = synthetic
        # gauge-free: each view's rotation relative to the first, measured within 0.033 deg
        R0, T0 = poses[0][0], res.cam_T_board[0][:3, :3]
        for T, (R, _) in zip(res.cam_T_board[1:], poses[1:], strict=True):
            assert rotation_angle_deg((T[:3, :3] @ T0.T) @ (R @ R0.T).T) < 0.066

    def test_camera_held(self, synthetic):
        pts, true, views, _, _ = synthetic
        cam = CameraModel(TRUE_K, TRUE_DIST, 1280, 720)
        res = bundle_adjust(views, pts, cam, fix_camera=True)
        assert np.array_equal(res.camera_params[:4], [900.0, 902.0, 645.0, 365.0])
        assert np.sqrt(np.mean(_similarity_residual(res.points_mm, true) ** 2)) < 0.027  # measured 0.0135 mm

    def test_flat_board_misfits(self, synthetic):
        pts, _, views, _, res = synthetic
        flat = bundle_adjust(views, pts, res.camera, fix_points=True)
        assert np.array_equal(flat.points_mm, pts.nominal_mm)
        assert flat.rms_px > 5 * res.rms_px

    def test_robust_to_an_outlier(self, synthetic):
        pts, true, views, _, _ = synthetic
        bad = [BoardView(v.point_index, v.image_px.copy(), v.name) for v in views]
        bad[0].image_px[5] += (25.0, -10.0)  # one corner mislocated by 27 px
        res = bundle_adjust(bad, pts, CameraModel(TRUE_K, TRUE_DIST, 1280, 720))
        assert np.sqrt(np.mean(_similarity_residual(res.points_mm, true) ** 2)) < 0.05  # measured 0.026 mm
        assert np.linalg.norm(res.residual_px[5]) > 20.0  # the outlier stands out in the residuals

    def test_too_few(self, synthetic):
        pts, _, views, _, _ = synthetic
        cam = CameraModel(TRUE_K, TRUE_DIST, 1280, 720)
        with pytest.raises(ConfigError, match="at least 2 views"):
            bundle_adjust(views[:1], pts, cam)
        with pytest.raises(ConfigError, match="at least 6"):
            bundle_adjust([views[0], BoardView(np.arange(3), np.zeros((3, 2)))], pts, cam)


def test_marker_frame_convention():
    # a marker seen face on in the board frame (x right, y down, z into the board): its frame has y up the
    # marker image and z out of the printed face
    corners = np.array([[0.0, 0.0, 0.0], [21.0, 0.0, 0.0], [21.0, 21.0, 0.0], [0.0, 21.0, 0.0]]) + (10.0, 20.0, 0.0)
    T = marker_frame(corners, 21.0)
    assert np.allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]))
    assert np.allclose(T[:3, 3], [20.5, 30.5, 0.0])


def test_real_photos():
    """Three real views of a paper board: the adjustment fits the marker corners to about 0.4 px and the saddle
    corners to about a tenth, and finds the paper out of its plane by over a millimetre."""
    board = _board()
    pts = charuco_points(board)
    files = sorted(REALSENSE.glob("*.png"))
    assert len(files) == 3
    views = [detect_charuco_view(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), board, pts, f.name) for f in files]
    assert all(len(v.point_index) >= 80 for v in views)  # 17 markers and 24 ChArUco corners: 92 at most
    K = np.array([[898.29, 0.0, 649.37], [0.0, 901.07, 362.53], [0.0, 0.0, 1.0]])
    cam = CameraModel(K, np.array([0.01192, 0.72321, 0.00036, -0.00038, -2.46726]), 1280, 720)
    res = bundle_adjust(views, pts, cam, fix_camera=True)
    flat = bundle_adjust(views, pts, cam, fix_camera=True, fix_points=True)
    assert res.success
    # measured: 0.38 px markers, 0.09 saddles; 3.0 times the RMS with the points held flat; 1.63 mm
    assert res.rms_marker_px < 0.6 and res.rms_chess_px < 0.18
    assert flat.rms_px > 2.5 * res.rms_px
    dz = res.points_mm[:, 2] - pts.nominal_mm[:, 2]
    assert 0.8 < np.ptp(dz) < 2.5
