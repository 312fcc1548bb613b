"""Printable ArUco markers and ChArUco calibration boards: vector PDF and SVG, raster PNG.

All geometry is in millimetres, measured from the top-left corner of the page (x to the right, y downwards).
The PDF writer uses only the standard library; the board and marker layouts use OpenCV's own bit patterns
so that a printed board is the same object that ``cv2.aruco.CharucoBoard`` describes.
"""

from __future__ import annotations

import re
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape as _xml_escape

import cv2
import numpy as np

PT_PER_MM = 72.0 / 25.4
MM_PER_INCH = 25.4

PAGE_SIZES_MM: dict[str, tuple[float, float]] = {
    "A4": (210.0, 297.0),
    "LETTER": (215.9, 279.4),
}

PAGE_MARGIN_MM = 10.0

DEFAULT_DICTIONARY_NAME = "DICT_6X6_250"
DEFAULT_SQUARES_X = 11
DEFAULT_SQUARES_Y = 8
DEFAULT_SQUARE_MM = 15.6
DEFAULT_MARKER_MM = round(0.75 * DEFAULT_SQUARE_MM, 1)  # 11.7 mm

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


# --------------------------------------------------------------------------------------------------------------
# Drawing model
# --------------------------------------------------------------------------------------------------------------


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

    def to_pdf(self, path: str | Path) -> None:
        write_pdf(path, [self])

    def to_svg(self, path: str | Path) -> None:
        Path(path).write_text(svg_string(self), encoding="utf-8")

    def render(self, dpi: float, region_mm: tuple[float, float, float, float] | None = None) -> np.ndarray:
        """The drawing as a uint8 grey image; ``region_mm`` = (x, y, w, h) crops it (default: whole page)."""
        return render(self, dpi, region_mm)

    def to_png(self, path: str | Path, dpi: float) -> None:
        write_png(path, self.render(dpi), dpi)


def page_size_mm(page: str | tuple[float, float]) -> tuple[float, float]:
    """(width, height) of "A4", "Letter" (case-insensitive) or an explicit (width_mm, height_mm)."""
    if isinstance(page, str):
        key = page.strip().upper()
        if key not in PAGE_SIZES_MM:
            raise ValueError(f"unknown page size {page!r}: use 'A4', 'Letter' or (width_mm, height_mm)")
        return PAGE_SIZES_MM[key]
    w, h = (float(v) for v in page)
    if w <= 0 or h <= 0:
        raise ValueError(f"page size must be positive, got {w} x {h} mm")
    return w, h


def text_width_mm(text: str, size_mm: float) -> float:
    """Advance width of ``text`` set in Helvetica at ``size_mm`` (characters outside ASCII count as 'M')."""
    total = 0
    for ch in text:
        code = ord(ch)
        total += _HELVETICA_WIDTHS[code - 32] if 32 <= code <= 126 else 833
    return total / 1000.0 * size_mm


def _text_start_mm(t: Text) -> float:
    if t.anchor == "start":
        return t.x_mm
    width = text_width_mm(t.text, t.size_mm)
    if t.anchor == "middle":
        return t.x_mm - width / 2.0
    if t.anchor == "end":
        return t.x_mm - width
    raise ValueError(f"text anchor must be 'start', 'middle' or 'end', got {t.anchor!r}")


# --------------------------------------------------------------------------------------------------------------
# PDF
# --------------------------------------------------------------------------------------------------------------


def _num(v: float) -> str:
    s = f"{v:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def _pdf_string(text: str) -> str:
    raw = text.encode("cp1252", errors="replace").decode("latin-1")
    return "(" + raw.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)") + ")"


