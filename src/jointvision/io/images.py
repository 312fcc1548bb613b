"""Images from files: a folder, a glob or a list of paths, in natural file-name order."""

from __future__ import annotations

import glob as globmod
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..errors import SourceError

if TYPE_CHECKING:
    pass
from .frame import Frame, check_fps
from .jpeg import read_gray

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"}


def natural_key(path: Path) -> list[object]:
    """Sort key that orders numbers in names by value: img2 before img10."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)] + [str(path)]


class ImageFiles:
    """Images taken in file-name order from a folder, a glob pattern or a list of paths."""

    def __init__(self, paths: list[Path], fps: float | None = None) -> None:
        if not paths:
            raise SourceError("no image files found")
        self.paths = paths
        self.fps = check_fps(fps)

    @classmethod
    def from_spec(cls, spec: str, fps: float | None = None) -> ImageFiles:
        p = Path(spec)
        if p.is_dir():
            paths = sorted((q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES), key=natural_key)
            if not paths:
                raise SourceError(f"folder {p} holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        else:
            paths = sorted((Path(q) for q in globmod.glob(spec) if Path(q).suffix.lower() in IMAGE_SUFFIXES),
                           key=natural_key)
            if not paths:
                raise SourceError(f"no images match {spec!r}")
        return cls(paths, fps)

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self) -> Iterator[Frame]:

        for i, path in enumerate(self.paths):
            t = i / self.fps if self.fps else float(i)
            r0 = time.perf_counter()
            try:
                img = read_gray(path)
            except (ValueError, OSError) as exc:
                why = "missing" if not path.is_file() else (
                    str(exc) if isinstance(exc, ValueError) else f"cannot be read ({exc.strerror or exc})")
                yield Frame(None, t, i, str(path), error=why)
                continue
            yield Frame(img, t, i, str(path), decode_ms=(time.perf_counter() - r0) * 1e3)

    def close(self) -> None:
        pass


def to_gray8(img: np.ndarray) -> np.ndarray:
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        img = cv2.cvtColor(img, code)
    return img
