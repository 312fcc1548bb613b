"""Commands of the validation experiments: analyze, simulate, record-em, actuate, measure-lines."""


from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from ..errors import ConfigError
from ..files import check_number
from .common import OverwriteOpt, SimSeedOpt, cli_errors, out, progress_bar, warn

if TYPE_CHECKING:
    import numpy as np

    from ..lab.rig import LabOptions

analyze_app = typer.Typer(no_args_is_help=True, help="Validation experiments: errors against a gold standard.")
experiment_app = typer.Typer(no_args_is_help=True, help="Lab runs: the servos driven, the camera tracked and the EM "
                             "sensor recorded on one clock, into a session folder for 'analyze'.")
simulate_app = typer.Typer(no_args_is_help=True, help="Simulated experiments with known truth, for 'analyze'.")


def register(app: typer.Typer) -> None:
    app.add_typer(analyze_app, name="analyze")
    app.add_typer(simulate_app, name="simulate")
    app.add_typer(experiment_app, name="experiment")
    app.command("record-em")(record_em_cmd)
    app.command(context_settings={"ignore_unknown_options": True})(actuate)
    app.command("measure-lines")(measure_lines)
    app.command("taut")(taut_cmd)


EmOpt = Annotated[Path | None, typer.Option("--em", help="EM recording (NDI export CSV or jointvision EM log).")]
EmToolsOpt = Annotated[str, typer.Option("--em-tools", help="EM tools: proximal,distal (ports or names); "
                                         "default 1,2, or the session's.")]
EmAxisOpt = Annotated[
    str, typer.Option("--em-axis", help="Hinge axis in the proximal EM sensor's frame, or 'auto' (from the motion).")
]
ReportOpt = Annotated[Path | None, typer.Option(
    "--out", help="Folder for report.html and the tables (CSV); default report, or SESSION/report.")]
ExperimentDirOpt = Annotated[Path, typer.Option("--out", help="Folder for the experiment's files.")]
PdfOpt = Annotated[bool, typer.Option("--pdf", help="Also write report.pdf.")]


def _tools(em_tools: str) -> tuple[str, str]:
    tools = tuple(t.strip() for t in em_tools.split(","))
    if len(tools) != 2 or not all(tools):
        raise ConfigError(f"--em-tools wants two tools, proximal,distal, not {em_tools!r}")
    return tools[0], tools[1]


def _em_args(em_tools: str, em_axis: str) -> "tuple[tuple[str, str] | None, np.ndarray | None]":
    """The tools (None when not given: the session's, or 1,2) and the axis (None: from the motion)."""
    from ..geometry import parse_axis

    tools = _tools(em_tools) if em_tools.strip() else None
    if em_axis.strip().lower() == "auto":
        return tools, None
    try:
        return tools, parse_axis(em_axis)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


SessionArg = Annotated[
    Path | None, typer.Argument(metavar="SESSION", help="Session folder written by 'jointvision experiment' "
                                "(instead of the files).")
]


def _files_or_session(session: Path | None, **files: Path | None) -> None:
    if session is None:
        missing = [f"--{k}" for k, v in files.items() if v is None]
        if missing:
            raise ConfigError(f"give a SESSION folder or {', '.join(missing)}")


