"""Printable ArUco markers and ChArUco calibration boards: the drawing model (rectangles, lines and text in
millimetres from the top-left corner of the page, x to the right, y downwards) and the page layouts. The
board and marker layouts use OpenCV's own bit patterns so that a printed board is the same object that
``cv2.aruco.CharucoBoard`` describes. ``printing.pdf``, ``printing.svg`` and ``printing.raster`` write them."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera.board import BoardSpec, board_y_down
from ..errors import ConfigError

PT_PER_MM = 72.0 / 25.4
MM_PER_INCH = 25.4

PAGE_SIZES_MM: dict[str, tuple[float, float]] = {
    "A5": (148.0, 210.0),
    "A4": (210.0, 297.0),
    "LETTER": (215.9, 279.4),
    "LEGAL": (215.9, 355.6),
    "A3": (297.0, 420.0),
    "TABLOID": (279.4, 431.8),
    "A2": (420.0, 594.0),
    "A1": (594.0, 841.0),
    "A0": (841.0, 1189.0),
}
#: the page names as the command line spells them
PAGE_NAMES = ("A5", "A4", "Letter", "Legal", "A3", "Tabloid", "A2", "A1", "A0")

PAGE_MARGIN_MM = 10.0

SCALE_BAR_MM = 50.0
SCALE_TICK_PITCH_MM = 10.0
SCALE_TICK_WIDTH_MM = 0.25
SCALE_TICK_HEIGHT_MM = 3.0
SCALE_BAR_THICKNESS_MM = 0.25
SCALE_LABEL = "50 mm: check with a ruler"

CUT_LINE_WIDTH_MM = 0.1
CUT_LINE_GREY = 0.6

# Advance widths of Helvetica (standard PDF font, WinAnsi codes 32..126) in 1/1000 em.
_HELVETICA_WIDTHS = (
    278, 278, 355, 556, 556, 889, 667, 222, 333, 333, 389, 584, 278, 333, 278, 278, 556, 556, 556, 556,
    556, 556, 556, 556, 556, 556, 278, 278, 584, 584, 584, 556, 1015, 667, 667, 722, 722, 667, 611, 778,
    722, 278, 500, 667, 556, 833, 722, 778, 667, 778, 722, 667, 611, 722, 667, 944, 667, 667, 611, 278,
    278, 278, 469, 556, 222, 556, 556, 500, 556, 556, 278, 556, 556, 222, 222, 500, 222, 833, 556, 556,
    556, 556, 333, 500, 278, 556, 500, 722, 500, 500, 500, 334, 260, 334, 584,
)  # fmt: skip




@dataclass(frozen=True)
class Rect:
    """A filled axis-aligned rectangle; ``grey`` is 0 for black, 1 for white."""

    x_mm: float
    y_mm: float
    w_mm: float
    h_mm: float
    grey: float = 0.0


@dataclass(frozen=True)
class Line:
    """A stroked straight line with butt caps."""

    x1_mm: float
    y1_mm: float
    x2_mm: float
    y2_mm: float
    width_mm: float
    grey: float = 0.0


@dataclass(frozen=True)
class Text:
    """One line of Helvetica text; (x_mm, y_mm) is the baseline point given by ``anchor``
    ("start", "middle" or "end")."""

    x_mm: float
    y_mm: float
    text: str
    size_mm: float = 3.0
    anchor: str = "start"
    grey: float = 0.0


@dataclass
class Drawing:
    """One page: its size and the shapes on it, all in millimetres from the top-left corner."""

    width_mm: float
    height_mm: float
    rects: list[Rect] = field(default_factory=list)
    lines: list[Line] = field(default_factory=list)
    texts: list[Text] = field(default_factory=list)

    def render(self, dpi: float, region_mm: tuple[float, float, float, float] | None = None) -> np.ndarray:
        """The drawing as a uint8 grey image; ``region_mm`` = (x, y, w, h) crops it (default: whole page)."""
        return render_drawing(self, dpi, region_mm)


def fmt(v: float) -> str:
    """A length as the shortest decimal text (6 decimals at most)."""
    s = f"{v:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def page_size_mm(page: str | tuple[float, float]) -> tuple[float, float]:
    """(width, height) of a named page (``PAGE_NAMES``, case-insensitive), of 'WIDTHxHEIGHT' in mm (e.g.
    '300x400') or of an explicit (width_mm, height_mm)."""
    if isinstance(page, str):
        key = page.strip().upper()
        if key in PAGE_SIZES_MM:
            return PAGE_SIZES_MM[key]
        parts = key.replace("MM", "").split("X")
        try:
            w, h = (float(v) for v in parts)
        except ValueError:
            raise ConfigError(f"unknown page size {page!r}: use {', '.join(PAGE_NAMES)} or WIDTHxHEIGHT in mm "
                              "(e.g. 300x400)") from None
    else:
        w, h = (float(v) for v in page)
    if not (math.isfinite(w) and math.isfinite(h) and 10.0 <= w <= 5000.0 and 10.0 <= h <= 5000.0):
        raise ConfigError(f"page size must be 10-5000 mm each way, got {w:g} x {h:g} mm")
    return w, h


def text_width_mm(text: str, size_mm: float) -> float:
    """Advance width of ``text`` set in Helvetica at ``size_mm`` (characters outside ASCII count as 'M')."""
    total = 0
    for ch in text:
        code = ord(ch)
        total += _HELVETICA_WIDTHS[code - 32] if 32 <= code <= 126 else 833
    return total / 1000.0 * size_mm


def text_start_mm(t: Text) -> float:
    if t.anchor == "start":
        return t.x_mm
    width = text_width_mm(t.text, t.size_mm)
    if t.anchor == "middle":
        return t.x_mm - width / 2.0
    if t.anchor == "end":
        return t.x_mm - width
    raise ConfigError(f"text anchor must be 'start', 'middle' or 'end', got {t.anchor!r}")


def _marker_cells(dictionary: cv2.aruco.Dictionary, marker_id: int) -> np.ndarray:
    n_ids = int(dictionary.bytesList.shape[0])
    if not 0 <= marker_id < n_ids:
        raise ConfigError(f"marker id {marker_id} is not in the dictionary (it has ids 0..{n_ids - 1})")
    cells = int(dictionary.markerSize) + 2
    return cv2.aruco.generateImageMarker(dictionary, int(marker_id), cells, borderBits=1)


def marker_rects(
    dictionary: cv2.aruco.Dictionary, marker_id: int, marker_mm: float, x_mm: float, y_mm: float
) -> list[Rect]:
    """Black areas of one marker (one-cell black border included), side ``marker_mm``, top-left at (x_mm, y_mm).
    Horizontal runs of black cells are merged into one rectangle."""
    if marker_mm <= 0:
        raise ConfigError(f"marker size must be positive, got {marker_mm} mm")
    cells = _marker_cells(dictionary, marker_id)
    n = cells.shape[0]
    cell = marker_mm / n
    rects: list[Rect] = []
    for r in range(n):
        c = 0
        while c < n:
            if cells[r, c] != 0:
                c += 1
                continue
            start = c
            while c < n and cells[r, c] == 0:
                c += 1
            rects.append(Rect(x_mm + start * cell, y_mm + r * cell, (c - start) * cell, cell))
    return rects


def charuco_rects(spec: BoardSpec) -> list[Rect]:
    """Black areas of a ChArUco board, the board's top-left corner at (0, 0), as OpenCV's ``generateImage`` draws
    it: squares holding a marker are white, the others black; markers with a one-cell border."""
    b = spec.charuco_board()
    square_mm, height = spec.square_mm, spec.squares_y * spec.square_mm
    y_down = board_y_down(b)
    holds = np.zeros((spec.squares_y, spec.squares_x), bool)
    markers: list[tuple[int, float, float]] = []
    for corners, marker_id in zip(b.getObjPoints(), np.asarray(b.getIds()).ravel(), strict=True):
        pts = np.asarray(corners, float).reshape(-1, 3)[:, :2]
        if not y_down:
            pts[:, 1] = height - pts[:, 1]
        x_left, y_top = pts[:, 0].min(), pts[:, 1].min()
        cx, cy = pts.mean(axis=0)
        holds[int(cy // square_mm), int(cx // square_mm)] = True
        markers.append((int(marker_id), float(x_left), float(y_top)))
    rects = [
        Rect(col * square_mm, row * square_mm, square_mm, square_mm)
        for row in range(spec.squares_y)
        for col in range(spec.squares_x)
        if not holds[row, col]
    ]
    for marker_id, x, y in markers:
        rects.extend(marker_rects(b.getDictionary(), marker_id, spec.marker_mm, x, y))
    return rects


def charuco_corners_mm(spec: BoardSpec) -> np.ndarray:
    """(N, 2) inner chessboard corners in mm from the board's top-left corner, row i = ChArUco corner id i."""
    b = spec.charuco_board()
    pts = np.asarray(b.getChessboardCorners(), float).reshape(-1, 3)[:, :2].copy()
    if not board_y_down(b):
        pts[:, 1] = spec.squares_y * spec.square_mm - pts[:, 1]
    return pts


