"""The latency analysis: against hand-built frame sequences (exact answers) and the simulated camera filming a
simulated screen (a known latency, rolling shutter, exposure, jitter, noise)."""

from __future__ import annotations

import numpy as np
import pytest

from jointvision.camera.latency import Flip, flash_schedule, frame_level, levels_threshold, measure_latency
from jointvision.errors import MeasurementError
from jointvision.sim.screen import FlashingScreen, ScreenCamera


def _instant_frames(latency_s: float, period_s: float, flips: list[Flip], n: int):
    """Frames of zero exposure at mid-exposure times k * period: bright where the last flip before was bright."""
    mids = np.arange(n) * period_s
    levels = []
    for c in mids:
        before = [f for f in flips if f.t_s < c]
        levels.append(200.0 if before and before[-1].bright else 20.0)
    return mids + latency_s, np.array(levels)


class TestMeasureLatency:
    def test_flips_midway_between_frames_give_the_latency_exactly(self):
        # zero exposure: the level steps between two frames; the crossing is interpolated midway between their
        # stamps, which is the flip's time plus the latency when the flip lies midway between the exposures
        period, latency = 0.04, 0.0731
        flips = [Flip((k * 13 + 5.5) * period, k % 2 == 0) for k in range(8)]
        t, lv = _instant_frames(latency, period, flips, 120)
        r = measure_latency(t, lv, flips)
        assert r.flashes == 8 and r.missed == 0 and r.outliers == 0
        assert r.latency_s == pytest.approx(latency, abs=1e-9)
        assert r.frame_period_s == pytest.approx(period)
        assert (r.dark_level, r.bright_level) == (20.0, 200.0)

    def test_a_flip_no_frame_shows_is_missed(self):
        period, latency = 0.04, 0.05
        flips = [Flip((k * 13 + 5.5) * period, k % 2 == 0) for k in range(8)]
        t, lv = _instant_frames(latency, period, flips, 120)
        # the frames after flip 3 (bright -> dark at 44.5 periods) lost until after flip 4 (dark -> bright)
        keep = (t - latency < 44 * period) | (t - latency > 58 * period)
        r = measure_latency(t[keep], lv[keep], flips)
        assert r.missed == 1 and r.delays[3].frame == -1 and np.isnan(r.delays[3].delay_s)

    def test_no_contrast_is_a_measurement_error(self):
        flips = [Flip(0.5 * k, k % 2 == 0) for k in range(1, 8)]
        t = np.arange(100) * 0.033
        with pytest.raises(MeasurementError, match="did not see the screen flash"):
            measure_latency(t, np.full(100, 128.0) + np.random.default_rng(0).normal(0, 1, 100), flips)

    def test_a_delay_longer_than_the_flips_intervals_is_found(self):
        # flips 0.2-0.3 s apart, a delay of 0.5 s: a flip's first frame of the new state comes after the next
        # flips; the lag at which the frames follow the screen (random intervals: one lag only) finds it
        period = 0.02
        flips = [Flip(1.0 + t, k % 2 == 0) for k, t in enumerate(flash_schedule(40, 0.2, 0.3, seed=4))]
        t, lv = _instant_frames(0.5, period, flips, 700)
        r = measure_latency(t, lv, flips)
        assert r.missed == 0 and abs(r.latency_s - 0.5) < 0.002

    def test_frames_that_do_not_follow_the_screen_are_refused(self):
        flips = [Flip(1.0 + t, k % 2 == 0) for k, t in enumerate(flash_schedule(40, 0.2, 0.3, seed=4))]
        t = np.arange(700) * 0.02
        lv = np.where(np.random.default_rng(0).random(700) > 0.5, 200.0, 20.0)
        with pytest.raises(MeasurementError, match="do not follow the flashes"):
            measure_latency(t, lv, flips)

    def test_levels_threshold_is_midway(self):
        lv = np.r_[np.full(50, 10.0), np.full(50, 110.0)]
        assert levels_threshold(lv) == (10.0, 110.0, 60.0)


class TestSimulatedScreen:
    def test_bright_fraction_by_hand(self):
        screen = FlashingScreen([1.0, 2.0, 3.0])  # bright over [1, 2) and from 3 on
        got = screen.bright_fraction(np.array([0.0, 0.5, 1.5, 2.5, 2.9]), np.array([0.5, 1.5, 2.5, 3.5, 3.0]))
        np.testing.assert_allclose(got, [0.0, 0.5, 0.5, 0.5, 0.0])
        assert [f.bright for f in screen.flips] == [True, False, True]

    @pytest.mark.parametrize("latency_s", [0.04, 0.08, 0.12])
    @pytest.mark.parametrize("fps,exposure_s", [(30.0, None), (30.0, 1 / 30), (60.0, 0.002)])
    def test_a_known_latency_is_measured_within_2_ms(self, latency_s, fps, exposure_s):
        # measured: at most 1.0 ms off over 10 seeds at 30 fps (40 flips); the goal is 5 ms
        sched = [1.0 + t for t in flash_schedule(40, seed=3)]
        screen = FlashingScreen(sched)
        cam = ScreenCamera(screen, sched[-1] + 1.5, fps=fps, latency_s=latency_s, exposure_s=exposure_s, seed=3)
        frames = list(cam)
        r = measure_latency([f.arrival_s for f in frames], [frame_level(f.image) for f in frames], screen.flips)
        assert r.missed == 0
        assert abs(r.latency_s - latency_s) < 0.002
        assert r.uncertainty_s < 0.002

    def test_the_screens_own_delay_is_in_the_measurement(self):
        sched = [1.0 + t for t in flash_schedule(40, seed=1)]
        screen = FlashingScreen(sched, display_latency_s=0.025)
        frames = list(ScreenCamera(screen, sched[-1] + 1.5, latency_s=0.06, seed=1))
        r = measure_latency([f.arrival_s for f in frames], [frame_level(f.image) for f in frames], screen.flips)
        assert abs(r.latency_s - 0.085) < 0.002


def test_flash_schedule_alternates_at_random_intervals_in_range():
    t = np.array(flash_schedule(200, 0.5, 0.9, seed=2))
    gaps = np.diff(np.r_[0.0, t])
    assert gaps.min() >= 0.5 and gaps.max() <= 0.9 and gaps.std() > 0.08
    with pytest.raises(ValueError):
        flash_schedule(0)
