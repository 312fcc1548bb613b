"""Decoding only what is needed: compressed frames read as they are stored and decoded straight to grey.

- MJPEG files: PyAV demuxes each frame's JPEG (a fraction of a millisecond) and libjpeg-turbo (simplejpeg)
  decodes it to grey, skipping the colour conversion ``cv2.VideoCapture`` does; at reduced scale (DCT
  scaling) when only a coarse image is needed.
- H.264, H.265 and other codecs: PyAV decodes with frame threads and the luma plane is taken as it is.
- Anything PyAV cannot open goes through OpenCV's ``VideoCapture`` (``sources.VideoFile``).

Every source yields ``sources.Frame``; a packet that does not decode becomes a flagged frame, never an
exception, and a video whose frames change size is passed on frame by frame (the pipeline flags frames that
do not fit the camera).
"""

from __future__ import annotations

import os
import re
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from .frame import Frame
from .jpeg import Box, clip_box, decode_gray_region


def open_container(path: Path) -> object | None:
    """A PyAV container with a video stream, or None when PyAV cannot read the file."""
    try:
        import av
    except ImportError:  # pragma: no cover - av is a dependency
        return None
    try:
        container = av.open(str(path))
    except Exception:  # noqa: BLE001 - PyAV raises many kinds for files it cannot read
        return None
    if not container.streams.video:
        container.close()
        return None
    return container


class AvSource:
    """What the PyAV sources share: the stream, its frame count and frame rate, time stamps."""

    def __init__(self, path: Path, container: object) -> None:
        self.path = path
        self._container = container
        self._stream = container.streams.video[0]  # type: ignore[attr-defined]
        rate = self._stream.average_rate or self._stream.guessed_rate
        self.fps = float(rate) if rate else 0.0
        self._count = int(self._stream.frames or 0)
        self._time_base = self._stream.time_base or Fraction(1, 1)
        self._pts0: int | None = None
        self._peeked: tuple | None = None  # what ``peek`` read: the first iterator, with its first item

    def peek(self) -> Frame | None:
        """The first frame (None: the file has none), read once: iterating then starts with it, from the same
        container (``open_video`` checks that PyAV decodes the file without opening or decoding it twice)."""
        raise NotImplementedError

    def __len__(self) -> int:
        return max(self._count, 0)

    def _t(self, index: int, pts: int | None) -> float:
        if self.fps > 0 or pts is None:
            return index / self.fps if self.fps > 0 else float(index)
        if self._pts0 is None:
            self._pts0 = pts
        return float((pts - self._pts0) * self._time_base)

    def _ended_early(self, i: int) -> Iterator[Frame]:
        if self._count and i < self._count - 1:
            yield Frame(None, self._t(i, None), i, "",
                        error=f"video ended early at frame {i} of {self._count} (truncated or corrupt)")

    def close(self) -> None:
        try:
            self._container.close()  # type: ignore[attr-defined]
        except Exception:  # noqa: BLE001 - closing a broken container
            pass


#: how much lower the JPEG decoders' threads run than the tracking (Linux nice steps): decoding is ahead of
#: tracking, which is the one that must not wait for a core
DECODER_NICE = 10


def _lower_priority() -> None:
    """Lower the calling thread's priority by ``DECODER_NICE`` (Linux: per thread; elsewhere left alone)."""
    if not sys.platform.startswith("linux") or DECODER_NICE <= 0:
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(os.getpriority(os.PRIO_PROCESS, tid) + DECODER_NICE, 19))
    except OSError:  # not allowed here: the decoders run at the tracking's priority
        pass


def _decode_timed(data: bytes | bytearray, box: Box | None = None) -> tuple[np.ndarray | None, str, float, Box | None]:
    """(grey image or None, error, decode time in ms, region decoded or None when all was) of one JPEG; only
    the region ``box`` when it is given."""
    t0 = time.perf_counter()
    try:
        (img, done), error = decode_gray_region(data, box), ""
    except ValueError as exc:
        img, done, error = None, None, f"corrupt frame ({exc})"
    return img, error, (time.perf_counter() - t0) * 1e3, done


def _frame(result: tuple, t_s: float, index: int, read_ms: float, data: bytes | bytearray, **kw: object) -> Frame:
    img, error, decode_ms, box = result
    return Frame(img, t_s, index, "", error=error, read_ms=read_ms, decode_ms=decode_ms, box=box,
                 jpeg=data if box is not None else None, **kw)


