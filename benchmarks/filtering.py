"""Filtering on the simulator: the 32 px scene (noise, blur, JPEG) at 30 fps, the joint held still and swinging.

Zero and hinge are measured first (as 'zero' and 'hinge' do, from views in several directions); then a fixed
camera watches (a) the joint held still at 10 deg for 4 s and (b) the joint swinging +-30 deg with a 2 s period
(up to 94 deg/s) for 6 s. Printed per filter: the per-frame and filtered std after 1 s (held still) with the
means, the RMS error of the swing, and the filter's cost per frame.

    python benchmarks/filtering.py [--seconds 4] [--supersample 4]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from jointvision.filters import AngleKalman, OneEuro
from jointvision.io.frame import Frame
from jointvision.joint import JointModel
from jointvision.pipeline.setup import calibrate_joint
from jointvision.pipeline.track import Tracker, apply_filter, track
from jointvision.sim.instrument import look_at
from jointvision.sim.render import render
from jointvision.sim.scenes import GEOMETRIES, SCENES, instrument, random_views, sim_camera, with_imaging

FPS = 30.0


def _views(spec, n: int, seed: int, angles: tuple[float, float]) -> list[Frame]:
    return [Frame(f.image, i / FPS, i) for i, f in
            enumerate(random_views(spec, "y", n, seed, angle_range_deg=angles, geometry=instrument("y")))]


def _sequence(spec, angles: np.ndarray, seed: int) -> list[Frame]:
    rng = np.random.default_rng(seed)
    cam = sim_camera(spec.width, spec.height)
    pose = look_at(float(np.mean(spec.distance_mm)), 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
    geom = instrument("y")
    return [Frame(render(cam, geom, pose, float(a), spec.imaging, rng).image, k / FPS, k, truth_deg=float(a))
            for k, a in enumerate(angles)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="length of the still recording")
    ap.add_argument("--swing-seconds", type=float, default=6.0)
    ap.add_argument("--supersample", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    spec = with_imaging(SCENES["far"], supersample=args.supersample)
    cam = sim_camera(spec.width, spec.height)
    model = JointModel(axis=tuple(GEOMETRIES["y"].hinge_axis))
    cal = calibrate_joint(model, cam, _views(spec, 30, args.seed + 100, (0.0, 0.0)),
                          _views(spec, 40, args.seed + 200, (-40.0, 40.0)))
    still = np.full(int(args.seconds * FPS), 10.0)
    t = np.arange(int(args.swing_seconds * FPS)) / FPS
    swing = 30.0 * np.sin(2 * np.pi * t / 2.0)
    rows = {}
    for name, angles in (("still", still), ("swing", swing)):
        frames = _sequence(spec, angles, args.seed + (1 if name == "still" else 2))
        rows[name] = [r for _, _, r in track(frames, Tracker(cal.model, cam, watch_axis=False))]
    print(f"far scene (32 px, noise 4, blur 1.0, JPEG 85), 30 fps; {cal.hinge_note or 'hinge used'}")
    print(f"{'filter':<10}{'still: std raw':>15}{'filtered':>10}{'ratio':>7}{'mean raw':>10}{'filtered':>10}"
          f"{'swing: RMS raw':>16}{'filtered':>10}{'ratio':>7}{'us/frame':>10}")
    for name, make in (("kalman", AngleKalman), ("one-euro", OneEuro)):
        res = {}
        cost = []
        for kind in ("still", "swing"):
            f = make()
            raw, filt, truth = [], [], []
            for r in rows[kind]:
                r = _copy(r)
                a_raw = r.angle_deg
                t0 = time.perf_counter()
                apply_filter(r, f)
                cost.append(time.perf_counter() - t0)
                if r.t_s >= 1.0 or kind == "swing" and r.t_s >= 0.5:
                    raw.append(math.nan if a_raw is None else a_raw)
                    filt.append(math.nan if r.angle_deg is None else r.angle_deg)
                    truth.append(r.true_angle_deg)
            res[kind] = (np.array(raw), np.array(filt), np.array(truth))
        raw, filt, truth = res["still"]
        s_raw, s_f = np.nanstd(raw - truth), np.nanstd(filt - truth)
        raw2, filt2, truth2 = res["swing"]
        r_raw, r_f = np.sqrt(np.nanmean((raw2 - truth2) ** 2)), np.sqrt(np.nanmean((filt2 - truth2) ** 2))
        print(f"{name:<10}{s_raw:15.3f}{s_f:10.3f}{s_f / s_raw:7.2f}{np.nanmean(raw - truth):+10.3f}"
              f"{np.nanmean(filt - truth):+10.3f}{r_raw:16.3f}{r_f:10.3f}{r_f / r_raw:7.2f}"
              f"{np.median(cost) * 1e6:10.1f}", flush=True)
    print("targets (kalman): still std after 1 s <= 0.25x the per-frame std, mean within 0.15 deg; swing RMS no "
          "worse than per frame (ratio <= 1); < 100 us per frame. Errors in deg against the true angle.")


def _copy(row):
    from dataclasses import replace

    return replace(row)


if __name__ == "__main__":
    main()
