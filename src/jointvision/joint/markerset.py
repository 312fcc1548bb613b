"""Marker sets: the poses of a link's further markers in the link's frame, learned from a calibration sequence.

Every frame that shows a marker of known pose on a link (its first marker, which defines the link's frame, or a
further one already known) together with markers still to learn contributes; all such frames are fitted
together (a bundle adjustment: each unknown marker's pose on the link, and each frame's link pose, fitted to
the corners of every visible marker of the link). Each frame's planar (IPPE) ambiguity is settled first by the
consensus of all frames: the relative pose that most frames agree on starts the fit.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import OptimizeResult, least_squares
from scipy.sparse import lil_matrix

from ..errors import MeasurementError
from ..geometry import invert_transform, make_transform, matrices_to_rotvecs, rotation_angle_deg, rotvecs_to_matrices
from ..markers.detect import MarkerDetection
from ..markers.pose import estimate_marker_pose, marker_object_points
from .model import LINKS, JointModel, LinkMarker

#: fewest frames that must show a marker to learn together with a known marker of its link
MIN_FRAMES = 5
#: relative poses closer than this (rotation in deg, position in mm per mm of distance between the markers
#: plus 1 mm) agree in the consensus
_AGREE_DEG = 4.0
_AGREE_REL = 0.15
#: at most this many frames vote in the consensus (evenly spread over the sequence)
_VOTERS = 150


@dataclass(frozen=True)
class LearnedMarker:
    """One marker's learned pose on its link: link_T_marker (4, 4), the frames fitted, the RMS reprojection
    error of its corners (px) and the pose's 1-sigma uncertainty (rotation in deg, position in mm)."""

    link: str
    marker_id: int
    link_T_marker: np.ndarray
    frames: int
    rms_px: float
    sigma_deg: float
    sigma_mm: float


@dataclass(frozen=True)
class MarkerSetCalibration:
    """What ``learn_link_markers`` measured: each learned marker and the frames dropped as outliers."""

    markers: tuple[LearnedMarker, ...]
    frames_total: int
    frames_dropped: int

    def apply(self, model: JointModel) -> JointModel:
        """``model`` with the learned poses."""
        for link in LINKS:
            learned = {m.marker_id: m for m in self.markers if m.link == link}
            extras = tuple(
                e.learned(learned[e.marker_id].link_T_marker, learned[e.marker_id].frames, learned[e.marker_id].rms_px)
                if e.marker_id in learned else e for e in getattr(model, f"{link}_markers"))
            model = model.with_link_markers(link, extras)
        return model


def _candidates(dets: dict[int, MarkerDetection], sizes: dict[int, float], K: np.ndarray
                ) -> dict[int, list[np.ndarray]]:
    """Both planar solutions cam_T_marker (4, 4) of each marker in ``dets``, best first."""
    out = {}
    for i, d in dets.items():
        pose = estimate_marker_pose(i, d.corners_ideal_px, sizes[i], K)
        if pose.solutions:
            out[i] = [make_transform(s.R, s.tvec) for s in pose.solutions]
    return out


def _consensus(hyps: list[list[np.ndarray]], scale_mm: float) -> np.ndarray:
    """The relative pose (4, 4) that the most frames agree on: ``hyps`` holds each frame's candidates."""
    step = max(1, len(hyps) // _VOTERS)
    voters = hyps[::step]
    flat = [T for frame in voters for T in frame]
    R = np.array([T[:3, :3] for T in flat])
    t = np.array([T[:3, 3] for T in flat])
    tol_mm = _AGREE_REL * scale_mm + 1.0
    # rotation distance of every pair: arccos((tr(Ra^T Rb) - 1) / 2)
    cos = (np.einsum("aij,bij->ab", R, R) - 1.0) / 2.0
    close = (np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) < _AGREE_DEG) & (
        np.linalg.norm(t[:, None] - t[None], axis=2) < tol_mm)
    owner = np.repeat(np.arange(len(voters)), [len(f) for f in voters])
    support = np.array([len(set(owner[close[k]])) for k in range(len(flat))])
    return flat[int(np.argmax(support))]


def _pose(sextet: np.ndarray) -> np.ndarray:
    """The transform (4, 4) of a (rotation vector, translation) sextet, as the bundle's parameters hold it."""
    return make_transform(rotvecs_to_matrices(np.asarray(sextet)[None, :3])[0], sextet[3:])


def _sextet(T: np.ndarray) -> np.ndarray:
    """The (rotation vector, translation) sextet of a transform (4, 4)."""
    return np.concatenate([matrices_to_rotvecs(T[None, :3, :3])[0], T[:3, 3]])


def _pose_distance(a: np.ndarray, b: np.ndarray, scale_mm: float) -> float:
    return rotation_angle_deg(a[:3, :3].T @ b[:3, :3]) + float(np.linalg.norm(a[:3, 3] - b[:3, 3])) / scale_mm * 10


