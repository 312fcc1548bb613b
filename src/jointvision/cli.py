"""Command-line interface: a thin layer over the library. Errors become one line and exit code 2."""

from __future__ import annotations

import functools
import math
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from .calibration import (
    BoardSpec,
    calibrate_views,
    check_camera,
    collect_views,
    coverage_map,
    load_board_spec,
    save_board_spec,
)
from .camera import CameraModel, load_camera, write_opencv_yaml, write_ros_yaml
from .errors import ConfigError, JointVisionError
from .geometry import parse_axis
from .joint import PIN_MAX_RMS_MM, JointModel, load_joint, save_joint
from .markers import DEFAULT_DICTIONARY, load_dictionary
from .outputs import CsvSink
from .pipeline import Tracker, measure_hinge, measure_zero_offset, track
from .sim.scenes import SCENES, Motion
from .sources import CameraCapture, FirstFrames, FrameSource, ImageFiles, SimSource, open_source

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Measure the joint angle of a tendon-driven instrument from two ArUco markers in camera images.",
)
err = Console(stderr=True, soft_wrap=True, markup=False)
out = Console(soft_wrap=True, markup=False)


def _cli_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn the package's errors into one line on stderr and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except JointVisionError as exc:
            err.print(f"error: {exc}")
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            err.print("interrupted; everything written so far is kept")
            raise typer.Exit(130) from None
        except (typer.Exit, typer.Abort):
            raise
        except Exception as exc:  # a bug: still one line, and what was written so far stays
            err.print(f"internal error: {type(exc).__name__}: {exc}")
            raise typer.Exit(3) from None

    return wrapper


SourceArg = Annotated[
    str, typer.Argument(help="Camera index (0), video file, image folder, glob ('imgs/*.png') or 'sim'.")
]
CameraOpt = Annotated[
    Path | None,
    typer.Option("--camera", help="Camera file: OpenCV YAML or ROS camera_info YAML (optional for 'sim')."),
]
JointOpt = Annotated[
    Path | None, typer.Option("--joint", help="Joint file (TOML) written by 'jointvision zero' (and 'hinge').")
]
DictOpt = Annotated[
    str | None,
    typer.Option(
        "--dictionary", help=f"Predefined dictionary name or dictionary YAML file (default {DEFAULT_DICTIONARY})."
    ),
]
ProxOpt = Annotated[int | None, typer.Option("--proximal-id", help="Id of the proximal marker (default 30).")]
DistOpt = Annotated[int | None, typer.Option("--distal-id", help="Id of the distal marker (default 42).")]
SizeOpt = Annotated[
    float | None, typer.Option("--marker-mm", help="Marker side in mm, black border included (default 9).")
]
AxisOpt = Annotated[
    str | None,
    typer.Option(
        "--axis", help="Hinge axis in the proximal marker frame: x, y, z, -x, -y, -z or 'ax,ay,az' (default y)."
    ),
]
FpsOpt = Annotated[float | None, typer.Option("--fps", help="Frame rate of an image sequence, for t_s.")]
SimMotionOpt = Annotated[str, typer.Option("--sim-motion", help="sim source: 'smooth' or 'sweep'.")]
SimSceneOpt = Annotated[str, typer.Option("--sim-scene", help=f"sim source: {', '.join(SCENES)}.")]
SimDurOpt = Annotated[float, typer.Option("--sim-duration-s", help="sim source: length of the smooth motion, s.")]
SimSeedOpt = Annotated[int, typer.Option("--sim-seed", help="sim source: random seed.")]
FramesOpt = Annotated[
    int | None,
    typer.Option("--frames", help="Use only the first N frames (a live camera: 'zero' and 'hinge' take 60).", min=1),
]


def _model(
    joint: Path | None, dictionary: str | None, proximal_id: int | None, distal_id: int | None,
    marker_mm: float | None, axis: str | None,
) -> JointModel:
    base = load_joint(joint) if joint is not None else JointModel()
    changes: dict[str, Any] = {}
    if dictionary is not None:
        changes["dictionary"] = load_dictionary(dictionary).spec
    if proximal_id is not None:
        changes["proximal_id"] = proximal_id
    if distal_id is not None:
        changes["distal_id"] = distal_id
    if marker_mm is not None:
        changes["marker_mm"] = marker_mm
    if axis is not None:
        try:
            changes["axis"] = tuple(parse_axis(axis))
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    if not changes:
        return base
    fields = base.__dict__ | changes
    if base.hinge_point_mm is not None and any(
        k in changes and changes[k] != getattr(base, k) for k in ("axis", "marker_mm", "proximal_id", "distal_id")
    ):
        # the hinge was measured with the file's markers and axis: it does not hold for other ones
        fields |= {"hinge_point_mm": None, "rest_offset_mm": None, "hinge_rms_mm": None}
        err.print("warning: the options change the joint file's markers or axis: its hinge is not used")
    return JointModel(**fields)


