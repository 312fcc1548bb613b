"""Images to grey: JPEG with libjpeg-turbo (simplejpeg), at full or reduced scale, or only a region of it; other
formats with Pillow. Nothing here prints: a damaged or oversized image raises ValueError saying why."""

from __future__ import annotations

import io
import re
import struct
from pathlib import Path

import cv2
import numpy as np

try:  # libjpeg-turbo through simplejpeg; OpenCV's decoder otherwise
    import simplejpeg
except ImportError:  # pragma: no cover - simplejpeg is a dependency
    simplejpeg = None
try:  # a region of a JPEG decoded by libjpeg-turbo itself (the optional C extension, setup.py)
    from ._cropjpeg import decode_gray_region as _decode_region
except ImportError:  # not built here: the top rows down to the region's bottom are decoded instead
    _decode_region = None

#: (x0, y0, x1, y1): columns x0 to x1 and rows y0 to y1 of an image, the ends excluded (px)
Box = tuple[int, int, int, int]


def clip_box(box: Box, width: int, height: int) -> Box | None:
    """``box`` clipped to an image of ``width`` x ``height`` px; None where it covers the whole image."""
    x0, y0 = max(int(box[0]), 0), max(int(box[1]), 0)
    x1, y1 = min(int(box[2]), width), min(int(box[3]), height)
    return None if x0 <= 0 and y0 <= 0 and x1 >= width and y1 >= height else (x0, y0, x1, y1)

#: the largest image accepted, pixels (8192 x 6144): a larger one is a damaged or hostile file, not a frame
MAX_PIXELS = 8192 * 6144


def _check_size(width: int, height: int) -> None:
    if width * height > MAX_PIXELS:
        raise ValueError(f"the image claims {width}x{height} px, more than any camera's ({MAX_PIXELS} px at most)")


def decode_gray(data: bytes | bytearray | np.ndarray) -> np.ndarray:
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


#: the warning libjpeg gives when a JPEG's header says it is shorter than its data (``decode_gray_top``)
_TRUNCATED = re.compile(r"extraneous bytes before marker 0x(d9|d[0-7])")


def _baseline_frame(buf: bytes) -> tuple[int, int, int, int] | None:
    """(offset of the height field, height, width, MCU height) of a single-scan (baseline or extended
    sequential, Huffman-coded) JPEG, or None for any other kind (progressive, arithmetic, lossless ...)."""
    i, n = 2, len(buf)
    while i + 4 <= n:
        if buf[i] != 0xFF:
            return None
        marker = buf[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        (length,) = struct.unpack_from(">H", buf, i + 2)
        if marker in (0xC0, 0xC1):
            if i + 10 > n:
                return None
            height, width, ncomp = struct.unpack_from(">HHB", buf, i + 5)
            comps = buf[i + 10:i + 10 + 3 * ncomp]
            if len(comps) < 3 * ncomp or ncomp == 0:
                return None
            vmax = max(comps[3 * k + 1] & 0x0F for k in range(ncomp))
            return i + 5, height, width, 8 * (vmax if ncomp > 1 else 1)
        if 0xC2 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC) or marker == 0xDA:
            return None  # another kind of frame, or a scan before any frame header
        i += 2 + length
    return None


def decode_gray_top(data: bytes | bytearray | np.ndarray, rows: int | None) -> tuple[np.ndarray, int | None]:
    """A JPEG's luminance with only its top ``rows`` rows decoded (rounded up to whole MCU rows), as an image of
    the JPEG's full size whose other rows are zero; returns (image, rows decoded, None when all were). ``rows``
    None: the whole image.

    Entropy decoding, most of the work at high quality, stops after those rows: the frame header is told that
    the image ends there, and libjpeg ignores the rest of the data. The rows decoded are the same as a whole
    decode gives them. A JPEG of another kind than baseline (progressive ...) is decoded whole."""
    buf = data.tobytes() if isinstance(data, np.ndarray) else data
    frame = _baseline_frame(buf) if simplejpeg is not None and rows is not None else None
    if frame is None or rows is None:
        return decode_gray(buf), None
    at, height, width, mcu = frame
    _check_size(width, height)
    rows = min(height, -(-max(int(rows), 1) // mcu) * mcu)
    if rows >= height:
        return decode_gray(buf), None
    out = np.zeros((height, width), np.uint8)
    # a bytearray is patched where it is (and put back): a megabyte's copy saved
    patched = buf if isinstance(buf, bytearray) else bytearray(buf)
    saved = bytes(patched[at:at + 2])
    patched[at:at + 2] = struct.pack(">H", rows)
    try:
        simplejpeg.decode_jpeg(patched, colorspace="GRAY", buffer=out)
    except ValueError as exc:
        # the data beyond the rows is skipped with this warning, after every row asked for is out
        if not _TRUNCATED.search(str(exc)):
            raise
    finally:
        patched[at:at + 2] = saved
    return out, rows


def decode_gray_region(data: bytes | bytearray | np.ndarray, box: Box | None) -> tuple[np.ndarray, Box | None]:
    """A JPEG's luminance with only the region ``box`` decoded, as an image of the JPEG's full size whose other
    pixels are zero; returns (image, region decoded, None when all was). ``box`` None: the whole image.

    libjpeg-turbo skips the rows above the region (their data is read, not transformed), crops the columns
    beside it (to whole MCU columns, so the region decoded may be wider) and stops below it. The pixels decoded
    are the ones a whole decode gives. Without the C extension the top rows down to the region's bottom are
    decoded (``decode_gray_top``). A JPEG that does not decode that way (damaged, cut short, or with stray
    bytes that a whole decode tolerates) is decoded whole, or refused as a whole decode refuses it; damage
    below the region is not read, and shows when the rest is decoded."""
    buf = data.tobytes() if isinstance(data, np.ndarray) else data
    if box is None:
        return decode_gray(buf), None
    if _decode_region is None or simplejpeg is None:  # pragma: no cover - the C extension is not built
        img, rows = decode_gray_top(buf, box[3])
        return img, None if rows is None else (0, 0, img.shape[1], rows)
    try:
        height, width, _, _ = simplejpeg.decode_jpeg_header(buf)
    except ValueError:
        return decode_gray(buf), None  # raises what a whole decode says of it
    _check_size(width, height)
    if buf.rfind(b"\xff\xd9", max(len(buf) - 4096, 0)) < 0:  # cut short: a whole decode says how
        return decode_gray(buf), None
    clipped = clip_box(box, width, height)
    if clipped is None:
        return decode_gray(buf), None
    x0, y0, x1, y1 = clipped
    out = np.zeros((height, width), np.uint8)
    try:
        done = _decode_region(buf, out, x0, y0, max(x1, x0 + 1), max(y1, y0 + 1))
    except ValueError:
        return decode_gray(buf), None
    return out, done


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
