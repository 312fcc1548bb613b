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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import cv2
import numpy as np

from ..errors import ConfigError, SourceError
from .jpeg import Box

if TYPE_CHECKING:
    from .decode import LumaPlane

#: largest camera index accepted (OpenCV's VideoCapture takes a C int; V4L2 numbers devices from 0)
MAX_CAMERA_INDEX = 1023
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"}


@dataclass
class Frame:
    """One image with its time stamp (seconds), 0-based index in source order, and file path if any.

    ``arrival_s``: when the frame was captured or read, on the host's monotonic clock (``time.monotonic``);
    ``read_ms``/``decode_ms``: the time its reading and decoding took; ``dropped``: frames of a live camera
    skipped before this one because processing was busy; ``compressed``: a live camera's JPEG not decoded
    yet (``image`` None until ``CameraCapture.decode``).

    ``box``: only this region (x0, y0, x1, y1) of ``image`` is decoded, the other pixels are zero (a tracker
    that asked for no more, ``decode_box``); ``complete()`` decodes the rest. None: the whole image is there."""

    image: np.ndarray | None
    t_s: float
    index: int
    file: str = ""
    error: str = ""
    truth_deg: float | None = None  # known true angle (simulated sources)
    truth_chain_deg: tuple[float, ...] | None = None  # a simulated chain: every joint's true angle
    arrival_s: float = field(default_factory=time.monotonic)
    read_ms: float = float("nan")
    decode_ms: float = float("nan")
    dropped: int = 0
    compressed: np.ndarray | None = None
    box: Box | None = None
    jpeg: bytes | bytearray | np.ndarray | None = field(default=None, repr=False)  # what ``complete`` decodes
    plane: LumaPlane | None = field(default=None, repr=False)  # or the video frame's plane it takes the rest from

    def complete(self) -> np.ndarray | None:
        """The whole image: the frame's JPEG decoded again in full when only a region of it was (``box``), or the
        rest taken from its video frame's plane; None, with ``error`` saying why, when the rest of it does not
        decode."""
        if self.box is not None and self.plane is not None and self.image is not None:
            t0 = time.perf_counter()
            self.plane.fill_rest(self.image)
            self.decode_ms += (time.perf_counter() - t0) * 1e3
            self.box, self.plane = None, None
            return self.image
        if self.box is None or self.jpeg is None:
            return self.image
        from .jpeg import decode_gray

        t0 = time.perf_counter()
        try:
            self.image = decode_gray(self.jpeg)
        except ValueError as exc:
            self.error = f"corrupt frame outside the region decoded first, {self.box} ({exc})"
            return None
        finally:
            self.decode_ms += (time.perf_counter() - t0) * 1e3
        self.box, self.jpeg = None, None
        return self.image


def decode_box_target(source: object) -> object | None:
    """The source under ``source``'s wrappers (``Prefetch``, ``Latest``, ``Paced``, ``FirstFrames``) that can
    decode only a region of its frames (it has ``decode_box``), or None."""
    for _ in range(8):
        if source is None or hasattr(source, "decode_box"):
            return source
        source = getattr(source, "source", None)
    return None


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
        from .jpeg import read_gray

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
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)  # (the built-in AVI reader prints to stderr)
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


@dataclass(frozen=True)
class CameraSettings:
    """What to ask of a live camera; None leaves the camera's own setting. Cameras silently refuse some
    requests: ``CameraCapture.granted`` says what they gave.

    resolution : (width, height) in px
    fps : frames per second
    fourcc : pixel format, e.g. "MJPG" (the default from 1280x720 up: USB cameras deliver high resolutions at
        full rate only compressed) or "YUYV"
    exposure : exposure in the camera's own unit (V4L2: 100 us); None keeps automatic exposure
    autofocus : True or False; None leaves it
    """

    resolution: tuple[int, int] | None = None
    fps: float | None = None
    fourcc: str | None = None
    exposure: float | None = None
    autofocus: bool | None = None

    def __post_init__(self) -> None:
        if self.resolution is not None:
            w, h = self.resolution
            if not (isinstance(w, int) and isinstance(h, int) and 16 <= w <= 16384 and 16 <= h <= 16384):
                raise ConfigError(f"--resolution must be WIDTHxHEIGHT in 16..16384 px, got {self.resolution}")
        if self.fps is not None:
            check_fps(self.fps)
        if self.fourcc is not None and (len(self.fourcc) != 4 or not self.fourcc.isascii()):
            raise ConfigError(f"--fourcc must be four characters such as MJPG or YUYV, got {self.fourcc!r}")
        if self.exposure is not None and not (math.isfinite(self.exposure) and self.exposure > 0):
            raise ConfigError(f"--exposure must be a positive number, got {self.exposure}")

    @property
    def pixel_format(self) -> str | None:
        if self.fourcc is not None:
            return self.fourcc.upper()
        if self.resolution is not None and self.resolution[0] * self.resolution[1] >= 1280 * 720:
            return "MJPG"
        return None


