"""Camera calibration from ChArUco boards (or classic chessboards): view detection and selection, calibration
with outlier rejection, the choice of the distortion model on held-out views, and a quality report with advice."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.stats import wilcoxon

from ..errors import CalibrationError, ConfigError
from .board import BoardSpec
from .checks import check_camera, folds_image
from .model import CameraModel

#: OpenCV's distortion models by their number of coefficients: (k1 k2 p1 p2 k3), + rational (k4 k5 k6),
#: + thin prism (s1..s4), + tilted sensor (tx ty)
DISTORTION_FLAGS = {
    5: 0,
    8: cv2.CALIB_RATIONAL_MODEL,
    12: cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL,
    14: cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL | cv2.CALIB_TILTED_MODEL,
}
#: what ``distortion`` accepts: 'auto' (chosen on held-out views) or a number of coefficients
DISTORTION_CHOICES = ("auto", "5", "8", "12", "14")
#: names of the intrinsics in OpenCV's order (calibrateCameraExtended's standard deviations)
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4",
                   "tx", "ty")
#: fewer views than this: no held-out scoring, 5 terms are kept
MIN_VIEWS_HELD_OUT = 6
#: at most this many folds (views are dealt round-robin; fewer views: one view per fold)
MAX_FOLDS = 8
#: a richer model must lower the held-out RMS by this share ...
MIN_GAIN = 0.05
#: ... and be better on the held-out views than chance explains (one-sided Wilcoxon signed-rank p-value)
MAX_P_VALUE = 0.05


@dataclass
class View:
    """The board seen in one image: matched image (px) and object (mm) points."""

    image_points: np.ndarray  # (n, 2)
    object_points: np.ndarray  # (n, 3)
    label: str
    sharpness: float = float("nan")
    markers: int = 0


class BoardDetector:
    """Finds the board's corners in an image."""

    def __init__(self, spec: BoardSpec) -> None:
        self.spec = spec
        if spec.kind == "charuco":
            self.board = spec.charuco_board()
            params = cv2.aruco.CharucoParameters()
            params.minMarkers = 1
            self._det = cv2.aruco.CharucoDetector(self.board, params)
        else:
            self.board = None
            sx, sy, s = spec.squares_x, spec.squares_y, spec.square_mm
            grid = np.mgrid[0:sx, 0:sy].T.reshape(-1, 2) * s
            self._obj = np.hstack([grid, np.zeros((grid.shape[0], 1))])

    def detect(self, gray: np.ndarray, label: str = "") -> View | None:
        """The board's corners, or None if fewer than 6 corners were found."""
        sharp = float(cv2.Laplacian(gray, cv2.CV_64F).var())
        if self.spec.kind == "chessboard":
            ok, corners = cv2.findChessboardCornersSB(
                gray, (self.spec.squares_x, self.spec.squares_y), flags=cv2.CALIB_CB_EXHAUSTIVE
            )
            if not ok:
                return None
            return View(corners.reshape(-1, 2).astype(np.float64), self._obj.copy(), label, sharp)
        cc, ci, mc, mi = self._det.detectBoard(gray)
        if ci is None or len(ci) < 6:
            return None
        op, ip = self.board.matchImagePoints(cc, ci)
        if op is None or len(op) < 6:
            return None
        return View(ip.reshape(-1, 2).astype(np.float64), op.reshape(-1, 3).astype(np.float64), label, sharp,
                    0 if mi is None else len(mi))

    def markers_seen(self, gray: np.ndarray) -> int:
        """How many of the board's markers are visible (tells a wrong spec from no board at all)."""
        if self.board is None:
            return 0
        _, _, _, mi = self._det.detectBoard(gray)
        return 0 if mi is None else len(mi)


def _descriptor(view: View, size: tuple[int, int]) -> np.ndarray:
    """Where the board is, how big, and how tilted: centre, area share, foreshortening along x and y."""
    w, h = size
    pts = view.image_points
    c = pts.mean(0) / (w, h)
    hull = cv2.convexHull(pts.astype(np.float32))
    area = cv2.contourArea(hull) / (w * h)
    H, _ = cv2.findHomography(view.object_points[:, :2], pts)
    tilt = np.zeros(2)
    if H is not None:
        Hn = H / H[2, 2]
        scale = math.sqrt(abs(np.linalg.det(Hn[:2, :2]))) or 1.0
        tilt = Hn[2, :2] * scale * 100.0  # perspective terms, normalised
    return np.array([c[0], c[1], math.sqrt(area), *np.tanh(tilt)])


