"""Tests for printing: PDF/SVG/PNG output (read back with pdfplumber and Pillow), ChArUco board and marker layouts."""

from __future__ import annotations

import itertools
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pdfplumber
import pytest
from PIL import Image

import jointvision.printing.layout as P
from jointvision.camera.board import BoardSpec, board_y_down
from jointvision.errors import ConfigError
from jointvision.printing.pdf import write_pdf
from jointvision.printing.raster import write_png
from jointvision.printing.svg import svg_string

BOARD = BoardSpec()
SQ, MK, NX, NY = BOARD.square_mm, BOARD.marker_mm, BOARD.squares_x, BOARD.squares_y
TOL = 1e-4  # mm: the PDF stores 6 decimals of a point


def _spec(nx: int = NX, ny: int = NY, legacy: bool = False) -> BoardSpec:
    return BoardSpec(squares_x=nx, squares_y=ny, square_mm=SQ, marker_mm=MK, legacy=legacy)


def _pdf_pages(path: Path) -> list[dict]:
    """Every page's filled rectangles (x, y, w, h) and stroked lines (x1, y1, x2, y2, width) in mm from the
    top-left corner, and its text, as pdfplumber (pdfminer) reads them."""
    k = 72.0 / 25.4
    pages = []
    with pdfplumber.open(str(path)) as pdf:
        for page in pdf.pages:
            rects = [(r["x0"] / k, r["top"] / k, r["width"] / k, r["height"] / k) for r in page.rects]
            lines = [(ln["x0"] / k, ln["top"] / k, ln["x1"] / k, ln["bottom"] / k, ln["linewidth"] / k)
                     for ln in page.lines]
            pages.append({"rects": rects, "lines": lines, "text": page.extract_text() or "",
                          "size_mm": (float(page.width) / k, float(page.height) / k)})
    return pages


@pytest.fixture(scope="module")
def dict4() -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)


@pytest.fixture(scope="module")
def board_pdf(tmp_path_factory: pytest.TempPathFactory) -> tuple[P.Drawing, Path]:
    page = P.board_page(BOARD)
    path = tmp_path_factory.mktemp("pdf") / "board.pdf"
    write_pdf(path, [page])
    return page, path


def _is_square(r: tuple[float, float, float, float], side: float) -> bool:
    return abs(r[2] - side) < 1e-3 and abs(r[3] - side) < 1e-3


# ---------------------------------------------------------------------------------------------------------- PDF


def test_default_marker_size() -> None:
    assert MK == pytest.approx(11.7)


def test_pdf_board_squares(board_pdf: tuple[P.Drawing, Path]) -> None:
    page, path = board_pdf
    (read,) = _pdf_pages(path)
    assert read["size_mm"] == pytest.approx((210.0, 297.0), abs=TOL)
    rects = read["rects"]
    assert len(rects) == len(page.rects)
    squares = [r for r in rects if _is_square(r, SQ)]
    assert len(squares) == NX * NY // 2
    for r in squares:
        assert abs(r[2] - SQ) < TOL and abs(r[3] - SQ) < TOL
    x0 = min(r[0] for r in squares)
    y0 = min(r[1] for r in squares)
    cells = set()
    for x, y, _, _ in squares:
        col, row = round((x - x0) / SQ), round((y - y0) / SQ)
        assert abs(x - x0 - col * SQ) < TOL and abs(y - y0 - row * SQ) < TOL  # pitch is square_mm
        cells.add((col, row))
    assert cells == {(c, r) for r in range(NY) for c in range(NX) if (c + r) % 2 == 0}
    # overall extent of everything drawn for the board (squares and markers)
    board = [r for r in rects if r[1] < y0 + NY * SQ + 1.0]
    assert min(r[0] for r in board) == pytest.approx(x0, abs=TOL)
    assert max(r[0] + r[2] for r in board) - x0 == pytest.approx(NX * SQ, abs=TOL)
    assert max(r[1] + r[3] for r in board) - y0 == pytest.approx(NY * SQ, abs=TOL)
    # horizontally centred on A4
    assert x0 == pytest.approx((210.0 - NX * SQ) / 2, abs=TOL)