def _content_stream(d: Drawing) -> bytes:
    k = PT_PER_MM
    page_h = d.height_mm * k
    out: list[str] = []
    fill: float | None = None
    for r in d.rects:
        if r.grey != fill:
            fill = r.grey
            out.append(f"{_num(fill)} g")
        y_pt = page_h - (r.y_mm + r.h_mm) * k
        out.append(f"{_num(r.x_mm * k)} {_num(y_pt)} {_num(r.w_mm * k)} {_num(r.h_mm * k)} re f")
    stroke: float | None = None
    width: float | None = None
    for ln in d.lines:
        if ln.grey != stroke:
            stroke = ln.grey
            out.append(f"{_num(stroke)} G")
        if ln.width_mm != width:
            width = ln.width_mm
            out.append(f"{_num(width * k)} w")
        out.append(
            f"{_num(ln.x1_mm * k)} {_num(page_h - ln.y1_mm * k)} m "
            f"{_num(ln.x2_mm * k)} {_num(page_h - ln.y2_mm * k)} l S"
        )
    for t in d.texts:
        if t.grey != fill:
            fill = t.grey
            out.append(f"{_num(fill)} g")
        x_pt = _text_start_mm(t) * k
        y_pt = page_h - t.y_mm * k
        out.append(f"BT /F1 {_num(t.size_mm * k)} Tf {_num(x_pt)} {_num(y_pt)} Td {_pdf_string(t.text)} Tj ET")
    return ("\n".join(out) + "\n").encode("latin-1")


def pdf_bytes(drawings: Sequence[Drawing]) -> bytes:
    """A PDF document with one page per drawing (uncompressed, Helvetica not embedded)."""
    if not drawings:
        raise ValueError("a PDF needs at least one page")
    n_pages = len(drawings)
    # objects: 1 catalog, 2 pages, 3 font, then (page, contents) pairs
    page_ids = [4 + 2 * i for i in range(n_pages)]
    objects: list[bytes] = [
        b"<< /Type /Catalog /Pages 2 0 R /ViewerPreferences << /PrintScaling /None >> >>",
        ("<< /Type /Pages /Kids [" + " ".join(f"{i} 0 R" for i in page_ids) + f"] /Count {n_pages} >>").encode(),
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
    ]
    for i, d in enumerate(drawings):
        media = f"[0 0 {_num(d.width_mm * PT_PER_MM)} {_num(d.height_mm * PT_PER_MM)}]"
        objects.append(
            (
                f"<< /Type /Page /Parent 2 0 R /MediaBox {media} "
                f"/Resources << /Font << /F1 3 0 R >> >> /Contents {page_ids[i] + 1} 0 R >>"
            ).encode()
        )
        content = _content_stream(d)
        objects.append(b"<< /Length %d >>\nstream\n" % len(content) + content + b"endstream")
    buf = bytearray(b"%PDF-1.6\n%\xe2\xe3\xcf\xd3\n")
    offsets: list[int] = []
    for num, body in enumerate(objects, start=1):
        offsets.append(len(buf))
        buf += b"%d 0 obj\n" % num + body + b"\nendobj\n"
    xref_at = len(buf)
    buf += b"xref\n0 %d\n" % (len(objects) + 1)
    buf += b"0000000000 65535 f \n"
    for off in offsets:
        buf += b"%010d 00000 n \n" % off
    buf += b"trailer\n<< /Size %d /Root 1 0 R >>\nstartxref\n%d\n%%%%EOF\n" % (len(objects) + 1, xref_at)
    return bytes(buf)


def write_pdf(path: str | Path, drawings: Sequence[Drawing]) -> None:
    """Write the drawings as the pages of one PDF file."""
    Path(path).write_bytes(pdf_bytes(drawings))


_OBJ_RE = re.compile(rb"(\d+) 0 obj\s*(.*?)\s*endobj", re.DOTALL)
_TOKEN_RE = re.compile(rb"\((?:\\.|[^\\)])*\)|/[^\s/\[\]()<>]+|[^\s/\[\]()<>]+|\[|\]")


def _pdf_objects(data: bytes) -> dict[int, bytes]:
    return {int(m.group(1)): m.group(2) for m in _OBJ_RE.finditer(data)}


def _stream_of(body: bytes) -> bytes:
    m = re.search(rb"/Length (\d+)\s*>>\s*stream\r?\n", body)
    if m is None:
        raise ValueError("content object has no stream")
    return body[m.end() : m.end() + int(m.group(1))]


