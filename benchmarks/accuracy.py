"""Per-frame accuracy on the simulator's scenes, next to the naive algorithm of the reference work.

Prints, per scene and hinge axis: RMS and max error (deg), share of frames measured, share flagged, and the
same for the naive algorithm (default ArucoDetector corners, per-marker iterative PnP, R = Rp^T Rd) run on
the same frames. No temporal filtering: every frame is estimated on its own.

    python benchmarks/accuracy.py [--frames 200] [--scenes near far hd]
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from jointvision.detect import MarkerDetector
from jointvision.geometry import swing_twist
from jointvision.joint import JointEstimator, JointModel
from jointvision.markers import load_dictionary
from jointvision.pose import marker_object_points
from jointvision.sim.scenes import GEOMETRIES, SCENES, random_views, sim_camera, to_camera_model


def naive_angle(image: np.ndarray, cam, axis: np.ndarray, detector: cv2.aruco.ArucoDetector) -> float:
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
    return math.degrees(swing_twist(Rs[0].T @ Rs[1], axis)[0])


def run(scene: str, axis: str, frames: int, seed: int) -> dict[str, float]:
    spec = SCENES[scene]
    cam = to_camera_model(sim_camera(spec.width, spec.height))
    d = load_dictionary("DICT_4X4_50")
    ax = np.asarray(GEOMETRIES[axis].hinge_axis)
    model = JointModel(axis=tuple(ax))
    naive_det = cv2.aruco.ArucoDetector(d.dictionary, cv2.aruco.DetectorParameters())
    err, nerr, flagged, ms = [], [], 0, []
    for f in random_views(spec, axis, frames, seed):
        det = MarkerDetector(d, (30, 42), cam)
        t0 = time.perf_counter()
        est = JointEstimator(model, cam.K).estimate(det.detect(f.image))
        ms.append((time.perf_counter() - t0) * 1000)
        if est.has_angle:
            err.append(est.angle_deg - f.angle_deg)
        elif est.status == "ambiguous":
            flagged += 1
        a = naive_angle(f.image, cam, ax, naive_det)
        if math.isfinite(a):
            nerr.append(a - f.angle_deg)
    e, ne = np.array(err), np.array(nerr)
    return {
        "rms": float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
        "max": float(np.abs(e).max()) if e.size else math.nan,
        "measured": e.size / frames,
        "flagged": flagged / frames,
        "naive_rms": float(np.sqrt(np.mean(ne**2))) if ne.size else math.nan,
        "naive_max": float(np.abs(ne).max()) if ne.size else math.nan,
        "naive_measured": ne.size / frames,
        "ms": float(np.median(ms)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--axes", nargs="+", default=["z", "y"])
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    print(f"{'scene':<6}{'axis':<5}{'RMS deg':>9}{'max deg':>9}{'measured':>10}{'ambig.':>8}"
          f"{'| naive RMS':>12}{'max':>8}{'measured':>10}{'ms/frame':>10}")
    for scene in args.scenes:
        n = args.frames if scene != "hd" else max(20, args.frames // 4)
        for axis in args.axes:
            r = run(scene, axis, n, args.seed)
            print(f"{scene:<6}{axis:<5}{r['rms']:9.3f}{r['max']:9.3f}{r['measured']:10.1%}{r['flagged']:8.1%}"
                  f"{'|':>3}{r['naive_rms']:9.2f}{r['naive_max']:8.1f}{r['naive_measured']:10.1%}{r['ms']:10.1f}",
                  flush=True)
    print("targets: near RMS <= 0.12, max <= 0.4; far RMS <= 1.5, max <= 5, >= 98% measured; "
          "hd RMS <= 0.04, max <= 0.1 (deg)")


if __name__ == "__main__":
    main()
