"""'plan': set-up advice: the angle's predicted uncertainty over the joint's range for a camera, a marker geometry and a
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
from pathlib import Path

import numpy as np

from ..camera.checks import check_camera
from ..camera.io import load_camera
from ..camera.model import CameraModel
from ..errors import ConfigError
from ..files import Outputs, all_or_none, atomic_write, check_number
from ..geometry import apply_transform
from ..joint.estimator import JointEstimator
from ..joint.model import JointModel, load_model
from ..markers.pose import marker_object_points
from ..sim.instrument import InstrumentGeometry, look_at, prox_T_dist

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


@dataclass(frozen=True)
class PlanView:
    """The camera's view of the joint as ``sim.render.look_at`` takes it (mm, deg)."""

    distance_mm: float = 120.0
    oblique_deg: float = 22.0
    azimuth_deg: float = 30.0
    roll_deg: float = 0.0


@dataclass
class PlanResult:
    plan: Plan
    camera_note: str  # which camera was used
    geometry: InstrumentGeometry
    notes: list[str]
    csv_path: Path | None
    plot_path: Path | None


#: most angles a plan evaluates
MAX_PLAN_ANGLES = 100_000


def plan_range(model: JointModel, from_deg: float | None, to_deg: float | None, step_deg: float) -> np.ndarray:

    lo = max(model.limits_deg[0], -60.0) if from_deg is None else check_number(from_deg, "--from-deg", lo=-180, hi=180)
    hi = min(model.limits_deg[1], 60.0) if to_deg is None else check_number(to_deg, "--to-deg", lo=-180, hi=180)
    step = check_number(step_deg, "--step-deg", lo=0.0, lo_open=True, hi=360.0)
    if not lo < hi:
        raise ConfigError(f"the angle range must be increasing: --from-deg {lo:g} --to-deg {hi:g}")
    if (hi - lo) / step > MAX_PLAN_ANGLES:
        raise ConfigError(f"--step-deg {step:g} gives more than {MAX_PLAN_ANGLES} angles: take a larger step")
    return np.arange(lo, hi + 1e-9 * step, step)


