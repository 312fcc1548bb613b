"""JPEG to grey with libjpeg-turbo (simplejpeg), at full or reduced scale."""

from __future__ import annotations

import cv2
import numpy as np

try:  # libjpeg-turbo through simplejpeg; OpenCV's decoder otherwise
    import simplejpeg
except ImportError:  # pragma: no cover - simplejpeg is a dependency
    simplejpeg = None


def decode_gray(data: bytes | np.ndarray) -> np.ndarray:
    """A JPEG's luminance as a (H, W) uint8 image; ValueError when it is not a readable JPEG."""
    buf = data.tobytes() if isinstance(data, np.ndarray) else data
    if simplejpeg is not None:
        img = simplejpeg.decode_jpeg(buf, colorspace="GRAY")
        return img.reshape(img.shape[0], img.shape[1])
    img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError("not a readable JPEG")
    return img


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
