"""Marker detection with sub-pixel edge-line corner refinement and region-of-interest tracking.

OpenCV's ArucoDetector finds and decodes the markers; the corners are then refined by locating the
marker's outer black/white edge at sub-pixel precision at many points along each side, undistorting those
points, fitting a straight line per side, and intersecting adjacent lines. Lines are fitted in the ideal
(undistorted) pinhole image where a straight edge stays straight, so lens distortion does not bend them.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from .camera import CameraModel
from .markers import MarkerDictionary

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


def _line_intersection(l1: np.ndarray, l2: np.ndarray) -> np.ndarray:
    """Intersection of two lines given as (a, b, c) with a x + b y = c."""
    A = np.array([l1[:2], l2[:2]])
    return np.linalg.solve(A, np.array([l1[2], l2[2]]))


def _fit_line(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted total least squares line through points (n, 2) -> ((a, b, c), rms distance), a^2+b^2=1."""
    w = weights / weights.sum()
    mean = (points * w[:, None]).sum(0)
    d = points - mean
    cov = (d * w[:, None]).T @ d
    evals, evecs = np.linalg.eigh(cov)
    normal = evecs[:, 0]
    dist = d @ normal
    rms = float(np.sqrt((w * dist**2).sum()))
    return np.array([normal[0], normal[1], normal @ mean]), rms