def plan_setup(
    camera_path: Path | None = None, joint_path: Path | None = None, axis: str | None = None,
    marker_mm: float | None = None, spacing_mm: float | None = None,
    hinge_mm: tuple[float, float, float] | None = None, view: PlanView | None = None,
    corner_sigma_px: float = 0.05, from_deg: float | None = None, to_deg: float | None = None,
    step_deg: float = 1.0, warn_deg: float | None = None, csv_path: Path | None = None,
    plot_path: Path | None = None, overwrite: bool = False,
) -> PlanResult:
    """'jointvision plan': the angle's predicted 1-sigma over the joint's range for a camera (default the
    simulator's), the joint file's markers and axis and the instrument's geometry (the markers ``spacing_mm``
    apart at rest, the hinge through ``hinge_mm``; the joint file's calibrated hinge where it has one) seen
    from ``view``, with ``corner_sigma_px`` of corner noise; the table to ``csv_path`` and its plot to
    ``plot_path`` (both optional)."""

    outputs = Outputs([camera_path, joint_path], overwrite)
    for p in (csv_path, plot_path):
        if p is not None:
            outputs.add(p)
    if plot_path is not None and Path(plot_path).suffix.lower() not in (".png", ".pdf", ".svg"):
        raise ConfigError(f"--plot {plot_path}: give a .png, .pdf or .svg file")
    if csv_path is not None and plot_path is not None and Path(csv_path) == Path(plot_path):
        raise ConfigError("--out and --plot name the same file")
    outputs.check()
    view = view or PlanView()
    check_number(view.distance_mm, "--distance-mm", lo=1.0, hi=100_000.0)
    check_number(view.oblique_deg, "--oblique-deg", lo=0.0, hi=89.0)
    check_number(view.azimuth_deg, "--azimuth-deg", lo=-360.0, hi=360.0)
    check_number(view.roll_deg, "--roll-deg", lo=-360.0, hi=360.0)
    check_number(corner_sigma_px, "--corner-sigma-px", lo=0.0, lo_open=True, hi=10.0)
    if warn_deg is not None:
        check_number(warn_deg, "--warn-deg", lo=0.0, lo_open=True, hi=180.0)
    model, notes = load_model(joint_path, axis=axis, marker_mm=marker_mm)
    if camera_path is not None:
        camera = load_camera(camera_path)
        notes += [f"{camera_path}: {w}" for w in check_camera(camera)]
        camera_note = f"camera {camera_path}"
    else:
        from ..sim.scenes import sim_camera  # the renderer's camera, only without --camera

        camera = sim_camera()
        camera_note = "camera: the simulator's (sim.scenes.sim_camera, 640x480, fx 748 px); give --camera for yours"
    if camera.width == 0:
        raise ConfigError(f"{camera_path}: the camera file does not give the image size (image_width, image_height)")
    angles = plan_range(model, from_deg, to_deg, step_deg)
    default = InstrumentGeometry()
    if spacing_mm is None:
        spacing_mm = (float(np.linalg.norm(model.rest_offset_mm)) if model.rest_offset_mm is not None
                      else default.spacing_mm)
    check_number(spacing_mm, "--spacing-mm", lo=0.0, lo_open=True, hi=10_000.0)
    for v in hinge_mm or ():
        check_number(v, "--hinge-mm", lo=-10_000.0, hi=10_000.0)
    if model.has_hinge:
        if hinge_mm is not None:
            notes.append(f"{joint_path} has the calibrated hinge point: --hinge-mm is not used")
        hinge = model.hinge_point_mm
    else:
        # the simulator's: midway between the markers, as far below their plane
        hinge = (spacing_mm / 2, *default.hinge_point_mm[1:]) if hinge_mm is None else tuple(hinge_mm)
    if spacing_mm <= model.marker_mm:
        raise ConfigError(f"--spacing-mm {spacing_mm:g} must exceed the marker side ({model.marker_mm:g} mm): the "
                          "markers would overlap")
    geometry = replace(default, marker_mm=model.marker_mm, platform_mm=model.marker_mm + 2 * model.marker_mm
                       * model.platform_margin, spacing_mm=float(spacing_mm), hinge_axis=tuple(model.angle_axis),
                       hinge_point_mm=tuple(float(v) for v in hinge), mount_error_deg=model.zero_rotvec_deg,
                       proximal_id=model.proximal_id, distal_id=model.distal_id)
    cam_T_prox = look_at(view.distance_mm, view.oblique_deg, view.azimuth_deg, view.roll_deg,
                         (geometry.spacing_mm / 2, 0.0, 0.0))
    plan = plan_angles(camera, model, geometry, cam_T_prox, angles, corner_sigma_px, warn_deg)
    if not any(r.visible for r in plan.rows):
        mid = plan.rows[len(plan.rows) // 2]
        raise ConfigError(f"no angle of {angles[0]:g}..{angles[-1]:g} deg shows both markers from this view (at "
                          f"{mid.angle_deg:g} deg: {mid.warning}): change the view")
    with all_or_none():  # the table and the plot, or neither
        if csv_path is not None:
            import csv

            def write(p: Path) -> None:
                with p.open("w", newline="", encoding="utf-8") as fh:
                    w = csv.DictWriter(fh, fieldnames=COLUMNS, lineterminator="\n")
                    w.writeheader()
                    for r in plan.rows:
                        w.writerow(r.csv_row())

            atomic_write(csv_path, write)
        if plot_path is not None:
            title = (f"{camera_path.name if camera_path is not None else 'simulated camera'}, "
                     f"{view.distance_mm:g} mm, oblique {view.oblique_deg:g} deg, azimuth {view.azimuth_deg:g} deg, "
                     f"corner noise {corner_sigma_px:g} px")
            atomic_write(plot_path, lambda p: plot_plan(plan, str(p), title))
    return PlanResult(plan, camera_note, geometry, notes, csv_path, plot_path)
