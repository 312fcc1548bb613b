"""Images to grey: JPEG with libjpeg-turbo (simplejpeg), at full or reduced scale; other formats with Pillow.
Nothing here prints: a damaged or oversized image raises ValueError saying why."""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np

try:  # libjpeg-turbo through simplejpeg; OpenCV's decoder otherwise
    import simplejpeg
except ImportError:  # pragma: no cover - simplejpeg is a dependency
    simplejpeg = None

#: the largest image accepted, pixels (8192 x 6144): a larger one is a damaged or hostile file, not a frame
MAX_PIXELS = 8192 * 6144


def _check_size(width: int, height: int) -> None:
    if width * height > MAX_PIXELS:
        raise ValueError(f"the image claims {width}x{height} px, more than any camera's ({MAX_PIXELS} px at most)")


def decode_gray(data: bytes | np.ndarray) -> np.ndarray:
    """A JPEG's luminance as a (H, W) uint8 image; ValueError when it is not a readable JPEG."""
    buf = data.tobytes() if isinstance(data, np.ndarray) else data
    if simplejpeg is None:  # pragma: no cover
        img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError("not a readable JPEG")
        return img
    h, w, _, _ = simplejpeg.decode_jpeg_header(buf)
    _check_size(w, h)
    try:
        img = simplejpeg.decode_jpeg(buf, colorspace="GRAY")
    except ValueError as exc:
        if "extraneous bytes" not in str(exc):  # damaged data; stray bytes between markers are harmless
            raise
        img = simplejpeg.decode_jpeg(buf, colorspace="GRAY", strict=False)
    return img.reshape(img.shape[0], img.shape[1])


def decode_gray_reduced(data: bytes | np.ndarray, factor: int) -> np.ndarray:
    """A JPEG's luminance decoded at 1/``factor`` of its size (1, 2, 4 or 8; DCT scaling, much faster than
    decoding the whole image and shrinking it)."""
    buf = data.tobytes() if isinstance(data, np.ndarray) else data
    if factor == 1:
        return decode_gray(buf)
    flag = {2: cv2.IMREAD_REDUCED_GRAYSCALE_2, 4: cv2.IMREAD_REDUCED_GRAYSCALE_4,
            8: cv2.IMREAD_REDUCED_GRAYSCALE_8}[factor]
    img = cv2.imdecode(np.frombuffer(buf, np.uint8), flag)
    if img is None:
        raise ValueError("not a readable JPEG")
    return img


def read_gray(path: str | Path) -> np.ndarray:
    """An image file as a (H, W) uint8 grey image: JPEG through libjpeg-turbo, PNG, TIFF, BMP, PGM, WebP ...
    through Pillow; 16-bit images stretched to 0-255. ValueError (or OSError) saying why it cannot be read."""
    data = Path(path).read_bytes()
    if data[:2] == b"\xff\xd8":
        return decode_gray(data)
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as im:
            _check_size(*im.size)
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
                a = np.asarray(im, dtype=np.float64)
                lo, hi = float(a.min()), float(a.max())
                return np.zeros(a.shape, np.uint8) if hi <= lo else ((a - lo) * (255.0 / (hi - lo))).astype(np.uint8)
            return np.asarray(im if im.mode == "L" else im.convert("L"), dtype=np.uint8).copy()
    except (UnidentifiedImageError, OSError, SyntaxError, Image.DecompressionBombError) as exc:
        raise ValueError(f"unreadable or corrupt image ({exc})") from None
