"""'jointvision plan': the angle's predicted precision over the joint's range, before anything is recorded."""


import math
from pathlib import Path
from typing import Annotated

import typer

from ..errors import ConfigError
from .common import AxisOpt, JointOpt, OverwriteOpt, SizeOpt, cli_errors, out, warn


def register(app: typer.Typer) -> None:
    app.command("plan")(plan_cmd)


def _point(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.replace(" ", ",").split(",") if v)
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"--hinge-mm must be three numbers X,Y,Z (mm), got {text!r}")
    return vals  # type: ignore[return-value]


def _num(v: float, fmt: str = ".3f") -> str:
    return "-" if not math.isfinite(v) else format(v, fmt)


@cli_errors
def plan_cmd(
    camera: Annotated[Path | None, typer.Option(
        "--camera", help="Camera file: OpenCV YAML/XML/JSON or ROS camera_info YAML (default: the simulator's "
        "camera, 640x480).")] = None,
    joint: JointOpt = None,
    axis: AxisOpt = None,
    marker_mm: SizeOpt = None,
    spacing_mm: Annotated[float | None, typer.Option(
        "--spacing-mm", help="Centre-to-centre distance of the markers at rest, mm, the distal marker along the "
        "proximal marker's x (default: the joint file's distal offset, else 16).")] = None,
    hinge_mm: Annotated[str | None, typer.Option(
        "--hinge-mm", help="A point of the hinge axis in the proximal marker frame, X,Y,Z mm (default: midway "
        "between the markers, 3 mm below their plane; the joint file's calibrated hinge point where it has one)."
    )] = None,
    distance_mm: Annotated[float, typer.Option("--distance-mm", help="Camera to the markers' centre, mm.")] = 120.0,
    oblique_deg: Annotated[float, typer.Option(
        "--oblique-deg", help="Tilt of the optical axis from the proximal marker's normal, deg.")] = 22.0,
    azimuth_deg: Annotated[float, typer.Option(
        "--azimuth-deg", help="Direction of that tilt about the proximal marker's z (0 = towards +x), deg.")] = 30.0,
    roll_deg: Annotated[float, typer.Option("--roll-deg", help="Camera roll about its optical axis, deg.")] = 0.0,
    corner_sigma_px: Annotated[float, typer.Option(
        "--corner-sigma-px", help="Corner error, 1-sigma per coordinate, px (0.05: the corner error measured on the "
        "simulator's 55 px markers under 2.5 px defocus, the worst of its conditions; 0.02 in even light).")] = 0.05,
    from_deg: Annotated[float | None, typer.Option(
        "--from-deg", help="First angle, deg (default: the joint's lower limit, at least -60).")] = None,
    to_deg: Annotated[float | None, typer.Option(
        "--to-deg", help="Last angle, deg (default: the joint's upper limit, at most 60).")] = None,
    step_deg: Annotated[float, typer.Option("--step-deg", help="Angle step, deg.")] = 1.0,
    warn_deg: Annotated[float | None, typer.Option(
        "--warn-deg", help="Warn where the predicted sigma exceeds this, deg (default: twice the median).")] = None,
    out_path: Annotated[Path | None, typer.Option("--out", help="CSV to write, one row per angle.")] = None,
    plot_path: Annotated[Path | None, typer.Option("--plot", help="Plot to write (PNG, PDF or SVG).")] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Predict the angle's 1-sigma over the joint's range for a camera, the markers and a view, and warn where
    it is poor (a marker out of view or too small, a distal marker seen face-on for an out-of-plane bend)."""
    from ..app import plan as plan_app

    view = plan_app.PlanView(distance_mm, oblique_deg, azimuth_deg, roll_deg)
    res = plan_app.plan_setup(camera, joint, axis, marker_mm, spacing_mm, _point(hinge_mm), view, corner_sigma_px,
                               from_deg, to_deg, step_deg, warn_deg, out_path, plot_path, overwrite)
    warn(res.notes)
    plan, g = res.plan, res.geometry
    out.print(res.camera_note)
    hinge = ", ".join(f"{v:g}" for v in g.hinge_point_mm)
    out.print(f"markers {g.marker_mm:g} mm, {g.spacing_mm:g} mm apart, hinge axis "
              f"[{', '.join(f'{v:.3f}' for v in g.hinge_axis)}] through [{hinge}] mm; view {distance_mm:g} mm, "
              f"oblique {oblique_deg:g}, azimuth {azimuth_deg:g}, roll {roll_deg:g} deg; corner noise "
              f"{corner_sigma_px:g} px; sigma_deg: {'hinge point known' if plan.pinned else 'rotation only'}")
    # the table is printed when it is not written (--out): its summary is printed either way
    if out_path is None:
        out.print(f"{'angle_deg':>9} {'sigma_deg':>9} {'rot_only':>8} {'pinned':>7} {'prox_px':>7} {'dist_px':>7} "
                  f"{'dist_tilt':>9} visible")
        for r in plan.rows:
            out.print(f"{r.angle_deg:9.1f} {_num(r.sigma_deg):>9} {_num(r.sigma_rotation_only_deg):>8} "
                      f"{_num(r.sigma_pinned_deg):>7} {_num(r.proximal.side_px, '.1f'):>7} "
                      f"{_num(r.distal.side_px, '.1f'):>7} {_num(r.distal.view_tilt_deg, '.1f'):>9} "
                      f"{'yes' if r.visible else 'no'}")
    worst = plan.worst
    seen = sum(r.visible for r in plan.rows)
    summary = f"{seen}/{len(plan.rows)} angles with both markers visible; sigma median {plan.median_deg:.3f} deg"
    if worst is not None:
        summary += f", worst {worst.sigma_deg:.3f} deg at {worst.angle_deg:g} deg"
    if not plan.pinned:
        pin = [r.sigma_pinned_deg for r in plan.rows if math.isfinite(r.sigma_pinned_deg)]
        if pin:
            summary += f" (with the hinge point located by 'hinge': worst {max(pin):.3f} deg)"
    out.print(summary)
    warn([f"{lo:g} deg: {text}" if lo == hi else f"{lo:g}..{hi:g} deg: {text}"
          for lo, hi, text in plan.warning_groups()])
    for p in (res.csv_path, res.plot_path):
        if p is not None:
            out.print(f"-> {p}")
