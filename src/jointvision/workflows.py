"""Workflows: the step sequences that the CLI, the demo, the simulated experiments and the benchmarks call.

Each workflow checks its outputs before it processes anything (``files.Outputs``: never an input, an existing
file only with ``overwrite``, a folder that can be written), runs its steps, and writes its files atomically.
The rules of the set-up (the hinge is kept only where the pin model fits) are applied here and nowhere else.
Progress is reported through plain callbacks; nothing here prints.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .camera.board import BoardSpec, save_board_spec
from .camera.calibration import CalibrationResult, View, calibrate_views, collect_views, plot_coverage
from .camera.checks import check_camera
from .camera.io import check_camera_path, load_camera, write_opencv_yaml, write_ros_yaml
from .camera.model import CameraModel
from .errors import ConfigError, MeasurementError
from .files import Outputs, atomic_write, write_text_atomic
from .filters import make_filter
from .io.sinks import FILTER_COLUMNS, CsvSink, TrackRow
from .io.sources import (
    CameraCapture,
    CameraSettings,
    FirstFrames,
    Frame,
    FrameSource,
    ImageFiles,
    SimSource,
    check_fps,
    open_source,
    threaded,
)
from .joint.model import JointModel, load_joint, save_joint
from .joint.setup import PIN_MAX_RMS_MM, HingeCalibration, ZeroResult, measure_hinge, measure_zero_offset
from .markers.detect import DetectorSettings
from .pipeline import Tracker, track
from .sim.scenes import Motion

#: progress callback: (frames done, frames in all or None, a short text)
Progress = Callable[[int, int | None, str], None]
#: frames that 'zero' and 'hinge' take from a live camera unless told otherwise
LIVE_FRAMES = 60


def _report(progress: Progress | None, done: int, total: int | None, info: str) -> None:
    if progress is not None:
        progress(done, total, info)


def _count(source: object) -> int | None:
    n = len(source) if hasattr(source, "__len__") else 0  # type: ignore[arg-type]
    return n or None


# -------------------------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class SimOptions:
    """The simulated instrument as a source (``SOURCE`` = ``sim``)."""

    motion: Motion = field(default_factory=Motion)
    scene: str = "near"
    seed: int = 0
    occlude: dict[int, tuple[float, float]] | None = None


@dataclass
class Input:
    """An opened source with its camera; ``files`` are the input files (the output guard protects them) and
    ``notes`` the warnings found on the way (a camera file that fails its checks)."""

    source: FrameSource
    camera: CameraModel
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    kind: str = "files"  # "files", "video", "camera" or "sim"
    granted: dict[str, object] = field(default_factory=dict)  # a live camera's actual settings

    @property
    def is_sim(self) -> bool:
        return self.kind == "sim"


def sim_axis(model: JointModel) -> str:
    """'y' or 'z': the simulated instrument bends about one of those; ConfigError for other axes."""
    for name, vec in (("y", (0.0, 1.0, 0.0)), ("z", (0.0, 0.0, 1.0))):
        if all(math.isclose(a, b, abs_tol=1e-9) for a, b in zip(model.axis, vec, strict=True)):
            return name
    raise ConfigError("the simulated instrument bends about y or z: use --axis y or --axis z with 'sim'")


def load_model(joint_path: Path | None, **overrides: Any) -> tuple[JointModel, list[str]]:
    """The joint file (or the defaults) with the command line's options applied, its ids checked against its
    dictionary; returns (model, notes)."""
    from .markers.dictionary import load_dictionary

    base = load_joint(joint_path) if joint_path is not None else JointModel()
    model, notes = base.with_overrides(**overrides)
    d = load_dictionary(model.dictionary)
    d.check_id(model.proximal_id, "proximal")
    d.check_id(model.distal_id, "distal")
    return model, notes


def open_input(
    spec: str, model: JointModel, camera_path: Path | None = None, fps: float | None = None,
    sim: SimOptions | None = None, frames: int | None = None, live_frames: int | None = None,
    camera_settings: CameraSettings | None = None,
) -> Input:
    """Open SOURCE and its camera. ``frames`` keeps the first N frames (``live_frames`` for a live camera when
    ``frames`` is not given). The camera file is checked (its warnings are in ``notes``). The source is read on
    a thread of its own: every frame in order from files, the newest frame from a live camera."""
    files: list[Path] = []
    notes: list[str] = []
    check_fps(fps)
    if spec.strip().lower() == "sim":
        sim = sim or SimOptions()
        src: FrameSource = SimSource(sim.motion, sim_axis(model), sim.scene, sim.seed, sim.occlude)
        cam = load_camera(camera_path) if camera_path is not None else src.camera  # type: ignore[attr-defined]
    else:
        if camera_path is None:
            raise ConfigError("--camera is required for real images: give the camera's calibration file")
        cam = load_camera(camera_path)
        notes += [f"{camera_path}: {w}" for w in check_camera(cam)]
        src = open_source(spec, fps, camera_settings)
    if camera_path is not None:
        files.append(Path(camera_path))
    files += _existing_files([model.dictionary])
    kind = {SimSource: "sim", CameraCapture: "camera", ImageFiles: "files"}.get(type(src), "video")
    granted = src.granted() if isinstance(src, CameraCapture) else {}
    if isinstance(src, ImageFiles):
        files += src.paths
    elif kind == "video":
        files.append(Path(spec))
    if frames is None and kind == "camera":
        frames = live_frames
    src = threaded(src)
    if frames is not None:
        src = FirstFrames(src, frames)
    return Input(src, cam, files, notes, kind, granted)


def _existing_files(names: Iterable[str]) -> list[Path]:
    """Those of ``names`` that are files (a dictionary given as a file, not by name)."""
    found = []
    for n in names:
        try:
            if Path(n).is_file():
                found.append(Path(n))
        except (OSError, ValueError):
            pass
    return found


def _first_frame_checked(source: Iterable[Frame], camera: CameraModel) -> Iterator[Frame]:
    """The frames of ``source``; the first readable one must fit the camera (ConfigError before any output)."""
    checked = False
    for frame in source:
        if not checked and frame.image is not None:
            h, w = frame.image.shape[:2]
            camera.check_image(w, h)
            checked = True
        yield frame


# ----------------------------------------------------------------------------------------- joint set-up
def zero_model(
    model: JointModel, camera: CameraModel, source: Iterable[Frame],
    on_frame: Callable[[Frame, bool], None] | None = None, detector_settings: DetectorSettings | None = None,
) -> tuple[JointModel, ZeroResult]:
    """The model with its zero offset measured on ``source`` (the joint locked at 0 deg). A new zero drops
    the hinge (it was measured against the old one)."""
    res = measure_zero_offset(_first_frame_checked(source, camera), Tracker(model, camera, detector_settings),
                              on_frame)
    return model.with_zero(res.prox_R_dist, res.spread_deg, res.frames_used, res.rest_offset_mm), res


def hinge_model(
    model: JointModel, camera: CameraModel, source: Iterable[Frame],
    on_frame: Callable[[Frame, bool], None] | None = None, detector_settings: DetectorSettings | None = None,
) -> tuple[JointModel, HingeCalibration]:
    """The hinge axis's direction and the hinge point measured from ``source`` (the joint moved over its
    range), and the model that uses them: the direction always, the point only where the pin model fits
    (``HingeCalibration.apply``)."""
    res = measure_hinge(_first_frame_checked(source, camera), Tracker(model, camera, detector_settings), on_frame)
    return res.apply(model), res


def pin_refused_note(res: HingeCalibration) -> str:
    """Why the hinge point was not saved (empty when it was)."""
    if res.pin_ok:
        return ""
    why = (f"the pin model does not fit (misfit {res.pin.rms_mm:.2f} mm RMS > {PIN_MAX_RMS_MM} mm: markers too "
           "small to locate the hinge, or the joint is no pin joint)" if res.pin is not None else
           f"the hinge point cannot be located ({res.pin_note})")
    return (why + ": no hinge point is saved, the angle uses the rotation-only model"
            + ("; the axis direction was estimated from the rotations alone" if res.axis is not None else ""))


@dataclass
class JointCalibration:
    """Zero and hinge measured in one go. ``model`` is what the commands would save (the axis direction, and
    the hinge point only when it was accepted); ``hinge_note`` says why the point was left out."""

    model: JointModel
    zero: ZeroResult
    hinge: HingeCalibration | None = None
    hinge_note: str = ""

    def with_hinge_regardless(self) -> JointModel:
        """The model with the fitted hinge point even where it was refused (for comparisons)."""
        if self.hinge is None or self.hinge.pin is None:
            return self.model
        p = self.hinge.pin
        return self.model.with_hinge(p.hinge_point_mm, p.rest_offset_mm, p.rms_mm)


def calibrate_joint(
    model: JointModel, camera: CameraModel, zero_source: Iterable[Frame],
    hinge_source: Iterable[Frame] | None = None, detector_settings: DetectorSettings | None = None,
) -> JointCalibration:
    """Zero offset from ``zero_source``, then (optionally) the hinge axis and point from ``hinge_source``, with
    the rule that keeps the point only where the pin model fits. A hinge that cannot be measured at all (too
    few good frames, too little motion) leaves the rotation-only model, with the reason in ``hinge_note``."""
    zeroed, zres = zero_model(model, camera, zero_source, detector_settings=detector_settings)
    cal = JointCalibration(zeroed, zres)
    if hinge_source is None:
        return cal
    try:
        res = measure_hinge(hinge_source, Tracker(zeroed, camera, detector_settings))
    except MeasurementError as exc:
        cal.hinge_note = f"hinge not measured: {exc}"
        return cal
    cal.hinge = res
    cal.model = res.apply(zeroed)
    if not res.pin_ok:
        cal.hinge_note = (f"hinge point not used: misfit {res.pin.rms_mm:.3f} mm RMS > {PIN_MAX_RMS_MM} mm "
                          "(markers too small to locate it)" if res.pin is not None else
                          f"hinge point not located: {res.pin_note}")
    return cal


def zero(
    inp: Input, model: JointModel, out_path: Path, joint_path: Path | None = None, overwrite: bool = False,
    on_frame: Callable[[Frame, bool], None] | None = None,
) -> tuple[JointModel, ZeroResult]:
    """'jointvision zero': measure the zero offset and write the joint file."""
    outputs = Outputs(inp.files + [joint_path], overwrite)
    outputs.add(out_path, in_place=joint_path is not None and Path(out_path) == Path(joint_path))
    outputs.check()
    try:
        model, res = zero_model(model, inp.camera, inp.source, on_frame)
    finally:
        inp.source.close()
    save_joint(model, out_path)
    return model, res


def hinge(
    inp: Input, model: JointModel, joint_path: Path, out_path: Path | None = None, overwrite: bool = False,
    on_frame: Callable[[Frame, bool], None] | None = None,
) -> tuple[JointModel, HingeCalibration, Path]:
    """'jointvision hinge': measure the hinge axis and locate the hinge, and update the joint file (or write
    ``out_path``)."""
    target = Path(out_path or joint_path)
    outputs = Outputs(inp.files + [joint_path], overwrite)
    outputs.add(target, in_place=target == Path(joint_path))
    outputs.check()
    try:
        model, res = hinge_model(model, inp.camera, inp.source, on_frame)
    finally:
        inp.source.close()
    save_joint(model, target)
    return model, res, target


# --------------------------------------------------------------------------------------------- tracking
def run_track(
    source: FrameSource, tracker: Tracker, out_path: Path | None = None, extra_columns: Sequence[str] = (),
    on_row: Callable[[TrackRow], None] | None = None, keep_rows: bool = True, angle_filter: str = "none",
    on_warning: Callable[[str], None] | None = None,
) -> list[TrackRow]:
    """Track every frame of ``source``; rows go to the CSV at ``out_path`` (flushed as they go) and to
    ``on_row``. The first frame must fit the camera: a mismatch stops before any row is written.
    ``angle_filter``: 'kalman', 'one-euro' or 'none' (``filters``)."""
    filt = make_filter(angle_filter)
    if filt is not None:
        extra_columns = [*FILTER_COLUMNS, *extra_columns]
    sink: CsvSink | None = None
    rows: list[TrackRow] = []
    try:
        for _, _, row in track(_first_frame_checked(source, tracker.camera), tracker, angle_filter=filt,
                               on_warning=on_warning):
            if sink is None and out_path is not None:
                sink = CsvSink(out_path, list(extra_columns))
            if sink is not None:
                sink.write(row)
            if keep_rows:
                rows.append(row)
            if on_row is not None:
                on_row(row)
        if sink is None and out_path is not None:  # a source without frames: the header only
            CsvSink(out_path, list(extra_columns)).close()
    finally:
        source.close()
        if sink is not None:
            sink.close()
    return rows


def track_file(
    inp: Input, model: JointModel, out_path: Path | None = None, joint_path: Path | None = None,
    overwrite: bool = False, on_row: Callable[[TrackRow], None] | None = None, angle_filter: str = "none",
    on_warning: Callable[[str], None] | None = None, keep_rows: bool = True,
) -> list[TrackRow]:
    """'jointvision track': the angle of every frame of the input, to a CSV when ``out_path`` is given;
    ``on_warning`` hears of a hinge axis that looks off (once). Without ``keep_rows`` the rows only go to the
    CSV and ``on_row`` (a long recording need not fit in memory) and the list returned is empty."""
    make_filter(angle_filter)  # a wrong name stops before any work
    if out_path is not None:
        outputs = Outputs(inp.files + [joint_path], overwrite)
        outputs.add(out_path)
        outputs.check()
    extra = ["true_angle_deg"] if inp.is_sim else []
    return run_track(inp.source, Tracker(model, inp.camera), out_path, extra, on_row, keep_rows, angle_filter,
                     on_warning)


def smooth_file(csv_path: Path, out_path: Path, method: str = "rts", width_s: float = 0.1,
                overwrite: bool = False) -> int:
    """'jointvision smooth': a recording written by 'track' smoothed offline (every frame estimated from the
    frames before and after it); the CSV comes back with ``angle_smoothed_deg`` and ``sigma_smoothed_deg``.
    Returns the number of frames with a smoothed angle."""
    import csv

    from .files import check_number
    from .filters import gaussian_smooth, rts_smooth

    if method not in ("rts", "gaussian"):
        raise ConfigError(f"--method must be rts or gaussian, got {method!r}")
    check_number(width_s, "--width-s", lo=0.001, hi=60.0)
    outputs = Outputs([csv_path], overwrite)
    outputs.add(out_path)
    outputs.check()
    rows = read_track_csv(csv_path)
    raw = "angle_raw_deg" if "angle_raw_deg" in rows[0] else "angle_deg"

    def col(name: str) -> np.ndarray:
        vals = []
        for r in rows:
            try:
                vals.append(float(r.get(name) or "nan"))
            except ValueError:
                vals.append(math.nan)
        return np.array(vals)

    t = col("t_s")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ConfigError(f"{csv_path}: column t_s must hold increasing time stamps")
    fn = rts_smooth if method == "rts" else gaussian_smooth
    res = fn(t, col(raw), col("sigma_deg")) if method == "rts" else fn(t, col(raw), col("sigma_deg"), width_s)
    fields = list(rows[0]) + [c for c in ("angle_smoothed_deg", "sigma_smoothed_deg") if c not in rows[0]]

    def write(p: Path) -> None:
        with p.open("w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=fields, lineterminator="\n")
            w.writeheader()
            for r, a, sg in zip(rows, res.angle_deg, res.sigma_deg, strict=True):
                w.writerow({**r, "angle_smoothed_deg": "" if not math.isfinite(a) else f"{a:.6g}",
                            "sigma_smoothed_deg": "" if not math.isfinite(sg) else f"{sg:.6g}"})

    atomic_write(out_path, write)
    return int(np.isfinite(res.angle_deg).sum())


def read_track_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV written by 'track' (ConfigError when it is not one)."""
    import csv

    if not Path(path).is_file():
        raise ConfigError(f"track CSV {path} does not exist")
    try:
        with Path(path).open(newline="", encoding="utf-8", errors="replace") as fh:
            rows = list(csv.DictReader(fh))
    except csv.Error as exc:
        raise ConfigError(f"{path}: not a readable CSV ({exc})") from None
    if not rows or not {"t_s", "angle_deg", "sigma_deg"} <= set(rows[0]):
        raise ConfigError(f"{path}: not a CSV written by 'jointvision track' (needs t_s, angle_deg, sigma_deg)")
    return rows