def scale_bar(x_mm: float, y_mm: float) -> tuple[list[Rect], list[Text]]:
    """A 50 mm scale bar whose left tick is centred on x_mm and whose top is at y_mm: six ticks 10 mm apart
    (thin rectangles), a baseline, and its label below."""
    n_ticks = round(float(SCALE_BAR_MM / SCALE_TICK_PITCH_MM)) + 1
    half = SCALE_TICK_WIDTH_MM / 2.0
    rects = [
        Rect(x_mm + i * SCALE_TICK_PITCH_MM - half, y_mm, SCALE_TICK_WIDTH_MM, SCALE_TICK_HEIGHT_MM)
        for i in range(n_ticks)
    ]
    rects.append(
        Rect(
            x_mm - half,
            y_mm + SCALE_TICK_HEIGHT_MM - SCALE_BAR_THICKNESS_MM,
            SCALE_BAR_MM + SCALE_TICK_WIDTH_MM,
            SCALE_BAR_THICKNESS_MM,
        )
    )
    texts = [Text(x_mm, y_mm + SCALE_TICK_HEIGHT_MM + 4.0, SCALE_LABEL, 3.0)]
    return rects, texts


SCALE_BAR_BLOCK_MM = SCALE_TICK_HEIGHT_MM + 5.0  # ticks plus label