class MjpegVideo(AvSource):
    """An MJPEG file: each packet is one JPEG, decoded to grey with libjpeg-turbo, on ``workers`` threads
    (libjpeg-turbo runs without the interpreter lock: a 4K frame at quality 95 takes 21-25 ms on one core);
    the frames come in order. ``decode_box`` (set by a tracker that needs no more of the frames to come):
    only that region is decoded (``Frame.box``; None: the whole frame)."""

    def __init__(self, path: Path, container: object, workers: int | None = None) -> None:
        super().__init__(path, container)
        self.workers = max(1, min(os.cpu_count() or 1, 4) if workers is None else int(workers))
        self.decode_box: Box | None = None

    def _payloads(self) -> Iterator[tuple[int | None, float, bytearray]]:
        """(pts, read ms, JPEG bytes) of every non-empty packet, in file order."""
        for packet in self._container.demux(self._stream):  # type: ignore[attr-defined]
            if packet.size == 0:
                continue
            t0 = time.perf_counter()
            data = bytearray(packet)  # without the C extension, patched where it is to decode top rows only
            yield packet.pts, (time.perf_counter() - t0) * 1e3, data

    def peek(self) -> Frame | None:
        payloads = self._payloads()
        try:
            first = next(payloads, None)
        except Exception:  # noqa: BLE001 - a container PyAV cannot demux: let OpenCV try
            return None
        if first is None:
            return None
        pts, read_ms, data = first
        result = _decode_timed(data)
        self._peeked = (payloads, pts, read_ms, data, result)
        return _frame(result, self._t(0, pts), 0, read_ms, data)

    def __iter__(self) -> Iterator[Frame]:
        pool = (ThreadPoolExecutor(self.workers, thread_name_prefix="jointvision-jpeg", initializer=_lower_priority)
                if self.workers > 1 else None)
        pending: deque = deque()  # (index, pts, read ms, JPEG, decode future or result), in order

        def ready() -> Frame:
            i, pts, read_ms, data, job = pending.popleft()
            return _frame(job.result() if isinstance(job, Future) else job, self._t(i, pts), i, read_ms, data,
                          arrival_s=time.monotonic())

        i = 0
        if self._peeked is not None:  # the first frame, decoded by ``peek``
            payloads, pts, read_ms, data, result = self._peeked
            self._peeked = None
            pending.append((0, pts, read_ms, data, result))
            i = 1
        else:
            payloads = self._payloads()
        try:
            try:
                for pts, read_ms, data in payloads:
                    box = self.decode_box
                    job = (pool.submit(_decode_timed, data, box) if pool is not None
                           else _decode_timed(data, box))
                    pending.append((i, pts, read_ms, data, job))
                    i += 1
                    if len(pending) > 2 * self.workers - 1:
                        yield ready()
            except Exception as exc:  # noqa: BLE001 - a broken container mid-file: flag the rest
                while pending:
                    yield ready()
                yield Frame(None, self._t(i, None), i, "", error=f"the video cannot be read past frame {i} ({exc})")
                return
            while pending:
                yield ready()
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
        yield from self._ended_early(i)


class AvVideo(AvSource):
    """Any codec PyAV decodes (H.264, H.265, ...), with frame threads; the luma plane taken as it is.
    ``decode_box`` (set by a tracker that needs no more of the frames to come): only that region is taken from
    the plane (``Frame.box``; None: the whole frame); ``Frame.complete`` takes the rest."""

    def __init__(self, path: Path, container: object) -> None:
        super().__init__(path, container)
        self._stream.thread_type = "AUTO"
        self.decode_box: Box | None = None

    def peek(self) -> Frame | None:
        frames = self._container.decode(self._stream)  # type: ignore[attr-defined]
        t0 = time.perf_counter()
        try:
            frame = next(frames)
        except Exception:  # noqa: BLE001 - nothing PyAV can decode (StopIteration: no frames at all)
            return None
        t1 = time.perf_counter()
        img = luma_region(frame)[0]
        self._peeked = (frames, frame, img, (t1 - t0) * 1e3, (time.perf_counter() - t1) * 1e3)
        return Frame(img, self._t(0, frame.pts), 0, "", read_ms=self._peeked[3], decode_ms=self._peeked[4])

    def __iter__(self) -> Iterator[Frame]:
        import av

        i = 0
        if self._peeked is not None:  # the first frame, decoded by ``peek``
            it, frame, img, read_ms, decode_ms = self._peeked
            self._peeked = None
            yield Frame(img, self._t(0, frame.pts), 0, "", read_ms=read_ms, decode_ms=decode_ms,
                        arrival_s=time.monotonic())
            i = 1
        else:
            it = self._container.decode(self._stream)  # type: ignore[attr-defined]
        while True:
            t0 = time.perf_counter()
            try:
                frame = next(it)
            except StopIteration:
                break
            except av.error.InvalidDataError as exc:  # one damaged packet: flag it and go on
                yield Frame(None, self._t(i, None), i, "", error=f"corrupt frame ({exc})")
                i += 1
                continue
            except Exception as exc:  # noqa: BLE001 - the container broke
                yield Frame(None, self._t(i, None), i, "", error=f"the video cannot be read past frame {i} ({exc})")
                return
            t1 = time.perf_counter()
            img, plane = luma_region(frame, self.decode_box)
            t2 = time.perf_counter()
            yield Frame(img, self._t(i, frame.pts), i, "", read_ms=(t1 - t0) * 1e3, decode_ms=(t2 - t1) * 1e3,
                        arrival_s=time.monotonic(), box=None if plane is None else plane.box, plane=plane)
            i += 1
        yield from self._ended_early(i)


