"""Commands that measure the joint: zero, hinge, track and the demo."""


from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from .common import (
    AutofocusOpt,
    AxisOpt,
    CameraOpt,
    DictOpt,
    DistOpt,
    ExposureOpt,
    FourccOpt,
    FpsOpt,
    FramesOpt,
    JointOpt,
    LiveReport,
    OverwriteOpt,
    PlatformOpt,
    ProxOpt,
    ResolutionOpt,
    SimDurOpt,
    SimMotionOpt,
    SimSceneOpt,
    SimSeedOpt,
    SizeOpt,
    SourceArg,
    camera_settings,
    cli_errors,
    err,
    frame_counter,
    out,
    progress_bar,
    show_granted,
    warn,
)

if TYPE_CHECKING:
    from ..app import inputs as inputs_app
    from ..io.capture import CameraSettings
    from ..io.sinks import TrackRow
    from ..joint.chain import ChainModel
    from ..joint.model import JointModel
    from ..sim.motion import Motion


def register(app: typer.Typer) -> None:
    app.command()(zero)
    app.command()(hinge)
    app.command("learn-markers")(learn_markers)
    app.command("track")(track_cmd)
    app.command()(recover)
    app.command()(smooth)
    app.command()(demo)


@cli_errors
def smooth(
    csv_path: Annotated[Path, typer.Argument(help="CSV written by 'jointvision track'.")],
    out_path: Annotated[Path, typer.Option("--out", help="CSV to write: the input with the smoothed angle.")] = Path(
        "smoothed.csv"),
    method: Annotated[str, typer.Option("--method", help="rts (Rauch-Tung-Striebel) or gaussian (kernel).")] = "rts",
    width_s: Annotated[float, typer.Option("--width-s", help="gaussian: the kernel's 1-sigma width, s.")] = 0.1,
    overwrite: OverwriteOpt = False,
) -> None:
    """Smooth a recording offline: every frame's angle estimated from the frames before and after it (weighted by
    each frame's sigma_deg); adds angle_smoothed_deg and sigma_smoothed_deg."""
    from ..app import track as track_app

    n = track_app.smooth_file(csv_path, out_path, method, width_s, overwrite)
    out.print(f"{n} frames smoothed ({method}) -> {out_path}")


SetupMotionOpt = Annotated[str | None, typer.Option(
    "--sim-motion", help="sim source: 'smooth' or 'sweep' (default: the command's own: the joint locked at 0 deg for "
    "'zero', a 40 deg sweep for 'hinge', a tour around the instrument for 'learn-markers').")]


def setup_motion(kind: str | None, duration_s: float, default: "Motion") -> "Motion":
    """The simulated motion of 'zero', 'hinge' and 'learn-markers': ``default`` unless --sim-motion is given."""
    from ..sim.motion import Motion

    return default if kind is None else Motion(kind=kind, duration_s=duration_s)


