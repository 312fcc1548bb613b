"""Accuracy with the proximal marker glued off square: the hinge axis tilted in its frame, measured or not.

Per scene (near: 55 px markers; far: 32 px, noisy, JPEG) and tilt of the true hinge axis from the proximal
marker's y axis (0 = aligned, then 1, 3, 5 deg, towards the directions given, see
``InstrumentGeometry.axis_tilt_direction_deg``), the zero and the hinge are measured as in
``benchmarks/accuracy.py`` (30 frames at 0 deg, 40 frames over -40..40 deg, random views), then other random
views are estimated one by one. Models, each as 'zero' and 'hinge' save it (the hinge point only where the
pin model's misfit that its frames' noise leaves unexplained is within 0.1 mm):

  nominal     'hinge' locating the pin about the nominal axis (y), the axis not calibrated (before issue 14)
  calibrated  'hinge' measuring the axis direction from the sweep, then the pin about it
  true axis   the pin located about the true axis (a reference: what a perfect axis calibration gives)

Printed: RMS, max and 99th percentile of the error (deg) pooled over the seeds, share of frames measured,
the calibrated axis's error and its reported 1-sigma (deg), and RMS and max relative to the aligned scene's
calibrated model (targets: 1.2x and 1.5x).

    python benchmarks/axis_tilt.py [--frames 200] [--scenes near far] [--tilts 0 1 3 5] [--directions 70 0]
                                   [--seeds 1 2 3]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from jointvision.errors import MeasurementError
from jointvision.geometry import angle_between_deg
from jointvision.io.frame import Frame
from jointvision.joint import JointEstimator, JointModel
from jointvision.markers.detect import MarkerDetector
from jointvision.markers.dictionary import load_dictionary
from jointvision.pipeline.setup import calibrate_joint, measure_hinge
from jointvision.pipeline.track import Tracker
from jointvision.sim.scenes import SCENES, instrument, random_views, sim_camera, with_imaging


def _frames(spec, geom, n: int, seed: int, angles: tuple[float, float]) -> list[Frame]:
    views = random_views(spec, "y", n, seed, angle_range_deg=angles, geometry=geom)
    return [Frame(f.image, i / 30.0, i) for i, f in enumerate(views)]


def calibrations(spec, geom, seed: int) -> tuple[dict[str, JointModel], float, float]:
    """The three models of one scene (see the module doc), the calibrated axis's error and its 1-sigma."""
    cam = sim_camera(spec.width, spec.height)
    sweep = _frames(spec, geom, 40, seed + 200, (-40.0, 40.0))
    cal = calibrate_joint(JointModel(), cam, _frames(spec, geom, 30, seed + 100, (0.0, 0.0)), sweep)
    zeroed = cal.model.without_calibration()
    truth = replace(zeroed, calibrated_axis=tuple(float(v) for v in geom.true_axis))
    models = {"nominal": _pin_only(zeroed, sweep, cam), "calibrated": cal.model,
              "true axis": _pin_only(truth, sweep, cam)}
    return models, angle_between_deg(cal.hinge.axis.axis, geom.true_axis), cal.hinge.axis.sigma_deg


def _pin_only(model: JointModel, sweep: list[Frame], cam) -> JointModel:
    """'hinge' without the axis measurement: the pin located about the model's axis, kept where it fits. About
    a wrong axis the frames' angles are uncertain and the hinge may be refused altogether."""
    try:
        return measure_hinge(sweep, Tracker(model, cam), estimate_axis=False).apply(model)
    except MeasurementError:
        return model


def run(scene: str, tilt: float, direction: float, frames: int, seeds: list[int], supersample: int) -> dict:
    """Errors pooled over the seeds (each seed: its own calibration frames and test views)."""
    spec = with_imaging(SCENES[scene], supersample=supersample)
    cam = sim_camera(spec.width, spec.height)
    geom = instrument("y", axis_tilt_deg=tilt, axis_tilt_direction_deg=direction)
    d = load_dictionary("DICT_4X4_50")
    err: dict[str, list[float]] = {}
    axis_err, axis_sigma, pins = [], [], []
    for seed in seeds:
        models, e_axis, s_axis = calibrations(spec, geom, seed)
        axis_err.append(e_axis)
        axis_sigma.append(s_axis)
        pins.append(models["calibrated"].hinge_point_mm is not None)
        for f in random_views(spec, "y", frames, seed, geometry=geom):
            dets = MarkerDetector(d, (30, 42), cam).detect(f.image)
            for name, model in models.items():
                est = JointEstimator(model, cam.K).estimate(dets)
                if est.has_angle:
                    err.setdefault(name, []).append(est.angle_deg - f.angle_deg)
    out: dict = {}
    for name, e in err.items():
        a = np.array(e)
        out[name] = {
            "rms": float(np.sqrt(np.mean(a**2))) if a.size else math.nan,
            "max": float(np.abs(a).max()) if a.size else math.nan,
            "p99": float(np.percentile(np.abs(a), 99)) if a.size else math.nan,
            "measured": a.size / (frames * len(seeds)),
        }
    out["axis_err"] = float(np.sqrt(np.mean(np.square(axis_err))))
    out["axis_sigma"] = float(np.mean(axis_sigma))
    out["pin"] = f"{sum(pins)}/{len(pins)}"
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--scenes", nargs="+", default=["near", "far"])
    ap.add_argument("--tilts", nargs="+", type=float, default=[0.0, 1.0, 3.0, 5.0])
    ap.add_argument("--directions", nargs="+", type=float, default=[70.0, 0.0],
                    help="tilt directions, deg (for the y axis 0 = towards the marker's +z, 90 = towards +x)")
    ap.add_argument("--seeds", nargs="+", type=int, default=[1], help="errors are pooled over these seeds")
    ap.add_argument("--supersample", type=int, default=8)
    args = ap.parse_args()
    print(f"{'scene':<6}{'tilt':>5}{'dir':>5}  {'model':<11}{'RMS deg':>8}{'max deg':>8}{'p99 deg':>8}{'measured':>9}"
          f"{'RMS/al.':>8}{'max/al.':>8}{'axis err':>9}{'sigma':>7}  pin")
    for scene in args.scenes:
        aligned = None
        for tilt in args.tilts:
            for direction in args.directions if tilt else [0.0]:
                r = run(scene, tilt, direction, args.frames, args.seeds, args.supersample)
                if tilt == 0:
                    aligned = r["calibrated"]
                for name in ("nominal", "calibrated", "true axis"):
                    x = r[name]
                    ratio = (f"{x['rms'] / aligned['rms']:8.2f}{x['max'] / aligned['max']:8.2f}" if aligned
                             else f"{'':>16}")
                    extra = (f"{r['axis_err']:9.3f}{r['axis_sigma']:7.3f}  {r['pin']}"
                             if name == "calibrated" else "")
                    print(f"{scene:<6}{tilt:5.1f}{direction:5.0f}  {name:<11}{x['rms']:8.3f}{x['max']:8.3f}"
                          f"{x['p99']:8.3f}{x['measured']:9.1%}{ratio}{extra}", flush=True)
    print("RMS/al., max/al.: relative to the aligned scene's calibrated model (targets <= 1.2 and <= 1.5 for the "
          "calibrated model); axis err: angle between the calibrated and the true axis (RMS over seeds), sigma: "
          "its reported 1-sigma (mean); pin: calibrations whose hinge point was kept")


if __name__ == "__main__":
    main()
