"""'experiment', 'control', 'taut' and 'simulate': lab runs on the lab's devices or the simulated rig."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..devices.clock import HostClock
from ..devices.ndi import AuroraTracker, record_em
from ..errors import ConfigError
from ..files import Outputs, atomic_write, check_number, claims_folder, folder_claim, staged_folder
from ..io.frame import FrameSink
from ..lab.controller import ControlResult, ControlSettings, run_control
from ..lab.experiment import (
    SIDE_DIR,
    ContinuousSettings,
    DiscreteSettings,
    SessionResult,
    TautResult,
    TautSettings,
    run_continuous,
    run_discrete,
    run_taut,
    session_outputs,
)
from ..lab.protocols import Plan
from ..lab.rig import LabOptions, Rig, check_sim_options, lab_rig
from ..tendon.actuation import ActuationStep, actuation_sequence, parse_targets
from ..tendon.fit import load_calibrated
from ..tendon.model import load_tendon_joint, save_tendon_joint
from ..validation.report import write_tables_csv
from .live import LiveOptions, open_live_sinks
from .reports import control_report, report_outputs


def open_rig(out_dir: Path | None, opts: LabOptions) -> Rig:
    """The rig ``opts`` asks for: the simulated one (``--sim``; its joint and tendon files into ``out_dir``) or the
    lab's devices. The renderer is loaded for the simulated rig only."""
    if opts.sim:
        from ..sim.rig import sim_rig

        return sim_rig(out_dir, opts)
    return lab_rig(opts)


@claims_folder("out_dir")
def experiment(kind: str, out_dir: Path, opts: LabOptions,
               settings: DiscreteSettings | ContinuousSettings | None = None, overwrite: bool = False,
               on_progress: Callable[[int, int, str], None] | None = None) -> SessionResult:
    """'jointvision experiment discrete|continuous': the run into the session folder ``out_dir`` (see
    ``lab.experiment``); its files are checked before any device is opened. ``progress``: a line as each hold
    (part) begins, with the time left."""

    if kind not in ("discrete", "continuous"):
        raise ConfigError(f"the experiment is discrete or continuous, not {kind!r}")
    check_sim_options(opts)
    inputs = [opts.camera, opts.joint, opts.tendon, opts.calibrated, opts.servos]
    session_outputs(out_dir, inputs, overwrite, ("joint.toml", "tendon.toml") if opts.sim else ())
    if opts.side_camera is not None:
        if kind != "discrete":
            raise ConfigError("--side-camera takes a still per hold: for 'experiment discrete'")
        if (out_dir / SIDE_DIR).exists() and not overwrite:
            raise ConfigError(f"{out_dir / SIDE_DIR} exists: give --overwrite to replace its stills, or another --out")
    rig = open_rig(out_dir, opts)
    if kind == "discrete":
        return run_discrete(rig, out_dir, settings or DiscreteSettings(), on_progress)
    return run_continuous(rig, out_dir, settings or ContinuousSettings(), on_progress)


@claims_folder("out_dir")
def control(out_dir: Path, plan: Plan, opts: LabOptions, settings: ControlSettings | None = None,
            overwrite: bool = False,
            report: bool = True, live: LiveOptions | None = None,
            on_live: Callable[[list[FrameSink]], None] | None = None,
            on_message: Callable[[str], None] | None = None,
            on_progress: Callable[[int, int, str], None] | None = None) -> ControlResult:
    """'jointvision control': the joint driven along ``plan`` (``control.Plan``) in closed loop (or open loop)
    into the session folder ``out_dir`` (the lab runs' files and ``control.csv``), then the report in
    ``out_dir/report``: step-response metrics and plots. ``--sim`` uses ``CONTROL_SIM_PLANT`` unless
    ``opts.sim_plant`` says otherwise. ``live``: the web view and the streams, as for 'track' (the page's
    zero and record buttons are not offered: the session folder records the run)."""
    from dataclasses import replace as _replace


    settings = settings or ControlSettings()
    inputs = [opts.camera, opts.joint, opts.tendon, opts.calibrated, opts.servos]
    check_sim_options(opts)
    extra = ("control.csv", "joint.toml", "tendon.toml") if opts.sim else ("control.csv",)
    report_names = ("report/report.html", "report/steps.csv") if report else ()
    session_outputs(out_dir, inputs, overwrite, (*extra, *report_names))
    if live is not None and live.any:
        live_outputs = Outputs([p for p in inputs if p is not None], overwrite)
        live.check_outputs(live_outputs)
        live_outputs.check()
    if opts.sim:
        from ..sim.rig import CONTROL_SIM_PLANT  # the renderer, for the simulated rig only

        opts = _replace(opts, sim_plant={**CONTROL_SIM_PLANT, **opts.sim_plant})
    rig = open_rig(out_dir, opts)
    if live is not None and live.any:
        try:
            rig.sinks = open_live_sinks(live, rig.camera, lambda: rig.joint, None, on_message or (lambda _m: None))
        except BaseException:
            for close in (rig.servos.close, rig.close):
                close()
            raise
        if on_live is not None:
            on_live(rig.sinks)
    lo, hi = rig.joint.limits_deg
    lim = rig.derived.limit_deg
    settings = _replace(settings, stall_s=opts.stop.vision_timeout_s,  # the run's vision-loss timeout
                        joint_limits_deg=(max(lo, -lim, settings.joint_limits_deg[0]),
                                                    min(hi, lim, settings.joint_limits_deg[1])))
    res = run_control(rig, out_dir, plan, settings, on_progress)
    if report:
        res.metrics = control_report(out_dir, plan)
    return res