def _pdf_pages(path: str | Path, page: int | None) -> list[tuple[float, bytes]]:
    """(page height in pt, content stream) of each page, or of page ``page`` only."""
    data = Path(path).read_bytes()
    objs = _pdf_objects(data)
    root = int(re.search(rb"/Root (\d+) 0 R", data).group(1))
    pages_ref = int(re.search(rb"/Pages (\d+) 0 R", objs[root]).group(1))
    kids_text = re.search(rb"/Kids \[(.*?)\]", objs[pages_ref], re.DOTALL).group(1)
    kids = [int(k) for k in re.findall(rb"(\d+) 0 R", kids_text)]
    if page is not None:
        kids = [kids[page]]
    out: list[tuple[float, bytes]] = []
    for kid in kids:
        body = objs[kid]
        media = [float(v) for v in re.search(rb"/MediaBox \[([^\]]*)\]", body).group(1).split()]
        out.append((media[3], _stream_of(objs[int(re.search(rb"/Contents (\d+) 0 R", body).group(1))])))
    return out


def pdf_page_count(path: str | Path) -> int:
    return len(_pdf_pages(path, None))


def read_pdf_rectangles(path: str | Path, page: int | None = None) -> list[tuple[float, float, float, float]]:
    """Filled rectangles (``re`` ... ``f``) of a PDF written by this module, as (x_mm, y_mm, w_mm, h_mm) from the
    page's top-left corner; all pages in order, or only page ``page`` (0-based)."""
    result: list[tuple[float, float, float, float]] = []
    for page_h, content in _pdf_pages(path, page):
        operands: list[bytes] = []
        pending: list[tuple[float, float, float, float]] = []
        for tok in _TOKEN_RE.findall(content):
            if tok[:1] in b"-+.0123456789" and tok not in (b"+", b"-"):
                operands.append(tok)
                continue
            if tok == b"re":
                x, y, w, h = (float(v) for v in operands[-4:])
                pending.append((x, y, w, h))
            elif tok in (b"f", b"F", b"f*", b"B", b"B*", b"b", b"b*"):
                for x, y, w, h in pending:
                    x0, x1 = sorted((x, x + w))
                    y0, y1 = sorted((y, y + h))
                    k = PT_PER_MM
                    result.append((x0 / k, (page_h - y1) / k, (x1 - x0) / k, (y1 - y0) / k))
                pending = []
            elif tok in (b"S", b"s", b"n"):
                pending = []
            operands = []
    return result


def read_pdf_lines(path: str | Path, page: int | None = None) -> list[tuple[float, float, float, float, float]]:
    """Stroked straight segments (``m`` ``l`` ``S``) of a PDF written by this module, as
    (x1_mm, y1_mm, x2_mm, y2_mm, width_mm) from the page's top-left corner."""
    k = PT_PER_MM
    result: list[tuple[float, float, float, float, float]] = []
    for page_h, content in _pdf_pages(path, page):
        operands: list[bytes] = []
        width = 1.0
        current: tuple[float, float] | None = None
        for tok in _TOKEN_RE.findall(content):
            if tok[:1] in b"-+.0123456789" and tok not in (b"+", b"-"):
                operands.append(tok)
                continue
            if tok == b"w":
                width = float(operands[-1])
            elif tok == b"m":
                current = (float(operands[-2]), float(operands[-1]))
            elif tok == b"l" and current is not None:
                x, y = float(operands[-2]), float(operands[-1])
                result.append((current[0] / k, (page_h - current[1]) / k, x / k, (page_h - y) / k, width / k))
                current = (x, y)
            elif tok in (b"S", b"n", b"f", b"re"):
                current = None
            operands = []
    return result


# --------------------------------------------------------------------------------------------------------------
# SVG
# --------------------------------------------------------------------------------------------------------------


def _svg_grey(g: float) -> str:
    v = round(float(255 * min(max(g, 0.0), 1.0)))
    return f"#{v:02x}{v:02x}{v:02x}"


