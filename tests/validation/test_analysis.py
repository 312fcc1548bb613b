import math

import numpy as np
import pytest

from jointvision.errors import MeasurementError
from jointvision.validation.stats import compare_in_time, error_stats, estimate_lag, precision_by_angle, resample


class TestErrorStats:
    def test_table(self):
        s = error_stats(np.array([1.0, 2.0, 4.0, np.nan]), np.array([1.5, 2.0, 3.0, 1.0]))
        assert s["n"] == 3
        assert s["abs_max_error_deg"] == 1.0 and s["abs_min_error_deg"] == 0.0
        assert s["mean_error_deg"] == pytest.approx(0.5 / 3)
        assert s["rms_error_deg"] == pytest.approx(math.sqrt(1.25 / 3))
        assert s["std_error_deg"] == pytest.approx(np.std([-0.5, 0.0, 1.0], ddof=1))

    def test_empty(self):
        with pytest.raises(MeasurementError):
            error_stats(np.array([np.nan]), np.array([1.0]))


def test_precision_by_angle():
    rows = precision_by_angle(np.array([0, 0, 5, 5, 5]), np.array([0.1, -0.1, 5.0, 5.2, np.nan]))
    assert [r["target_deg"] for r in rows] == [0.0, 5.0]
    assert rows[1]["n"] == 2 and rows[1]["mean_deg"] == pytest.approx(5.1)
    assert rows[0]["std_deg"] == pytest.approx(np.std([0.1, -0.1], ddof=1))


def test_resample_gaps_and_edges():
    t = np.array([0.0, 1.0, 2.0, 5.0])
    y = np.array([0.0, 1.0, np.nan, 5.0])
    out = resample(t, y, np.array([-1.0, 0.5, 1.5, 4.0, 6.0]), max_gap_s=2.0)
    assert np.isnan(out[0]) and np.isnan(out[-1])
    assert out[1] == pytest.approx(0.5)
    assert np.isnan(out[3])  # inside the 4 s gap left by the NaN sample


def _signals(lag_s, seed=0, noise=0.3):
    rng = np.random.default_rng(seed)
    t = [0.0]
    while t[-1] < 10:
        t.append(t[-1] + 1 / rng.uniform(4, 30))  # vision: 4-30 fps, varying
    tv = np.array(t)

    def f(x):
        return 40 * np.sin(2 * np.pi * x / 4) + 8 * np.sin(2 * np.pi * x / 1.3)

    te = np.arange(0, 10, 1 / 40)  # EM at 40 fps
    return tv, f(tv) + rng.normal(0, 0.1, tv.size), te, f(te - lag_s) + rng.normal(0, noise, te.size)


class TestEstimateLag:
    @pytest.mark.parametrize("lag", [0.0, 0.0371, 0.1234, -0.08])
    def test_recovers_lag_sub_sample(self, lag):
        tv, v, te, e = _signals(lag)
        r = estimate_lag(tv, v, te, e)
        assert r.lag_s == pytest.approx(lag, abs=0.003)  # a tenth of the EM frame interval (25 ms)
        assert r.correlation > 0.99

    def test_stats_after_alignment(self):
        tv, v, te, e = _signals(0.2, noise=0.0)
        _, _, raw = compare_in_time(tv, v, te, e, 0.0)
        lag = estimate_lag(tv, v, te, e).lag_s
        _, err, aligned = compare_in_time(tv, v, te, e, lag)
        assert aligned["rms_error_deg"] < 0.2 < raw["rms_error_deg"]

    def test_no_overlap(self):
        tv, v, te, e = _signals(0.0)
        with pytest.raises(MeasurementError, match="overlap"):
            estimate_lag(tv, v, te + 100.0, e)