def _sim_axis(model: JointModel) -> str:
    for name, vec in (("y", (0.0, 1.0, 0.0)), ("z", (0.0, 0.0, 1.0))):
        if all(math.isclose(a, b, abs_tol=1e-9) for a, b in zip(model.axis, vec, strict=True)):
            return name
    raise ConfigError("the simulated instrument bends about y or z: use --axis y or --axis z with 'sim'")


def _open(
    source: str, model: JointModel, camera: Path | None, fps: float | None, motion: Motion,
    scene: str, seed: int, frames: int | None = None, live_default: int | None = None,
) -> tuple[FrameSource, CameraModel]:
    """Open SOURCE and its camera; ``frames`` limits the count (``live_default`` for a live camera)."""
    if source.strip().lower() == "sim":
        src: FrameSource = SimSource(motion, _sim_axis(model), scene, seed)
        cam = load_camera(camera) if camera is not None else src.camera
    else:
        if camera is None:
            raise ConfigError("--camera is required for real images: give the camera's calibration file")
        cam = load_camera(camera)
        for w in check_camera(cam):
            err.print(f"warning: {camera}: {w}")
        src = open_source(source, fps)
    if frames is None and isinstance(src, CameraCapture):
        frames = live_default
    return (FirstFrames(src, frames) if frames is not None else src), cam


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
        TimeRemainingColumn(), console=err, transient=False,
    )


def _measure_with_progress(
    name: str, src: FrameSource, tracker: Tracker, measure: Callable[..., Any], label: str
) -> Any:
    """Run ``measure(src, tracker, on_frame)`` with a progress bar counting the frames it could use."""
    total = len(src) if hasattr(src, "__len__") else None
    with _progress() as prog:
        task = prog.add_task(name, total=total, info="")
        used = [0]

        def on_frame(frame: Any, ok: bool) -> None:
            used[0] += ok
            prog.update(task, advance=1, info=f"{label} {used[0]}")

        try:
            return measure(src, tracker, on_frame)
        finally:
            src.close()


#: frames that 'zero' and 'hinge' take from a live camera unless --frames says otherwise
LIVE_FRAMES = 60


@app.command()
@_cli_errors
def zero(
    source: SourceArg,
    out_path: Annotated[Path, typer.Option("--out", help="Joint file (TOML) to write.")] = Path("joint.toml"),
    camera: CameraOpt = None,
    joint: JointOpt = None,
    dictionary: DictOpt = None,
    proximal_id: ProxOpt = None,
    distal_id: DistOpt = None,
    marker_mm: SizeOpt = None,
    axis: AxisOpt = None,
    fps: FpsOpt = None,
    frames: FramesOpt = None,
    sim_seed: SimSeedOpt = 0,
) -> None:
    """Measure the zero offset with the joint locked at 0 deg, over all frames of SOURCE."""
    model = _model(joint, dictionary, proximal_id, distal_id, marker_mm, axis)
    motion = Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=15)
    src, cam = _open(source, model, camera, fps, motion, "near", sim_seed, frames, LIVE_FRAMES)
    res = _measure_with_progress("zero", src, Tracker(model, cam), measure_zero_offset, "both markers in")
    model = model.with_zero(res.prox_R_dist, res.spread_deg, res.frames_used, res.rest_offset_mm)
    save_joint(model, out_path)
    z = ", ".join(f"{v:.3f}" for v in model.zero_rotvec_deg)
    out.print(
        f"zero offset (rotation vector) [{z}] deg from {res.frames_used}/{res.frames_total} frames, "
        f"spread {res.spread_deg:.3f} deg RMS -> {out_path}")
    if res.spread_deg > 1.0:
        err.print(f"warning: the zero spread {res.spread_deg:.2f} deg is large: was the joint locked and still?")
    out.print("next: move the joint over its range and run 'jointvision hinge' to locate the hinge "
              "(more accurate angles), or track now")


@app.command()
@_cli_errors
def hinge(
    source: SourceArg,
    joint: Annotated[Path, typer.Option("--joint", help="Joint file with the zero offset (from 'zero').")],
    out_path: Annotated[
        Path | None, typer.Option("--out", help="Joint file to write (default: the --joint file).")
    ] = None,
    camera: CameraOpt = None,
    fps: FpsOpt = None,
    frames: FramesOpt = None,
    sim_seed: SimSeedOpt = 0,
) -> None:
    """Locate the hinge from SOURCE showing the joint moved over its range (15 deg or more).

    With the hinge known, the distal marker's position constrains the angle as well as its orientation,
    which makes the angle several times more precise where a marker is seen nearly face-on."""
    model = load_joint(joint)
    motion = Motion(kind="sweep", amplitude_deg=40.0, step_deg=10.0, frames_per_angle=2)
    src, cam = _open(source, model, camera, fps, motion, "near", sim_seed, frames, LIVE_FRAMES)
    res = _measure_with_progress("hinge", src, Tracker(model, cam), measure_hinge, "frames used:")
    p = ", ".join(f"{v:.2f}" for v in res.hinge_point_mm)
    if res.rms_mm > PIN_MAX_RMS_MM:
        raise ConfigError(
            f"the joint does not move like a pin joint (misfit {res.rms_mm:.2f} mm RMS > {PIN_MAX_RMS_MM} mm); "
            "the hinge was not saved, track with the rotation-only model"
        )
    model = model.with_hinge(res.hinge_point_mm, res.rest_offset_mm, res.rms_mm)
    target = out_path or joint
    save_joint(model, target)
    out.print(f"hinge point [{p}] mm (proximal marker frame), misfit {res.rms_mm:.3f} mm RMS over "
              f"{res.frames_used} frames spanning {res.angle_span_deg:.0f} deg -> {target}")