def svg_string(d: Drawing) -> str:
    """The drawing as an SVG document whose user unit is the millimetre."""
    w, h = _num(d.width_mm), _num(d.height_mm)
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{w}mm" height="{h}mm" viewBox="0 0 {w} {h}">',
        f'<rect x="0" y="0" width="{w}" height="{h}" fill="#ffffff"/>',
        '<g shape-rendering="crispEdges">',
    ]
    for r in d.rects:
        parts.append(
            f'<rect x="{_num(r.x_mm)}" y="{_num(r.y_mm)}" width="{_num(r.w_mm)}" height="{_num(r.h_mm)}" '
            f'fill="{_svg_grey(r.grey)}"/>'
        )
    parts.append("</g>")
    for ln in d.lines:
        parts.append(
            f'<line x1="{_num(ln.x1_mm)}" y1="{_num(ln.y1_mm)}" x2="{_num(ln.x2_mm)}" y2="{_num(ln.y2_mm)}" '
            f'stroke="{_svg_grey(ln.grey)}" stroke-width="{_num(ln.width_mm)}" stroke-linecap="butt"/>'
        )
    for t in d.texts:
        parts.append(
            f'<text x="{_num(_text_start_mm(t))}" y="{_num(t.y_mm)}" font-family="Helvetica, Arial, sans-serif" '
            f'font-size="{_num(t.size_mm)}" fill="{_svg_grey(t.grey)}">{_xml_escape(t.text)}</text>'
        )
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


# --------------------------------------------------------------------------------------------------------------
# Raster
# --------------------------------------------------------------------------------------------------------------


def _pixel_span(a_mm: float, b_mm: float, px_per_mm: float, n: int) -> tuple[int, int]:
    """Pixels i (0 <= i < n) whose centre (i + 0.5) / px_per_mm lies in [a, b)."""
    lo = int(np.ceil(a_mm * px_per_mm - 0.5))
    hi = int(np.ceil(b_mm * px_per_mm - 0.5))
    return max(lo, 0), min(hi, n)


def render(d: Drawing, dpi: float, region_mm: tuple[float, float, float, float] | None = None) -> np.ndarray:
    """Rasterise a drawing at ``dpi``: a rectangle covers the pixels whose centres fall inside it. Lines are drawn
    the same way when axis-aligned (at least one pixel wide; anti-aliased otherwise); text is approximated with a
    Hershey font, so use the PDF or SVG for printing text."""
    if dpi <= 0:
        raise ValueError(f"dpi must be positive, got {dpi}")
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


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_bytes(img: np.ndarray, dpi: float) -> bytes:
    """An 8-bit greyscale PNG of ``img`` with its resolution (pHYs) set so that it prints at true size."""
    a = np.ascontiguousarray(img, dtype=np.uint8)
    if a.ndim != 2:
        raise ValueError(f"expected a 2-D grey image, got shape {a.shape}")
    rows, cols = a.shape
    raw = np.hstack([np.zeros((rows, 1), np.uint8), a]).tobytes()
    ppm = round(float(dpi / 0.0254))
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", struct.pack(">IIBBBBB", cols, rows, 8, 0, 0, 0, 0))
        + _png_chunk(b"pHYs", struct.pack(">IIB", ppm, ppm, 1))
        + _png_chunk(b"IDAT", zlib.compress(raw, 9))
        + _png_chunk(b"IEND", b"")
    )


def write_png(path: str | Path, img: np.ndarray, dpi: float) -> None:
    Path(path).write_bytes(png_bytes(img, dpi))


# --------------------------------------------------------------------------------------------------------------
# Markers and ChArUco boards
# --------------------------------------------------------------------------------------------------------------


def _marker_cells(dictionary: cv2.aruco.Dictionary, marker_id: int) -> np.ndarray:
    n_ids = int(dictionary.bytesList.shape[0])
    if not 0 <= marker_id < n_ids:
        raise ValueError(f"marker id {marker_id} is not in the dictionary (it has ids 0..{n_ids - 1})")
    cells = int(dictionary.markerSize) + 2
    return cv2.aruco.generateImageMarker(dictionary, int(marker_id), cells, borderBits=1)


