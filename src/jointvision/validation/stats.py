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


def precision_by_hold(hold: np.ndarray, measured_deg: np.ndarray) -> list[dict[str, float]]:
    """Per hold (one visit of a target angle): number of readings, mean and standard deviation of the
    measured angle (deg). Two visits of one target are two rows: their difference is hysteresis, not noise."""
    h = np.asarray(hold)
    m = np.asarray(measured_deg, float)
    rows = []
    for k in dict.fromkeys(h.tolist()):
        v = m[(h == k) & np.isfinite(m)]
        rows.append({"hold": k, "n": int(v.size), "mean_deg": float(v.mean()) if v.size else math.nan,
                     "std_deg": float(v.std(ddof=1)) if v.size > 1 else math.nan})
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
    """``lag_s``: how much later the second signal shows the same motion (b(t) = sign * a(t - lag_s)).

    ``correlation``: the normalised cross-correlation at that lag (of ``sign * b``); ``sign``: +1, or -1 when
    ``signed`` let the second signal run against the first (an EM axis of unknown sign); ``second_correlation``
    and ``second_lag_s``: the best other peak (another lag that explains the signals almost as well makes the
    lag ambiguous); ``at_edge``: the best lag lies at the end of the searched range (the true lag may be
    outside it)."""

    lag_s: float
    correlation: float
    overlap_s: float
    grid_s: float
    sign: float = 1.0
    second_correlation: float = math.nan
    second_lag_s: float = math.nan
    at_edge: bool = False
    max_lag_s: float = math.nan


def estimate_lag(
    t_a: np.ndarray, a: np.ndarray, t_b: np.ndarray, b: np.ndarray, max_lag_s: float = 1.0,
    grid_s: float | None = None, signed: bool = False,
) -> LagResult:
    """Lag of b behind a by cross-correlation on a common uniform grid, refined to a fraction of a sample.

    Both signals may have their own, varying frame rates and gaps (NaN). The grid step defaults to a quarter
    of the finer signal's median frame interval. The correlation peak is refined by a parabola through its
    neighbours, then by minimising the mean squared difference of a(t - lag) and b(t) over a continuous lag.
    With ``signed`` the peak of the correlation's magnitude is taken and its sign returned: the sign of b is
    chosen at the best lag, not at zero lag (at zero lag a clock offset can make the signals anti-correlated).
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
    t_lo, t_hi = min(ta[fa].min(), tb[fb].min()), max(ta[fa].max(), tb[fb].max())
    grid_s = max(grid_s, (t_hi - t_lo) / 200_000, max_lag_s / 2_000)
    grid = np.arange(t_lo, t_hi, grid_s)
    ga = resample(ta, va, grid)
    gb = resample(tb, vb, grid)
    max_k = min(int(round(max_lag_s / grid_s)), grid.size - 8)
    if max_k < 1:
        raise MeasurementError("the recordings are too short to estimate a lag")
    ks = np.arange(-max_k, max_k + 1)
    cs = np.full(ks.size, np.nan)
    for n, k in enumerate(ks):
        x, y = (ga[: ga.size - k], gb[k:]) if k >= 0 else (ga[-k:], gb[: gb.size + k])
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.sum() < 8:
            continue
        xs, ys = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
        den = math.sqrt(float(xs @ xs) * float(ys @ ys))
        if den > 0:
            cs[n] = float(xs @ ys) / den
    if not np.isfinite(cs).any():
        raise MeasurementError("the signals do not overlap enough to estimate a lag")
    score = np.abs(cs) if signed else cs
    score = np.where(np.isfinite(score), score, -np.inf)
    best = int(np.argmax(score))
    sign = float(np.sign(cs[best])) if signed and cs[best] != 0 else 1.0
    best_c = float(sign * cs[best])
    # the best other peak: a local maximum of the score outside the main peak's lobe
    peaks = [n for n in range(1, ks.size - 1) if score[n] >= score[n - 1] and score[n] >= score[n + 1]]
    lobe_lo = best
    while lobe_lo > 0 and score[lobe_lo - 1] <= score[lobe_lo]:
        lobe_lo -= 1
    lobe_hi = best
    while lobe_hi < ks.size - 1 and score[lobe_hi + 1] <= score[lobe_hi]:
        lobe_hi += 1
    others = [n for n in peaks if n < lobe_lo or n > lobe_hi]
    for n in (0, ks.size - 1):  # the range's ends count as peaks when the score rises towards them
        if (n < lobe_lo or n > lobe_hi) and np.isfinite(score[n]):
            others.append(n)
    second = max(others, key=lambda n: score[n]) if others else None
    at_edge = best <= 1 or best >= ks.size - 2
    lag = ks[best] * grid_s
    if 0 < best < ks.size - 1 and np.isfinite(cs[best - 1]) and np.isfinite(cs[best + 1]):
        c0, c1, c2 = sign * cs[best - 1], sign * cs[best], sign * cs[best + 1]
        den = c0 - 2 * c1 + c2
        if den < 0:
            lag += 0.5 * (c0 - c2) / den * grid_s
    vb_s = sign * vb

    def msd(L: float) -> float:
        shifted = resample(ta + L, va, tb[fb])
        d = shifted - vb_s[fb]
        d = d[np.isfinite(d)]
        return float(np.mean(d**2)) if d.size > 8 else np.inf

    # the continuous lag minimising the mean squared difference, within two grid steps of the estimate
    res = minimize_scalar(msd, bounds=(lag - 2 * grid_s, lag + 2 * grid_s), method="bounded",
                          options={"xatol": grid_s * 1e-4})
    if res.success and math.isfinite(res.fun):
        lag = float(res.x)
    return LagResult(float(lag), best_c, float(hi - lo), float(grid_s), sign,
                     float(score[second]) if second is not None else math.nan,
                     float(ks[second] * grid_s) if second is not None else math.nan, bool(at_edge), float(max_lag_s))


def compare_in_time(
    t_m: np.ndarray, measured: np.ndarray, t_ref: np.ndarray, reference: np.ndarray, lag_s: float = 0.0,
    max_gap_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """The reference, shifted by -lag_s (so that it lines up with the measurement), at the measurement's
    time stamps; returns (reference_at_t_m, error, error_stats)."""
    ref_at = resample(np.asarray(t_ref, float) - lag_s, reference, t_m, max_gap_s)
    err = np.asarray(measured, float) - ref_at
    return ref_at, err, error_stats(measured, ref_at)
