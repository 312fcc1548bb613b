"""The step response of a control run: rise time, overshoot, settling and steady-state error per held step,
the control log read back, and its plots."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..files import read_csv_rows

#: the columns of the control log (control.csv)
CONTROL_COLUMNS = ["t_s", "target_deg", "angle_deg", "angle_raw_deg", "true_angle_deg", "servo1_deg", "servo2_deg",
                   "mode", "status"]


#: the settling band of the step-response metrics, deg
SETTLE_BAND_DEG = 0.5


@dataclass(frozen=True)
class StepMetrics:
    """One held step: rise time (10 -> 90 % of the step, s), overshoot past the final value (the mean over the
    last ``tail_s`` of the hold: a steady offset is no overshoot; deg, >= 0; NaN for a step of no size), settling
    time (from the step until the angle stays within ``SETTLE_BAND_DEG`` of the target, s; NaN if it never
    does) and the steady-state error (mean of angle - target over the last ``tail_s`` of the hold, deg)."""

    step: int
    t_start_s: float
    from_deg: float
    target_deg: float
    rise_s: float
    overshoot_deg: float
    settling_s: float
    steady_error_deg: float
    max_hold_move_deg: float

    def as_row(self) -> dict[str, object]:
        return dict(vars(self))


def step_metrics(t_s: np.ndarray, angle_deg: np.ndarray, steps: Sequence[tuple[float, float, float]],
                 tail_s: float = 0.5, band_deg: float = SETTLE_BAND_DEG) -> list[StepMetrics]:
    """The metrics of each step of ``steps`` ((start s, end s, target deg), times on ``t_s``'s clock) from the
    angle recorded ``angle_deg`` (NaN where unknown)."""
    t_s, angle_deg = np.asarray(t_s, float), np.asarray(angle_deg, float)
    out = []
    prev = 0.0
    for k, (a, b, target) in enumerate(steps):
        m = (t_s >= a) & (t_s < b) & np.isfinite(angle_deg)
        if m.sum() < 2:
            prev = target
            continue
        t, y = t_s[m] - a, angle_deg[m]
        size = target - prev
        nan = float("nan")
        tail = t >= (b - a) - tail_s
        final = float(np.mean(y[tail])) if tail.any() else float(y[-1])
        if abs(size) > 1e-9:
            frac = (y - prev) / size
            i10, i90 = np.flatnonzero(frac >= 0.1), np.flatnonzero(frac >= 0.9)
            rise = float(t[i90[0]] - t[i10[0]]) if len(i10) and len(i90) else nan
            overshoot = max(float(np.max((y - final) * np.sign(size))), 0.0)
        else:
            rise, overshoot = nan, nan
        outside = np.flatnonzero(np.abs(y - target) > band_deg)
        if not len(outside):
            settling = 0.0
        elif outside[-1] == len(y) - 1:
            settling = nan
        else:
            settling = float(t[outside[-1] + 1])
        steady = float(np.mean(y[tail] - target)) if tail.any() else nan
        settled = t >= settling if math.isfinite(settling) else np.zeros_like(t, bool)
        hold_move = float(np.ptp(y[settled])) if settled.sum() > 1 else nan
        out.append(StepMetrics(k, a, prev, target, rise, overshoot, settling, steady, hold_move))
        prev = target
    return out


def tracking_errors(t_s: np.ndarray, angle_deg: np.ndarray, target_deg: np.ndarray,
                    steps: Sequence[tuple[float, float, float]], metrics: Sequence[StepMetrics]) -> dict[str, float]:
    """The RMS of angle - target (deg) over the run (``tracking_rms_deg``), and split: while the joint moves to
    a new target (``tracking_rms_steps_deg``: from each step's start until it settled, the whole step if it never
    did) and while it holds it (``tracking_rms_holds_deg``: from settling to the step's end); NaN where a part
    has no sample (a trajectory or sweep has no steps: both NaN)."""
    t_s, e = np.asarray(t_s, float), np.asarray(angle_deg, float) - np.asarray(target_deg, float)
    ok = np.isfinite(e)
    settled = {m.t_start_s: m.settling_s for m in metrics}
    moving, holding = np.zeros(t_s.shape, bool), np.zeros(t_s.shape, bool)
    for a, b, _ in steps:
        s = settled.get(a, math.nan)
        split = a + s if math.isfinite(s) else b
        moving |= (t_s >= a) & (t_s < split)
        holding |= (t_s >= split) & (t_s < b)

    def rms(m: np.ndarray) -> float:
        m = m & ok
        return float(np.sqrt(np.mean(e[m] ** 2))) if m.any() else math.nan

    return {"tracking_rms_deg": rms(np.ones(t_s.shape, bool)), "tracking_rms_steps_deg": rms(moving),
            "tracking_rms_holds_deg": rms(holding)}


def read_control_csv(path: str | Path) -> dict[str, np.ndarray]:
    """The numeric columns of a ``control.csv`` (empty cells NaN) and ``status``."""
    rows = read_csv_rows(Path(path), "the control log", CONTROL_COLUMNS)

    def num(v: str) -> float:
        try:
            return float(v) if v != "" else float("nan")
        except ValueError:
            return float("nan")

    cols: dict[str, np.ndarray] = {c: np.array([num(r[c]) for r in rows]) for c in CONTROL_COLUMNS
                                   if c not in ("mode", "status")}
    cols["status"] = np.array([r["status"] for r in rows])
    cols["mode"] = np.array([r["mode"] for r in rows])
    return cols


def plot_control(cols: dict[str, np.ndarray], title: str = "") -> Any:
    """The figure of a run: target, vision (filtered and raw) and true angle over time; the error below; the
    servo commands at the bottom."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = cols["t_s"]
    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True, height_ratios=[3, 1.5, 1.5])
    from .report import flagged_spans

    held = np.char.startswith(cols["status"].astype(str), "hold")
    for k, (a, b) in enumerate(flagged_spans(t, held)):  # ticks without usable vision: shaded, on every panel
        for axis in ax:
            axis.axvspan(a, b, color="C3", alpha=0.12, lw=0,
                         label="held (no usable vision)" if k == 0 and axis is ax[0] else None)
    ax[0].plot(t, cols["angle_raw_deg"], ".", ms=2, color="0.6", zorder=2, label="vision, per frame")
    ax[0].plot(t, cols["angle_deg"], lw=1.2, color="C0", zorder=2, label="vision, filtered")
    if np.isfinite(cols["true_angle_deg"]).any():
        ax[0].plot(t, cols["true_angle_deg"], lw=1, color="C2", zorder=3, label="true angle (simulator)")
    ax[0].plot(t, cols["target_deg"], "k--", lw=1, zorder=4, label="target")
    ax[0].set_ylabel("joint angle (deg)")
    ax[0].legend(fontsize=8)
    ref = cols["true_angle_deg"] if np.isfinite(cols["true_angle_deg"]).any() else cols["angle_deg"]
    ax[1].plot(t, ref - cols["target_deg"], lw=1,
               label=("true" if np.isfinite(cols["true_angle_deg"]).any() else "filtered vision") + " - target")
    ax[1].axhline(SETTLE_BAND_DEG, color="0.7", lw=0.8, label=f"settling band +-{SETTLE_BAND_DEG:g} deg")
    ax[1].axhline(-SETTLE_BAND_DEG, color="0.7", lw=0.8)
    ax[1].legend(fontsize=7, loc="upper right")
    ax[1].set_ylim(-3, 3)
    ax[1].set_ylabel("angle - target (deg)")
    ax[2].plot(t, cols["servo1_deg"], lw=1, label="servo 1")
    ax[2].plot(t, cols["servo2_deg"], lw=1, label="servo 2")
    ax[2].set_ylabel("servo (deg)")
    ax[2].set_xlabel("t (s, session clock)")
    ax[2].legend(fontsize=8)
    if title:
        ax[0].set_title(title)
    fig.tight_layout()
    return fig
