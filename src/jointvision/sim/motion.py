"""The simulated instrument's motion: held angles (a sweep) or a smooth trajectory, frame by frame."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..files import check_integer, check_number


def held_angles(angles_deg: Sequence[float], frames_per_angle: int) -> np.ndarray:
    """Sweep of held angles: each angle repeated frames_per_angle times."""
    return np.repeat(np.asarray(angles_deg, dtype=np.float64), int(frames_per_angle))


def smooth_trajectory(
    duration_s: float, fps: float, amplitude_deg: float = 40.0, period_s: float = 4.0
) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, angle_deg) of a sinusoidal joint motion sampled at fps."""
    t = np.arange(int(round(duration_s * fps))) / fps
    return t, amplitude_deg * np.sin(2.0 * np.pi * t / period_s)


#: the motions of the ``sim`` source
MOTIONS = ("smooth", "sweep")
#: longest simulated motion, s (an hour of frames at 30 fps)
MAX_SIM_DURATION_S = 3600.0


@dataclass(frozen=True)
class Motion:
    """A sequence for the ``sim`` source: held angles (a sweep) or a smooth trajectory."""

    kind: str = "smooth"  # "smooth" or "sweep"
    fps: float = 30.0
    duration_s: float = 8.0
    amplitude_deg: float = 40.0
    period_s: float = 4.0
    step_deg: float = 10.0
    frames_per_angle: int = 5

    def __post_init__(self) -> None:
        if self.kind not in MOTIONS:
            raise ConfigError(f"the simulated motion must be one of {', '.join(MOTIONS)}, got {self.kind!r}")
        check_number(self.fps, "simulated frame rate", lo=0.0, lo_open=True, hi=1000.0)
        check_number(self.duration_s, "--sim-duration-s", lo=0.0, lo_open=True, hi=MAX_SIM_DURATION_S)
        check_number(self.amplitude_deg, "simulated amplitude (deg)", lo=0.0, hi=170.0)
        check_number(self.period_s, "simulated period (s)", lo=0.0, lo_open=True, hi=3600.0)
        check_number(self.step_deg, "simulated angle step (deg)", lo=0.0, lo_open=True, hi=180.0)
        check_integer(self.frames_per_angle, "simulated frames per angle", lo=1, hi=10_000)

    def angles(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_s, angle_deg) of every frame."""
        if self.kind == "sweep":
            targets = np.arange(-self.amplitude_deg, self.amplitude_deg + 1e-9, self.step_deg)
            a = held_angles(targets, self.frames_per_angle)
            return np.arange(a.size) / self.fps, a
        return smooth_trajectory(self.duration_s, self.fps, self.amplitude_deg, self.period_s)

    def rates_deg_s(self) -> np.ndarray:
        """The joint's angular rate at every frame, deg/s (a sweep holds its angles: 0)."""
        t_s, _ = self.angles()
        if self.kind == "sweep":
            return np.zeros_like(t_s)
        w = 2.0 * np.pi / self.period_s
        return self.amplitude_deg * w * np.cos(w * t_s)
