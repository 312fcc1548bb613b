"""Raster images of drawings (pixel-exact for rectangles on the pixel grid) and PNG files with their dpi."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from ..errors import ConfigError
from .layout import MM_PER_INCH, Drawing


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


def write_png(path: str | Path, img: np.ndarray, dpi: float) -> None:
    """A grey image as PNG with its resolution (pHYs), written by Pillow."""
    a = np.asarray(img)
    if a.dtype != np.uint8 or a.ndim != 2:
        raise ConfigError(f"expected a 2-D uint8 grey image, got {a.dtype} {a.shape}")
    Image.fromarray(a, mode="L").save(str(path), format="PNG", dpi=(float(dpi), float(dpi)))
