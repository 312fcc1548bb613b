"""Lab runs on the simulated rig, against the targets of the lab-run work.

1. ``jointvision experiment discrete --sim`` then ``jointvision analyze discrete SESSION``: the table of the
   reference work's Table 6.2 (every method against the EM sensor, the zero hold left out), and the recovered
   truth (the rendered frames carry the plant's true angle): vision per reading and per hold against the truth,
   next to the spread of its readings; EM against the truth; the calibrated model against the truth.
2. ``jointvision experiment continuous --sim`` then ``analyze continuous SESSION``: the lag (one clock: 0).
3. The clock-offset sweep: the EM recordings of (a) the continuous session (a sine sweep, two cycles) and
   (b) a recording of two mixed sines (``simulate continuous``) shifted by a known clock offset of -2..2 s plus
   a delay of 0-100 ms; each is analysed and counted as found (within 20 ms), refused, or wrong (a lag more
   than 20 ms off reported as a success).

    python benchmarks/lab.py [--step-deg 5] [--readings 15] [--resolution 640x480] [--supersample 4]
"""

from __future__ import annotations

import argparse
import csv
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from jointvision.app import lab as lab_app
from jointvision.app import reports as reports_app
from jointvision.errors import JointVisionError
from jointvision.lab.experiment import ContinuousSettings, DiscreteSettings
from jointvision.lab.rig import LabOptions
from jointvision.sim.experiment import simulate_continuous
from jointvision.validation.experiments import analyze_continuous


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _f(v: str) -> float:
    return float(v) if v not in ("", None) else math.nan


def discrete(root: Path, args) -> None:
    out = root / "discrete"
    opts = LabOptions(sim=True, sim_resolution=args.resolution, sim_supersample=args.supersample,
                                seed=args.seed)
    t0 = time.perf_counter()
    res = lab_app.experiment("discrete", out, opts, DiscreteSettings(args.step_deg, 40.0, args.readings,
                                                                       args.settle_s))
    t_run = time.perf_counter() - t0
    rep = reports_app.session_discrete_report(out, out / "report")
    print(f"\n== experiment discrete --sim: {res.holds} holds, {res.frames} frames, {res.em_samples} EM samples "
          f"({t_run:.0f} s to render and track)")
    for n in rep.notes:
        print(f"   warning: {n}")
    print("\nTable 6.2 structure: every method against the EM sensor (zero hold left out), deg")
    print(f"{'method':<26}{'abs max':>9}{'abs min':>9}{'mean':>9}{'std':>9}{'RMS':>9}{'n':>6}")
    for e in rep.errors:
        print(f"{e['method']:<26}{e['abs_max_error_deg']:>9.3f}{e['abs_min_error_deg']:>9.3f}"
              f"{e['mean_error_deg']:>+9.3f}{e['std_error_deg']:>9.3f}{e['rms_error_deg']:>9.3f}{e['n']:>6}")
    # the truth: the plant's angle at each frame
    vision = _rows(out / "vision.csv")
    tv = np.array([_f(v["t_s"]) for v in vision])
    av = np.array([_f(v["angle_deg"]) for v in vision])
    truth = np.array([_f(v["true_angle_deg"]) for v in vision])
    sigma = np.array([_f(v["sigma_deg"]) for v in vision])
    per_reading, per_hold, hold_std, em_err, cal_err, model_err = [], [], [], [], [], []
    steps = {int(s["step"]): s for s in rep.steps}
    for p in _rows(out / "protocol.csv"):
        m = (tv >= float(p["t_start_s"])) & (tv < float(p["t_end_s"])) & np.isfinite(av)
        if not m.any():
            continue
        true_mean = float(truth[m].mean())
        per_reading += list(av[m] - truth[m])
        per_hold.append(float(av[m].mean()) - true_mean)
        hold_std.append(float(av[m].std(ddof=1)) if m.sum() > 1 else math.nan)
        s = steps[int(p["step"])]
        if p["direction"] != "zero":
            em_err.append(float(s["em_mean_deg"]) - true_mean)
            cal_err.append(float(s["calibrated_deg"]) - true_mean)
            model_err.append(float(s["model_deg"]) - true_mean)

    def rms(v):
        v = np.asarray(v, float)
        v = v[np.isfinite(v)]
        return float(np.sqrt(np.mean(v**2))), float(np.abs(v).max())

    print("\nrecovered truth (the plant's true angle in each frame), deg")
    print(f"{'':<34}{'RMS':>8}{'max':>8}")
    for name, v in (("vision, per reading", per_reading), ("vision, mean per hold", per_hold),
                    ("EM sensor, mean per hold", em_err), ("calibrated model (fit to EM)", cal_err),
                    ("derived tendon model", model_err)):
        r, mx = rms(v)
        print(f"{name:<34}{r:>8.3f}{mx:>8.3f}")
    print(f"vision's own spread within a hold: median std {np.nanmedian(hold_std):.3f} deg, "
          f"max {np.nanmax(hold_std):.3f} deg ({args.readings} readings a hold)")
    ok = np.isfinite(av) & np.isfinite(truth)
    z = np.abs(av[ok] - truth[ok]) / sigma[ok]
    print(f"vision's reported 1-sigma: median {np.nanmedian(sigma[ok]):.3f} deg; readings within 1 / 2 / 3 sigma "
          f"of the truth: {np.mean(z < 1):.0%} / {np.mean(z < 2):.0%} / {np.mean(z < 3):.0%}")
    hyst = [h for h in rep.hysteresis if math.isfinite(h.get("vision_back_minus_out_deg", math.nan))]
    if hyst:
        print("hysteresis (vision, back - out, deg): " + ", ".join(
            f"{h['target_deg']:+.0f}: {h['vision_back_minus_out_deg']:+.2f}" for h in hyst))
    print("calibrated fits (to EM): " + "; ".join(
        f"motor {m} {d}: {f.slope:.2f} deg/mm {f.intercept:+.2f}, R^2 {f.r2:.4f}" for (m, d), f in
        sorted(rep.fits.items())))


