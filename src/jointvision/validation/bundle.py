"""Bundle adjustment of a ChArUco board seen in several views: the board's true 3D shape and the camera.

A printed board is not flat (paper on a backing bends by a millimetre or more) and not printed exactly to
size, so the true relative rotation of two of its markers is not the nominal identity. Here every marker
corner and every chessboard (ChArUco) corner is a free 3D point in the board frame, initialised from the
nominal board; each view's pose cam_T_board and the camera (fx, fy, cx, cy and OpenCV's five distortion
terms k1, k2, p1, p2, k3; optionally held) are fitted with them to the observed corners by
``scipy.optimize.least_squares`` (sparse finite-difference Jacobian, robust loss).

Gauge: the projections do not change when the points and poses are moved by one similarity (translation,
rotation, scale) together. It is fixed by a weak prior on every point, its nominal position with a
``prior_mm`` standard deviation (10 mm by default). Its pull on the shape is negligible (a corner's data
weigh about 1e3-1e5 times more), but among the solutions that fit the images equally it picks the one
whose points lie, in the least-squares sense, closest to the nominal board: the points' deviations have no
net translation, rotation or scale. Relative rotations between markers do not depend on the gauge.

``detect_charuco_view`` gives a view's observations from an image: OpenCV's ArUco corners refined by
``cv2.cornerSubPix`` (the detector's CORNER_REFINE_SUBPIX) and the ChArUco corners (``CharucoDetector``,
which refines them with ``cornerSubPix`` too).

Point numbering (``charuco_points``): the 4 corners of the k-th marker of the board (``board.getIds()``
order) are points 4k..4k+3, in OpenCV's corner order (top-left, top-right, bottom-right, bottom-left of the
marker image); the chessboard corners follow, in ``board.getChessboardCorners()`` order (ChArUco id j is
point 4 n_markers + j).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from ..camera.model import CameraModel
from ..errors import ConfigError

#: point kinds (``BoardPoints.kind``)
MARKER_CORNER = 0
CHESS_CORNER = 1

#: camera parameters in the order of ``BundleResult.camera_params``
CAMERA_PARAMS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclass(frozen=True)
class BoardPoints:
    """The board's points, nominal.

    nominal_mm : (P, 3) positions in the board frame (x right, y down, z into the board), mm
    kind : (P,) MARKER_CORNER or CHESS_CORNER
    marker_id : (P,) the marker's id for a marker corner, -1 for a chessboard corner
    corner : (P,) the corner's index in its marker (0-3, OpenCV order), or the ChArUco corner id
    """

    nominal_mm: np.ndarray
    kind: np.ndarray
    marker_id: np.ndarray
    corner: np.ndarray

    @property
    def count(self) -> int:
        return int(self.nominal_mm.shape[0])

    def marker_points(self, marker_id: int) -> np.ndarray:
        """Indices (4,) of a marker's corners, OpenCV order (ConfigError for an id not on the board)."""
        idx = np.flatnonzero((self.kind == MARKER_CORNER) & (self.marker_id == marker_id))
        if idx.size != 4:
            raise ConfigError(f"marker {marker_id} is not on the board")
        return idx[np.argsort(self.corner[idx])]


@dataclass(frozen=True)
class BoardView:
    """The corners one image shows.

    point_index : (M,) indices into ``BoardPoints``
    image_px : (M, 2) their observed positions, distorted image pixels
    name : where the view comes from (a file name)
    """

    point_index: np.ndarray
    image_px: np.ndarray
    name: str = ""