def _learn_link(
    link: str, model: JointModel, K: np.ndarray, frames: list[dict[int, MarkerDetection]], todo: Sequence[LinkMarker],
) -> tuple[list[LearnedMarker], int]:
    """Learn the poses of ``todo`` (further markers of ``link``) from ``frames`` (detections by id)."""
    known = {i: T for i, _, T in model.link_markers(link) if all(i != e.marker_id for e in todo)}
    sizes = {i: s for i, s, _ in model.link_markers(link)} | {e.marker_id: e.marker_mm for e in todo}
    unknown = [e.marker_id for e in todo]
    ids = set(known) | set(unknown)
    # per frame: the link's candidate poses (from each known marker's solutions) and each unknown's solutions
    used: list[tuple[dict[int, MarkerDetection], list[np.ndarray], dict[int, list[np.ndarray]]]] = []
    for dets in frames:
        mine = {i: d for i, d in dets.items() if i in ids}
        if not (set(mine) & set(known)) or not (set(mine) & set(unknown)):
            continue
        cands = _candidates(mine, sizes, K)
        links = [T @ invert_transform(known[i]) for i in known if i in cands for T in cands[i]]
        if links and set(cands) & set(unknown):
            used.append((mine, links, {i: cands[i] for i in unknown if i in cands}))
    counts = {u: sum(u in c for _, _, c in used) for u in unknown}
    short = [u for u in unknown if counts[u] < MIN_FRAMES]
    if short:
        known_ids = ", ".join(str(i) for i in sorted(known))
        raise MeasurementError(
            "too few frames to learn the pose of marker(s) " + ", ".join(
                f"{u} ({counts[u]} frame{'s' if counts[u] != 1 else ''})" for u in short)
            + f" on the {link} link: {MIN_FRAMES} or more must show each of them together with marker(s) "
            f"{known_ids} of known pose")
    # settle every frame's planar ambiguity by the poses most frames agree on
    rel: dict[int, np.ndarray] = {}
    for u in unknown:
        hyps = [[invert_transform(L) @ T for L in links for T in c[u]] for _, links, c in used if u in c]
        scale = float(np.median([np.linalg.norm(h[0][:3, 3]) for h in hyps])) + sizes[u]
        rel[u] = _consensus(hyps, scale)
    starts = []
    for _, links, c in used:
        def misfit(L: np.ndarray, c: dict[int, list[np.ndarray]] = c) -> float:
            return sum(min(_pose_distance(invert_transform(L) @ T, rel[u], sizes[u]) for T in c[u]) for u in c)
        starts.append(min(links, key=misfit))
    keep = np.ones(len(used), bool)
    for attempt in range(3):  # fit, drop the frames that do not fit, fit again
        idx = np.flatnonzero(keep)
        x, res, rms_kept, obs_ids = _bundle([used[k] for k in idx], [starts[k] for k in idx], rel, known, sizes,
                                            unknown, K)
        frame_rms = np.full(len(used), np.inf)
        frame_rms[idx] = rms_kept
        med = float(np.median(frame_rms[keep]))
        bad = keep & (frame_rms > 3.0 * med + 0.5)
        if not bad.any() or attempt == 2:
            break
        keep &= ~bad
        frames_x = x[6 * len(unknown):].reshape(-1, 6)
        for n, k in enumerate(idx):
            starts[k] = _pose(frames_x[n])
        rel = {u: _pose(x[6 * j:6 * j + 6]) for j, u in enumerate(unknown)}
    cov = _covariance(res)
    out = []
    for j, u in enumerate(unknown):
        T = _pose(x[6 * j:6 * j + 6])
        mine = obs_ids == u  # its observations, one per kept frame that shows it
        rows = res.fun.reshape(-1, 4, 2)[mine].reshape(-1, 2)
        n = int(mine.sum())
        sig = np.sqrt(np.maximum(np.diag(cov)[6 * j:6 * j + 6], 0.0)) if cov is not None else np.full(6, np.nan)
        out.append(LearnedMarker(link, u, T, n, float(np.sqrt(np.mean(np.sum(rows**2, axis=1)))),
                                 float(np.degrees(np.linalg.norm(sig[:3]))), float(np.linalg.norm(sig[3:]))))
    return out, int((~keep).sum())


