"""The latency analysis ('jointvision latency') against a known truth: the simulated camera filming the simulated
flashing screen (rolling shutter, exposure, time-stamp jitter, noise) at several latencies, frame rates and
exposures, several seeds each; printed: the error of ``latency_s`` (mean and largest over the seeds) and the
uncertainty it states. Target: within 5 ms at 40-120 ms.

    python benchmarks/latency.py [--seeds 10] [--flashes 40] [--latencies 0.04 0.08 0.12] [--fps 15 30 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from jointvision.camera.latency import flash_schedule, frame_level, measure_latency
from jointvision.sim.screen import FlashingScreen, ScreenCamera


def run(latency_s: float, fps: float, exposure_s: float | None, seed: int, flashes: int) -> tuple[float, float]:
    sched = [1.0 + t for t in flash_schedule(flashes, seed=seed)]
    screen = FlashingScreen(sched)
    frames = list(ScreenCamera(screen, sched[-1] + 1.5, fps=fps, latency_s=latency_s, exposure_s=exposure_s,
                               seed=seed))
    r = measure_latency([f.arrival_s for f in frames], [frame_level(f.image) for f in frames], screen.flips)
    return r.latency_s - latency_s, r.uncertainty_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--flashes", type=int, default=40)
    ap.add_argument("--latencies", type=float, nargs="+", default=[0.04, 0.08, 0.12])
    ap.add_argument("--fps", type=float, nargs="+", default=[15.0, 30.0, 60.0])
    args = ap.parse_args()
    t0 = time.perf_counter()
    print(f"{'latency ms':>10} {'fps':>5} {'exposure':>14} {'mean err ms':>11} {'max |err| ms':>12} "
          f"{'stated 1-sigma ms':>17}")
    for latency in args.latencies:
        for fps in args.fps:
            for exposure, name in ((None, "half a frame"), (1.0 / fps, "whole frame"), (0.002, "2 ms")):
                res = [run(latency, fps, exposure, seed, args.flashes) for seed in range(args.seeds)]
                err = np.array([e for e, _ in res]) * 1e3
                unc = np.median([u for _, u in res]) * 1e3
                print(f"{latency * 1e3:10.0f} {fps:5.0f} {name:>14} {err.mean():+11.2f} {np.abs(err).max():12.2f} "
                      f"{unc:17.2f}")
    print(f"({args.seeds} seeds of {args.flashes} flashes each; total {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
