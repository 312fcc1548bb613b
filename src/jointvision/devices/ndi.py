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
from ..geometry import axis_angle_matrix, matrix_to_quaternion, rotvec_to_matrix
from ..validation.em import read_em_csv

Frame = tuple[list[Any], list[float], list[int], list[np.ndarray], list[float]]


class ReferenceTracker(Protocol):
    """What scikit-surgerynditracker's NDITracker offers with "use quaternions": get_frame() returns
    (port_handles, timestamps, framenumbers, tracking [q0, qx, qy, qz, x, y, z] per tool, quality)."""

    def get_frame(self) -> Frame: ...

    def close(self) -> None: ...


class AuroraTracker:
    """An NDI Aurora through scikit-surgerynditracker (install with ``pip install 'jointvision[hardware]'``);
    ``rate_hz``: its frame rate (the library does not report it: 40 Hz, the Aurora's, unless given), at which
    the recorder reads it and which turns its frame numbers into time."""

    def __init__(self, serial_port: str | None = None, rate_hz: float = 40.0) -> None:
        self.rate_hz = float(rate_hz)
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


#: the Aurora's measurement rate, frames per second (its frame numbers count these)
AURORA_FRAME_RATE_HZ = 40.0
EM_COLUMNS = ["t_s", "frame", "port", "q0", "qx", "qy", "qz", "x_mm", "y_mm", "z_mm", "quality", "read_time_s",
              "tracker_time_s"]


class FrameClock:
    """Device frame numbers on the host clock: ``t = offset + frame / rate_hz``. A sample is measured before
    it is read, so the offset is the smallest ``read_time - frame / rate_hz`` seen so far (the read that was
    least delayed); stamping each sample with its read time instead adds the read's delay and its jitter."""

    def __init__(self, rate_hz: float = AURORA_FRAME_RATE_HZ) -> None:
        self.rate_hz = float(rate_hz)
        self.offset_s = math.inf
        self._reads: list[tuple[float, float]] = []  # (read time, read time - frame / rate)

    def stamp(self, frame: float, read_time_s: float) -> float:
        off = read_time_s - frame / self.rate_hz
        self._reads.append((read_time_s, off))
        self.offset_s = min(self.offset_s, off)
        return self.offset_s + frame / self.rate_hz

    def drift_ppm(self, window_s: float = 2.0) -> float:
        """How fast the device's frame counter drifts against the host clock, ppm (host s per frame-counter s,
        less 1): the change of the least-delayed offset between the first and the last ``window_s`` of reads
        (at least 4 s apart; NaN before). Positive: the frames come slower than ``rate_hz`` says, and the time
        stamps fall behind by that much."""
        if len(self._reads) < 4 or self._reads[-1][0] - self._reads[0][0] < 2 * window_s:
            return math.nan
        t = np.array([r[0] for r in self._reads])
        off = np.array([r[1] for r in self._reads])
        first, last = t < t[0] + window_s, t > t[-1] - window_s
        i, j = np.flatnonzero(first)[np.argmin(off[first])], np.flatnonzero(last)[np.argmin(off[last])]
        return float((off[j] - off[i]) / (t[j] - t[i]) * 1e6) if t[j] > t[i] else math.nan


