"""Closed-loop control on the simulated rig (``jointvision control --sim``), against the targets of the
control work; every figure is measured on the plant's true angle (the tip), not on the vision.

1. Steps of 10-40 deg (0 -> 10 -> 30 -> 0 -> 40 -> 0 -> -20 -> -40 -> -10, each held ``--hold-s``), closed
   loop: per step the rise time (10-90 %), overshoot, settling time (within 0.5 deg) and steady-state error
   (mean of the last 0.5 s of the hold). Targets: steady-state error <= 0.3 deg, overshoot <= 1 deg,
   settling <= 1.5 s.
2. The same steps ``--open-loop`` (feedforward through the derived model alone): its bias on the same plant.
3. Vision dropouts of 0.5 s during holds at 10, 25 and -30 deg (the markers hidden): how far the tip moves
   from its angle at the start of the dropout until 0.5 s after the vision is back. Target: <= 0.5 deg.
4. Several seeds of step 1 (``--seeds``), for the spread.

    python benchmarks/control.py [--resolution 640x480] [--supersample 4] [--hold-s 3] [--seeds 0,1,2]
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
from jointvision.lab.controller import ControlSettings
from jointvision.lab.protocols import targets_plan
from jointvision.lab.rig import LabOptions
from jointvision.sim.rig import CONTROL_SIM_PLANT

STEPS = [10.0, 30.0, 0.0, 40.0, 0.0, -20.0, -40.0, -10.0]
DROPOUT_HOLDS = [10.0, 25.0, -30.0]


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _opts(args, seed: int, **plant) -> LabOptions:
    return LabOptions(sim=True, sim_resolution=args.resolution, sim_supersample=args.supersample,
                                seed=seed, em=False, sim_fps=args.fps, sim_plant=plant)


def steps(root: Path, args, seed: int, open_loop: bool) -> list:
    out = root / f"steps_{'open' if open_loop else 'closed'}_{seed}"
    t0 = time.perf_counter()
    res = lab_app.control(out, targets_plan(STEPS, args.hold_s), _opts(args, seed),
                            ControlSettings(open_loop=open_loop))
    wall = time.perf_counter() - t0
    sim_s = res.plan.end_s
    print(f"\n{'open' if open_loop else 'closed'} loop, seed {seed}: {res.ticks} ticks, {sim_s:.0f} s simulated in "
          f"{wall:.0f} s ({sim_s / wall:.2f}x real time)")
    print("  step (deg)        rise s  overshoot deg  settling s  steady-state error deg")
    for m in res.metrics:
        print(f"  {m.from_deg:6.1f} -> {m.target_deg:6.1f}  {m.rise_s:6.2f}  {m.overshoot_deg:13.3f}  "
              f"{m.settling_s:10.2f}  {m.steady_error_deg:+10.3f}")
    return res.metrics


def dropouts(root: Path, args, seed: int) -> list[float]:
    hold = 4.0
    # the plan starts after the 8 zeroing frames; each dropout 2.5 s into its hold (settled by then)
    start = 8 / args.fps + 0.1
    spans = tuple((start + k * hold + 2.5, start + k * hold + 3.0) for k in range(len(DROPOUT_HOLDS)))
    out = root / f"dropout_{seed}"
    lab_app.control(out, targets_plan(DROPOUT_HOLDS, hold), _opts(args, seed, dropouts_s=spans), report=False)
    rows = _rows(out / "control.csv")
    t = np.array([float(r["t_s"]) for r in rows])
    truth = np.array([float(r["true_angle_deg"]) for r in rows])
    status = np.array([r["status"] for r in rows])
    moves = []
    for (a, b), target in zip(spans, DROPOUT_HOLDS, strict=True):
        i0 = np.flatnonzero(t >= a)[0]
        m = (t >= a) & (t <= b + 0.5)
        held = int(np.sum((status == "hold_vision") & (t >= a) & (t <= b + 0.1)))
        move = float(np.max(np.abs(truth[m] - truth[i0])))
        moves.append(move)
        print(f"  hold at {target:6.1f} deg: dropout {a:.2f}-{b:.2f} s, {held} ticks held, the tip moved "
              f"{move:.3f} deg (max over the dropout and 0.5 s after)")
    return moves


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", default="640x480")
    ap.add_argument("--supersample", type=int, default=4)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--hold-s", type=float, default=3.0)
    ap.add_argument("--seeds", default="0")
    args = ap.parse_args()
    w, h = (int(v) for v in args.resolution.lower().split("x"))
    args.resolution = (w, h)
    seeds = [int(s) for s in args.seeds.split(",")]
    print(f"simulated plant: {CONTROL_SIM_PLANT}, camera {w}x{h} at {args.fps:g} fps")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        closed = [m for s in seeds for m in steps(root, args, s, False)]
        opened = steps(root, args, seeds[0], True)
        print("\nvision dropouts of 0.5 s during holds, closed loop:")
        moves = [m for s in seeds for m in dropouts(root, args, s)]

    def worst(vals: list[float]) -> float:
        vals = [abs(v) if math.isfinite(v) else math.inf for v in vals]
        return max(vals)

    sse = worst([m.steady_error_deg for m in closed])
    over = worst([m.overshoot_deg for m in closed])
    settle = worst([m.settling_s for m in closed])
    bias = [abs(m.steady_error_deg) for m in opened]
    print("\n| target | measured (worst of every step and seed) | met |")
    print("|---|---|---|")
    print(f"| steady-state error <= 0.3 deg | {sse:.3f} deg (median "
          f"{np.median([abs(m.steady_error_deg) for m in closed]):.3f}) | {'yes' if sse <= 0.3 else 'NO'} |")
    print(f"| overshoot <= 1 deg | {over:.3f} deg | {'yes' if over <= 1.0 else 'NO'} |")
    print(f"| settling (0.5 deg) <= 1.5 s | {settle:.2f} s | {'yes' if settle <= 1.5 else 'NO'} |")
    print(f"| open loop shows the derived model's bias (several deg) | {min(bias):.2f}-{max(bias):.2f} deg "
          f"(median {np.median(bias):.2f}) | {'yes' if np.median(bias) >= 2.0 else 'NO'} |")
    print(f"| 0.5 s dropout moves the tip <= 0.5 deg | {max(moves):.3f} deg | {'yes' if max(moves) <= 0.5 else 'NO'} |")


if __name__ == "__main__":
    main()
