"""Setting the joint up: the zero offset (joint locked at 0 deg) and the hinge (a motion over the range), each
measured over many frames, with the rule that decides whether the hinge is used."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import MeasurementError
from ..geometry import average_rotations, axis_angle_matrix, check_axis, invert_transform, rotation_angle_deg
from ..io.sources import Frame
from ..markers.detect import MarkerDetection
from ..markers.pose import estimate_marker_pose
from ..pipeline import Tracker, track
from .axis import AxisFit, fit_axis, observe
from .estimator import EstimatorSettings, JointEstimate, JointEstimator
from .model import JointModel
from .status import Status


@dataclass
class ZeroResult:
    """Result of measuring the zero offset over many frames."""

    prox_R_dist: np.ndarray
    spread_deg: float
    frames_used: int
    frames_total: int
    residual_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rest_offset_mm: np.ndarray | None = None  # distal marker origin in the proximal frame at 0 deg


#: largest misfit (mm RMS) of the pin-joint model that the frames' own noise leaves unexplained, for the hinge to be
#: used: above it the joint is no pin (its distal positions drift from the model smoothly with the angle), or the
#: positions are too noisy (small markers) to tell, and the rotation-only model is the better one
PIN_MAX_RMS_MM = 0.1

#: the one-sided 97.5 % point of sqrt(n) (misfit^2 - noise^2) / noise^2 for a true pin seen through noise alone
#: (simulated with depth-dominated noise varying by view, 12-80 frames: 1.6-1.9)
_NOISE_Z = 1.8


@dataclass(frozen=True)
class HingeResult:
    """A point of the hinge axis and the distal marker origin at 0 deg, both in the proximal frame (mm).

    ``rms_mm`` is the RMS distance of the frames' distal positions to the fitted pin model; ``noise_mm`` the
    part of it that varies from frame to frame (from the differences between frames next in angle, where a
    joint that is no pin leaves a misfit that changes smoothly with the angle)."""

    hinge_point_mm: np.ndarray
    rest_offset_mm: np.ndarray
    rms_mm: float
    frames_used: int
    angle_span_deg: float
    noise_mm: float

    @property
    def unexplained_mm(self) -> float:
        """The misfit the frame-to-frame noise does not explain: an upper bound (97.5 %), so that noise too
        large to tell a pin from no pin counts against the pin."""
        n = max(self.frames_used, 1)
        excess = self.rms_mm**2 - self.noise_mm**2 * (1.0 - _NOISE_Z / np.sqrt(n))
        return float(np.sqrt(max(excess, 0.0)))

    @property
    def accepted(self) -> bool:
        """Whether the pin-joint model fits well enough to be used (unexplained misfit <= PIN_MAX_RMS_MM)."""
        return self.unexplained_mm <= PIN_MAX_RMS_MM

    def misfit_text(self) -> str:
        """The misfit in words: its RMS, the frames' noise, and what the noise leaves unexplained (mm)."""
        return (f"misfit {self.rms_mm:.3f} mm RMS, frame-to-frame noise {self.noise_mm:.3f} mm, unexplained "
                f"<= {self.unexplained_mm:.3f} mm")


