"""Accuracy on real photos: relative angles of marker pairs on a printed ChArUco board against a bundle adjustment.

The board (14 real 1280x720 views of an A4 ChArUco board, 7x5 squares of 30 mm, 21 mm DICT_4X4_50 markers) is
paper and not flat: the truth of a pair's relative rotation comes from a bundle adjustment of all the views
(``jointvision.validation.bundle``: every marker and chessboard corner a free 3D point, every view's pose and
the camera fitted), each marker's frame fitted to its 4 adjusted corners. The markers do not move on the
board, so with the true relative rotation as the zero offset the true angle is 0 about any axis.

Printed:
  1. the bundle adjustment: RMS reprojection error (px) with the camera refined and held at the published
     intrinsics, the points' out-of-plane range (mm), the pairs' true relative rotations;
  2. angle errors (deg) for 6 marker pairs x 3 hinge axes (x, y, z of the proximal marker frame) in every
     view showing both markers: jointvision's Tracker with the true zero offset and without a zero file
     (the error then against the true angle about the axis), and a per-marker baseline (OpenCV sub-pixel
     corners, each marker's two IPPE poses, the best of the four pairs chosen with the truth: an oracle no
     real algorithm reaches), as RMS, p95 and max |error|, with the share of jointvision's errors within 2
     sigma_deg and its flags;
  3. the per-corner error budget of OpenCV's sub-pixel corners and of jointvision's edge-model corners
     against two references (the full bundle adjustment, and one of the chessboard saddle corners alone,
     which blur and dot gain leave in place): RMS, median, the mean shift of the marker's sides along their
     outward normal (positive: the black grows), its spread between sides and the scatter (noise);
  4. the same angle figures on two of OpenCV's own photos of flat sheets (singlemarkersoriginal.jpg,
     gboriginal.jpg; true relative rotation the identity).

    python benchmarks/real_photos.py [--data /work/shared/data] [--quick] [--camera author|bundle]

``--quick`` uses 5 of the 14 views (a smoke test, about 10 s); the full run takes about 20 s on a 2-core
machine once numba's cache holds the edge model's kernels (the first run compiles them: a minute more).
Deterministic: no random draws; the same files give the same figures.
"""

from __future__ import annotations

import argparse
import itertools
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

from jointvision.camera.model import CameraModel
from jointvision.geometry import rotation_angle_deg, swing_twist
from jointvision.joint.estimator import JointEstimator
from jointvision.joint.model import JointModel
from jointvision.markers.detect import QUALITY_FALLBACK, QUALITY_OK, DetectorSettings, MarkerDetection, MarkerDetector
from jointvision.markers.dictionary import load_dictionary
from jointvision.pipeline.track import Tracker
from jointvision.validation.bundle import (
    CHESS_CORNER,
    MARKER_CORNER,
    BoardView,
    BundleResult,
    bundle_adjust,
    charuco_detector,
    charuco_points,
    detect_charuco_view,
    marker_frame,
)

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"  # the shared data beside the clone
SQUARES, SQUARE_MM, MARKER_MM = (7, 5), 30.0, 21.0
#: the published calibration of the RealSense colour stream (data README)
AUTHOR_K = np.array([[898.2901356638941, 0.0, 649.371657737409], [0.0, 901.0697876361766, 362.5268973880825],
                     [0.0, 0.0, 1.0]])
AUTHOR_DIST = np.array([0.011920619862781767, 0.7232055926401535, 0.000361752993942482, -0.0003816191829886648,
                        -2.467262399559611])
#: (proximal, distal): neighbours at different places of the board (same row 60 mm apart, or diagonal 42 mm)
PAIRS = ((0, 1), (3, 7), (7, 8), (8, 12), (9, 13), (14, 15))
AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
QUICK_VIEWS = ("calib_000.png", "calib_006.png", "calib_012.png", "calib_018.png", "calib_024.png")
#: an error above this (deg) counts as a flip to the wrong planar pose
FLIP_DEG = 10.0


def author_camera() -> CameraModel:
    return CameraModel(AUTHOR_K, AUTHOR_DIST, 1280, 720)


def board() -> cv2.aruco.CharucoBoard:
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    return cv2.aruco.CharucoBoard(SQUARES, SQUARE_MM, MARKER_MM, dictionary)