def _bundle(
    used: list, starts: list[np.ndarray], rel: dict[int, np.ndarray], known: dict[int, np.ndarray],
    sizes: dict[int, float], unknown: list[int], K: np.ndarray,
) -> tuple[np.ndarray, OptimizeResult, np.ndarray, np.ndarray]:
    """The frames fitted together: x = [each unknown marker's link_T_marker, each frame's cam_T_link] as
    (rotation vector, translation) sextets; returns x, the solver's result, every frame's RMS error (px) and the
    marker id of each observation (a marker in a frame; 8 residuals each, in order)."""
    nu, nf = len(unknown), len(used)
    x0 = np.concatenate([_sextet(rel[u]) for u in unknown] + [_sextet(T) for T in starts])
    col = {u: j for j, u in enumerate(unknown)}
    frame_of, marker_of, points, corners, obs_ids = [], [], [], [], []  # per observation (a marker in a frame)
    for k, (dets, _, _) in enumerate(used):
        for i in sorted(dets):
            obs_ids.append(i)
            frame_of.append(k)
            marker_of.append(col.get(i, -1))
            obj = marker_object_points(sizes[i])
            points.append(obj if i in col else obj @ known[i][:3, :3].T + known[i][:3, 3])
            corners.append(np.asarray(dets[i].corners_ideal_px, dtype=np.float64).reshape(4, 2))
    fk, mk = np.array(frame_of), np.array(marker_of)
    P0, uv = np.array(points), np.array(corners)  # (n, 4, 3) marker or link frame, (n, 4, 2) px
    is_u = mk >= 0

    def residuals(x: np.ndarray) -> np.ndarray:
        P = P0.copy()
        if nu:
            mu = x[:6 * nu].reshape(nu, 6)
            R_u = rotvecs_to_matrices(mu[:, :3])
            P[is_u] = np.einsum("nij,nkj->nki", R_u[mk[is_u]], P0[is_u]) + mu[mk[is_u], None, 3:]
        fr = x[6 * nu:].reshape(nf, 6)
        R_f = rotvecs_to_matrices(fr[:, :3])
        X = np.einsum("nij,nkj->nki", R_f[fk], P) + fr[fk, None, 3:]
        proj = np.stack([K[0, 0] * X[..., 0] / X[..., 2] + K[0, 2], K[1, 1] * X[..., 1] / X[..., 2] + K[1, 2]], -1)
        return (proj - uv).reshape(-1)

    sparsity = lil_matrix((8 * len(fk), 6 * (nu + nf)), dtype=int)
    for r, (k, j) in enumerate(zip(frame_of, marker_of, strict=True)):
        sparsity[8 * r:8 * r + 8, 6 * (nu + k):6 * (nu + k) + 6] = 1
        if j >= 0:
            sparsity[8 * r:8 * r + 8, 6 * j:6 * j + 6] = 1
    res = least_squares(residuals, x0, jac_sparsity=sparsity, method="trf", x_scale="jac", loss="soft_l1",
                        f_scale=1.0, max_nfev=200)
    per_obs = np.sqrt(np.mean(res.fun.reshape(-1, 8) ** 2, axis=1) * 2)
    frame_rms = np.full(nf, np.inf)
    for k in range(nf):
        sel = fk == k
        if sel.any():
            frame_rms[k] = float(np.sqrt(np.mean(per_obs[sel] ** 2)))
    return res.x, res, frame_rms, np.array(obs_ids)


def _covariance(res: OptimizeResult) -> np.ndarray | None:
    """The unknown parameters' covariance from the solver's Jacobian and residuals (None when singular)."""
    J = res.jac.toarray() if hasattr(res.jac, "toarray") else np.asarray(res.jac)
    dof = max(J.shape[0] - J.shape[1], 1)
    s2 = float(res.fun @ res.fun) / dof
    try:
        return np.linalg.inv(J.T @ J) * s2
    except np.linalg.LinAlgError:
        return None


def learn_link_markers(
    model: JointModel, K: np.ndarray, frames: Iterable[Sequence[MarkerDetection]], relearn: bool = False,
) -> MarkerSetCalibration:
    """The poses of the further markers of both links (those not yet known, or all with ``relearn``) from the
    detections of a calibration sequence (``frames``: one list per frame, ideal-image corners; the markers
    seen from several directions make the poses well determined). Raises MeasurementError when a marker is
    seen in too few frames together with a marker of known pose on its link."""
    by_frame = [{d.marker_id: d for d in dets} for dets in frames]
    learned: list[LearnedMarker] = []
    dropped = 0
    for link in LINKS:
        todo = [e for e in getattr(model, f"{link}_markers") if relearn or not e.known]
        if todo:
            got, n = _learn_link(link, model, K, by_frame, todo)
            learned += got
            dropped += n
    if not learned:
        raise MeasurementError("no marker to learn: the joint's further markers all have their poses (relearn them "
                               "with --relearn)" if model.has_marker_sets else
                               "the joint has no further markers: list them in the joint file's [[proximal.markers]] "
                               "and [[distal.markers]] tables")
    return MarkerSetCalibration(tuple(learned), len(by_frame), dropped)


def describe(cal: MarkerSetCalibration) -> list[str]:
    """One line per learned marker, for people."""
    lines = []
    for m in cal.markers:
        rv = np.degrees(matrices_to_rotvecs(m.link_T_marker[None, :3, :3])[0])
        lines.append(
            f"{m.link} marker {m.marker_id}: position [{', '.join(f'{v:.3f}' for v in m.link_T_marker[:3, 3])}] mm, "
            f"rotation [{', '.join(f'{v:.2f}' for v in rv)}] deg, from {m.frames} frames, RMS {m.rms_px:.3f} px, "
            f"1-sigma {m.sigma_deg:.3f} deg / {m.sigma_mm:.3f} mm"
            + ("" if math.isfinite(m.sigma_deg) else " (not determined: too little variety of views)"))
    return lines