@cli_errors
def recover(
    path: Annotated[Path, typer.Argument(help="An MCAP file, or the temporary folder .NAME.XXXXXXXX.partial of a "
                                              "ROS 2 bag, left by a run that was killed.")],
    out_path: Annotated[Path | None, typer.Option(
        "--out", help="Where to write (default: NAME-recovered.mcap beside an MCAP, the bag NAME beside its "
                      "temporary folder).")] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Recover the logs of a run that was killed (kill -9, a power cut): what was written of an MCAP or a ROS 2
    bag up to its last flush (about once a second) as a whole file that readers open. The input is left as it
    is. A run stopped by Ctrl-C, SIGTERM or SIGHUP finishes its logs itself."""
    from ..app import live as live_app

    res = live_app.recover_log(path, out_path, overwrite)
    out.print(f"{res.messages} messages recovered ({res.duration_s:.3f} s) -> {res.out}")


@cli_errors
def zero(
    source: SourceArg,
    out_path: Annotated[Path, typer.Option("--out", help="Joint file (TOML) to write.")] = Path("joint.toml"),
    camera: CameraOpt = None,
    joint: JointOpt = None,
    dictionary: DictOpt = None,
    proximal_id: ProxOpt = None,
    distal_id: DistOpt = None,
    marker_mm: SizeOpt = None,
    platform_mm: PlatformOpt = None,
    axis: AxisOpt = None,
    fps: FpsOpt = None,
    frames: FramesOpt = None,
    sim_motion: SetupMotionOpt = None,
    sim_scene: SimSceneOpt = "near",
    sim_duration_s: SimDurOpt = 8.0,
    sim_seed: SimSeedOpt = 0,
    overwrite: OverwriteOpt = False,
    resolution: ResolutionOpt = None,
    fourcc: FourccOpt = None,
    exposure: ExposureOpt = None,
    autofocus: AutofocusOpt = None,
) -> None:
    """Measure the zero offset with the joint locked at 0 deg, over all frames of SOURCE."""
    from ..app import inputs as inputs_app
    from ..app import joint as joint_app
    from ..joint.model import load_model
    from ..sim.motion import Motion

    model, notes = load_model(joint, dictionary=dictionary, proximal_id=proximal_id, distal_id=distal_id,
                                        marker_mm=marker_mm, axis=axis, platform_mm=platform_mm)
    warn(notes)
    if model.calibrated_axis is not None:
        out.print(f"using the calibrated hinge axis of {joint} ({axis_summary(model)}); it is kept")
    sim = inputs_app.SimOptions(setup_motion(sim_motion, sim_duration_s, Motion(kind="sweep", amplitude_deg=0.0,
                                                                                frames_per_angle=15)),
                                sim_scene, sim_seed)
    inp = inputs_app.open_input(source, model, camera, fps, sim, frames, inputs_app.LIVE_FRAMES,
                               camera_settings(resolution, fourcc, exposure, autofocus))
    warn(inp.notes)
    show_granted(inp.granted)
    with frame_counter("zero", inputs_app.count_frames(inp.source), "both markers in") as on_frame:
        model, res = joint_app.zero(inp, model, out_path, joint, overwrite, on_frame)
    z = ", ".join(f"{v:.3f}" for v in model.zero_rotvec_deg)
    out.print(
        f"zero offset (rotation vector) [{z}] deg from {res.frames_used}/{res.frames_total} frames, "
        f"spread {res.spread_deg:.3f} deg RMS -> {out_path}")
    from ..joint.setup import MAX_ZERO_SPREAD_DEG

    if res.spread_deg > MAX_ZERO_SPREAD_DEG:
        err.print(f"warning: the zero spread {res.spread_deg:.2f} deg is large: was the joint locked and still?")
    out.print("next: move the joint over its range and run 'jointvision hinge' to measure the hinge axis and "
              "locate the hinge (more accurate angles), or track now")


@cli_errors
def hinge(
    source: SourceArg,
    joint: Annotated[Path, typer.Option("--joint", help="Joint file with the zero offset (from 'zero').")],
    out_path: Annotated[
        Path | None, typer.Option("--out", help="Joint file to write (default: the --joint file, updated).")
    ] = None,
    camera: CameraOpt = None,
    fps: FpsOpt = None,
    frames: FramesOpt = None,
    sim_motion: SetupMotionOpt = None,
    sim_scene: SimSceneOpt = "near",
    sim_duration_s: SimDurOpt = 8.0,
    sim_seed: SimSeedOpt = 0,
    overwrite: OverwriteOpt = False,
    resolution: ResolutionOpt = None,
    fourcc: FourccOpt = None,
    exposure: ExposureOpt = None,
    autofocus: AutofocusOpt = None,
) -> None:
    """Measure the hinge axis and locate the hinge from SOURCE showing the joint moved over its range (15 deg
    or more).

    The axis's direction in the proximal marker frame is fitted to the frames' relative rotations (the file's
    nominal axis is the starting guess); the angle is then measured about it. With the hinge point known, the
    distal marker's position constrains the angle as well as its orientation, which makes the angle several
    times more precise where a marker is seen nearly face-on. The point is saved only where the pin model
    fits: the misfit that the frames' own noise leaves unexplained is at most 0.1 mm RMS (its 97.5 % bound);
    else the axis alone is saved."""
    from ..app import inputs as inputs_app
    from ..app import joint as joint_app
    from ..joint.model import load_model
    from ..pipeline.setup import pin_refused_note
    from ..sim.motion import Motion

    model, _ = load_model(joint)
    sim = inputs_app.SimOptions(setup_motion(sim_motion, sim_duration_s, Motion(kind="sweep", amplitude_deg=40.0,
                                                                                step_deg=10.0, frames_per_angle=2)),
                                sim_scene, sim_seed)
    inp = inputs_app.open_input(source, model, camera, fps, sim, frames, inputs_app.LIVE_FRAMES,
                               camera_settings(resolution, fourcc, exposure, autofocus))
    warn(inp.notes)
    show_granted(inp.granted)
    with frame_counter("hinge", inputs_app.count_frames(inp.source), "frames used:") as on_frame:
        model, res, target = joint_app.hinge(inp, model, joint, out_path, overwrite, on_frame)
    fit, pin = res.axis, res.pin
    if fit is not None:
        out.print(f"hinge axis {axis_summary(model)} (proximal marker frame), from {fit.frames_used} frames "
                  f"spanning {fit.span_deg:.0f} deg; median swing {fit.start_swing_deg:.2f} deg about the nominal "
                  f"axis, {fit.swing_deg:.2f} deg about this one")
    if res.pin_ok:
        p = ", ".join(f"{v:.2f}" for v in pin.hinge_point_mm)
        out.print(f"hinge point [{p}] mm (proximal marker frame), {pin.misfit_text()}, over "
                  f"{pin.frames_used} frames spanning {pin.angle_span_deg:.0f} deg")
    else:
        warn([pin_refused_note(res)])
    out.print(f"-> {target}")


@cli_errors
def learn_markers(
    source: SourceArg,
    joint: Annotated[Path, typer.Option("--joint", help="Joint file listing the links' further markers (its "
                                                          "proximal.markers and distal.markers tables).")],
    out_path: Annotated[
        Path | None, typer.Option("--out", help="Joint file to write (default: the --joint file, updated).")
    ] = None,
    relearn: Annotated[bool, typer.Option("--relearn", help="Learn every further marker again, also those whose "
                                                            "pose the file gives.")] = False,
    camera: CameraOpt = None,
    fps: FpsOpt = None,
    frames: FramesOpt = None,
    sim_motion: SetupMotionOpt = None,
    sim_scene: SimSceneOpt = "near",
    sim_duration_s: SimDurOpt = 8.0,
    sim_seed: SimSeedOpt = 0,
    overwrite: OverwriteOpt = False,
    resolution: ResolutionOpt = None,
    fourcc: FourccOpt = None,
    exposure: ExposureOpt = None,
    autofocus: AutofocusOpt = None,
) -> None:
    """Learn where the further markers of each link sit on it (their poses in the frame of the link's first
    marker) from SOURCE showing the instrument from several directions; all frames are fitted together.

    Each further marker must be seen in 5 frames or more together with a marker of known pose on its link. The
    joint angle then uses every visible marker of each link, so it survives any one marker hidden."""
    from ..app import inputs as inputs_app
    from ..app import joint as joint_app
    from ..joint.markerset import describe as describe_marker_set
    from ..joint.model import load_model
    from ..sim.motion import Motion

    model, _ = load_model(joint)
    sim = inputs_app.SimOptions(setup_motion(sim_motion, sim_duration_s, Motion(kind="smooth", duration_s=4.0,
                                                                                amplitude_deg=30.0)),
                                sim_scene, sim_seed, tour=True)
    inp = inputs_app.open_input(source, model, camera, fps, sim, frames, inputs_app.LIVE_FRAMES,
                               camera_settings(resolution, fourcc, exposure, autofocus))
    warn(inp.notes)
    show_granted(inp.granted)
    with frame_counter("learn-markers", inputs_app.count_frames(inp.source), "frames used:") as on_frame:
        model, res, target = joint_app.learn_markers(inp, model, joint, out_path, relearn, overwrite, on_frame)
    for line in describe_marker_set(res):
        out.print(line)
    if res.frames_dropped:
        warn([f"{res.frames_dropped} frame(s) did not fit the others and were left out"])
    out.print(f"-> {target}")


def axis_summary(model: "JointModel") -> str:
    """The axis the angle is measured about, against the nominal one."""
    import numpy as np

    from ..geometry import angle_between_deg, axis_to_text

    a = model.angle_axis
    text = (f"[{', '.join(f'{v:.4f}' for v in a)}], {angle_between_deg(a, model.axis):.2f} deg from the nominal "
            f"{axis_to_text(np.array(model.axis))}")
    if model.calibrated_axis_sigma_deg is not None:
        text += f", 1-sigma {model.calibrated_axis_sigma_deg:.2f} deg"
    return text


@cli_errors
def track_cmd(
    source: SourceArg,
    camera: CameraOpt = None,
    joint: JointOpt = None,
    out_path: Annotated[Path | None, typer.Option("--out", help="CSV to write (one row per frame).")] = None,
    dictionary: DictOpt = None,
    proximal_id: ProxOpt = None,
    distal_id: DistOpt = None,
    marker_mm: SizeOpt = None,
    platform_mm: PlatformOpt = None,
    axis: AxisOpt = None,
    fps: FpsOpt = None,
    frames: FramesOpt = None,
    sim_motion: SimMotionOpt = "smooth",
    sim_scene: SimSceneOpt = "near",
    sim_duration_s: SimDurOpt = 8.0,
    sim_seed: SimSeedOpt = 0,
    sim_hide: Annotated[list[str] | None, typer.Option(
        "--sim-hide", help="sim source: hide a marker for a while, ID:START-END in s (e.g. 30:2-4; repeatable).")
    ] = None,
    sim_condition: Annotated[str | None, typer.Option(
        "--sim-condition", help="sim source: a hard scene, e.g. 'smear', 'plume close', 'glare small', 'motion 30 ms', "
                                "'leaving view' (the README's Hard scenes lists them).")] = None,
    overwrite: OverwriteOpt = False,
    resolution: ResolutionOpt = None,
    fourcc: FourccOpt = None,
    exposure: ExposureOpt = None,
    autofocus: AutofocusOpt = None,
    angle_filter: Annotated[str, typer.Option(
        "--filter", help="Filter the angle over time: kalman (uses each frame's sigma), one-euro, or none.")] = "none",
    serve: Annotated[bool, typer.Option(
        "--serve", help="Serve the live web view (picture with overlay, angle plot, status, zero and record "
                        "buttons; needs no internet).")] = False,
    host: Annotated[str, typer.Option(
        "--host", help="--serve: address to serve on (default 127.0.0.1, this computer only; 0.0.0.0 for every "
                       "network this computer is on: a warning lists the addresses).")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="--serve: port (another one is taken if it is in use).",
                                      min=1, max=65535)] = 8080,
    record_dir: Annotated[Path, typer.Option(
        "--record-dir", help="--serve: folder for the recordings and zeros made with the page's buttons.")] = Path(
        "recordings"),
    publish: Annotated[str | None, typer.Option(
        "--publish", help="Publish every estimate with ZeroMQ PUB as JointState-shaped JSON, e.g. "
                          "tcp://127.0.0.1:5556 (jointvision[live]).")] = None,
    udp: Annotated[str | None, typer.Option(
        "--udp", help="Send every estimate as a JSON datagram to HOST:PORT (MATLAB/Simulink, LabVIEW).")] = None,
    mcap: Annotated[Path | None, typer.Option(
        "--mcap", help="Log to an MCAP file with Foxglove schemas: image, marker poses, angle "
                       "(jointvision[live]).")] = None,
    rosbag: Annotated[Path | None, typer.Option(
        "--rosbag", help="Write a ROS 2 bag folder with /joint_states (sensor_msgs/msg/JointState; "
                         "jointvision[live]).")] = None,
    igtl: Annotated[str | None, typer.Option(
        "--igtl", help="Serve OpenIGTLink on [HOST:]PORT (18944: 3D Slicer's default): the marker and hinge "
                       "poses as TRANSFORM, mm, the angle as STRING (jointvision[live]).")] = None,
    foxglove: Annotated[str | None, typer.Option(
        "--foxglove", help="Serve the MCAP's channels live over the Foxglove WebSocket protocol on [HOST:]PORT "
                           "(8765: the Foxglove app's default; jointvision[live]).")] = None,
    joint_name: Annotated[str, typer.Option(
        "--joint-name", help="Name of the joint in the JointState messages.")] = "joint",
    camera_latency_ms: Annotated[float, typer.Option(
        "--camera-latency-ms", help="Live camera: its measured delay from exposure to delivery, ms; each frame is "
                                    "stamped that much before it arrived (capture_time_s; the arrival in "
                                    "arrival_time_s), in the CSV and the live outputs.")] = 0.0,
    latency_file: Annotated[Path | None, typer.Option(
        "--latency", help="Live camera: the latency file 'jointvision latency' wrote (its latency_s), instead of "
                          "--camera-latency-ms.")] = None,
    realtime: Annotated[bool, typer.Option(
        "--realtime", help="Play a video, image folder or 'sim' at the pace of its time stamps, as a camera "
                           "would deliver it (for --serve and the streams).")] = False,
    chain: Annotated[Path | None, typer.Option(
        "--chain", help="Chain file (TOML) of an instrument with joints in series: every joint's angle, the CSV "
                        "with a column group per joint (<joint>_angle_deg, <joint>_status, ...).")] = None,
) -> None:
    """Track the joint angle in SOURCE; write a CSV with --out, else print a line per frame (angle, status,
    frame rate and latency). With --filter, angle_deg and sigma_deg are the filtered ones and the per-frame
    angle is in angle_raw_deg. --serve, --publish, --udp, --mcap, --rosbag, --igtl and --foxglove send the
    estimates to a live web view, controllers, standard logs, 3D Slicer and Foxglove as they are made; none of
    them slows the estimator (what cannot keep up is dropped and counted)."""
    from ..app import inputs as inputs_app
    from ..app import live as live_app
    from ..app import track as track_app
    from ..sim.motion import Motion

    sim = inputs_app.SimOptions(Motion(kind=sim_motion, duration_s=sim_duration_s), sim_scene, sim_seed,
                                inputs_app.parse_hidden(sim_hide or []), condition=sim_condition)
    settings = camera_settings(resolution, fourcc, exposure, autofocus)
    if chain is not None:
        track_app.check_chain_options(**{"--joint": joint, "--dictionary": dictionary, "--proximal-id": proximal_id,
                                         "--distal-id": distal_id, "--marker-mm": marker_mm, "--axis": axis,
                                         "--platform-mm": platform_mm, "--serve": serve, "--publish": publish,
                                         "--udp": udp, "--mcap": mcap, "--rosbag": rosbag, "--igtl": igtl,
                                         "--foxglove": foxglove})
        _track_chain(source, chain, camera, fps, sim, frames, out_path, overwrite, angle_filter, realtime, settings)
        return
    overrides = {"dictionary": dictionary, "proximal_id": proximal_id, "distal_id": distal_id,
                 "marker_mm": marker_mm, "axis": axis, "platform_mm": platform_mm}
    if latency_file is not None:
        from ..app.latency import camera_latency_s

        camera_latency_ms = camera_latency_s(latency_file, camera_latency_ms) * 1e3
    live = live_app.LiveOptions(serve, host, port, publish, udp, mcap, rosbag, record_dir, joint_name, overwrite,
                                igtl, foxglove, camera_latency_ms)
    report = LiveReport()
    rate = track_app.FrameRate()
    total: list[int | None] = [None]

    def opened(inp: "inputs_app.Input", notes: list[str]) -> None:
        warn(notes)
        show_granted(inp.granted)
        total[0] = inputs_app.count_frames(inp.source)

    with progress_bar("track", None) as update:
        def on_row(row: "TrackRow") -> None:
            rate.add(row)
            fps_text = f"{rate.fps:5.1f}" if rate.fps is not None else "    -"
            if out_path is not None:
                angle = f"{row.angle_deg:7.2f} deg" if row.has_angle else str(row.status)
                update(row.frame + 1, f"{angle}  {fps_text} fps  latency {row.latency_ms:5.1f} ms", total[0])
                return
            angle = f"{row.angle_deg:8.2f} deg" if row.has_angle else "       - deg"
            out.print(f"frame {row.frame:>6}  t {row.t_s:8.3f} s  {angle}  {row.status:<16} {fps_text:>6} fps  "
                      f"latency {row.latency_ms:6.1f} ms" + (f"  dropped {row.dropped_frames}"
                                                              if row.dropped_frames else ""))

        counts = track_app.track_source(source, joint, camera, out_path, overrides, fps, frames, sim, settings,
                                        realtime, angle_filter, live, overwrite, opened, on_row,
                                        on_warning=lambda m: warn([m]), on_live=report.on_live,
                                        on_message=report.on_message)
    report.summary()
    if counts.bad_note:
        warn([counts.bad_note])
    if counts.dropped:
        err.print(f"{counts.dropped} frames dropped while the estimator was busy (as a camera drops them)")
    if out_path is not None:
        out.print(f"{counts.frames} frames, {counts.angles} with an angle -> {out_path}")


def _track_chain(source: str, chain_path: Path, camera: Path | None, fps: float | None, sim: "inputs_app.SimOptions",
                 frames: int | None, out_path: Path | None, overwrite: bool, angle_filter: str, realtime: bool,
                 settings: "CameraSettings | None") -> None:
    """'track --chain': every joint's angle per frame, to the CSV (with a progress bar) or one line per frame."""
    from ..app import inputs as inputs_app
    from ..app import track as track_app

    names: list[str] = []
    total: list[int | None] = [None]

    def opened(inp: "inputs_app.Input", chain: "ChainModel") -> None:
        warn(inp.notes)
        show_granted(inp.granted)
        names.extend(chain.names)
        total[0] = inputs_app.count_frames(inp.source)

    def text(rows: "list[TrackRow]") -> str:
        return "  ".join(f"{n} " + (f"{r.angle_deg:7.2f} deg" if r.has_angle else f"{r.status}")
                         for n, r in zip(names, rows, strict=True))

    with progress_bar("track", None) as update:
        def on_rows(rows: "list[TrackRow]") -> None:
            if out_path is not None:
                update(rows[0].frame + 1, text(rows), total[0])
            else:
                out.print(f"frame {rows[0].frame:>6}  t {rows[0].t_s:8.3f} s  {text(rows)}  "
                          f"latency {rows[0].latency_ms:6.1f} ms")

        n, angles = track_app.track_chain_source(source, chain_path, camera, out_path, fps, frames, sim, settings,
                                                 realtime, angle_filter, overwrite, opened, on_rows)
    got = ", ".join(f"{name} {k}" for name, k in angles.items())
    out.print(f"{n} frames; with an angle: {got}" + (f" -> {out_path}" if out_path is not None else ""))


@cli_errors
def demo(
    out_dir: Annotated[Path, typer.Option("--out", "--out-dir", help="Folder for the demo's files (--out-dir: "
                                          "the old spelling).")] = Path("demo_out"),
    axis: Annotated[str, typer.Option("--axis", help="Hinge axis of the simulated instrument: y or z.")] = "y",
    duration_s: Annotated[float, typer.Option("--duration-s", help="Length of the motion, s.")] = 4.0,
    scene: SimSceneOpt = "near",
    seed: SimSeedOpt = 0,
) -> None:
    """The main job on the built-in simulated instrument: zero, hinge, track a motion, plot measured vs true."""
    from ..app import demo as demo_app
    from ..validation.report import tracking_summary

    with progress_bar("demo", None) as update:
        res = demo_app.demo(out_dir, axis, duration_s, scene, seed,
                            lambda row, total: update(row.frame + 1, "tracking", total))
    cal = res.calibration
    out.print(f"zero: {cal.zero.frames_used} frames, spread {cal.zero.spread_deg:.3f} deg")
    if cal.hinge is not None:
        pin = cal.hinge.pin
        point = (f"point [{', '.join(f'{v:.2f}' for v in pin.hinge_point_mm)}] mm, {pin.misfit_text()}"
                 if pin is not None else "no point")
        out.print(f"hinge: axis {axis_summary(cal.model)}; {point}" + (f"; {cal.hinge_note}" if cal.hinge_note else "")
                  + f" -> {res.joint_path}")
    out.print(tracking_summary(res.rows))
    out.print(f"-> {res.csv_path}, {res.plot_path}")
