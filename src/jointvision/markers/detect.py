"""Marker detection: OpenCV's ArucoDetector finds and decodes the markers (searching first around the last
frame's markers), then each corner is refined by the edge-line fit of ``markers.edges``."""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera.model import CameraModel
from ..errors import ConfigError
from .dictionary import MarkerDictionary
from .edges import refine_corners_lines

REFINE_METHODS = ("lines", "subpix", "none")


@dataclass(frozen=True)
class MarkerDetection:
    """One decoded marker.

    corners_px : array, shape (4, 2), distorted image pixels, OpenCV order (top-left, top-right,
        bottom-right, bottom-left of the marker image)
    corners_ideal_px : array, shape (4, 2), the same corners in the ideal (undistorted) pinhole image
    edge_rms_px : RMS distance of the edge points to their fitted lines (NaN without line refinement)
    """

    marker_id: int
    corners_px: np.ndarray
    corners_ideal_px: np.ndarray
    edge_rms_px: float = float("nan")

    @property
    def side_px(self) -> float:
        """Mean side length in pixels."""
        c = self.corners_px
        return float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))


@dataclass
class DetectorSettings:
    """Detector tuning. ``refine``: 'lines' (edge-line fit, most accurate), 'subpix' or 'none'."""

    refine: str = "lines"
    roi_tracking: bool = True
    roi_margin: float = 1.5  # ROI half-size in multiples of the markers' bounding box half-size
    edge_search_px: float = 3.0
    aruco_params: dict[str, float] = field(default_factory=dict)


class MarkerDetector:
    """Finds the markers of interest in a frame and refines their corners.

    With ``roi_tracking``, the next frame is searched first in a window around the markers found in the
    previous one (much faster on large images); the whole frame is searched when that fails.
    """

    def __init__(
        self,
        dictionary: MarkerDictionary,
        ids: Iterable[int] | None = None,
        camera: CameraModel | None = None,
        settings: DetectorSettings | None = None,
    ) -> None:
        self.dictionary = dictionary
        self.ids = None if ids is None else set(int(i) for i in ids)
        self.camera = camera
        self.settings = settings or DetectorSettings()
        if self.settings.refine not in REFINE_METHODS:
            raise ConfigError(f"refine must be one of {REFINE_METHODS}, got {self.settings.refine!r}")
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = (
            cv2.aruco.CORNER_REFINE_SUBPIX if self.settings.refine == "subpix" else cv2.aruco.CORNER_REFINE_NONE
        )
        for name, value in self.settings.aruco_params.items():
            setattr(params, name, type(getattr(params, name))(value))
        self._detector = cv2.aruco.ArucoDetector(dictionary.dictionary, params)
        self._roi: tuple[int, int, int, int] | None = None
        self._scale = 1
        self.last_timing: dict[str, float] = {}

    def reset(self) -> None:
        """Forget the tracked region (e.g. after a jump in the video)."""
        self._roi = None

    def _raw_detect(self, gray: np.ndarray, x0: int = 0, y0: int = 0, scale: int = 1) -> dict[int, np.ndarray]:
        """Detect in ``gray`` (a crop at (x0, y0) of the frame), on an image reduced ``scale`` times."""
        if scale > 1:
            gray = cv2.resize(gray, (gray.shape[1] // scale, gray.shape[0] // scale), interpolation=cv2.INTER_AREA)
        corners, ids, _ = self._detector.detectMarkers(gray)
        found: dict[int, np.ndarray] = {}
        if ids is None:
            return found
        for c, i in zip(corners, ids.reshape(-1), strict=True):
            i = int(i)
            if self.ids is not None and i not in self.ids:
                continue
            c = (c.reshape(4, 2).astype(np.float64) + 0.5) * scale - 0.5 + (x0, y0)
            if i in found:  # duplicate id: keep the larger
                if cv2.contourArea(c.astype(np.float32)) <= cv2.contourArea(found[i].astype(np.float32)):
                    continue
            found[i] = c
        return found

    def detect(self, image: np.ndarray) -> list[MarkerDetection]:
        """Detect, decode and refine the markers of interest in ``image`` (grey or BGR uint8).

        ``last_timing`` then holds the time the search (``detect_ms``) and the refinement (``refine_ms``) took."""
        t0 = time.perf_counter()
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        h, w = gray.shape
        found: dict[int, np.ndarray] = {}
        scale = 1
        if self.settings.roi_tracking and self._roi is not None:
            x0, y0, x1, y1 = self._roi
            scale = self._scale
            found = self._raw_detect(gray[y0:y1, x0:x1], x0, y0, scale)
            if self.ids is not None and set(found) != self.ids:
                found = {}
        if not found and scale > 1:  # lost the region: the whole frame, still reduced
            found = self._raw_detect(gray, 0, 0, scale)
            if self.ids is not None and set(found) != self.ids:
                found = {}
        if not found:
            scale = 1
            found = self._raw_detect(gray)
        if self.settings.roi_tracking:
            self._update_roi(found, w, h)
        t1 = time.perf_counter()
        out = self._refine(gray, found, scale)
        self.last_timing = {"detect_ms": (t1 - t0) * 1e3, "refine_ms": (time.perf_counter() - t1) * 1e3}
        return out

    def _update_roi(self, found: dict[int, np.ndarray], w: int, h: int) -> None:
        if not found or (self.ids is not None and set(found) != self.ids):
            self._roi = None
            return
        pts = np.vstack(list(found.values()))
        # large markers are found as well, and much faster, in a reduced image (the edge fit restores precision)
        side = min(float(np.linalg.norm(c - np.roll(c, -1, 0), axis=1).min()) for c in found.values())
        self._scale = int(np.clip(side // 64, 1, 4))
        lo, hi = pts.min(0), pts.max(0)
        c, half = (lo + hi) / 2, (hi - lo) / 2 * self.settings.roi_margin + 20
        x0, y0 = np.maximum(np.floor(c - half), 0).astype(int)
        x1, y1 = np.minimum(np.ceil(c + half), (w, h)).astype(int)
        self._roi = (int(x0), int(y0), int(x1), int(y1))

    def _refine(self, gray: np.ndarray, found: dict[int, np.ndarray], scale: int = 1) -> list[MarkerDetection]:
        out = []
        h, w = gray.shape
        search = max(self.settings.edge_search_px, 1.5 * scale + 1.0)  # corners from a reduced image are coarser
        pad = int(np.ceil(search)) + 8
        for i, c in sorted(found.items()):
            if self.settings.refine == "lines":
                # work on a float copy of the marker's neighbourhood only (cheap on large frames)
                x0, y0 = np.maximum(np.floor(c.min(0)).astype(int) - pad, 0)
                x1, y1 = np.minimum(np.ceil(c.max(0)).astype(int) + pad + 1, (w, h))
                crop = gray[y0:y1, x0:x1].astype(np.float32)
                res = refine_corners_lines(crop, c, self.camera, search, origin=(x0, y0))
                if res is not None and np.all(np.isfinite(res[0])) and np.all(np.isfinite(res[1])):
                    cd, ci, rms = res
                    if np.max(np.linalg.norm(cd - c, axis=1)) < search:
                        out.append(MarkerDetection(i, cd, ci, rms))
                        continue
            ideal = self.camera.undistort_points(c) if self.camera is not None else c.copy()
            if np.all(np.isfinite(ideal)):  # a lens model that cannot undo its distortion here: no corners
                out.append(MarkerDetection(i, c, ideal))
        return out
