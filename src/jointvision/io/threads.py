"""Wrappers that read a source on a thread of its own (every frame, or the newest), keep its first frames, or
release them at the pace of their time stamps."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

from ..errors import SourceError

if TYPE_CHECKING:
    pass
from .capture import CameraCapture
from .frame import Frame, FrameSource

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

    def ready(self) -> bool:
        """Whether the next frame (or the end) is read already: taking it does not wait."""
        return not self._queue.empty()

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
    camera at that rate would deliver them: each frame is out ``t_s`` after the first one (or when the source
    made it, if that was later) and stamped then (``arrival_s``). When the consumer asks for a frame and a newer
    one is out and read already (``ready()`` of the source, e.g. ``Prefetch``; a source without it always is),
    the older ones are dropped as a camera's driver drops them, counted in the frame delivered
    (``Frame.dropped``) and in ``dropped_total``; a source slower than its time stamps is never dropped from,
    only late. A frame that could not be read (``error``) is never dropped. ``now`` and ``sleep`` are
    injectable clocks."""

    def __init__(self, source: FrameSource, now: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.source, self.now, self.sleep = source, now, sleep
        self.dropped_total = 0

    def __len__(self) -> int:
        return len(self.source) if hasattr(self.source, "__len__") else 0  # type: ignore[arg-type]

    def __iter__(self) -> Iterator[Frame]:
        frames = iter(self.source)
        ready: Callable[[], bool] = getattr(self.source, "ready", lambda: True)
        start: tuple[float, float] | None = None

        def due(frame: Frame) -> float:
            nonlocal start
            if start is None:
                start = (self.now(), frame.t_s)
            return start[0] + (frame.t_s - start[1])

        pending: Frame | None = None  # read to see whether it was out already, not delivered yet
        while True:
            frame = pending if pending is not None else next(frames, None)
            pending = None
            if frame is None:
                return
            asked = self.now()  # the consumer asks for a frame: the newest one out is delivered
            while due(frame) < asked and not frame.error and ready():
                later = next(frames, None)
                if later is None:
                    break
                if due(later) > asked:
                    pending = later
                    break
                later.dropped += frame.dropped + 1
                self.dropped_total += 1
                frame = later
            wait = due(frame) - self.now()
            if wait > 0:
                self.sleep(wait)
            frame.arrival_s = max(due(frame), frame.arrival_s)
            yield frame

    def close(self) -> None:
        self.source.close()


def threaded(source: FrameSource) -> FrameSource:
    """``source`` read on a thread of its own: every frame for files and the simulator (``Prefetch``), the
    newest frame for a live camera (``Latest``)."""
    if isinstance(source, CameraCapture):
        return Latest(source)
    return Prefetch(source)