class SimulatedTracker:
    """A simulated Aurora on the host clock ``now``: it measures a frame every 1 / ``rate_hz`` s from its start
    (frame numbers counting them), each with the distal tool turned by ``angle_deg(t)`` (t: when it was
    measured, plus ``delay_s``) about ``axis`` with ``noise_deg`` RMS, and delivers it ``latency_s(k)`` later;
    ``get_frame`` waits (``sleep``) for the next one; a frame nobody read before the next was measured is gone,
    as on the device, unless ``catch_up`` (every frame in turn: for a run in simulated time, where
    ``next_ready_s`` tells when the next is ready). ``fail_after`` frames, or from ``fail_at_s`` on, it raises
    DeviceError as an unplugged cable does; from ``freeze_at_s`` on it delivers its last frame again (frozen:
    the frame number stops advancing)."""

    def __init__(self, angle_deg: Callable[[float], float], axis: Sequence[float] = (0.0, 1.0, 0.0),
                 now: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 rate_hz: float = AURORA_FRAME_RATE_HZ, noise_deg: float = 0.0, seed: int = 0,
                 latency_s: Callable[[int], float] | None = None, delay_s: float = 0.0,
                 fail_after: int | None = None, fail_at_s: float | None = None, first_frame: int = 1000,
                 catch_up: bool = False, freeze_at_s: float | None = None) -> None:
        self.freeze_at_s = freeze_at_s
        self._last: Frame | None = None
        self.angle_deg, self.axis = angle_deg, np.asarray(axis, float)
        self.now, self.sleep, self.rate_hz = now, sleep, float(rate_hz)
        self.noise_deg, self.rng = float(noise_deg), np.random.default_rng(seed)
        self.latency_s = latency_s or (lambda k: 0.002)
        self.delay_s, self.fail_after, self.fail_at_s = float(delay_s), fail_after, fail_at_s
        self.t0: float | None = None  # the device starts measuring when it is first read
        self.first_frame = int(first_frame)
        self.k = 0  # frames delivered
        self.measured_at: list[float] = []
        self.catch_up = catch_up

    def _start(self) -> float:
        if self.t0 is None:
            self.t0 = self.now()
        return self.t0

    def next_ready_s(self) -> float:
        """When the next frame can be read (with ``catch_up``)."""
        return self._start() + self.k / self.rate_hz + self.latency_s(self.k)

    def get_frame(self) -> Frame:
        if (self.fail_after is not None and self.k >= self.fail_after) or (
                self.fail_at_s is not None and self.now() >= self.fail_at_s):
            raise DeviceError("the EM tracker was unplugged")
        if self.freeze_at_s is not None and self.now() >= self.freeze_at_s and self._last is not None:
            t0 = self._start()  # frozen: the last frame again, at the device's pace
            ready = t0 + self.k / self.rate_hz + self.latency_s(self.k)
            if ready > self.now():
                self.sleep(ready - self.now())
            self.k += 1
            return self._last
        # the newest frame measured by now (frames nobody read in time are gone, as on the device)
        t0 = self._start()
        k = self.k if self.catch_up else max(self.k, int(math.floor((self.now() - t0) * self.rate_hz)))
        t_meas = t0 + k / self.rate_hz
        ready = t_meas + self.latency_s(k)
        if ready > self.now():
            self.sleep(ready - self.now())
        self.k = k + 1
        self.measured_at.append(t_meas)
        rv = self.rng.normal(0.0, math.radians(self.noise_deg) / math.sqrt(3.0), 3) if self.noise_deg else np.zeros(3)

        R = axis_angle_matrix(self.axis, math.radians(self.angle_deg(t_meas - self.delay_s))) @ rotvec_to_matrix(rv)
        q_d = matrix_to_quaternion(R)
        tracking = [np.array([[1.0, 0, 0, 0, 0, 0, 0]]), np.array([[*q_d, 16.0, 0, 0]])]
        frame = self.first_frame + k
        stamp = self.now() + 1.7e9  # the library stamps with the wall clock when it reads
        self._last = (["1", "2"], [stamp, stamp], [frame, frame], tracking, [0.1, 0.1])
        return self._last

    def close(self) -> None:
        pass


