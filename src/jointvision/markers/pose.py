"""Per-marker pose with both planar (IPPE) solutions and their reprojection errors."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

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


def _rms(obj: np.ndarray, img: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, K: np.ndarray) -> float:
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, None)
    return float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))


def estimate_marker_pose(
    marker_id: int, corners_ideal_px: np.ndarray, marker_mm: float, K: np.ndarray, refine: bool = True
) -> MarkerPose:
    """Both IPPE_SQUARE solutions for a marker from its corners in the ideal (undistorted) image.

    Each solution is polished by Levenberg-Marquardt (it stays in its own basin of the two-fold ambiguity).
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
