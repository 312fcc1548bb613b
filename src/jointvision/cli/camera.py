"""Commands for the camera: print a board and markers, calibrate, check a camera file."""


from pathlib import Path
from typing import Annotated

import typer

from ..camera.board import BoardSpec
from ..errors import ConfigError
from .common import DictOpt, OverwriteOpt, PageOpt, SourceArg, cli_errors, err, out, progress_bar

_BOARD = BoardSpec()


def register(app: typer.Typer) -> None:
    app.command()(board)
    app.command()(markers)
    app.command()(calibrate)
    app.command("camera-check")(camera_check)


DpiOpt = Annotated[int, typer.Option("--dpi", help="Resolution of the PNG, dots per inch.", min=72, max=1200)]


@cli_errors
def board(
    out_path: Annotated[Path, typer.Option("--out", help="PDF to write; SVG, PNG and TOML go beside it.")] = Path(
        "board.pdf"
    ),
    squares_x: Annotated[int, typer.Option("--squares-x", help="Squares across.")] = _BOARD.squares_x,
    squares_y: Annotated[int, typer.Option("--squares-y", help="Squares down.")] = _BOARD.squares_y,
    square_mm: Annotated[float, typer.Option("--square-mm", help="Square side, mm.")] = _BOARD.square_mm,
    marker_mm: Annotated[float, typer.Option("--marker-mm", help="Marker side, mm.")] = _BOARD.marker_mm,
    dictionary: Annotated[str, typer.Option("--dictionary", help="Marker dictionary.")] = _BOARD.dictionary,
    legacy: Annotated[
        bool, typer.Option("--legacy", help="OpenCV's legacy ChArUco pattern (boards before 4.6).")
    ] = False,
    page: Annotated[str, typer.Option("--page", help="Paper: A5, A4, Letter, Legal, A3, Tabloid, A2, A1, A0 or "
                                      "WIDTHxHEIGHT in mm (turned when the board fits only so); 'none': the "
                                      "board file alone, for a board printed elsewhere.")] = "A4",
    dpi: DpiOpt = 300,
    overwrite: OverwriteOpt = False,
) -> None:
    """Write a ChArUco calibration board: vector PDF at exact millimetres (with a scale bar and the board's
    parameters), SVG, PNG at --dpi, and the board file (TOML) that 'calibrate --board' reads.

    To describe a board you already have (e.g. OpenCV's tutorial board, 5 x 7 squares of 40 mm with 20 mm
    markers of DICT_6X6_250), give its parameters and --page none: only the board file is written."""
    from ..app import prints as prints_app
    from ..camera.board import BoardSpec
    from ..markers.dictionary import load_dictionary

    spec = BoardSpec(squares_x=squares_x, squares_y=squares_y, square_mm=square_mm, marker_mm=marker_mm,
                     dictionary=load_dictionary(dictionary).spec, legacy=legacy)
    spec.charuco_board()  # checks that the dictionary has enough markers
    paths = prints_app.board_files(spec, out_path, page, dpi, overwrite)
    if page.strip().lower() == prints_app.NO_PAGE:
        out.print(f"{spec.describe()}: board file only -> {paths[0]} (for 'calibrate --board')")
        return
    out.print(f"{spec.describe()} on {page} -> " + ", ".join(str(p) for p in paths))
    out.print("print at 100 % (no fit to page) and check the 50 mm scale bar with a ruler")


@cli_errors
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
    dpi: DpiOpt = 600,
    overwrite: OverwriteOpt = False,
) -> None:
    """Write print-ready marker sheets at exact scale (each marker on its white platform with a cut outline)
    and one PNG per marker (the white margin included)."""
    from ..app import prints as prints_app
    from ..markers import DEFAULT_DICTIONARY
    from ..markers.dictionary import load_dictionary

    try:
        id_list = [int(v) for v in ids.replace(" ", "").split(",") if v]
    except ValueError:
        raise ConfigError(f"--ids wants numbers separated by commas, e.g. 30,42, not {ids!r}") from None
    if not id_list:
        raise ConfigError("--ids wants at least one marker id, e.g. 30,42")
    spec = dictionary or DEFAULT_DICTIONARY
    paths, pages = prints_app.marker_files(spec, id_list, marker_mm, platform_mm, out_path, page, dpi, overwrite)
    out.print(f"{len(id_list)} marker(s) of {load_dictionary(spec).spec}, {marker_mm:g} mm on {platform_mm:g} mm, "
              f"{pages} page(s) -> " + ", ".join(str(p) for p in paths))