@dataclass(frozen=True)
class BundleResult:
    """A bundle adjustment's solution.

    points_mm : (P, 3) the fitted points in the board frame, mm (a point no view observed stays nominal)
    observed : (P,) whether any view observed the point
    cam_T_board : (N, 4, 4) each view's pose, mm
    camera : the fitted camera (the given one when it was held)
    camera_params : (9,) fx, fy, cx, cy (px), k1, k2, p1, p2, k3 (``CAMERA_PARAMS``)
    obs_view, obs_point : (M,) the view and the point of every observation (all views' in order)
    residual_px : (M, 2) observed minus projected position, px
    obs_kind : (M,) the observed point's kind (MARKER_CORNER or CHESS_CORNER)
    rms_px : RMS of the residuals' length over all observations, px
    rms_marker_px, rms_chess_px : the same over the marker corners and the chessboard corners
    success, iterations : the optimiser's verdict and its function evaluations
    """

    points_mm: np.ndarray
    observed: np.ndarray
    cam_T_board: np.ndarray
    camera: CameraModel
    camera_params: np.ndarray
    obs_view: np.ndarray
    obs_point: np.ndarray
    residual_px: np.ndarray
    obs_kind: np.ndarray
    rms_px: float
    rms_marker_px: float
    rms_chess_px: float
    success: bool
    iterations: int

    def project(self, view: int, points_mm: np.ndarray | None = None) -> np.ndarray:
        """The fitted points (or ``points_mm``, (n, 3) in the board frame) as view ``view`` sees them through
        the fitted camera, distorted px, (P, 2) or (n, 2)."""
        pts = self.points_mm if points_mm is None else np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
        T = self.cam_T_board[view]
        return self.camera.project(pts @ T[:3, :3].T + T[:3, 3])