def test_pdf_scale_bar_ticks(board_pdf: tuple[P.Drawing, Path]) -> None:
    _, path = board_pdf
    (read,) = _pdf_pages(path)
    ticks = [r for r in read["rects"]
             if abs(r[2] - P.SCALE_TICK_WIDTH_MM) < TOL and abs(r[3] - P.SCALE_TICK_HEIGHT_MM) < TOL]
    assert len(ticks) == 6
    centres = sorted(r[0] + r[2] / 2 for r in ticks)
    assert np.allclose(np.diff(centres), 10.0, atol=TOL, rtol=0)
    assert centres[-1] - centres[0] == pytest.approx(50.0, abs=TOL)
    assert "50 mm: check with a ruler" in read["text"]


def test_pdf_board_parameters_text(board_pdf: tuple[P.Drawing, Path]) -> None:
    (read,) = _pdf_pages(board_pdf[1])
    for s in ("11 x 8 squares", "square 15.6 mm", "marker 11.7 mm", "DICT_6X6_250", "legacy pattern no"):
        assert s in read["text"]


def test_pdf_multi_page(tmp_path: Path) -> None:
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_100)
    pages = P.marker_sheet(d, "DICT_4X4_100", list(range(100)), 9.0, 11.0)
    assert len(pages) >= 2
    path = tmp_path / "sheet.pdf"
    write_pdf(path, pages)
    read = _pdf_pages(path)
    assert len(read) == len(pages)
    for page, got in zip(pages, read, strict=True):
        assert len(got["rects"]) == len(page.rects)
        ticks = [r for r in got["rects"] if abs(r[3] - P.SCALE_TICK_HEIGHT_MM) < TOL]
        assert len(ticks) == 6  # scale bar on every page
    # every id appears exactly once over the pages
    labels = re.findall(r"id (\d+), ", " ".join(p["text"] for p in read))
    assert sorted(int(v) for v in labels) == list(range(100))


def test_pdf_text_escaping(tmp_path: Path) -> None:
    d = P.Drawing(100, 50, texts=[P.Text(10, 10, r"a (b) \c", 3.0)])
    path = tmp_path / "t.pdf"
    write_pdf(path, [d])
    assert _pdf_pages(path)[0]["text"] == r"a (b) \c"


def test_letter_page_and_too_big() -> None:
    page = P.board_page(BOARD, page="Letter")
    assert (page.width_mm, page.height_mm) == (215.9, 279.4)
    with pytest.raises(ConfigError, match="margins"):
        P.board_page(_spec(14, 20))  # 218.4 x 312 mm: A3 is the smallest that fits
    turned = P.board_page(_spec(14, 8))  # 218.4 mm wide: A4 turned
    assert (turned.width_mm, turned.height_mm) == (297.0, 210.0)
    assert P.board_page(BOARD, page="A3").width_mm == 297.0
    with pytest.raises(ConfigError, match="unknown page size"):
        P.board_page(BOARD, page="B7")


# ------------------------------------------------------------------------------------------------- board layout


@pytest.mark.parametrize(
    ("nx", "ny", "legacy"),
    [(NX, NY, False), (NX, NY, True), (5, 7, False), (5, 7, True), (6, 4, True)],
)
def test_layout_matches_opencv_pixel_for_pixel(nx: int, ny: int, legacy: bool) -> None:
    # 0.4875 mm per pixel: a 15.6 mm square is 32 px and an 11.7 mm 6x6 marker is 8 cells of 3 px
    px_mm = 0.4875
    board = _spec(nx, ny, legacy).charuco_board()
    assert board_y_down(board)  # OpenCV 4.6+: object-point y grows downwards in generateImage
    ref = board.generateImage((nx * 32, ny * 32), marginSize=0, borderBits=1)
    rects = P.charuco_rects(_spec(nx, ny, legacy))
    img = P.Drawing(nx * SQ, ny * SQ, rects).render(P.MM_PER_INCH / px_mm)
    assert img.shape == ref.shape
    assert int(np.count_nonzero(img != ref)) == 0
    # with the y axis flipped the layout would be wrong (rows differ), so the orientation matters
    flipped = [P.Rect(r.x_mm, ny * SQ - r.y_mm - r.h_mm, r.w_mm, r.h_mm) for r in rects]
    assert np.count_nonzero(P.Drawing(nx * SQ, ny * SQ, flipped).render(P.MM_PER_INCH / px_mm) != ref) > 0


