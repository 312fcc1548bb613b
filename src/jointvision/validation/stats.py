"""Error statistics, per-angle precision, and putting two signals on one time base with their lag."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from ..errors import MeasurementError


def error_stats(measured: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    """The reference work's error table for measured - reference (deg): absolute max and min error, mean,
    standard deviation, RMS, and the number of pairs (NaN pairs are left out)."""
    e = np.asarray(measured, float) - np.asarray(reference, float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        raise MeasurementError("no pair of measured and reference values to compare")
    return {
        "abs_max_error_deg": float(np.abs(e).max()),
        "abs_min_error_deg": float(np.abs(e).min()),
        "mean_error_deg": float(e.mean()),
        "std_error_deg": float(e.std(ddof=1)) if e.size > 1 else 0.0,
        "rms_error_deg": float(np.sqrt(np.mean(e**2))),
        "n": int(e.size),
    }


def precision_by_angle(target_deg: np.ndarray, measured_deg: np.ndarray) -> list[dict[str, float]]:
    """Per target angle: number of readings, mean and standard deviation of the measured angle (deg)."""
    t = np.asarray(target_deg, float)
    m = np.asarray(measured_deg, float)
    rows = []
    for a in np.unique(t[np.isfinite(t)]):
        v = m[(t == a) & np.isfinite(m)]
        rows.append({
            "target_deg": float(a),
            "n": int(v.size),
            "mean_deg": float(v.mean()) if v.size else math.nan,
            "std_deg": float(v.std(ddof=1)) if v.size > 1 else math.nan,
        })
    return rows


def resample(t_s: np.ndarray, y: np.ndarray, t_new_s: np.ndarray, max_gap_s: float | None = None) -> np.ndarray:
    """Linear interpolation of y(t) at t_new; NaN outside the data, in gaps longer than max_gap_s, and where
    y is NaN (flagged frames). t_s need not be uniform but must increase."""
    t = np.asarray(t_s, float)
    v = np.asarray(y, float)
    ok = np.isfinite(t) & np.isfinite(v)
    t, v = t[ok], v[ok]
    out = np.full(np.shape(t_new_s), np.nan)
    if t.size < 2:
        return out
    order = np.argsort(t)
    t, v = t[order], v[order]
    tn = np.asarray(t_new_s, float)
    inside = (tn >= t[0]) & (tn <= t[-1])
    out[inside] = np.interp(tn[inside], t, v)
    if max_gap_s is not None:
        idx = np.searchsorted(t, tn[inside])
        idx = np.clip(idx, 1, t.size - 1)
        gap = t[idx] - t[idx - 1]
        vals = out[inside]
        vals[gap > max_gap_s] = np.nan
        out[inside] = vals
    return out


@dataclass(frozen=True)
class LagResult:
    """``lag_s``: how much later the second signal shows the same motion (b(t) = a(t - lag_s))."""

    lag_s: float
    correlation: float
    overlap_s: float
    grid_s: float


def estimate_lag(
    t_a: np.ndarray, a: np.ndarray, t_b: np.ndarray, b: np.ndarray, max_lag_s: float = 1.0,
    grid_s: float | None = None,
) -> LagResult:
    """Lag of b behind a by cross-correlation on a common uniform grid, refined to a fraction of a sample.

    Both signals may have their own, varying frame rates and gaps (NaN). The grid step defaults to a quarter
    of the finer signal's median frame interval. The correlation peak is refined by a parabola through its
    neighbours, then by minimising the mean squared difference of a(t - lag) and b(t) over a continuous lag.
    """
    ta, va = np.asarray(t_a, float), np.asarray(a, float)
    tb, vb = np.asarray(t_b, float), np.asarray(b, float)
    fa, fb = np.isfinite(ta) & np.isfinite(va), np.isfinite(tb) & np.isfinite(vb)
    if fa.sum() < 4 or fb.sum() < 4:
        raise MeasurementError("each signal needs at least 4 valid samples to estimate a lag")
    lo, hi = max(ta[fa].min(), tb[fb].min()), min(ta[fa].max(), tb[fb].max())
    if hi - lo <= 2 * max_lag_s / 4 or hi <= lo:
        raise MeasurementError(f"the two signals overlap for {max(hi - lo, 0):.2f} s only: not enough to compare them")
    if grid_s is None:
        dts = [np.median(np.diff(np.sort(t[f]))) for t, f in ((ta, fa), (tb, fb))]
        grid_s = max(min(dts) / 4, 1e-4)
    # a grid of at most 200 000 points and 2 000 lags each way (the lag is refined off the grid below)
    span = float(ta[fa].max() - ta[fa].min())
    grid_s = max(grid_s, span / 200_000, max_lag_s / 2_000)
    grid = np.arange(ta[fa].min(), ta[fa].max(), grid_s)
    ga = resample(ta, va, grid)
    gb = resample(tb, vb, grid)
    max_k = min(int(round(max_lag_s / grid_s)), grid.size - 8)
    if max_k < 1:
        raise MeasurementError("the recordings are too short to estimate a lag")
    best_k, best_c, cs = 0, -np.inf, {}
    for k in range(-max_k, max_k + 1):
        x, y = (ga[: ga.size - k], gb[k:]) if k >= 0 else (ga[-k:], gb[: gb.size + k])
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.sum() < 8:
            continue
        xs, ys = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
        den = math.sqrt(float(xs @ xs) * float(ys @ ys))
        c = float(xs @ ys) / den if den > 0 else -np.inf
        cs[k] = c
        if c > best_c:
            best_k, best_c = k, c
    if not np.isfinite(best_c):
        raise MeasurementError("the signals do not overlap enough to estimate a lag")
    lag = best_k * grid_s
    if best_k - 1 in cs and best_k + 1 in cs:
        c0, c1, c2 = cs[best_k - 1], cs[best_k], cs[best_k + 1]
        den = c0 - 2 * c1 + c2
        if den < 0:
            lag += 0.5 * (c0 - c2) / den * grid_s

    def msd(L: float) -> float:
        shifted = resample(ta + L, va, tb[fb])
        d = shifted - vb[fb]
        d = d[np.isfinite(d)]
        return float(np.mean(d**2)) if d.size > 8 else np.inf

    # the continuous lag minimising the mean squared difference, within two grid steps of the estimate
    best = minimize_scalar(msd, bounds=(lag - 2 * grid_s, lag + 2 * grid_s), method="bounded",
                           options={"xatol": grid_s * 1e-4})
    if best.success and math.isfinite(best.fun):
        lag = float(best.x)
    return LagResult(float(lag), float(best_c), float(hi - lo), float(grid_s))


def compare_in_time(
    t_m: np.ndarray, measured: np.ndarray, t_ref: np.ndarray, reference: np.ndarray, lag_s: float = 0.0,
    max_gap_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """The reference, shifted by -lag_s (so that it lines up with the measurement), at the measurement's
    time stamps; returns (reference_at_t_m, error, error_stats)."""
    ref_at = resample(np.asarray(t_ref, float) - lag_s, reference, t_m, max_gap_s)
    err = np.asarray(measured, float) - ref_at
    return ref_at, err, error_stats(measured, ref_at)