DEMO_STAMP = ".jointvision-demo"


def _claim_folder(folder: Path, stamp: str, names: Sequence[str], overwrite: bool = False) -> None:
    """A folder a command fills with its own files: refused when it holds any of ``names`` that this command
    did not write (no ``stamp`` file in it) unless ``overwrite``; the stamp is left for the next run."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot write the folder {folder}: {exc.strerror}") from None
    if not folder.is_dir():
        raise ConfigError(f"{folder} is not a folder")
    if not (folder / stamp).exists() and not overwrite:
        taken = [n for n in names if (folder / n).exists()]
        if taken:
            raise ConfigError(f"{folder} holds {', '.join(taken)} not written by this command: give another folder "
                              "or --overwrite")
    write_text_atomic(folder / stamp, "written by jointvision; its files here may be replaced by the next run\n")


@dataclass
class DemoResult:
    joint_path: Path
    csv_path: Path
    plot_path: Path
    calibration: JointCalibration
    rows: list[TrackRow]


def demo(
    out_dir: Path, axis: str = "y", duration_s: float = 4.0, scene: str = "near", seed: int = 0,
    on_row: Callable[[TrackRow], None] | None = None,
) -> DemoResult:
    """The main job on the simulated instrument: zero with the joint locked at 0 deg, the hinge from a sweep
    (kept only where the pin model fits), a smooth motion tracked with each marker hidden for a moment, the
    CSV and a plot of measured against true angle. ``out_dir`` is the demo's own folder (it may be reused)."""
    from .validation.report import plot_tracking

    model, _ = JointModel().with_overrides(axis=axis)
    ax = sim_axis(model)
    _claim_folder(out_dir, DEMO_STAMP, ["joint.toml", "angles.csv", "angles.png"])
    zsrc = SimSource(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=15), ax, scene, seed)
    hsrc = SimSource(Motion(kind="sweep", amplitude_deg=40.0, step_deg=10.0, frames_per_angle=2), ax, scene,
                     seed + 2)
    cal = calibrate_joint(model, zsrc.camera, zsrc, hsrc)
    joint_path = out_dir / "joint.toml"
    save_joint(cal.model, joint_path)
    # the proximal marker is hidden for 0.5 s (its last pose is held), then the distal marker for 0.3 s (no
    # angle: those rows are flagged)
    t_hide = duration_s * 0.4
    hide = {model.proximal_id: (t_hide, t_hide + 0.5), model.distal_id: (t_hide + 1.0, t_hide + 1.3)}
    src = SimSource(Motion(kind="smooth", duration_s=duration_s), ax, scene, seed + 1, hide)
    csv_path = out_dir / "angles.csv"
    rows = run_track(src, Tracker(cal.model, src.camera), csv_path, ["true_angle_deg"], on_row)
    plot_path = out_dir / "angles.png"
    atomic_write(plot_path, lambda p: plot_tracking(rows, p, title=f"simulated instrument, axis {axis}, "
                                                                  f"scene {scene}"))
    return DemoResult(joint_path, csv_path, plot_path, cal, rows)