_FULL_RANGE = 2  # AVCOL_RANGE_JPEG


def expand_limited_range(y: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Limited-range ("MPEG", 16-235) luma (uint8) to the full 0-255 range, as OpenCV's colour conversion
    gives it: round((y - 16) 255 / 219), clipped (into ``out`` when given). One scaled add (a third of a table
    look-up's time on a 4K frame; no value lies near a rounding tie, so float arithmetic rounds every one as
    exactly)."""
    return cv2.addWeighted(y, 255.0 / 219.0, y, 0.0, -16.0 * 255.0 / 219.0, dst=out)

#: pixel formats whose first plane is the 8-bit luma (grey) image
_LUMA_FIRST = re.compile(r"^(yuvj?4[0-9]{2}p|nv12|nv21|gray)$")


class LumaPlane:
    """A decoded video frame's 8-bit luma plane (a view of PyAV's buffer: it keeps the frame), full or limited
    range, of which the region ``box`` is in the frame's image so far."""

    def __init__(self, y: np.ndarray, full: bool, box: Box) -> None:
        self.y, self.full, self.box = y, full, box

    def fill(self, out: np.ndarray, box: Box) -> np.ndarray:
        """The region ``box`` of the grey image (full range) written into the same region of ``out``."""
        x0, y0, x1, y1 = box
        src, dst = self.y[y0:y1, x0:x1], out[y0:y1, x0:x1]
        if dst.size == 0:
            return out
        if self.full:
            dst[:] = src
        else:
            expand_limited_range(src, dst)
        return out

    def fill_rest(self, out: np.ndarray) -> np.ndarray:
        """Everything of the grey image but the region ``box`` written into ``out``."""
        h, w = out.shape
        x0, y0, x1, y1 = self.box
        for part in ((0, 0, w, y0), (0, y1, w, h), (0, y0, x0, y1), (x1, y0, w, y1)):
            self.fill(out, part)
        return out


def luma_region(frame: object, box: Box | None = None) -> tuple[np.ndarray, LumaPlane | None]:
    """The grey image of a PyAV video frame: the Y plane itself for planar 8-bit YUV (limited range expanded),
    a conversion otherwise. With ``box`` (less than the frame), only that region is taken, the other pixels
    left zero, and the plane is returned to take the rest from (``LumaPlane.fill_rest``); else (image, None)."""
    fmt = frame.format.name  # type: ignore[attr-defined]
    w, h = frame.width, frame.height  # type: ignore[attr-defined]
    if not _LUMA_FIRST.match(fmt):
        return frame.to_ndarray(format="gray"), None  # type: ignore[attr-defined]
    plane = frame.planes[0]  # type: ignore[attr-defined]
    y = np.frombuffer(plane, np.uint8).reshape(-1, plane.line_size)[:h, :w]
    full = fmt.startswith("yuvj") or fmt == "gray" or getattr(frame, "color_range", 0) == _FULL_RANGE
    clipped = None if box is None else clip_box(box, w, h)
    if clipped is None:
        return (y.copy() if full else expand_limited_range(y)), None
    plane = LumaPlane(y, full, clipped)
    return plane.fill(np.zeros((h, w), np.uint8), plane.box), plane