def parse_resolution(text: str | None) -> tuple[int, int] | None:
    """``"1920x1080"`` -> (1920, 1080)."""
    if text is None:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--resolution wants WIDTHxHEIGHT, e.g. 1920x1080, not {text!r}") from None
    return w, h


def _fourcc_text(value: float) -> str:
    code = int(value)
    text = "".join(chr((code >> (8 * k)) & 0xFF) for k in range(4))
    return text if text.isprintable() and text.strip() else ""


class CameraCapture:
    """A live camera through OpenCV VideoCapture. Stops with a flagged frame when frames stop coming.

    With MJPG the frames are taken as the camera sends them (``CAP_PROP_CONVERT_RGB`` off) and decoded straight
    to grey with libjpeg-turbo; with ``decode_later`` they come undecoded (``Frame.compressed``), for
    ``decode`` once they are wanted (``Latest`` decodes only the frames it hands on). ``now`` is the clock
    frames are stamped with (host monotonic by default)."""

    def __init__(
        self, index: int, settings: CameraSettings | None = None, now: Callable[[], float] = time.monotonic,
        capture_factory: Callable[[int], object] | None = None, max_failures: int = 30,
        max_frames: int | None = None,
    ) -> None:
        self.index = index
        self.settings = settings or CameraSettings()
        self.now = now
        self.max_failures = max_failures
        self.max_frames = max_frames
        self.decode_later = False
        self.decode_box: Box | None = None  # set by the tracker: the JPEG's region it needs (None: all)
        # a frame is decoded when it is taken, the one after the frame whose tracking set ``decode_box``
        self.decode_lead_frames = 1
        factory = capture_factory or cv2.VideoCapture
        self._cap = factory(index)
        if not self._cap.isOpened():
            raise SourceError(f"camera {index} does not open (is it plugged in and not used by another program?)")
        self._apply(self.settings)

    def _apply(self, s: CameraSettings) -> None:
        cap = self._cap
        fmt = s.pixel_format
        if fmt is not None:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*fmt))
        if s.resolution is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, s.resolution[0])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, s.resolution[1])
        if s.fps is not None:
            cap.set(cv2.CAP_PROP_FPS, s.fps)
        if s.exposure is not None:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2: manual exposure
            cap.set(cv2.CAP_PROP_EXPOSURE, s.exposure)
        if s.autofocus is not None:
            cap.set(cv2.CAP_PROP_AUTOFOCUS, 1 if s.autofocus else 0)
        if fmt == "MJPG":
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)  # the JPEG as it came: decoded here, to grey only

    def granted(self) -> dict[str, object]:
        """What the camera actually runs at (it may have refused or rounded what was asked)."""
        cap = self._cap
        return {
            "resolution": f"{int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))}x{int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))}",
            "fps": round(float(cap.get(cv2.CAP_PROP_FPS)), 2),
            "fourcc": _fourcc_text(cap.get(cv2.CAP_PROP_FOURCC)),
            "exposure": float(cap.get(cv2.CAP_PROP_EXPOSURE)),
            "autofocus": float(cap.get(cv2.CAP_PROP_AUTOFOCUS)),
        }

    def decode(self, frame: Frame) -> Frame:
        """``frame`` with its JPEG (``Frame.compressed``) decoded to grey, or flagged when it is corrupt."""
        from .jpeg import decode_gray_region

        if frame.compressed is None:
            return frame
        d0 = time.perf_counter()
        try:
            frame.image, frame.box = decode_gray_region(frame.compressed, self.decode_box)
            if frame.box is not None:  # kept for ``Frame.complete``
                frame.jpeg = frame.compressed
        except ValueError as exc:
            frame.error = f"corrupt frame from camera {self.index} ({exc})"
        frame.compressed = None
        frame.decode_ms = (time.perf_counter() - d0) * 1e3
        return frame

    def __iter__(self) -> Iterator[Frame]:
        t0 = self.now()
        i = 0
        failures = 0
        while self.max_frames is None or i < self.max_frames:
            r0 = time.perf_counter()
            try:
                ok, img = self._cap.read()
            except cv2.error:
                ok, img = False, None
            arrival = self.now()
            r1 = time.perf_counter()
            if not ok or img is None:
                failures += 1
                if failures >= self.max_failures:
                    yield Frame(None, arrival - t0, i, "", error=f"camera {self.index} stopped delivering frames",
                                arrival_s=arrival)
                    return
                continue
            failures = 0
            if img.ndim == 1 or (img.ndim == 2 and min(img.shape) == 1):  # a compressed frame (MJPG)
                frame = Frame(None, arrival - t0, i, "", arrival_s=arrival, read_ms=(r1 - r0) * 1e3,
                              compressed=img.reshape(-1))
                yield frame if self.decode_later else self.decode(frame)
            else:
                yield Frame(_to_gray8(img), arrival - t0, i, "", arrival_s=arrival, read_ms=(r1 - r0) * 1e3,
                            decode_ms=(time.perf_counter() - r1) * 1e3)
            i += 1

    def close(self) -> None:
        self._cap.release()


