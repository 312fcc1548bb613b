"""What the stream and the logs carry for one frame: a JSON object shaped like ROS ``sensor_msgs/JointState``.

    {"header": {"stamp": {"sec": 1765672000, "nanosec": 123456789}, "frame_id": "camera_optical_frame"},
     "stamp": 1765672000.123457, "seq": 41, "frame": 41, "t_s": 1.366667,
     "name": ["joint"], "position": [0.1234], "velocity": [0.51], "effort": [],
     "sigma": [0.0021], "valid": true, "status": "ok", "flags": [],
     "angle_deg": 7.07, "sigma_deg": 0.12, "rate_deg_s": 29.2, "latency_ms": 8.1, "sent_time_s": ...}

``position`` is in rad and ``velocity`` in rad/s (as JointState demands), ``sigma`` the 1-sigma of the position
in rad; ``null`` where the frame gave no angle (``valid`` false, ``status`` and ``flags`` say why). ``stamp`` (and
``header.stamp``) is the frame's own time on the session clock (``SessionClock``, Unix time, s): a live camera's
exposure (its arrival less its measured latency), a video's presentation time, a simulated frame's time; ``t_s``
the source's time stamp as in the CSV. The velocity is on the same time base. Processing time has fields of its
own:
``processed_time_s`` when the angle was ready, ``sent_time_s`` when the message left (wall clock, Unix s), for
measuring the estimator's and the transport's latency.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from ..io.sinks import TrackRow
from ..joint.status import Status

#: a velocity from two frames further apart than this is not given (s)
MAX_RATE_GAP_S = 0.5
#: the camera's frame: OpenCV's (x right, y down, z forward), an optical frame in ROS's naming (REP 103)
CAMERA_FRAME = "camera_optical_frame"


def _finite(value: float | None) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


def flags_of(row: TrackRow) -> list[str]:
    """What a consumer should know about a row besides its angle: the status when it is not ``ok``, the filter's
    state when not ``accepted``, weak marker edges."""
    flags = []
    if row.status != Status.OK:
        flags.append(str(row.status))
    if row.filter and row.filter != "accepted":
        flags.append(row.filter)
    if row.status_raw and row.status_raw not in (Status.OK, str(row.status)):
        flags.append(f"raw:{row.status_raw}")
    if row.edge_quality and row.edge_quality != "ok":
        flags += row.edge_quality.split()
    return list(dict.fromkeys(flags))


class SessionClock:
    """The time stamps of a session's live outputs: each frame's own time as Unix time (s), one clock for every
    sink.

    - a live camera (``live``): its exposure (``TrackRow.capture_time_s``, host monotonic: the arrival less the
      camera's measured latency, ``Frame.latency_s``; the arrival when none was measured) on the wall clock;
    - a video, an image folder, the simulator: the frame's own time ``t_s`` from the moment the session's first
      frame was read, so that a log lasts as long as its source, however fast or slow it was processed.

    ``wall`` and ``mono`` are the clocks (injectable); their offset is read once."""

    def __init__(self, live: bool = False, wall: Callable[[], float] = time.time,
                 mono: Callable[[], float] = time.monotonic) -> None:
        self.live = live
        self.wall = wall
        self.offset_s = wall() - mono()
        self._epoch_s: float | None = None  # files and the simulator: the Unix time of t_s = 0
        self._lock = threading.Lock()

    def unix(self, mono_s: float) -> float:
        """A host monotonic time (``Frame.arrival_s``, ``TrackRow.ready_time_s``) as Unix time (now if unknown)."""
        return mono_s + self.offset_s if math.isfinite(mono_s) else self.wall()

    def stamp(self, row: TrackRow) -> float:
        """The frame's own time on the session clock, Unix s."""
        if self.live and math.isfinite(row.capture_time_s):
            return self.unix(row.capture_time_s)
        if not math.isfinite(row.t_s):
            return self.unix(row.capture_time_s)
        with self._lock:
            if self._epoch_s is None:
                self._epoch_s = self.unix(row.capture_time_s) - row.t_s
            return self._epoch_s + row.t_s


class JointStateFormatter:
    """Rows as JointState-shaped dicts; without a filter the velocity is the difference to the previous frame
    with an angle (within ``MAX_RATE_GAP_S``)."""

    def __init__(self, joint_name: str = "joint", frame_id: str = CAMERA_FRAME,
                 clock: SessionClock | None = None) -> None:
        self.joint_name = joint_name
        self.frame_id = frame_id
        self.clock = clock or SessionClock()
        self.seq = 0
        self._last: tuple[float, float] | None = None  # (stamp, angle_deg) of the last frame with an angle

    def velocity_deg_s(self, row: TrackRow, stamp: float) -> float | None:
        """The filter's rate, or the difference to the last frame with an angle over their stamps' difference."""
        if math.isfinite(row.rate_deg_s):
            return row.rate_deg_s
        if not row.has_angle:
            return None
        rate = None
        if self._last is not None and 0 < stamp - self._last[0] <= MAX_RATE_GAP_S:
            rate = (row.angle_deg - self._last[1]) / (stamp - self._last[0])
        self._last = (stamp, row.angle_deg)
        return rate

    def message(self, row: TrackRow) -> dict:
        stamp = self.clock.stamp(row)
        sec = math.floor(stamp)
        angle = row.angle_deg if row.has_angle else None
        rate = self.velocity_deg_s(row, stamp)
        sigma = _finite(row.sigma_deg) if angle is not None else None
        msg = {
            "header": {"stamp": {"sec": int(sec), "nanosec": min(int(round((stamp - sec) * 1e9)), 999_999_999)},
                       "frame_id": self.frame_id},
            "stamp": stamp,
            "seq": self.seq,
            "frame": row.frame,
            "t_s": row.t_s,
            "name": [self.joint_name],
            "position": [math.radians(angle) if angle is not None else None],
            "velocity": [math.radians(rate) if rate is not None else None],
            "effort": [],
            "sigma": [math.radians(sigma) if sigma is not None else None],
            "valid": angle is not None,
            "status": str(row.status),
            "flags": flags_of(row),
            "angle_deg": angle,
            "sigma_deg": sigma,
            "rate_deg_s": rate,
            "latency_ms": _finite(row.latency_ms),
            "processed_time_s": self.clock.unix(row.ready_time_s) if math.isfinite(row.ready_time_s) else None,
        }
        self.seq += 1
        return msg
