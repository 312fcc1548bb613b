"""SVG of drawings, in millimetres."""

from __future__ import annotations

from xml.sax.saxutils import escape as _xml_escape

from .layout import Drawing, fmt, text_start_mm


def _svg_grey(g: float) -> str:
    v = round(float(255 * min(max(g, 0.0), 1.0)))
    return f"#{v:02x}{v:02x}{v:02x}"


def svg_string(d: Drawing) -> str:
    """The drawing as an SVG document whose user unit is the millimetre."""
    w, h = fmt(d.width_mm), fmt(d.height_mm)
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{w}mm" height="{h}mm" viewBox="0 0 {w} {h}">',
        f'<rect x="0" y="0" width="{w}" height="{h}" fill="#ffffff"/>',
        '<g shape-rendering="crispEdges">',
    ]
    for r in d.rects:
        parts.append(
            f'<rect x="{fmt(r.x_mm)}" y="{fmt(r.y_mm)}" width="{fmt(r.w_mm)}" height="{fmt(r.h_mm)}" '
            f'fill="{_svg_grey(r.grey)}"/>'
        )
    parts.append("</g>")
    for ln in d.lines:
        parts.append(
            f'<line x1="{fmt(ln.x1_mm)}" y1="{fmt(ln.y1_mm)}" x2="{fmt(ln.x2_mm)}" y2="{fmt(ln.y2_mm)}" '
            f'stroke="{_svg_grey(ln.grey)}" stroke-width="{fmt(ln.width_mm)}" stroke-linecap="butt"/>'
        )
    for t in d.texts:
        parts.append(
            f'<text x="{fmt(text_start_mm(t))}" y="{fmt(t.y_mm)}" font-family="Helvetica, Arial, sans-serif" '
            f'font-size="{fmt(t.size_mm)}" fill="{_svg_grey(t.grey)}">{_xml_escape(t.text)}</text>'
        )
    parts.append("</svg>")
    return "\n".join(parts) + "\n"
