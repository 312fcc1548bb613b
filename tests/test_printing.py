"""Tests for printing.py: PDF/SVG/PNG output, ChArUco board and marker layouts."""

from __future__ import annotations

import itertools
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest

import jointvision.printing as P

SQ = P.DEFAULT_SQUARE_MM
MK = P.DEFAULT_MARKER_MM
NX, NY = P.DEFAULT_SQUARES_X, P.DEFAULT_SQUARES_Y
TOL = 1e-6


@pytest.fixture(scope="module")
def dict6() -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)


@pytest.fixture(scope="module")
def dict4() -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)


@pytest.fixture(scope="module")
def board_pdf(tmp_path_factory: pytest.TempPathFactory, dict6: cv2.aruco.Dictionary) -> tuple[P.Drawing, Path]:
    page = P.board_page(NX, NY, SQ, MK, dict6, "DICT_6X6_250")
    path = tmp_path_factory.mktemp("pdf") / "board.pdf"
    page.to_pdf(path)
    return page, path


def _is_square(r: tuple[float, float, float, float], side: float) -> bool:
    return abs(r[2] - side) < 1e-3 and abs(r[3] - side) < 1e-3


# ---------------------------------------------------------------------------------------------------------- PDF


def test_default_marker_size() -> None:
    assert MK == pytest.approx(11.7)


def test_pdf_board_squares(board_pdf: tuple[P.Drawing, Path]) -> None:
    page, path = board_pdf
    rects = P.read_pdf_rectangles(path)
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
    rects = P.read_pdf_rectangles(path)
    ticks = [r for r in rects if abs(r[2] - P.SCALE_TICK_WIDTH_MM) < 1e-6 and abs(r[3] - P.SCALE_TICK_HEIGHT_MM) < 1e-6]
    assert len(ticks) == 6
    centres = sorted(r[0] + r[2] / 2 for r in ticks)
    assert np.allclose(np.diff(centres), 10.0, atol=TOL, rtol=0)
    assert centres[-1] - centres[0] == pytest.approx(50.0, abs=TOL)
    assert b"(50 mm: check with a ruler) Tj" in path.read_bytes()


def test_pdf_board_parameters_text(board_pdf: tuple[P.Drawing, Path]) -> None:
    data = board_pdf[1].read_bytes()
    for s in (b"11 x 8 squares", b"square 15.6 mm", b"marker 11.7 mm", b"DICT_6X6_250", b"legacy pattern no"):
        assert s in data


def _check_pdf_structure(path: Path) -> int:
    data = path.read_bytes()
    assert data.startswith(b"%PDF-")
    assert data.rstrip().endswith(b"%%EOF")
    startxref = int(re.search(rb"startxref\s+(\d+)\s+%%EOF\s*$", data).group(1))
    assert data[startxref : startxref + 4] == b"xref"
    m = re.match(rb"xref\n0 (\d+)\n", data[startxref:])
    count = int(m.group(1))
    table = data[startxref + m.end() : startxref + m.end() + 20 * count]
    entries = [table[i : i + 20] for i in range(0, len(table), 20)]
    assert entries[0] == b"0000000000 65535 f \n"
    for num, entry in enumerate(entries[1:], start=1):
        assert re.fullmatch(rb"\d{10} 00000 n \n", entry)
        offset = int(entry[:10])
        assert data[offset:].startswith(b"%d 0 obj" % num)
    assert re.search(rb"/Size %d\b" % count, data)
    # stream lengths are right
    for m in re.finditer(rb"/Length (\d+) >>\nstream\n", data):
        end = m.end() + int(m.group(1))
        assert data[end : end + 9] == b"endstream"
    return count


def test_pdf_well_formed(board_pdf: tuple[P.Drawing, Path]) -> None:
    assert _check_pdf_structure(board_pdf[1]) == 6


def test_pdf_multi_page(tmp_path: Path) -> None:
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_100)
    pages = P.marker_sheet(d, "DICT_4X4_100", list(range(100)), 9.0, 11.0)
    assert len(pages) >= 2
    path = tmp_path / "sheet.pdf"
    P.write_pdf(path, pages)
    _check_pdf_structure(path)
    assert P.pdf_page_count(path) == len(pages)
    for i, page in enumerate(pages):
        rects = P.read_pdf_rectangles(path, page=i)
        assert len(rects) == len(page.rects)
        ticks = [r for r in rects if abs(r[3] - P.SCALE_TICK_HEIGHT_MM) < 1e-6]
        assert len(ticks) == 6  # scale bar on every page
    # every id appears exactly once over the pages
    labels = re.findall(rb"\(id (\d+), ", path.read_bytes())
    assert sorted(int(v) for v in labels) == list(range(100))


def test_pdf_text_escaping(tmp_path: Path) -> None:
    d = P.Drawing(100, 50, texts=[P.Text(10, 10, r"a (b) \c", 3.0)])
    path = tmp_path / "t.pdf"
    d.to_pdf(path)
    assert rb"(a \(b\) \\c) Tj" in path.read_bytes()
    _check_pdf_structure(path)


def test_letter_page_and_too_big(dict6: cv2.aruco.Dictionary) -> None:
    page = P.board_page(dictionary=dict6, page="Letter")
    assert (page.width_mm, page.height_mm) == (215.9, 279.4)
    with pytest.raises(ValueError, match="does not fit|margins"):
        P.board_page(14, 8, SQ, MK, dict6, "DICT_6X6_250")  # 218.4 mm wide
    with pytest.raises(ValueError, match="unknown page size"):
        P.board_page(dictionary=dict6, page="A3")


