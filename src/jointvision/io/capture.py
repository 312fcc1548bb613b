"""A live camera through OpenCV's VideoCapture: the settings asked of it and the frames it gives."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..errors import ConfigError, SourceError
from .jpeg import Box

if TYPE_CHECKING:
    pass
from .frame import Frame, check_fps
from .images import to_gray8
from .jpeg import decode_gray_region

#: largest camera index accepted (OpenCV's VideoCapture takes a C int; V4L2 numbers devices from 0)
MAX_CAMERA_INDEX = 1023
#: the largest camera latency accepted, s
MAX_LATENCY_S = 5.0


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
    frames are stamped with (host monotonic by default); ``latency_s`` the camera's measured delay from exposure
    to delivery ('jointvision latency'), carried by every frame (``Frame.latency_s``)."""

    def __init__(
        self, index: int, settings: CameraSettings | None = None, now: Callable[[], float] = time.monotonic,
        capture_factory: Callable[[int], object] | None = None, max_failures: int = 30,
        max_frames: int | None = None, latency_s: float = 0.0,
    ) -> None:
        if not (math.isfinite(latency_s) and 0.0 <= latency_s <= MAX_LATENCY_S):
            raise ConfigError(f"a camera latency must be 0-{MAX_LATENCY_S:g} s, got {latency_s}")
        self.index = index
        self.latency_s = float(latency_s)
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
                frame = Frame(None, arrival - t0, i, "", arrival_s=arrival, latency_s=self.latency_s,
                              read_ms=(r1 - r0) * 1e3, compressed=img.reshape(-1))
                yield frame if self.decode_later else self.decode(frame)
            else:
                yield Frame(to_gray8(img), arrival - t0, i, "", arrival_s=arrival, latency_s=self.latency_s,
                            read_ms=(r1 - r0) * 1e3, decode_ms=(time.perf_counter() - r1) * 1e3)
            i += 1

    def still(self, flush: int = 4) -> np.ndarray:
        """One picture now, grey: the driver's queued frames (``flush``) read and dropped first, so that it is
        the newest one (a second camera's still per hold). SourceError when the camera gives none."""
        img = None
        for _ in range(flush + 1):
            try:
                ok, got = self._cap.read()
            except cv2.error:
                ok, got = False, None
            if ok and got is not None:
                img = got
        if img is None:
            raise SourceError(f"camera {self.index} gave no picture")
        if img.ndim == 1 or (img.ndim == 2 and min(img.shape) == 1):
            return decode_gray_region(img.reshape(-1), None)[0]
        return to_gray8(img)

    def close(self) -> None:
        self._cap.release()