def scene_spec(scene: object) -> object:
    """A simulated scene given by name (``sim.scenes.SCENES``) or as a ``SceneSpec``: the spec."""
    from ..sim.scenes import SCENES

    if not isinstance(scene, str):
        return scene
    if scene not in SCENES:
        raise SourceError(f"unknown simulated scene {scene!r}: use one of {', '.join(SCENES)}")
    return SCENES[scene]


class SimSource:
    """The built-in simulated instrument (``SOURCE`` = ``sim``): frames carry the true angle."""

    def __init__(self, motion: object | None = None, axis: str = "y", scene: object = "near", seed: int = 0,
                 occlude: dict[int, tuple[float, float]] | None = None,
                 mount_error_deg: tuple[float, float, float] | None = None, axis_tilt_deg: float = 0.0,
                 axis_tilt_direction_deg: float = 0.0, pan_mm_s: tuple[float, float] = (0.0, 0.0),
                 link_markers: tuple[tuple[int, ...], tuple[int, ...]] = ((), ()), tour: bool = False,
                 ids: tuple[int, int] = (30, 42)) -> None:
        """``scene``: a name of ``jointvision.sim.scenes.SCENES`` or a ``SceneSpec``; ``axis_tilt_deg``: the
        proximal marker's placement error (the hinge axis tilted in its frame, see ``sim.scenes.instrument``);
        ``pan_mm_s``: the camera's drift (``sim.scenes.sequence``), which takes the markers out of the view;
        ``link_markers``: the ids of further markers on the proximal and the distal link (at
        ``sim.scenes.link_marker_place``); ``tour``: the camera goes around the instrument; ``ids``: the
        proximal and distal markers' ids."""
        from ..sim.scenes import Motion, instrument, sim_camera, with_link_markers

        scene = scene_spec(scene)
        if axis not in ("y", "z"):
            raise SourceError(f"the simulated instrument bends about y or z, not {axis!r}")
        self.motion = motion if motion is not None else Motion()
        self.axis, self.scene, self.seed, self.occlude = axis, scene, seed, occlude
        self.pan_mm_s = (float(pan_mm_s[0]), float(pan_mm_s[1]))
        geom = instrument(axis, mount_error_deg, axis_tilt_deg, axis_tilt_direction_deg)
        self.geometry = with_link_markers(replace(geom, proximal_id=int(ids[0]), distal_id=int(ids[1])),
                                          *link_markers)
        self.tour = tour
        self.camera = sim_camera(scene.width, scene.height)
        self._n = len(self.motion.angles()[0])

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[Frame]:
        from ..sim.scenes import sequence

        frames = sequence(
            self.motion, self.axis, self.scene, self.seed, occlude=self.occlude, geometry=self.geometry,
            pan_mm_s=self.pan_mm_s, tour=self.tour,
        )
        for i, (t, f) in enumerate(frames):
            yield Frame(f.image, t, i, "", truth_deg=f.angle_deg)

    def close(self) -> None:
        pass


