"""Frame sources: camera index, video file, image folder or glob, and the simulated instrument.

Every source is an iterable of ``Frame`` with ``len()`` when the count is known (for progress bars) and
``close()``. Unreadable single images become frames with ``image=None`` and an ``error`` (the row is
flagged, the run goes on); a source that cannot be opened at all raises ``SourceError``.
"""

from __future__ import annotations

import glob as globmod
import math
import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from ..errors import ConfigError, SourceError

#: largest camera index accepted (OpenCV's VideoCapture takes a C int; V4L2 numbers devices from 0)
MAX_CAMERA_INDEX = 1023
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"}


@dataclass
class Frame:
    """One image with its time stamp (seconds), 0-based index in source order, and file path if any."""

    image: np.ndarray | None
    t_s: float
    index: int
    file: str = ""
    error: str = ""
    truth_deg: float | None = None  # known true angle (simulated sources)


class FrameSource(Protocol):
    def __iter__(self) -> Iterator[Frame]: ...

    def close(self) -> None: ...


def natural_key(path: Path) -> list[object]:
    """Sort key that orders numbers in names by value: img2 before img10."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)] + [str(path)]


def check_fps(fps: float | None) -> float | None:
    """A frame rate given by the user: None, or a finite number of frames per second in (0, 10000]."""
    if fps is None:
        return None
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps) or not 0 < fps <= 10_000:
        raise ConfigError(f"--fps must be a frame rate in (0, 10000] frames per second, got {fps!r}")
    return float(fps)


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
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
            if img is None:
                why = "missing" if not path.is_file() else "unreadable or corrupt image"
                yield Frame(None, t, i, str(path), error=why)
                continue
            yield Frame(_to_gray8(img), t, i, str(path))

    def close(self) -> None:
        pass


def _to_gray8(img: np.ndarray) -> np.ndarray:
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        img = cv2.cvtColor(img, code)
    return img


class VideoFile:
    """A video file, frames in order, time stamps from the container (or frame index / fps)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise SourceError(f"video file {self.path} does not exist")
        self._cap = cv2.VideoCapture(str(self.path))
        ok, first = self._cap.read() if self._cap.isOpened() else (False, None)
        if not ok or first is None:
            self._cap.release()
            raise SourceError(f"{self.path}: cannot decode this video (corrupt or unsupported format)")
        self._first = first
        self.fps = self._cap.get(cv2.CAP_PROP_FPS) or 0.0
        self._count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)

    def __len__(self) -> int:
        return max(self._count, 0)

    def __iter__(self) -> Iterator[Frame]:
        i = 0
        img = self._first
        while img is not None:
            pos_ms = self._cap.get(cv2.CAP_PROP_POS_MSEC)
            t = i / self.fps if self.fps > 0 else (pos_ms / 1000.0 if pos_ms else float(i))
            yield Frame(_to_gray8(img), t, i, "")
            i += 1
            ok, img = self._cap.read()
            if not ok:
                img = None
        if self._count and i < self._count - 1:
            yield Frame(None, i / self.fps if self.fps else float(i), i, "",
                        error=f"video ended early at frame {i} of {self._count} (truncated or corrupt)")

    def close(self) -> None:
        self._cap.release()


class CameraCapture:
    """A live camera through OpenCV VideoCapture. Stops with a flagged frame when frames stop coming."""

    def __init__(
        self, index: int, width: int | None = None, height: int | None = None,
        now: Callable[[], float] = time.monotonic, capture_factory: Callable[[int], object] | None = None,
        max_failures: int = 30, max_frames: int | None = None,
    ) -> None:
        self.index = index
        self.now = now
        self.max_failures = max_failures
        self.max_frames = max_frames
        factory = capture_factory or cv2.VideoCapture
        self._cap = factory(index)
        if not self._cap.isOpened():
            raise SourceError(f"camera {index} does not open (is it plugged in and not used by another program?)")
        if width:
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)

    def __iter__(self) -> Iterator[Frame]:
        t0 = self.now()
        i = 0
        failures = 0
        while self.max_frames is None or i < self.max_frames:
            ok, img = self._cap.read()
            if not ok or img is None:
                failures += 1
                if failures >= self.max_failures:
                    yield Frame(None, self.now() - t0, i, "", error=f"camera {self.index} stopped delivering frames")
                    return
                continue
            failures = 0
            yield Frame(_to_gray8(img), self.now() - t0, i, "")
            i += 1

    def close(self) -> None:
        self._cap.release()


class SimSource:
    """The built-in simulated instrument (``SOURCE`` = ``sim``): frames carry the true angle."""

    def __init__(self, motion: object | None = None, axis: str = "y", scene: object = "near", seed: int = 0,
                 occlude: dict[int, tuple[float, float]] | None = None,
                 mount_error_deg: tuple[float, float, float] | None = None) -> None:
        """``scene``: a name of ``jointvision.sim.scenes.SCENES`` or a ``SceneSpec``."""
        from ..sim.scenes import SCENES, Motion, instrument, sim_camera

        if isinstance(scene, str):
            if scene not in SCENES:
                raise SourceError(f"unknown simulated scene {scene!r}: use one of {', '.join(SCENES)}")
            scene = SCENES[scene]
        if axis not in ("y", "z"):
            raise SourceError(f"the simulated instrument bends about y or z, not {axis!r}")
        self.motion = motion if motion is not None else Motion()
        self.axis, self.scene, self.seed, self.occlude = axis, scene, seed, occlude
        self.geometry = instrument(axis, mount_error_deg)
        self.camera = sim_camera(scene.width, scene.height)
        self._n = len(self.motion.angles()[0])

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[Frame]:
        from ..sim.scenes import sequence

        frames = sequence(
            self.motion, self.axis, self.scene, self.seed, occlude=self.occlude, geometry=self.geometry
        )
        for i, (t, f) in enumerate(frames):
            yield Frame(f.image, t, i, "", truth_deg=f.angle_deg)

    def close(self) -> None:
        pass


class FirstFrames:
    """The first ``n`` frames of another source (e.g. a fixed number of frames from a live camera)."""

    def __init__(self, source: FrameSource, n: int) -> None:
        if n < 1:
            raise SourceError(f"the number of frames must be at least 1, got {n}")
        self.source, self.n = source, n

    def __len__(self) -> int:
        inner = len(self.source) if hasattr(self.source, "__len__") else 0
        return min(self.n, inner) if inner else self.n

    def __iter__(self) -> Iterator[Frame]:
        for i, frame in enumerate(self.source):
            if i >= self.n:
                break
            yield frame

    def close(self) -> None:
        self.source.close()


def open_source(spec: str, fps: float | None = None, **sim_options: object) -> FrameSource:
    """Open SOURCE: an integer camera index, a video file, a folder of images, a glob, or ``sim``."""
    s = str(spec).strip()
    fps = check_fps(fps)
    if s.lower() == "sim":
        return SimSource(**sim_options)
    if s.isdigit():
        index = int(s)
        if index > MAX_CAMERA_INDEX:
            raise SourceError(f"camera index {s} is out of range (0..{MAX_CAMERA_INDEX})")
        return CameraCapture(index)
    p = Path(s)
    if p.is_dir():
        return ImageFiles.from_spec(s, fps)
    if p.is_file():
        if p.suffix.lower() in IMAGE_SUFFIXES:
            return ImageFiles([p], fps)
        return VideoFile(p)
    if any(ch in s for ch in "*?["):
        return ImageFiles.from_spec(s, fps)
    raise SourceError(f"source {s!r} is not a camera index, a file, a folder, a glob or 'sim'")