@dataclass
class ViewSelector:
    """Keeps views that add information: sharp enough, and far enough from every kept view in position,
    size and tilt. For videos and live cameras, where most frames repeat the one before."""

    size: tuple[int, int]
    min_distance: float = 0.12
    min_sharpness_ratio: float = 0.5
    kept: list[View] = field(default_factory=list)
    _desc: list[np.ndarray] = field(default_factory=list)
    _sharp: list[float] = field(default_factory=list)

    def offer(self, view: View) -> bool:
        if self._sharp and view.sharpness < self.min_sharpness_ratio * float(np.median(self._sharp)):
            return False  # blurred compared with the views so far
        d = _descriptor(view, self.size)
        if self._desc and min(float(np.linalg.norm(d - e)) for e in self._desc) < self.min_distance:
            return False
        self.kept.append(view)
        self._desc.append(d)
        self._sharp.append(view.sharpness)
        return True


def coverage_map(views: Iterable[View], size: tuple[int, int], cells: tuple[int, int] = (8, 6)) -> np.ndarray:
    """Corner count per image cell, shape (cells_y, cells_x)."""
    w, h = size
    grid = np.zeros((cells[1], cells[0]), int)
    for v in views:
        ix = np.clip((v.image_points[:, 0] / w * cells[0]).astype(int), 0, cells[0] - 1)
        iy = np.clip((v.image_points[:, 1] / h * cells[1]).astype(int), 0, cells[1] - 1)
        np.add.at(grid, (iy, ix), 1)
    return grid


def distortion_terms(value: str | int) -> int | None:
    """The number of distortion coefficients asked for: None for 'auto', else 5, 8, 12 or 14.

    Raises ConfigError for anything else."""
    text = str(value).strip().lower()
    if text not in DISTORTION_CHOICES:
        raise ConfigError(f"distortion must be one of {', '.join(DISTORTION_CHOICES)}, got {value!r}")
    return None if text == "auto" else int(text)


@dataclass
class ModelScore:
    """One distortion model on the views: its fit over all of them and its error on held-out views."""

    terms: int
    fit_rms_px: float = float("nan")  # all views in the fit (before outlier rejection)
    held_out_rms_px: float = float("nan")  # every view predicted by a fit without it
    held_out_per_view_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))  # mean squared error, px^2
    p_value: float = float("nan")  # held-out improvement over the model chosen before this one was tried
    note: str = ""  # why the model cannot be chosen (empty if it can)


@dataclass
class ModelSelection:
    """The distortion models tried, and the one used (``chosen``, a number of coefficients)."""

    scores: list[ModelScore]
    chosen: int
    forced: bool = False
    note: str = ""

    def table(self) -> list[str]:
        """The report's model table: model, fit RMS, held-out RMS, p-value of the gain, chosen."""

        def px(v: float) -> str:
            return "-" if not math.isfinite(v) else f"{v:.3f}"

        lines = ["distortion model   fit RMS  held-out RMS  p (gain)  chosen"]
        for sc in self.scores:
            name = {5: "5 (k1-k3, p1 p2)", 8: "8 (+ rational)", 12: "12 (+ thin prism)", 14: "14 (+ tilt)"}[sc.terms]
            p = "-" if not math.isfinite(sc.p_value) else f"{sc.p_value:.3f}"
            mark = ("yes (forced)" if self.forced else "yes") if sc.terms == self.chosen else ""
            lines.append(f"  {name:<17}{px(sc.fit_rms_px):>7}  {px(sc.held_out_rms_px):>12}  {p:>8}  {mark}"
                         + (f"  [{sc.note}]" if sc.note else ""))
        lines.append("  (fit RMS: all views, before outlier rejection; held-out RMS: each view predicted by a "
                     "calibration without it; p: paired test of the gain over the model chosen before)")
        if self.note:
            lines.append(f"distortion model: {self.note}")
        return lines


def _solve(views: list[View], size: tuple[int, int], flags: int, extended: bool = True) -> tuple:
    """OpenCV's calibration of the views; ``extended`` adds the standard deviations and per-view errors."""
    solve = cv2.calibrateCameraExtended if extended else cv2.calibrateCamera
    try:
        return solve(
            [v.object_points.astype(np.float32) for v in views], [v.image_points.astype(np.float32) for v in views],
            size, None, None, flags=flags,
        )
    except cv2.error as exc:
        raise CalibrationError(f"calibration failed ({exc.err}); the views may be too few or too similar") from None


