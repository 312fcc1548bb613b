"""Accuracy under endoscope lighting and defocus: corner refinements compared on the same frames.

Per condition (lighting or blur changed, nothing else), frames are rendered once and every refinement
method sees the same ones: the zero offset and the hinge are measured with the functions behind
'jointvision zero' and 'jointvision hinge' on their own frames (30 locked at 0 deg, 40 over -40..40 deg,
views in several directions), then random views are estimated one by one (a fresh detector and estimator
per frame, the model 'hinge' would save), as in benchmarks/accuracy.py.

Printed per scene, condition and method: RMS, max and mean error (deg), the median of the reported
sigma_deg and RMS / median sigma (honest: 0.7-1.4), the median estimated blur (px, where the method
estimates it), the share of frames measured, and the median refinement time per marker (ms).

    python benchmarks/lighting_defocus.py [--frames 100] [--hd-frames 40] [--scenes near hd]
        [--methods lines model] [--supersample 4] [--conditions even highlight "blur 2.5"]
"""

from __future__ import annotations

import argparse
import math

import cv2
import numpy as np

from jointvision.io.frame import Frame
from jointvision.joint import JointEstimator, JointModel, Status
from jointvision.markers.detect import DetectorSettings, MarkerDetector
from jointvision.markers.dictionary import load_dictionary
from jointvision.pipeline.setup import calibrate_joint
from jointvision.sim.scenes import GEOMETRIES, SCENES, instrument, random_views, sim_camera, with_imaging

LIGHTING = {
    "even": {},
    "fall-off": {"falloff": 4.0},
    "highlight": {"highlight_level": 90.0},
    "both": {"falloff": 4.0, "highlight_level": 90.0},
}
CONDITIONS = {
    "near": {**LIGHTING, **{f"blur {b}": {"blur_px": b} for b in (0.7, 1.0, 1.5, 2.0, 2.5)}},
    "hd": {**LIGHTING, **{f"blur {b}": {"blur_px": float(b)} for b in (3, 5, 6)}},
}
AXIS = "y"


def _frames(spec, n: int, seed: int, angles: tuple[float, float]) -> list[Frame]:
    views = random_views(spec, AXIS, n, seed, angle_range_deg=angles, geometry=instrument(AXIS))
    return [Frame(f.image, i / 30.0, i) for i, f in enumerate(views)]


def calibrate(cam, method: str, zero_frames: list[Frame], hinge_frames: list[Frame]) -> JointModel:
    """Zero and hinge as 'zero' and 'hinge' measure and save them (the hinge only where the pin fits)."""
    model = JointModel(axis=tuple(GEOMETRIES[AXIS].hinge_axis))
    return calibrate_joint(model, cam, zero_frames, hinge_frames, DetectorSettings(refine=method)).model


def run(scene: str, changes: dict, methods: list[str], frames: int, seed: int, supersample: int) -> dict:
    spec = with_imaging(SCENES[scene], supersample=supersample, **changes)
    cam = sim_camera(spec.width, spec.height)
    dictionary = load_dictionary("DICT_4X4_50")
    zero_frames = _frames(spec, 30, seed + 100, (0.0, 0.0))
    hinge_frames = _frames(spec, 40, seed + 200, (-40.0, 40.0))
    models = {m: calibrate(cam, m, zero_frames, hinge_frames) for m in methods}
    del zero_frames, hinge_frames
    res = {m: {"err": [], "sigma": [], "blur": [], "refine_ms": [], "flagged": 0} for m in methods}
    for f in random_views(spec, AXIS, frames, seed, geometry=instrument(AXIS)):
        gray = f.image if f.image.ndim == 2 else cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
        for m in methods:
            det = MarkerDetector(dictionary, (30, 42), cam, DetectorSettings(refine=m, roi_tracking=False))
            dets = det.detect(gray)
            if dets:
                res[m]["refine_ms"].append(det.last_timing["refine_ms"] / len(dets))
            est = JointEstimator(models[m], cam.K).estimate(dets)
            res[m]["blur"] += [d.blur_px for d in dets if math.isfinite(getattr(d, "blur_px", math.nan))]
            if est.has_angle:
                res[m]["err"].append(est.angle_deg - f.angle_deg)
                res[m]["sigma"].append(est.sigma_deg)
            elif est.status == Status.AMBIGUOUS:
                res[m]["flagged"] += 1
    out = {}
    for m, r in res.items():
        e = np.array(r["err"])
        rms = float(np.sqrt(np.mean(e**2))) if e.size else math.nan
        sig = float(np.median(r["sigma"])) if r["sigma"] else math.nan
        out[m] = {
            "rms": rms,
            "max": float(np.abs(e).max()) if e.size else math.nan,
            "mean": float(e.mean()) if e.size else math.nan,
            "sigma": sig,
            "ratio": rms / sig if sig > 0 else math.nan,
            "blur": float(np.median(r["blur"])) if r["blur"] else math.nan,
            "measured": e.size / frames,
            "flagged": r["flagged"] / frames,
            "refine_ms": float(np.median(r["refine_ms"])) if r["refine_ms"] else math.nan,
            "hinge": models[m].hinge_point_mm is not None,
        }
    return out


def _f(x: float, fmt: str) -> str:
    return format(x, fmt) if math.isfinite(x) else "-"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100, help="test frames per condition, 640x480 scenes")
    ap.add_argument("--hd-frames", type=int, default=40, help="test frames per condition, hd scene")
    ap.add_argument("--scenes", nargs="+", default=["near", "hd"], choices=list(CONDITIONS))
    ap.add_argument("--methods", nargs="+", default=["lines", "model"])
    ap.add_argument("--conditions", nargs="+", default=None, help="only these conditions (e.g. even 'blur 2.5')")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--supersample", type=int, default=4)
    args = ap.parse_args()
    print(f"{'scene':<6}{'condition':<11}{'method':<8}{'RMS':>7}{'max':>7}{'mean':>8}{'med sig':>8}"
          f"{'RMS/sig':>8}{'blur px':>8}{'meas.':>7}{'ambig':>6}{'ref ms':>7}{'hinge':>6}")
    for scene in args.scenes:
        n = args.frames if scene != "hd" else args.hd_frames
        for cond, changes in CONDITIONS[scene].items():
            if args.conditions and cond not in args.conditions:
                continue
            r = run(scene, changes, args.methods, n, args.seed, args.supersample)
            for m in args.methods:
                x = r[m]
                print(f"{scene:<6}{cond:<11}{m:<8}{_f(x['rms'], '7.3f')}{_f(x['max'], '7.3f')}"
                      f"{_f(x['mean'], '+8.3f')}{_f(x['sigma'], '8.3f')}{_f(x['ratio'], '8.2f')}"
                      f"{_f(x['blur'], '8.2f'):>8}{x['measured']:7.0%}{x['flagged']:6.0%}"
                      f"{_f(x['refine_ms'], '7.2f')}{'yes' if x['hinge'] else 'no':>6}", flush=True)
    print("errors in deg (angle - truth, axis y); med sig: median sigma_deg; blur px: median estimated blur "
          "sigma; ref ms: median refinement time per marker; hinge: the calibration kept the hinge")


if __name__ == "__main__":
    main()
