"""Hard scenes: detection rate, flagging and accuracy under occlusion, the plasma plume, glare and motion blur.

Per condition of ``jointvision.sim.hard.CONDITIONS`` (the near scene's 55 px markers, a fixed view, the joint
swinging +-40 deg with a 2 s period at 30 fps, the joint model with the true zero), every frame goes through
the real tracker and is scored against the truth. Printed per condition: frames, the share with an angle
(measured), the share flagged (status not ``ok`` or a weak marker in ``edge_quality``), RMS and max error of
the measured frames and of the unflagged ones (deg), and the frames wrong but unflagged (``ok``, unflagged,
error over 4 sigma_deg and 0.5 deg), the largest |error| / sigma_deg of the unflagged frames and how many
of them are off by more than 1 deg.

    python benchmarks/hard_scenes.py [--duration-s 4] [--seeds 0 1] [--supersample 2] [--conditions clean smear]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from jointvision.sim.hard import CONDITIONS, WRONG_MIN_DEG, WRONG_SIGMAS, HardResult, run_condition


def _merge(results: list[HardResult]) -> HardResult:
    return HardResult(results[0].condition, np.concatenate([r.err_deg for r in results]),
                      np.concatenate([r.sigma_deg for r in results]),
                      np.concatenate([r.flagged for r in results]), sum((r.statuses for r in results), ()))


def _over(r: HardResult, deg: float) -> int:
    """Unflagged frames off by more than ``deg`` (whatever their sigma_deg)."""
    return int((np.abs(np.nan_to_num(r.err_deg)) > deg)[~r.flagged].sum())


def _f(x: float, fmt: str) -> str:
    width = int(fmt.split(".")[0])
    return format(x, fmt) if math.isfinite(x) else "-".rjust(width)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=4.0, help="length of each sequence, s (30 fps)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--supersample", type=int, default=2)
    ap.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=list(CONDITIONS))
    args = ap.parse_args()
    print(f"{'condition':<16}{'frames':>7}{'meas.':>7}{'flag.':>7}{'RMS':>7}{'max':>7}{'RMS ok':>8}{'max ok':>8}"
          f"{'e/sig ok':>9}{'>1 ok':>6}{'wrong':>6}  description")
    for name in args.conditions:
        r = _merge([run_condition(name, args.duration_s, supersample=args.supersample, seed=s) for s in args.seeds])
        print(f"{name:<16}{r.frames:7d}{r.measured_share:7.0%}{r.flagged_share:7.0%}{_f(r.rms_deg(), '7.3f')}"
              f"{_f(r.max_deg(), '7.3f')}{_f(r.rms_deg(True), '8.3f')}{_f(r.max_deg(True), '8.3f')}"
              f"{_f(r.max_error_sigmas(), '9.2f')}{_over(r, 1.0):6d}{len(r.wrong_unflagged):6d}"
              f"  {CONDITIONS[name].description}",
              flush=True)
    print(f"errors in deg (angle - truth, axis y); RMS/max: frames with an angle; RMS ok/max ok: those unflagged; "
          f"e/sig ok: their largest |error| / sigma_deg; >1 ok: those off by more than 1 deg; "
          f"wrong: unflagged frames off by more than {WRONG_SIGMAS:g} sigma_deg and {WRONG_MIN_DEG:g} deg")


if __name__ == "__main__":
    main()
