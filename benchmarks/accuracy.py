"""Per-frame accuracy on the simulator's scenes, next to the naive algorithm of the reference work.

Per scene and hinge axis, the zero offset and the hinge are first measured with the functions behind
'jointvision zero' and 'jointvision hinge' (from views in several directions); then other random views
(distance, obliqueness, azimuth, roll and angle drawn anew for each frame) are estimated one by one, without
temporal filtering.
Printed: RMS and max error (deg), share of frames measured and share flagged ambiguous, for the pinned model
(hinge known), the rotation-only model, and the naive algorithm of the reference work (default
ArucoDetector corners, per-marker iterative PnP, R = Rp^T Rd) on the same frames.

    python benchmarks/accuracy.py [--frames 200] [--scenes near far hd] [--supersample 8]
        [--imaging highlight_level=90 falloff=4 blur_px=2.5]   (lit or defocused scenes: any Imaging field)
        [--refine lines]                                       (another corner refinement)

benchmarks/lighting_defocus.py compares corner refinements over the lit and defocused scenes.
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from jointvision.geometry import swing_twist
from jointvision.io.frame import Frame
from jointvision.joint import JointEstimator, JointModel, Status
from jointvision.joint.setup import PIN_MAX_RMS_MM
from jointvision.markers.detect import REFINE_METHODS, DetectorSettings, MarkerDetector
from jointvision.markers.dictionary import load_dictionary
from jointvision.markers.pose import marker_object_points
from jointvision.pipeline.setup import JointCalibration, calibrate_joint
from jointvision.sim.scenes import GEOMETRIES, SCENES, instrument, random_views, sim_camera, with_imaging


def naive_angle(image: np.ndarray, cam, axis: np.ndarray, detector: cv2.aruco.ArucoDetector,
                zero_R: np.ndarray) -> float:
    """The reference work's Algorithm 1: detect, one pose per marker, R = Rp^T Rd, angle about the axis."""
    corners, ids, _ = detector.detectMarkers(image)
    if ids is None:
        return math.nan
    found = {int(i): c.reshape(4, 2) for c, i in zip(corners, ids.reshape(-1), strict=True)}
    if 30 not in found or 42 not in found:
        return math.nan
    obj = marker_object_points(9.0)
    Rs = []
    for i in (30, 42):
        ok, rvec, _ = cv2.solvePnP(obj, found[i], cam.K, cam.dist, flags=cv2.SOLVEPNP_ITERATIVE)
        Rs.append(cv2.Rodrigues(rvec)[0])
    return math.degrees(swing_twist(Rs[0].T @ Rs[1] @ zero_R.T, axis)[0])


def _views(spec, axis: str, n: int, seed: int, angles: tuple[float, float]):
    for i, f in enumerate(random_views(spec, axis, n, seed, angle_range_deg=angles, geometry=instrument(axis))):
        yield Frame(f.image, i / 30.0, i)


def calibrate(spec, axis: str, seed: int, settings: DetectorSettings | None = None) -> JointCalibration:
    """Zero and hinge measured by the workflow behind 'zero' and 'hinge', from views in several directions
    (the instrument moved around in front of the camera, as the README advises): 30 frames locked at 0 deg,
    40 frames over -40..40 deg."""
    cam = sim_camera(spec.width, spec.height)
    model = JointModel(axis=tuple(GEOMETRIES[axis].hinge_axis))
    return calibrate_joint(model, cam, _views(spec, axis, 30, seed + 100, (0.0, 0.0)),
                           _views(spec, axis, 40, seed + 200, (-40.0, 40.0)), settings)


def _stats(err: list[float], flagged: int, frames: int) -> dict[str, float]:
    e = np.array(err)
    return {
        "rms": float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
        "max": float(np.abs(e).max()) if e.size else math.nan,
        "measured": e.size / frames,
        "flagged": flagged / frames,
    }


