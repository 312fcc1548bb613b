"""Simulated views of a calibration board through a camera with distortion, with the true corner positions.

Every output pixel is the box-filtered average of ``supersample`` x ``supersample`` rays; each ray is the
exact inverse of the camera's distortion at its sub-pixel position (so the image agrees with
``cv2.projectPoints``), intersected with the board plane and looked up in the board's texture.
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import lru_cache

import cv2
import numpy as np

from ..camera.board import BoardSpec
from ..camera.model import CameraModel
from .instrument import look_at

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)


@lru_cache(maxsize=4)
def _rays(key: tuple[bytes, bytes, int, int], ss: int) -> np.ndarray:
    """Undistorted normalised rays (H*ss, W*ss, 2) at sub-pixel centres."""
    K = np.frombuffer(key[0]).reshape(3, 3)
    dist = np.frombuffer(key[1])
    w, h = key[2], key[3]
    u = (np.arange(w * ss) + 0.5) / ss - 0.5
    v = (np.arange(h * ss) + 0.5) / ss - 0.5
    U, V = np.meshgrid(u, v)
    pts = np.stack([U.ravel(), V.ravel()], axis=1).reshape(-1, 1, 2)
    und = cv2.undistortPoints(pts, K, dist, criteria=_CRITERIA)
    return und.reshape(h * ss, w * ss, 2)


@lru_cache(maxsize=4)
def _texture(spec: BoardSpec, px_per_mm: float) -> np.ndarray:
    """The board image (uint8), px_per_mm pixels per millimetre, object frame x right, y down."""
    if spec.kind == "charuco":  # a whole number of pixels per square (see ``texture_px_per_mm``)
        b = spec.charuco_board()
        n = round(spec.square_mm * px_per_mm)
        return b.generateImage((spec.squares_x * n, spec.squares_y * n), marginSize=0, borderBits=1)
    # chessboard: squares_x x squares_y inner corners -> (squares_x + 1) x (squares_y + 1) squares,
    # the first inner corner at the object origin
    n = round(spec.square_mm * px_per_mm)
    cells = np.indices((spec.squares_y + 1, spec.squares_x + 1)).sum(0) % 2
    return np.kron(np.where(cells == 0, 0, 255), np.ones((n, n))).astype(np.uint8)


def texture_px_per_mm(spec: BoardSpec, px_per_mm: float) -> float:
    """The board texture's actual scale: ``px_per_mm`` rounded to a whole number of pixels per square."""
    return round(spec.square_mm * px_per_mm) / spec.square_mm


