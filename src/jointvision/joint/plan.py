"""Setup advice: the angle's predicted uncertainty over the joint's range for a camera, a marker geometry and a
view, before anything is recorded.

For every angle the true marker poses come from the instrument's geometry (``sim.render.prox_T_dist``), the
markers' corners are projected through the camera (distorted pixels, and the ideal ones the estimator fits)
and the angle's 1-sigma is the hinge fit's own: sqrt((J^T J)^-1) at the truth times the corner noise
(``JointEstimator.angle_sigma_unit``), for the rotation-only model and for the pinned one (the hinge point
located by ``hinge``). Where a marker cannot be seen (out of the image, too small, edge-on or turned away)
the angle gets no sigma.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from jointvision.camera.model import CameraModel
from jointvision.geometry import apply_transform
from jointvision.joint.estimator import JointEstimator
from jointvision.joint.model import JointModel
from jointvision.markers.pose import marker_object_points
from jointvision.sim.render import InstrumentGeometry, prox_T_dist

#: a marker is counted visible when every corner is at least this far inside the image, px
MARGIN_PX = 5.0
#: smallest marker side that the detector finds and decodes reliably, px
MIN_SIDE_PX = 20.0
#: largest angle between a marker's normal and its direction to the camera at which it is counted visible, deg
MAX_VIEW_TILT_DEG = 75.0
#: a distal marker seen within this angle of face-on is named as the reason of a poor sigma, deg
FACE_ON_DEG = 20.0
#: columns of the plan's CSV
COLUMNS = ("angle_deg", "sigma_deg", "sigma_rotation_only_deg", "sigma_pinned_deg", "proximal_side_px",
           "distal_side_px", "proximal_view_tilt_deg", "distal_view_tilt_deg", "visible", "warning")


@dataclass(frozen=True)
class MarkerView:
    """One marker as the camera sees it: corners (4, 2) in distorted and ideal pixels, mean side px, the angle
    between its normal and its direction to the camera (0 = face-on, deg), and why it is not visible ('' when
    it is)."""

    corners_px: np.ndarray
    corners_ideal_px: np.ndarray
    side_px: float
    view_tilt_deg: float
    hidden_reason: str

    @property
    def visible(self) -> bool:
        return not self.hidden_reason


def marker_view(camera: CameraModel, cam_T_marker: np.ndarray, marker_mm: float, margin_px: float = MARGIN_PX,
                min_side_px: float = MIN_SIDE_PX) -> MarkerView:
    """How a marker at ``cam_T_marker`` (4, 4) is seen (see ``MarkerView``)."""
    pts = apply_transform(cam_T_marker, marker_object_points(marker_mm))
    to_cam = -cam_T_marker[:3, 3]
    cos = float(cam_T_marker[:3, 2] @ to_cam) / max(float(np.linalg.norm(to_cam)), 1e-12)
    tilt = math.degrees(math.acos(min(1.0, max(-1.0, cos))))
    if (pts[:, 2] <= 1e-6).any():
        nan = np.full((4, 2), np.nan)
        return MarkerView(nan, nan, math.nan, tilt, "behind the camera")
    px = camera.project(pts)
    ideal = camera.undistort_points(px)
    side = float(np.mean(np.linalg.norm(px - np.roll(px, -1, axis=0), axis=1)))
    inside = ((px[:, 0] >= margin_px) & (px[:, 0] <= camera.width - 1 - margin_px)
              & (px[:, 1] >= margin_px) & (px[:, 1] <= camera.height - 1 - margin_px))
    if tilt >= 90.0:
        reason = "turned away from the camera"
    elif not inside.all():
        reason = "out of view"
    elif tilt > MAX_VIEW_TILT_DEG:
        reason = f"seen edge-on ({tilt:.0f} deg)"
    elif side < min_side_px:
        reason = f"too small ({side:.0f} px)"
    else:
        reason = ""
    return MarkerView(px, ideal, side, tilt, reason)


@dataclass(frozen=True)
class PlanRow:
    """One angle of the plan; sigmas in deg (NaN where a marker is not visible). ``sigma_deg`` is the one the
    tracker will report with the joint file (pinned when it has the hinge point)."""

    angle_deg: float
    sigma_deg: float
    sigma_rotation_only_deg: float
    sigma_pinned_deg: float
    proximal: MarkerView
    distal: MarkerView
    warning: str = ""

    @property
    def visible(self) -> bool:
        return self.proximal.visible and self.distal.visible

    def csv_row(self) -> dict[str, str]:
        def num(v: float, digits: int = 4) -> str:
            return "" if not math.isfinite(v) else f"{v:.{digits}g}"

        return {
            "angle_deg": f"{self.angle_deg:g}", "sigma_deg": num(self.sigma_deg),
            "sigma_rotation_only_deg": num(self.sigma_rotation_only_deg),
            "sigma_pinned_deg": num(self.sigma_pinned_deg),
            "proximal_side_px": num(self.proximal.side_px), "distal_side_px": num(self.distal.side_px),
            "proximal_view_tilt_deg": num(self.proximal.view_tilt_deg, 3),
            "distal_view_tilt_deg": num(self.distal.view_tilt_deg, 3),
            "visible": "yes" if self.visible else "no", "warning": self.warning,
        }


@dataclass(frozen=True)
class Plan:
    """The rows over the range, the threshold of the warnings (deg) and whether the tracker will use the pinned
    model."""

    rows: list[PlanRow]
    warn_deg: float
    pinned: bool
    corner_sigma_px: float

    def sigmas(self) -> np.ndarray:
        return np.array([r.sigma_deg for r in self.rows])

    @property
    def median_deg(self) -> float:
        s = self.sigmas()
        return float(np.median(s[np.isfinite(s)])) if np.isfinite(s).any() else math.nan

    @property
    def worst(self) -> PlanRow | None:
        seen = [r for r in self.rows if math.isfinite(r.sigma_deg)]
        return max(seen, key=lambda r: r.sigma_deg) if seen else None

    @property
    def warnings(self) -> list[PlanRow]:
        return [r for r in self.rows if r.warning]

    def warning_groups(self) -> list[tuple[float, float, str]]:
        """The warnings as (first angle, last angle, text) over runs of neighbouring angles warned of for the
        same reason; the text is that of the run's worst angle (the largest sigma, or the middle one)."""
        groups: list[list[PlanRow]] = []
        last_key = None
        for r in self.rows:
            key = re.sub(r"[-+]?\d[\d.]*", "#", r.warning) if r.warning else None
            if key is not None and key == last_key:
                groups[-1].append(r)
            elif key is not None:
                groups.append([r])
            last_key = key
        out = []
        for g in groups:
            seen = [r for r in g if math.isfinite(r.sigma_deg)]
            worst = max(seen, key=lambda r: r.sigma_deg) if seen else g[len(g) // 2]
            out.append((g[0].angle_deg, g[-1].angle_deg, worst.warning))
        return out


def geometry_model(model: JointModel, geometry: InstrumentGeometry, pinned: bool) -> JointModel:
    """The joint model the estimator would have for this geometry: its axis and zero, and (``pinned``) its
    hinge point and the distal marker's position at 0 deg."""
    rest = prox_T_dist(geometry, 0.0)
    base = replace(model.without_calibration(), axis=tuple(geometry.hinge_axis),
                   zero_rotvec_deg=tuple(geometry.mount_error_deg))
    if not pinned:
        return base.without_hinge()
    return base.with_hinge(np.asarray(geometry.hinge_point_mm), rest[:3, 3], 0.0)


def _reason(row: PlanRow, warn_deg: float) -> str:
    """Why an angle is poor ('' when it is not)."""
    hidden = [f"{name} marker {v.hidden_reason}" for name, v in (("proximal", row.proximal), ("distal", row.distal))
              if not v.visible]
    if hidden:
        return "; ".join(hidden)
    if row.sigma_deg > warn_deg:
        if row.distal.view_tilt_deg < FACE_ON_DEG:
            return (f"sigma {row.sigma_deg:.2f} deg: distal marker seen face-on ({row.distal.view_tilt_deg:.0f} deg "
                    "from the view), its pose is weakest there")
        small = min(row.proximal.side_px, row.distal.side_px)
        return f"sigma {row.sigma_deg:.2f} deg over {warn_deg:.2f} (markers {small:.0f} px)"
    return ""


def plan_angles(
    camera: CameraModel, model: JointModel, geometry: InstrumentGeometry, cam_T_prox: np.ndarray,
    angles_deg: Sequence[float], corner_sigma_px: float, warn_deg: float | None = None,
    use_pinned: bool | None = None,
) -> Plan:
    """The predicted 1-sigma of the angle at every angle of ``angles_deg``, the joint seen from ``cam_T_prox``.

    ``geometry`` is the instrument (its hinge axis, hinge point, spacing and zero are taken as true;
    ``model`` gives the markers' ids and size); ``corner_sigma_px`` the corners' noise (1-sigma per
    coordinate, px); ``warn_deg`` the sigma above which an angle is warned of (default twice the median);
    ``use_pinned`` whether the tracker will know the hinge point (default: whether ``model`` has one)."""
    pinned_used = model.has_hinge if use_pinned is None else use_pinned
    rot = JointEstimator(geometry_model(model, geometry, False), camera.K)
    pin = JointEstimator(geometry_model(model, geometry, True), camera.K)
    rows = []
    for a in angles_deg:
        T_dist = cam_T_prox @ prox_T_dist(geometry, float(a))
        vp = marker_view(camera, cam_T_prox, model.marker_mm)
        vd = marker_view(camera, T_dist, model.marker_mm)
        s_rot = s_pin = math.nan
        if vp.visible and vd.visible:
            scale = math.degrees(corner_sigma_px)
            s_rot = scale * rot.angle_sigma_unit(cam_T_prox, T_dist, vp.corners_ideal_px, vd.corners_ideal_px)
            s_pin = scale * pin.angle_sigma_unit(cam_T_prox, T_dist, vp.corners_ideal_px, vd.corners_ideal_px)
        rows.append(PlanRow(float(a), s_pin if pinned_used else s_rot, s_rot, s_pin, vp, vd))
    sig = np.array([r.sigma_deg for r in rows])
    if warn_deg is None:
        warn_deg = 2.0 * float(np.median(sig[np.isfinite(sig)])) if np.isfinite(sig).any() else math.inf
    rows = [replace(r, warning=_reason(r, warn_deg)) for r in rows]
    return Plan(rows, float(warn_deg), pinned_used, float(corner_sigma_px))


def plot_plan(plan: Plan, path: str, title: str = "") -> None:
    """The predicted sigma against the angle (both models), the warned and hidden angles marked; below, the
    markers' sides and the distal marker's tilt to the view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = np.array([r.angle_deg for r in plan.rows])
    fig, (ax, axs) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    ax.plot(a, [r.sigma_rotation_only_deg for r in plan.rows], color="C0", lw=1.8,
            label="rotation only" + (" (tracker)" if not plan.pinned else ""))
    ax.plot(a, [r.sigma_pinned_deg for r in plan.rows], color="C2", lw=1.8,
            label="hinge point known ('hinge')" + (" (tracker)" if plan.pinned else ""))
    if math.isfinite(plan.warn_deg):
        ax.axhline(plan.warn_deg, color="C3", lw=0.8, ls="--", label=f"warning above {plan.warn_deg:.2f} deg")
    hidden = np.array([not r.visible for r in plan.rows])
    step = float(np.median(np.diff(a))) if a.size > 1 else 1.0
    for x in a[hidden]:
        ax.axvspan(x - step / 2, x + step / 2, color="0.85", lw=0)
    if hidden.any():
        ax.axvspan(np.nan, np.nan, color="0.85", label="a marker not visible")
    warned = np.array([bool(r.warning) and r.visible for r in plan.rows])
    if warned.any():
        ax.plot(a[warned], plan.sigmas()[warned], "x", color="C3", ms=5, label="warned")
    ax.set_ylabel("predicted angle 1-sigma (deg)")
    ax.set_title(title or f"predicted precision, corner noise {plan.corner_sigma_px:g} px", fontsize=10)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    axs.plot(a, [r.proximal.side_px for r in plan.rows], color="C1", label="proximal side (px)")
    axs.plot(a, [r.distal.side_px for r in plan.rows], color="C4", label="distal side (px)")
    axs.set_ylabel("marker side (px)")
    axt = axs.twinx()
    axt.plot(a, [r.distal.view_tilt_deg for r in plan.rows], color="0.4", ls=":", label="distal tilt to view (deg)")
    axt.set_ylabel("distal tilt to view (deg)")
    lines = axs.get_lines() + axt.get_lines()
    axs.legend(lines, [ln.get_label() for ln in lines], loc="best", fontsize=8)
    axs.set_xlabel("joint angle (deg)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