# ----------------------------------------------------------------------------------------------- camera
def board_spec_from_options(board: Path | None, chessboard: str | None, square_mm: float | None) -> BoardSpec:
    """The board of 'calibrate': a board file, or a chessboard given by its inner corners and square size."""
    from .camera.board import load_board_spec

    if board is not None and chessboard is not None:
        raise ConfigError("give either --board or --chessboard, not both")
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
    if square_mm is not None:
        raise ConfigError("--square-mm is for --chessboard; a board file holds its own sizes")
    return load_board_spec(board)


@dataclass
class CameraCalibration:
    result: CalibrationResult
    report: str
    written: list[Path]


def camera_output_paths(out_path: Path, ros: bool) -> dict[str, Path]:
    """The files 'calibrate' writes beside ``out_path``: the camera, optionally ROS, the report, coverage."""
    check_camera_path(out_path)
    stem = out_path.with_suffix("")
    paths = {"camera": out_path, "report": Path(f"{stem}_report.txt"), "coverage": Path(f"{stem}_coverage.png")}
    if ros:
        paths["ros"] = Path(f"{stem}_ros.yaml")
    return paths


def calibrate_camera(
    source_spec: str, spec: BoardSpec, out_path: Path, board_path: Path | None = None, ros: bool = False,
    views: int = 25, frames: int | None = None, overwrite: bool = False,
    on_view: Callable[[int, int | None, list[View], tuple[int, int]], None] | None = None,
) -> CameraCalibration:
    """'jointvision calibrate': board views from an image folder or glob (every image), a video or a live camera
    (only views that add information, until ``views``; Ctrl-C ends a live session and calibrates with the
    views taken), the camera solved with outlier rejection, and its files written."""
    paths = camera_output_paths(Path(out_path), ros)
    src: FrameSource = open_source(source_spec)
    inputs: list[Path | None] = [board_path]
    if isinstance(src, ImageFiles):
        inputs += src.paths
    elif not isinstance(src, CameraCapture):
        inputs.append(Path(source_spec))
    outputs = Outputs(inputs, overwrite)
    for p in paths.values():
        outputs.add(p)
    try:
        outputs.check()
    except ConfigError:
        src.close()
        raise
    if frames is not None:
        src = FirstFrames(src, frames)
    select = not isinstance(src, ImageFiles)
    total = _count(src)
    state: dict[str, Any] = {"views": [], "size": None}

    def stream() -> Iterator[tuple[np.ndarray | None, str]]:
        for f in src:
            if f.image is None and f.error.startswith("camera"):
                break
            yield f.image, (Path(f.file).name if f.file else f"frame {f.index}")
            if select and len(state["views"]) >= views:
                break

    def seen(n: int, found: list[View], size: tuple[int, int], _kept: bool) -> None:
        state["views"], state["size"] = found, size
        if on_view is not None:
            on_view(n, total, found, size)

    try:
        found, size = collect_views(stream(), spec, select=select, on_view=seen)
    except KeyboardInterrupt:  # a live session ended by hand: calibrate with the views taken
        found, size = state["views"], state["size"]
        if size is None:
            raise
    finally:
        src.close()
    res = calibrate_views(found, size)
    report = res.report(spec)
    write_opencv_yaml(res.camera, paths["camera"])
    if ros:
        write_ros_yaml(res.camera, paths["ros"])
    write_text_atomic(paths["report"], report + "\n")
    atomic_write(paths["coverage"], lambda p: plot_coverage(res, p))
    return CameraCalibration(res, report, list(paths.values()))


