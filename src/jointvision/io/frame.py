"""Frames and the interfaces that carry them: ``Frame`` (one image with its time stamps), ``FrameSource`` (what
yields frames) and ``FrameSink`` (what takes each frame with its estimate and row)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from .jpeg import Box

if TYPE_CHECKING:
    from ..joint.estimator import JointEstimate
    from .decode import LumaPlane
    from .sinks import TrackRow
import math

from ..errors import ConfigError
from .jpeg import decode_gray


@dataclass
class Frame:
    """One image with its time stamp (seconds), 0-based index in source order, and file path if any.

    ``arrival_s``: when the frame was captured or read, on the host's monotonic clock (``time.monotonic``);
    ``latency_s``: a live camera's measured delay from exposure to ``arrival_s`` ('jointvision latency'), 0 when
    not known: the frame was exposed at ``exposure_s``;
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
    latency_s: float = 0.0
    read_ms: float = float("nan")
    decode_ms: float = float("nan")
    dropped: int = 0
    compressed: np.ndarray | None = None
    box: Box | None = None
    jpeg: bytes | bytearray | np.ndarray | None = field(default=None, repr=False)  # what ``complete`` decodes
    plane: LumaPlane | None = field(default=None, repr=False)  # or the video frame's plane it takes the rest from

    @property
    def exposure_s(self) -> float:
        """When the frame was exposed (host monotonic clock): its arrival less the camera's latency."""
        return self.arrival_s - self.latency_s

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


class FrameSink(Protocol):
    """A sink that sees the frame and its estimate as well as the row (a live view, a stream, an MCAP log; the
    implementations are in ``jointvision.live``). ``put`` is called on the estimator's thread and returns at
    once: what can block sits behind a bounded queue or a latest-only slot and drops, counting drops in
    ``stats``; ``close`` flushes and stops."""

    def put(self, frame: Frame | None, est: JointEstimate | None, row: TrackRow) -> None: ...

    def close(self) -> None: ...


def check_fps(fps: float | None) -> float | None:
    """A frame rate given by the user: None, or a finite number of frames per second in (0, 10000]."""
    if fps is None:
        return None
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps) or not 0 < fps <= 10_000:
        raise ConfigError(f"--fps must be a frame rate in (0, 10000] frames per second, got {fps!r}")
    return float(fps)
