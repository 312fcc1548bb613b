"""EM reference tracker (NDI Aurora through scikit-surgerynditracker), a fake, and a recorder that writes
the EM log incrementally (one flushed row per tool and sample, so a crash loses at most one sample)."""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..errors import DeviceError
from ..geometry import axis_angle_matrix, matrix_to_quaternion

Frame = tuple[list[Any], list[float], list[int], list[np.ndarray], list[float]]


class ReferenceTracker(Protocol):
    """What scikit-surgerynditracker's NDITracker offers with "use quaternions": get_frame() returns
    (port_handles, timestamps, framenumbers, tracking [q0, qx, qy, qz, x, y, z] per tool, quality)."""

    def get_frame(self) -> Frame: ...

    def close(self) -> None: ...


class AuroraTracker:
    """An NDI Aurora through scikit-surgerynditracker (install with ``pip install 'jointvision[hardware]'``)."""

    def __init__(self, serial_port: str | None = None) -> None:
        try:
            from sksurgerynditracker.nditracker import NDITracker
        except ImportError:
            raise DeviceError(
                "the NDI Aurora needs scikit-surgerynditracker: pip install 'jointvision[hardware]'"
            ) from None
        config: dict[str, Any] = {"tracker type": "aurora", "use quaternions": True}
        if serial_port:
            config["serial port"] = serial_port
        try:
            self._tracker = NDITracker(config)
            self._tracker.start_tracking()
        except Exception as exc:  # the library raises plain exceptions for a missing or busy device
            raise DeviceError(f"the NDI Aurora does not start: {exc}") from None

    def get_frame(self) -> Frame:
        try:
            return self._tracker.get_frame()
        except Exception as exc:
            raise DeviceError(f"the NDI Aurora stopped answering: {exc}") from None

    def close(self) -> None:
        try:
            self._tracker.stop_tracking()
            self._tracker.close()
        except Exception:  # already gone
            pass


class FakeTracker:
    """Two tools ("1" proximal, "2" distal) with the distal one turning by ``angle_deg(t)`` about ``axis``;
    ``fail_after`` frames simulate an unplugged cable."""

    def __init__(self, angle_deg: Callable[[float], float], axis: Sequence[float] = (0.0, 1.0, 0.0),
                 now: Callable[[], float] = time.monotonic, fail_after: int | None = None) -> None:
        self.angle_deg, self.axis, self.now, self.fail_after = angle_deg, np.asarray(axis, float), now, fail_after
        self.frames = 0

    def get_frame(self) -> Frame:
        if self.fail_after is not None and self.frames >= self.fail_after:
            raise DeviceError("the fake tracker was unplugged")
        t = self.now()
        q_d = matrix_to_quaternion(axis_angle_matrix(self.axis, math.radians(self.angle_deg(t))))
        self.frames += 1
        tracking = [np.array([[1.0, 0, 0, 0, 0, 0, 0]]), np.array([[*q_d, 16.0, 0, 0]])]
        return ["1", "2"], [t, t], [self.frames, self.frames], tracking, [0.1, 0.1]

    def close(self) -> None:
        pass


def record_em(
    tracker: ReferenceTracker, path: str | Path, duration_s: float, rate_hz: float = 40.0,
    now: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
) -> int:
    """Record ``duration_s`` of tracking into the EM log at ``path``; returns the samples written. A tracker
    that fails mid-run ends the recording with a DeviceError, the rows so far kept."""
    t0 = now()
    n = 0
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "frame", "port", "q0", "qx", "qy", "qz", "x_mm", "y_mm", "z_mm", "quality"])
        fh.flush()
        while now() - t0 < duration_s:
            ports, _, frames, tracking, quality = tracker.get_frame()
            t = now() - t0
            for port, frame, tr, q in zip(ports, frames, tracking, quality, strict=False):
                v = np.asarray(tr, float).reshape(-1)
                if v.size != 7 or not np.all(np.isfinite(v)):
                    continue  # tool not seen in this frame
                w.writerow([f"{t:.6f}", frame, port, *(f"{x:.9f}" for x in v[:4]), *(f"{x:.4f}" for x in v[4:]),
                            f"{float(q):.4f}" if q is not None else ""])
            fh.flush()
            n += 1
            sleep(max(0.0, t0 + n / rate_hz - now()))
    return n