def taut(tendon: Path, opts: LabOptions, settings: TautSettings | None = None) -> list[TautResult]:
    """'jointvision taut': per motor, the servo angle at which its tendon becomes taut at 0 deg (the servo
    stepped in until the vision angle starts to move), written to the tendon file's ``taut_deg`` (in place,
    atomically; the rest of the file kept)."""
    from dataclasses import replace as _replace


    check_sim_options(opts, ("tendon",))
    outputs = Outputs([opts.camera, opts.joint, opts.servos])
    outputs.add(tendon, in_place=True)
    outputs.check()
    joint = load_tendon_joint(tendon)
    opts = _replace(opts, tendon=tendon)
    rig = open_rig(None, opts)
    rig.derived = joint
    results = run_taut(rig, settings or TautSettings())
    new = {r.motor: r.taut_deg for r in results}
    joint = _replace(joint, motor1=_replace(joint.motor1, taut_deg=round(new[1], 3)),
                     motor2=_replace(joint.motor2, taut_deg=round(new[2], 3)))
    save_tendon_joint(joint, tendon)
    return results


def simulate_experiment(kind: str, out_dir: Path, overwrite: bool = False, **options: Any) -> Any:
    """'jointvision simulate discrete|continuous': the experiment's files (as a lab records them) in
    ``out_dir``, with the simulated truth beside them."""
    from ..sim.experiment import simulate_continuous, simulate_discrete  # the renderer, for this command only

    names = {"discrete": ["protocol.csv", "vision.csv", "em.csv", "tendon.toml", "truth.csv", "svg"],
             "continuous": ["vision.csv", "em.csv"]}[kind]
    with folder_claim(out_dir):  # one run at a time
        if not overwrite and any((out_dir / n).exists() for n in names):
            taken = [n for n in names if (out_dir / n).exists()]
            raise ConfigError(f"{out_dir} holds {', '.join(taken)}: give --overwrite to replace them, or another "
                              "--out")
        report_outputs(out_dir, [n for n in names if n != "svg"], (), True)
        with staged_folder(out_dir) as stage:  # all the files, or none (a full disk, an error, Ctrl-C)
            if kind == "discrete":
                return simulate_discrete(stage, **options)
            return simulate_continuous(stage, **options)


def record_em_file(out_path: Path, duration_s: float = 30.0, serial_port: str | None = None, rate_hz: float = 40.0,
                   overwrite: bool = False) -> int:
    """'jointvision record-em': an NDI Aurora recorded into the EM log that 'analyze' reads, each sample stamped
    from the device's frame number on the host's monotonic clock (s since the start); the tracker is closed
    however the recording ends. Returns the number of samples."""
    check_number(duration_s, "--duration-s", lo=0.0, lo_open=True, hi=24 * 3600.0)
    check_number(rate_hz, "--rate-hz", lo=0.0, lo_open=True, hi=1000.0)
    outputs = Outputs((), overwrite)
    outputs.add(out_path)
    outputs.check()
    tracker = AuroraTracker(serial_port)
    clock = HostClock()
    try:
        return record_em(tracker, out_path, duration_s, rate_hz, now=clock.now)
    finally:
        tracker.close()


def actuation_table(targets: str, tendon: Path, calibrated: Path | None = None, start_deg: float = 0.0,
                    out_path: Path | None = None, overwrite: bool = False) -> list[ActuationStep]:
    """'jointvision actuate': the servo command sequence for the comma-separated target angles ``targets``
    (deg) from the derived tendon model, or the calibrated one; written to ``out_path`` as CSV when given."""
    if out_path is not None:
        outputs = Outputs([tendon, calibrated], overwrite)
        outputs.add(out_path)
        outputs.check()
    joint = load_tendon_joint(tendon)
    model = load_calibrated(calibrated) if calibrated is not None else None
    steps = actuation_sequence(joint, parse_targets(targets), check_number(start_deg, "--start-deg"), model)
    if out_path is not None:
        rows = [s.as_row() for s in steps]
        atomic_write(out_path, lambda p: write_tables_csv(rows, p))
    return steps
