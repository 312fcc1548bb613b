"""'calibrate': the camera solved from views of a ChArUco board or a chessboard, and its files written."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..camera.board import BoardSpec, load_board_spec
from ..camera.calibration import (
    CalibrationResult,
    View,
    calibrate_views,
    collect_views,
    distortion_terms,
    plot_coverage,
)
from ..camera.io import check_camera_path, ros_distortion_model, write_opencv_yaml, write_ros_yaml
from ..camera.model import CameraModel
from ..errors import ConfigError
from ..files import Outputs, all_or_none, atomic_write, write_text_atomic
from ..io.capture import CameraCapture
from ..io.frame import FrameSource
from ..io.images import ImageFiles
from ..io.sources import check_source_found, open_source
from ..io.threads import FirstFrames
from .inputs import count_frames


# ----------------------------------------------------------------------------------------------- camera
def board_spec_from_options(board: Path | None, chessboard: str | None, square_mm: float | None,
                            source: str = "") -> BoardSpec:
    """The board of 'calibrate': a board file, or a chessboard given by its inner corners and square size; for
    the simulated camera (``source`` 'sim') the package's default board when neither is given. A SOURCE file
    or folder that does not exist is named first."""
    check_source_found(source)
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
    if board is None and is_sim(source):
        if square_mm is not None:
            raise ConfigError("--square-mm is for --chessboard")
        return BoardSpec()
    if board is None:
        raise ConfigError("give the board: --board board.toml (from 'jointvision board') or --chessboard 9x6")
    if square_mm is not None:
        raise ConfigError("--square-mm is for --chessboard; a board file holds its own sizes")
    return load_board_spec(board)


def is_sim(source: str) -> bool:
    return source.strip().lower() == "sim"


@dataclass
class CameraCalibration:
    """What 'calibrate' found and wrote; ``truth`` is the simulated camera when SOURCE was 'sim'."""

    result: CalibrationResult
    report: str
    written: list[Path]
    truth: CameraModel | None = None


def truth_report(camera: CameraModel, truth: CameraModel) -> str:
    """The calibrated camera against the true one: focal lengths in %, principal point in px."""
    return ("against the true (simulated) camera: "
            f"fx {camera.fx:.2f} px ({100 * (camera.fx / truth.fx - 1):+.3f} %), "
            f"fy {camera.fy:.2f} px ({100 * (camera.fy / truth.fy - 1):+.3f} %), "
            f"cx {camera.K[0, 2] - truth.K[0, 2]:+.2f} px, cy {camera.K[1, 2] - truth.K[1, 2]:+.2f} px "
            f"(true fx {truth.fx:.2f}, fy {truth.fy:.2f}, cx {truth.K[0, 2]:.2f}, cy {truth.K[1, 2]:.2f} px)")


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
    distortion: str = "auto",
) -> CameraCalibration:
    """'jointvision calibrate': board views from an image folder or glob (every image), a video or a live camera
    (only views that add information, until ``views``; Ctrl-C ends a live session and calibrates with the
    views taken), the camera solved with outlier rejection, and its files written.

    ``distortion``: 'auto' (the model chosen on held-out views) or 5, 8, 12 or 14 coefficients. With ``ros``,
    a forced 12 or 14 is refused before anything is read (ROS names no such model); when 'auto' chooses one,
    only the OpenCV camera file is written and the report says why."""
    terms = distortion_terms(distortion)
    if ros and terms in (12, 14):
        raise ConfigError(f"--ros: ROS camera_info has no distortion model for {terms} terms (plumb_bob has 5, "
                          "rational_polynomial 8): use --distortion 5, 8 or auto, or drop --ros")
    paths = camera_output_paths(Path(out_path), ros)
    if is_sim(source_spec):
        return calibrate_sim(spec, paths, board_path, views if frames is None else min(views, frames), overwrite,
                             on_view, distortion)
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
    total = count_frames(src)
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
    return write_calibration(calibrate_views(found, size, distortion=distortion), spec, paths, ros)


def calibrate_sim(
    spec: BoardSpec, paths: dict[str, Path], board_path: Path | None, n: int, overwrite: bool,
    on_view: Callable[[int, int | None, list[View], tuple[int, int]], None] | None, distortion: str,
) -> CameraCalibration:
    """'calibrate sim': ``n`` views of the board rendered through the simulated camera (``sim.board.
    board_sequence``), calibrated as images are, the result compared with the true camera."""
    from ..sim.board import board_sequence
    from ..sim.scenes import sim_camera

    outputs = Outputs([board_path], overwrite)
    for p in paths.values():
        outputs.add(p)
    outputs.check()
    truth = sim_camera()

    def seen(k: int, found: list[View], size: tuple[int, int], _kept: bool) -> None:
        if on_view is not None:
            on_view(k, n, found, size)

    found, size = collect_views(board_sequence(spec, n, camera=truth), spec, on_view=seen)
    return write_calibration(calibrate_views(found, size, distortion=distortion), spec, paths, "ros" in paths,
                             truth)


def write_calibration(res: CalibrationResult, spec: BoardSpec, paths: dict[str, Path], ros: bool,
                      truth: CameraModel | None = None) -> CameraCalibration:
    """The camera file (and the ROS one), the report and the coverage plot written for ``res``."""
    report = res.report(spec)
    if truth is not None:
        report += "\n" + truth_report(res.camera, truth)
    if ros and ros_distortion_model(res.camera) is None:
        del paths["ros"]
        report += (f"\nROS camera_info not written: the chosen {res.camera.dist.size}-term distortion has no ROS "
                   "model (plumb_bob has 5 terms, rational_polynomial 8); use --distortion 8 for a ROS file")
    with all_or_none():  # the camera file, its report and plot, or none of them
        write_opencv_yaml(res.camera, paths["camera"])
        if "ros" in paths:
            write_ros_yaml(res.camera, paths["ros"])
        write_text_atomic(paths["report"], report + "\n")
        atomic_write(paths["coverage"], lambda p: plot_coverage(res, p))
    return CameraCalibration(res, report, list(paths.values()), truth)