_BOARD_INFO_LINES = 3
_BOARD_GAP_MM, _BOARD_LINE_MM = 6.0, 4.5


def board_block_mm(spec: BoardSpec) -> tuple[float, float]:
    """The width and height a board page's content takes: the board, then the scale bar and the parameters."""
    below_mm = _BOARD_GAP_MM + SCALE_BAR_BLOCK_MM + 2.0 + _BOARD_LINE_MM * _BOARD_INFO_LINES
    return spec.squares_x * spec.square_mm, spec.squares_y * spec.square_mm + below_mm


def page_fits(spec: BoardSpec, page_w: float, page_h: float) -> bool:
    """Whether the board page's content fits ``page_w`` x ``page_h`` mm inside the margins."""
    w, h = board_block_mm(spec)
    return w <= page_w - 2 * PAGE_MARGIN_MM and h <= page_h - 2 * PAGE_MARGIN_MM


def smallest_page(spec: BoardSpec) -> str | None:
    """The smallest named page the board fits, upright or turned (None when it needs more than A0)."""
    for name in PAGE_NAMES:
        w, h = PAGE_SIZES_MM[name.upper()]
        if page_fits(spec, w, h) or page_fits(spec, h, w):
            return name
    return None


def board_page(spec: BoardSpec | None = None, page: str | tuple[float, float] = "A4") -> Drawing:
    """A page with the ChArUco board centred horizontally and, together with the scale bar and the board's
    parameters printed below it, centred vertically; the page is turned (landscape) when the board fits only
    so. ConfigError naming the smallest page that fits when it does not fit inside 10 mm margins."""
    spec = spec or BoardSpec()
    squares_x, squares_y, square_mm, marker_mm = spec.squares_x, spec.squares_y, spec.square_mm, spec.marker_mm
    legacy, dictionary_name = spec.legacy, spec.dictionary
    page_w, page_h = page_size_mm(page)
    board_w, board_h = squares_x * square_mm, squares_y * square_mm
    text_mm, line_mm = 3.0, _BOARD_LINE_MM
    info = [
        f"ChArUco board: {squares_x} x {squares_y} squares, legacy pattern {'yes' if legacy else 'no'}",
        f"square {fmt(square_mm)} mm, marker {fmt(marker_mm)} mm, dictionary {dictionary_name}",
        "Print at 100 % (actual size, no fit-to-page), then measure the scale bar.",
    ]
    gap_mm = _BOARD_GAP_MM
    below_mm = board_block_mm(spec)[1] - board_h
    if not page_fits(spec, page_w, page_h) and page_fits(spec, page_h, page_w):
        page_w, page_h = page_h, page_w  # landscape
    avail_w, avail_h = page_w - 2 * PAGE_MARGIN_MM, page_h - 2 * PAGE_MARGIN_MM
    page_name = page if isinstance(page, str) else "page"
    if not page_fits(spec, page_w, page_h):
        fits = smallest_page(spec)
        advice = (f"use --page {fits} (the smallest that fits), a larger --page WIDTHxHEIGHT" if fits else
                  "use a --page WIDTHxHEIGHT large enough, fewer or smaller squares")
        raise ConfigError(
            f"a {squares_x} x {squares_y} board of {fmt(square_mm)} mm squares is {fmt(board_w)} x {fmt(board_h)} mm"
            f" and needs {fmt(below_mm)} mm below it for the scale bar and labels; {page_name} "
            f"({fmt(page_w)} x {fmt(page_h)} mm) with {fmt(PAGE_MARGIN_MM)} mm margins leaves "
            f"{fmt(avail_w)} x {fmt(avail_h)} mm: {advice}, or --page none for the board file alone (a board "
            "printed elsewhere)"
        )
    x0 = (page_w - board_w) / 2.0
    y0 = (page_h - board_h - below_mm) / 2.0
    rects = [
        Rect(r.x_mm + x0, r.y_mm + y0, r.w_mm, r.h_mm, r.grey)
        for r in charuco_rects(spec)
    ]
    y = y0 + board_h + gap_mm
    bar_rects, bar_texts = scale_bar(x0, y)
    rects.extend(bar_rects)
    texts = list(bar_texts)
    y += SCALE_BAR_BLOCK_MM + 2.0
    for line in info:
        y += line_mm
        texts.append(Text(x0, y, line, text_mm))
    return Drawing(page_w, page_h, rects, [], texts)


