"""The joint's set-up fitted to measurements: the zero offset from the relative rotations seen with the joint
locked at 0 deg, the hinge (axis and pin) from a motion over the range, and the rule that decides whether the
hinge point is used. ``pipeline.setup`` measures them over tracked frames."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import MeasurementError
from ..geometry import average_rotations, axis_angle_matrix, check_axis
from ..markers.detect import MarkerDetection
from .axis import AxisFit
from .estimator import EstimatorSettings, JointEstimate, JointEstimator
from .model import JointModel

#: a zero whose frames spread more than this (RMS, deg) was not measured on a locked, still joint: 'zero' warns,
#: the live view's Record zero refuses it
MAX_ZERO_SPREAD_DEG = 1.0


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


def reestimate(model: JointModel, K: np.ndarray, frames: list[tuple[list[MarkerDetection], float | None]]
                ) -> list[JointEstimate]:
    """The rotation-only estimates of stored detections, in order (the previous frame as a prior)."""
    est = JointEstimator(model, K, EstimatorSettings(hold_s=0.0))
    return [est.estimate(dets, t_s) for dets, t_s in frames]