def read_gray(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise SystemExit(f"cannot read {path}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


# -- statistics -------------------------------------------------------------------------------------------------
@dataclass
class Errors:
    """Angle errors of one method (deg), with jointvision's sigma_deg and flags."""

    err: list[float]
    sigma: list[float]
    flagged: int = 0
    tried: int = 0

    def row(self, name: str) -> str:
        e = np.abs(np.array(self.err))
        if not e.size:
            return f"{name:<40}{'-':>6}"
        s = np.array(self.sigma)
        within = f"{np.mean(e <= 2 * s):8.1%}" if s.size and np.all(np.isfinite(s)) else f"{'-':>8}"
        ratio = f"{np.sqrt(np.mean(e**2)) / np.median(s):8.2f}" if s.size and np.all(np.isfinite(s)) else f"{'-':>8}"
        return (f"{name:<40}{e.size:6d}{math.sqrt(np.mean(e**2)):8.3f}{np.percentile(e, 95):8.3f}{e.max():8.3f}"
                f"{np.mean(e > FLIP_DEG):7.1%}{within}{ratio}{self.flagged:6d}")


HEADER = (f"{'method / variant / axis':<40}{'n':>6}{'RMS':>8}{'p95':>8}{'max':>8}{'flip':>7}{'<=2sig':>8}"
          f"{'RMS/sig':>8}{'flag':>6}")
LEGEND = ("(deg; flip: |error| > 10 deg; <=2sig: share of |error| <= 2 sigma_deg; RMS/sig: RMS error over the "
          "median sigma_deg (1 if sigma_deg is right); flag: frames without an angle, e.g. ambiguous)")


def print_errors(groups: dict[str, Errors]) -> None:
    print(HEADER)
    for name, e in groups.items():
        print(e.row(name))
    print(LEGEND)


# -- truth ------------------------------------------------------------------------------------------------------
def relative_truth(ba: BundleResult, pts, pair: tuple[int, int]) -> np.ndarray:
    """prox_R_dist (3, 3) of a pair from the adjusted corners."""
    Tp = marker_frame(ba.points_mm[pts.marker_points(pair[0])], MARKER_MM)
    Td = marker_frame(ba.points_mm[pts.marker_points(pair[1])], MARKER_MM)
    return Tp[:3, :3].T @ Td[:3, :3]


def truth_angle_deg(R: np.ndarray, axis: tuple[float, float, float]) -> float:
    return math.degrees(swing_twist(R, np.asarray(axis))[0])


def ippe_poses(corners_px: np.ndarray, camera: CameraModel, marker_mm: float) -> list[np.ndarray]:
    """Both IPPE_SQUARE rotations cam_R_marker (3, 3) of a marker's distorted corners (4, 2)."""
    h = marker_mm / 2.0
    obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    n, rvecs, _, _ = cv2.solvePnPGeneric(obj, corners_px.reshape(4, 1, 2), camera.K, camera.dist,
                                         flags=cv2.SOLVEPNP_IPPE_SQUARE)
    return [cv2.Rodrigues(r)[0] for r in rvecs[:n]]


def oracle_and_naive(cp: np.ndarray, cd: np.ndarray, camera: CameraModel, R_true: np.ndarray, marker_mm: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """prox_R_dist of the best of the four IPPE pose pairs (chosen with the truth) and of each marker's best
    solution (the first IPPE returns, lowest reprojection error)."""
    Rp, Rd = ippe_poses(cp, camera, marker_mm), ippe_poses(cd, camera, marker_mm)
    cands = [a.T @ b for a in Rp for b in Rd]
    best = min(cands, key=lambda R: rotation_angle_deg(R @ R_true.T))
    return best, Rp[0].T @ Rd[0]


def wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


# -- the board's photos -----------------------------------------------------------------------------------------
#: the marker side the tracker is told (mm): the board's layout by default, ``--marker-mm`` for the print's
TRACKED_MM = [MARKER_MM]


def board_model(pair: tuple[int, int], axis: tuple[float, float, float]) -> JointModel:
    # each marker sits in a 30 mm white square of the board: its platform
    return JointModel(dictionary="DICT_4X4_50", proximal_id=pair[0], distal_id=pair[1], marker_mm=TRACKED_MM[0],
                      platform_mm=SQUARE_MM, axis=axis)


def run_bundles(images: dict[str, np.ndarray]) -> dict:
    b = board()
    pts = charuco_points(b)
    det = charuco_detector(b)
    views = [detect_charuco_view(img, b, pts, name, det) for name, img in images.items()]
    chess_views = [BoardView(v.point_index[pts.kind[v.point_index] == CHESS_CORNER],
                             v.image_px[pts.kind[v.point_index] == CHESS_CORNER], v.name) for v in views]
    cam = author_camera()
    t0 = time.perf_counter()
    out = {
        "pts": pts, "views": views,
        "free": bundle_adjust(views, pts, cam),
        "held": bundle_adjust(views, pts, cam, fix_camera=True),
        "flat": bundle_adjust(views, pts, cam, fix_points=True),
        "saddle": bundle_adjust(chess_views, pts, cam),
    }
    if len(views) >= 4:  # the truth's own precision: the even and the odd views adjusted apart
        out["halves"] = [bundle_adjust(views[k::2], pts, cam) for k in (0, 1)]
    out["seconds"] = time.perf_counter() - t0
    return out


def plane_deviation_mm(points: np.ndarray) -> np.ndarray:
    """Signed distances (n,) of points (n, 3) from their least-squares plane, mm (positive: towards -z, the
    board's printed face)."""
    c = points.mean(0)
    n = np.linalg.svd(points - c)[2][2]
    n = n if n[2] < 0 else -n
    return (points - c) @ n


def print_bundle(ba: dict) -> None:
    pts = ba["pts"]
    n_obs = sum(len(v.point_index) for v in ba["views"])
    print(f"bundle adjustment: {len(ba['views'])} views, {n_obs} corners, {pts.count} free points "
          f"({ba['seconds']:.1f} s for all fits)")
    print(f"{'fit':<44}{'RMS px':>8}{'markers':>9}{'saddles':>9}   camera fx fy cx cy / k1 k2 p1 p2 k3")
    for key, label in (("free", "all corners, camera refined (the truth)"), ("held", "all corners, camera held"),
                       ("flat", "points held flat (nominal), camera refined"),
                       ("saddle", "saddle corners only, camera refined")):
        r: BundleResult = ba[key]
        c = r.camera_params
        print(f"{label:<44}{r.rms_px:8.3f}{r.rms_marker_px:9.3f}{r.rms_chess_px:9.3f}   "
              f"{c[0]:.1f} {c[1]:.1f} {c[2]:.1f} {c[3]:.1f} / {c[4]:.4f} {c[5]:.3f} {c[6]:.5f} {c[7]:.5f} {c[8]:.2f}"
              + ("" if r.success else "  (not converged)"))
    free: BundleResult = ba["free"]
    dev = plane_deviation_mm(free.points_mm)
    shift = np.linalg.norm(free.points_mm - pts.nominal_mm, axis=1)
    print(f"points off their best plane: {dev.min():+.2f} .. {dev.max():+.2f} mm (range {np.ptp(dev):.2f} mm); "
          f"off the nominal board: max {shift.max():.2f} mm")
    ids = np.unique(pts.marker_id[pts.kind == MARKER_CORNER])
    sides = [np.linalg.norm(np.diff(free.points_mm[pts.marker_points(int(i))][[0, 1, 2, 3, 0]], axis=0), axis=1)
             for i in ids]
    chess = free.points_mm[pts.kind == CHESS_CORNER].reshape(SQUARES[1] - 1, SQUARES[0] - 1, 3)
    squares = np.r_[np.linalg.norm(np.diff(chess, axis=1), axis=2).ravel(),
                    np.linalg.norm(np.diff(chess, axis=0), axis=2).ravel()]
    print(f"adjusted sizes: marker sides {np.mean(sides):.3f} mm (nominal {MARKER_MM:g}, spread {np.std(sides):.3f}), "
          f"chessboard squares {np.mean(squares):.3f} mm (nominal {SQUARE_MM:g}, spread {np.std(squares):.3f})")
    print("true relative rotations (rotation angle, deg) and the angles about x, y, z with a zero of identity; "
          "how much the relative rotation moves with the camera held, and between the even and the odd views adjusted "
          "apart (deg: the truth's own precision is about the latter over 2)")
    for pair in PAIRS:
        R = relative_truth(free, pts, pair)
        Rh = relative_truth(ba["held"], pts, pair)
        ang = " ".join(f"{a}:{truth_angle_deg(R, v):+6.2f}" for a, v in AXES.items())
        halves = ""
        if "halves" in ba:
            Ra, Rb = (relative_truth(h, pts, pair) for h in ba["halves"])
            d = Ra @ Rb.T
            halves = "   halves differ " + " ".join(f"{a}:{truth_angle_deg(d, v):+.3f}" for a, v in AXES.items())
        print(f"  pair {pair[0]:2d}-{pair[1]:<2d} {rotation_angle_deg(R):5.2f}   {ang}   camera held moves it "
              f"{rotation_angle_deg(R @ Rh.T):.3f}{halves}")


def track_board(images: dict[str, np.ndarray], ba: dict, camera: CameraModel) -> dict:
    """jointvision and the per-marker baselines on every view and pair."""
    pts, free = ba["pts"], ba["free"]
    views = {v.name: v for v in ba["views"]}
    groups: dict[str, Errors] = {}

    def g(name: str) -> Errors:
        return groups.setdefault(name, Errors([], []))

    quality: dict[int, dict[str, int]] = {}
    flags: dict[str, list[str]] = {}
    units: dict[str, list[float]] = {}
    for pair in PAIRS:
        R_true = relative_truth(free, pts, pair)
        zero_models = {a: board_model(pair, v).with_zero(R_true, 0.0, 1) for a, v in AXES.items()}
        plain_models = {a: board_model(pair, v) for a, v in AXES.items()}
        for name, img in images.items():
            v = views[name]
            obs = {}
            for i in pair:
                idx = pts.marker_points(i)
                where = [np.flatnonzero(v.point_index == p) for p in idx]
                if all(w.size for w in where):
                    obs[i] = v.image_px[[w[0] for w in where]]
            # jointvision: a new Tracker per view (independent photos, no prior from a previous frame)
            tracker = Tracker(zero_models["x"], camera, watch_axis=False)
            est0 = tracker.process(img, None)
            dets = list(est0.detections)
            for d in dets:
                q = quality.setdefault(d.marker_id, {})
                q[d.quality] = q.get(d.quality, 0) + 1
            if {d.marker_id for d in dets} >= set(pair):
                for a, v_axis in AXES.items():
                    for variant, models, truth in (("true zero", zero_models, 0.0),
                                                   ("no zero file", plain_models, truth_angle_deg(R_true, v_axis))):
                        est = est0 if (variant, a) == ("true zero", "x") else \
                            JointEstimator(models[a], tracker.estimator.K).estimate(dets)
                        for key in (f"jointvision, {variant}", f"jointvision, {variant}, {a}"):
                            e = g(key)
                            e.tried += 1
                            if est.has_angle:
                                e.err.append(wrap_deg(est.angle_deg - truth))
                                e.sigma.append(est.sigma_deg)
                                if key.count(",") == 1:  # the angle's 1-sigma per px of corner noise (deg/px)
                                    units.setdefault(key, []).append(_sigma_unit_deg(models[a], tracker, est))
                            else:
                                e.flagged += 1
                                if key.count(",") == 2:
                                    flags.setdefault(str(est.status), []).append(
                                        f"{name[6:9]}:{pair[0]}-{pair[1]}:{a}:{variant.split()[0]}")
            if len(obs) == 2:
                R_or, R_nv = oracle_and_naive(obs[pair[0]], obs[pair[1]], camera, R_true, MARKER_MM)
                for a, v_axis in AXES.items():
                    for key, R in (("oracle IPPE pair", R_or), ("naive IPPE (best each)", R_nv)):
                        err = truth_angle_deg(R @ R_true.T, v_axis)
                        g(f"{key}").err.append(err)
                        g(f"{key}, {a}").err.append(err)
    return {"groups": groups, "quality": quality, "flags": flags, "units": units}


def _sigma_unit_deg(model: JointModel, tracker: Tracker, est: object) -> float:
    """The hinge fit's own 1-sigma of the angle per px of independent corner noise (deg/px) at the estimate."""
    by_id = {d.marker_id: d for d in est.detections}  # type: ignore[attr-defined]
    estimator = JointEstimator(model, tracker.estimator.K)
    return math.degrees(estimator.angle_sigma_unit(est.cam_T_prox, est.cam_T_dist,  # type: ignore[attr-defined]
                                                   by_id[model.proximal_id].corners_ideal_px,
                                                   by_id[model.distal_id].corners_ideal_px))


def print_bound(tracking: dict, neutral: dict) -> None:
    """What the corner scatter measured on these photos allows: the hinge fit's 1-sigma per px of corner noise
    at every estimate times the edge model's measured scatter per coordinate, as an RMS over the estimates,
    against the RMS error reached."""
    whole = neutral["jointvision edge model"][0] / math.sqrt(2.0)  # px per coordinate
    shape = neutral["jointvision edge model"][3]
    for key, unit in sorted(tracking["units"].items()):
        err = np.array(tracking["groups"][key].err)
        reached = math.sqrt(float(np.mean(err**2)))
        for what, noise in (("all of the scatter", whole), ("its shape part", shape)):
            bound = noise * math.sqrt(float(np.mean(np.square(unit))))
            print(f"{key:<30} {what:<19} {noise:.3f} px: bound {bound:6.3f} deg RMS, reached {reached:6.3f} "
                  f"({reached / bound:.2f} x the bound)")


def print_tracking(res: dict) -> None:
    groups = res["groups"]
    rank = {"jointvision": 0, "oracle IPPE pair": 1, "naive IPPE (best each)": 2}
    print_errors({k: groups[k] for k in sorted(groups, key=lambda k: (rank[k.split(",")[0]], k))})
    for status, where in res["flags"].items():
        print(f"without an angle ({status}): {len(where)} (view:pair:axis:variant) " + " ".join(where))
    q = res["quality"]
    total = sum(sum(v.values()) for v in q.values())
    fb = sum(v.get(QUALITY_FALLBACK, 0) for v in q.values())
    other = sum(n for v in q.values() for k, n in v.items() if k not in (QUALITY_OK, QUALITY_FALLBACK))
    print(f"edge quality of the tracked markers: {total} detections, {fb} fallback ({fb / max(total, 1):.1%}), "
          f"{other} weak side or unrefined")
    flagged = {i: {k: n for k, n in v.items() if k != QUALITY_OK} for i, v in sorted(q.items())}
    print("  per marker (not ok): " + ", ".join(f"{i}: " + " ".join(f"{k} {n}" for k, n in v.items())
                                                 for i, v in flagged.items() if v))


# -- per-corner error budget ------------------------------------------------------------------------------------
def _interior_reference(saddle: BundleResult, pts) -> dict[int, np.ndarray]:
    """The corners (4, 3) of every marker whose white square has four chessboard corners, interpolated
    bilinearly between the saddle-only adjustment's chessboard corners (they do not depend on the markers'
    corner detection)."""
    first = int(np.sum(pts.kind == MARKER_CORNER))
    nx = SQUARES[0] - 1
    out = {}
    for i in np.unique(pts.marker_id[pts.kind == MARKER_CORNER]):
        idx = pts.marker_points(int(i))
        nom = pts.nominal_mm[idx]
        c, r = (np.floor(nom.min(0)[:2] / SQUARE_MM)).astype(int)
        if not (1 <= c <= SQUARES[0] - 2 and 1 <= r <= SQUARES[1] - 2):
            continue
        q = [first + (r + dy - 1) * nx + (c + dx - 1) for dy in (0, 1) for dx in (0, 1)]
        P00, P10, P01, P11 = (saddle.points_mm[k] for k in q)
        u = (nom[:, 0] - c * SQUARE_MM) / SQUARE_MM
        v = (nom[:, 1] - r * SQUARE_MM) / SQUARE_MM
        out[int(i)] = ((1 - u) * (1 - v))[:, None] * P00 + (u * (1 - v))[:, None] * P10 + \
            ((1 - u) * v)[:, None] * P01 + (u * v)[:, None] * P11
    return out


def _side_offsets(obs: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per side (4,): the observed side's mean shift from the reference side along its outward normal (px)."""
    centre = ref.mean(0)
    out = np.zeros(4)
    for k in range(4):
        a, b = ref[k], ref[(k + 1) % 4]
        t = (b - a) / np.linalg.norm(b - a)
        n = np.array([t[1], -t[0]])
        if n @ ((a + b) / 2 - centre) < 0:
            n = -n
        out[k] = 0.5 * ((obs[k] - a) @ n + (obs[(k + 1) % 4] - b) @ n)
    return out


def corner_budget(images: dict[str, np.ndarray], ba: dict, camera: CameraModel) -> dict:
    pts, free, saddle = ba["pts"], ba["free"], ba["saddle"]
    views = {v.name: (k, v) for k, v in enumerate(ba["views"])}
    interior = _interior_reference(saddle, pts)
    ids = sorted(int(i) for i in np.unique(pts.marker_id[pts.kind == MARKER_CORNER]))
    model = board_model((0, 1), AXES["x"])
    settings = DetectorSettings(platform_margin=model.platform_margin, roi_tracking=False)
    dictionary = load_dictionary("DICT_4X4_50")
    # records: (method, reference) -> list of (marker, view, corner errors (4, 2), side offsets (4,))
    rec: dict[tuple[str, str], list] = {}
    edge_quality: dict[str, int] = {}
    detections: dict[str, dict[int, MarkerDetection]] = {}
    for name, img in images.items():
        k, v = views[name]
        found = detections[name] = {d.marker_id: d for d in MarkerDetector(dictionary, ids, camera,
                                                                           settings).detect(img)}
        for i in ids:
            idx = pts.marker_points(i)
            where = [np.flatnonzero(v.point_index == p) for p in idx]
            methods = {}
            if all(w.size for w in where):
                methods["OpenCV cornerSubPix"] = v.image_px[[w[0] for w in where]]
            if i in found:
                edge_quality[found[i].quality] = edge_quality.get(found[i].quality, 0) + 1
                if found[i].quality == QUALITY_OK:
                    methods["jointvision edge model"] = found[i].corners_px
                else:
                    methods["jointvision, not refined ok"] = found[i].corners_px
            refs = {"bundle (all corners)": free.project(k, free.points_mm[idx])}
            if i in interior:
                refs["saddles (interior markers)"] = saddle.project(k, interior[i])
            for mname, c in methods.items():
                for rname, ref in refs.items():
                    scale = np.mean(np.linalg.norm(np.diff(ref[[0, 1, 2, 3, 0]], axis=0), axis=1)) / MARKER_MM
                    rec.setdefault((mname, rname), []).append((i, k, c - ref, _side_offsets(c, ref), scale))
    return {"records": rec, "edge_quality": edge_quality, "detections": detections}


def print_budget(res: dict, ba: dict) -> None:
    rec = res["records"]
    print(f"{'corners':<28}{'reference':<28}{'n':>5}{'RMS px':>8}{'median':>8}{'shift':>8}{'sides':>8}"
          f"{'noise':>8}{'px':>8}{'mm':>8}{'rest':>7}")
    for (m, r), rows in sorted(rec.items()):
        err = np.concatenate([x[2] for x in rows])
        d = np.linalg.norm(err, axis=1)
        off = np.array([x[3] for x in rows])  # (n, 4)
        marker = np.array([x[0] for x in rows])
        shift = off.mean()
        side_mean = np.zeros_like(off)
        for i in np.unique(marker):
            side_mean[marker == i] = off[marker == i].mean(0)
        spread = np.sqrt(np.mean((side_mean[np.unique(marker, return_index=True)[1]] - shift) ** 2))
        noise = np.sqrt(np.mean((off - side_mean) ** 2))
        # the offset as an image-space part (px, the same at any scale: blur, dot gain of the camera) plus a
        # print-space part (mm on the paper, growing with the marker's scale in px/mm)
        scale = np.repeat([x[4] for x in rows], 4)
        A = np.stack([np.ones_like(scale), scale], axis=1)
        coef, *_ = np.linalg.lstsq(A, off.ravel(), rcond=None)
        rest = np.sqrt(np.mean((off.ravel() - A @ coef) ** 2))
        print(f"{m:<28}{r:<28}{len(d):5d}{math.sqrt(np.mean(d**2)):8.3f}{np.median(d):8.3f}{shift:+8.3f}"
              f"{spread:8.3f}{noise:8.3f}{coef[0]:+8.3f}{coef[1]:+8.3f}{rest:7.3f}")
    print("(corner RMS and median of the error's length; shift: the sides' mean offset along their outward normal, "
          "+ = the black square looks larger; sides: RMS of the per-side mean offsets about it (per marker side, "
          "over the views); noise: RMS of each side's offset about its mean;"
          " px + mm: the offset fitted as a px part plus a mm part on the paper times the marker's px/mm, rest: the "
          "RMS left)")
    print("edge quality of the board's markers (all 17 detected together): "
          + ", ".join(f"{k} {n}" for k, n in sorted(res["edge_quality"].items())))
    free, held = ba["free"], ba["held"]
    print(f"camera model: residual RMS with the camera refined / held at the published intrinsics: markers "
          f"{free.rms_marker_px:.3f} / {held.rms_marker_px:.3f} px, saddles {free.rms_chess_px:.3f} / "
          f"{held.rms_chess_px:.3f} px; the saddles' residual ({free.rms_chess_px:.3f} px) is the floor a corner "
          "detector that blur and dot gain leave alone reaches here")


def neutral_budget(budget: dict, ba: dict) -> dict:
    """Each detector's marker corners against a reference no marker-corner detector made: the views' poses and
    the camera from the chessboard (saddle) corners alone, each marker corner a 3D point triangulated from
    that detector's own corners over the views (so neither detector is favoured, as the full adjustment, fitted
    to OpenCV's corners, favours them). Returns per method the scatter (px RMS of the residuals' length,
    corrected for the 3 fitted coordinates per point) and, for jointvision, per detection its scatter, blur,
    side (px) and claimed corner_sigma_px. ``budget``: ``corner_budget``'s result (its detections are reused)."""
    pts, saddle = ba["pts"], ba["saddle"]
    views = {v.name: (k, v) for k, v in enumerate(ba["views"])}
    ids = sorted(int(i) for i in np.unique(pts.marker_id[pts.kind == MARKER_CORNER]))
    obs: dict[str, dict[tuple[int, int], list]] = {"OpenCV cornerSubPix": {}, "jointvision edge model": {}}
    by_view: dict[tuple[int, int], dict[int, tuple[np.ndarray, np.ndarray]]] = {}
    for name, found in budget["detections"].items():
        k, v = views[name]
        for i in ids:
            where = [np.flatnonzero(v.point_index == p) for p in pts.marker_points(i)]
            if all(w.size for w in where):
                for c, w in enumerate(where):
                    obs["OpenCV cornerSubPix"].setdefault((i, c), []).append((k, v.image_px[w[0]], None))
            if i in found and found[i].quality == QUALITY_OK:
                for c in range(4):
                    obs["jointvision edge model"].setdefault((i, c), []).append((k, found[i].corners_px[c], found[i]))
    out: dict = {}
    for method, per_point in obs.items():
        res, rows = [], []
        for (i, c), seen in per_point.items():
            if len(seen) < 4:
                continue
            start = ba["free"].points_mm[pts.marker_points(i)[c]]
            sol = least_squares(lambda p, seen=seen: np.concatenate([saddle.project(k, p[None])[0] - x
                                                                      for k, x, _ in seen]), start)
            r = sol.fun.reshape(-1, 2)
            res.append(r)
            rows += [(float(np.linalg.norm(rr)), d) for (_, _, d), rr in zip(seen, r, strict=True) if d is not None]
            for (k, _, _), rr in zip(seen, r, strict=True):
                by_view.setdefault((i, k), {})[c] = (saddle.project(k, sol.x[None])[0], rr)
        r = np.concatenate(res)
        dof = math.sqrt(2 * len(r) / max(2 * len(r) - 3 * len(res), 1))
        out[method] = (math.sqrt(float(np.mean((r**2).sum(1)))) * dof, len(r), rows, _shape_noise(by_view))
        by_view.clear()
    return out


def _shape_noise(by_view: dict) -> float:
    """The part of the corners' scatter that changes a marker's shape in the image (px RMS per coordinate): per
    marker and view, the scatter left after the 2D similarity (shift, in-plane turn, scale) that best maps the
    reference corners onto the observed ones. A shift or a scale of all four corners (a view's blur or the
    black's growth) leaves the marker's orientation alone; its tilt lives in the shape."""
    res = []
    for corners in by_view.values():
        if len(corners) < 4:
            continue
        ref = np.array([corners[c][0] for c in range(4)])
        obs = ref + np.array([corners[c][1] for c in range(4)])
        a, b = ref - ref.mean(0), obs - obs.mean(0)
        za, zb = a[:, 0] + 1j * a[:, 1], b[:, 0] + 1j * b[:, 1]
        s = np.vdot(za, zb) / np.vdot(za, za)  # the least-squares similarity (complex scale and turn)
        d = zb - s * za
        res.append(np.concatenate([d.real, d.imag]))
    r = np.concatenate(res)
    return math.sqrt(float(np.mean(r**2)) * len(r) / max(len(r) - 4 * len(res), 1))


def print_neutral(res: dict, ba: dict) -> None:
    for method, (rms, n, _, shape) in res.items():
        print(f"{method:<28}{n:5d} corners, scatter {rms:.3f} px RMS about their triangulated points; its part "
              f"that changes a marker's shape {shape:.3f} px per coordinate")
    rows = res["jointvision edge model"][2]
    err = np.array([e for e, _ in rows])
    blur = np.array([d.blur_px for _, d in rows])
    side = np.array([d.side_px for _, d in rows])
    sig = np.array([d.corner_sigma_px for _, d in rows])
    print("jointvision's corners by the marker's size and blur (scatter px RMS; the corner_sigma_px it claims):")
    for name, x, edges in (("side px", side, (0, 40, 60, 80, 1e9)), ("blur px", blur, (0, 0.45, 0.6, 0.8, 1e9))):
        for lo, hi in itertools.pairwise(edges):
            s = (x >= lo) & (x < hi)
            if s.any():
                print(f"  {name} {lo:g}-{hi:g}: {s.sum():4d} corners, scatter {math.sqrt(np.mean(err[s]**2)):.3f}, "
                      f"claimed sigma {np.median(sig[s]) * math.sqrt(2):.3f} (both axes)")
    print(f"(the chessboard corners fit to {ba['saddle'].rms_chess_px:.3f} px in the same views; the claimed "
          f"corner_sigma_px is {math.sqrt(np.mean(err**2)) / (np.median(sig) * math.sqrt(2)):.1f} times too small)")


# -- OpenCV's photos of flat sheets ------------------------------------------------------------------------------
def _yml_camera(path: Path, w: int, h: int) -> CameraModel:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    return CameraModel(fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat().ravel(), w, h)


def flat_sheet(img: np.ndarray, dspec: str, camera: CameraModel, ids: list[int] | None, marker_mm: float,
               platform_mm: float | None, per_pair_tracker: bool) -> dict[str, Errors]:
    """Pairs of markers on one flat sheet (true relative rotation the identity), about x, y and z."""
    d = load_dictionary(dspec)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    corners, found_ids, _ = cv2.aruco.ArucoDetector(d.dictionary, params).detectMarkers(img)
    sub = {int(i): c.reshape(4, 2).astype(np.float64) for c, i in zip(corners, found_ids.reshape(-1), strict=True)}
    ids = sorted(sub) if ids is None else ids
    margin = None if platform_mm is None else (platform_mm - marker_mm) / 2.0 / marker_mm
    settings = DetectorSettings(platform_margin=margin, roi_tracking=False)
    shared = {} if per_pair_tracker else {x.marker_id: x for x in MarkerDetector(d, ids, camera, settings).detect(img)}
    groups: dict[str, Errors] = {}
    for a, b in itertools.combinations(ids, 2):
        models = {ax: JointModel(dictionary=dspec, proximal_id=a, distal_id=b, marker_mm=marker_mm, axis=v,
                                 platform_mm=platform_mm) for ax, v in AXES.items()}
        if per_pair_tracker:
            tracker = Tracker(models["x"], camera, detector_settings=settings, watch_axis=False)
            dets = tracker.detect(img)
        else:
            dets = [shared[i] for i in (a, b) if i in shared]
        for ax in AXES:
            e = groups.setdefault(f"jointvision, {ax}", Errors([], []))
            est = JointEstimator(models[ax], camera.K).estimate(dets)
            e.tried += 1
            if est.has_angle:
                e.err.append(wrap_deg(est.angle_deg))
                e.sigma.append(est.sigma_deg)
            else:
                e.flagged += 1
        if a in sub and b in sub:
            R_or, R_nv = oracle_and_naive(sub[a], sub[b], camera, np.eye(3), marker_mm)
            for ax, v in AXES.items():
                for key, R in (("oracle IPPE pair", R_or), ("naive IPPE (best each)", R_nv)):
                    groups.setdefault(f"{key}, {ax}", Errors([], [])).err.append(truth_angle_deg(R, v))
    return groups


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder with realsense_charuco/ and "
                    "opencv_contrib_aruco/ (default %(default)s)")
    ap.add_argument("--quick", action="store_true", help=f"{len(QUICK_VIEWS)} of the 14 board views (a smoke test)")
    ap.add_argument("--camera", choices=("author", "bundle"), default="author",
                    help="the camera jointvision and the baselines use: the published intrinsics (default) or the "
                    "bundle adjustment's")
    ap.add_argument("--no-sheets", action="store_true", help="leave out OpenCV's photos of flat sheets")
    ap.add_argument("--marker-mm", type=float, default=MARKER_MM,
                    help="the marker side jointvision is told, mm (default %(default)s, the board's layout; the "
                    "bundle adjustment measures the print's: 21.63)")
    args = ap.parse_args()
    TRACKED_MM[0] = args.marker_mm
    t_start = time.perf_counter()
    folder = args.data / "realsense_charuco"
    files = sorted(folder.glob("calib_*.png"))
    if args.quick:
        files = [f for f in files if f.name in QUICK_VIEWS]
    if len(files) < 2:
        raise SystemExit(f"no board photos in {folder}")
    images = {f.name: read_gray(f) for f in files}
    print(f"== ChArUco board, {len(images)} real 1280x720 views ({folder}) ==")
    ba = run_bundles(images)
    print_bundle(ba)
    camera = author_camera() if args.camera == "author" else ba["free"].camera
    print(f"\n== relative angles, {len(PAIRS)} pairs x 3 axes, camera: "
          f"{'published intrinsics' if args.camera == 'author' else 'bundle adjustment'}, markers of "
          f"{args.marker_mm:g} mm in their {SQUARE_MM:g} mm white squares ==")
    print("pairs (proximal-distal): " + ", ".join(f"{p}-{d}" for p, d in PAIRS))
    tracking = track_board(images, ba, camera)
    print_tracking(tracking)
    print("\n== per-corner error budget (px), against the bundle adjustment's corners projected in each view ==")
    budget = corner_budget(images, ba, camera)
    print_budget(budget, ba)
    print("\n== per-corner scatter against a detector-neutral reference (poses and camera from the chessboard "
          "corners alone) ==")
    neutral = neutral_budget(budget, ba)
    print_neutral(neutral, ba)
    print("\n== the bound these photos' corner noise allows, through the hinge fit's own Jacobian ==")
    print_bound(tracking, neutral)
    if not args.no_sheets:
        sheets = args.data / "opencv_contrib_aruco"
        cam = _yml_camera(sheets / "tutorial_camera_params.yml", 640, 480)
        img = read_gray(sheets / "singlemarkersoriginal.jpg")
        print("\n== singlemarkersoriginal.jpg: the 4 upright markers of one flat sheet (23, 40, 98, 203; 62 and "
              "124 are turned in the sheet's plane), 6 pairs, truth: identity ==")
        print_errors(flat_sheet(img, "DICT_6X6_250", cam, [23, 40, 98, 203], 40.0, None, True))
        img = read_gray(sheets / "gboriginal.jpg")
        print("\n== gboriginal.jpg: GridBoard 5x7, 40 mm markers 10 mm apart, all 595 pairs (one detection of all "
              "35 markers), truth: identity ==")
        print_errors(flat_sheet(img, str(sheets / "tutorial_dict.yml"), cam, None, 40.0, 50.0, False))
    print(f"\ntotal {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