def run(scene: str, axis: str, frames: int, seed: int, supersample: int, imaging: dict | None = None,
        refine: str = "model") -> dict[str, dict[str, float]]:
    spec = with_imaging(SCENES[scene], supersample=supersample, **(imaging or {}))
    cam = sim_camera(spec.width, spec.height)
    d = load_dictionary("DICT_4X4_50")
    settings = DetectorSettings(refine=refine)
    cal = calibrate(spec, axis, seed, settings)
    pinned = cal.with_hinge_regardless()
    models = {"pinned": pinned, "rotation": pinned.without_hinge(), "saved": cal.model}
    ax = np.asarray(pinned.axis)
    naive_det = cv2.aruco.ArucoDetector(d.dictionary, cv2.aruco.DetectorParameters())
    err = {k: [] for k in models}
    flagged = dict.fromkeys(models, 0)
    nerr, ms = [], []
    zero_R = pinned.zero_R
    for f in random_views(spec, axis, frames, seed, geometry=instrument(axis)):
        det = MarkerDetector(d, (30, 42), cam, settings)
        dets = det.detect(f.image)
        for name, model in models.items():
            t0 = time.perf_counter()
            est = JointEstimator(model, cam.K).estimate(dets)
            if name == "saved":
                ms.append((time.perf_counter() - t0) * 1000)
            if est.has_angle:
                err[name].append(est.angle_deg - f.angle_deg)
            elif est.status == Status.AMBIGUOUS:
                flagged[name] += 1
        a = naive_angle(f.image, cam, ax, naive_det, zero_R)
        if math.isfinite(a):
            nerr.append(a - f.angle_deg)
    out = {k: _stats(err[k], flagged[k], frames) for k in models}
    out["naive"] = _stats(nerr, 0, frames)
    out["saved"]["ms"] = float(np.median(ms))
    out["pinned"]["hinge"] = cal.hinge.pin.misfit_text() if cal.hinge is not None and cal.hinge.pin else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--axes", nargs="+", default=["z", "y"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--supersample", type=int, default=8,
                    help="renderer subsamples per pixel side (8: the renderer's own edge error is 0.009 px RMS)")
    ap.add_argument("--imaging", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="change the scenes' imaging, e.g. highlight_level=90 falloff=4 blur_px=2.5")
    ap.add_argument("--refine", default="model", choices=REFINE_METHODS, help="corner refinement")
    args = ap.parse_args()
    imaging = {k: float(v) for k, v in (item.split("=", 1) for item in args.imaging)}
    if imaging:
        print("imaging: " + ", ".join(f"{k}={v:g}" for k, v in imaging.items()))
    print(f"{'scene':<6}{'axis':<5}{'model':<10}{'RMS deg':>9}{'max deg':>9}{'measured':>10}{'ambig.':>8}")
    for scene in args.scenes:
        n = args.frames if scene != "hd" else max(20, args.frames // 4)
        for axis in args.axes:
            r = run(scene, axis, n, args.seed, args.supersample, imaging, args.refine)
            for name in ("saved", "pinned", "rotation", "naive"):
                x = r[name]
                print(f"{scene:<6}{axis:<5}{name:<10}{x['rms']:9.3f}{x['max']:9.3f}{x['measured']:10.1%}"
                      f"{x['flagged']:8.1%}", flush=True)
            misfit = r["pinned"]["hinge"]
            print(f"{'':<11}estimation {r['saved']['ms']:.1f} ms/frame (median), hinge fit "
                  + (misfit if misfit is not None else "- (not measured)"), flush=True)
    print("targets: near RMS <= 0.12, max <= 0.4; far RMS <= 1.5, max <= 5, >= 98% measured; "
          "hd RMS <= 0.04, max <= 0.1 (deg)")
    print("models: saved = what 'zero' and 'hinge' write (the hinge only where the misfit its frames' noise "
          f"leaves unexplained is <= {PIN_MAX_RMS_MM} mm); pinned = with the hinge regardless; rotation = the same "
          "zero, no hinge; naive = the reference work's algorithm with the same zero")


if __name__ == "__main__":
    main()