def continuous(root: Path, args) -> Path:
    out = root / "continuous"
    opts = LabOptions(sim=True, sim_resolution=args.resolution, sim_supersample=args.supersample,
                                seed=args.seed)
    res = lab_app.experiment("continuous", out, opts, ContinuousSettings(cycles=2, period_s=args.period_s))
    rep = reports_app.session_continuous_report(out, out / "report")
    print(f"\n== experiment continuous --sim: {res.frames} frames, {res.em_samples} EM samples")
    print(f"lag of EM behind vision: {rep.lag_s * 1000:+.2f} ms (target 0), correlation {rep.correlation:.5f}")
    for name, st in (("after alignment", rep.stats_aligned), ("at rest", rep.stats_rest),
                     ("in motion", rep.stats_motion)):
        if st is not None:
            print(f"   vision - EM {name:<16} RMS {st['rms_error_deg']:.3f} deg, max {st['abs_max_error_deg']:.3f} "
                  f"deg (n {st['n']})")
    return out


def _shifted(src: Path, dst: Path, shift_s: float) -> None:
    with open(src, newline="") as fh, open(dst, "w", newline="") as out:
        rows = list(csv.reader(fh))
        w = csv.writer(out)
        w.writerow(rows[0])
        for r in rows[1:]:
            w.writerow([f"{float(r[0]) + shift_s:.6f}", *r[1:]])


def sweep(root: Path, sessions: dict[str, Path]) -> None:
    print("\n== clock-offset sweep: EM time stamps shifted by offset + delay (offsets -2..2 s in 0.25 s, and +-3.5, "
          "+-4 s beyond the searched +-3 s; delays 0, 30, 100 ms); lag found within 20 ms, refused, or wrong")
    offsets = np.concatenate([np.arange(-2.0, 2.01, 0.25), [-4.0, -3.5, 3.5, 4.0]])  # the last beyond +-3 s
    delays = (0.0, 0.03, 0.1)
    for name, folder in sessions.items():
        counts = {"found": 0, "refused": 0, "wrong": 0}
        worst, lines = 0.0, []
        base = None
        for off in offsets:
            for d in delays:
                true = float(off + d)
                em = root / f"em_{name}.csv"
                _shifted(folder / "em.csv", em, true)
                try:
                    res = analyze_continuous(folder / "vision.csv", em)
                    if base is None and abs(true) < 1e-9:
                        base = res.lag_s
                    err = res.lag_s - true
                    ok = abs(err) <= 0.02
                    counts["found" if ok else "wrong"] += 1
                    if ok:
                        worst = max(worst, abs(err))
                    else:
                        lines.append(f"   WRONG: true {true:+.3f} s, reported {res.lag_s:+.3f} s")
                except JointVisionError as exc:
                    counts["refused"] += 1
                    lines.append(f"   refused at {true:+.3f} s: {str(exc)[:110]}")
        print(f"{name}: {len(offsets) * len(delays)} recordings: {counts['found']} found (worst error "
              f"{worst * 1000:.1f} ms), {counts['refused']} refused, {counts['wrong']} wrong")
        for x in lines:
            print(x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--step-deg", type=float, default=5.0)
    ap.add_argument("--readings", type=int, default=15)
    ap.add_argument("--settle-s", type=float, default=0.5)
    ap.add_argument("--period-s", type=float, default=8.0)
    ap.add_argument("--resolution", default="640x480")
    ap.add_argument("--supersample", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-discrete", action="store_true")
    args = ap.parse_args()
    args.resolution = tuple(int(v) for v in args.resolution.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        if not args.skip_discrete:
            discrete(root, args)
        cont = continuous(root, args)
        mixed = root / "mixed"
        simulate_continuous(mixed, seed=args.seed, duration_s=14.0, em_delay_s=0.0, hold_s=3.0)
        sweep(root, {"sine sweep (continuous session)": cont, "two mixed sines (simulate continuous)": mixed})


if __name__ == "__main__":
    main()
