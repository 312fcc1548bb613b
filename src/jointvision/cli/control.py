"""'jointvision control': the joint driven to desired angles in closed loop through the camera."""


from pathlib import Path
from typing import Annotated

import typer

from ..files import check_number
from .common import LiveReport, OverwriteOpt, SimSeedOpt, cli_errors, out, progress_bar, warn
from .lab import (
    CameraFileOpt,
    EmRateOpt,
    JointFileOpt,
    NoEmOpt,
    RunEmToolsOpt,
    SerialOpt,
    ServosOpt,
    SimFaultOpt,
    SimResOpt,
    SimSupersampleOpt,
    SourceOpt,
    TendonFileOpt,
    VisionLossOpt,
    VisionTimeoutOpt,
    lab_options,
)


def register(app: typer.Typer) -> None:
    app.command("control")(control_cmd)


@cli_errors
def control_cmd(
    out_dir: Annotated[Path, typer.Option("--out", help="Session folder: control.csv (a row per tick), the lab "
                                          "runs' files, report/ (step-response metrics and plots).")],
    to: Annotated[float | None, typer.Option("--to", help="Drive to this angle (deg) and hold it --hold-s.")] = None,
    targets: Annotated[str | None, typer.Option("--targets", help="Angles (deg) held --hold-s each, e.g. "
                                                "10,25,40,-20,0.")] = None,
    trajectory: Annotated[Path | None, typer.Option("--trajectory", help="CSV with t_s, angle_deg: followed, "
                                                    "linearly interpolated.")] = None,
    protocol: Annotated[str | None, typer.Option("--protocol", help="The lab runs' 'discrete' protocol (each "
                                                 "target held --hold-s) or 'continuous' sweep.")] = None,
    hold_s: Annotated[float, typer.Option("--hold-s", help="How long each target is held, s.")] = 3.0,
    open_loop: Annotated[bool, typer.Option("--open-loop", help="Feedforward only (no vision correction), for "
                                            "comparison.")] = False,
    kp: Annotated[float, typer.Option("--kp", help="Proportional gain, deg of command per deg of error.")] = 0.4,
    ki: Annotated[float, typer.Option("--ki", help="Integral gain, 1/s.")] = 4.0,
    kd: Annotated[float, typer.Option("--kd", help="Derivative gain, s.")] = 0.0,
    servo_rate_deg_s: Annotated[float, typer.Option("--servo-rate-deg-s", help="Fastest change of a servo "
                                                    "command, deg/s.")] = 250.0,
    sim: Annotated[bool, typer.Option("--sim", help="The simulated rig in simulated time: servos with a rate "
                                      "limit and dead band, elastic tendons with backlash and friction, a joint "
                                      "built unlike the derived model, a rendered camera with latency.")] = False,
    source: SourceOpt = "0",
    camera: CameraFileOpt = None,
    joint: JointFileOpt = None,
    tendon: TendonFileOpt = None,
    calibrated: Annotated[Path | None, typer.Option("--calibrated", help="Calibrated model (from 'analyze "
                                                    "discrete') for the feedforward.")] = None,
    servos: ServosOpt = None,
    serial_port: SerialOpt = None,
    no_em: NoEmOpt = False,
    vision_loss: VisionLossOpt = "hold",
    vision_timeout_s: VisionTimeoutOpt = 2.0,
    em_tools: RunEmToolsOpt = "1,2",
    em_rate_hz: EmRateOpt = 40.0,
    sim_fault: SimFaultOpt = None,
    sim_resolution: SimResOpt = "640x480",
    sim_supersample: SimSupersampleOpt = 4,
    seed: SimSeedOpt = 0,
    serve: Annotated[bool, typer.Option(
        "--serve", help="Serve the live web view of the run (picture with overlay, angle plot, status).")] = False,
    host: Annotated[str, typer.Option(
        "--host", help="--serve: address to serve on (default 127.0.0.1, this computer only; 0.0.0.0 for every "
                       "network this computer is on: a warning lists the addresses).")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="--serve: port (another one is taken if it is in use).",
                                      min=1, max=65535)] = 8080,
    publish: Annotated[str | None, typer.Option(
        "--publish", help="Publish every estimate with ZeroMQ PUB as JointState-shaped JSON, e.g. "
                          "tcp://127.0.0.1:5556 (jointvision[live]).")] = None,
    udp: Annotated[str | None, typer.Option(
        "--udp", help="Send every estimate as a JSON datagram to HOST:PORT (MATLAB/Simulink, LabVIEW).")] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Drive the joint to desired angles: each camera frame the target is fed forward through the calibrated
    (or derived) tendon model and corrected by a PI controller on the filtered vision angle, within the servos'
    range and rate; frames without a usable angle hold the last command, an angle outside the joint's limits
    is driven no further; a stop (Ctrl-C, SIGTERM, a device failing) sends the servos to their safe position,
    confirmed by the controller; a vision loss (no usable angle for --vision-timeout-s) stops the run with the
    servos held where they are (--vision-loss hold) or at their safe position (--vision-loss safe)."""
    from ..app import lab as lab_app
    from ..app import live as live_app
    from ..lab.controller import ControlSettings, make_plan

    check_number(hold_s, "--hold-s", lo=0.1, hi=3600.0)
    plan = make_plan(to, targets, trajectory, protocol, hold_s)
    settings = ControlSettings(kp=kp, ki_per_s=ki, kd_s=kd, servo_rate_deg_s=servo_rate_deg_s, open_loop=open_loop)
    opts = lab_options(sim, source, camera, joint, tendon, calibrated, servos, serial_port, no_em, sim_resolution,
                       seed, sim_supersample, vision_loss, vision_timeout_s, sim_fault, em_tools,
                       em_rate_hz)
    live = live_app.LiveOptions(serve, host, port, publish, udp)
    report = LiveReport()
    # a progress bar unless the live outputs speak on the terminal meanwhile
    with progress_bar("control", None) as update:
        res = lab_app.control(out_dir, plan, opts, settings, overwrite, live=live, on_live=report.on_live,
                              on_message=report.on_message,
                              on_progress=None if live.any else lambda done, total, info: update(done, info, total))
    report.summary()
    warn(res.notes)
    out.print(f"{res.ticks} control ticks ({res.held_ticks} held without usable vision), "
              f"{'open' if open_loop else 'closed'} loop -> {out_dir}/control.csv, report in {out_dir}/report")
    for m in res.metrics:
        out.print(f"  {m.from_deg:6.1f} -> {m.target_deg:6.1f} deg: rise {m.rise_s:.2f} s, overshoot "
                  f"{m.overshoot_deg:.2f} deg, settling {m.settling_s:.2f} s, steady-state error "
                  f"{m.steady_error_deg:+.2f} deg")