def _run_track(
    src: FrameSource, tracker: Tracker, out_path: Path | None, extra: list[str], quiet: bool = False
) -> list[dict[str, object]]:
    sink = CsvSink(out_path, extra) if out_path is not None else None
    rows: list[dict[str, object]] = []
    total = len(src) if hasattr(src, "__len__") and len(src) else None
    t_start = time.perf_counter()
    try:
        if sink is not None and not quiet:
            with _progress() as prog:
                task = prog.add_task("track", total=total, info="")
                for _, _est, row in track(src, tracker):
                    sink.write(row)
                    rows.append(row)
                    a = row.get("angle_deg")
                    info = f"{a:7.2f} deg" if isinstance(a, float) else str(row.get("status"))
                    prog.update(task, advance=1, info=info)
        else:
            for i, (_, _est, row) in enumerate(track(src, tracker)):
                if sink is not None:
                    sink.write(row)
                rows.append(row)
                if not quiet:
                    fps = (i + 1) / max(time.perf_counter() - t_start, 1e-9)
                    a = row.get("angle_deg")
                    angle = f"{a:8.2f} deg" if isinstance(a, float) else "       - deg"
                    out.print(f"frame {row['frame']:>6}  t {row['t_s']:8.3f} s  {angle}  "
                              f"{row['status']:<16} {fps:6.1f} fps")
    finally:
        src.close()
        if sink is not None:
            sink.close()
    bad = [r for r in rows if r.get("status") == "bad_frame"]
    if bad:
        err.print(f"warning: {len(bad)} of {len(rows)} frames could not be processed "
                  f"(first: frame {bad[0]['frame']}: {bad[0].get('error')})")
    return rows


@app.command("track")
@_cli_errors
def track_cmd(
    source: SourceArg,
    camera: CameraOpt = None,
    joint: JointOpt = None,
    out_path: Annotated[Path | None, typer.Option("--out", help="CSV to write (one row per frame).")] = None,
    dictionary: DictOpt = None,
    proximal_id: ProxOpt = None,
    distal_id: DistOpt = None,
    marker_mm: SizeOpt = None,
    axis: AxisOpt = None,
    fps: FpsOpt = None,
    frames: FramesOpt = None,
    sim_motion: SimMotionOpt = "smooth",
    sim_scene: SimSceneOpt = "near",
    sim_duration_s: SimDurOpt = 8.0,
    sim_seed: SimSeedOpt = 0,
) -> None:
    """Track the joint angle in SOURCE; write a CSV with --out, else print a line per frame."""
    model = _model(joint, dictionary, proximal_id, distal_id, marker_mm, axis)
    motion = Motion(kind=sim_motion, duration_s=sim_duration_s)
    src, cam = _open(source, model, camera, fps, motion, sim_scene, sim_seed, frames)
    extra = ["true_angle_deg"] if isinstance(src, SimSource) else []
    rows = _run_track(src, tracker=Tracker(model, cam), out_path=out_path, extra=extra)
    if out_path is not None:
        n_ok = sum(1 for r in rows if isinstance(r.get("angle_deg"), float))
        out.print(f"{len(rows)} frames, {n_ok} with an angle -> {out_path}")