def _file_name(path: Path) -> None:
    if Path(path).name in ("", ".", "..") or str(path).endswith("/"):
        raise ConfigError(f"output {str(path)!r} is not a file name: give a file, e.g. --out board.pdf")


def board_files(spec: BoardSpec, out_path: Path, page: str = "A4", dpi: int = 300,
                overwrite: bool = False) -> list[Path]:
    """'jointvision board': the board as vector PDF (exact mm, scale bar, parameters), SVG, PNG at ``dpi`` and
    the board file (TOML) that 'calibrate --board' reads."""
    from .printing.layout import Drawing, board_page, charuco_rects
    from .printing.pdf import write_pdf
    from .printing.raster import write_png
    from .printing.svg import svg_string

    _file_name(out_path)
    stem = out_path.with_suffix("")
    paths = [out_path.with_suffix(".pdf"), Path(f"{stem}.svg"), Path(f"{stem}.png"), Path(f"{stem}.toml")]
    outputs = Outputs(_existing_files([spec.dictionary]), overwrite)
    for p in paths:
        outputs.add(p)
    outputs.check()
    drawing = board_page(spec, page)
    image = Drawing(spec.squares_x * spec.square_mm, spec.squares_y * spec.square_mm, charuco_rects(spec)).render(dpi)
    write_pdf(paths[0], [drawing])
    write_text_atomic(paths[1], svg_string(drawing))
    atomic_write(paths[2], lambda p: write_png(p, image, dpi))
    save_board_spec(spec, paths[3])
    return paths