def _held_out_sq(view: View, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Squared reprojection errors (px^2) of a view the intrinsics were not fitted to: its pose is solved from
    its own corners with the intrinsics fixed (planar pose, both solutions tried, then refined)."""
    obj, img = view.object_points.astype(np.float64), view.image_points.astype(np.float64)
    best = None
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
        for r, t in zip(rvecs[:n], tvecs[:n], strict=True):
            r, t = cv2.solvePnPRefineLM(obj, img, K, dist, r.copy(), t.copy())
            sq = np.sum((cv2.projectPoints(obj, r, t, K, dist)[0].reshape(-1, 2) - img) ** 2, axis=1)
            if best is None or sq.sum() < best.sum():
                best = sq
    except cv2.error:
        pass
    return best if best is not None and np.all(np.isfinite(best)) else np.full(len(obj), np.inf)


def select_distortion(
    views: list[View], size: tuple[int, int], candidates: tuple[int, ...] = (5, 8, 12, 14), flags: int = 0,
    max_folds: int = MAX_FOLDS,
) -> ModelSelection:
    """Score each distortion model on held-out views and choose the simplest one that richer models do not beat.

    Held-out error (k-fold over views): the views are dealt round-robin into ``min(len(views), max_folds)``
    folds; each fold's views are predicted by a calibration of the other views (intrinsics and distortion
    fitted without them). A predicted view's pose is then solved from its own corners with those intrinsics
    fixed, and its corners reprojected. The pose has the same 6 degrees of freedom under every model, so what
    differs between the models is only how well intrinsics they did not see describe the lens: terms that fit
    noise raise this error, terms the lens needs lower it.

    Choice: starting from 5 terms, each richer model in turn replaces the current choice when (1) its held-out
    RMS is at least ``MIN_GAIN`` (5 %) lower, (2) it is lower on the views more consistently than chance
    explains: a one-sided Wilcoxon signed-rank test over the views' paired held-out mean squared errors gives
    p < ``MAX_P_VALUE`` (0.05), and (3) its fit on all views is a valid camera whose distortion does not fold
    the image. (1) keeps gains too small to matter (a few hundredths of a pixel on a 0.5 px calibration) from
    adding parameters; (2) keeps a gain carried by one or two views from counting. With fewer than
    ``MIN_VIEWS_HELD_OUT`` views nothing is held out (a fit without a sixth of 5 views says little) and 5 terms
    are kept. ``flags`` are further OpenCV calibration flags (the model flags are set here)."""
    model_bits = DISTORTION_FLAGS[14]
    flags &= ~model_bits
    scores = [ModelScore(t) for t in candidates]
    cams: dict[int, CameraModel] = {}
    for sc in scores:  # the fit on all views: its RMS, and whether it is a camera at all
        try:
            rms, K, dist, *_ = _solve(views, size, flags | DISTORTION_FLAGS[sc.terms], extended=False)
            sc.fit_rms_px = float(rms)
            cams[sc.terms] = CameraModel(K, dist.reshape(-1)[: sc.terms], size[0], size[1])
            if folds_image(cams[sc.terms]):
                sc.note = "folds the image"
        except (CalibrationError, ConfigError) as exc:
            sc.note = "no valid fit: " + str(exc).split(";")[0].split(":")[0]
    if len(views) < MIN_VIEWS_HELD_OUT:
        return ModelSelection(scores, 5, note=f"too few views ({len(views)}) to score the models on held-out views "
                                             f"(at least {MIN_VIEWS_HELD_OUT}): 5 terms kept")
    k = min(len(views), max_folds)
    for sc in scores:
        per_view = np.full(len(views), np.inf)
        sums = np.zeros(len(views))
        counts = np.array([len(v.object_points) for v in views])
        for f in range(k):
            test = [i for i in range(len(views)) if i % k == f]
            train = [v for i, v in enumerate(views) if i % k != f]
            try:
                _, K, dist, *_ = _solve(train, size, flags | DISTORTION_FLAGS[sc.terms], extended=False)
            except CalibrationError:
                sc.note = sc.note or "a fold failed to calibrate"
                continue
            dist = dist.reshape(-1)[: sc.terms]
            for i in test:
                sq = _held_out_sq(views[i], K, dist)
                sums[i] = float(sq.sum())
                per_view[i] = sums[i] / counts[i]
        sc.held_out_per_view_ms = per_view
        sc.held_out_rms_px = float(math.sqrt(sums.sum() / counts.sum())) if np.all(np.isfinite(per_view)) else math.inf
    by_terms = {sc.terms: sc for sc in scores}
    chosen = 5 if 5 in by_terms else candidates[0]
    for sc in scores:
        if sc.terms <= chosen:
            continue
        cur = by_terms[chosen]
        d = cur.held_out_per_view_ms - sc.held_out_per_view_ms
        if np.all(np.isfinite(d)) and np.any(d != 0):
            sc.p_value = float(wilcoxon(cur.held_out_per_view_ms, sc.held_out_per_view_ms,
                                        alternative="greater").pvalue)
        if sc.note or not math.isfinite(sc.held_out_rms_px):
            continue
        if sc.held_out_rms_px <= (1.0 - MIN_GAIN) * cur.held_out_rms_px and sc.p_value < MAX_P_VALUE:
            chosen = sc.terms
    gain = by_terms[chosen].held_out_rms_px / by_terms[5].held_out_rms_px - 1.0 if 5 in by_terms else 0.0
    note = (f"{chosen} terms: held-out RMS {-gain:.0%} below 5 terms" if chosen != 5 else
            f"no richer model lowers the held-out RMS by {MIN_GAIN:.0%} with p < {MAX_P_VALUE}: 5 terms kept")
    return ModelSelection(scores, chosen, note=note + f" ({k}-fold over {len(views)} views)")


@dataclass
class CalibrationResult:
    camera: CameraModel
    rms_px: float
    views: list[View]
    per_view_px: np.ndarray
    std: dict[str, float]
    rejected: list[tuple[str, float]]
    coverage: np.ndarray
    tilts_deg: np.ndarray
    dropped_points: int = 0
    verdict: str = ""
    advice: list[str] = field(default_factory=list)
    selection: ModelSelection | None = None

    def report(self, spec: BoardSpec) -> str:
        c = self.camera
        lines = [
            f"board: {spec.describe()}",
            f"views used: {len(self.views)}"
            + (f" ({len(self.rejected)} rejected as outliers)" if self.rejected else "")
            + (f"; {self.dropped_points} single corners dropped as outliers" if self.dropped_points else ""),
            f"RMS reprojection error: {self.rms_px:.3f} px",
            f"fx {c.fx:.2f} +- {self.std['fx']:.2f}  fy {c.fy:.2f} +- {self.std['fy']:.2f}  "
            f"cx {c.K[0, 2]:.2f} +- {self.std['cx']:.2f}  cy {c.K[1, 2]:.2f} +- {self.std['cy']:.2f}  (px)",
            f"distortion ({c.dist.size} terms): " + ", ".join(
                f"{n} {v:.4g} +- {self.std.get(n, float('nan')):.2g}"
                for n, v in zip(INTRINSIC_NAMES[4:], c.dist, strict=False)
            ),
        ]
        if self.selection is not None:
            lines += self.selection.table()
        lines += [
            f"board tilt across views: {self.tilts_deg.min():.0f}-{self.tilts_deg.max():.0f} deg",
            "per-view RMS (px): " + ", ".join(f"{v.label or i}: {e:.3f}" for i, (v, e) in
                                             enumerate(zip(self.views, self.per_view_px, strict=True))),
        ]
        for label, err in self.rejected:
            lines.append(f"rejected view {label}: {err:.3f} px")
        lines.append("coverage (corners per image cell, rows top to bottom):")
        lines += ["  " + " ".join(f"{n:3d}" for n in row) for row in self.coverage]
        lines.append(f"verdict: {self.verdict}")
        lines += [f"advice: {a}" for a in self.advice]
        return "\n".join(lines)


def _verdict(res: CalibrationResult, size: tuple[int, int]) -> None:
    advice = []
    cov = res.coverage
    corners = [cov[0, 0], cov[0, -1], cov[-1, 0], cov[-1, -1]]
    if min(corners) == 0:
        advice.append("cover the corners of the image: hold the board so that it reaches each image corner")
    if (cov > 0).mean() < 0.75:
        advice.append(f"only {(cov > 0).mean():.0%} of the image is covered: move the board over the whole frame")
    if res.tilts_deg.max() < 30:
        advice.append("tilt the board more (30-50 deg towards the camera in several directions)")
    if len(res.views) < 10:
        advice.append(f"take more views ({len(res.views)} used; 15-30 are better)")
    rel = max(res.std["fx"] / res.camera.fx, res.std["fy"] / res.camera.fy)
    if rel > 0.005:
        advice.append(f"the focal length is uncertain to {rel:.1%}: add tilted views at several distances")
    if res.rms_px > 0.5:
        advice.append("the reprojection error is high: check that the board is flat and the images sharp")
    warnings = check_camera(res.camera)
    advice += warnings
    if res.rms_px <= 0.3 and rel <= 0.005 and not warnings and len(advice) == 0:
        res.verdict = "good"
    elif res.rms_px <= 0.5 and rel <= 0.02 and not warnings:
        res.verdict = "usable"
    else:
        res.verdict = "poor"
    res.advice = advice


def calibrate_views(
    views: list[View], size: tuple[int, int], min_views: int = 4, reject_factor: float = 3.0,
    flags: int = 0, distortion: str | int = "auto",
) -> CalibrationResult:
    """Calibrate from views, drop views whose error is far above the others, and solve again.

    ``distortion``: 'auto' chooses the number of distortion coefficients on held-out views (see
    ``select_distortion``; 5 with fewer than ``MIN_VIEWS_HELD_OUT`` views), 5, 8, 12 or 14 uses that model (the
    models are still scored when there are views enough, for the report). ``flags`` are further OpenCV
    calibration flags; the model flags in them are replaced by the chosen model's."""
    forced = distortion_terms(distortion)
    if len(views) < min_views:
        raise CalibrationError(
            f"only {len(views)} usable view(s) of the board; at least {min_views} are needed "
            "(take more images with the whole board sharp and in view, tilted in different directions)"
        )
    flags &= ~DISTORTION_FLAGS[14]
    selection = select_distortion(views, size, flags=flags)
    if forced is not None:
        selection.chosen, selection.forced = forced, True
        selection.note = f"{forced} terms asked for" + (f"; on held-out views {selection.note}"
                                                        if len(views) >= MIN_VIEWS_HELD_OUT else "")
    terms = selection.chosen
    flags |= DISTORTION_FLAGS[terms]
    rejected: list[tuple[str, float]] = []
    current = list(views)
    dropped_points = 0

    def solve(vs: list[View]) -> tuple:
        return _solve(vs, size, flags)

    for _ in range(3):
        rms, K, dist, rvecs, tvecs, std_in, _, per_view = solve(current)
        per_view = per_view.reshape(-1)
        # single corners far off the model (a mislocated corner at the frame's edge, a glare): drop them
        resid = [np.linalg.norm(cv2.projectPoints(v.object_points, r, t, K, dist)[0].reshape(-1, 2)
                                - v.image_points, axis=1) for v, r, t in zip(current, rvecs, tvecs, strict=True)]
        sigma = 1.4826 * float(np.median(np.concatenate(resid)))
        point_limit = max(5.0 * sigma, 0.15)
        if any((r > point_limit).any() for r in resid):
            trimmed = []
            for v, r in zip(current, resid, strict=True):
                keep = r <= point_limit
                dropped_points += int((~keep).sum())
                if keep.sum() >= 6:
                    trimmed.append(View(v.image_points[keep], v.object_points[keep], v.label, v.sharpness, v.markers))
                else:
                    rejected.append((v.label, float(np.sqrt(np.mean(r**2)))))
            if len(trimmed) >= min_views:
                current = trimmed
                rms, K, dist, rvecs, tvecs, std_in, _, per_view = solve(current)
                per_view = per_view.reshape(-1)
        limit = max(reject_factor * float(np.median(per_view)), 0.3)
        bad = [i for i, e in enumerate(per_view) if e > limit]
        if not bad or len(current) - len(bad) < min_views:
            break
        rejected += [(current[i].label or str(i), float(per_view[i])) for i in bad]
        current = [v for i, v in enumerate(current) if i not in bad]
    std_in = std_in.reshape(-1)
    std = {n: float(s) for n, s in zip(INTRINSIC_NAMES[: 4 + terms], std_in, strict=False)}
    tilts = np.array([math.degrees(math.acos(min(1.0, abs(cv2.Rodrigues(r)[0][2, 2])))) for r in rvecs])
    try:
        cam = CameraModel(K, dist.reshape(-1)[:terms], size[0], size[1])
    except ConfigError as exc:
        raise CalibrationError(f"the {terms}-term distortion model gives no valid camera from these views ({exc}); "
                               "use fewer terms") from None
    res = CalibrationResult(cam, float(rms), current, per_view, std, rejected, coverage_map(current, size), tilts,
                            dropped_points=dropped_points, selection=selection)
    _verdict(res, size)
    return res