def test_legacy_changes_even_row_boards_only() -> None:
    assert P.charuco_rects(_spec(NX, NY, False)) != P.charuco_rects(_spec(NX, NY, True))
    assert P.charuco_rects(_spec(5, 7, False)) == P.charuco_rects(_spec(5, 7, True))


def test_marker_rects_merge_runs(dict4: cv2.aruco.Dictionary) -> None:
    rects = P.marker_rects(dict4, 30, 9.0, 2.0, 3.0)
    cell = 9.0 / 6
    assert rects[0] == P.Rect(2.0, 3.0, 9.0, cell)  # top border row is one rectangle
    rows: dict[float, list[P.Rect]] = {}
    for r in rects:
        rows.setdefault(round(r.y_mm, 9), []).append(r)
    for row in rows.values():
        row.sort(key=lambda r: r.x_mm)
        for a, b in itertools.pairwise(row):
            assert b.x_mm - (a.x_mm + a.w_mm) > cell / 2  # runs never touch: they were merged
    ref = cv2.aruco.generateImageMarker(dict4, 30, 6 * 10)
    img = P.Drawing(9.0, 9.0, P.marker_rects(dict4, 30, 9.0, 0.0, 0.0)).render(P.MM_PER_INCH * 10 / cell)
    assert np.array_equal(img, ref)


def test_raster_round_trip_detects_all_corners() -> None:
    page = P.board_page(BOARD)
    x0, y0 = P.board_origin_mm(page, NX, NY, SQ)
    dpi, margin = 300.0, 5.0
    s = dpi / P.MM_PER_INCH
    img = page.render(dpi, (x0 - margin, y0 - margin, NX * SQ + 2 * margin, NY * SQ + 2 * margin))
    board = BOARD.charuco_board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(img)
    assert ids is not None
    ids = ids.ravel()
    n = (NX - 1) * (NY - 1)
    assert sorted(ids.tolist()) == list(range(n))
    mm = P.charuco_corners_mm(BOARD) + margin
    # pixel i covers [i, i+1) / s mm, so OpenCV's pixel coordinate of a point at x mm is x * s - 0.5
    predicted = mm * s - 0.5
    found = corners.reshape(-1, 2)
    err = np.abs(found - predicted[ids])
    assert err.max() < 0.5  # each edge lands on the nearest pixel boundary: at most 0.5 px per axis
    # against the edges as actually rasterised (rounded to pixel boundaries) the detector is essentially exact
    rasterised = np.ceil(mm * s - 0.5) - 0.5
    assert np.abs(found - rasterised[ids]).max() < 0.05


# -------------------------------------------------------------------------------------------------- markers


def test_marker_png_detects(dict4: cv2.aruco.Dictionary) -> None:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(dict4, params)
    for marker_id in (30, 42):
        img = P.marker_png(dict4, marker_id, 9.0, 11.0, 600.0)
        assert img.shape == (260, 260)  # 11 mm at 600 dpi
        assert img[0, 0] == 255 and img[-1, -1] == 255  # white margin
        corners, ids, _ = detector.detectMarkers(img)
        assert ids is not None and ids.ravel().tolist() == [marker_id]
        side = np.linalg.norm(np.diff(corners[0].reshape(-1, 2), axis=0), axis=1)
        assert np.allclose(side, 9.0 * 600 / 25.4, atol=1.0)  # 212.6 px