def marker_files(dictionary: str, ids: Sequence[int], marker_mm: float, platform_mm: float, out_path: Path,
                 page: str = "A4", dpi: int = 600, overwrite: bool = False) -> tuple[list[Path], int]:
    """'jointvision markers': sheets of markers at exact scale (PDF) and one PNG per marker; returns
    (paths, pages)."""
    from .markers.dictionary import load_dictionary
    from .printing.layout import marker_png, marker_sheet
    from .printing.pdf import write_pdf
    from .printing.raster import write_png

    d = load_dictionary(dictionary)
    for i in ids:
        d.check_id(i)
    _file_name(out_path)
    pdf = out_path.with_suffix(".pdf")
    pngs = {i: Path(f"{out_path.with_suffix('')}_id{i}.png") for i in ids}
    outputs = Outputs(_existing_files([dictionary]), overwrite)
    for p in [pdf, *pngs.values()]:
        outputs.add(p)
    outputs.check()
    pages = marker_sheet(d.dictionary, d.spec, list(ids), marker_mm, platform_mm, page)
    images = {i: marker_png(d.dictionary, i, marker_mm, platform_mm, dpi) for i in ids}
    write_pdf(pdf, pages)
    for i, img in images.items():
        atomic_write(pngs[i], lambda p, img=img: write_png(p, img, dpi))
    return [pdf, *pngs.values()], len(pages)