# ------------------------------------------------------------------------------------------------- board layout


@pytest.mark.parametrize(
    ("nx", "ny", "legacy"),
    [(NX, NY, False), (NX, NY, True), (5, 7, False), (5, 7, True), (6, 4, True)],
)
def test_layout_matches_opencv_pixel_for_pixel(dict6: cv2.aruco.Dictionary, nx: int, ny: int, legacy: bool) -> None:
    # 0.4875 mm per pixel: a 15.6 mm square is 32 px and an 11.7 mm 6x6 marker is 8 cells of 3 px
    px_mm = 0.4875
    board = P.make_charuco_board(nx, ny, SQ, MK, dict6, legacy)
    assert P.board_y_down(board)  # OpenCV 4.6+: object-point y grows downwards in generateImage
    ref = board.generateImage((nx * 32, ny * 32), marginSize=0, borderBits=1)
    rects = P.charuco_rects(nx, ny, SQ, MK, dict6, legacy)
    img = P.Drawing(nx * SQ, ny * SQ, rects).render(P.MM_PER_INCH / px_mm)
    assert img.shape == ref.shape
    assert int(np.count_nonzero(img != ref)) == 0
    # with the y axis flipped the layout would be wrong (rows differ), so the orientation matters
    flipped = [P.Rect(r.x_mm, ny * SQ - r.y_mm - r.h_mm, r.w_mm, r.h_mm) for r in rects]
    assert np.count_nonzero(P.Drawing(nx * SQ, ny * SQ, flipped).render(P.MM_PER_INCH / px_mm) != ref) > 0


def test_legacy_changes_even_row_boards_only(dict6: cv2.aruco.Dictionary) -> None:
    assert P.charuco_rects(NX, NY, SQ, MK, dict6, False) != P.charuco_rects(NX, NY, SQ, MK, dict6, True)
    assert P.charuco_rects(5, 7, SQ, MK, dict6, False) == P.charuco_rects(5, 7, SQ, MK, dict6, True)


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


def test_raster_round_trip_detects_all_corners(dict6: cv2.aruco.Dictionary) -> None:
    page = P.board_page(NX, NY, SQ, MK, dict6, "DICT_6X6_250")
    x0, y0 = P.board_origin_mm(page, NX, NY, SQ)
    dpi, margin = 300.0, 5.0
    s = dpi / P.MM_PER_INCH
    img = page.render(dpi, (x0 - margin, y0 - margin, NX * SQ + 2 * margin, NY * SQ + 2 * margin))
    board = P.make_charuco_board(NX, NY, SQ, MK, dict6)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(img)
    assert ids is not None
    ids = ids.ravel()
    n = (NX - 1) * (NY - 1)
    assert sorted(ids.tolist()) == list(range(n))
    mm = P.charuco_corners_mm(NX, NY, SQ, MK, dict6) + margin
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
    P.write_pdf(path, pages)
    rects = [r for r in P.read_pdf_rectangles(path) if abs(r[3] - P.SCALE_TICK_HEIGHT_MM) > 1e-6]
    rects = [r for r in rects if abs(r[3] - P.SCALE_BAR_THICKNESS_MM) > 1e-6]
    lines = P.read_pdf_lines(path)
    assert len(lines) == 8
    assert all(abs(ln[4] - 0.1) < TOL for ln in lines)
    data = path.read_bytes()
    assert b"(id 30, 9 mm on 11 mm, DICT_4X4_50) Tj" in data
    assert b"(id 42, 9 mm on 11 mm, DICT_4X4_50) Tj" in data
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
    with pytest.raises(ValueError, match="id 50"):
        P.marker_sheet(dict4, "DICT_4X4_50", [50], 9.0, 11.0)
    with pytest.raises(ValueError, match="platform"):
        P.marker_sheet(dict4, "DICT_4X4_50", [1], 12.0, 11.0)


# ---------------------------------------------------------------------------------------------- SVG and PNG


def test_svg_parses(tmp_path: Path, dict6: cv2.aruco.Dictionary) -> None:
    page = P.board_page(dictionary=dict6)
    path = tmp_path / "board.svg"
    page.to_svg(path)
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
    page.to_png(path, 150)
    back = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert back.shape == (round(297 * 150 / 25.4), round(210 * 150 / 25.4))
    assert np.array_equal(back, page.render(150))
    data = path.read_bytes()
    i = data.index(b"pHYs")
    ppm = int.from_bytes(data[i + 4 : i + 8], "big")
    assert ppm == round(150 / 0.0254)


def test_render_pixel_centre_rule() -> None:
    # at 25.4 dpi one pixel is 1 mm: a rectangle from 0.4 to 2.6 mm holds the centres 0.5, 1.5, 2.5
    img = P.Drawing(4, 1, [P.Rect(0.4, 0.0, 2.2, 1.0)]).render(25.4)
    assert img[0].tolist() == [0, 0, 0, 255]
    img = P.Drawing(4, 1, [P.Rect(0.6, 0.0, 1.8, 1.0)]).render(25.4)  # 0.6 .. 2.4 mm: only 1.5
    assert img[0].tolist() == [255, 0, 255, 255]
    img = P.Drawing(4, 1, [P.Rect(0.5, 0.0, 1.0, 1.0)]).render(25.4)  # half-open: 0.5 in, 1.5 out
    assert img[0].tolist() == [0, 255, 255, 255]