def board_corners_mm(spec: BoardSpec) -> np.ndarray:
    """True object points of the board's corners in the detector's order (n, 3), mm."""
    if spec.kind == "charuco":
        return np.asarray(spec.charuco_board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
    grid = np.mgrid[0:spec.squares_x, 0:spec.squares_y].T.reshape(-1, 2) * spec.square_mm
    return np.hstack([grid, np.zeros((grid.shape[0], 1))])


def render_board(
    camera: CameraModel, spec: BoardSpec, cam_T_board: np.ndarray, rng: np.random.Generator,
    supersample: int = 3, blur_px: float = 0.5, noise_sigma: float = 1.5, px_per_mm: float = 8.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Grey image of the board at ``cam_T_board`` and the true corner pixels (n, 2), detector order."""
    tex = _texture(spec, px_per_mm).astype(np.float32)
    px_per_mm = texture_px_per_mm(spec, px_per_mm)
    offset_mm = spec.square_mm if spec.kind == "chessboard" else 0.0  # texture origin vs object origin
    rays = _rays(camera.key, supersample)
    R, t = cam_T_board[:3, :3], cam_T_board[:3, 3]
    n = R[:, 2]  # board normal in the camera frame; plane: n . X = n . t
    d = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], axis=2)
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (n @ t) / denom
    X = d * s[..., None] - t  # hit point minus board origin, camera frame
    bx = X @ R[:, 0]
    by = X @ R[:, 1]
    valid = (s > 0) & np.isfinite(s)
    mapx = np.where(valid, (bx + offset_mm) * px_per_mm - 0.5, -10).astype(np.float32)
    mapy = np.where(valid, (by + offset_mm) * px_per_mm - 0.5, -10).astype(np.float32)
    img = cv2.remap(tex, mapx, mapy, cv2.INTER_AREA if supersample == 1 else cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=110.0)
    img = cv2.resize(img, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    img = 20.0 + img * (210.0 / 255.0)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    img = img + rng.normal(0.0, noise_sigma, img.shape)
    obj = board_corners_mm(spec)
    rvec = cv2.Rodrigues(R)[0]
    corners = cv2.projectPoints(obj, rvec, t, camera.K, camera.dist)[0].reshape(-1, 2)
    return np.clip(img, 0, 255).astype(np.uint8), corners


def calibration_views(
    camera: CameraModel, spec: BoardSpec, n: int, rng: np.random.Generator,
    distance_mm: tuple[float, float] = (250.0, 420.0), max_tilt_deg: float = 45.0, spread: float = 0.55,
    **imaging: float,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` views spread over the image (the board centre aimed at a 4x3 grid of image points covering
    ``spread`` of the frame), tilted 10 to ``max_tilt_deg`` in varied directions: (image, true corners)."""
    return list(iter_calibration_views(camera, spec, n, rng, distance_mm, max_tilt_deg, spread, **imaging))


def board_size_mm(spec: BoardSpec) -> tuple[float, float]:
    """The printed pattern's width and height, mm (a chessboard's outer squares included)."""
    if spec.kind == "charuco":
        return spec.squares_x * spec.square_mm, spec.squares_y * spec.square_mm
    return (spec.squares_x + 1) * spec.square_mm, (spec.squares_y + 1) * spec.square_mm


def board_distances_mm(camera: CameraModel, spec: BoardSpec, fill: tuple[float, float] = (0.45, 0.8)
                       ) -> tuple[float, float]:
    """Distances at which the board spans between ``fill[0]`` and ``fill[1]`` of the image's width or height
    (whichever it fills first), as one holds a board to calibrate a camera."""
    w_mm, h_mm = board_size_mm(spec)
    scale = max(camera.fx * w_mm / camera.width, camera.fy * h_mm / camera.height)
    return scale / fill[1], scale / fill[0]


def board_sequence(
    spec: BoardSpec, n: int = 25, seed: int = 0, camera: CameraModel | None = None,
) -> Iterator[tuple[np.ndarray, str]]:
    """``n`` rendered views of the board ``spec`` through ``camera`` (default the simulated camera,
    ``sim.scenes.sim_camera``), tilted 10-45 deg: a ChArUco board at distances where it fills 45-80 % of the
    image, spread over the whole frame (partial views count); a chessboard, found only when wholly in view,
    filling 35-55 % and kept nearer the centre: (grey image, a name 'sim_view_NN'), rendered one at a time."""
    from .scenes import sim_camera

    cam = camera or sim_camera()
    if spec.kind == "charuco":  # seen in part, anywhere in the frame
        distances, spread = board_distances_mm(cam, spec), 0.8
    else:  # a chessboard is found only when wholly in view
        distances, spread = board_distances_mm(cam, spec, (0.3, 0.45)), 0.5
    views = iter_calibration_views(cam, spec, n, np.random.default_rng(seed), distances, spread=spread)
    for i, (img, _) in enumerate(views):
        yield img, f"sim_view_{i:02d}"


def iter_calibration_views(
    camera: CameraModel, spec: BoardSpec, n: int, rng: np.random.Generator,
    distance_mm: tuple[float, float] = (250.0, 420.0), max_tilt_deg: float = 45.0, spread: float = 0.55,
    **imaging: float,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """``calibration_views`` one view at a time."""
    if spec.kind == "charuco":
        centre = np.array([spec.squares_x * spec.square_mm / 2, spec.squares_y * spec.square_mm / 2, 0.0])
    else:
        centre = np.array([(spec.squares_x - 1) * spec.square_mm / 2, (spec.squares_y - 1) * spec.square_mm / 2, 0.0])
    # the board frame has x right, y down and z into the board; look_at wants y up and z out of it
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    K = camera.K
    for i in range(n):
        T = look_at(rng.uniform(*distance_mm), rng.uniform(10.0, max_tilt_deg), rng.uniform(0, 360),
                    rng.uniform(-30, 30), flip[:3, :3] @ centre) @ flip
        gx, gy = (i % 4 + 0.5) / 4, ((i // 4) % 3 + 0.5) / 3
        target = np.array([(gx - 0.5) * camera.width * spread, (gy - 0.5) * camera.height * spread])
        depth = (T[:3, :3] @ centre + T[:3, 3])[2]
        T[:3, 3] += np.array([target[0] / K[0, 0], target[1] / K[1, 1], 0.0]) * depth
        yield render_board(camera, spec, T, rng, **imaging)
