"""A simulated live camera: delivers given frames at a frame rate on a clock, as ``cv2.VideoCapture`` does,
for ``io.sources.CameraCapture(capture_factory=...)``. The clock and the sleep are injectable."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np


class SimulatedCapture:
    """``read()`` waits for the next frame time (``fps`` on ``now``) and returns the next frame, cycling
    through ``frames``; a frame whose time has passed while nobody read is skipped, as a camera drops it.
    After ``stop_after`` frames it fails, as an unplugged camera does. ``jpeg``: deliver JPEG bytes (MJPG
    with conversion off, at ``jpeg_quality``) instead of images."""

    def __init__(
        self, frames: Sequence[np.ndarray], fps: float = 30.0, now: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep, stop_after: int | None = None, jpeg: bool = False,
        jpeg_quality: int = 95,
    ) -> None:
        import cv2

        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
        self.frames = [cv2.imencode(".jpg", f, params)[1].reshape(-1) if jpeg else f for f in frames]
        self.fps, self.now, self.sleep, self.stop_after = fps, now, sleep, stop_after
        self.t0: float | None = None
        self.delivered = 0
        self.skipped = 0
        self.capture_times: list[float] = []
        self.props: dict[int, float] = {}

    def isOpened(self) -> bool:  # noqa: N802 - the VideoCapture interface
        return True

    def read(self) -> tuple[bool, np.ndarray | None]:
        if self.stop_after is not None and self.delivered >= self.stop_after:
            return False, None
        now = self.now()
        if self.t0 is None:
            self.t0 = now
        k = self.delivered + self.skipped
        due = self.t0 + k / self.fps
        if now > due + 1.0 / self.fps:  # frames that came while nobody read: gone
            missed = int((now - due) * self.fps)
            self.skipped += missed
            due += missed / self.fps
        if due > now:
            self.sleep(due - now)
        self.capture_times.append(max(due, now))
        frame = self.frames[(self.delivered + self.skipped) % len(self.frames)]
        self.delivered += 1
        return True, frame

    def set(self, prop: int, value: float) -> bool:
        self.props[prop] = value
        return True

    def get(self, prop: int) -> float:
        return float(self.props.get(prop, 0.0))

    def release(self) -> None:
        pass