class ReplayTracker:
    """Replays an EM log (this package's format) as a tracker: one frame per recorded sample, in order, with
    its frame number and tools; with ``now`` and ``sleep`` the frames come at their recorded pace (from the
    first call on), without them as fast as they are read. After the last frame it raises DeviceError (the
    recording ends as an unplugged device does)."""

    def __init__(self, path: str | Path, now: Callable[[], float] | None = None,
                 sleep: Callable[[float], None] = time.sleep) -> None:

        self.rec = read_em_csv(path)
        self.now, self.sleep = now, sleep
        self.k = 0
        self.t0: float | None = None

    def get_frame(self) -> Frame:
        rec = self.rec
        if self.k >= rec.t_s.size:
            raise DeviceError("the EM recording being replayed has ended")
        if self.now is not None:
            if self.t0 is None:
                self.t0 = self.now() - (rec.t_s[self.k] - rec.t_s[0])
            wait = self.t0 + (rec.t_s[self.k] - rec.t_s[0]) - self.now()
            if wait > 0:
                self.sleep(wait)
        k = self.k
        self.k += 1
        ports, tracking, quality = [], [], []
        for name, tool in rec.tools.items():
            ports.append(name)
            tracking.append(np.array([[*tool.quaternion[k], *tool.position_mm[k]]]))
            quality.append(float(tool.quality[k]))
        frame = int(rec.frame[k]) if np.isfinite(rec.frame[k]) else k
        return ports, [float(rec.t_s[k])] * len(ports), [frame] * len(ports), tracking, quality

    def close(self) -> None:
        pass


class EmLog:
    """The EM log written as it goes: one row per tool and sample, flushed per sample, so that a crash loses at
    most the sample being written. ``t_s`` is the sample's time on the session's host clock from the device's
    frame number (``FrameClock``); ``read_time_s`` when it was read (same clock) and ``tracker_time_s`` the
    time stamp the tracker's library gave it."""

    def __init__(self, path: str | Path, rate_hz: float = AURORA_FRAME_RATE_HZ) -> None:
        self.path = Path(path)
        self._fh = self.path.open("w", newline="", encoding="utf-8")
        self._w = csv.writer(self._fh)
        self._w.writerow(EM_COLUMNS)
        self._fh.flush()
        self.clock = FrameClock(rate_hz)
        self.samples = 0

    def write(self, frame_data: Frame, read_time_s: float) -> int:
        """Write one tracker frame; returns the rows written (tools seen)."""
        ports, stamps, frames, tracking, quality = frame_data
        n = 0
        for port, stamp, frame, tr, q in zip(ports, stamps, frames, tracking, quality, strict=False):
            v = np.asarray(tr, float).reshape(-1)
            if v.size != 7 or not np.all(np.isfinite(v)):
                continue  # tool not seen in this frame
            fr = float(frame) if frame is not None and math.isfinite(float(frame)) else float(self.samples)
            t = self.clock.stamp(fr, read_time_s)
            self._w.writerow([f"{t:.6f}", int(fr), port, *(f"{x:.9f}" for x in v[:4]), *(f"{x:.4f}" for x in v[4:]),
                              f"{float(q):.4f}" if q is not None else "", f"{read_time_s:.6f}",
                              f"{float(stamp):.6f}" if stamp is not None else ""])
            n += 1
        self._fh.flush()
        self.samples += 1
        return n

    def close(self) -> None:
        self._fh.close()


def record_em(
    tracker: ReferenceTracker, path: str | Path, duration_s: float, rate_hz: float = 40.0,
    now: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
    stop: Callable[[], bool] | None = None, frame_rate_hz: float = AURORA_FRAME_RATE_HZ,
) -> int:
    """Record ``duration_s`` of tracking (or until ``stop()``) into the EM log at ``path``, stamped on the clock
    ``now`` from the device's frame numbers; returns the samples written. A tracker that fails mid-run ends
    the recording with a DeviceError, the rows so far kept."""
    t0 = now()
    n = 0
    log = EmLog(path, frame_rate_hz)
    try:
        while now() - t0 < duration_s and not (stop is not None and stop()):
            data = tracker.get_frame()
            log.write(data, now())
            n += 1
            sleep(max(0.0, t0 + n / rate_hz - now()))
    finally:
        log.close()
    return n
