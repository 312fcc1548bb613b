"""The pipeline: source -> detector -> estimator -> rows for the sinks. The only module that knows all stages."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .. import stopping
from ..camera.model import CameraModel
from ..errors import ConfigError
from ..filters import FilterOutput
from ..io.frame import Frame, decode_box_target
from ..io.jpeg import Box
from ..io.sinks import TrackRow
from ..joint.axis import AxisMonitor
from ..joint.chain import ChainEstimator, ChainModel
from ..joint.estimator import EstimatorSettings, JointEstimate, JointEstimator
from ..joint.model import JointModel
from ..joint.status import Status
from ..markers.detect import QUALITY_OK, DetectorSettings, MarkerDetection, MarkerDetector
from ..markers.dictionary import load_dictionary


class AngleFilter(Protocol):
    """What filters the angle over time (``filters.AngleKalman``, ``filters.OneEuro``)."""

    def step(self, t_s: float, angle_deg: float | None, sigma_deg: float = ...) -> FilterOutput: ...


@dataclass
class Tracker:
    """Detector and estimator for one camera and joint; adapts to the frame size of the first image.

    With ``watch_axis`` and no calibrated axis in the model, an ``AxisMonitor`` watches the estimates for the
    signature of a hinge axis off its nominal direction; its one warning goes to ``warnings``.
    """

    model: JointModel
    camera: CameraModel
    detector_settings: DetectorSettings | None = None
    estimator_settings: EstimatorSettings | None = None
    watch_axis: bool = True

    def __post_init__(self) -> None:
        self.dictionary = load_dictionary(self.model.dictionary)
        self.model.check_ids(self.dictionary)
        self._size: tuple[int, int] | None = None
        self.last_timing: dict[str, float] = {}
        self.warnings: list[str] = []
        self.monitor: AxisMonitor | None = None

    def _setup(self, width: int, height: int) -> None:
        cam = self.camera.for_image(width, height)
        # the edge model needs the markers' platforms: from the joint model unless the settings say
        settings = self.detector_settings or DetectorSettings(platform_margin=self.model.platform_margin)
        self.detector = MarkerDetector(self.dictionary, self.model.marker_ids, cam, settings)
        self.estimator = JointEstimator(self.model, cam.K, self.estimator_settings)
        self._size = (width, height)
        m = self.model
        if self.watch_axis and m.calibrated_axis is None and self.estimator.settings.constrained:
            self.monitor = AxisMonitor(np.asarray(m.axis), m.zero_R, m.marker_mm, m.proximal_id, m.distal_id)
        else:
            self.monitor = None

    def set_model(self, model: JointModel) -> None:
        """Use ``model`` from the next frame on (a zero recorded while tracking): the detector and estimator are
        set up again for it."""
        self.model = model
        self.__post_init__()

    def detect(self, image: np.ndarray, box: Box | None = None,
               complete: Callable[[], np.ndarray | None] | None = None) -> list[MarkerDetection]:
        """The joint's markers in ``image`` (the detector and estimator follow the image size); ``box`` and
        ``complete``: an image decoded only in a region (``MarkerDetector.detect``)."""
        h, w = image.shape[:2]
        if self._size != (w, h):
            self._setup(w, h)
        return self.detector.detect(image, box, complete)

    def box_needed(self, lead_frames: int = 1) -> Box | None:
        """The region of a frame ``lead_frames`` ahead that tracking will need (None: all of it)."""
        return self.detector.box_needed(lead_frames) if self._size is not None else None

    def process(self, image: np.ndarray, t_s: float | None, box: Box | None = None,
                complete: Callable[[], np.ndarray | None] | None = None) -> JointEstimate:
        """The estimate of one frame; ``last_timing`` then holds detect_ms, refine_ms and estimate_ms."""
        detections = self.detect(image, box, complete)  # first: it sets the estimator up for this image size
        t0 = time.perf_counter()
        est = self.estimator.estimate(detections, t_s)
        self.last_timing = {**self.detector.last_timing, "estimate_ms": (time.perf_counter() - t0) * 1e3}
        if self.monitor is not None:
            msg = self.monitor.update(est, self.estimator.K)
            if msg is not None:
                self.warnings.append(msg)
        return est


def row_for(frame: Frame, est: JointEstimate | None, proc_ms: float, model: JointModel,
            ready_s: float = float("nan")) -> TrackRow:
    """The CSV row of a frame: its estimate, or a ``bad_frame`` row with the reason. ``ready_s``: when the
    angle was ready (host monotonic clock, as ``Frame.arrival_s``). The row's ``capture_time_s`` is the frame's
    exposure (its arrival less a live camera's measured latency), ``arrival_time_s`` its arrival."""
    row = TrackRow(frame=frame.index, t_s=frame.t_s, status=Status.BAD_FRAME, file=frame.file, proc_ms=proc_ms,
                   true_angle_deg=frame.truth_deg, capture_time_s=frame.exposure_s, ready_time_s=ready_s,
                   latency_ms=(ready_s - frame.exposure_s) * 1e3, dropped_frames=frame.dropped,
                   arrival_time_s=frame.arrival_s)
    if est is None:
        row.error = frame.error
        return row
    sides = {d.marker_id: d.side_px for d in est.detections}
    blur = [d.blur_px for d in est.detections if math.isfinite(d.blur_px)]
    flags = [f"{model.role(d.marker_id)}:{d.quality}" for d in est.detections if d.quality != QUALITY_OK]
    row.blur_px = sum(blur) / len(blur) if blur else None  # (numpy's mean costs more for a few values)
    row.edge_quality = " ".join(flags) if flags else (QUALITY_OK if est.detections else "")
    row.status = est.status
    row.angle_deg = est.angle_deg if est.has_angle else None
    row.sigma_deg = est.sigma_deg
    row.reproj_error_px = est.reproj_px
    row.swing_deg = est.swing_deg
    row.ambiguity = est.ambiguity
    row.alt_angle_deg = est.alt_angle_deg
    row.proximal_side_px = sides.get(model.proximal_id)
    row.distal_side_px = sides.get(model.distal_id)
    row.markers_used = " ".join(str(i) for i in est.markers_used)
    return row


def apply_filter(row: TrackRow, angle_filter: AngleFilter) -> TrackRow:
    """The row with the filtered angle: ``angle_deg`` and ``sigma_deg`` become the filter's, the per-frame angle
    moves to ``angle_raw_deg``; a frame without a measurement is ``coasting`` (predicted) or ``stale``."""
    out = angle_filter.step(row.t_s, row.angle_deg, row.sigma_deg)
    row.angle_raw_deg, row.status_raw = row.angle_deg, str(row.status)
    row.rate_deg_s = out.rate_deg_s
    row.filter = "stale" if out.stale else "outlier" if out.outlier else "coasting" if out.coasting else "accepted"
    if out.stale:
        row.angle_deg, row.sigma_deg = None, out.sigma_deg
        if row.status != Status.BAD_FRAME:
            row.status = Status.STALE
        return row
    row.angle_deg, row.sigma_deg = out.angle_deg, out.sigma_deg
    if out.coasting and row.status != Status.BAD_FRAME:
        row.status = Status.COASTING
    return row


def _process(tracker: Tracker | ChainTracker, frame: Frame):  # noqa: ANN202
    """The tracker's result for a frame: None without an image, or for an image of another size than the
    camera's (the frame's ``error`` then says why)."""
    if frame.image is None:
        return None
    try:
        if frame.box is not None and isinstance(tracker, Tracker):  # a region only (``partial_decode``)
            return tracker.process(frame.image, frame.t_s, frame.box, frame.complete)
        image = frame.image if frame.box is None else frame.complete()
        return tracker.process(frame.image if image is None else image, frame.t_s)
    except ConfigError as exc:
        frame.error = str(exc)
        return None


#: how many frames a file's decoders work ahead of tracking (``Prefetch``'s queue and the JPEG decoders'); a
#: source that decodes fewer ahead says so in ``decode_lead_frames`` (a live camera: 1)
DECODE_LEAD_FRAMES = 8
#: frames decoded whole after one that had to be decoded again in full (the markers were not in its region):
#: motion the region did not foresee costs a second decoding at most once in this many frames
PARTIAL_BACKOFF_FRAMES = 30


def track(
    source: Iterable[Frame], tracker: Tracker, now: Callable[[], float] = time.monotonic,
    angle_filter: AngleFilter | None = None, on_warning: Callable[[str], None] | None = None,
    partial_decode: bool = False,
) -> Iterator[tuple[Frame, JointEstimate | None, TrackRow]]:
    """Process every frame of ``source`` in order; yields (frame, estimate or None, row). ``now`` is the clock
    of the frames' ``arrival_s`` (host monotonic); ``angle_filter`` (``filters``) smooths the angle over time.
    Warnings of the tracker (a hinge axis that looks off) go to ``on_warning`` as they arise.

    ``partial_decode``: a source that can (MJPEG and other video files, cameras) decodes only the region of its
    frames the tracked markers need (``Frame.box``; the frames yielded are then not whole images): for runs
    where nothing else looks at the images.

    A frame whose size does not fit the camera (a resolution change mid-stream) is flagged ``bad_frame``.

    A stop signal (``stopping``) that arrives while a frame is processed or its row is consumed is raised
    between frames, as ``stopping.Stopped``."""
    with stopping.checked():
        yield from _track(source, tracker, now, angle_filter, on_warning, partial_decode)


def _track(
    source: Iterable[Frame], tracker: Tracker, now: Callable[[], float], angle_filter: AngleFilter | None,
    on_warning: Callable[[str], None] | None, partial_decode: bool,
) -> Iterator[tuple[Frame, JointEstimate | None, TrackRow]]:
    target = decode_box_target(source) if partial_decode else None
    lead = getattr(target, "decode_lead_frames", DECODE_LEAD_FRAMES)
    backoff = 0
    for frame in source:
        stopping.check()
        t0 = now()
        partial = frame.box is not None
        est = _process(tracker, frame)
        if target is not None:
            if partial and frame.box is None:  # decoded again in full: whole frames for a while
                backoff = PARTIAL_BACKOFF_FRAMES
            target.decode_box = None if backoff else tracker.box_needed(lead)  # type: ignore[attr-defined]
            backoff = max(backoff - 1, 0)
        if on_warning is not None:
            while tracker.warnings:
                on_warning(tracker.warnings.pop(0))
        row = row_for(frame, est, 0.0, tracker.model)
        if angle_filter is not None:
            row = apply_filter(row, angle_filter)
        t1 = now()
        row.proc_ms, row.ready_time_s, row.latency_ms = (t1 - t0) * 1e3, t1, (t1 - frame.exposure_s) * 1e3
        yield frame, est, row
    if target is not None:
        target.decode_box = None  # type: ignore[attr-defined]
    if tracker.monitor is not None:  # a check still running when the frames ended
        message = tracker.monitor.finish()
        if message is not None:
            tracker.warnings.append(message)
    if on_warning is not None:
        while tracker.warnings:
            on_warning(tracker.warnings.pop(0))


@dataclass
class ChainTracker:
    """Detector and estimators of a chain of joints (``joint.chain``) for one camera; adapts to the frame size
    of the first image. Every marker of the chain is searched for once per frame."""

    chain: ChainModel
    camera: CameraModel
    detector_settings: DetectorSettings | None = None
    estimator_settings: EstimatorSettings | None = None

    def __post_init__(self) -> None:
        first = self.chain.joints[0]
        self.dictionary = load_dictionary(first.dictionary)
        for name, joint in zip(self.chain.names, self.chain.joints, strict=True):
            joint.check_ids(self.dictionary, name)
        self._size: tuple[int, int] | None = None
        self.last_timing: dict[str, float] = {}

    def process(self, image: np.ndarray, t_s: float | None) -> list[JointEstimate]:
        """Every joint's estimate of one frame, from the base to the tip."""
        h, w = image.shape[:2]
        if self._size != (w, h):
            cam = self.camera.for_image(w, h)
            settings = self.detector_settings or DetectorSettings(platform_margin=self.chain.joints[0].platform_margin)
            self.detector = MarkerDetector(self.dictionary, self.chain.marker_ids, cam, settings)
            self.estimator = ChainEstimator(self.chain, cam.K, self.estimator_settings)
            self._size = (w, h)
        detections = self.detector.detect(image)
        t0 = time.perf_counter()
        ests = self.estimator.estimate(detections, t_s)
        self.last_timing = {**self.detector.last_timing, "estimate_ms": (time.perf_counter() - t0) * 1e3}
        return ests


def track_chain(
    source: Iterable[Frame], tracker: ChainTracker, now: Callable[[], float] = time.monotonic,
    angle_filters: list[AngleFilter] | None = None,
) -> Iterator[tuple[Frame, list[JointEstimate] | None, list[TrackRow]]]:
    """``track`` for a chain: yields (frame, every joint's estimate or None, every joint's row); each joint's
    angle through its own filter when ``angle_filters`` are given (one per joint); stop signals as in ``track``."""
    with stopping.checked():
        yield from _track_chain(source, tracker, now, angle_filters)


def _track_chain(
    source: Iterable[Frame], tracker: ChainTracker, now: Callable[[], float], angle_filters: list[AngleFilter] | None,
) -> Iterator[tuple[Frame, list[JointEstimate] | None, list[TrackRow]]]:
    chain = tracker.chain
    for frame in source:
        stopping.check()
        t0 = now()
        ests = _process(tracker, frame)
        rows = []
        for k, joint in enumerate(chain.joints):
            row = row_for(frame, None if ests is None else ests[k], 0.0, joint)
            row.true_angle_deg = None if frame.truth_chain_deg is None else frame.truth_chain_deg[k]
            if angle_filters is not None:
                row = apply_filter(row, angle_filters[k])
            rows.append(row)
        t1 = now()
        for row in rows:
            row.proc_ms, row.ready_time_s, row.latency_ms = (t1 - t0) * 1e3, t1, (t1 - frame.exposure_s) * 1e3
        yield frame, ests, rows


class FirstFrameChecked:
    """The frames of ``source``; the first readable one must fit the camera (ConfigError before any output)."""

    def __init__(self, source: Iterable[Frame], camera: CameraModel) -> None:
        self.source, self.camera = source, camera

    def __iter__(self) -> Iterator[Frame]:
        checked = False
        for frame in self.source:
            if not checked and frame.image is not None:
                h, w = frame.image.shape[:2]
                self.camera.check_image(w, h)
                checked = True
            yield frame
