"""'board' and 'markers': print files at exact scale (PDF, SVG, PNG) and the board file."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..camera.board import BoardSpec, save_board_spec
from ..errors import ConfigError
from ..files import Outputs, all_or_none, atomic_write, write_text_atomic
from ..markers.dictionary import load_dictionary
from ..printing.layout import Drawing, board_page, charuco_rects, marker_png, marker_sheet
from ..printing.pdf import write_pdf
from ..printing.raster import write_png
from ..printing.svg import svg_string
from .inputs import existing_files


def check_file_name(path: Path) -> None:
    if Path(path).name in ("", ".", "..") or str(path).endswith("/"):
        raise ConfigError(f"output {str(path)!r} is not a file name: give a file, e.g. --out board.pdf")


#: ``board --page none``: the board file alone, for a board printed elsewhere
NO_PAGE = "none"


def board_files(spec: BoardSpec, out_path: Path, page: str = "A4", dpi: int = 300,
                overwrite: bool = False) -> list[Path]:
    """'jointvision board': the board as vector PDF (exact mm, scale bar, parameters) on ``page`` (a named
    page, 'WIDTHxHEIGHT' mm; turned when the board fits only so), SVG, PNG at ``dpi`` and the board file
    (TOML) that 'calibrate --board' reads. ``page`` 'none': the board file alone (``out_path`` with the
    suffix .toml), describing a board the user already has."""

    check_file_name(out_path)
    stem = out_path.with_suffix("")
    if page.strip().lower() == NO_PAGE:
        toml = Path(f"{stem}.toml")
        outputs = Outputs(existing_files([spec.dictionary]), overwrite)
        outputs.add(toml)
        outputs.check()
        save_board_spec(spec, toml)
        return [toml]
    paths = [out_path.with_suffix(".pdf"), Path(f"{stem}.svg"), Path(f"{stem}.png"), Path(f"{stem}.toml")]
    outputs = Outputs(existing_files([spec.dictionary]), overwrite)
    for p in paths:
        outputs.add(p)
    drawing = board_page(spec, page)  # a board too large for the page is said before anything is checked
    outputs.check()
    image = Drawing(spec.squares_x * spec.square_mm, spec.squares_y * spec.square_mm, charuco_rects(spec)).render(dpi)
    with all_or_none():  # the four files, or none of them
        write_pdf(paths[0], [drawing])
        write_text_atomic(paths[1], svg_string(drawing))
        atomic_write(paths[2], lambda p: write_png(p, image, dpi))
        save_board_spec(spec, paths[3])
    return paths


def marker_files(dictionary: str, ids: Sequence[int], marker_mm: float, platform_mm: float, out_path: Path,
                 page: str = "A4", dpi: int = 600, overwrite: bool = False) -> tuple[list[Path], int]:
    """'jointvision markers': sheets of markers at exact scale (PDF) and one PNG per marker; returns
    (paths, pages)."""

    d = load_dictionary(dictionary)
    for i in ids:
        d.check_id(i)
    twice = sorted({i for i in ids if list(ids).count(i) > 1})
    if twice:
        raise ConfigError(f"--ids: marker(s) {', '.join(map(str, twice))} given twice; each id is printed once "
                          "(two markers of one id in view cannot be told apart)")
    check_file_name(out_path)
    pdf = out_path.with_suffix(".pdf")
    pngs = {i: Path(f"{out_path.with_suffix('')}_id{i}.png") for i in ids}
    outputs = Outputs(existing_files([dictionary]), overwrite)
    for p in [pdf, *pngs.values()]:
        outputs.add(p)
    outputs.check()
    pages = marker_sheet(d.dictionary, d.spec, list(ids), marker_mm, platform_mm, page)
    images = {i: marker_png(d.dictionary, i, marker_mm, platform_mm, dpi) for i in ids}
    with all_or_none():  # the sheets and every PNG, or none of them
        write_pdf(pdf, pages)
        for i, img in images.items():
            atomic_write(pngs[i], lambda p, img=img: write_png(p, img, dpi))
    return [pdf, *pngs.values()], len(pages)
