"""Marker detection: OpenCV's ArucoDetector finds and decodes the markers (searching first around the last
frame's markers), then the corners are refined at sub-pixel precision. While the markers are tracked, most
frames need no search: their refinement starts from the last frame's corners moved at their velocity.

The edge points come from a fit of the blurred edge profile with its neighbouring edges and a smooth
background (``refine="model"``, ``markers.edge_model``), which neither defocus nor uneven light moves, or from
the centroid of the profile's derivative (``refine="lines"``, ``markers.edges``: faster, biased by blur
reaching the platform's edge and by brightness gradients); lines fitted to them per side in the ideal
(undistorted) image are intersected."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..errors import ConfigError
from .dictionary import MarkerDictionary
from .edge_model import (
    EdgeRefinement,
    MarkerLayout,
    compile_kernels,
    mean_side_px,
    refine_markers_model,
    side_lengths_px,
)
from .edges import refine_corners_lines

if TYPE_CHECKING:
    from ..camera.model import CameraModel

REFINE_METHODS = ("model", "lines", "subpix", "none")
#: MarkerDetection.quality: corners from the edge model on every side; a side with too few profiles that
#: fit the model (kept at the detector's line); corners not refined (the detector's own)
QUALITY_OK = "ok"
QUALITY_WEAK_SIDE = "weak_side"
QUALITY_UNREFINED = "unrefined"
QUALITY_FALLBACK = "fallback"  # the edge model did not fit: corners from the edge-centroid lines


@dataclass(frozen=True)
class MarkerDetection:
    """One decoded marker.

    corners_px : array, shape (4, 2), distorted image pixels, OpenCV order (top-left, top-right,
        bottom-right, bottom-left of the marker image)
    corners_ideal_px : array, shape (4, 2), the same corners in the ideal (undistorted) pinhole image
    edge_rms_px : RMS distance of the edge points to their fitted lines (NaN without line refinement)
    blur_px : estimated blur of the marker's edges, Gaussian sigma of the point-spread function in px (NaN
        unless refined with the edge model)
    corner_sigma_px : 1-sigma uncertainty of a corner coordinate from the edge fits (NaN when not known)
    quality : QUALITY_OK, QUALITY_WEAK_SIDE (``weak_sides`` lists them), QUALITY_FALLBACK (the edge model
        did not fit; the edge-centroid lines were used) or QUALITY_UNREFINED
    """

    marker_id: int
    corners_px: np.ndarray
    corners_ideal_px: np.ndarray
    edge_rms_px: float = float("nan")
    blur_px: float = float("nan")
    corner_sigma_px: float = float("nan")
    quality: str = QUALITY_OK
    weak_sides: tuple[int, ...] = ()

    @property
    def side_px(self) -> float:
        """Mean side length in pixels."""
        return mean_side_px(self.corners_px)


@dataclass
class DetectorSettings:
    """Detector tuning. ``refine``: 'model' (edge-model fit, most accurate, robust to blur and uneven
    light), 'lines' (edge-centroid line fit), 'subpix' or 'none'. ``platform_margin``: the white margin of
    the marker's platform beyond the marker, in marker sides (1/9: 9 mm markers on 11 mm platforms, as
    'jointvision markers' prints them; None when the platform's edge is not within a few pixels of the
    marker, e.g. a marker on a large sheet). ``platform_tolerance``: how far off (relative) a side's margin
    may be (0: as given, the most precise under strong blur; e.g. 0.3 for platforms cut by hand: each side's
    platform edge is then located too). ``predict_frames``: while every marker is tracked, this many frames
    in a row are refined from the corners the last two frames' motion predicts, without the detector's search
    (which takes the next frame, and any frame whose refinement does not fit; 0: a search every frame)."""

    refine: str = "model"
    roi_tracking: bool = True
    roi_margin: float = 1.5  # ROI half-size in multiples of the markers' bounding box half-size
    # with some markers missing (hidden), a reduced search of the whole frame that finds all the others is
    # taken for this many frames before the full-resolution search looks for the missing ones again
    missing_search_frames: int = 10
    predict_frames: int = 4
    edge_search_px: float = 3.0
    platform_margin: float | None = 1.0 / 9.0
    platform_tolerance: float = 0.0
    aruco_params: dict[str, float] = field(default_factory=dict)


#: the adaptive threshold's window (px) of the quick search in the tracked region
FAST_THRESHOLD_WINDOW_PX = 7
#: pixels decoded beyond the region the tracked markers are expected to need, on every side
#: (``MarkerDetector.box_needed``)
BOX_SPARE_PX = 32
#: a marker refined from predicted corners is taken where its edge RMS grew no more than this factor and slack
#: (px) and no side changed by more than this share since the last frame
PREDICT_RMS_GROWTH = 3.0
PREDICT_RMS_SLACK_PX = 0.05
PREDICT_SIDE_CHANGE = 0.05
#: a frame searched before any marker was seen is first reduced 4 or 2 times where that leaves this many rows
COLD_SEARCH_MIN_PX = 480

#: an edge-model fit is not trusted when this many sides are weak, or its blur is below this (px): the model of a
#: blurred step does not describe the edges (sharpened images overshoot)
MODEL_MAX_WEAK_SIDES = 2
MODEL_MIN_BLUR_PX = 0.25


def _model_misfit(det: MarkerDetection) -> bool:
    return len(det.weak_sides) > MODEL_MAX_WEAK_SIDES or not det.blur_px >= MODEL_MIN_BLUR_PX


def _reduction(found: dict[int, np.ndarray]) -> int:
    """How many times a frame can be reduced for these markers' search: large markers are found as well, and
    much faster, in a reduced image (the edge fit restores precision)."""
    side = min(min(side_lengths_px(c)) for c in found.values())
    return 4 if side >= 256 else 2 if side >= 128 else 1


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
        if self.settings.refine == "model":
            compile_kernels()
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = (
            cv2.aruco.CORNER_REFINE_SUBPIX if self.settings.refine == "subpix" else cv2.aruco.CORNER_REFINE_NONE
        )
        for name, value in self.settings.aruco_params.items():
            setattr(params, name, type(getattr(params, name))(value))
        self._detector = cv2.aruco.ArucoDetector(dictionary.dictionary, params)
        # in the tracked region one adaptive threshold (instead of three) finds the markers seen a frame ago,
        # in less than half the time; the full detector takes over where it does not
        self._fast = self._detector
        if not {"adaptiveThreshWinSizeMin", "adaptiveThreshWinSizeMax"} & set(self.settings.aruco_params):
            fast = cv2.aruco.DetectorParameters()
            fast.cornerRefinementMethod = params.cornerRefinementMethod
            for name, value in self.settings.aruco_params.items():
                setattr(fast, name, type(getattr(fast, name))(value))
            fast.adaptiveThreshWinSizeMin = fast.adaptiveThreshWinSizeMax = FAST_THRESHOLD_WINDOW_PX
            self._fast = cv2.aruco.ArucoDetector(dictionary.dictionary, fast)
        self._roi: tuple[int, int, int, int] | None = None
        self._scale: int | None = None  # the reduction the markers were last found at (None: never found)
        self._seen_full: set[int] | None = None  # what the last full-resolution search with some missing found
        self._partial = 0  # frames since then
        self._needed: np.ndarray | None = None  # the region (x0, y0, x1, y1) the last frame's search and
        # refinement needed, and how far each of its sides moved outwards from frame to frame (px)
        self._growth: deque[np.ndarray] = deque(maxlen=4)
        self._size: tuple[int, int] = (0, 0)  # the last frame's (width, height)
        self._fits: list[dict[int, MarkerDetection]] = []  # the last two frames' markers (every one fitted)
        self._predicted = 0  # frames in a row refined from predicted corners
        self.last_timing: dict[str, float] = {}

    def reset(self) -> None:
        """Forget the tracked region (e.g. after a jump in the video)."""
        self._roi = None
        self._needed = None
        self._growth.clear()
        self._fits.clear()

    def box_needed(self, lead_frames: int = 1) -> tuple[int, int, int, int] | None:
        """The region (x0, y0, x1, y1) of a frame ``lead_frames`` ahead that the tracked markers' search and
        refinement will need (their recent motion included, with room to spare), or None when the whole frame
        will be searched. A frame decoded only there (``detect``'s ``box``) is decoded in full where the
        markers are not all in it."""
        if self._roi is None or self._needed is None:
            return None
        grow = np.max(self._growth, axis=0) if self._growth else np.zeros(4)
        reach = (max(lead_frames, 1) + 1) * grow + BOX_SPARE_PX
        w, h = self._size
        x0, y0 = np.maximum(np.floor(self._needed[:2] - reach[:2]), 0).astype(int)
        x1, y1 = np.minimum(np.ceil(self._needed[2:] + reach[2:]), (w, h)).astype(int)
        return int(x0), int(y0), int(x1), int(y1)

    def _reach(self, found: dict[int, np.ndarray], scale: int) -> np.ndarray:
        """The region (x0, y0, x1, y1) the refinement of ``found`` reads (``_refine_model``'s crop, at twice the
        search)."""
        sides = {i: max(side_lengths_px(c)) for i, c in found.items()}
        search = max(self.settings.edge_search_px, 1.5 * scale + 1.0, max(sides.values(), default=0.0) / 32.0)
        pad = {i: 2.0 * search + 0.35 * sides[i] + 12.0 for i in found}
        lo = np.min([c.min(0) - pad[i] for i, c in found.items()], axis=0)
        hi = np.max([c.max(0) + pad[i] for i, c in found.items()], axis=0)
        return np.concatenate([lo, hi])

    def _within(self, region: np.ndarray | tuple[int, int, int, int], box: tuple[int, int, int, int]) -> bool:
        """Whether ``region`` (x0, y0, x1, y1), as far as it lies in the frame, lies in ``box``."""
        w, h = self._size
        return (max(region[0], 0) >= box[0] and max(region[1], 0) >= box[1] and min(region[2], w) <= box[2]
                and min(region[3], h) <= box[3])

    def _raw_detect(self, gray: np.ndarray, x0: int = 0, y0: int = 0, scale: int = 1,
                    fast: bool = False) -> dict[int, np.ndarray]:
        """Detect in ``gray`` (a crop at (x0, y0) of the frame), on an image reduced ``scale`` (1, 2 or 4) times;
        ``fast``: with one adaptive threshold."""
        factor = scale
        while scale > 1:  # halvings: OpenCV's area reduction by exactly 2 is many times faster than by 3 or 4
            h, w = gray.shape[0] // 2 * 2, gray.shape[1] // 2 * 2
            gray = cv2.resize(gray[:h, :w], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
            scale //= 2
        corners, ids, _ = (self._fast if fast else self._detector).detectMarkers(gray)
        found: dict[int, np.ndarray] = {}
        if ids is None:
            return found
        for c, i in zip(corners, ids.reshape(-1), strict=True):
            i = int(i)
            if self.ids is not None and i not in self.ids:
                continue
            c = (c.reshape(4, 2).astype(np.float64) + 0.5) * factor - 0.5 + (x0, y0)
            if i in found:  # duplicate id: keep the larger
                if cv2.contourArea(c.astype(np.float32)) <= cv2.contourArea(found[i].astype(np.float32)):
                    continue
            found[i] = c
        return found

    def detect(self, image: np.ndarray, box: tuple[int, int, int, int] | None = None,
               complete: Callable[[], np.ndarray | None] | None = None) -> list[MarkerDetection]:
        """Detect, decode and refine the markers of interest in ``image`` (grey or BGR uint8).

        ``box``: only this region (x0, y0, x1, y1) of ``image`` is decoded (``io.frame.Frame.box``); where the
        tracked markers are not all found within it, ``complete()`` gives the whole image (None: it cannot),
        searched as any other frame.
        ``last_timing`` then holds the time the search (``detect_ms``) and the refinement (``refine_ms``) took."""
        t0 = time.perf_counter()
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        h, w = gray.shape
        self._size = (w, h)
        partial = box is not None and complete is not None and box != (0, 0, w, h)

        def whole(gray: np.ndarray) -> np.ndarray:
            full = complete() if complete is not None else None
            if full is None or full.shape[:2] != gray.shape:
                return gray  # the rest does not decode: what was decoded is searched
            return full if full.ndim == 2 else cv2.cvtColor(full, cv2.COLOR_BGR2GRAY)

        predicted = self._prediction(w, h)
        if predicted is not None:  # the markers where their motion takes them, refined without a search
            if partial and not self._within(self._reach(predicted, self._scale), box):  # type: ignore[arg-type]
                gray, partial = whole(gray), False
            t1 = time.perf_counter()
            out = self._refine(gray, predicted, self._scale)  # type: ignore[arg-type]
            if len(out) == len(predicted) and all(self._fits_as_before(d) for d in out):
                self._predicted += 1
                self._after_refine({d.marker_id: d.corners_px for d in out}, out, w, h)
                self.last_timing = {"detect_ms": (t1 - t0) * 1e3, "refine_ms": (time.perf_counter() - t1) * 1e3}
                return out
        self._predicted = 0
        found: dict[int, np.ndarray] = {}
        if self._scale is None:  # nothing seen yet: large markers are found much faster in a reduced frame
            reduced = [s for s in (4, 2) if min(h, w) >= COLD_SEARCH_MIN_PX * s]
        else:
            reduced = [self._scale] if self._scale > 1 else []
        scale = 1
        if self.settings.roi_tracking and self._roi is not None and self._scale is not None:
            scale = self._scale
            if partial and not self._within(self._roi, box):  # type: ignore[arg-type]
                gray, partial = whole(gray), False
            found = self._search_region(gray, scale)
            if partial and (not found or not self._within(self._reach(found, scale), box)):  # type: ignore[arg-type]
                gray, partial = whole(gray), False
                if not found:  # the region failed: search it again in the whole image
                    found = self._search_region(gray, scale)
        elif partial:
            gray, partial = whole(gray), False
        seen: dict[int, np.ndarray] = {}  # every marker, found reduced but smaller than that reduction allows
        for scale in reduced if not found else []:  # lost the region: the whole frame, still reduced
            found = self._raw_detect(gray, 0, 0, scale)
            complete = self.ids is None or set(found) == self.ids
            # markers hidden for a while: what the last full-resolution search found is enough, for a few frames
            known = (self._seen_full is not None and self._partial < self.settings.missing_search_frames
                     and set(found) >= self._seen_full)
            if found and (complete or known) and _reduction(found) >= scale:  # as large as tracking reduces them
                self._partial += 1
                break
            if found and complete and self.ids is not None and not seen:
                seen = found
            found = {}
        if not found and seen:  # searched at full resolution around them only (most of the frame is not)
            x0, y0, x1, y1 = self._region(seen, w, h)
            found = self._raw_detect(gray[y0:y1, x0:x1], x0, y0)
            if set(found) == set(seen):
                scale, self._seen_full, self._partial = 1, None, 0
            else:
                found = {}
        if not found:
            scale = 1
            found = self._raw_detect(gray)
            complete = self.ids is None or set(found) == self.ids
            self._seen_full, self._partial = (None if complete or not found else set(found)), 0
        t1 = time.perf_counter()
        out = self._refine(gray, found, scale)
        self._after_refine(found, out, w, h)
        self.last_timing = {"detect_ms": (t1 - t0) * 1e3, "refine_ms": (time.perf_counter() - t1) * 1e3}
        return out

    def _after_refine(self, found: dict[int, np.ndarray], out: list[MarkerDetection], w: int, h: int) -> None:
        """The tracked region and the region needed from the corners ``found`` (as searched or as refined), and
        the refined markers kept for the next frame's prediction where every marker was fitted."""
        if not self.settings.roi_tracking:
            return
        self._update_roi(found, w, h)
        self._track_needed(found)
        if self._roi is not None and out and all(d.quality == QUALITY_OK for d in out):
            self._fits = [*self._fits[-1:], {d.marker_id: d for d in out}]
        else:
            self._fits.clear()

    def _fits_as_before(self, det: MarkerDetection) -> bool:
        """A marker refined from predicted corners is taken where its fit is as good and its shape as the last
        frame's: something covering part of it (the detector would not decode it) moves an edge and spoils
        the fit."""
        last = self._fits[-1].get(det.marker_id) if self._fits else None
        if det.quality != QUALITY_OK or last is None:
            return False
        if not det.edge_rms_px <= PREDICT_RMS_GROWTH * last.edge_rms_px + PREDICT_RMS_SLACK_PX:
            return False
        now, before = side_lengths_px(det.corners_px), side_lengths_px(last.corners_px)
        return all(abs(a - b) <= PREDICT_SIDE_CHANGE * b for a, b in zip(now, before, strict=True))

    def _prediction(self, w: int, h: int) -> dict[int, np.ndarray] | None:
        """Every marker's corners where the last two frames' motion takes them (None: the detector searches,
        also where a marker moved more than a tenth of its side in a frame, or would come near the frame's
        edge)."""
        if (not self.settings.roi_tracking or self._predicted >= self.settings.predict_frames or self.ids is None
                or self._roi is None or self._scale is None or not self._fits or set(self._fits[-1]) != self.ids):
            return None
        last = self._fits[-1]
        prev = self._fits[0] if len(self._fits) == 2 and set(self._fits[0]) == self.ids else last
        out = {}
        for i, d in last.items():
            c = d.corners_px
            side = mean_side_px(c)
            step = c - prev[i].corners_px
            pad = 0.35 * side + 2.0 * self.settings.edge_search_px + 3.0 * self._scale + 8.0
            q = c + step
            if (np.abs(step).max() > 0.1 * side or q.min() < pad or q[:, 0].max() > w - 1 - pad
                    or q[:, 1].max() > h - 1 - pad):
                return None
            out[i] = q
        return out

    def _search_region(self, gray: np.ndarray, scale: int) -> dict[int, np.ndarray]:
        """All the markers of interest in the tracked region, or none: with one adaptive threshold first, the
        full detector where that finds less."""
        x0, y0, x1, y1 = self._roi  # type: ignore[misc]
        for fast in (True, False):
            found = self._raw_detect(gray[y0:y1, x0:x1], x0, y0, scale, fast)
            if found and (self.ids is None or set(found) == self.ids):
                return found
        return {}

    def _update_roi(self, found: dict[int, np.ndarray], w: int, h: int) -> None:
        if not found or (self.ids is not None and set(found) != self.ids):
            self._roi = None
            return
        self._scale = _reduction(found)
        self._roi = self._region(found, w, h)

    def _region(self, found: dict[int, np.ndarray], w: int, h: int) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1): the markers' bounding box grown ``roi_margin`` times and by 20 px, in the frame."""
        pts = np.vstack(list(found.values()))
        lo, hi = pts.min(0), pts.max(0)
        c, half = (lo + hi) / 2, (hi - lo) / 2 * self.settings.roi_margin + 20
        x0, y0 = np.maximum(np.floor(c - half), 0).astype(int)
        x1, y1 = np.minimum(np.ceil(c + half), (w, h)).astype(int)
        return int(x0), int(y0), int(x1), int(y1)

    def _track_needed(self, found: dict[int, np.ndarray]) -> None:
        """The region the next frame's search and refinement will read (at the reduction ``_update_roi`` set for
        them), and how far each of its sides moved outwards."""
        if self._roi is None or self._scale is None:
            self._needed = None
            self._growth.clear()
            return
        reach = self._reach(found, self._scale)
        roi = np.asarray(self._roi, np.float64)
        needed = np.concatenate([np.minimum(roi[:2], reach[:2]), np.maximum(roi[2:], reach[2:])])
        if self._needed is not None:
            self._growth.append(np.maximum((needed - self._needed) * (-1, -1, 1, 1), 0.0))
        self._needed = needed

    def _refine(self, gray: np.ndarray, found: dict[int, np.ndarray], scale: int = 1) -> list[MarkerDetection]:
        out = []
        h, w = gray.shape
        search = max(self.settings.edge_search_px, 1.5 * scale + 1.0)  # corners from a reduced image are coarser
        method = self.settings.refine
        model = self._refine_model(gray, found, search) if method == "model" else {}
        for i, c in sorted(found.items()):
            if i in model and not _model_misfit(model[i]):
                out.append(model[i])
                continue
            # where the edge model does not describe the marker's edges (a camera that sharpens its images
            # leaves no blurred step: sides without usable profiles, no blur), the edge-centroid lines are the
            # better corners; a side or two spoilt by saturation stays flagged
            if method in ("lines", "model"):
                # work on a float copy of the marker's neighbourhood only (cheap on large frames)
                pad = int(np.ceil(search)) + 8
                x0, y0 = np.maximum(np.floor(c.min(0)).astype(int) - pad, 0)
                x1, y1 = np.minimum(np.ceil(c.max(0)).astype(int) + pad + 1, (w, h))
                crop = gray[y0:y1, x0:x1].astype(np.float32)
                res = refine_corners_lines(crop, c, self.camera, search, origin=(x0, y0))
                if res is not None and np.all(np.isfinite(res[0])) and np.all(np.isfinite(res[1])):
                    cd, ci, rms = res
                    if np.max(np.linalg.norm(cd - c, axis=1)) < search:
                        quality = QUALITY_FALLBACK if method == "model" else QUALITY_OK
                        out.append(MarkerDetection(i, cd, ci, rms, quality=quality))
                        continue
            ideal = self.camera.undistort_points(c) if self.camera is not None else c.copy()
            if np.all(np.isfinite(ideal)):  # a lens model that cannot undo its distortion here: no corners
                quality = QUALITY_UNREFINED if method in ("lines", "model") else QUALITY_OK
                out.append(MarkerDetection(i, c, ideal, quality=quality))
        return out

    def _refine_model(
        self, gray: np.ndarray, found: dict[int, np.ndarray], search: float
    ) -> dict[int, MarkerDetection]:
        """Edge-model refinement of all markers at once, on a crop reaching a third of a side beyond each (the
        platform's edge and what lies behind it). Under strong blur the detector's corners can be farther
        off than ``search``: a marker not refined is tried once more with twice the search range."""
        layout = MarkerLayout(1.0 / (self.dictionary.bits + 2), self.settings.platform_margin,
                              self.settings.platform_tolerance)
        done: dict[int, MarkerDetection] = {}
        todo = dict(found)
        # the detector's corners are off by up to about the blur, which a large marker tolerates more of
        sides = [mean_side_px(c) for c in found.values()]
        search = max(search, max(sides, default=0.0) / 32.0)
        for reach in (search, 2.0 * search):
            if not todo:
                break
            # markers of about one size are fitted together (they share the profiles' layout)
            size = {i: mean_side_px(c) for i, c in todo.items()}
            batches: list[list[int]] = []
            for i in sorted(todo, key=size.__getitem__):
                if batches and size[i] <= 2.0 * size[batches[-1][0]]:
                    batches[-1].append(i)
                else:
                    batches.append([i])
            fits: list[EdgeRefinement | None] = []
            for batch in batches:
                got = self._model_fits(gray, [todo[i] for i in batch], reach, layout)
                if len(batch) > 1:  # one marker the model cannot fit can spoil the others': those alone again
                    for k, fit in enumerate(got):
                        if fit is None or len(fit.weak_sides) > MODEL_MAX_WEAK_SIDES:
                            got[k] = self._model_fits(gray, [todo[batch[k]]], reach, layout)[0]
                fits += got
            for i, fit in zip([i for b in batches for i in b], fits, strict=True):
                if fit is None or not np.isfinite(fit.corners_px).all() or not np.isfinite(fit.corners_ideal_px).all():
                    continue
                # the fit may follow an edge a little beyond the search range (by its blur)
                moved = np.max(np.linalg.norm(fit.corners_px - todo[i], axis=1))
                if moved < reach + 2.0 * fit.blur_px:
                    quality = QUALITY_WEAK_SIDE if fit.weak_sides else QUALITY_OK
                    done[i] = MarkerDetection(i, fit.corners_px, fit.corners_ideal_px, fit.edge_rms_px, fit.blur_px,
                                              fit.corner_sigma_px, quality, fit.weak_sides)
                    del todo[i]
        return done

    def _model_fits(self, gray: np.ndarray, corners: list[np.ndarray], search: float,
                    layout: MarkerLayout) -> list[EdgeRefinement | None]:
        h, w = gray.shape
        lo, hi = np.array([w, h]), np.array([0, 0])
        for c in corners:
            side = max(side_lengths_px(c))
            pad = int(np.ceil(search + 0.35 * side)) + 3
            lo = np.minimum(lo, np.floor(c.min(0)).astype(int) - pad)
            hi = np.maximum(hi, np.ceil(c.max(0)).astype(int) + pad + 1)
        x0, y0 = np.maximum(lo, 0)
        x1, y1 = np.minimum(hi, (w, h))
        return refine_markers_model(gray[y0:y1, x0:x1], corners, self.camera, layout, search, origin=(int(x0), int(y0)))