def collect_views(
    frames: Iterable[tuple[np.ndarray | None, str]], spec: BoardSpec, select: bool = False,
    on_view: Callable[[int, list[View], tuple[int, int], bool], None] | None = None,
) -> tuple[list[View], tuple[int, int]]:
    """Detect the board in every (image, label); with ``select``, keep only views that add information.

    ``on_view(images_seen, views_so_far, image_size, kept)`` is called after every image (the list is the
    one being filled, so a caller can still use it when the stream is interrupted).
    Raises CalibrationError naming the problem when no image shows the board."""
    det = BoardDetector(spec)
    views: list[View] = []
    size: tuple[int, int] | None = None
    selector: ViewSelector | None = None
    seen = unreadable = markers_only = 0
    first_gray: np.ndarray | None = None
    for image, label in frames:
        seen += 1
        if image is None:
            unreadable += 1
            continue
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        h, w = gray.shape
        if size is None:
            size = (w, h)
            selector = ViewSelector(size)
        elif size != (w, h):
            raise CalibrationError(f"{label}: image is {w}x{h}, the first was {size[0]}x{size[1]}: "
                                   "calibrate one resolution at a time")
        if first_gray is None:
            first_gray = gray
        view = det.detect(gray, label)
        kept = False
        if view is None:
            markers_only += det.markers_seen(gray) > 0
        elif not select or selector.offer(view):
            views.append(view)
            kept = True
        if on_view is not None:
            on_view(seen, views, size, kept)
    if seen == unreadable:
        raise CalibrationError(f"none of the {seen} image(s) could be read")
    if not views:
        if markers_only:
            raise CalibrationError(
                f"markers were seen in {markers_only} image(s) but no board corners could be matched: the "
                f"board file does not match the printed board ({spec.describe()}); check squares x/y "
                "(not swapped), sizes and dictionary"
            )
        other = _dictionary_seen(first_gray, spec) if first_gray is not None else None
        hint = f"; markers of {other} are visible: is that the board's dictionary?" if other else ""
        raise CalibrationError(f"no {spec.describe()} found in any of the {seen} image(s){hint}")
    assert size is not None
    return views, size


