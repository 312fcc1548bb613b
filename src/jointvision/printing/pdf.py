"""Vector PDF of drawings, written with the standard library: exact millimetre rectangles, lines and
Helvetica text, one page per drawing."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..errors import ConfigError
from ..files import atomic_write
from .layout import PT_PER_MM, Drawing, fmt, text_start_mm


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
            out.append(f"{fmt(fill)} g")
        y_pt = page_h - (r.y_mm + r.h_mm) * k
        out.append(f"{fmt(r.x_mm * k)} {fmt(y_pt)} {fmt(r.w_mm * k)} {fmt(r.h_mm * k)} re f")
    stroke: float | None = None
    width: float | None = None
    for ln in d.lines:
        if ln.grey != stroke:
            stroke = ln.grey
            out.append(f"{fmt(stroke)} G")
        if ln.width_mm != width:
            width = ln.width_mm
            out.append(f"{fmt(width * k)} w")
        out.append(
            f"{fmt(ln.x1_mm * k)} {fmt(page_h - ln.y1_mm * k)} m "
            f"{fmt(ln.x2_mm * k)} {fmt(page_h - ln.y2_mm * k)} l S"
        )
    for t in d.texts:
        if t.grey != fill:
            fill = t.grey
            out.append(f"{fmt(fill)} g")
        x_pt = text_start_mm(t) * k
        y_pt = page_h - t.y_mm * k
        out.append(f"BT /F1 {fmt(t.size_mm * k)} Tf {fmt(x_pt)} {fmt(y_pt)} Td {_pdf_string(t.text)} Tj ET")
    return ("\n".join(out) + "\n").encode("latin-1")


def pdf_bytes(drawings: Sequence[Drawing]) -> bytes:
    """A PDF document with one page per drawing (uncompressed, Helvetica not embedded)."""
    if not drawings:
        raise ConfigError("a PDF needs at least one page")
    n_pages = len(drawings)
    # objects: 1 catalog, 2 pages, 3 font, then (page, contents) pairs
    page_ids = [4 + 2 * i for i in range(n_pages)]
    objects: list[bytes] = [
        b"<< /Type /Catalog /Pages 2 0 R /ViewerPreferences << /PrintScaling /None >> >>",
        ("<< /Type /Pages /Kids [" + " ".join(f"{i} 0 R" for i in page_ids) + f"] /Count {n_pages} >>").encode(),
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
    ]
    for i, d in enumerate(drawings):
        media = f"[0 0 {fmt(d.width_mm * PT_PER_MM)} {fmt(d.height_mm * PT_PER_MM)}]"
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
    """Write the drawings as the pages of one PDF file, atomically."""
    data = pdf_bytes(drawings)
    atomic_write(path, lambda p: p.write_bytes(data))