def charuco_points(board: cv2.aruco.CharucoBoard) -> BoardPoints:
    """The nominal marker corners and chessboard corners of ``board`` (see the module's point numbering)."""
    ids = np.asarray(board.getIds()).reshape(-1)
    obj = [np.asarray(o, dtype=np.float64).reshape(4, 3) for o in board.getObjPoints()]
    chess = np.asarray(board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
    nominal = np.vstack([*obj, chess])
    n_m = 4 * len(obj)
    kind = np.r_[np.full(n_m, MARKER_CORNER), np.full(len(chess), CHESS_CORNER)]
    marker_id = np.r_[np.repeat(ids, 4), np.full(len(chess), -1)]
    corner = np.r_[np.tile(np.arange(4), len(obj)), np.arange(len(chess))]
    return BoardPoints(nominal, kind, marker_id.astype(int), corner.astype(int))


def charuco_detector(board: cv2.aruco.CharucoBoard) -> cv2.aruco.CharucoDetector:
    """OpenCV's ChArUco detector with the ArUco corners refined by ``cornerSubPix``."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.CharucoDetector(board, cv2.aruco.CharucoParameters(), params)


def detect_charuco_view(
    image: np.ndarray, board: cv2.aruco.CharucoBoard, points: BoardPoints | None = None, name: str = "",
    detector: cv2.aruco.CharucoDetector | None = None, markers: bool = True, chess: bool = True,
) -> BoardView:
    """The observations of one image (grey or BGR uint8): the markers' sub-pixel corners and the ChArUco
    corners (``markers``, ``chess``: which to keep)."""
    points = points if points is not None else charuco_points(board)
    detector = detector if detector is not None else charuco_detector(board)
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    ch_corners, ch_ids, m_corners, m_ids = detector.detectBoard(gray)
    index: list[np.ndarray] = []
    px: list[np.ndarray] = []
    if markers and m_ids is not None:
        for c, i in zip(m_corners, np.asarray(m_ids).reshape(-1), strict=True):
            try:
                idx = points.marker_points(int(i))
            except ConfigError:
                continue  # a marker of the dictionary that is not the board's
            index.append(idx)
            px.append(np.asarray(c, dtype=np.float64).reshape(4, 2))
    if chess and ch_ids is not None:
        first = int(np.sum(points.kind == MARKER_CORNER))
        index.append(first + np.asarray(ch_ids).reshape(-1).astype(int))
        px.append(np.asarray(ch_corners, dtype=np.float64).reshape(-1, 2))
    if not index:
        return BoardView(np.zeros(0, int), np.zeros((0, 2)), name)
    return BoardView(np.concatenate(index), np.vstack(px), name)


def _rotations(rvecs: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of rotation vectors (N, 3) (Rodrigues' formula)."""
    theta = np.linalg.norm(rvecs, axis=1)
    small = theta < 1e-12
    k = rvecs / np.where(small, 1.0, theta)[:, None]
    K = np.zeros((len(rvecs), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3)[None] + s * K + (1.0 - c) * (K @ K)


def _project(cam: np.ndarray, R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Pixels (M, 2) of board points X (M, 3) seen through rotations R (M, 3, 3) and translations t (M, 3)
    by the camera ``cam`` (9,) (OpenCV's 5-term distortion model)."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = cam
    Y = np.einsum("mij,mj->mi", R, X) + t
    x, y = Y[:, 0] / Y[:, 2], Y[:, 1] / Y[:, 2]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], axis=1)


def _camera_vector(camera: CameraModel) -> np.ndarray:
    d = np.zeros(5)
    n = min(5, camera.dist.size)
    d[:n] = camera.dist[:n]
    if camera.dist.size > 5 and np.any(camera.dist[5:]):
        raise ConfigError("the bundle adjustment models 5 distortion terms (k1, k2, p1, p2, k3); this camera has more")
    return np.r_[camera.fx, camera.fy, camera.K[0, 2], camera.K[1, 2], d]


def _initial_pose(view: BoardView, nominal_mm: np.ndarray, camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    obj = nominal_mm[view.point_index]
    ok, rvec, tvec = cv2.solvePnP(obj, view.image_px, camera.K, camera.dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise ConfigError(f"view {view.name!r}: no pose of the nominal board fits its corners")
    return rvec.reshape(3), tvec.reshape(3)


def bundle_adjust(
    views: Sequence[BoardView], points: BoardPoints, camera: CameraModel, fix_camera: bool = False,
    fix_points: bool = False, prior_mm: float = 10.0, loss: str = "soft_l1", loss_scale_px: float = 1.0,
    max_nfev: int = 200,
) -> BundleResult:
    """Fit the board's points, every view's pose and the camera to the views' corners.

    views : the observations (at least 2 views of 6 or more corners each)
    points : the board's nominal points (``charuco_points``); the points no view observes stay nominal
    camera : the starting camera (held with ``fix_camera``); its distortion must have at most 5 terms
    fix_points : hold the points at nominal (a plain calibration of a flat board, for comparison)
    prior_mm : standard deviation of each point's prior at its nominal position (the gauge; see the module)
    loss, loss_scale_px : ``least_squares``'s robust loss and its scale f_scale (px)
    max_nfev : largest number of function evaluations

    Returns a ``BundleResult``. Raises ConfigError for too few views or corners.
    """
    if len(views) < 2:
        raise ConfigError(f"a bundle adjustment needs at least 2 views, got {len(views)}")
    for v in views:
        if len(v.point_index) < 6:
            raise ConfigError(f"view {v.name!r} has {len(v.point_index)} corners: at least 6 are needed")
    nominal = np.asarray(points.nominal_mm, dtype=np.float64)
    P, N = nominal.shape[0], len(views)
    obs_point = np.concatenate([v.point_index for v in views]).astype(int)
    obs_view = np.concatenate([np.full(len(v.point_index), k) for k, v in enumerate(views)])
    obs_px = np.vstack([v.image_px for v in views]).astype(np.float64)
    M = obs_point.size
    observed = np.zeros(P, bool)
    observed[obs_point] = True
    free = np.flatnonzero(observed) if not fix_points else np.zeros(0, int)
    slot = np.full(P, -1)
    slot[free] = np.arange(free.size)
    cam0 = _camera_vector(camera)
    n_cam = 0 if fix_camera else 9
    poses0 = np.array([np.r_[_initial_pose(v, nominal, camera)] for v in views])
    x0 = np.r_[cam0[:n_cam], poses0.ravel(), nominal[free].ravel()]
    o_pose, o_pts = n_cam, n_cam + 6 * N

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cam = x[:9] if n_cam else cam0
        poses = x[o_pose:o_pts].reshape(N, 6)
        pts = nominal.copy()
        pts[free] = x[o_pts:].reshape(-1, 3)
        return cam, poses, pts

    def residuals(x: np.ndarray) -> np.ndarray:
        cam, poses, pts = unpack(x)
        R = _rotations(poses[:, :3])
        r = (obs_px - _project(cam, R[obs_view], poses[obs_view, 3:], pts[obs_point])).ravel()
        prior = (pts[free] - nominal[free]).ravel() / prior_mm
        return np.r_[r, prior]

    # the Jacobian's pattern: an observation depends on the camera, its view's pose and its point; a prior on
    # its point
    J = lil_matrix((2 * M + 3 * free.size, x0.size), dtype=np.int8)
    rows = np.arange(2 * M)
    m_of_row = rows // 2
    for c in range(n_cam):
        J[rows, c] = 1
    for c in range(6):
        J[rows, o_pose + 6 * obs_view[m_of_row] + c] = 1
    has = slot[obs_point[m_of_row]] >= 0
    for c in range(3):
        J[rows[has], o_pts + 3 * slot[obs_point[m_of_row[has]]] + c] = 1
    J[2 * M + np.arange(3 * free.size), o_pts + np.arange(3 * free.size)] = 1
    sol = least_squares(residuals, x0, jac="3-point", jac_sparsity=J.tocsr(), loss=loss, f_scale=loss_scale_px,
                        x_scale="jac", method="trf", tr_solver="lsmr", max_nfev=max_nfev, xtol=1e-10, ftol=1e-12,
                        gtol=1e-10, tr_options={"atol": 1e-12, "btol": 1e-12})
    cam, poses, pts = unpack(sol.x)
    R = _rotations(poses[:, :3])
    res = obs_px - _project(cam, R[obs_view], poses[obs_view, 3:], pts[obs_point])
    Ts = np.tile(np.eye(4), (N, 1, 1))
    Ts[:, :3, :3], Ts[:, :3, 3] = R, poses[:, 3:]
    K = np.array([[cam[0], 0.0, cam[2]], [0.0, cam[1], cam[3]], [0.0, 0.0, 1.0]])
    fitted = camera if fix_camera else CameraModel(K, cam[4:].copy(), camera.width, camera.height)
    kind = points.kind[obs_point]

    def rms(mask: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum(res[mask] ** 2, axis=1)))) if np.any(mask) else float("nan")

    return BundleResult(
        points_mm=pts, observed=observed, cam_T_board=Ts, camera=fitted, camera_params=np.asarray(cam, float).copy(),
        obs_view=obs_view, obs_point=obs_point, residual_px=res, obs_kind=kind, rms_px=rms(np.ones(M, bool)),
        rms_marker_px=rms(kind == MARKER_CORNER), rms_chess_px=rms(kind == CHESS_CORNER), success=bool(sol.success),
        iterations=int(sol.nfev),
    )


def marker_frame(corners_mm: np.ndarray, marker_mm: float) -> np.ndarray:
    """board_T_marker (4, 4), mm: the rigid frame (no scale) that best fits a marker's 4 corners (4, 3), board
    frame, OpenCV order) in the least-squares sense (Kabsch). The marker frame is the one of
    ``markers.pose.marker_object_points``: origin at the centre, x to the right, y up the marker image, z out of
    the printed face (towards a camera that sees it)."""
    h = marker_mm / 2.0
    obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    X = np.asarray(corners_mm, dtype=np.float64).reshape(4, 3)
    a, b = obj - obj.mean(0), X - X.mean(0)
    U, _, Vt = np.linalg.svd(b.T @ a)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, X.mean(0) - R @ obj.mean(0)
    return T