@app.command()
@_cli_errors
def demo(
    out_dir: Annotated[Path, typer.Option("--out-dir", help="Folder for the demo's files.")] = Path("demo_out"),
    axis: Annotated[str, typer.Option("--axis", help="Hinge axis of the simulated instrument: y or z.")] = "y",
    duration_s: Annotated[float, typer.Option("--duration-s", help="Length of the motion, s.")] = 4.0,
    scene: SimSceneOpt = "near",
    seed: SimSeedOpt = 0,
) -> None:
    """The main job on the built-in simulated instrument: zero, hinge, track a motion, plot measured vs true."""
    out_dir.mkdir(parents=True, exist_ok=True)
    model = _model(None, None, None, None, None, axis)
    # 1. zero with the joint locked at 0 deg
    zsrc = SimSource(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=15), _sim_axis(model), scene,
                     seed)
    res = measure_zero_offset(zsrc, Tracker(model, zsrc.camera))
    model = model.with_zero(res.prox_R_dist, res.spread_deg, res.frames_used, res.rest_offset_mm)
    out.print(f"zero: {res.frames_used} frames, spread {res.spread_deg:.3f} deg")
    # 2. locate the hinge from a sweep over the range
    hsrc = SimSource(Motion(kind="sweep", amplitude_deg=40.0, step_deg=10.0, frames_per_angle=2),
                     _sim_axis(model), scene, seed + 2)
    hres = measure_hinge(hsrc, Tracker(model, hsrc.camera))
    model = model.with_hinge(hres.hinge_point_mm, hres.rest_offset_mm, hres.rms_mm)
    save_joint(model, out_dir / "joint.toml")
    out.print(f"hinge: point {np.round(hres.hinge_point_mm, 2)} mm, misfit {hres.rms_mm:.3f} mm RMS "
              f"-> {out_dir / 'joint.toml'}")
    # 3. track a smooth motion; the proximal marker is hidden for 0.5 s (its last pose is held), then the
    #    distal marker for 0.3 s (no angle: those rows are flagged)
    t_hide = duration_s * 0.4
    hide = {model.proximal_id: (t_hide, t_hide + 0.5), model.distal_id: (t_hide + 1.0, t_hide + 1.3)}
    src = SimSource(Motion(kind="smooth", duration_s=duration_s), _sim_axis(model), scene, seed + 1, hide)
    csv_path = out_dir / "angles.csv"
    rows = _run_track(src, Tracker(model, src.camera), csv_path, ["true_angle_deg"])
    # 4. summary and plot
    from .report import plot_tracking, tracking_summary

    summary = tracking_summary(rows)
    plot_tracking(rows, out_dir / "angles.png", title=f"simulated instrument, axis {axis}, scene {scene}")
    out.print(summary)
    out.print(f"-> {csv_path}, {out_dir / 'angles.png'}")


PageOpt = Annotated[str, typer.Option("--page", help="Paper: A4 or Letter.")]


def _printing_error(exc: ValueError) -> ConfigError:
    return ConfigError(str(exc))


@app.command()
@_cli_errors
def board(
    out_path: Annotated[Path, typer.Option("--out", help="PDF to write; SVG, PNG and TOML go beside it.")] = Path(
        "board.pdf"
    ),
    squares_x: Annotated[int, typer.Option("--squares-x", help="Squares across.")] = 11,
    squares_y: Annotated[int, typer.Option("--squares-y", help="Squares down.")] = 8,
    square_mm: Annotated[float, typer.Option("--square-mm", help="Square side, mm.")] = 15.6,
    marker_mm: Annotated[float, typer.Option("--marker-mm", help="Marker side, mm.")] = 11.7,
    dictionary: Annotated[str, typer.Option("--dictionary", help="Marker dictionary.")] = "DICT_6X6_250",
    legacy: Annotated[
        bool, typer.Option("--legacy", help="OpenCV's legacy ChArUco pattern (boards before 4.6).")
    ] = False,
    page: PageOpt = "A4",
    dpi: Annotated[int, typer.Option("--dpi", help="Resolution of the PNG.", min=72)] = 300,
) -> None:
    """Write a ChArUco calibration board: vector PDF at exact millimetres (with a scale bar and the board's
    parameters), SVG, PNG at --dpi, and the board file (TOML) that 'calibrate --board' reads."""
    from . import printing

    d = load_dictionary(dictionary)
    spec = BoardSpec(squares_x=squares_x, squares_y=squares_y, square_mm=square_mm, marker_mm=marker_mm,
                     dictionary=d.spec, legacy=legacy)
    spec.charuco_board()  # checks that the dictionary has enough markers
    try:
        drawing = printing.board_page(squares_x, squares_y, square_mm, marker_mm, d.dictionary, d.spec, legacy, page)
        image = printing.Drawing(
            squares_x * square_mm, squares_y * square_mm,
            printing.charuco_rects(squares_x, squares_y, square_mm, marker_mm, d.dictionary, legacy),
        ).render(dpi)
    except ValueError as exc:
        raise _printing_error(exc) from None
    stem = out_path.with_suffix("")
    paths = {
        "pdf": out_path.with_suffix(".pdf"), "svg": Path(f"{stem}.svg"), "png": Path(f"{stem}.png"),
        "toml": Path(f"{stem}.toml"),
    }
    _write_atomic(paths["pdf"], lambda p: printing.write_pdf(p, [drawing]))
    _write_atomic(paths["svg"], lambda p: p.write_text(printing.svg_string(drawing), encoding="utf-8"))
    _write_atomic(paths["png"], lambda p: printing.write_png(p, image, dpi))
    _write_atomic(paths["toml"], lambda p: save_board_spec(spec, p))
    out.print(f"{spec.describe()} on {page} -> " + ", ".join(str(p) for p in paths.values()))
    out.print("print at 100 % (no fit to page) and check the 50 mm scale bar with a ruler")