def marker_rects(
    dictionary: cv2.aruco.Dictionary, marker_id: int, marker_mm: float, x_mm: float, y_mm: float
) -> list[Rect]:
    """Black areas of one marker (one-cell black border included), side ``marker_mm``, top-left at (x_mm, y_mm).
    Horizontal runs of black cells are merged into one rectangle."""
    if marker_mm <= 0:
        raise ValueError(f"marker size must be positive, got {marker_mm} mm")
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


def make_charuco_board(
    squares_x: int,
    squares_y: int,
    square_mm: float,
    marker_mm: float,
    dictionary: cv2.aruco.Dictionary,
    legacy: bool = False,
) -> cv2.aruco.CharucoBoard:
    """The OpenCV board (lengths in mm) that :func:`charuco_rects` draws."""
    if squares_x < 2 or squares_y < 2:
        raise ValueError(f"a ChArUco board needs at least 2 x 2 squares, got {squares_x} x {squares_y}")
    if not 0 < marker_mm < square_mm:
        raise ValueError(f"marker size ({marker_mm} mm) must be positive and smaller than the square ({square_mm} mm)")
    b = cv2.aruco.CharucoBoard((int(squares_x), int(squares_y)), float(square_mm), float(marker_mm), dictionary)
    b.setLegacyPattern(bool(legacy))
    return b