def _dictionary_seen(gray: np.ndarray, spec: BoardSpec) -> str | None:
    """The first common predefined dictionary (other than the spec's) with markers in the image."""
    for name in ("DICT_6X6_250", "DICT_5X5_250", "DICT_4X4_50", "DICT_7X7_250", "DICT_ARUCO_ORIGINAL",
                 "DICT_APRILTAG_36H11"):
        if name == spec.dictionary:
            continue
        det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)))
        _, ids, _ = det.detectMarkers(gray)
        if ids is not None and len(ids) >= 3:
            return name
    return None


def plot_coverage(result: CalibrationResult, path: str | Path) -> None:
    """The calibration views' corners over the image frame, and the per-view errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cam = result.camera
    n = len(result.views)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.8), gridspec_kw={"width_ratios": [1.4, 1]})
    colours = plt.get_cmap("tab20" if n > 10 else "tab10")
    for k, v in enumerate(result.views):  # each view in its colour, named by its file in the legend
        ax.plot(v.image_points[:, 0], v.image_points[:, 1], ".", ms=2.5, color=colours(k % colours.N),
                label=v.label)
    ax.add_patch(plt.Rectangle((0, 0), cam.width, cam.height, fill=False, color="0.3", lw=1))
    ax.set_xlim(0, cam.width)
    ax.set_ylim(cam.height, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("image x (px)")
    ax.set_ylabel("image y (px)")
    ax.set_title(f"board corners of the {n} views used, over the {cam.width}x{cam.height} px image")
    if n <= 30:
        ax.legend(fontsize=6, markerscale=3, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
                  ncol=1 if n <= 15 else 2, title="view", title_fontsize=7)
    pos = np.arange(n)
    bx.bar(pos, result.per_view_px, color=[colours(k % colours.N) for k in range(n)])
    bx.axhline(result.rms_px, color="k", lw=1, ls="--", label=f"overall RMS {result.rms_px:.3f} px")
    bx.set_xticks(pos)
    bx.set_xticklabels([v.label for v in result.views], rotation=60, ha="right", fontsize=6)
    bx.set_xlabel("view (image)")
    bx.set_ylabel("RMS reprojection error (px)")
    bx.set_title("error of each view")
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