@app.command()
@_cli_errors
def markers(
    out_path: Annotated[Path, typer.Option("--out", help="PDF sheet to write; one PNG per marker beside it.")] = Path(
        "markers.pdf"
    ),
    ids: Annotated[str, typer.Option("--ids", help="Marker ids, comma separated.")] = "30,42",
    marker_mm: Annotated[float, typer.Option("--marker-mm", help="Marker side (black border included), mm.")] = 9.0,
    platform_mm: Annotated[
        float, typer.Option("--platform-mm", help="Side of the white platform around each marker, mm.")
    ] = 11.0,
    dictionary: DictOpt = None,
    page: PageOpt = "A4",
    dpi: Annotated[int, typer.Option("--dpi", help="Resolution of the PNGs.", min=72)] = 600,
) -> None:
    """Write print-ready marker sheets at exact scale (each marker on its white platform with a cut outline)
    and one PNG per marker (the white margin included)."""
    from . import printing

    d = load_dictionary(dictionary or DEFAULT_DICTIONARY)
    try:
        id_list = [int(v) for v in ids.replace(" ", "").split(",") if v]
    except ValueError:
        raise ConfigError(f"--ids wants numbers separated by commas, e.g. 30,42, not {ids!r}") from None
    for i in id_list:
        d.check_id(i)
    try:
        pages = printing.marker_sheet(d.dictionary, d.spec, id_list, marker_mm, platform_mm, page)
        pngs = {i: printing.marker_png(d.dictionary, i, marker_mm, platform_mm, dpi) for i in id_list}
    except ValueError as exc:
        raise _printing_error(exc) from None
    pdf = out_path.with_suffix(".pdf")
    _write_atomic(pdf, lambda p: printing.write_pdf(p, pages))
    written = [str(pdf)]
    for i, img in pngs.items():
        png = Path(f"{out_path.with_suffix('')}_id{i}.png")
        _write_atomic(png, lambda p, img=img: printing.write_png(p, img, dpi))
        written.append(str(png))
    out.print(f"{len(id_list)} marker(s) of {d.spec}, {marker_mm:g} mm on {platform_mm:g} mm, {len(pages)} page(s) -> "
              + ", ".join(written))


def _board_spec(board: Path | None, chessboard: str | None, square_mm: float | None) -> BoardSpec:
    if chessboard is not None:
        try:
            nx, ny = (int(v) for v in chessboard.lower().split("x"))
        except ValueError:
            raise ConfigError(f"--chessboard wants inner corners as COLSxROWS, e.g. 9x6, not {chessboard!r}") from None
        if square_mm is None:
            raise ConfigError("--chessboard needs --square-mm (the side of one square)")
        return BoardSpec(kind="chessboard", squares_x=nx, squares_y=ny, square_mm=square_mm)
    if board is None:
        raise ConfigError("give the board: --board board.toml (from 'jointvision board') or --chessboard 9x6")
    return load_board_spec(board)


def _write_atomic(path: Path, writer: Callable[[Path], None]) -> None:
    """Write through a temporary file so that a failure leaves no half-written file behind."""
    tmp = path.with_name(".partial-" + path.name)  # same suffix: OpenCV picks the format from it
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        writer(tmp)
        tmp.replace(path)
    except OSError as exc:
        raise ConfigError(f"cannot write {path}: {exc.strerror}") from None
    finally:
        tmp.unlink(missing_ok=True)


@app.command()
@_cli_errors
def calibrate(
    source: SourceArg,
    out_path: Annotated[Path, typer.Option("--out", help="Camera file to write (OpenCV YAML).")] = Path(
        "camera.yaml"
    ),
    board: Annotated[Path | None, typer.Option("--board", help="Board file (TOML) from 'jointvision board'.")] = None,
    chessboard: Annotated[
        str | None, typer.Option("--chessboard", help="A classic chessboard instead: inner corners, e.g. 9x6.")
    ] = None,
    square_mm: Annotated[float | None, typer.Option("--square-mm", help="Chessboard square side, mm.")] = None,
    ros: Annotated[bool, typer.Option("--ros", help="Also write ROS camera_info YAML (<out>_ros.yaml).")] = False,
    views: Annotated[
        int, typer.Option("--views", help="Live camera or video: stop after this many informative views.", min=4)
    ] = 25,
    frames: FramesOpt = None,
) -> None:
    """Calibrate the camera from a ChArUco board (or chessboard) in an image folder, glob, video or camera.

    From a video or a live camera only views that add information are kept (new positions, sizes and tilts;
    no blurred or repeated frames) until --views are taken; Ctrl-C ends a live session early and calibrates
    with the views taken. Single corners and views far worse than the others are dropped and the camera
    solved again.
    The report (RMS, per-view errors, uncertainties, coverage, verdict and advice) is printed and saved
    beside the camera file."""
    spec = _board_spec(board, chessboard, square_mm)
    src = open_source(source)
    if frames is not None:
        src = FirstFrames(src, frames)
    select = not isinstance(src, ImageFiles)
    total = len(src) if hasattr(src, "__len__") and len(src) else None
    progress: dict[str, Any] = {"views": [], "size": None}

    def frame_stream() -> Iterator[tuple[Any, str]]:
        for f in src:
            if f.image is None and f.error.startswith("camera"):
                break
            yield f.image, (Path(f.file).name if f.file else f"frame {f.index}")
            if select and len(progress["views"]) >= views:
                break

    with _progress() as prog:
        task = prog.add_task("calibrate", total=total, info="")

        def on_view(seen: int, found: list, size: tuple[int, int], _kept: bool) -> None:
            progress["views"], progress["size"] = found, size
            cover = (coverage_map(found, size) > 0).mean() if found else 0.0
            prog.update(task, completed=seen, info=f"views {len(found)}, image covered {cover:.0%}")

        try:
            found, size = collect_views(frame_stream(), spec, select=select, on_view=on_view)
        except KeyboardInterrupt:  # a live session ended by hand: calibrate with the views taken
            found, size = progress["views"], progress["size"]
            if size is None:
                raise
        finally:
            src.close()
    res = calibrate_views(found, size)
    report = res.report(spec)
    stem = out_path.with_suffix("")
    _write_atomic(out_path, lambda p: write_opencv_yaml(res.camera, p))
    written = [str(out_path)]
    if ros:
        ros_path = Path(f"{stem}_ros.yaml")
        _write_atomic(ros_path, lambda p: write_ros_yaml(res.camera, p))
        written.append(str(ros_path))
    report_path = Path(f"{stem}_report.txt")
    _write_atomic(report_path, lambda p: p.write_text(report + "\n", encoding="utf-8"))
    from .report import plot_coverage

    _write_atomic(Path(f"{stem}_coverage.png"), lambda p: plot_coverage(res, p))
    written += [str(report_path), f"{stem}_coverage.png"]
    out.print(report)
    out.print("-> " + ", ".join(written))


