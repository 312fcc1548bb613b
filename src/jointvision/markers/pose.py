"""Per-marker pose with both planar (IPPE) solutions and their reprojection errors."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache, cached_property

import cv2
import numpy as np
from numba import njit

from ..geometry import rotvec_to_matrix


def marker_object_points(marker_mm: float) -> np.ndarray:
    """Marker corners in the marker frame (4, 3), millimetres, IPPE_SQUARE order."""
    h = marker_mm / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class PoseSolution:
    """cam_T_marker as rotation vector / translation (mm), with its reprojection RMS error in px."""

    rvec: np.ndarray
    tvec: np.ndarray
    reproj_px: float

    @cached_property
    def R(self) -> np.ndarray:
        """The rotation matrix (3, 3) of ``rvec`` (computed once: the estimator asks for it often)."""
        return rotvec_to_matrix(self.rvec)


@dataclass(frozen=True)
class MarkerPose:
    """Both planar solutions of one marker, best (lowest reprojection error) first."""

    marker_id: int
    solutions: tuple[PoseSolution, ...]

    @property
    def best(self) -> PoseSolution:
        return self.solutions[0]

    @property
    def error_ratio(self) -> float:
        """Reprojection error of the best over the second solution (1 = fully ambiguous)."""
        if len(self.solutions) < 2:
            return 0.0
        return self.solutions[0].reproj_px / max(self.solutions[1].reproj_px, 1e-12)


@njit(cache=True, error_model="numpy")
def _rms(obj: np.ndarray, img: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, K: np.ndarray) -> float:
    """RMS reprojection error (px) of the points ``obj`` (n, 3) seen at ``img`` (n, 2) from the pose (rvec,
    tvec) through the pinhole K (its focal lengths and principal point, as cv2.projectPoints takes them)."""
    t = math.sqrt(rvec[0] * rvec[0] + rvec[1] * rvec[1] + rvec[2] * rvec[2])
    R = np.eye(3)
    if t > 1e-12:
        x, y, z = rvec[0] / t, rvec[1] / t, rvec[2] / t
        c, s = math.cos(t), math.sin(t)
        C = 1.0 - c
        R[0, 0], R[0, 1], R[0, 2] = c + x * x * C, x * y * C - z * s, x * z * C + y * s
        R[1, 0], R[1, 1], R[1, 2] = y * x * C + z * s, c + y * y * C, y * z * C - x * s
        R[2, 0], R[2, 1], R[2, 2] = z * x * C - y * s, z * y * C + x * s, c + z * z * C
    ss = 0.0
    n = obj.shape[0]
    for i in range(n):
        X = R[0, 0] * obj[i, 0] + R[0, 1] * obj[i, 1] + R[0, 2] * obj[i, 2] + tvec[0]
        Y = R[1, 0] * obj[i, 0] + R[1, 1] * obj[i, 1] + R[1, 2] * obj[i, 2] + tvec[1]
        Z = R[2, 0] * obj[i, 0] + R[2, 1] * obj[i, 1] + R[2, 2] * obj[i, 2] + tvec[2]
        du = K[0, 0] * X / Z + K[0, 2] - img[i, 0]
        dv = K[1, 1] * Y / Z + K[1, 2] - img[i, 1]
        ss += du * du + dv * dv
    return math.sqrt(ss / n)


@cache
def compile_kernels() -> None:
    """Compile the pose's kernel, or load it from numba's cache, once per process."""
    _rms(marker_object_points(1.0), np.zeros((4, 2)), np.zeros(3), np.array([0.0, 0.0, 1.0]), np.eye(3))


def estimate_marker_pose(
    marker_id: int, corners_ideal_px: np.ndarray, marker_mm: float, K: np.ndarray, refine: bool = True
) -> MarkerPose:
    """Both IPPE_SQUARE solutions for a marker from its corners in the ideal (undistorted) image.

    With ``refine``, each solution is polished by OpenCV's Levenberg-Marquardt (it stays in its own basin of
    the two-fold ambiguity); without, the solutions are IPPE's own (a fit that refines them anyway, as the
    hinge fit does, need not pay for it).
    """
    obj = marker_object_points(marker_mm)
    img = np.asarray(corners_ideal_px, dtype=np.float64).reshape(4, 2)
    n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        obj, img, K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
    )
    sols = []
    for rvec, tvec in zip(rvecs[:n], tvecs[:n], strict=True):
        rvec = rvec.reshape(3).copy()
        tvec = tvec.reshape(3).copy()
        if refine:
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, rvec.reshape(3, 1), tvec.reshape(3, 1))
            rvec, tvec = rvec.reshape(3), tvec.reshape(3)
        if tvec[2] <= 0:
            continue
        sols.append(PoseSolution(rvec, tvec, _rms(obj, img, rvec, tvec, K)))
    sols.sort(key=lambda s: s.reproj_px)
    return MarkerPose(marker_id, tuple(sols))
