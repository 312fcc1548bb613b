"""Filters of the angle over time, checked on signals with known truth and noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from jointvision.errors import ConfigError
from jointvision.filters import AngleKalman, FilterSettings, OneEuro, gaussian_smooth, make_filter, rts_smooth
from jointvision.io.sinks import TrackRow
from jointvision.joint.status import Status
from jointvision.pipeline.track import apply_filter

SIGMA = 0.44  # per-frame noise of the 32 px scene, deg
T = np.arange(0, 4, 1 / 30)


def _run(f, t, truth, sigma=SIGMA, seed=0):
    rng = np.random.default_rng(seed)
    return np.array([f.step(tk, a, sigma).angle_deg for tk, a in zip(t, truth + rng.normal(0, sigma, t.size),
                                                                      strict=True)])


class TestAngleKalman:
    def test_still_joint_averaged(self):
        out = np.array([_run(AngleKalman(), T, np.full(T.size, 10.0), seed=s)[30:] for s in range(20)])
        assert out.std(axis=0).mean() < 0.25 * SIGMA  # measured: 0.22x after 1 s
        assert abs(out.mean() - 10.0) < 0.025  # measured: 0.011

    def test_swing_followed_without_lag(self):
        truth = 30 * np.sin(2 * np.pi * T / 2)  # +-30 deg, 2 s period: up to 94 deg/s
        err = np.array([_run(AngleKalman(), T, truth, seed=s)[15:] - truth[15:] for s in range(20)])
        assert np.sqrt((err**2).mean()) < SIGMA  # measured: 0.93x the per-frame error

    def test_varying_frame_rate_uses_the_time_stamps(self):
        rng = np.random.default_rng(3)
        t = np.cumsum(rng.uniform(1 / 60, 1 / 8, 200))
        truth = 20 * np.sin(2 * np.pi * t / 3)
        err = _run(AngleKalman(), t, truth)[20:] - truth[20:]
        assert np.sqrt((err**2).mean()) < SIGMA

    def test_outlier_rejected(self):
        f = AngleKalman()
        for k in range(60):
            f.step(k / 30, 5.0, 0.2)
        out = f.step(2.0, 25.0, 0.2)  # a flipped pose: 20 deg off in one frame
        assert out.outlier and not out.accepted and abs(out.angle_deg - 5.0) < 1e-9  # held at the 5 deg seen

    def test_coasts_then_stale(self):
        f = AngleKalman(FilterSettings(stale_s=0.5))
        for k in range(30):
            f.step(k / 30, 2.0 * k / 30, 0.2)  # 2 deg/s
        sigmas = []
        for k in range(30, 50):
            out = f.step(k / 30, None)
            sigmas.append(out.sigma_deg)
            assert out.coasting
        assert all(b >= a for a, b in zip(sigmas, sigmas[1:], strict=False))  # the uncertainty grows
        g = AngleKalman(FilterSettings(stale_s=0.5))
        g.step(0.0, 1.0, 0.2)
        assert not g.step(0.4, None).stale and g.step(0.6, None).stale

    def test_fast(self):
        # a long run (2000 frames of a noiseless +-1 deg swing) keeps every frame and follows it; the time per
        # frame is the benchmarks' to measure, not a unit test's
        f = AngleKalman()
        outs = [f.step(k / 30, math.sin(k / 10), 0.3) for k in range(2000)]
        assert all(o.accepted and not o.outlier and not o.coasting for o in outs)
        err = np.array([o.angle_deg - math.sin(k / 10) for k, o in enumerate(outs)])
        assert np.abs(err).max() < 1.1  # measured: 0.53 (the lag at the fastest point)

    def test_settings_checked(self):
        with pytest.raises(ConfigError):
            FilterSettings(p_stay=1.5)
        with pytest.raises(ConfigError):
            make_filter("median")


def test_one_euro_smooths_still_and_follows_motion():
    still = np.array([_run(OneEuro(), T, np.full(T.size, 3.0), seed=s)[30:] for s in range(10)])
    assert still.std(axis=0).mean() < 0.6 * SIGMA  # measured: 0.50x
    truth = 30 * np.sin(2 * np.pi * T / 2)
    err = _run(OneEuro(), T, truth)[15:] - truth[15:]
    assert np.sqrt((err**2).mean()) < 1.3 * SIGMA  # One-Euro trades some lag for smoothness: 1.13x


def test_apply_filter_to_rows():
    f = AngleKalman()
    rows = [TrackRow(frame=k, t_s=k / 30, status=Status.OK, angle_deg=1.0, sigma_deg=0.3) for k in range(5)]
    rows.append(TrackRow(frame=5, t_s=5 / 30, status=Status.MISSING_DISTAL))
    out = [apply_filter(r, f) for r in rows]
    assert out[0].filter == "accepted" and out[0].angle_raw_deg == 1.0
    assert out[5].status == Status.COASTING and out[5].status_raw == "missing_distal"
    assert out[5].has_angle and out[5].angle_raw_deg is None
    late = apply_filter(TrackRow(frame=6, t_s=2.0, status=Status.MISSING_DISTAL), f)
    assert late.status == Status.STALE and late.angle_deg is None


class TestSmoothers:
    def test_rts_against_the_truth(self):
        rng = np.random.default_rng(5)
        truth = 25 * np.sin(2 * np.pi * T / 3)
        z = truth + rng.normal(0, SIGMA, T.size)
        z[40:46] = np.nan  # a gap
        res = rts_smooth(T, z, np.full(T.size, SIGMA))
        err = res.angle_deg - truth
        assert np.sqrt(np.mean(err**2)) < 0.6 * SIGMA  # measured: 0.44x
        assert np.all(np.isfinite(res.angle_deg))  # the gap is bridged
        assert np.mean(np.abs(err) < 3 * res.sigma_deg) > 0.95  # the uncertainty is honest

    def test_gaussian_is_scipys_kernel_on_even_weights(self):
        rng = np.random.default_rng(6)
        z = 10 + rng.normal(0, SIGMA, T.size)
        res = gaussian_smooth(T, z, np.full(T.size, SIGMA), width_s=0.1)
        ref = gaussian_filter1d(z, sigma=3.0, mode="nearest", truncate=4.0)  # 0.1 s at 30 fps
        inner = slice(15, -15)  # away from the ends, where scipy pads and this one renormalises
        assert np.allclose(res.angle_deg[inner], ref[inner], atol=1e-6)