def board_y_down(board: cv2.aruco.CharucoBoard) -> bool:
    """Whether the board's object-point y axis points down in ``board.generateImage`` (True for OpenCV >= 4.6).

    Found by drawing the board and comparing which squares are solid black with the squares that, by their object
    points, hold a marker (read with y down, and with y up)."""
    nx, ny = board.getChessboardSize()
    sq = float(board.getSquareLength())
    cells = int(board.getDictionary().markerSize) + 2
    px = max(40, int(np.ceil(2 * cells * sq / float(board.getMarkerLength()))))  # markers get >= 2 px per cell
    img = board.generateImage((nx * px, ny * px), marginSize=0, borderBits=1)
    solid = img.reshape(ny, px, nx, px).max(axis=(1, 3)) == 0
    holds = np.zeros((ny, nx), bool)
    for corners in board.getObjPoints():
        cx, cy = np.asarray(corners, float).reshape(-1, 3)[:, :2].mean(axis=0)
        holds[int(cy // sq), int(cx // sq)] = True
    if np.array_equal(solid, ~holds):
        return True
    if np.array_equal(solid, ~holds[::-1]):
        return False
    raise RuntimeError("cannot relate the board's object points to the image OpenCV draws")


def charuco_rects(
    squares_x: int,
    squares_y: int,
    square_mm: float,
    marker_mm: float,
    dictionary: cv2.aruco.Dictionary,
    legacy: bool = False,
) -> list[Rect]:
    """Black areas of a ChArUco board, the board's top-left corner at (0, 0), as OpenCV's ``generateImage`` draws
    it: squares holding a marker are white, the others black; markers with a one-cell border."""
    b = make_charuco_board(squares_x, squares_y, square_mm, marker_mm, dictionary, legacy)
    height = squares_y * square_mm
    y_down = board_y_down(b)
    holds = np.zeros((squares_y, squares_x), bool)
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
        for row in range(squares_y)
        for col in range(squares_x)
        if not holds[row, col]
    ]
    for marker_id, x, y in markers:
        rects.extend(marker_rects(dictionary, marker_id, marker_mm, x, y))
    return rects


def charuco_corners_mm(
    squares_x: int,
    squares_y: int,
    square_mm: float,
    marker_mm: float,
    dictionary: cv2.aruco.Dictionary,
    legacy: bool = False,
) -> np.ndarray:
    """(N, 2) inner chessboard corners in mm from the board's top-left corner, row i = ChArUco corner id i."""
    b = make_charuco_board(squares_x, squares_y, square_mm, marker_mm, dictionary, legacy)
    pts = np.asarray(b.getChessboardCorners(), float).reshape(-1, 3)[:, :2].copy()
    if not board_y_down(b):
        pts[:, 1] = squares_y * square_mm - pts[:, 1]
    return pts


# --------------------------------------------------------------------------------------------------------------
# Pages
# --------------------------------------------------------------------------------------------------------------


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


def board_page(
    squares_x: int = DEFAULT_SQUARES_X,
    squares_y: int = DEFAULT_SQUARES_Y,
    square_mm: float = DEFAULT_SQUARE_MM,
    marker_mm: float = DEFAULT_MARKER_MM,
    dictionary: cv2.aruco.Dictionary | None = None,
    dictionary_name: str = DEFAULT_DICTIONARY_NAME,
    legacy: bool = False,
    page: str | tuple[float, float] = "A4",
) -> Drawing:
    """A page with the ChArUco board centred horizontally and, together with the scale bar and the board's
    parameters printed below it, centred vertically. Raises ValueError if that does not fit inside 10 mm margins.
    ``dictionary`` defaults to the predefined dictionary called ``dictionary_name``."""
    if dictionary is None:
        if not dictionary_name.startswith("DICT_") or not hasattr(cv2.aruco, dictionary_name):
            raise ValueError(f"{dictionary_name!r} is not a predefined OpenCV dictionary; pass the dictionary")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary_name))
    page_w, page_h = page_size_mm(page)
    board_w, board_h = squares_x * square_mm, squares_y * square_mm
    text_mm, line_mm = 3.0, 4.5
    info = [
        f"ChArUco board: {squares_x} x {squares_y} squares, legacy pattern {'yes' if legacy else 'no'}",
        f"square {_num(square_mm)} mm, marker {_num(marker_mm)} mm, dictionary {dictionary_name}",
        "Print at 100 % (actual size, no fit-to-page), then measure the scale bar.",
    ]
    gap_mm = 6.0
    below_mm = gap_mm + SCALE_BAR_BLOCK_MM + 2.0 + line_mm * len(info)
    avail_w, avail_h = page_w - 2 * PAGE_MARGIN_MM, page_h - 2 * PAGE_MARGIN_MM
    page_name = page if isinstance(page, str) else "page"
    if board_w > avail_w or board_h + below_mm > avail_h:
        raise ValueError(
            f"a {squares_x} x {squares_y} board of {_num(square_mm)} mm squares is {_num(board_w)} x {_num(board_h)} mm"
            f" and needs {_num(below_mm)} mm below it for the scale bar and labels; {page_name} "
            f"({_num(page_w)} x {_num(page_h)} mm) with {_num(PAGE_MARGIN_MM)} mm margins leaves "
            f"{_num(avail_w)} x {_num(avail_h)} mm: use fewer or smaller squares"
        )
    x0 = (page_w - board_w) / 2.0
    y0 = (page_h - board_h - below_mm) / 2.0
    rects = [
        Rect(r.x_mm + x0, r.y_mm + y0, r.w_mm, r.h_mm, r.grey)
        for r in charuco_rects(squares_x, squares_y, square_mm, marker_mm, dictionary, legacy)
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


def marker_label(marker_id: int, marker_mm: float, platform_mm: float, dictionary_name: str) -> str:
    return f"id {marker_id}, {_num(marker_mm)} mm on {_num(platform_mm)} mm, {dictionary_name}"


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
        raise ValueError("no marker ids given")
    if not 0 < marker_mm <= platform_mm:
        raise ValueError(f"marker ({marker_mm} mm) must be positive and no larger than its platform ({platform_mm} mm)")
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
        raise ValueError(
            f"a {_num(platform_mm)} mm platform with its label ({_num(cell_w)} x {_num(cell_h)} mm) does not fit "
            f"{_num(page_w)} x {_num(page_h)} mm with {_num(PAGE_MARGIN_MM)} mm margins"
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
    if not 0 < marker_mm <= platform_mm:
        raise ValueError(f"marker ({marker_mm} mm) must be positive and no larger than its platform ({platform_mm} mm)")
    inset = (platform_mm - marker_mm) / 2.0
    d = Drawing(platform_mm, platform_mm, marker_rects(dictionary, marker_id, marker_mm, inset, inset))
    return d.render(dpi)
