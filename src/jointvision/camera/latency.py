"""A camera's latency, from light to the host's time stamp, measured with a screen that flashes.

The screen turns bright and dark at random moments (``flash_schedule``) and says when it did (``Flip``, on the
host's monotonic clock). The camera films it; each frame's mean brightness is its level. A frame counts as
bright when its level is above the midpoint of the levels seen (``levels_threshold``), that is when more than
half of its exposure (of its rows, for a rolling shutter: weighted over the rows) came after the flip. For each
flip the first frame of the new state after it, and the frame before it, give the moment the frames' level
crossed the midpoint (interpolated linearly between the two frames' host time stamps); the flip's delay is
that moment minus the flip's time:

    delay = latency + (the level's crossing, in mid-exposure time, - the flip)

For an exposure as long as the frame period the frames sample a linear ramp of the screen's light and the
crossing falls on the flip; for a shorter one the second term lies within half a frame period less half the
exposure of the flip, and as the flips fall at random phases of the frame clock (the schedule's intervals are
random) it averages out. The latency is the mean delay (of those within a frame period of the median). What it
refers to is the mid-exposure of the frame's middle row: a frame time stamped ``t_host`` was exposed at
``t_host - latency``. Its uncertainty is the delays' scatter over the square root of their number, at most
about ``T / sqrt(12 n)`` for ``n`` flips and a frame period ``T`` (1.5 ms for 40 flips at 30 fps) where the
camera's own delay does not vary.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import MeasurementError

#: the smallest difference between the bright and the dark frames' levels (of 255) taken as a flash seen
MIN_CONTRAST = 12.0
#: the widest spread of the delays (between their quartiles) taken as one delay: this many frame periods, and at
#: least SCATTER_MIN_S
SCATTER_PERIODS = 3.0
#: the smallest share of the frames whose state follows the screen's at the delay found
MIN_AGREEMENT = 0.8
SCATTER_MIN_S = 0.05


@dataclass(frozen=True)
class Flip:
    """The screen turned bright (``bright`` True) or dark at ``t_s`` (host monotonic clock, s)."""

    t_s: float
    bright: bool


@dataclass(frozen=True)
class FlipDelay:
    """One flip and the first frame that shows it: ``frame_t_s`` its host time stamp, ``delay_s`` the level's
    crossing less the flip's time (``frame`` -1 and delay NaN when no frame showed the flip in time)."""

    flip: Flip
    frame: int
    frame_t_s: float
    delay_s: float


@dataclass(frozen=True)
class LatencyResult:
    """``latency_s``: light to host time stamp (the mean delay); ``median_delay_s``, ``p25_delay_s``,
    ``p75_delay_s``, ``min_delay_s``, ``max_delay_s``: the flips' delays; ``rise_s`` and ``fall_s``: the median
    delay of the dark-to-bright and the bright-to-dark flips alone (a camera's automatic exposure can make them
    differ); ``frame_period_s``: the median interval of the frames' time stamps; ``uncertainty_s``: the
    latency's 1-sigma from the delays' scatter; ``flashes``: flips measured; ``outliers``: of them, those more
    than a frame period from the median (not in the mean); ``missed``: flips no frame showed; ``dark_level``,
    ``bright_level``: the frames' levels (0-255)."""

    latency_s: float
    median_delay_s: float
    p25_delay_s: float
    p75_delay_s: float
    min_delay_s: float
    max_delay_s: float
    rise_s: float
    fall_s: float
    frame_period_s: float
    uncertainty_s: float
    flashes: int
    outliers: int
    missed: int
    dark_level: float
    bright_level: float
    delays: tuple[FlipDelay, ...]


def flash_schedule(count: int, min_interval_s: float = 0.5, max_interval_s: float = 0.9,
                   seed: int = 0) -> list[float]:
    """``count`` flip times (s from the start, the first after one interval), alternating bright and dark, at
    intervals drawn uniformly from [``min_interval_s``, ``max_interval_s``]: random phases against any frame
    clock."""
    if count < 1 or not (0 < min_interval_s <= max_interval_s):
        raise ValueError(f"flash_schedule: count {count} >= 1 and 0 < {min_interval_s} <= {max_interval_s} wanted")
    rng = np.random.default_rng(seed)
    return [float(t) for t in np.cumsum(rng.uniform(min_interval_s, max_interval_s, count))]


def frame_level(image: np.ndarray) -> float:
    """A frame's level: the mean of its pixels (grey, 0-255), every row and every 4th column (rows skipped would
    move the level's moment off the middle row under a rolling shutter)."""
    a = np.asarray(image)
    if a.ndim == 3:
        a = a.mean(axis=2)
    return float(a[:, ::4].mean())


def levels_threshold(levels: np.ndarray) -> tuple[float, float, float]:
    """(dark, bright, threshold): the 5th and 95th percentiles of the levels and their midpoint. Raises
    MeasurementError when they differ by less than ``MIN_CONTRAST`` (the camera did not see the flashes)."""
    finite = levels[np.isfinite(levels)]
    if finite.size < 4:
        raise MeasurementError(f"only {finite.size} frame(s) with a level: too few to see a flash")
    dark, bright = (float(v) for v in np.percentile(finite, [5, 95]))
    if bright - dark < MIN_CONTRAST:
        raise MeasurementError(
            f"the frames' brightness hardly changed (levels {dark:.0f} to {bright:.0f} of 255): the camera did not "
            "see the screen flash; point it at the screen, close, with the screen filling most of the picture")
    return dark, bright, 0.5 * (dark + bright)