@app.command("camera-check")
@_cli_errors
def camera_check(
    camera: Annotated[Path, typer.Argument(help="Camera file (OpenCV YAML or ROS camera_info YAML).")],
) -> None:
    """Check a camera file: plausible focal lengths and principal point, and a distortion that does not fold
    the image. Exit code 1 when there are warnings."""
    cam = load_camera(camera)
    warnings = check_camera(cam)
    size = f"{cam.width}x{cam.height}" if cam.width else "size not given"
    out.print(f"{camera}: fx {cam.fx:.1f} fy {cam.fy:.1f} cx {cam.K[0, 2]:.1f} cy {cam.K[1, 2]:.1f} px, {size}, "
              f"distortion {np.array2string(cam.dist, precision=4)}")
    for w in warnings:
        err.print(f"warning: {w}")
    if warnings:
        raise typer.Exit(1)
    out.print("ok")


analyze_app = typer.Typer(no_args_is_help=True, help="Validation experiments: errors against a gold standard.")
app.add_typer(analyze_app, name="analyze")
simulate_app = typer.Typer(no_args_is_help=True, help="Simulated experiments with known truth, for 'analyze'.")
app.add_typer(simulate_app, name="simulate")

EmOpt = Annotated[Path | None, typer.Option("--em", help="EM recording (NDI export CSV or jointvision EM log).")]
EmToolsOpt = Annotated[str, typer.Option("--em-tools", help="EM tools: proximal,distal (ports or names).")]
EmAxisOpt = Annotated[
    str, typer.Option("--em-axis", help="Hinge axis in the proximal EM sensor's frame, or 'auto' (from the motion).")
]
ReportOpt = Annotated[Path, typer.Option("--out", help="Folder for report.html and the tables (CSV).")]
ExperimentDirOpt = Annotated[Path, typer.Option("--out", help="Folder for the experiment's files.")]


def _em_args(em_tools: str, em_axis: str) -> tuple[tuple[str, str], Any]:
    tools = tuple(t.strip() for t in em_tools.split(","))
    if len(tools) != 2 or not all(tools):
        raise ConfigError(f"--em-tools wants two tools, proximal,distal, not {em_tools!r}")
    if em_axis.strip().lower() == "auto":
        return tools, None  # type: ignore[return-value]
    try:
        return tools, parse_axis(em_axis)  # type: ignore[return-value]
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def _write_report(out_dir: Path, title: str, sections: list, tables: dict[str, list], pdf: bool) -> None:
    from .report import write_html_report, write_pdf_report, write_tables_csv

    out_dir.mkdir(parents=True, exist_ok=True)
    for name, rows in tables.items():
        write_tables_csv(rows, out_dir / f"{name}.csv")
    write_html_report(out_dir / "report.html", title, sections)
    if pdf:
        write_pdf_report(out_dir / "report.pdf", title, sections)


