"""Filtering the joint angle over time: a Kalman filter that uses each frame's uncertainty and its true time
stamp, a One-Euro filter, and offline smoothers for recordings.

``AngleKalman`` is an interacting-multiple-model (IMM) filter of two Kalman filters on (angle, rate): a joint
that is held still (constant angle, small random drift) and a joint that moves (constant rate with large random
accelerations). Held still, it averages like a long window; moving, it follows without lag; the switch is made
by how well each explains the measurements. Measurements far outside the predicted spread are rejected as
outliers; between measurements it coasts with a growing uncertainty and reports ``stale`` after ``stale_s``.
All angles in degrees, times in seconds. Pure Python floats: a frame costs a few tens of microseconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError


@dataclass(frozen=True)
class FilterSettings:
    """Tuning of ``AngleKalman`` (deg, s).

    still_q : random drift of a still joint, deg^2/s (a random walk of the angle)
    moving_q : random acceleration of a moving joint, deg^2/s^3 (white-noise acceleration)
    p_stay : probability per second-step (at 30 fps) that the joint keeps being still or moving
    gate : innovations beyond this many standard deviations are outliers
    stale_s : time without an accepted measurement after which the output is ``stale``
    min_sigma_deg : the smallest measurement uncertainty believed
    """

    still_q: float = 0.002
    moving_q: float = 5.0e4
    p_stay: float = 0.97
    gate: float = 5.0
    stale_s: float = 0.5
    min_sigma_deg: float = 0.02
    max_rate_deg_s: float = 1000.0

    def __post_init__(self) -> None:
        for name in ("still_q", "moving_q", "gate", "stale_s", "min_sigma_deg", "max_rate_deg_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"filter setting {name} must be a positive number, got {v!r}")
        if not 0.5 < self.p_stay < 1.0:
            raise ConfigError(f"filter setting p_stay must be in (0.5, 1), got {self.p_stay!r}")


@dataclass
class FilterOutput:
    """The filtered angle (deg), its rate (deg/s) and 1-sigma uncertainty (deg), and what happened this frame:
    ``accepted`` (the measurement was used), ``outlier`` (rejected), ``coasting`` (no measurement), ``stale``
    (no accepted measurement for longer than ``stale_s``: the angle is not to be trusted)."""

    angle_deg: float
    rate_deg_s: float
    sigma_deg: float
    accepted: bool = False
    outlier: bool = False
    coasting: bool = False
    stale: bool = False
    p_moving: float = 0.0


@dataclass
class _Gauss:
    """(angle, rate) mean and covariance as plain floats."""

    x0: float = 0.0
    x1: float = 0.0
    p00: float = 1e6
    p01: float = 0.0
    p11: float = 1e6


def _predict(g: _Gauss, dt: float, q: float, still: bool) -> _Gauss:
    if still:  # constant angle: the rate is not used (kept at 0, its variance small)
        return _Gauss(g.x0, 0.0, g.p00 + q * dt, 0.0, g.p11)
    x0 = g.x0 + dt * g.x1
    p00 = g.p00 + 2 * dt * g.p01 + dt * dt * g.p11 + q * dt**3 / 3
    p01 = g.p01 + dt * g.p11 + q * dt**2 / 2
    p11 = g.p11 + q * dt
    return _Gauss(x0, g.x1, p00, p01, p11)


def _update(g: _Gauss, z: float, r: float) -> tuple[_Gauss, float, float]:
    """Kalman update with a measurement of the angle; returns (posterior, innovation, its variance)."""
    s = g.p00 + r
    nu = z - g.x0
    k0, k1 = g.p00 / s, g.p01 / s
    return (_Gauss(g.x0 + k0 * nu, g.x1 + k1 * nu, (1 - k0) * g.p00, (1 - k0) * g.p01, g.p11 - k1 * g.p01),
            nu, s)


class AngleKalman:
    """The IMM Kalman filter of the module doc; ``step(t_s, angle_deg, sigma_deg)`` once per frame (angle None
    when the frame has none)."""

    def __init__(self, settings: FilterSettings | None = None) -> None:
        self.settings = settings or FilterSettings()
        self.reset()

    def reset(self) -> None:
        self._models: list[_Gauss] | None = None
        self._mu = [0.5, 0.5]  # still, moving
        self._t: float | None = None
        self._t_accepted: float | None = None

    def _transition(self, dt: float) -> tuple[float, float]:
        """Probabilities of staying still and staying moving over ``dt`` (p_stay is per 1/30 s)."""
        k = max(dt * 30.0, 1e-3)
        stay = self.settings.p_stay**k
        return stay, stay

    def step(self, t_s: float, angle_deg: float | None, sigma_deg: float = float("nan")) -> FilterOutput:
        s = self.settings
        have = angle_deg is not None and math.isfinite(angle_deg)
        r = max(sigma_deg if math.isfinite(sigma_deg) else 1.0, s.min_sigma_deg) ** 2
        if self._models is None:
            if not have:
                return FilterOutput(math.nan, math.nan, math.nan, coasting=True, stale=True)
            start = _Gauss(float(angle_deg), 0.0, r, 0.0, (s.max_rate_deg_s / 3) ** 2)
            self._models = [_Gauss(start.x0, 0.0, r, 0.0, 1e-6), start]
            self._t = self._t_accepted = t_s
            return FilterOutput(float(angle_deg), 0.0, math.sqrt(r), accepted=True)
        dt = max(t_s - (self._t if self._t is not None else t_s), 0.0)
        self._t = t_s
        # mixing (IMM): each model starts from the blend of both, weighted by the chance it came from each
        a_ss, a_mm = self._transition(dt)
        trans = ((a_ss, 1 - a_ss), (1 - a_mm, a_mm))
        c = [trans[0][j] * self._mu[0] + trans[1][j] * self._mu[1] for j in range(2)]
        mixed = []
        for j in range(2):
            w = [trans[i][j] * self._mu[i] / max(c[j], 1e-300) for i in range(2)]
            m0 = sum(w[i] * self._models[i].x0 for i in range(2))
            m1 = sum(w[i] * self._models[i].x1 for i in range(2))
            p00 = sum(w[i] * (self._models[i].p00 + (self._models[i].x0 - m0) ** 2) for i in range(2))
            p01 = sum(w[i] * (self._models[i].p01 + (self._models[i].x0 - m0) * (self._models[i].x1 - m1))
                      for i in range(2))
            p11 = sum(w[i] * (self._models[i].p11 + (self._models[i].x1 - m1) ** 2) for i in range(2))
            mixed.append(_Gauss(m0, m1, p00, p01, p11))
        pred = [_predict(mixed[0], dt, s.still_q, True), _predict(mixed[1], dt, s.moving_q, False)]
        out_acc = out_outlier = False
        if have:
            z = float(angle_deg)
            # gate against the blended prediction, and the moving model's (a fast start must not look like an outlier)
            nu_m = z - pred[1].x0
            if nu_m * nu_m > s.gate**2 * (pred[1].p00 + r):
                out_outlier = True
                self._models = pred
                self._mu = c
            else:
                upd, lik = [], []
                for g in pred:
                    post, nu, sv = _update(g, z, r)
                    upd.append(post)
                    lik.append(math.exp(-0.5 * nu * nu / sv) / math.sqrt(2 * math.pi * sv))
                norm = c[0] * lik[0] + c[1] * lik[1]
                self._mu = ([c[0] * lik[0] / norm, c[1] * lik[1] / norm] if norm > 1e-300 else c)
                self._models = upd
                self._t_accepted = t_s
                out_acc = True
        else:
            self._models = pred
            self._mu = c
        mu = self._mu
        x0 = mu[0] * self._models[0].x0 + mu[1] * self._models[1].x0
        x1 = mu[1] * self._models[1].x1
        p00 = sum(mu[i] * (self._models[i].p00 + (self._models[i].x0 - x0) ** 2) for i in range(2))
        stale = self._t_accepted is None or t_s - self._t_accepted > s.stale_s
        return FilterOutput(x0, x1, math.sqrt(max(p00, 0.0)), accepted=out_acc, outlier=out_outlier,
                            coasting=not have, stale=stale, p_moving=mu[1])


@dataclass(frozen=True)
class OneEuroSettings:
    """The One-Euro filter (Casiez et al. 2012): ``min_cutoff_hz`` smooths a still signal, ``beta`` raises the
    cut-off with the speed (deg/s) so that motion is followed, ``d_cutoff_hz`` smooths the speed."""

    min_cutoff_hz: float = 0.5
    beta: float = 0.5
    d_cutoff_hz: float = 2.0
    stale_s: float = 0.5


class OneEuro:
    """The One-Euro filter on the angle with the true time stamps; frames without an angle hold the output."""

    def __init__(self, settings: OneEuroSettings | None = None) -> None:
        self.settings = settings or OneEuroSettings()
        self.reset()

    def reset(self) -> None:
        self._x: float | None = None
        self._dx = 0.0
        self._t: float | None = None
        self._t_accepted: float | None = None

    @staticmethod
    def _alpha(cutoff: float, dt: float) -> float:
        tau = 1.0 / (2 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    def step(self, t_s: float, angle_deg: float | None, sigma_deg: float = float("nan")) -> FilterOutput:
        s = self.settings
        have = angle_deg is not None and math.isfinite(angle_deg)
        if self._x is None:
            if not have:
                return FilterOutput(math.nan, math.nan, math.nan, coasting=True, stale=True)
            self._x, self._t, self._t_accepted = float(angle_deg), t_s, t_s
            return FilterOutput(self._x, 0.0, sigma_deg, accepted=True)
        stale = self._t_accepted is None or t_s - self._t_accepted > s.stale_s
        if not have:
            return FilterOutput(self._x, self._dx, math.nan, coasting=True, stale=stale)
        dt = max(t_s - self._t, 1e-6)
        self._t = self._t_accepted = t_s
        dx = (float(angle_deg) - self._x) / dt
        self._dx += self._alpha(s.d_cutoff_hz, dt) * (dx - self._dx)
        cutoff = s.min_cutoff_hz + s.beta * abs(self._dx)
        self._x += self._alpha(cutoff, dt) * (float(angle_deg) - self._x)
        return FilterOutput(self._x, self._dx, sigma_deg, accepted=True)


FILTERS = ("kalman", "one-euro", "none")


def make_filter(kind: str) -> AngleKalman | OneEuro | None:
    """The filter named by ``--filter``: 'kalman', 'one-euro' or 'none' (None)."""
    if kind == "kalman":
        return AngleKalman()
    if kind == "one-euro":
        return OneEuro()
    if kind == "none":
        return None
    raise ConfigError(f"--filter must be one of {', '.join(FILTERS)}, got {kind!r}")


# ----------------------------------------------------------------------------------------------- offline
@dataclass
class Smoothed:
    angle_deg: np.ndarray
    sigma_deg: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)


def rts_smooth(t_s: Sequence[float], angle_deg: Sequence[float], sigma_deg: Sequence[float],
               q: float = 1.0e3, gate: float = 8.0) -> Smoothed:
    """Rauch-Tung-Striebel smoothing of a recording with the constant-rate model (random acceleration ``q``,
    deg^2/s^3): the best estimate at each frame from all frames before and after it. Frames without an angle
    (NaN) are bridged; measurements beyond ``gate`` sigmas of the forward prediction are left out."""
    t = np.asarray(t_s, float)
    z = np.asarray(angle_deg, float)
    r = np.maximum(np.nan_to_num(np.asarray(sigma_deg, float), nan=1.0), 0.02) ** 2
    n = t.size
    xf = np.zeros((n, 2))
    pf = np.zeros((n, 2, 2))
    xp = np.zeros((n, 2))
    pp = np.zeros((n, 2, 2))
    first = next((i for i in range(n) if math.isfinite(z[i])), None)
    if first is None:
        return Smoothed(np.full(n, np.nan), np.full(n, np.nan))
    x = np.array([z[first], 0.0])
    p = np.diag([r[first], 1e4])
    used = np.zeros(n, bool)
    for k in range(n):
        dt = 0.0 if k == 0 else max(t[k] - t[k - 1], 0.0)
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        x = F @ x
        p = F @ p @ F.T + Q
        xp[k], pp[k] = x, p
        if math.isfinite(z[k]) and k >= first:
            s = p[0, 0] + r[k]
            nu = z[k] - x[0]
            if nu * nu <= gate * gate * s or k == first:
                kg = p[:, 0] / s
                x = x + kg * nu
                p = p - np.outer(kg, p[0, :])
                used[k] = True
        xf[k], pf[k] = x, p
    xs, ps = xf.copy(), pf.copy()
    for k in range(n - 2, -1, -1):
        dt = max(t[k + 1] - t[k], 0.0)
        F = np.array([[1.0, dt], [0.0, 1.0]])
        c = pf[k] @ F.T @ np.linalg.inv(pp[k + 1])
        xs[k] = xf[k] + c @ (xs[k + 1] - xp[k + 1])
        ps[k] = pf[k] + c @ (ps[k + 1] - pp[k + 1]) @ c.T
    ang = xs[:, 0].copy()
    sig = np.sqrt(np.maximum(ps[:, 0, 0], 0.0))
    ang[:first] = sig[:first] = np.nan
    return Smoothed(ang, sig, {"rate_deg_s": xs[:, 1], "used": used})


def gaussian_smooth(t_s: Sequence[float], angle_deg: Sequence[float], sigma_deg: Sequence[float],
                    width_s: float = 0.1, max_gap_s: float = 0.5) -> Smoothed:
    """A Gaussian kernel of ``width_s`` (1 sigma, s) over time, each frame weighted by 1/sigma^2, as the
    reference work proposed; frames farther than ``max_gap_s`` from any measurement stay empty."""
    t = np.asarray(t_s, float)
    z = np.asarray(angle_deg, float)
    w = 1.0 / np.maximum(np.nan_to_num(np.asarray(sigma_deg, float), nan=1.0), 0.02) ** 2
    ok = np.isfinite(z)
    out = np.full(t.size, np.nan)
    sig = np.full(t.size, np.nan)
    tz, zz, wz = t[ok], z[ok], w[ok]
    for k, tk in enumerate(t):
        lo, hi = np.searchsorted(tz, [tk - 4 * width_s, tk + 4 * width_s])
        if hi <= lo or np.min(np.abs(tz[lo:hi] - tk)) > max_gap_s:
            continue
        kw = wz[lo:hi] * np.exp(-0.5 * ((tz[lo:hi] - tk) / width_s) ** 2)
        out[k] = float(kw @ zz[lo:hi] / kw.sum())
        sig[k] = float(math.sqrt((kw**2 / wz[lo:hi]).sum()) / kw.sum())
    return Smoothed(out, sig)