def fit_hinge(
    angles_deg: np.ndarray, prox_t_dist_mm: np.ndarray, axis: np.ndarray, min_span_deg: float = 15.0
) -> HingeResult:
    """Least-squares pin-joint geometry from distal positions seen at several angles.

    Model: prox_t_dist(theta) = p + Rot(axis, theta) (rest - p), linear in (rest, p). The component of p
    along the axis is not observable; p is returned in the plane through ``rest`` perpendicular to the axis.
    The misfit is split into the frames' noise and what it leaves unexplained (``HingeResult``).
    """
    a = check_axis(axis)
    th = np.radians(np.asarray(angles_deg, dtype=float))
    t = np.asarray(prox_t_dist_mm, dtype=float).reshape(-1, 3)
    if th.size < 3:
        raise MeasurementError(f"the hinge needs frames at several angles; only {th.size} usable frames")
    span = float(np.degrees(th.max() - th.min()))
    if span < min_span_deg:
        raise MeasurementError(
            f"the joint moved over only {span:.1f} deg; move it over at least {min_span_deg:.0f} deg to "
            "locate the hinge"
        )
    M = np.array([np.hstack([A, np.eye(3) - A]) for A in (axis_angle_matrix(a, float(x)) for x in th)])
    keep = np.ones(th.size, bool)
    for _ in range(2):  # least squares, then again without the frames far off the first fit
        x, *_ = np.linalg.lstsq(M[keep].reshape(-1, 6), t[keep].reshape(-1), rcond=1e-10)
        dist = np.linalg.norm(np.einsum("nij,j->ni", M, x) - t, axis=1)
        keep = dist <= max(3.0 * float(np.median(dist)), 1e-6)
    rest, p = x[:3], x[3:]
    p = p - (p @ a - rest @ a) * a
    rms = float(np.sqrt(np.mean(dist[keep] ** 2)))
    # frame-to-frame noise: half the mean square difference of the residuals of frames next in angle
    r = (np.einsum("nij,j->ni", M, x) - t)[keep][np.argsort(th[keep])]
    noise = float(np.sqrt(np.mean(np.sum(np.diff(r, axis=0) ** 2, axis=1)) / 2))
    return HingeResult(p, rest, rms, int(keep.sum()), span, noise)


def measure_zero(relative_rotations: list[np.ndarray], frames_total: int) -> ZeroResult:
    """Robust average of prox_R_dist over the frames with the joint locked at 0 deg."""
    if not relative_rotations:
        raise MeasurementError("no frame showed both markers: cannot measure the zero offset")
    R, resid = average_rotations(relative_rotations)
    spread = float(np.sqrt(np.mean(resid**2)))
    return ZeroResult(R, spread, len(relative_rotations), frames_total, resid)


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


@dataclass(frozen=True)
class HingeCalibration:
    """What 'hinge' measures: the hinge axis's direction from the relative rotations (``axis``; None when it
    was not estimated) and the pin-joint geometry located about that direction (``pin``; None when too few
    frames were well enough determined to locate it, ``pin_note`` says why)."""

    axis: AxisFit | None
    pin: HingeResult | None
    pin_note: str = ""

    @property
    def pin_ok(self) -> bool:
        """Whether the pin model fits well enough to be used (``HingeResult.accepted``)."""
        return self.pin is not None and self.pin.accepted

    def apply(self, model: JointModel) -> JointModel:
        """``model`` with what 'hinge' saves: the axis direction whenever it was estimated, the hinge point
        only where the pin model fits."""
        m = model
        if self.axis is not None:
            m = m.with_axis(self.axis.axis, self.axis.sigma_deg, self.axis.frames_used)
        if self.pin is not None and self.pin_ok:
            m = m.with_hinge(self.pin.hinge_point_mm, self.pin.rest_offset_mm, self.pin.rms_mm)
        return m


def _reestimate(model: JointModel, K: np.ndarray, frames: list[tuple[list[MarkerDetection], float | None]]
                ) -> list[JointEstimate]:
    """The rotation-only estimates of stored detections, in order (the previous frame as a prior)."""
    est = JointEstimator(model, K, EstimatorSettings(hold_s=0.0))
    return [est.estimate(dets, t_s) for dets, t_s in frames]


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
            obs = [observe(e, m.marker_mm, K, m.proximal_id, m.distal_id) for e in _reestimate(model, K, frames)]
            fit = fit_axis([o for o in obs if o is not None], m.zero_R, nominal)
            model = replace(model, calibrated_axis=tuple(float(v) for v in fit.axis))
    angles, offsets = [], []
    for est in _reestimate(model, K, frames):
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