@cli_errors
def calibrate(
    source: SourceArg,
    out_path: Annotated[Path, typer.Option("--out", help="Camera file to write (.yaml, .yml, .xml or .json).")] = Path(
        "camera.yaml"
    ),
    board: Annotated[Path | None, typer.Option("--board", help="Board file (TOML) from 'jointvision board'.")] = None,
    chessboard: Annotated[
        str | None, typer.Option("--chessboard", help="A classic chessboard instead: inner corners, e.g. 9x6.")
    ] = None,
    square_mm: Annotated[float | None, typer.Option("--square-mm", help="Chessboard square side, mm.")] = None,
    ros: Annotated[bool, typer.Option("--ros", help="Also write ROS camera_info YAML (<out>_ros.yaml).")] = False,
    views: Annotated[
        int, typer.Option("--views", help="Live camera or video: stop after this many informative views; 'sim': "
                          "the views rendered.", min=4, max=500)
    ] = 25,
    frames: Annotated[int | None, typer.Option(
        "--frames", help="Read only the first N frames or images of SOURCE.", min=1)] = None,
    overwrite: OverwriteOpt = False,
    distortion: Annotated[
        str, typer.Option("--distortion", help="Distortion model: auto (chosen on held-out views), or 5, 8, 12 or "
                          "14 coefficients (5: k1 k2 p1 p2 k3; 8: + rational; 12: + thin prism; 14: + tilt).")
    ] = "auto",
) -> None:
    """Calibrate the camera from a ChArUco board (or chessboard) in an image folder, glob, video or camera.

    SOURCE 'sim' renders --views views of the board (the --board file, --chessboard, or the default board)
    through the simulated camera, calibrates from them and reports the error against the true camera.

    From a video or a live camera only views that add information are kept (new positions, sizes and tilts;
    no blurred or repeated frames) until --views are taken; Ctrl-C ends a live session early and calibrates
    with the views taken. Single corners and views far worse than the others are dropped and the camera
    solved again.
    With --distortion auto the 5, 8, 12 and 14-term distortion models are scored on held-out views (from 6
    views on) and a richer model is used only when it predicts them clearly better.
    The report (RMS, per-view errors, uncertainties, the distortion model table, coverage, verdict and advice)
    is printed and saved beside the camera file."""
    from ..app import calibrate as calibrate_app
    from ..camera.calibration import coverage_map

    spec = calibrate_app.board_spec_from_options(board, chessboard, square_mm, source)
    with progress_bar("calibrate", None) as update:
        def on_view(seen: int, total: int | None, found: list, size: tuple[int, int]) -> None:
            cover = (coverage_map(found, size) > 0).mean() if found else 0.0
            update(seen, f"views {len(found)}, image covered {cover:.0%}", total)

        res = calibrate_app.calibrate_camera(source, spec, out_path, board, ros, views, frames, overwrite, on_view,
                                             distortion)
    out.print(res.report)
    out.print("-> " + ", ".join(str(p) for p in res.written))


@cli_errors
def camera_check(
    camera: Annotated[Path, typer.Argument(help="Camera file (OpenCV YAML/XML/JSON or ROS camera_info YAML).")],
) -> None:
    """Check a camera file: plausible focal lengths and principal point, and a distortion that does not fold
    the image. Exit code 1 when there are warnings."""
    import numpy as np

    from ..camera.checks import check_camera
    from ..camera.io import load_camera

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