# -------------------------------------------------------------------------------------------- validation
def _write_report(out_dir: Path, title: str, sections: list, tables: dict[str, list], pdf: bool) -> list[Path]:
    from .validation.report import write_html_report, write_pdf_report, write_tables_csv

    written = []
    for name, rows in tables.items():
        path = out_dir / f"{name}.csv"
        atomic_write(path, lambda p, rows=rows: write_tables_csv(rows, p))
        written.append(path)
    atomic_write(out_dir / "report.html", lambda p: write_html_report(p, title, sections))
    written.append(out_dir / "report.html")
    if pdf:
        atomic_write(out_dir / "report.pdf", lambda p: write_pdf_report(p, title, sections))
        written.append(out_dir / "report.pdf")
    return written


def _report_outputs(out_dir: Path, names: Iterable[str], inputs: Iterable[Path | None], overwrite: bool) -> None:
    outputs = Outputs(inputs, overwrite)
    for n in names:
        outputs.add(out_dir / n)
    outputs.check()


def discrete_report(
    protocol: Path, vision: Path, out_dir: Path, em: Path | None = None, em_tools: tuple[str, str] = ("1", "2"),
    em_axis: np.ndarray | None = None, tendon: Path | None = None, svg_dir: Path | None = None, gold: str = "em",
    pdf: bool = False, overwrite: bool = False,
) -> Any:
    """'jointvision analyze discrete': every method against the gold standard, per-angle precision, the
    calibrated model, the report and its tables."""
    from .tendon.fit import save_calibrated
    from .tendon.model import load_tendon_joint
    from .validation.experiments import analyze_discrete, calibrated_model, plot_discrete

    names = ["errors.csv", "steps.csv", "precision.csv", "readings.csv", "calibrated_fits.csv", "report.html",
             "calibrated.toml"] + (["report.pdf"] if pdf else [])
    _report_outputs(out_dir, names, [protocol, vision, em, tendon], overwrite)
    model = load_tendon_joint(tendon) if tendon is not None else None
    res = analyze_discrete(protocol, vision, em, em_tools, em_axis, model, svg_dir, gold)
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
    return res