class SimChainSource:
    """The built-in simulated instrument with joints in series (``SOURCE`` = ``sim`` with ``--chain``): joint k
    bends about y between the markers ``ids[k]`` and ``ids[k + 1]``, each joint the simulated single joint
    (its distal marker glued off as for 'zero'); frames carry every joint's true angle (``sim.scenes.
    chain_angles``)."""

    def __init__(self, ids: tuple[int, ...], motion: object | None = None, scene: object = "near", seed: int = 0,
                 occlude: dict[int, tuple[float, float]] | None = None) -> None:
        from ..sim.scenes import Motion, instrument, sim_camera

        scene = scene_spec(scene)
        self.motion = motion if motion is not None else Motion()
        self.scene, self.seed, self.occlude = scene, seed, occlude
        base = instrument("y")
        self.joints = [replace(base, proximal_id=int(a), distal_id=int(b)) for a, b in zip(ids, ids[1:], strict=False)]
        self.camera = sim_camera(scene.width, scene.height)  # type: ignore[attr-defined]
        self._n = len(self.motion.angles()[0])  # type: ignore[attr-defined]

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[Frame]:
        from ..sim.scenes import chain_sequence

        for i, (t, f) in enumerate(chain_sequence(self.motion, self.joints, self.scene, self.seed,  # type: ignore[arg-type]
                                                  self.occlude)):
            yield Frame(f.image, t, i, "", truth_chain_deg=f.angles_deg)

    def close(self) -> None:
        pass


_END = object()


class Prefetch:
    """Another source read (and decoded) on a thread of its own, up to ``depth`` frames ahead, so that reading
    never waits for processing and processing never waits for reading. Every frame, in order. An error of
    the reader is raised where the frames are consumed."""

    def __init__(self, source: FrameSource, depth: int = 4) -> None:
        import queue

        self.source = source
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, depth))
        self._stop = False
        self._thread: object = None

    def __len__(self) -> int:
        return len(self.source) if hasattr(self.source, "__len__") else 0  # type: ignore[arg-type]

    def _read(self) -> None:
        import queue

        def put(item: object) -> bool:
            while not self._stop:
                try:
                    self._queue.put(item, timeout=0.1)
                    return True
                except queue.Full:
                    continue
            return False

        try:
            for frame in self.source:
                if not put(frame):
                    return
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            put(exc)
            return
        put(_END)

    def __iter__(self) -> Iterator[Frame]:
        import threading

        self._stop = False
        self._thread = threading.Thread(target=self._read, name="jointvision-reader", daemon=True)
        self._thread.start()
        try:
            while True:
                item = self._queue.get()
                if item is _END:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            self._halt()

    def _halt(self) -> None:
        self._stop = True
        thread = self._thread
        if thread is not None:
            thread.join(timeout=5.0)  # type: ignore[attr-defined]
            self._thread = None

    def close(self) -> None:
        self._halt()
        self.source.close()