def coarse_lag(frame_t_s: np.ndarray, state: np.ndarray, flips: Sequence[Flip], max_lag_s: float,
               step_s: float) -> tuple[float, float]:
    """(lag, agreement): the delay ``lag`` (s, on a grid of ``step_s`` up to ``max_lag_s``) at which the frames'
    states (bright True) agree best with the screen's state ``lag`` earlier, and the share of frames that
    agree then. The flips' random intervals make every other lag agree about half of the time."""
    ft = np.array([f.t_s for f in flips])
    fb = np.array([f.bright for f in flips])
    lags = np.arange(0.0, max_lag_s + step_s / 2, step_s)
    idx = np.searchsorted(ft, frame_t_s[None, :] - lags[:, None], side="right") - 1
    screen = np.where(idx >= 0, fb[np.maximum(idx, 0)], False)
    busy = (frame_t_s >= ft[0]) & (frame_t_s <= ft[-1] + max_lag_s)  # the frames while the screen flashed
    agree = (screen == state[None, :])[:, busy].mean(axis=1)
    best = int(np.argmax(agree))
    return float(lags[best]), float(agree[best])


def measure_latency(frame_t_s: Sequence[float], levels: Sequence[float], flips: Sequence[Flip],
                    max_lag_s: float = 2.0) -> LatencyResult:
    """The camera's latency from its frames' host time stamps ``frame_t_s`` (s, increasing), their levels
    (``frame_level``) and the screen's ``flips`` (host clock). The delay is first found to a quarter of a frame
    period by the lag (up to ``max_lag_s``) at which the frames' states follow the screen's best
    (``coarse_lag``); each flip is then matched to the first frame of its new state within half the shortest
    interval between flips of that lag; a flip no frame shows then is missed.

    Raises MeasurementError when fewer than 3 flips were seen or the frames do not follow the screen."""
    t = np.asarray(frame_t_s, dtype=np.float64)
    lv = np.asarray(levels, dtype=np.float64)
    if t.shape != lv.shape or t.ndim != 1:
        raise ValueError("frame_t_s and levels must be 1-D and of one length")
    if t.size < 4:
        raise MeasurementError(f"only {t.size} frame(s): too few to see a flash")
    if np.any(np.diff(t) <= 0):
        raise ValueError("frame_t_s must increase")
    flips = sorted(flips, key=lambda f: f.t_s)
    if len(flips) < 3:
        raise MeasurementError(f"only {len(flips)} flash(es) shown: too few to measure a latency")
    dark, bright, thr = levels_threshold(lv)
    state = lv > thr
    period = float(np.median(np.diff(t)))
    lag, agreement = coarse_lag(t, state, flips, max_lag_s, period / 4)
    if agreement < MIN_AGREEMENT:
        raise MeasurementError(
            f"the frames do not follow the flashes (at best {100 * agreement:.0f} % of them agree with the screen, "
            f"at a delay of {1e3 * lag:.0f} ms): the camera does not see the screen well, or its delay is longer "
            f"than {max_lag_s:g} s")
    half = 0.5 * float(np.diff([f.t_s for f in flips]).min())
    out: list[FlipDelay] = []
    for f in flips:
        k = int(np.searchsorted(t, f.t_s + lag - half, side="right"))
        hit = -1
        while k < t.size and t[k] < f.t_s + lag + half:
            if np.isfinite(lv[k]) and state[k] == f.bright:
                hit = k
                break
            k += 1
        if hit < 0:
            out.append(FlipDelay(f, -1, math.nan, math.nan))
        elif hit > 0 and np.isfinite(lv[hit - 1]) and state[hit - 1] != f.bright:
            cross = t[hit - 1] + (thr - lv[hit - 1]) / (lv[hit] - lv[hit - 1]) * (t[hit] - t[hit - 1])
            out.append(FlipDelay(f, hit, float(t[hit]), float(cross - f.t_s)))
        else:  # no frame just before it: the crossing taken half a period before the frame
            out.append(FlipDelay(f, hit, float(t[hit]), float(t[hit] - period / 2 - f.t_s)))
    seen = [d for d in out if d.frame >= 0]
    if len(seen) < 3:
        raise MeasurementError(f"only {len(seen)} of {len(flips)} flashes were seen: the camera does not see the "
                               "screen well")
    d = np.array([x.delay_s for x in seen])

    def median_of(bright_flips: bool) -> float:
        sel = [x.delay_s for x in seen if x.flip.bright == bright_flips]
        return float(np.median(sel)) if sel else math.nan

    median = float(np.median(d))
    p25, p75 = (float(v) for v in np.percentile(d, [25, 75]))
    if p75 - p25 > max(SCATTER_PERIODS * period, SCATTER_MIN_S):
        raise MeasurementError(
            f"the flashes' delays scatter over {1e3 * (p75 - p25):.0f} ms (quartiles), {(p75 - p25) / period:.1f} "
            "frame periods: the camera's delay varies that much, or it does not see the flashes well")
    kept = d[np.abs(d - median) <= period]  # a frame dropped or late by a period or more is not the camera's delay
    uncertainty = float(np.std(kept)) / math.sqrt(len(kept))
    return LatencyResult(
        latency_s=float(kept.mean()), median_delay_s=median, p25_delay_s=p25, p75_delay_s=p75,
        min_delay_s=float(d.min()), max_delay_s=float(d.max()), rise_s=median_of(True), fall_s=median_of(False),
        frame_period_s=period, uncertainty_s=uncertainty, flashes=len(seen), outliers=len(d) - len(kept),
        missed=len(out) - len(seen),
        dark_level=dark, bright_level=bright, delays=tuple(out),
    )