def _edge_points(
    gray: np.ndarray, corners: np.ndarray, search_px: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Sub-pixel positions of the dark-to-bright edge along each side k (corner k -> k+1), distorted px.

    At samples along each side, the intensity profile along the outward normal is read at 0.25 px steps;
    the edge is the centroid of the positive derivative in a +-1.5 px window re-centred on the centroid,
    which for a blurred step edge is the edge itself whatever the (symmetric) blur. All four sides are
    sampled in one pass. Returns per side (points (n, 2), strength (n,)).
    """
    p0 = corners
    side = np.roll(corners, -1, axis=0) - corners
    length = np.linalg.norm(side, axis=1)
    u = side / length[:, None]
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    outward = np.einsum("ij,ij->i", n, p0 + side / 2 - corners.mean(0))
    n[outward < 0] *= -1
    margin = np.minimum(0.3, (search_px + 1.5) / length)
    count = int(np.clip(length.min() * (1 - 2 * margin.max()), 6, 100))
    t = margin[:, None] + np.linspace(0.0, 1.0, count)[None, :] * (1 - 2 * margin[:, None])  # (4, count)
    base = p0[:, None, :] + t[:, :, None] * side[:, None, :]  # (4, count, 2)
    step = 0.25
    s = np.arange(-search_px, search_px + 1e-9, step)
    pts = base[:, :, None, :] + s[None, None, :, None] * n[:, None, None, :]  # (4, count, ns, 2)
    ns = s.size
    maps = pts.reshape(4 * count, ns, 2).astype(np.float32)
    prof = cv2.remap(gray, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = cv2.GaussianBlur(prof, (0, 0), sigmaX=1.0, sigmaY=1e-3)  # along the profile only
    deriv = np.clip(prof[:, 2:] - prof[:, :-2], 0, None)  # central difference, positive part
    sm = s[1:-1]
    # start at the derivative peak, then re-centre a +-1.5 px window on the centroid
    centre = sm[np.argmax(deriv, axis=1)]
    half = 1.5
    for _ in range(3):
        w = deriv * (np.abs(sm[None, :] - centre[:, None]) <= half)
        tot = w.sum(1)
        centre = np.where(tot > 0, (w @ sm) / np.maximum(tot, 1e-12), centre)
    strength = deriv.max(1)
    ok = (np.abs(centre) < search_px - half * 0.5) & (strength > 0)
    edge = base.reshape(-1, 2) + centre[:, None] * np.repeat(n, count, axis=0)
    ok = ok.reshape(4, count)
    edge = edge.reshape(4, count, 2)
    strength = strength.reshape(4, count)
    return [(edge[k][ok[k]], strength[k][ok[k]]) for k in range(4)]


def refine_corners_lines(
    gray: np.ndarray, corners_px: np.ndarray, camera: CameraModel | None, search_px: float = 3.0,
    passes: int = 2, origin: tuple[int, int] = (0, 0),
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Refine a marker's four corners by edge-line fitting.

    gray : float32 image, or a crop of it whose top-left pixel is ``origin`` in the full image;
    corners_px : (4, 2) initial corners (distorted pixels of the full image).
    Returns (corners_px (4, 2), corners_ideal_px (4, 2), edge_rms_px) or None when an edge is not found.
    """
    corners = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    ideal = None
    rms_all = 0.0
    for p in range(passes):
        side_len = np.mean(np.linalg.norm(corners - np.roll(corners, -1, 0), axis=1))
        search = min(search_px if p == 0 else min(search_px, 3.0) * 0.6, max(1.0, 0.18 * side_len))
        sides = _edge_points(gray, corners - origin, search)
        if min(len(pts) for pts, _ in sides) < 4:
            return None
        allpts = np.vstack([pts for pts, _ in sides]) + origin
        und_all = camera.undistort_points(allpts) if camera is not None else allpts
        splits = np.cumsum([len(pts) for pts, _ in sides])[:-1]
        lines = []
        rms_all = 0.0
        for und, (_, strength) in zip(np.split(und_all, splits), sides, strict=True):
            line, rms = _fit_line(und, strength)
            # one robust pass: drop points far from the line, refit
            dist = np.abs(und @ line[:2] - line[2])
            keep = dist < max(3.0 * rms, 0.05)
            if keep.sum() >= 4 and keep.sum() < len(und):
                line, rms = _fit_line(und[keep], strength[keep])
            lines.append(line)
            rms_all += rms**2
        # corner k is the intersection of side k-1 (from corner k-1 to k) and side k (k to k+1)
        try:
            ideal = np.array([_line_intersection(lines[(k - 1) % 4], lines[k]) for k in range(4)])
        except np.linalg.LinAlgError:
            return None
        if camera is not None and np.any(camera.dist):
            corners = _distort_ideal(ideal, camera)
        else:
            corners = ideal.copy()
    if ideal is None or not np.all(np.isfinite(ideal)):
        return None
    return corners, ideal, float(np.sqrt(rms_all / 4))


def _distort_ideal(ideal_px: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Ideal pinhole pixels -> distorted pixels."""
    K = camera.K
    xn = (ideal_px[:, 0] - K[0, 2]) / K[0, 0]
    yn = (ideal_px[:, 1] - K[1, 2]) / K[1, 1]
    pts = np.stack([xn, yn, np.ones_like(xn)], axis=1)
    return camera.project(pts)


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
            raise ValueError(f"refine must be one of {REFINE_METHODS}, got {self.settings.refine!r}")
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = (
            cv2.aruco.CORNER_REFINE_SUBPIX if self.settings.refine == "subpix" else cv2.aruco.CORNER_REFINE_NONE
        )
        for name, value in self.settings.aruco_params.items():
            setattr(params, name, type(getattr(params, name))(value))
        self._detector = cv2.aruco.ArucoDetector(dictionary.dictionary, params)
        self._roi: tuple[int, int, int, int] | None = None
        self._scale = 1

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
        """Detect, decode and refine the markers of interest in ``image`` (grey or BGR uint8)."""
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
        return self._refine(gray, found, scale)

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
                if res is not None:
                    cd, ci, rms = res
                    if np.max(np.linalg.norm(cd - c, axis=1)) < search:
                        out.append(MarkerDetection(i, cd, ci, rms))
                        continue
            ideal = self.camera.undistort_points(c) if self.camera is not None else c.copy()
            out.append(MarkerDetection(i, c, ideal))
        return out
