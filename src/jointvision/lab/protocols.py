"""Protocols of lab runs: the discretized angles of the discrete experiment, the sweep of the continuous one,
and the plans the controller follows (targets held in turn, a trajectory, a sweep)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..files import check_number, read_csv_rows


def discretized_protocol(step_deg: float = 5.0, max_deg: float = 40.0) -> list[float]:
    """0 -> +max -> 0 -> -max -> 0 in steps: every angle reached by each motor in both regimes."""
    up = list(np.arange(step_deg, max_deg + 1e-9, step_deg))
    return up + up[-2::-1] + [0.0] + [-a for a in up] + [-a for a in up[-2::-1]] + [0.0]


def sweep_deg(t_s: float, amplitude_deg: float, period_s: float, cycles: int) -> float:
    """The continuous experiment's path: 0 -> +amplitude -> -amplitude -> 0, ``cycles`` times (a sine)."""
    if t_s <= 0 or t_s >= cycles * period_s:
        return 0.0
    return amplitude_deg * math.sin(2 * math.pi * t_s / period_s)


# ------------------------------------------------------------------------------------------------- plans
@dataclass(frozen=True)
class Plan:
    """The desired angle over time: ``segments`` of (start s, target deg, kind) where kind is ``step`` (held
    from its start) or ``ramp`` (interpolated to the next segment's target: a trajectory); ``end_s`` when the
    run ends; ``mode`` names it (``to``, ``targets``, ``trajectory``, ``discrete``, ``continuous``)."""

    mode: str
    times_s: tuple[float, ...]
    targets_deg: tuple[float, ...]
    end_s: float
    interpolate: bool = False
    sweep: tuple[float, float, int, float] | None = None  # amplitude, period, cycles, rest (continuous)

    def target_deg(self, t_s: float) -> float:
        if self.sweep is not None:
            amp, period, cycles, rest = self.sweep
            return sweep_deg(t_s - rest, amp, period, cycles)
        k = int(np.searchsorted(self.times_s, t_s, side="right")) - 1
        if k < 0:
            return self.targets_deg[0]
        if not self.interpolate or k >= len(self.times_s) - 1:
            return self.targets_deg[k]
        t0, t1 = self.times_s[k], self.times_s[k + 1]
        a0, a1 = self.targets_deg[k], self.targets_deg[k + 1]
        return a0 + (a1 - a0) * (t_s - t0) / (t1 - t0)

    def step_index(self, t_s: float) -> int:
        return max(int(np.searchsorted(self.times_s, t_s, side="right")) - 1, 0)

    @property
    def steps(self) -> list[tuple[float, float, float]]:
        """The held steps: (start s, end s, target deg); none for a trajectory or a sweep."""
        if self.interpolate or self.sweep is not None:
            return []
        ends = (*self.times_s[1:], self.end_s)
        return list(zip(self.times_s, ends, self.targets_deg, strict=True))


#: the longest trajectory a run follows (as --hold-s is capped at an hour), s
MAX_TRAJECTORY_S = 3600.0
#: the largest target angle a plan takes (a joint turns less than half a turn either way), deg
MAX_TARGET_DEG = 180.0


def targets_plan(targets_deg: Sequence[float], hold_s: float, mode: str = "targets", start_s: float = 0.0) -> Plan:
    """Each target held ``hold_s``, after ``start_s`` at 0 deg."""
    check_number(hold_s, "--hold-s", lo=0.0, lo_open=True, hi=1e5)
    for a in targets_deg:
        check_number(a, "a target angle (deg)", lo=-MAX_TARGET_DEG, hi=MAX_TARGET_DEG)
    times = [k * hold_s + start_s for k in range(len(targets_deg))]
    targets = list(targets_deg)
    if start_s > 0:
        times, targets = [0.0, *times], [0.0, *targets]
    return Plan(mode, tuple(times), tuple(float(t) for t in targets), times[-1] + hold_s)


def trajectory_plan(path: str | Path) -> Plan:
    """A trajectory file: CSV with columns ``t_s, angle_deg`` (increasing times), linearly interpolated."""
    path = Path(path)
    rows = read_csv_rows(path, "the trajectory", ["t_s", "angle_deg"])
    times, angles = [], []
    for n, row in enumerate(rows, start=2):
        try:
            t, a = float(row["t_s"]), float(row["angle_deg"])
        except (TypeError, ValueError):
            raise ConfigError(f"{path} line {n}: t_s and angle_deg must be numbers") from None
        if not (math.isfinite(t) and math.isfinite(a)) or (times and t <= times[-1]) or t < 0:
            raise ConfigError(f"{path} line {n}: times must be finite, >= 0 and increasing, angles finite")
        if t > MAX_TRAJECTORY_S:
            raise ConfigError(f"{path} line {n}: t_s {row['t_s']} is beyond {MAX_TRAJECTORY_S:g} s (an hour, as "
                              "--hold-s): split a longer run")
        if abs(a) > MAX_TARGET_DEG:
            raise ConfigError(f"{path} line {n}: angle_deg {row['angle_deg']} is outside +-{MAX_TARGET_DEG:g} deg")
        times.append(t)
        angles.append(a)
    return Plan("trajectory", tuple(times), tuple(angles), times[-1], interpolate=True)


def sweep_plan(amplitude_deg: float, period_s: float, cycles: int, rest_s: float) -> Plan:
    """The lab runs' continuous sweep: a rest at 0 deg, ``cycles`` sine cycles through +-amplitude, a rest."""
    return Plan("continuous", (0.0,), (0.0,), 2 * rest_s + cycles * period_s,
                sweep=(float(amplitude_deg), float(period_s), int(cycles), float(rest_s)))