def continuous_report(
    vision: Path, em: Path, out_dir: Path, em_tools: tuple[str, str] = ("1", "2"), em_axis: np.ndarray | None = None,
    zero_s: float = 0.5, max_lag_s: float = 1.0, pdf: bool = False, overwrite: bool = False,
) -> Any:
    """'jointvision analyze continuous': vision and EM on one time base, the lag, the errors, the report."""
    from .files import check_number
    from .validation.experiments import analyze_continuous, plot_continuous

    check_number(zero_s, "--zero-s", lo=0.0, lo_open=True, hi=3600.0)
    check_number(max_lag_s, "--max-lag-s", lo=0.0, lo_open=True, hi=600.0)
    names = ["lag.csv", "errors.csv", "report.html"] + (["report.pdf"] if pdf else [])
    _report_outputs(out_dir, names, [vision, em], overwrite)
    res = analyze_continuous(vision, em, em_tools, em_axis, zero_s, max_lag_s)
    summary = [{"lag_s": res.lag_s, "correlation": res.correlation}]
    stats = [{"alignment": "as recorded", **res.stats_raw}, {"alignment": "after the lag", **res.stats_aligned}]
    _write_report(out_dir, "Continuous tracking against the EM sensor",
                  [("Lag of the EM signal behind vision", [summary]), ("Errors (vision - EM)", [stats]),
                   ("Overlay", [plot_continuous(res)])], {"lag": summary, "errors": stats}, pdf)
    return res


def simulate_experiment(kind: str, out_dir: Path, overwrite: bool = False, **options: Any) -> Any:
    """'jointvision simulate discrete|continuous': the experiment's files (as a lab records them) in
    ``out_dir``, with the simulated truth beside them."""
    from .sim import experiment

    names = {"discrete": ["protocol.csv", "vision.csv", "em.csv", "tendon.toml", "truth.csv", "svg"],
             "continuous": ["vision.csv", "em.csv"]}[kind]
    if not overwrite and out_dir.is_dir() and any((out_dir / n).exists() for n in names):
        taken = [n for n in names if (out_dir / n).exists()]
        raise ConfigError(f"{out_dir} holds {', '.join(taken)}: give --overwrite to replace them, or another --out")
    _report_outputs(out_dir, [n for n in names if n != "svg"], (), True)
    if kind == "discrete":
        return experiment.simulate_discrete(out_dir, **options)
    return experiment.simulate_continuous(out_dir, **options)
