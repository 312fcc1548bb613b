"""The analysis on recordings made up here with a known truth (no rendering): per-hold precision and
hysteresis, the zero hold, the calibrated model, the continuous lag with a clock offset, warnings and
refusals, drawn lines."""

import csv
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from jointvision.cli import app
from jointvision.errors import ConfigError, MeasurementError
from jointvision.sim.experiment import DESIGNED, PROTOCOL_COLUMNS, em_tracks
from jointvision.validation.drawn import lines_angle_deg, svg_angle_deg
from jointvision.validation.em import write_em_log
from jointvision.validation.experiments import analyze_continuous, analyze_discrete

runner = CliRunner()
AXIS = np.array([0.0, 1.0, 0.0])


def _write_vision(path, t, a):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "t_s", "angle_deg", "status"])
        for k, (ti, ai) in enumerate(zip(t, a, strict=True)):
            w.writerow([k, f"{ti:.6f}", "" if not np.isfinite(ai) else f"{ai:.6f}", "ok"])


def _write_em(path, t, angles, seed=0):
    write_em_log(path, t, em_tracks(np.asarray(angles, float), np.random.default_rng(seed), AXIS, rms_deg=0.05))


def _lab(tmp_path, targets, true_of, hold_s=1.0, readings=10, noise=0.04, seed=0, em_until=None, dl_back_sign=1.0,
         servo2_override=None):
    """A discretized run: the protocol of ``targets`` through the designed model, vision readings of the true
    angle ``true_of(step, command)`` with ``noise`` per reading, EM at 40 Hz (0.05 deg)."""
    rng = np.random.default_rng(seed)
    cmds = DESIGNED.command_sequence(targets)
    rows, truth, t = [], [], 0.0
    s1, s2 = DESIGNED.servo_deg(0.0)
    rows.append([0, 0, 0, "zero", s1, s2, 0.0, 0.0, 0.0, 0.0, hold_s, ""])
    truth.append(0.0)
    for k, c in enumerate(cmds, start=1):
        t += hold_s
        dl = c.dl1_mm if c.motor == 1 else c.dl2_mm
        if c.direction == "back":
            dl *= dl_back_sign
        servo2 = servo2_override if (servo2_override is not None and k == 1) else c.servo2_deg
        rows.append([k, c.target_deg, c.motor, c.direction, c.servo1_deg, servo2, c.dl1_mm, c.dl2_mm, dl, t,
                     t + hold_s, ""])
        truth.append(true_of(k, c, dl))
    with open(tmp_path / "protocol.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(PROTOCOL_COLUMNS)
        w.writerows(rows)
    tv = np.array([r[9] + (j + 0.5) * hold_s / readings for r in rows for j in range(readings)])
    av = np.array([tr for tr in truth for _ in range(readings)]) + rng.normal(0, noise, tv.size)
    _write_vision(tmp_path / "vision.csv", tv, av)
    te = np.arange(0.0, rows[-1][10] if em_until is None else em_until, 1 / 40)
    idx = np.clip(np.searchsorted([r[9] for r in rows], te, side="right") - 1, 0, len(rows) - 1)
    _write_em(tmp_path / "em.csv", te, np.array(truth)[idx], seed)
    return rows, truth


TARGETS = [10, 20, 30, 20, 10, 0, -10, -20, -30, -20, -10, 0]


def _hysteretic(k, c, dl):
    """The joint lags behind by 1 deg on the way back."""
    return c.target_deg + (1.0 * np.sign(c.target_deg) if c.direction == "back" else 0.0)


class TestDiscrete:
    def test_precision_per_hold_and_hysteresis_separately(self, tmp_path):
        rows, _ = _lab(tmp_path, TARGETS, _hysteretic, noise=0.04)
        res = analyze_discrete(tmp_path / "protocol.csv", tmp_path / "vision.csv", tmp_path / "em.csv")
        # one row per hold: a target visited out and back gives two rows, each with the readings' own spread
        assert len(res.precision) == len(rows)
        assert all(0.02 < r["std_deg"] < 0.08 for r in res.precision)
        rows20 = [r for r in res.precision if r["target_deg"] == 20]
        assert [r["direction"] for r in rows20] == ["out", "back"]
        # the difference between the visits is reported as hysteresis
        h = {r["target_deg"]: r for r in res.hysteresis}
        assert h[20.0]["vision_back_minus_out_deg"] == pytest.approx(1.0, abs=0.05)
        assert h[-20.0]["vision_back_minus_out_deg"] == pytest.approx(-1.0, abs=0.05)
        assert h[20.0]["em_back_minus_out_deg"] == pytest.approx(1.0, abs=0.05)

    def test_zero_hold_left_out_of_the_error_table(self, tmp_path):
        rows, _ = _lab(tmp_path, TARGETS, lambda k, c, dl: c.target_deg, noise=0.1)
        res = analyze_discrete(tmp_path / "protocol.csv", tmp_path / "vision.csv", tmp_path / "em.csv")
        err = {e["method"]: e for e in res.errors}
        assert err["vision (mean per angle)"]["n"] == len(rows) - 1
        assert err["vision (per reading)"]["n"] == 10 * (len(rows) - 1)

    def test_calibrated_model_has_no_artificial_origin(self, tmp_path):
        # the joint as built: 1.5 deg of slack at dL = 0, then 9 deg per mm, in every regime
        def truth(k, c, dl):
            return 1.5 + 9.0 * dl

        _lab(tmp_path, TARGETS, truth, noise=0.02)
        res = analyze_discrete(tmp_path / "protocol.csv", tmp_path / "vision.csv", tmp_path / "em.csv",
                               tendon=DESIGNED)
        for key, fit in res.fits.items():
            n_holds = sum(1 for s in res.steps if (s["motor"], s["direction"]) == key)
            assert fit.n == n_holds  # the holds, and no (0, 0) point
            assert fit.intercept == pytest.approx(1.5, abs=0.1)
            assert fit.slope == pytest.approx(9.0, abs=0.1)
        assert set(res.fits_by_reference) == {"em", "vision"}
        assert res.fits_by_reference["vision"][(2, "out")].intercept == pytest.approx(1.5, abs=0.1)

    def test_back_dl_in_the_other_sign_convention_is_refused(self, tmp_path):
        _lab(tmp_path, TARGETS, lambda k, c, dl: c.target_deg, dl_back_sign=-1.0)
        with pytest.raises(ConfigError, match=r"r \(servo - taut\).*<= 0 for 'back'"):
            analyze_discrete(tmp_path / "protocol.csv", tmp_path / "vision.csv")

    def test_servo_angles_the_tendon_model_rejects_end_in_one_line(self, tmp_path):
        _lab(tmp_path, TARGETS, lambda k, c, dl: c.target_deg, servo2_override=400.0)
        DESIGNED_PATH = tmp_path / "tendon.toml"
        from jointvision.tendon.model import save_tendon_joint

        save_tendon_joint(DESIGNED, DESIGNED_PATH)
        r = runner.invoke(app, ["analyze", "discrete", "--protocol", str(tmp_path / "protocol.csv"), "--vision",
                                str(tmp_path / "vision.csv"), "--tendon", str(DESIGNED_PATH), "--out",
                                str(tmp_path / "rep")])
        assert r.exit_code == 2
        lines = [x for x in r.output.splitlines() if x.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: ") and "line 3 (step 1)" in lines[0]

    def test_holds_short_of_readings_are_warned(self, tmp_path):
        _lab(tmp_path, TARGETS, lambda k, c, dl: c.target_deg)
        with open(tmp_path / "vision.csv", newline="") as fh:
            rows = list(csv.reader(fh))
        # step 3 (1 s from t = 3 s) keeps 2 of its 10 readings
        kept = [r for r in rows[1:] if not (3.0 <= float(r[1]) < 3.8)]
        _write_vision(tmp_path / "vision.csv", [float(r[1]) for r in kept], [float(r[2]) for r in kept])
        res = analyze_discrete(tmp_path / "protocol.csv", tmp_path / "vision.csv", readings_per_hold=10, gold="vision")
        assert any("fewer than 10 vision readings: steps 3 (2)" in n for n in res.notes)

    def test_em_that_does_not_overlap_the_holds_is_refused(self, tmp_path):
        _lab(tmp_path, TARGETS, lambda k, c, dl: c.target_deg, em_until=2.5)  # EM stopped after 2.5 s
        with pytest.raises(ConfigError, match="EM recording do not belong to the same run"):
            analyze_discrete(tmp_path / "protocol.csv", tmp_path / "vision.csv", tmp_path / "em.csv")


def _motion(t):
    m = np.clip(np.asarray(t) - 3.0, 0.0, None)  # 3 s still at 0 deg
    return 35.0 * np.sin(2 * np.pi * m / 4.0) + 6.0 * np.sin(2 * np.pi * m / 1.1)


def _continuous(tmp_path, offset_s, duration_s=12.0, seed=0, em_motion=_motion):
    rng = np.random.default_rng(seed)
    tv = np.cumsum(1.0 / rng.uniform(10, 30, int(duration_s * 30)))
    tv = tv[tv < duration_s]
    _write_vision(tmp_path / "vision.csv", tv, _motion(tv) + rng.normal(0, 0.1, tv.size))
    te = np.arange(0.0, duration_s, 1 / 40)
    _write_em(tmp_path / "em.csv", te, em_motion(te - offset_s), seed)


class TestContinuous:
    def test_sign_chosen_at_the_best_lag(self, tmp_path):
        # an EM clock 1.5 s behind: at zero lag the signals run against each other
        _continuous(tmp_path, 1.5)
        res = analyze_continuous(tmp_path / "vision.csv", tmp_path / "em.csv")
        assert res.lag_s == pytest.approx(1.5, abs=0.005)
        assert res.stats_aligned["rms_error_deg"] < 0.3
        # with the sign the truth has: EM agrees with vision
        assert res.sign * np.sign(res.em_deg[np.nanargmax(np.abs(res.em_deg))]) == res.sign * np.sign(
            _motion(res.em_t_s[np.nanargmax(np.abs(res.em_deg))] - 1.5))

    def test_rest_and_motion_separately(self, tmp_path):
        _continuous(tmp_path, 0.1)
        res = analyze_continuous(tmp_path / "vision.csv", tmp_path / "em.csv")
        assert res.stats_rest is not None and res.stats_motion is not None
        assert res.stats_rest["n"] > 40 and res.stats_motion["n"] > 100
        assert res.stats_rest["n"] + res.stats_motion["n"] <= res.stats_aligned["n"]

    def test_lag_at_the_edge_of_the_range_is_refused(self, tmp_path):
        _continuous(tmp_path, 1.2)
        with pytest.raises(MeasurementError, match="edge of the searched range"):
            analyze_continuous(tmp_path / "vision.csv", tmp_path / "em.csv", max_lag_s=1.0)
        _continuous(tmp_path, 1.5)  # beyond the range: whatever lies inside it is refused
        with pytest.raises(MeasurementError, match="edge of the searched range|correlate by|ambiguous"):
            analyze_continuous(tmp_path / "vision.csv", tmp_path / "em.csv", max_lag_s=1.0)

    def test_periodic_motion_beyond_the_range_is_refused(self, tmp_path):
        # a sine sweep of period 8 s and an EM clock 4 s off: with the sign free, a lag near 0 fits the motion
        # where both move, but not the rests: refused, never reported
        def sweep(t):
            return np.where((t > 1.5) & (t < 17.5), 35 * np.sin(2 * np.pi * (t - 1.5) / 8), 0.0)

        rng = np.random.default_rng(0)
        tv = np.arange(0, 19, 1 / 30)
        _write_vision(tmp_path / "vision.csv", tv, sweep(tv) + rng.normal(0, 0.1, tv.size))
        te = np.arange(0, 23, 1 / 40)
        _write_em(tmp_path / "em.csv", te, sweep(te - 4.0))
        with pytest.raises(MeasurementError, match="does not explain|edge|ambiguous|correlate by"):
            analyze_continuous(tmp_path / "vision.csv", tmp_path / "em.csv")
        res = analyze_continuous(tmp_path / "vision.csv", tmp_path / "em.csv", max_lag_s=5.0)
        assert res.lag_s == pytest.approx(4.0, abs=0.01)
        # the EM recorded as long as vision, its clock 4 s off either way: a lag near 0 fits half the frames
        for off in (4.0, -4.0):
            _write_em(tmp_path / "em.csv", np.arange(0, 19, 1 / 40) + off, sweep(np.arange(0, 19, 1 / 40)))
            with pytest.raises(MeasurementError, match="does not explain|edge|ambiguous|correlate by"):
                analyze_continuous(tmp_path / "vision.csv", tmp_path / "em.csv")

    def test_another_motion_is_refused(self, tmp_path):
        _continuous(tmp_path, 0.0, em_motion=lambda t: 30 * np.sin(2 * np.pi * np.clip(t - 3, 0, None) / 0.9) ** 3)
        with pytest.raises(MeasurementError, match="correlate by|ambiguous"):
            analyze_continuous(tmp_path / "vision.csv", tmp_path / "em.csv")


class TestDrawnLines:
    @pytest.mark.parametrize("flip_a,flip_b", [(False, False), (True, False), (False, True), (True, True)])
    def test_direction_a_line_was_drawn_does_not_matter(self, tmp_path, flip_a, flip_b):
        a = [(0.0, 100.0), (50.0, 100.0)]
        b = [(50.0, 100.0), (50.0 + 40 * math.cos(math.radians(30)), 100.0 - 40 * math.sin(math.radians(30)))]
        a, b = a[::-1] if flip_a else a, b[::-1] if flip_b else b
        assert lines_angle_deg([*a[0], *a[1], *b[0], *b[1]]) == pytest.approx(30.0)
        (tmp_path / "s.svg").write_text(
            '<svg xmlns="http://www.w3.org/2000/svg"><g transform="rotate(15)">'
            f'<path d="M {a[0][0]},{a[0][1]} C 10,100 40,100 {a[1][0]},{a[1][1]}"/>'
            f'<line x1="{b[0][0]}" y1="{b[0][1]}" x2="{b[1][0]}" y2="{b[1][1]}"/></g></svg>')
        assert svg_angle_deg(tmp_path / "s.svg") == pytest.approx(30.0, abs=1e-6)

    def test_measure_lines_output_is_read_by_analyze(self, tmp_path):
        _lab(tmp_path, TARGETS, lambda k, c, dl: c.target_deg)
        with open(tmp_path / "protocol.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        for r in rows:
            r["svg"] = f"side_{r['step']}.png"
        with open(tmp_path / "protocol.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        import cv2

        for r in rows:
            cv2.imwrite(str(tmp_path / r["svg"]), np.full((160, 160), 200, np.uint8))
            a = math.radians(float(r["target_deg"]) + 0.5)
            pts = f"0,100,50,100,50,100,{50 + 40 * math.cos(a):.4f},{100 - 40 * math.sin(a):.4f}"
            res = runner.invoke(app, ["measure-lines", str(tmp_path / r["svg"]), "--points", pts, "--out",
                                      str(tmp_path / "lines.csv")])
            assert res.exit_code == 0, res.output
        res = analyze_discrete(tmp_path / "protocol.csv", tmp_path / "vision.csv", tmp_path / "em.csv",
                               lines_path=tmp_path / "lines.csv")
        err = {e["method"]: e for e in res.errors}
        assert err["drawn lines"]["mean_error_deg"] == pytest.approx(0.5, abs=0.05)
        assert err["drawn lines"]["n"] == len(rows) - 1


def test_leave_one_hold_out_predicts_each_hold_from_the_others():
    from jointvision.validation.experiments import leave_one_hold_out

    rng = np.random.default_rng(3)
    dl = np.array([0.2, 0.5, 0.9, 1.3, 1.6, 0.3, 0.7, 1.1])
    steps = [{"motor": 2, "direction": "out", "dl_mm": d} for d in dl[:5]] + [
        {"motor": 1, "direction": "back", "dl_mm": -d} for d in dl[5:]] + [{"motor": 0, "direction": "zero",
                                                                             "dl_mm": 0.0}]
    y = np.array([20 * d + rng.normal(0, 0.5) for d in dl[:5]] + [-15 * d for d in dl[5:]] + [0.0])
    got = leave_one_hold_out(steps, y)
    for i in range(5):  # an independent fit without hold i (numpy's least squares)
        others = [j for j in range(5) if j != i]
        slope, icpt = np.polyfit(dl[others], y[others], 1)
        assert got[i] == pytest.approx(slope * dl[i] + icpt, abs=1e-9)
    # the fit to all holds predicts each of them better than the holds' own leave-one-out lines
    fit_all = np.polyval(np.polyfit(dl[:5], y[:5], 1), dl[:5])
    assert np.sqrt(np.mean((fit_all - y[:5]) ** 2)) < np.sqrt(np.mean((got[:5] - y[:5]) ** 2))
    assert np.isnan(got[5:]).all()  # 2 other holds only: no line; the zero hold: no regime