@analyze_app.command("discrete")
@_cli_errors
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
    gold: Annotated[str, typer.Option("--gold", help="Gold standard: em, vision, svg or model.")] = "em",
    pdf: Annotated[bool, typer.Option("--pdf", help="Also write report.pdf.")] = False,
) -> None:
    """Discretized angles: every method against the gold standard (max/min absolute error, mean, std, RMS),
    per-angle precision, and the calibrated model (a line per motor and direction) fitted to the gold."""
    from .kinematics import load_tendon_joint, save_calibrated
    from .validation import analyze_discrete, calibrated_model, plot_discrete

    tools, axis = _em_args(em_tools, em_axis)
    try:
        model = load_tendon_joint(tendon) if tendon is not None else None
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    res = analyze_discrete(protocol, vision, em, tools, axis, model, svg_dir, gold)
    fits = [{"motor": m, "direction": d, "slope_deg_per_mm": f.slope, "intercept_deg": f.intercept, "r2": f.r2,
             "residual_se_deg": f.residual_se, "n": f.n} for (m, d), f in sorted(res.fits.items())]
    sections = [
        (f"Errors against the gold standard ({gold})", [res.errors]),
        ("Per step", [res.steps]),
        ("Precision of the vision readings per angle", [res.precision]),
        ("Calibrated model: joint angle = slope * tendon change + intercept", [fits]),
        ("Plots", plot_discrete(res)),
    ]
    _write_report(out_dir, "Discretized angle measurements", sections,
                  {"errors": res.errors, "steps": res.steps, "precision": res.precision, "readings": res.readings,
                   "calibrated_fits": fits}, pdf)
    if res.fits:
        save_calibrated(calibrated_model(res), out_dir / "calibrated.toml")
    for e in res.errors:
        out.print(f"{e['method']:<26} RMS {e['rms_error_deg']:7.3f}  max {e['abs_max_error_deg']:7.3f}  "
                  f"mean {e['mean_error_deg']:+7.3f}  std {e['std_error_deg']:6.3f} deg  (n {e['n']})")
    out.print(f"-> {out_dir / 'report.html'}, tables and calibrated.toml in {out_dir}")


@analyze_app.command("continuous")
@_cli_errors
def analyze_continuous_cmd(
    vision: Annotated[Path, typer.Option("--vision", help="CSV written by 'jointvision track'.")],
    em: Annotated[Path, typer.Option("--em", help="EM recording (NDI export CSV or jointvision EM log).")],
    out_dir: ReportOpt = Path("report"),
    em_tools: EmToolsOpt = "1,2",
    em_axis: EmAxisOpt = "auto",
    zero_s: Annotated[float, typer.Option("--zero-s", help="EM zero: the first seconds, joint at 0 deg.")] = 0.5,
    max_lag_s: Annotated[float, typer.Option("--max-lag-s", help="Largest lag searched, s.")] = 1.0,
    pdf: Annotated[bool, typer.Option("--pdf", help="Also write report.pdf.")] = False,
) -> None:
    """Continuous motion: vision and EM on one time base, the lag between them by cross-correlation (to a
    fraction of a frame), and the errors after alignment."""
    from .validation import analyze_continuous, plot_continuous

    tools, axis = _em_args(em_tools, em_axis)
    res = analyze_continuous(vision, em, tools, axis, zero_s, max_lag_s)
    summary = [{"lag_s": res.lag_s, "correlation": res.correlation}]
    stats = [{"alignment": "as recorded", **res.stats_raw}, {"alignment": "after the lag", **res.stats_aligned}]
    _write_report(out_dir, "Continuous tracking against the EM sensor",
                  [("Lag of the EM signal behind vision", [summary]), ("Errors (vision - EM)", [stats]),
                   ("Overlay", [plot_continuous(res)])], {"lag": summary, "errors": stats}, pdf)
    out.print(f"EM lags vision by {res.lag_s * 1000:+.1f} ms (correlation {res.correlation:.4f}); after alignment "
              f"RMS {res.stats_aligned['rms_error_deg']:.3f} deg, max {res.stats_aligned['abs_max_error_deg']:.3f} "
              f"deg -> {out_dir / 'report.html'}")


@simulate_app.command("discrete")
@_cli_errors
def simulate_discrete_cmd(
    out_dir: ExperimentDirOpt = Path("experiment"),
    step_deg: Annotated[float, typer.Option("--step-deg", help="Angle step of the protocol.")] = 5.0,
    readings: Annotated[int, typer.Option("--readings", help="Vision readings per angle.", min=1)] = 15,
    seed: SimSeedOpt = 0,
) -> None:
    """A discretized experiment on the simulator (as-built joint differs from the derived model; EM sensor
    with 0.30 deg RMS orientation error; lines drawn on side views), ready for 'analyze discrete'."""
    from .sim.experiment import simulate_discrete

    steps = simulate_discrete(out_dir, seed, step_deg, readings)
    out.print(f"{len(steps)} steps -> {out_dir}; analyse with: jointvision analyze discrete --protocol "
              f"{out_dir}/protocol.csv --vision {out_dir}/vision.csv --em {out_dir}/em.csv --tendon "
              f"{out_dir}/tendon.toml --svg-dir {out_dir}")


