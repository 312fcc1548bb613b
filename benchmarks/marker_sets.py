"""Marker sets: the angle's accuracy with two markers on each link, with all of them seen and with any one hidden.

Per view (seeded: distance within the scene's range, obliqueness 15-30 deg, any azimuth) the simulated
instrument carries a further marker on each link (ids 31 and 43, at ``sim.scenes.link_marker_place``). The
full set-up runs as a user would: 'learn-markers' on a tour of the instrument, 'zero', 'hinge', then the
joint swings +-40 deg with a 4 s period at 30 fps and is tracked with every marker seen, with each one hidden,
and with the first markers only (the two-marker joint). Printed per view and over all views: the RMS and max
error (deg) and the ratio to the all-seen RMS.

    python benchmarks/marker_sets.py [--views 4] [--scene near] [--duration-s 4]
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Iterator

import numpy as np

from jointvision.io.frame import Frame
from jointvision.joint.model import JointModel, LinkMarker
from jointvision.pipeline.setup import hinge_model, learn_markers_model, zero_model
from jointvision.pipeline.track import Tracker
from jointvision.sim.motion import Motion
from jointvision.sim.scenes import SCENES, instrument, sequence, sim_camera, with_link_markers

HIDE = {"all seen": (), "30 hidden": (30,), "31 hidden": (31,), "42 hidden": (42,), "43 hidden": (43,),
        "first markers only": (31, 43)}


def _frames(motion: Motion, scene: str, seed: int, view: dict, tour: bool = False) -> Iterator[Frame]:
    geom = with_link_markers(instrument("y"), (31,), (43,))
    for i, (t, f) in enumerate(sequence(motion, "y", scene, seed, geometry=geom, tour=tour, **view)):
        yield Frame(f.image, t, i, "", truth_deg=f.angle_deg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--scene", default="near", choices=list(SCENES))
    ap.add_argument("--duration-s", type=float, default=4.0)
    args = ap.parse_args()
    spec = SCENES[args.scene]
    cam = sim_camera(spec.width, spec.height)
    rng = np.random.default_rng(0)
    errors: dict[str, list[float]] = {k: [] for k in HIDE}
    print(f"scene {args.scene}; per view: RMS / max error (deg), and RMS over the all-seen RMS")
    for v in range(args.views):
        view = dict(distance_mm=float(rng.uniform(*spec.distance_mm)), oblique_deg=float(rng.uniform(15, 30)),
                    azimuth_deg=float(rng.uniform(0, 360)))
        t0 = time.perf_counter()
        model = JointModel(proximal_markers=(LinkMarker(31),), distal_markers=(LinkMarker(43),))
        model, _ = learn_markers_model(model, cam, _frames(Motion(duration_s=4.0, amplitude_deg=30.0), args.scene,
                                                            10 * v, view, tour=True))
        model, _ = zero_model(model, cam, _frames(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=15),
                                                  args.scene, 10 * v + 1, view))
        model, _ = hinge_model(model, cam, _frames(Motion(kind="sweep", amplitude_deg=40.0, step_deg=10.0,
                                                          frames_per_angle=2), args.scene, 10 * v + 2, view))
        motion = Motion(duration_s=args.duration_s, amplitude_deg=40.0, period_s=4.0)
        frames = list(_frames(motion, args.scene, 10 * v + 3, view))
        tracker = Tracker(model, cam, watch_axis=False)
        dets = [tracker.detect(f.image) for f in frames]
        line = []
        rms0 = float("nan")
        for name, hide in HIDE.items():
            est = Tracker(model, cam, watch_axis=False)
            est.detect(frames[0].image)
            e = []
            for f, d in zip(frames, dets, strict=True):
                r = est.estimator.estimate([x for x in d if x.marker_id not in hide], f.t_s)
                e.append(r.angle_deg - f.truth_deg if r.has_angle else math.nan)
            e = np.array(e)
            errors[name] += list(e)
            rms = float(np.sqrt(np.nanmean(e**2)))
            rms0 = rms if not hide else rms0
            line.append(f"{name} {rms:.3f}/{np.nanmax(np.abs(e)):.3f} ({rms / rms0:.2f}x, {np.isnan(e).sum()} none)")
        print(f"view {v} (distance {view['distance_mm']:.0f} mm, oblique {view['oblique_deg']:.0f} deg, azimuth "
              f"{view['azimuth_deg']:.0f} deg; {time.perf_counter() - t0:.0f} s): " + "; ".join(line), flush=True)
    print("all views:")
    base = float(np.sqrt(np.nanmean(np.square(errors["all seen"]))))
    for name, e in errors.items():
        a = np.array(e)
        rms = float(np.sqrt(np.nanmean(a**2)))
        print(f"  {name:20s} RMS {rms:.3f}  max {np.nanmax(np.abs(a)):.3f}  ({rms / base:.2f}x the all-seen RMS; "
              f"{np.isnan(a).sum()} frames without an angle)")


if __name__ == "__main__":
    main()