class Latest:
    """A live source read on a thread of its own; the consumer always gets the newest frame, the frames it
    had no time for are dropped and counted (``Frame.dropped``), so that no queue can grow. Flagged frames
    (a camera that stopped) are never dropped. A camera's JPEG frames are decoded only once taken, on the
    consumer's thread: the dropped ones cost no decoding, and the camera's thread only reads."""

    def __init__(self, source: FrameSource) -> None:
        import threading

        self.source = source
        if isinstance(source, CameraCapture):
            source.decode_later = True
        self._cond = threading.Condition()
        self._newest: Frame | None = None
        self._pending: list[object] = []  # flagged frames, the end, an error: delivered in order
        self._dropped = 0
        self.dropped_total = 0
        self._stop = False
        self._thread: object = None

    def _read(self) -> None:
        try:
            for frame in self.source:
                with self._cond:
                    if self._stop:
                        return
                    if frame.image is None and frame.compressed is None:
                        self._pending.append(frame)
                    else:
                        if self._newest is not None:
                            self._dropped += 1
                        self._newest = frame
                    self._cond.notify()
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            with self._cond:
                self._pending.append(exc)
                self._cond.notify()
            return
        with self._cond:
            self._pending.append(_END)
            self._cond.notify()

    def __iter__(self) -> Iterator[Frame]:
        import threading

        self._thread = threading.Thread(target=self._read, name="jointvision-camera", daemon=True)
        self._thread.start()
        try:
            while True:
                with self._cond:
                    while self._newest is None and not self._pending:
                        self._cond.wait()
                    if self._newest is not None:
                        frame, self._newest = self._newest, None
                        frame.dropped, self._dropped = self._dropped, 0
                        self.dropped_total += frame.dropped
                        item: object = frame
                    else:
                        item = self._pending.pop(0)
                if item is _END:
                    return
                if isinstance(item, BaseException):
                    raise item
                if isinstance(self.source, CameraCapture):
                    item = self.source.decode(item)  # type: ignore[arg-type]
                yield item  # type: ignore[misc]
        finally:
            with self._cond:
                self._stop = True

    def close(self) -> None:
        with self._cond:
            self._stop = True
        thread = self._thread
        if thread is not None:
            thread.join(timeout=2.0)  # type: ignore[attr-defined]  (a read in progress ends within a frame)
        self.source.close()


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


class Paced:
    """The frames of a recording or the simulator at the pace of their time stamps (``track --realtime``), as a
    camera would deliver them: each frame is released ``t_s`` after the first one and stamped then
    (``arrival_s``). ``now`` and ``sleep`` are injectable clocks."""

    def __init__(self, source: FrameSource, now: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.source, self.now, self.sleep = source, now, sleep

    def __len__(self) -> int:
        return len(self.source) if hasattr(self.source, "__len__") else 0  # type: ignore[arg-type]

    def __iter__(self) -> Iterator[Frame]:
        start: tuple[float, float] | None = None
        for frame in self.source:
            if start is None:
                start = (self.now(), frame.t_s)
            wait = start[0] + (frame.t_s - start[1]) - self.now()
            if wait > 0:
                self.sleep(wait)
            frame.arrival_s = self.now()
            yield frame

    def close(self) -> None:
        self.source.close()


def open_source(spec: str, fps: float | None = None, camera: CameraSettings | None = None,
                **sim_options: object) -> FrameSource:
    """Open SOURCE: an integer camera index, a video file, a folder of images, a glob, or ``sim``.

    ``fps`` is the frame rate of an image sequence (its time stamps), or the rate asked of a camera; video
    files are read by the fastest reader for their codec (``io.decode.open_video``)."""
    from .decode import open_video

    s = str(spec).strip()
    fps = check_fps(fps)
    if s.lower() == "sim":
        return SimSource(**sim_options)
    if s.isascii() and s.isdigit():
        index = int(s)
        if index > MAX_CAMERA_INDEX:
            raise SourceError(f"camera index {s} is out of range (0..{MAX_CAMERA_INDEX})")
        settings = camera or CameraSettings()
        if fps is not None and settings.fps is None:
            settings = CameraSettings(settings.resolution, fps, settings.fourcc, settings.exposure,
                                      settings.autofocus)
        return CameraCapture(index, settings)
    p = Path(s)
    if p.is_dir():
        return ImageFiles.from_spec(s, fps)
    if p.is_file():
        if p.suffix.lower() in IMAGE_SUFFIXES:
            return ImageFiles([p], fps)
        return open_video(p)  # type: ignore[return-value]
    if any(ch in s for ch in "*?["):
        return ImageFiles.from_spec(s, fps)
    raise SourceError(f"source {s!r} is not a camera index, a file, a folder, a glob or 'sim'")


def threaded(source: FrameSource) -> FrameSource:
    """``source`` read on a thread of its own: every frame for files and the simulator (``Prefetch``), the
    newest frame for a live camera (``Latest``)."""
    if isinstance(source, CameraCapture):
        return Latest(source)
    return Prefetch(source)