@simulate_app.command("continuous")
@_cli_errors
def simulate_continuous_cmd(
    out_dir: ExperimentDirOpt = Path("experiment"),
    duration_s: Annotated[float, typer.Option("--duration-s", help="Length of the motion, s.")] = 8.0,
    em_delay_s: Annotated[float, typer.Option("--em-delay-s", help="How much later the EM shows the motion.")] = 0.1,
    seed: SimSeedOpt = 0,
) -> None:
    """A continuous experiment on the simulator: vision at 4-30 fps, EM at 40 fps delayed by --em-delay-s."""
    from .sim.experiment import simulate_continuous

    info = simulate_continuous(out_dir, seed, duration_s, em_delay_s)
    out.print(f"{int(info['vision_frames'])} vision frames, EM delayed by {em_delay_s} s -> {out_dir}; analyse "
              f"with: jointvision analyze continuous --vision {out_dir}/vision.csv --em {out_dir}/em.csv")


@app.command("record-em")
@_cli_errors
def record_em_cmd(
    out_path: Annotated[Path, typer.Option("--out", help="EM log CSV to write (flushed as it goes).")] = Path(
        "em.csv"
    ),
    duration_s: Annotated[float, typer.Option("--duration-s", help="How long to record, s.")] = 30.0,
    serial_port: Annotated[str | None, typer.Option("--serial-port", help="The Aurora's serial port.")] = None,
    rate_hz: Annotated[float, typer.Option("--rate-hz", help="Samples per second.")] = 40.0,
) -> None:
    """Record an NDI Aurora (via scikit-surgerynditracker) into the EM log that 'analyze' reads."""
    from .devices.tracker import AuroraTracker, record_em

    tracker = AuroraTracker(serial_port)
    try:
        n = record_em(tracker, out_path, duration_s, rate_hz)
    finally:
        tracker.close()
    out.print(f"{n} samples -> {out_path}")


@app.command()
@_cli_errors
def actuate(
    targets: Annotated[str, typer.Argument(help="Target joint angles in deg, comma separated, e.g. 20,-15,0.")],
    tendon: Annotated[Path, typer.Option("--tendon", help="Tendon model (TOML) with geometry and servos.")],
    calibrated: Annotated[
        Path | None, typer.Option("--calibrated", help="Calibrated model (from 'analyze discrete') to use instead.")
    ] = None,
    start_deg: Annotated[float, typer.Option("--start-deg", help="Joint angle at the start.")] = 0.0,
    out_path: Annotated[Path | None, typer.Option("--out", help="CSV of the command sequence.")] = None,
) -> None:
    """The servo command sequence for a list of target angles (the actuation map): which motor pulls, in
    which regime, and both servo commands, from the derived tendon model or the calibrated one."""
    from .kinematics import load_calibrated, load_tendon_joint

    try:
        joint = load_tendon_joint(tendon)
        model = load_calibrated(calibrated) if calibrated is not None else None
        values = [float(v) for v in targets.replace(" ", "").split(",") if v]
        commands = joint.command_sequence(values, start_deg)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    rows = []
    for c in commands:
        s1, s2 = c.servo1_deg, c.servo2_deg
        if model is not None and c.target_deg != 0.0:
            try:
                dl = model.dl_mm(c.motor, c.target_deg, c.direction)
            except (KeyError, ValueError) as exc:
                raise ConfigError(f"the calibrated model cannot command motor {c.motor} {c.direction}: {exc}") from None
            if c.motor == 1:
                s1 = joint.motor1.servo_for_pulled_deg(dl)
            else:
                s2 = joint.motor2.servo_for_pulled_deg(dl)
        rows.append({"target_deg": c.target_deg, "motor": c.motor, "direction": c.direction, "servo1_deg": s1,
                     "servo2_deg": s2, "model": "calibrated" if model is not None else "derived"})
    for r in rows:
        out.print(f"{r['target_deg']:7.2f} deg: motor {r['motor']} {r['direction']:<4}  servo1 {r['servo1_deg']:8.3f} "
                  f"deg  servo2 {r['servo2_deg']:8.3f} deg  ({r['model']})")
    if out_path is not None:
        from .report import write_tables_csv

        _write_atomic(out_path, lambda p: write_tables_csv(rows, p))


@app.command("measure-lines")
@_cli_errors
def measure_lines(
    image: Annotated[Path, typer.Argument(help="Side view of the instrument (PNG or JPEG).")],
    out_path: Annotated[Path, typer.Option("--out", help="CSV the angles are appended to.")] = Path("lines.csv"),
    points: Annotated[
        str | None,
        typer.Option("--points", help="x1,y1,x2,y2,x3,y3,x4,y4 in px: the two lines without clicking."),
    ] = None,
    port: Annotated[int, typer.Option("--port", help="Port of the local page (0: any free port).")] = 0,
) -> None:
    """Angle between two lines drawn along the links on an image: click two points on the proximal link, then
    two on the distal link, in a local web page (or give --points). Each measurement is appended to --out."""
    from .lines import LinesRecorder, serve_lines_page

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


def main() -> None:
    """Console entry point."""
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR - 1)  # our own messages say what failed
    try:
        app()
    except BrokenPipeError:  # e.g. piped into head
        sys.stderr.close()


if __name__ == "__main__":
    main()