def board_origin_mm(drawing: Drawing, squares_x: int, squares_y: int, square_mm: float) -> tuple[float, float]:
    """Top-left corner of the board on a page made by :func:`board_page` (the board is horizontally centred)."""
    board_rects = [r for r in drawing.rects if abs(r.w_mm - square_mm) < 1e-9 and abs(r.h_mm - square_mm) < 1e-9]
    return min(r.x_mm for r in board_rects), min(r.y_mm for r in board_rects)


def _check_platform(marker_mm: float, platform_mm: float) -> None:
    if not (math.isfinite(marker_mm) and math.isfinite(platform_mm) and 0 < marker_mm <= platform_mm <= 1000.0):
        raise ConfigError(f"marker ({marker_mm} mm) must be positive and no larger than its platform "
                          f"({platform_mm} mm, at most 1000 mm)")


def marker_label(marker_id: int, marker_mm: float, platform_mm: float, dictionary_name: str) -> str:
    return f"id {marker_id}, {fmt(marker_mm)} mm on {fmt(platform_mm)} mm, {dictionary_name}"


def marker_sheet(
    dictionary: cv2.aruco.Dictionary,
    dictionary_name: str,
    ids: Sequence[int],
    marker_mm: float,
    platform_mm: float,
    page: str | tuple[float, float] = "A4",
) -> list[Drawing]:
    """Pages of markers in a grid: each marker centred on a white platform square of side ``platform_mm`` with a
    thin grey cut outline on the platform's edge and a label under it; a 50 mm scale bar at the foot of each page."""
    if not ids:
        raise ConfigError("no marker ids given")
    _check_platform(marker_mm, platform_mm)
    for marker_id in ids:
        _marker_cells(dictionary, marker_id)
    page_w, page_h = page_size_mm(page)
    label_mm = 2.2
    labels = [marker_label(i, marker_mm, platform_mm, dictionary_name) for i in ids]
    cell_w = max(platform_mm, max(text_width_mm(s, label_mm) for s in labels)) + 6.0
    cell_h = platform_mm + 2.0 + label_mm + 5.0
    avail_w = page_w - 2 * PAGE_MARGIN_MM
    avail_h = page_h - 2 * PAGE_MARGIN_MM - (SCALE_BAR_BLOCK_MM + 4.0)
    per_row = int(avail_w // cell_w)
    per_col = int(avail_h // cell_h)
    if per_row < 1 or per_col < 1:
        raise ConfigError(
            f"a {fmt(platform_mm)} mm platform with its label ({fmt(cell_w)} x {fmt(cell_h)} mm) does not fit "
            f"{fmt(page_w)} x {fmt(page_h)} mm with {fmt(PAGE_MARGIN_MM)} mm margins"
        )
    per_page = per_row * per_col
    inset = (platform_mm - marker_mm) / 2.0
    pages: list[Drawing] = []
    for start in range(0, len(ids), per_page):
        d = Drawing(page_w, page_h)
        for k, (marker_id, label) in enumerate(zip(ids[start : start + per_page], labels[start:], strict=False)):
            row, col = divmod(k, per_row)
            cx = PAGE_MARGIN_MM + (col + 0.5) * cell_w
            px = cx - platform_mm / 2.0
            py = PAGE_MARGIN_MM + row * cell_h + 3.0
            d.rects.extend(marker_rects(dictionary, marker_id, marker_mm, px + inset, py + inset))
            corners = [(px, py), (px + platform_mm, py), (px + platform_mm, py + platform_mm), (px, py + platform_mm)]
            for (xa, ya), (xb, yb) in zip(corners, corners[1:] + corners[:1], strict=True):
                d.lines.append(Line(xa, ya, xb, yb, CUT_LINE_WIDTH_MM, CUT_LINE_GREY))
            d.texts.append(Text(cx, py + platform_mm + 2.0 + label_mm, label, label_mm, anchor="middle"))
        bar_y = page_h - PAGE_MARGIN_MM - SCALE_BAR_BLOCK_MM
        bar_rects, bar_texts = scale_bar(PAGE_MARGIN_MM, bar_y)
        d.rects.extend(bar_rects)
        d.texts.extend(bar_texts)
        pages.append(d)
    return pages


def marker_png(
    dictionary: cv2.aruco.Dictionary, marker_id: int, marker_mm: float, platform_mm: float, dpi: float
) -> np.ndarray:
    """One marker centred on its white platform (the white margin included) as a uint8 image at ``dpi``."""
    _check_platform(marker_mm, platform_mm)
    inset = (platform_mm - marker_mm) / 2.0
    d = Drawing(platform_mm, platform_mm, marker_rects(dictionary, marker_id, marker_mm, inset, inset))
    return d.render(dpi)


def _pixel_span(a_mm: float, b_mm: float, px_per_mm: float, n: int) -> tuple[int, int]:
    """Pixels i (0 <= i < n) whose centre (i + 0.5) / px_per_mm lies in [a, b)."""
    lo = int(np.ceil(a_mm * px_per_mm - 0.5))
    hi = int(np.ceil(b_mm * px_per_mm - 0.5))
    return max(lo, 0), min(hi, n)


def render_drawing(d: Drawing, dpi: float, region_mm: tuple[float, float, float, float] | None = None) -> np.ndarray:
    """Rasterise a drawing at ``dpi``: a rectangle covers the pixels whose centres fall inside it. Lines are drawn
    the same way when axis-aligned (at least one pixel wide; anti-aliased otherwise); text is approximated with a
    Hershey font, so use the PDF or SVG for printing text."""
    if dpi <= 0:
        raise ConfigError(f"dpi must be positive, got {dpi}")
    s = dpi / MM_PER_INCH
    x0, y0, w, h = region_mm if region_mm is not None else (0.0, 0.0, d.width_mm, d.height_mm)
    cols, rows = round(float(w * s)), round(float(h * s))
    img = np.full((rows, cols), 255, np.uint8)

    def fill(x: float, y: float, rw: float, rh: float, grey: float) -> None:
        c0, c1 = _pixel_span(x - x0, x - x0 + rw, s, cols)
        r0, r1 = _pixel_span(y - y0, y - y0 + rh, s, rows)
        if c1 > c0 and r1 > r0:
            img[r0:r1, c0:c1] = round(float(255 * grey))

    for r in d.rects:
        fill(r.x_mm, r.y_mm, r.w_mm, r.h_mm, r.grey)
    for ln in d.lines:
        width = max(ln.width_mm, 1.0 / s)  # hairlines still cover one pixel
        half = width / 2.0
        if ln.y1_mm == ln.y2_mm:
            xa, xb = sorted((ln.x1_mm, ln.x2_mm))
            fill(xa, ln.y1_mm - half, xb - xa, width, ln.grey)
        elif ln.x1_mm == ln.x2_mm:
            ya, yb = sorted((ln.y1_mm, ln.y2_mm))
            fill(ln.x1_mm - half, ya, width, yb - ya, ln.grey)
        else:
            p1 = (round(float(((ln.x1_mm - x0) * s - 0.5) * 16)), round(float(((ln.y1_mm - y0) * s - 0.5) * 16)))
            p2 = (round(float(((ln.x2_mm - x0) * s - 0.5) * 16)), round(float(((ln.y2_mm - y0) * s - 0.5) * 16)))
            cv2.line(img, p1, p2, round(float(255 * ln.grey)), max(1, round(float(ln.width_mm * s))), cv2.LINE_AA, 4)
    for t in d.texts:
        cap_px = 0.72 * t.size_mm * s  # Helvetica cap height is about 0.72 em
        scale = cap_px / 22.0  # FONT_HERSHEY_SIMPLEX capitals are about 22 units high at scale 1
        thickness = max(1, round(float(cap_px / 10)))
        (tw, _), _ = cv2.getTextSize(t.text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
        xs = (t.x_mm - x0) * s
        xs -= {"start": 0.0, "middle": tw / 2.0, "end": float(tw)}.get(t.anchor, 0.0)
        org = (round(float(xs)), round(float((t.y_mm - y0) * s)))
        cv2.putText(
            img, t.text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, round(float(255 * t.grey)), thickness, cv2.LINE_AA
        )
    return img