def test_marker_sheet_pdf_sizes(tmp_path: Path, dict4: cv2.aruco.Dictionary) -> None:
    pages = P.marker_sheet(dict4, "DICT_4X4_50", [30, 42], 9.0, 11.0)
    assert len(pages) == 1
    path = tmp_path / "markers.pdf"
    write_pdf(path, pages)
    (read,) = _pdf_pages(path)
    rects = [r for r in read["rects"] if abs(r[3] - P.SCALE_TICK_HEIGHT_MM) > TOL]
    rects = [r for r in rects if abs(r[3] - P.SCALE_BAR_THICKNESS_MM) > TOL]
    lines = read["lines"]
    assert len(lines) == 8
    assert all(abs(ln[4] - 0.1) < TOL for ln in lines)
    assert "id 30, 9 mm on 11 mm, DICT_4X4_50" in read["text"]
    assert "id 42, 9 mm on 11 mm, DICT_4X4_50" in read["text"]
    # split markers by x (they sit side by side in one row)
    xs = sorted({round(r[0] + r[2] / 2) for r in rects})
    groups: list[list[tuple[float, float, float, float]]] = [[], []]
    split = (min(xs) + max(xs)) / 2
    for r in rects:
        groups[0 if r[0] < split else 1].append(r)
    outlines = [[ln for ln in lines if (ln[0] < split) == (i == 0)] for i in range(2)]
    for group, outline in zip(groups, outlines, strict=True):
        gx0, gy0 = min(r[0] for r in group), min(r[1] for r in group)
        gx1, gy1 = max(r[0] + r[2] for r in group), max(r[1] + r[3] for r in group)
        assert gx1 - gx0 == pytest.approx(9.0, abs=TOL) and gy1 - gy0 == pytest.approx(9.0, abs=TOL)
        top = [r for r in group if abs(r[1] - gy0) < TOL]
        assert len(top) == 1 and top[0][2] == pytest.approx(9.0, abs=TOL)  # black border, full side
        ox = [v for ln in outline for v in (ln[0], ln[2])]
        oy = [v for ln in outline for v in (ln[1], ln[3])]
        assert max(ox) - min(ox) == pytest.approx(11.0, abs=TOL)
        assert max(oy) - min(oy) == pytest.approx(11.0, abs=TOL)
        # marker centred on its platform
        assert gx0 - min(ox) == pytest.approx(1.0, abs=TOL) and gy0 - min(oy) == pytest.approx(1.0, abs=TOL)


def test_marker_sheet_validates(dict4: cv2.aruco.Dictionary) -> None:
    with pytest.raises(ConfigError, match="id 50"):
        P.marker_sheet(dict4, "DICT_4X4_50", [50], 9.0, 11.0)
    with pytest.raises(ConfigError, match="platform"):
        P.marker_sheet(dict4, "DICT_4X4_50", [1], 12.0, 11.0)


# ---------------------------------------------------------------------------------------------- SVG and PNG


def test_svg_parses(tmp_path: Path) -> None:
    page = P.board_page(BOARD)
    path = tmp_path / "board.svg"
    path.write_text(svg_string(page), encoding="utf-8")
    root = ET.parse(path).getroot()
    assert root.tag.endswith("svg")
    assert root.attrib["width"].endswith("mm") and root.attrib["height"].endswith("mm")
    assert root.attrib["width"] == "210mm" and root.attrib["viewBox"] == "0 0 210 297"
    rects = root.findall(".//{http://www.w3.org/2000/svg}rect")
    assert len(rects) == len(page.rects) + 1  # plus the white background
    texts = [t.text for t in root.findall(".//{http://www.w3.org/2000/svg}text")]
    assert "50 mm: check with a ruler" in texts


def test_png_file_round_trip(tmp_path: Path, dict4: cv2.aruco.Dictionary) -> None:
    page = P.marker_sheet(dict4, "DICT_4X4_50", [30, 42], 9.0, 11.0)[0]
    path = tmp_path / "sheet.png"
    write_png(path, page.render(150), 150)
    back = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert back.shape == (round(297 * 150 / 25.4), round(210 * 150 / 25.4))
    assert np.array_equal(back, page.render(150))
    with Image.open(path) as im:
        assert im.info["dpi"] == pytest.approx((150, 150), abs=0.02)  # PNG stores whole pixels per metre


def test_render_pixel_centre_rule() -> None:
    # at 25.4 dpi one pixel is 1 mm: a rectangle from 0.4 to 2.6 mm holds the centres 0.5, 1.5, 2.5
    img = P.Drawing(4, 1, [P.Rect(0.4, 0.0, 2.2, 1.0)]).render(25.4)
    assert img[0].tolist() == [0, 0, 0, 255]
    img = P.Drawing(4, 1, [P.Rect(0.6, 0.0, 1.8, 1.0)]).render(25.4)  # 0.6 .. 2.4 mm: only 1.5
    assert img[0].tolist() == [255, 0, 255, 255]
    img = P.Drawing(4, 1, [P.Rect(0.5, 0.0, 1.0, 1.0)]).render(25.4)  # half-open: 0.5 in, 1.5 out
    assert img[0].tolist() == [0, 255, 255, 255]
