"""Commands of the validation experiments: analyze, simulate, record-em, actuate, measure-lines."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from .. import workflows
from ..errors import ConfigError
from ..files import Outputs, atomic_write, check_number
from ..geometry import parse_axis
from .common import OverwriteOpt, SimSeedOpt, cli_errors, out, warn

analyze_app = typer.Typer(no_args_is_help=True, help="Validation experiments: errors against a gold standard.")
simulate_app = typer.Typer(no_args_is_help=True, help="Simulated experiments with known truth, for 'analyze'.")


def register(app: typer.Typer) -> None:
    app.add_typer(analyze_app, name="analyze")
    app.add_typer(simulate_app, name="simulate")
    app.command("record-em")(record_em_cmd)
    app.command(context_settings={"ignore_unknown_options": True})(actuate)
    app.command("measure-lines")(measure_lines)


EmOpt = Annotated[Path | None, typer.Option("--em", help="EM recording (NDI export CSV or jointvision EM log).")]
EmToolsOpt = Annotated[str, typer.Option("--em-tools", help="EM tools: proximal,distal (ports or names).")]
EmAxisOpt = Annotated[
    str, typer.Option("--em-axis", help="Hinge axis in the proximal EM sensor's frame, or 'auto' (from the motion).")
]
ReportOpt = Annotated[Path, typer.Option("--out", help="Folder for report.html and the tables (CSV).")]
ExperimentDirOpt = Annotated[Path, typer.Option("--out", help="Folder for the experiment's files.")]
PdfOpt = Annotated[bool, typer.Option("--pdf", help="Also write report.pdf.")]


def _em_args(em_tools: str, em_axis: str) -> tuple[tuple[str, str], np.ndarray | None]:
    tools = tuple(t.strip() for t in em_tools.split(","))
    if len(tools) != 2 or not all(tools):
        raise ConfigError(f"--em-tools wants two tools, proximal,distal, not {em_tools!r}")
    if em_axis.strip().lower() == "auto":
        return (tools[0], tools[1]), None
    try:
        return (tools[0], tools[1]), parse_axis(em_axis)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


@analyze_app.command("discrete")
@cli_errors
def analyze_discrete_cmd(
    protocol: Annotated[Path, typer.Option("--protocol", help="Protocol CSV: one row per held angle.")],
    vision: Annotated[Path, typer.Option("--vision", help="CSV written by 'jointvision track'.")],
    out_dir: ReportOpt = Path("report"),
    em: EmOpt = None,
    em_tools: EmToolsOpt = "1,2",
    em_axis: EmAxisOpt = "auto",
    tendon: Annotated[Path | None, typer.Option("--tendon", help="Derived tendon model (TOML).")] = None,
    svg_dir: Annotated[
        Path | None, typer.Option("--svg-dir", help="Folder the protocol's svg column is relative to.")
    ] = None,
    gold: Annotated[str, typer.Option("--gold", help="Gold standard: em, vision, svg, lines or model.")] = "em",
    lines: Annotated[
        Path | None, typer.Option("--lines", help="CSV of 'measure-lines'; its images named in the protocol's svg "
                                  "column (by file name).")
    ] = None,
    readings: Annotated[
        int | None, typer.Option("--readings", help="Readings each hold should have (default: half the median).",
                                 min=1)
    ] = None,
    pdf: PdfOpt = False,
    overwrite: OverwriteOpt = False,
) -> None:
    """Discretized angles: every method against the gold standard (max/min absolute error, mean, std, RMS; the
    zero hold, the EM's reference, left out), the precision of each hold, the hysteresis between visits of one
    angle, and the calibrated model (a line per motor and direction) fitted to the gold, to EM and to vision."""
    tools, axis = _em_args(em_tools, em_axis)
    res = workflows.discrete_report(protocol, vision, out_dir, em, tools, axis, tendon, svg_dir, gold, pdf, overwrite,
                                    readings, lines)
    warn(res.notes)
    for e in res.errors:
        out.print(f"{e['method']:<26} RMS {e['rms_error_deg']:7.3f}  max {e['abs_max_error_deg']:7.3f}  "
                  f"mean {e['mean_error_deg']:+7.3f}  std {e['std_error_deg']:6.3f} deg  (n {e['n']})")
    out.print(f"-> {out_dir / 'report.html'}, tables and calibrated.toml in {out_dir}")


@analyze_app.command("continuous")
@cli_errors
def analyze_continuous_cmd(
    vision: Annotated[Path, typer.Option("--vision", help="CSV written by 'jointvision track'.")],
    em: Annotated[Path, typer.Option("--em", help="EM recording (NDI export CSV or jointvision EM log).")],
    out_dir: ReportOpt = Path("report"),
    em_tools: EmToolsOpt = "1,2",
    em_axis: EmAxisOpt = "auto",
    zero_s: Annotated[float, typer.Option("--zero-s", help="EM zero: the first seconds, joint at 0 deg.")] = 0.5,
    max_lag_s: Annotated[float, typer.Option("--max-lag-s", help="Largest lag searched, s.")] = 3.0,
    pdf: PdfOpt = False,
    overwrite: OverwriteOpt = False,
) -> None:
    """Continuous motion: vision and EM on one time base, the lag between them by cross-correlation (to a
    fraction of a frame; the EM axis sign chosen at the best lag; refused at the edge of the searched range, at
    a poor correlation or when another lag fits almost as well), and the errors after alignment, at rest and
    in motion."""
    tools, axis = _em_args(em_tools, em_axis)
    res = workflows.continuous_report(vision, em, out_dir, tools, axis, zero_s, max_lag_s, pdf, overwrite)
    warn(res.notes)
    out.print(f"EM lags vision by {res.lag_s * 1000:+.1f} ms (correlation {res.correlation:.4f}); after alignment "
              f"RMS {res.stats_aligned['rms_error_deg']:.3f} deg, max {res.stats_aligned['abs_max_error_deg']:.3f} "
              f"deg -> {out_dir / 'report.html'}")
    for name, st in (("at rest", res.stats_rest), ("in motion", res.stats_motion)):
        if st is not None:
            out.print(f"  {name:<10} RMS {st['rms_error_deg']:.3f} deg, max {st['abs_max_error_deg']:.3f} deg "
                      f"(n {st['n']})")


@simulate_app.command("discrete")
@cli_errors
def simulate_discrete_cmd(
    out_dir: ExperimentDirOpt = Path("experiment"),
    step_deg: Annotated[float, typer.Option("--step-deg", help="Angle step of the protocol.")] = 5.0,
    readings: Annotated[int, typer.Option("--readings", help="Vision readings per angle.", min=1, max=1000)] = 15,
    seed: SimSeedOpt = 0,
    overwrite: OverwriteOpt = False,
) -> None:
    """A discretized experiment on the simulator (as-built joint differs from the derived model; EM sensor
    with 0.30 deg RMS orientation error; lines drawn on side views), ready for 'analyze discrete'."""
    check_number(step_deg, "--step-deg", lo=0.5, hi=40.0)
    steps = workflows.simulate_experiment("discrete", out_dir, overwrite, seed=seed, step_deg=step_deg,
                                          readings=readings)
    out.print(f"{len(steps)} steps -> {out_dir}; analyse with: jointvision analyze discrete --protocol "
              f"{out_dir}/protocol.csv --vision {out_dir}/vision.csv --em {out_dir}/em.csv --tendon "
              f"{out_dir}/tendon.toml --svg-dir {out_dir}")


@simulate_app.command("continuous")
@cli_errors
def simulate_continuous_cmd(
    out_dir: ExperimentDirOpt = Path("experiment"),
    duration_s: Annotated[float, typer.Option("--duration-s", help="Length of the motion, s.")] = 8.0,
    em_delay_s: Annotated[float, typer.Option("--em-delay-s", help="How much later the EM shows the motion.")] = 0.1,
    seed: SimSeedOpt = 0,
    overwrite: OverwriteOpt = False,
) -> None:
    """A continuous experiment on the simulator: vision at 4-30 fps, EM at 40 fps delayed by --em-delay-s."""
    check_number(duration_s, "--duration-s", lo=1.0, hi=600.0)
    check_number(em_delay_s, "--em-delay-s", lo=-5.0, hi=5.0)
    info = workflows.simulate_experiment("continuous", out_dir, overwrite, seed=seed, duration_s=duration_s,
                                         em_delay_s=em_delay_s)
    out.print(f"{int(info['vision_frames'])} vision frames, EM delayed by {em_delay_s} s -> {out_dir}; analyse "
              f"with: jointvision analyze continuous --vision {out_dir}/vision.csv --em {out_dir}/em.csv")


@cli_errors
def record_em_cmd(
    out_path: Annotated[Path, typer.Option("--out", help="EM log CSV to write (flushed as it goes).")] = Path(
        "em.csv"
    ),
    duration_s: Annotated[float, typer.Option("--duration-s", help="How long to record, s.")] = 30.0,
    serial_port: Annotated[str | None, typer.Option("--serial-port", help="The Aurora's serial port.")] = None,
    rate_hz: Annotated[float, typer.Option("--rate-hz", help="Samples per second.")] = 40.0,
    overwrite: OverwriteOpt = False,
) -> None:
    """Record an NDI Aurora (via scikit-surgerynditracker) into the EM log that 'analyze' reads."""
    from ..devices.ndi import AuroraTracker, record_em

    check_number(duration_s, "--duration-s", lo=0.0, lo_open=True, hi=24 * 3600.0)
    check_number(rate_hz, "--rate-hz", lo=0.0, lo_open=True, hi=1000.0)
    outputs = Outputs((), overwrite)
    outputs.add(out_path)
    outputs.check()
    tracker = AuroraTracker(serial_port)
    try:
        n = record_em(tracker, out_path, duration_s, rate_hz)
    finally:
        tracker.close()
    out.print(f"{n} samples -> {out_path}")


@cli_errors
def actuate(
    targets: Annotated[str, typer.Argument(help="Target joint angles in deg, comma separated, e.g. 20,-15,0.")],
    tendon: Annotated[Path, typer.Option("--tendon", help="Tendon model (TOML) with geometry and servos.")],
    calibrated: Annotated[
        Path | None, typer.Option("--calibrated", help="Calibrated model (from 'analyze discrete') to use instead.")
    ] = None,
    start_deg: Annotated[float, typer.Option("--start-deg", help="Joint angle at the start.")] = 0.0,
    out_path: Annotated[Path | None, typer.Option("--out", help="CSV of the command sequence.")] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """The servo command sequence for a list of target angles (the actuation map): which motor pulls, in
    which regime, and both servo commands, from the derived tendon model or the calibrated one."""
    from ..tendon.actuation import actuation_sequence, parse_targets
    from ..tendon.fit import load_calibrated
    from ..tendon.model import load_tendon_joint
    from ..validation.report import write_tables_csv

    if out_path is not None:
        outputs = Outputs([tendon, calibrated], overwrite)
        outputs.add(out_path)
        outputs.check()
    joint = load_tendon_joint(tendon)
    model = load_calibrated(calibrated) if calibrated is not None else None
    steps = actuation_sequence(joint, parse_targets(targets), check_number(start_deg, "--start-deg"), model)
    for s in steps:
        out.print(f"{s.target_deg:7.2f} deg: motor {s.motor} {s.direction:<4}  servo1 {s.servo1_deg:8.3f} "
                  f"deg  servo2 {s.servo2_deg:8.3f} deg  ({s.model})")
    if out_path is not None:
        rows = [s.as_row() for s in steps]
        atomic_write(out_path, lambda p: write_tables_csv(rows, p))


@cli_errors
def measure_lines(
    image: Annotated[Path, typer.Argument(help="Side view of the instrument (PNG or JPEG).")],
    out_path: Annotated[Path, typer.Option("--out", help="CSV the angles are appended to.")] = Path("lines.csv"),
    points: Annotated[
        str | None,
        typer.Option("--points", help="x1,y1,x2,y2,x3,y3,x4,y4 in px: the two lines without clicking."),
    ] = None,
    port: Annotated[int, typer.Option("--port", help="Port of the local page (0: any free port).", min=0,
                                      max=65535)] = 0,
) -> None:
    """Angle between two lines drawn along the links on an image: click two points on the proximal link, then
    two on the distal link, in a local web page (or give --points). Each measurement is appended to --out."""
    from ..validation.drawn import LinesRecorder, serve_lines_page

    rec = LinesRecorder(image, out_path)
    if points is not None:
        try:
            vals = [float(v) for v in points.split(",")]
        except ValueError:
            raise ConfigError("--points wants eight numbers: x1,y1,x2,y2,x3,y3,x4,y4") from None
        angle = rec.record(vals)
        out.print(f"{image}: {angle:.2f} deg -> {out_path}")
        return
    serve_lines_page(rec, port, lambda url: out.print(f"open {url} and click the two lines; Ctrl-C to stop"))
