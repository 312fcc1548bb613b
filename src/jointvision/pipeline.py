"""The pipeline: source -> detector -> estimator -> rows for the sinks. The only module that knows all."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

import numpy as np

from .camera import CameraModel
from .detect import DetectorSettings, MarkerDetection, MarkerDetector
from .errors import CalibrationError, ConfigError
from .geometry import invert_transform, rotation_angle_deg
from .joint import (
    STATUS_BAD_FRAME,
    EstimatorSettings,
    HingeResult,
    JointEstimate,
    JointEstimator,
    JointModel,
    ZeroResult,
    fit_hinge,
    measure_zero,
)
from .markers import load_dictionary
from .pose import estimate_marker_pose
from .sources import Frame, FrameSource


@dataclass
class Tracker:
    """Detector and estimator for one camera and joint; adapts to the frame size of the first image."""

    model: JointModel
    camera: CameraModel
    detector_settings: DetectorSettings | None = None
    estimator_settings: EstimatorSettings | None = None

    def __post_init__(self) -> None:
        self.dictionary = load_dictionary(self.model.dictionary)
        self.dictionary.check_id(self.model.proximal_id, "proximal")
        self.dictionary.check_id(self.model.distal_id, "distal")
        self._size: tuple[int, int] | None = None

    def _setup(self, width: int, height: int) -> None:
        cam = self.camera.for_image(width, height)
        self.detector = MarkerDetector(
            self.dictionary, (self.model.proximal_id, self.model.distal_id), cam, self.detector_settings
        )
        self.estimator = JointEstimator(self.model, cam.K, self.estimator_settings)
        self._size = (width, height)

    def detect(self, image: np.ndarray) -> list[MarkerDetection]:
        """The joint's markers in ``image`` (the detector and estimator follow the image size)."""
        h, w = image.shape[:2]
        if self._size != (w, h):
            self._setup(w, h)
        return self.detector.detect(image)

    def process(self, image: np.ndarray, t_s: float | None) -> JointEstimate:
        detections = self.detect(image)  # first: it sets the estimator up for this image size
        return self.estimator.estimate(detections, t_s)


def row_for(frame: Frame, est: JointEstimate | None, proc_ms: float, model: JointModel) -> dict[str, object]:
    row: dict[str, object] = {"frame": frame.index, "file": frame.file, "t_s": frame.t_s, "proc_ms": proc_ms}
    if frame.truth_deg is not None:
        row["true_angle_deg"] = frame.truth_deg
    if est is None:
        row["status"] = STATUS_BAD_FRAME
        row["error"] = frame.error
        return row
    sides = {d.marker_id: d.side_px for d in est.detections}
    row.update(
        angle_deg=est.angle_deg if est.has_angle else None,
        status=est.status,
        sigma_deg=est.sigma_deg,
        reproj_error_px=est.reproj_px,
        swing_deg=est.swing_deg,
        ambiguity=est.ambiguity,
        alt_angle_deg=est.alt_angle_deg,
        proximal_side_px=sides.get(model.proximal_id),
        distal_side_px=sides.get(model.distal_id),
    )
    return row


def track(
    source: FrameSource, tracker: Tracker, now: Callable[[], float] = time.perf_counter
) -> Iterator[tuple[Frame, JointEstimate | None, dict[str, object]]]:
    """Process every frame of ``source`` in order; yields (frame, estimate or None, CSV row)."""
    for frame in source:
        t0 = now()
        est = None
        if frame.image is not None:
            try:
                est = tracker.process(frame.image, frame.t_s)
            except CalibrationError as exc:  # e.g. an image of another size than the camera's
                frame.error = str(exc)
        yield frame, est, row_for(frame, est, (now() - t0) * 1000.0, tracker.model)


def measure_zero_offset(
    source: FrameSource, tracker: Tracker, on_frame: Callable[[Frame, bool], None] | None = None
) -> ZeroResult:
    """Relative rotation prox_R_dist over all frames of ``source`` with the joint locked at 0 deg.

    Each frame offers up to four relative rotations (two planar solutions per marker). The robust average
    of every frame's best pair is refined by choosing, per frame, the pair closest to it, and averaging
    again (geodesic median, outliers dropped); the spread is the RMS distance to the result. With that
    zero, each frame is fitted again under the hinge model at 0 deg to locate the distal marker in the
    proximal frame (the median over frames is the rest offset).
    """
    pairs: list[list[np.ndarray]] = []
    kept: list[tuple[MarkerDetection, MarkerDetection]] = []
    total = 0
    m = tracker.model
    for frame in source:
        total += 1
        found = False
        if frame.image is not None:
            dets = {d.marker_id: d for d in tracker.detect(frame.image)}
            if m.proximal_id in dets and m.distal_id in dets:
                K = tracker.estimator.K
                pp = estimate_marker_pose(m.proximal_id, dets[m.proximal_id].corners_ideal_px, m.marker_mm, K)
                pd = estimate_marker_pose(m.distal_id, dets[m.distal_id].corners_ideal_px, m.marker_mm, K)
                cands = [sp.R.T @ sd.R for sp in pp.solutions for sd in pd.solutions]
                if cands:
                    pairs.append(cands)
                    kept.append((dets[m.proximal_id], dets[m.distal_id]))
                    found = True
        if on_frame is not None:
            on_frame(frame, found)
    if not pairs:
        raise ConfigError(f"none of the {total} frames showed both markers {m.proximal_id} and {m.distal_id}")
    first = measure_zero([c[0] for c in pairs], total)
    closest = [min(c, key=lambda R: rotation_angle_deg(first.prox_R_dist.T @ R)) for c in pairs]
    result = measure_zero(closest, total)
    zeroed = replace(m.with_zero(result.prox_R_dist, result.spread_deg, result.frames_used), limits_deg=(-5, 5))
    est = JointEstimator(zeroed, tracker.estimator.K, EstimatorSettings(hold_s=0.0))
    offsets = []
    for dp, dd in kept:
        e = est.estimate([dp, dd])
        if e.has_angle and e.status == "ok":
            offsets.append(invert_transform(e.cam_T_prox)[:3, :3] @ (e.cam_T_dist[:3, 3] - e.cam_T_prox[:3, 3]))
    if offsets:
        result.rest_offset_mm = np.median(np.array(offsets), axis=0)
    return result


def measure_hinge(
    source: FrameSource, tracker: Tracker, on_frame: Callable[[Frame, bool], None] | None = None,
    max_sigma_deg: float = 0.5,
) -> HingeResult:
    """Locate the hinge from a motion over a range of angles (the model's zero must be known).

    Every frame is tracked with the rotation-only hinge model; frames whose angle is well determined
    (``sigma_deg`` <= ``max_sigma_deg``) give the distal marker's position in the proximal frame, and the
    pin-joint geometry is fitted to those positions (``fit_hinge``).
    """
    base = replace(tracker.model, hinge_point_mm=None, rest_offset_mm=None, limits_deg=(-180.0, 180.0))
    plain = Tracker(base, tracker.camera, tracker.detector_settings, EstimatorSettings(hold_s=0.0))
    angles, offsets = [], []
    for frame, est, _ in track(source, plain):
        use = est is not None and est.status == "ok" and est.sigma_deg <= max_sigma_deg
        if use:
            angles.append(est.angle_deg)
            offsets.append(invert_transform(est.cam_T_prox)[:3, :3] @ (est.cam_T_dist[:3, 3] - est.cam_T_prox[:3, 3]))
        if on_frame is not None:
            on_frame(frame, use)
    return fit_hinge(np.array(angles), np.array(offsets), np.asarray(base.axis))