@analyze_app.command("discrete")
@cli_errors
def analyze_discrete_cmd(
    session: SessionArg = None,
    protocol: Annotated[Path | None, typer.Option("--protocol", help="Protocol CSV: one row per held angle.")] = None,
    vision: Annotated[Path | None, typer.Option("--vision", help="CSV written by 'jointvision track'.")] = None,
    out_dir: ReportOpt = None,
    em: EmOpt = None,
    em_tools: EmToolsOpt = "",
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
    from ..app import reports as reports_app

    tools, axis = _em_args(em_tools, em_axis)
    _files_or_session(session, protocol=protocol, vision=vision)
    if session is not None:
        out_dir = out_dir or session / "report"
        options = {k: v for k, v in (("tendon", tendon), ("readings_per_hold", readings)) if v is not None}
        res = reports_app.session_discrete_report(session, out_dir, pdf, overwrite, em_tools=tools, em_axis=axis,
                                                svg_dir=svg_dir, gold=gold, lines=lines, **options)
    else:
        out_dir = out_dir or Path("report")
        res = reports_app.discrete_report(protocol, vision, out_dir, em, tools or ("1", "2"), axis, tendon, svg_dir,
                                          gold, pdf, overwrite, readings, lines)
    warn(res.notes)
    for e in res.errors:
        out.print(f"{e['method']:<38} RMS {e['rms_error_deg']:7.3f}  max {e['abs_max_error_deg']:7.3f}  "
                  f"mean {e['mean_error_deg']:+7.3f}  std {e['std_error_deg']:6.3f} deg  (n {e['n']})")
    for e in res.errors:
        if e.get("scored_on", "every hold") != "every hold":
            out.print(f"{e['method']}: scored on {e['scored_on']}")
    out.print("-> " + ", ".join(str(p) for p in res.written))


@analyze_app.command("continuous")
@cli_errors
def analyze_continuous_cmd(
    session: SessionArg = None,
    vision: Annotated[Path | None, typer.Option("--vision", help="CSV written by 'jointvision track'.")] = None,
    em: EmOpt = None,
    out_dir: ReportOpt = None,
    em_tools: EmToolsOpt = "",
    em_axis: EmAxisOpt = "auto",
    zero_s: Annotated[float, typer.Option("--zero-s", help="EM zero: the first seconds, joint at 0 deg (a session: "
                                          "its rest hold).")] = 0.5,
    max_lag_s: Annotated[float, typer.Option("--max-lag-s", help="Largest lag searched, s.")] = 3.0,
    pdf: PdfOpt = False,
    overwrite: OverwriteOpt = False,
) -> None:
    """Continuous motion: vision and EM on one time base, the lag between them by cross-correlation (to a
    fraction of a frame; the EM axis sign chosen at the best lag; refused at the edge of the searched range, at
    a poor correlation or when another lag fits almost as well), and the errors after alignment, at rest and
    in motion."""
    from ..app import reports as reports_app

    tools, axis = _em_args(em_tools, em_axis)
    _files_or_session(session, vision=vision, em=em)
    if session is not None:
        out_dir = out_dir or session / "report"
        res = reports_app.session_continuous_report(session, out_dir, pdf, overwrite, em_tools=tools, em_axis=axis,
                                                  zero_s=zero_s, max_lag_s=max_lag_s)
    else:
        out_dir = out_dir or Path("report")
        res = reports_app.continuous_report(vision, em, out_dir, tools or ("1", "2"), axis, zero_s, max_lag_s, pdf,
                                            overwrite)
    warn(res.notes)
    out.print(f"EM lags vision by {res.lag_s * 1000:+.1f} ms (correlation {res.correlation:.4f}); after alignment "
              f"RMS {res.stats_aligned['rms_error_deg']:.3f} deg, max {res.stats_aligned['abs_max_error_deg']:.3f} "
              f"deg")
    for name, st in (("at rest", res.stats_rest), ("in motion", res.stats_motion)):
        if st is not None:
            out.print(f"  {name:<10} RMS {st['rms_error_deg']:.3f} deg, max {st['abs_max_error_deg']:.3f} deg "
                      f"(n {st['n']})")
    out.print("-> " + ", ".join(str(p) for p in res.written))


def _resolution(text: str) -> tuple[int, int]:
    from ..io.capture import parse_resolution

    try:
        res = parse_resolution(text)
    except ConfigError:
        res = None
    if res is None or not (64 <= res[0] <= 4096 and 48 <= res[1] <= 4096):
        raise ConfigError(f"--sim-resolution wants WIDTHxHEIGHT between 64x48 and 4096x4096, not {text!r}")
    return res


SessionOutOpt = Annotated[Path, typer.Option("--out", help="Session folder: session.toml, vision.csv, em.csv, "
                                             "commands.csv, protocol.csv.")]
SimOpt = Annotated[bool, typer.Option("--sim", help="The simulated rig: rendered camera, simulated EM sensor, a "
                                      "joint built unlike the derived model, with hysteresis (simulated time).")]
SourceOpt = Annotated[str, typer.Option("--source", help="Camera index of the lab's camera.")]
CameraFileOpt = Annotated[Path | None, typer.Option("--camera", help="Camera file of the lab's camera.")]
JointFileOpt = Annotated[Path | None, typer.Option("--joint", help="Joint file (from 'zero', 'hinge').")]
TendonFileOpt = Annotated[Path | None, typer.Option("--tendon", help="Derived tendon model (TOML): the servo "
                                                    "commands and the safe position.")]
ServosOpt = Annotated[Path | None, typer.Option("--servos", help="Servo file (TOML): the Phidget channels of motor1 "
                                                "and motor2.")]
SerialOpt = Annotated[str | None, typer.Option("--serial-port", help="The Aurora's serial port.")]
NoEmOpt = Annotated[bool, typer.Option("--no-em", help="No EM sensor.")]
SimResOpt = Annotated[str, typer.Option("--sim-resolution", help="--sim: the camera's WIDTHxHEIGHT.")]
LatencyFileOpt = Annotated[Path | None, typer.Option(
    "--latency", help="The camera's latency file from 'jointvision latency' (its latency_s): the frames are stamped "
    "at their exposure (the arrival in vision.csv's arrival_time_s).")]
CameraLatencyOpt = Annotated[float, typer.Option(
    "--camera-latency-ms", help="The camera's measured latency, ms, instead of --latency.")]
SideCameraOpt = Annotated[str | None, typer.Option(
    "--side-camera", help="A second camera filming the joint from the side: its index (with --sim: 'sim', a "
    "rendered side view); a still per hold into SESSION/side/step_NNN.png, named in protocol.csv's svg column, "
    "for 'measure-lines' and 'analyze discrete --lines'.")]
SimCameraLatencyOpt = Annotated[float | None, typer.Option(
    "--sim-camera-latency-s", help="--sim: the simulated camera's true delay from exposure to delivery, s.")]
SimEmLatencyOpt = Annotated[float | None, typer.Option(
    "--sim-em-latency-s", help="--sim: the simulated EM sensor's own latency, s: it shows the joint that long late "
    "(a delay its frame numbers do not remove).")]
VisionLossOpt = Annotated[str, typer.Option(
    "--vision-loss", help="When the vision is lost (no usable angle for --vision-timeout-s) the run stops and "
    "the servos are held where they are ('hold'), or sent to their safe position without vision ('safe').")]
SimFaultOpt = Annotated[list[str] | None, typer.Option(
    "--sim-fault", help="--sim: inject a fault (repeatable): vision-loss@T:DURATION, servo-detach@T[:DURATION], "
    "em-freeze@T, camera-freeze@T (T: s on the session clock).")]
EmRateOpt = Annotated[float, typer.Option("--em-rate-hz", help="The Aurora's frame rate (its library does not "
                                          "report it): the pace of the reads and the time of its frame numbers.")]
RunEmToolsOpt = Annotated[str, typer.Option("--em-tools", help="The EM tools (ports or names): proximal,distal.")]
VisionTimeoutOpt = Annotated[float, typer.Option("--vision-timeout-s", help="How long without a usable angle "
                                                 "is a vision loss, s.")]
SimSupersampleOpt = Annotated[int, typer.Option("--sim-supersample", help="--sim: subsamples per pixel and axis of "
                                                "the renderer (1: fastest).", min=1, max=8)]


def lab_options(sim: bool, source: str, camera: Path | None, joint: Path | None, tendon: Path | None,
                 calibrated: Path | None, servos: Path | None, serial_port: str | None, no_em: bool,
                 sim_resolution: str, seed: int, supersample: int, vision_loss: str = "hold",
                 vision_timeout_s: float = 2.0, sim_fault: list[str] | None = None,
                 em_tools: str = "1,2", em_rate_hz: float = 40.0, latency: Path | None = None,
                 camera_latency_ms: float = 0.0, sim_camera_latency_s: float | None = None,
                 sim_em_latency_s: float | None = None,
                 side_camera: str | None = None) -> "LabOptions":
    from ..lab.rig import LabOptions, sim_latencies
    from ..lab.safety import StopSettings

    faults: dict = {}
    if sim_fault:
        if not sim:
            raise ConfigError("--sim-fault is for the simulated rig (--sim)")
        from ..sim.faults import parse_sim_faults

        faults = parse_sim_faults(sim_fault)
    from ..app.latency import camera_latency_s
    return LabOptions(sim, source, camera, joint, tendon, calibrated, servos, serial_port, not no_em,
                      _resolution(sim_resolution), seed, sim_supersample=supersample, sim_faults=faults,
                      stop=StopSettings(vision_loss, vision_timeout_s), em_tools=_tools(em_tools),
                      camera_latency_s=camera_latency_s(latency, camera_latency_ms),
                      sim_plant=sim_latencies(sim, sim_camera_latency_s, sim_em_latency_s), side_camera=side_camera,
                      em_rate_hz=check_number(em_rate_hz, "--em-rate-hz", lo=1.0, hi=1000.0))


def _session_printed(res: object, out_dir: Path, kind: str) -> None:
    warn(res.notes)
    out.print(f"{res.holds} holds, {res.frames} frames, {res.em_samples} EM samples -> {out_dir}; analyse with: "
              f"jointvision analyze {kind} {out_dir}")


@experiment_app.command("discrete")
@cli_errors
def experiment_discrete_cmd(
    out_dir: SessionOutOpt,
    sim: SimOpt = False,
    source: SourceOpt = "0",
    camera: CameraFileOpt = None,
    joint: JointFileOpt = None,
    tendon: TendonFileOpt = None,
    calibrated: Annotated[Path | None, typer.Option("--calibrated", help="Calibrated model (from 'analyze "
                                                    "discrete') for the pulling motor's commands.")] = None,
    servos: ServosOpt = None,
    serial_port: SerialOpt = None,
    no_em: NoEmOpt = False,
    step_deg: Annotated[float, typer.Option("--step-deg", help="Angle step of the protocol.")] = 5.0,
    max_deg: Annotated[float, typer.Option("--max-deg", help="Largest angle of the protocol.")] = 40.0,
    readings: Annotated[int, typer.Option("--readings", help="Vision readings each hold is kept for.", min=1,
                                          max=10000)] = 15,
    settle_s: Annotated[float, typer.Option("--settle-s", help="Wait after each command before the readings.")] = 0.5,
    max_hold_s: Annotated[float, typer.Option("--max-hold-s", help="Longest hold (a hold short of readings is "
                                              "warned by 'analyze').")] = 10.0,
    vision_loss: VisionLossOpt = "hold",
    vision_timeout_s: VisionTimeoutOpt = 2.0,
    em_tools: RunEmToolsOpt = "1,2",
    em_rate_hz: EmRateOpt = 40.0,
    sim_fault: SimFaultOpt = None,
    sim_resolution: SimResOpt = "640x480",
    sim_supersample: SimSupersampleOpt = 4,
    seed: SimSeedOpt = 0,
    latency: LatencyFileOpt = None,
    camera_latency_ms: CameraLatencyOpt = 0.0,
    sim_camera_latency_s: SimCameraLatencyOpt = None,
    sim_em_latency_s: SimEmLatencyOpt = None,
    side_camera: SideCameraOpt = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """The discretized-angle experiment: the servos driven through -max..max deg in steps (out and back,
    through the derived or the calibrated model), each hold kept until --readings vision readings after
    --settle-s, with the EM sensor recorded beside; the protocol is written with its hold times."""
    from ..app import lab as lab_app
    from ..lab.experiment import DiscreteSettings

    check_number(step_deg, "--step-deg", lo=0.5, hi=90.0)
    check_number(max_deg, "--max-deg", lo=step_deg, hi=90.0)
    check_number(settle_s, "--settle-s", lo=0.0, hi=60.0)
    check_number(max_hold_s, "--max-hold-s", lo=0.1, hi=3600.0)
    opts = lab_options(sim, source, camera, joint, tendon, calibrated, servos, serial_port, no_em, sim_resolution,
                       seed, sim_supersample, vision_loss, vision_timeout_s, sim_fault, em_tools, em_rate_hz, latency,
                       camera_latency_ms, sim_camera_latency_s, sim_em_latency_s, side_camera)
    with progress_bar("experiment", None) as update:
        res = lab_app.experiment("discrete", out_dir, opts, DiscreteSettings(step_deg, max_deg, readings, settle_s,
                                                                               max_hold_s), overwrite,
                                 lambda done, total, info: update(done, info, total))
    _session_printed(res, out_dir, "discrete")


@experiment_app.command("continuous")
@cli_errors
def experiment_continuous_cmd(
    out_dir: SessionOutOpt,
    sim: SimOpt = False,
    source: SourceOpt = "0",
    camera: CameraFileOpt = None,
    joint: JointFileOpt = None,
    tendon: TendonFileOpt = None,
    servos: ServosOpt = None,
    serial_port: SerialOpt = None,
    no_em: NoEmOpt = False,
    amplitude_deg: Annotated[float, typer.Option("--amplitude-deg", help="Largest angle of the sweep.")] = 40.0,
    period_s: Annotated[float, typer.Option("--period-s", help="Length of one cycle of the sweep, s.")] = 8.0,
    cycles: Annotated[int, typer.Option("--cycles", help="Cycles of the sweep.", min=1, max=100)] = 2,
    rest_s: Annotated[float, typer.Option("--rest-s", help="Rest at 0 deg before and after (the EM's zero).")] = 1.5,
    vision_loss: VisionLossOpt = "hold",
    vision_timeout_s: VisionTimeoutOpt = 2.0,
    em_tools: RunEmToolsOpt = "1,2",
    em_rate_hz: EmRateOpt = 40.0,
    sim_fault: SimFaultOpt = None,
    sim_resolution: SimResOpt = "640x480",
    sim_supersample: SimSupersampleOpt = 4,
    seed: SimSeedOpt = 0,
    latency: LatencyFileOpt = None,
    camera_latency_ms: CameraLatencyOpt = 0.0,
    sim_camera_latency_s: SimCameraLatencyOpt = None,
    sim_em_latency_s: SimEmLatencyOpt = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """The servo sweep: a rest at 0 deg, --cycles sine cycles through +-amplitude (both servos commanded through
    the derived model at every frame; at 100 Hz with --sim), a rest at 0 deg; vision and EM recorded on one
    clock."""
    from ..app import lab as lab_app
    from ..lab.experiment import ContinuousSettings

    check_number(amplitude_deg, "--amplitude-deg", lo=1.0, hi=90.0)
    check_number(period_s, "--period-s", lo=0.5, hi=3600.0)
    check_number(rest_s, "--rest-s", lo=0.6, hi=600.0)
    opts = lab_options(sim, source, camera, joint, tendon, None, servos, serial_port, no_em, sim_resolution, seed,
                       sim_supersample, vision_loss, vision_timeout_s, sim_fault, em_tools, em_rate_hz, latency,
                       camera_latency_ms, sim_camera_latency_s, sim_em_latency_s)
    with progress_bar("experiment", None) as update:
        res = lab_app.experiment("continuous", out_dir, opts, ContinuousSettings(amplitude_deg, period_s, cycles,
                                                                                   rest_s), overwrite,
                                 lambda done, total, info: update(done, info, total))
    _session_printed(res, out_dir, "continuous")


@cli_errors
def taut_cmd(
    tendon: Annotated[Path, typer.Option("--tendon", help="Tendon file whose taut_deg are measured (updated in "
                                         "place).")],
    sim: SimOpt = False,
    source: SourceOpt = "0",
    camera: CameraFileOpt = None,
    joint: JointFileOpt = None,
    servos: ServosOpt = None,
    step_deg: Annotated[float, typer.Option("--step-deg", help="Servo step, deg.")] = 0.5,
    slack_deg: Annotated[float, typer.Option("--slack-deg", help="Start this far paid out below taut_deg.")] = 15.0,
    readings: Annotated[int, typer.Option("--readings", help="Vision readings per step (median).", min=1,
                                          max=1000)] = 5,
    settle_s: Annotated[float, typer.Option("--settle-s", help="Wait after each step.")] = 0.3,
    threshold_deg: Annotated[float, typer.Option("--threshold-deg", help="Angle change that counts as "
                                                 "moving.")] = 0.4,
    sim_resolution: SimResOpt = "640x480",
    sim_supersample: SimSupersampleOpt = 4,
    seed: SimSeedOpt = 0,
) -> None:
    """Find, per motor, the servo angle at which its tendon becomes taut at 0 deg: both tendons paid out, the
    motor's servo stepped in until the vision angle starts to move; written to the tendon file's taut_deg."""
    from ..app import lab as lab_app
    from ..lab.experiment import TautSettings
    from ..lab.rig import LabOptions

    check_number(step_deg, "--step-deg", lo=0.01, hi=10.0)
    check_number(slack_deg, "--slack-deg", lo=step_deg, hi=90.0)
    check_number(settle_s, "--settle-s", lo=0.0, hi=60.0)
    check_number(threshold_deg, "--threshold-deg", lo=0.01, hi=20.0)
    opts = lab_options(sim, source, camera, joint, tendon, None, servos, None, True, sim_resolution, seed,
                        sim_supersample)
    opts = LabOptions(**{**vars(opts), "em": False})
    res = lab_app.taut(tendon, opts, TautSettings(slack_deg, step_deg, readings, settle_s, threshold_deg))
    for r in res:
        out.print(f"motor {r.motor}: taut at servo {r.taut_deg:.2f} deg (joint resting at {r.rest_deg:+.2f} deg; "
                  f"{r.steps} steps)")
    out.print(f"-> {tendon}")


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
    from ..app import lab as lab_app

    check_number(step_deg, "--step-deg", lo=0.5, hi=40.0)
    with progress_bar("simulate", None) as update:
        steps = lab_app.simulate_experiment("discrete", out_dir, overwrite, seed=seed, step_deg=step_deg,
                                            readings=readings,
                                            on_progress=lambda done, total: update(done, "vision frames", total))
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
    from ..app import lab as lab_app

    check_number(duration_s, "--duration-s", lo=1.0, hi=600.0)
    check_number(em_delay_s, "--em-delay-s", lo=-5.0, hi=5.0)
    with progress_bar("simulate", None) as update:
        info = lab_app.simulate_experiment("continuous", out_dir, overwrite, seed=seed, duration_s=duration_s,
                                           em_delay_s=em_delay_s,
                                           on_progress=lambda done, total: update(done, "vision frames", total))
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
    """Record an NDI Aurora (via scikit-surgerynditracker) into the EM log that 'analyze' reads: each sample
    stamped from the device's frame number on the host's monotonic clock (s since the start)."""
    from ..app import lab as lab_app

    n = lab_app.record_em_file(out_path, duration_s, serial_port, rate_hz, overwrite)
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
    from ..app import lab as lab_app

    for s in lab_app.actuation_table(targets, tendon, calibrated, start_deg, out_path, overwrite):
        out.print(f"{s.target_deg:7.2f} deg: motor {s.motor} {s.direction:<4}  servo1 {s.servo1_deg:8.3f} "
                  f"deg  servo2 {s.servo2_deg:8.3f} deg  ({s.model})")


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
