"""Frames, estimates and rows of the simulated instrument for the live tests, made once per test session, and a
free port to serve on."""

from __future__ import annotations

import functools
import itertools
import socket
import threading
import time
from collections.abc import Iterator

from jointvision.io.frame import Frame
from jointvision.joint.model import load_model
from jointvision.pipeline.track import Tracker, track
from jointvision.sim.motion import Motion
from jointvision.sim.source import SimSource


@functools.lru_cache(maxsize=4)
def sim_track(amplitude_deg: float = 30.0, step_deg: float = 10.0) -> tuple:
    """(frames, estimates, rows, camera, model) of a sweep of the near scene over +-``amplitude_deg`` (one frame
    per angle; 7 frames by default), tracked with the simulated instrument's own zero and hinge: every frame has
    its angle."""
    motion = Motion(kind="sweep", amplitude_deg=amplitude_deg, step_deg=step_deg, frames_per_angle=1)
    src = SimSource(motion, "y", "near", 3)
    model = src.known_joint(load_model(None)[0])
    tracker = Tracker(model, src.camera)
    out = list(track(src, tracker))
    return [f for f, _, _ in out], [e for _, e, _ in out], [r for _, _, r in out], src.camera, model


class Cycling:
    """A frame source that repeats ``frames`` at ``fps`` (time stamps going on) until ``stop`` is set."""

    def __init__(self, frames: list[Frame], fps: float = 20.0, limit: int = 100_000) -> None:
        self.frames, self.fps, self.limit = frames, fps, limit
        self.stop = threading.Event()

    def __iter__(self) -> Iterator[Frame]:
        t0 = time.monotonic()
        for i, f in zip(range(self.limit), itertools.cycle(self.frames), strict=False):
            if self.stop.is_set():
                return
            wait = t0 + i / self.fps - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            yield Frame(f.image, i / self.fps, i, truth_deg=f.truth_deg)

    def close(self) -> None:
        self.stop.set()


class FrameList:
    """A finite source of ``frames`` (fresh Frame objects each time it is read)."""

    def __init__(self, frames: list[Frame]) -> None:
        self.frames = frames
        self.closed = False

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[Frame]:
        for f in self.frames:
            yield Frame(f.image, f.t_s, f.index, truth_deg=f.truth_deg)

    def close(self) -> None:
        self.closed = True


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port of 127.0.0.1 free at the moment (TCP, or ``socket.SOCK_DGRAM``)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
