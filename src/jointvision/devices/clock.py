"""The one clock of a session: every recorder (camera frames, EM samples, servo commands, the protocol's
holds) stamps with the same monotonic host clock, injected as ``now: Callable[[], float]``; the wall time is
recorded once, at the start, so that the session can be placed in the calendar."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class HostClock:
    """Seconds since the session started on the host's monotonic clock (``monotonic``), and the wall time at
    that moment (``wall_start_s``, s since the epoch, from ``wall``). ``now`` is what every recorder is given;
    ``sleep`` waits on the same clock."""

    monotonic: Callable[[], float] = time.monotonic
    wall: Callable[[], float] = time.time
    sleeper: Callable[[float], None] = time.sleep
    start_s: float = field(init=False)
    wall_start_s: float = field(init=False)

    def __post_init__(self) -> None:
        self.start_s = self.monotonic()
        self.wall_start_s = self.wall()

    def now(self) -> float:
        """Seconds since the start of the session."""
        return self.monotonic() - self.start_s

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self.sleeper(seconds)

    def wall_start_iso(self) -> str:
        """The session's start as an ISO 8601 UTC time."""
        return iso_utc(self.wall_start_s)


def iso_utc(wall_s: float) -> str:
    """A wall time (s since the epoch) as ISO 8601 UTC with milliseconds."""
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(wall_s)) + f".{int(wall_s % 1 * 1000):03d}Z"


class ManualClock:
    """A clock that only moves when told (``sleep`` advances it): timing logic tested without waiting, and the
    simulated lab run in simulated time (``virtual``: devices are polled in turn, not read on threads). The wall
    time at its creation (``wall``) is the session's start in the calendar, as for ``HostClock``."""

    virtual = True

    def __init__(self, start_s: float = 0.0, wall: Callable[[], float] = time.time) -> None:
        self.t = float(start_s)
        self.wall_start_s = float(wall())

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(float(seconds), 0.0)

    def wall_start_iso(self) -> str:
        """The session's start as an ISO 8601 UTC time (the wall time when the clock was made)."""
        return iso_utc(self.wall_start_s)
