"""Setting the joint up over tracked frames: the zero offset (joint locked at 0 deg), the hinge (a motion over
the range) and the links' further markers, each measured over many frames, with the rules that decide what is
kept (the hinge point only where the pin model fits)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace

import numpy as np

from ..camera.model import CameraModel
from ..errors import MeasurementError
from ..geometry import invert_transform, rotation_angle_deg
from ..io.frame import Frame
from ..joint.axis import fit_axis, observe
from ..joint.estimator import EstimatorSettings, JointEstimator
from ..joint.markerset import MarkerSetCalibration, learn_link_markers
from ..joint.model import JointModel
from ..joint.setup import PIN_MAX_RMS_MM, HingeCalibration, ZeroResult, fit_hinge, measure_zero, reestimate
from ..joint.status import Status
from ..markers.detect import DetectorSettings, MarkerDetection
from ..markers.pose import estimate_marker_pose
from .track import FirstFrameChecked, Tracker, track


def measure_zero_offset(
    source: Iterable[Frame], tracker: Tracker, on_frame: Callable[[Frame, bool], None] | None = None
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
        raise MeasurementError(f"none of the {total} frames showed both markers {m.proximal_id} and {m.distal_id}")
    first = measure_zero([c[0] for c in pairs], total)
    closest = [min(c, key=lambda R: rotation_angle_deg(first.prox_R_dist.T @ R)) for c in pairs]
    result = measure_zero(closest, total)
    zeroed = replace(m.with_zero(result.prox_R_dist, result.spread_deg, result.frames_used), limits_deg=(-5, 5))
    est = JointEstimator(zeroed, tracker.estimator.K, EstimatorSettings(hold_s=0.0))
    offsets = []
    for dp, dd in kept:
        e = est.estimate([dp, dd])
        if e.has_angle and e.status == Status.OK:
            offsets.append(invert_transform(e.cam_T_prox)[:3, :3] @ (e.cam_T_dist[:3, 3] - e.cam_T_prox[:3, 3]))
    if offsets:
        result.rest_offset_mm = np.median(np.array(offsets), axis=0)
    return result


def measure_hinge(
    source: Iterable[Frame], tracker: Tracker, on_frame: Callable[[Frame, bool], None] | None = None,
    max_sigma_deg: float = 0.5, estimate_axis: bool = True,
) -> HingeCalibration:
    """The hinge axis's direction and location from a motion over a range of angles (the zero must be known).

    With ``estimate_axis``, every frame is tracked with the rotation-only hinge model about the nominal axis
    (``tracker.model.axis``, the starting guess) and the axis's direction is fitted to the frames' relative
    rotations (``axis.fit_axis``: the swing of every frame, weighted by its uncertainty), the frames are
    estimated again about the new axis and the direction fitted again (the pose pairing can change). Then
    frames whose angle is well determined (``sigma_deg`` <= ``max_sigma_deg``) give the distal marker's
    position in the proximal frame, and the pin-joint geometry is fitted to those positions about the axis
    (``fit_hinge``). Without ``estimate_axis`` the model's own axis (``angle_axis``) is kept and only the pin
    is located. Only the links' first markers are used (as by the zero).
    """
    m = tracker.model
    nominal = np.asarray(m.axis)
    base = m.without_calibration() if estimate_axis else replace(m, hinge_point_mm=None, hinge_rms_mm=None)
    # the hinge belongs to the links' first markers (their frames are the links'): further markers, whose learned
    # poses carry their own small errors, are left out of its measurement
    base = replace(base.first_markers_only(), rest_offset_mm=None, limits_deg=(-180.0, 180.0))
    plain = Tracker(base, tracker.camera, tracker.detector_settings, EstimatorSettings(hold_s=0.0),
                    watch_axis=False)
    frames: list[tuple[list[MarkerDetection], float | None]] = []
    ids = {m.proximal_id, m.distal_id}
    for frame, est, _ in track(source, plain):
        # every frame with both markers is kept: one ambiguous about the starting axis may not be about the
        # measured one
        use = est is not None and ids <= {d.marker_id for d in est.detections}
        if use:
            frames.append((list(est.detections), frame.t_s))
        if on_frame is not None:
            on_frame(frame, use)
    if not frames:
        raise MeasurementError(f"no frame showed both markers {m.proximal_id} and {m.distal_id}")
    K = plain.estimator.K
    model, fit = base, None
    if estimate_axis:
        for _ in range(2):
            obs = [observe(e, m.marker_mm, K, m.proximal_id, m.distal_id) for e in reestimate(model, K, frames)]
            fit = fit_axis([o for o in obs if o is not None], m.zero_R, nominal)
            model = replace(model, calibrated_axis=tuple(float(v) for v in fit.axis))
    angles, offsets = [], []
    for est in reestimate(model, K, frames):
        if est.status == Status.OK and est.sigma_deg <= max_sigma_deg:
            angles.append(est.angle_deg)
            offsets.append(invert_transform(est.cam_T_prox)[:3, :3] @ (est.cam_T_dist[:3, 3] - est.cam_T_prox[:3, 3]))
    try:
        pin = fit_hinge(np.array(angles), np.array(offsets), np.asarray(model.angle_axis))
    except MeasurementError as exc:
        if fit is None:
            raise
        return HingeCalibration(fit, None, str(exc))
    return HingeCalibration(fit, pin)


# ----------------------------------------------------------------------------------------- joint set-up
def zero_model(
    model: JointModel, camera: CameraModel, source: Iterable[Frame],
    on_frame: Callable[[Frame, bool], None] | None = None, detector_settings: DetectorSettings | None = None,
) -> tuple[JointModel, ZeroResult]:
    """The model with its zero offset measured on ``source`` (the joint locked at 0 deg), on the links' first
    markers. A new zero drops the hinge (it was measured against the old one)."""
    res = measure_zero_offset(FirstFrameChecked(source, camera),
                              Tracker(model.first_markers_only(), camera, detector_settings), on_frame)
    return model.with_zero(res.prox_R_dist, res.spread_deg, res.frames_used, res.rest_offset_mm), res


def hinge_model(
    model: JointModel, camera: CameraModel, source: Iterable[Frame],
    on_frame: Callable[[Frame, bool], None] | None = None, detector_settings: DetectorSettings | None = None,
) -> tuple[JointModel, HingeCalibration]:
    """The hinge axis's direction and the hinge point measured from ``source`` (the joint moved over its
    range), and the model that uses them: the direction always, the point only where the pin model fits
    (``HingeCalibration.apply``)."""
    res = measure_hinge(FirstFrameChecked(source, camera), Tracker(model, camera, detector_settings), on_frame)
    return res.apply(model), res


def pin_refused_note(res: HingeCalibration) -> str:
    """Why the hinge point was not saved (empty when it was)."""
    if res.pin_ok:
        return ""
    why = (f"the pin model does not fit ({res.pin.misfit_text()} > {PIN_MAX_RMS_MM} mm: the joint is no pin joint, "
           "or too few frames, or frames too noisy, to tell)" if res.pin is not None else
           f"the hinge point cannot be located ({res.pin_note})")
    return (why + ": no hinge point is saved, the angle uses the rotation-only model"
            + ("; the axis direction was estimated from the rotations alone" if res.axis is not None else ""))


@dataclass
class JointCalibration:
    """Zero and hinge measured in one go. ``model`` is what the commands would save (the axis direction, and
    the hinge point only when it was accepted); ``hinge_note`` says why the point was left out."""

    model: JointModel
    zero: ZeroResult
    hinge: HingeCalibration | None = None
    hinge_note: str = ""

    def with_hinge_regardless(self) -> JointModel:
        """The model with the fitted hinge point even where it was refused (for comparisons)."""
        if self.hinge is None or self.hinge.pin is None:
            return self.model
        p = self.hinge.pin
        return self.model.with_hinge(p.hinge_point_mm, p.rest_offset_mm, p.rms_mm)


def calibrate_joint(
    model: JointModel, camera: CameraModel, zero_source: Iterable[Frame],
    hinge_source: Iterable[Frame] | None = None, detector_settings: DetectorSettings | None = None,
) -> JointCalibration:
    """Zero offset from ``zero_source``, then (optionally) the hinge axis and point from ``hinge_source``, with
    the rule that keeps the point only where the pin model fits. A hinge that cannot be measured at all (too
    few good frames, too little motion) leaves the rotation-only model, with the reason in ``hinge_note``."""
    zeroed, zres = zero_model(model, camera, zero_source, detector_settings=detector_settings)
    cal = JointCalibration(zeroed, zres)
    if hinge_source is None:
        return cal
    try:
        res = measure_hinge(hinge_source, Tracker(zeroed, camera, detector_settings))
    except MeasurementError as exc:
        cal.hinge_note = f"hinge not measured: {exc}"
        return cal
    cal.hinge = res
    cal.model = res.apply(zeroed)
    if not res.pin_ok:
        cal.hinge_note = (f"hinge point not used: {res.pin.misfit_text()} > {PIN_MAX_RMS_MM} mm"
                          if res.pin is not None else
                          f"hinge point not located: {res.pin_note}")
    return cal


def learn_markers_model(
    model: JointModel, camera: CameraModel, source: Iterable[Frame], relearn: bool = False,
    on_frame: Callable[[Frame, bool], None] | None = None, detector_settings: DetectorSettings | None = None,
) -> tuple[JointModel, MarkerSetCalibration]:
    """The poses of the further markers of each link learned from ``source`` (the instrument shown from several
    directions, each further marker together with a marker of known pose on its link), and the model that
    uses them (``joint.markerset``)."""
    tracker = Tracker(model, camera, detector_settings, watch_axis=False)
    frames = []
    for frame in FirstFrameChecked(source, camera):
        dets = tracker.detect(frame.image) if frame.image is not None else []
        if len(dets) > 1:
            frames.append(dets)
        if on_frame is not None:
            on_frame(frame, len(dets) > 1)
    res = learn_link_markers(model, tracker.estimator.K if frames else camera.K, frames, relearn)
    return res.apply(model), res
