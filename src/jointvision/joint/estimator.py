"""The JointEstimator: the joint angle of one frame from its marker detections.

Both markers' poses are fitted jointly under the hinge constraint (``joint.fit``), starting from every pairing
of the two planar (IPPE) solutions of each marker. Wrong pairings cannot satisfy the constraint and end with a
much larger reprojection error; the remaining choice is scored by a likelihood ratio (with the previous
frame's angle as a prior in a sequence) and a frame whose evidence is not decisive is flagged ``ambiguous``
instead of guessed.

A link may carry several markers (``JointModel.proximal_markers``, ``distal_markers``): the link's pose is then
fitted to the corners of every visible marker of it at once (their corners placed in the link's frame), and
each visible marker's planar solutions give the link's starting poses. The angle survives any one marker
hidden as long as each link shows one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..geometry import (
    apply_transform,
    check_axis,
    invert_transform,
    make_transform,
    matrix_to_rotvec,
    rotation_angle_deg,
    swing_twist_unit,
)
from ..markers.detect import QUALITY_OK, MarkerDetection
from ..markers.pose import MarkerPose, PoseSolution, estimate_marker_pose, marker_object_points
from .fit import HingeFit
from .model import LINKS, JointModel
from .status import Status

#: starting poses of a link closer than this in rotation are one start, deg
_SAME_START_DEG = 2.0


@dataclass(frozen=True)
class JointEstimate:
    """The angle of one frame and everything a consumer needs to decide whether to trust it."""

    angle_deg: float
    status: Status
    sigma_deg: float = float("nan")
    reproj_px: float = float("nan")
    swing_deg: float = float("nan")
    ambiguity: float = float("nan")
    alt_angle_deg: float = float("nan")
    cam_T_prox: np.ndarray | None = None
    cam_T_dist: np.ndarray | None = None
    detections: tuple[MarkerDetection, ...] = ()
    poses: tuple[MarkerPose, ...] = ()  # each marker's own planar pose solutions (IPPE)
    markers_used: tuple[int, ...] = ()  # the ids of the markers the angle was fitted to, proximal link first

    @property
    def has_angle(self) -> bool:
        return self.status.has_angle and math.isfinite(self.angle_deg)


@dataclass
class EstimatorSettings:
    """``ambiguity_threshold``: largest probability of the alternative pose pair accepted as decisive.
    ``ambiguity_tolerance_deg``: alternatives closer than this in angle are not an ambiguity.
    ``corner_sigma_floor_px``: the smallest corner noise assumed when weighing the evidence (and, for corners
    without their own uncertainty, in ``sigma_deg``).
    ``residual_scale``, ``edge_scale``, ``edge_dof``: the corner noise behind ``sigma_deg`` when the detector
    reports each marker's corner uncertainty from its edge fits (``MarkerDetection.corner_sigma_px``): the
    reprojection residual's estimate (it misses the part of the corner errors the poses absorb; they come
    from whole edge lines) and the edge fits' (they miss errors shared by a marker's edges, such as its blur
    estimate's), each scaled up, pooled as if the edge fits' were worth ``edge_dof`` residual degrees of
    freedom.
    ``blur_bias_px``: a systematic corner error that grows with the square of the markers' blur (the edge
    model's residual pull of the neighbouring edges), ``blur_bias_px * blur_px**2`` px, added in quadrature.
    The scales and the blur term were fitted together to the simulator's errors (``benchmarks/
    lighting_defocus.py``: 640x480 at blur 0.6-2.5 px, 1920x1080 at 1-6 px, even and uneven light, two
    seeds pooled): RMS error over the median sigma_deg then lies within 0.71-1.35 in every condition (two
    seeds, measured with the present edge model).
    ``fallback_sigma_px``: the corner noise assumed for a marker whose corners carry no uncertainty of their own
    (the edge model did not fit it: ``QUALITY_FALLBACK`` or ``QUALITY_UNREFINED``) beside markers whose corners
    do: its corners are weighted down accordingly in the fit and counted so in ``sigma_deg``. On the far scene
    (the distal marker seen 60 deg oblique) such corners were off by 0.27 px RMS, 6 times the refined ones.
    ``prior_sigma_deg`` and ``max_rate_deg_s``: the previous frame's angle as a prior (frames given a time
    stamp only: frames without one are taken as independent views).
    ``hold_s``: how long the last pose of a hidden marker is used in its place (0 to switch off)."""

    ambiguity_threshold: float = 0.01
    ambiguity_tolerance_deg: float = 1.0
    corner_sigma_floor_px: float = 0.05
    residual_scale: float = 1.8
    edge_scale: float = 1.2
    edge_dof: float = 6.0
    blur_bias_px: float = 0.001
    fallback_sigma_px: float = 0.3
    prior_sigma_deg: float = 3.0
    max_rate_deg_s: float = 300.0
    hold_s: float = 1.0
    constrained: bool = True


@dataclass
class _LinkView:
    """What a frame shows of one link: its visible markers (ids), their corners in the ideal image (img,
    (4n, 2) px) and in the link's frame (obj, (4n, 3) mm; None for the link's first marker alone), and the
    link poses cam_T_link that the markers' planar solutions give (the fit's starts)."""

    ids: tuple[int, ...]
    img: np.ndarray
    obj: np.ndarray | None
    starts: list[PoseSolution]
    dets: list[MarkerDetection]
    error_ratio: float  # of the first visible marker's planar solutions (1 = fully ambiguous)


@dataclass
class _Candidate:
    cost: float
    theta: float
    x: tuple[np.ndarray, np.ndarray, np.ndarray]  # cam_R_prox, cam_t_prox, cam_t_dist
    sigma_theta: float
    score: float = 0.0


class JointEstimator:
    """Turns the detections of one frame into a JointEstimate; in a sequence (frames with time stamps) the
    previous frame's angle is a prior."""

    def __init__(self, model: JointModel, K: np.ndarray, settings: EstimatorSettings | None = None) -> None:
        self.model = model
        self.K = np.asarray(K, dtype=np.float64)
        self.settings = settings or EstimatorSettings()
        self.axis = np.asarray(model.angle_axis)
        self._unit_axis = check_axis(self.axis)
        self.zero_R = model.zero_R
        self.obj = marker_object_points(model.marker_mm)
        self._fitter = HingeFit(
            self.K, self.obj, self.axis, self.zero_R,
            None if model.hinge_point_mm is None else np.asarray(model.hinge_point_mm),
            None if model.rest_offset_mm is None else np.asarray(model.rest_offset_mm),
        )
        self._cols_pair = self._fitter._columns(True)[0]
        self._cols_held = self._fitter._columns(False)[0]
        # every marker with a known pose on its link -> (side in mm, corners in the link frame, marker_T_link)
        self._links = {link: [i for i, _, _ in model.link_markers(link)] for link in LINKS}
        self._first = {"proximal": model.proximal_id, "distal": model.distal_id}
        self._marker: dict[int, tuple[float, np.ndarray, np.ndarray]] = {
            i: (side, apply_transform(T, marker_object_points(side)), invert_transform(T))
            for link in LINKS for i, side, T in model.link_markers(link)
        }
        self._prev_angle: float | None = None
        self._prev_t: float | None = None
        self._last: dict[str, tuple[PoseSolution, float]] = {}

    def reset(self) -> None:
        self._prev_angle = None
        self._prev_t = None
        self._last.clear()

    # -- helpers -------------------------------------------------------------------------------------
    def _relative_twist(self, Rp: np.ndarray, Rd: np.ndarray) -> tuple[float, float]:
        """(twist, swing) in radians of the zero-corrected relative rotation."""
        return swing_twist_unit(Rp.T @ Rd @ self.zero_R.T, self._unit_axis)

    def _prior(self, t_s: float | None) -> tuple[float, float] | None:
        if self._prev_angle is None or t_s is None or self._prev_t is None:
            return None
        dt = max(0.0, t_s - self._prev_t)
        if dt > 2.0:
            return None
        s = self.settings
        return self._prev_angle, s.prior_sigma_deg + s.max_rate_deg_s * dt

    def _fit(self, starts: list[tuple[PoseSolution, PoseSolution]], mp: np.ndarray | None,
             md: np.ndarray, obj_p: np.ndarray | None = None, obj_d: np.ndarray | None = None,
             weights: np.ndarray | None = None) -> list[_Candidate]:
        """Fit the hinge model from each (proximal, distal) starting pose pair, all in one batch."""
        Rp = np.array([sp.R for sp, _ in starts])
        Rd = np.array([sd.R for _, sd in starts])
        theta0 = np.array([self._relative_twist(a, b)[0] for a, b in zip(Rp, Rd, strict=True)])
        tp = np.array([sp.tvec for sp, _ in starts])
        td = np.array([sd.tvec for _, sd in starts])
        floor = self.settings.corner_sigma_floor_px**2
        Rp, tp, theta, td, cost, var = self._fitter.fit(Rp, tp, theta0, td, mp, md, drop_floor=floor, obj_p=obj_p,
                                                        obj_d=obj_d, weights=weights)
        return [
            _Candidate(float(cost[k]), float(theta[k]), (Rp[k], tp[k], td[k]), math.sqrt(max(float(var[k]), 0.0)))
            for k in range(len(starts))
        ]

    def _decide(
        self, cands: list[_Candidate], dof: int, t_s: float | None, dets: list[MarkerDetection]
    ) -> tuple[_Candidate, float, float]:
        """Choose among candidates: returns (best, probability of the alternative, alternative angle)."""
        s = self.settings
        best_cost = min(c.cost for c in cands)
        sigma2 = max(self._corner_var(best_cost, dof, dets), s.corner_sigma_floor_px**2)
        prior = self._prior(t_s)
        for c in cands:
            c.score = c.cost / sigma2
            if prior is not None:
                c.score += (math.degrees(c.theta) - prior[0]) ** 2 / prior[1] ** 2
        cands.sort(key=lambda c: c.score)
        best = cands[0]
        tol = math.radians(s.ambiguity_tolerance_deg)
        rivals = [c for c in cands[1:] if abs(c.theta - best.theta) > tol]
        if not rivals:
            return best, 0.0, float("nan")
        alt = rivals[0]
        delta = alt.score - best.score
        p_alt = 1.0 / (1.0 + math.exp(min(delta / 2.0, 700.0)))
        p_alt = 0.0 if p_alt < 1e-12 else p_alt
        return best, p_alt, math.degrees(alt.theta)

    def _corner_weights(self, dets: list[MarkerDetection]) -> tuple[np.ndarray | None, list[MarkerDetection]]:
        """Per-point weights of the fit where some markers' corners carry their own uncertainty and others do not
        (those assumed ``fallback_sigma_px``, weighted relative to the refined ones' noise as ``_corner_var``
        counts it), and the markers behind the fit's noise scale. (None, dets) where all or none carry it."""
        known = [d for d in dets if math.isfinite(d.corner_sigma_px)]
        if not known or len(known) == len(dets):
            return None, dets
        s = self.settings
        ref = s.edge_scale * math.sqrt(float(np.mean([d.corner_sigma_px**2 for d in known])))
        w_unknown = min(1.0, ref / max(s.fallback_sigma_px, 1e-9))
        w = np.repeat([1.0 if math.isfinite(d.corner_sigma_px) else w_unknown for d in dets], 4)
        return w, known

    def _corner_var(self, cost: float, dof: int, dets: list[MarkerDetection]) -> float:
        """Corner noise variance (px^2) behind sigma_deg: from the fit's residual and, where the detector
        reports it, from the edge fits (see EstimatorSettings)."""
        s = self.settings
        edge = [d.corner_sigma_px**2 for d in dets if math.isfinite(d.corner_sigma_px)]
        if len(edge) < len(dets):
            return max(cost / max(dof, 1), s.corner_sigma_floor_px**2)
        resid = s.residual_scale**2 * cost / max(dof, 1)
        var = (dof * resid + s.edge_dof * s.edge_scale**2 * float(np.mean(edge))) / (dof + s.edge_dof)
        blur = [d.blur_px for d in dets if math.isfinite(d.blur_px)]
        if blur:
            var += (s.blur_bias_px * float(np.mean(blur)) ** 2) ** 2
        return var

    def _swing_deg(self, vp: _LinkView, vd: _LinkView, Rp: np.ndarray, Rd: np.ndarray) -> float:
        """Swing of the planar solutions closest to the fitted poses (the hinge model's misfit)."""
        def closest(view: _LinkView, R: np.ndarray) -> np.ndarray:
            return min((sol.R for sol in view.starts), key=lambda Rs: np.linalg.norm(Rs - R))
        _, swing = self._relative_twist(closest(vp, Rp), closest(vd, Rd))
        return math.degrees(swing)

    def angle_sigma_unit(
        self, cam_T_prox: np.ndarray, cam_T_dist: np.ndarray, prox_ideal_px: np.ndarray | None,
        dist_ideal_px: np.ndarray,
    ) -> float:
        """The angle's 1-sigma in rad per px of corner noise (independent, the same for every coordinate) for
        corners ``prox_ideal_px``, ``dist_ideal_px`` (each (4, 2), ideal image) seen from the poses given: the
        hinge fit started there (it stays there for exact corners) and its sqrt((J^T J)^-1) at the angle, the
        factor behind ``sigma_deg``. ``prox_ideal_px`` None: the proximal pose held, as for
        ``held_proximal``."""
        Rp, Rd = cam_T_prox[:3, :3], cam_T_dist[:3, :3]
        theta = self._relative_twist(Rp, Rd)[0]
        *_, var = self._fitter.fit(Rp[None], cam_T_prox[None, :3, 3], np.array([theta]), cam_T_dist[None, :3, 3],
                                   prox_ideal_px, dist_ideal_px, drop_floor=self.settings.corner_sigma_floor_px**2)
        return math.sqrt(float(var[0])) if math.isfinite(float(var[0])) and var[0] >= 0 else math.inf

    def _view(self, link: str, poses: dict[int, MarkerPose], dets: dict[int, MarkerDetection]) -> _LinkView | None:
        """The link as this frame shows it (None when none of its markers is visible)."""
        ids = tuple(i for i in self._links[link] if i in poses)
        if not ids:
            return None
        good = tuple(i for i in ids if dets[i].quality == QUALITY_OK)
        if good and len(good) < len(ids):  # corners the edge model did not refine only where nothing better is
            ids = good
        img = np.concatenate([np.asarray(dets[i].corners_ideal_px, dtype=np.float64).reshape(4, 2) for i in ids])
        if ids == (self._first[link],):
            return _LinkView(ids, img, None, list(poses[ids[0]].solutions), [dets[ids[0]]], poses[ids[0]].error_ratio)
        obj = np.concatenate([self._marker[i][1] for i in ids])
        starts: list[PoseSolution] = []
        for i in ids:
            m_T_link = self._marker[i][2]
            for sol in poses[i].solutions:
                T = make_transform(sol.R, sol.tvec) @ m_T_link
                if all(rotation_angle_deg(T[:3, :3].T @ s.R) > _SAME_START_DEG for s in starts):
                    starts.append(_solution_from_T(T))
        return _LinkView(ids, img, obj, starts, [dets[i] for i in ids], poses[ids[0]].error_ratio)

    # -- main entry ----------------------------------------------------------------------------------
    def estimate(self, detections: list[MarkerDetection], t_s: float | None = None) -> JointEstimate:
        """The joint angle of one frame from its detections (others than the joint's ids are ignored).

        t_s : the frame's time (s) in a sequence: the previous frame's angle is then a prior, and a hidden
            proximal marker's last pose can stand in for it; None for an independent view."""
        m = self.model
        dets = {d.marker_id: d for d in detections if d.marker_id in self._marker}
        # the planar solutions start the hinge fit, which refines them with both links' corners: polished on
        # their own (Levenberg-Marquardt per marker) only where they are the answer (unconstrained)
        refine = not self.settings.constrained
        poses = {
            i: estimate_marker_pose(i, d.corners_ideal_px, self._marker[i][0], self.K, refine) for i, d in dets.items()
        }
        poses = {i: p for i, p in poses.items() if p.solutions}
        vp, vd = self._view("proximal", poses, dets), self._view("distal", poses, dets)
        dets_t = tuple(dets.values())
        if vp is not None and vd is not None:
            est = self._estimate_pair(vp, vd, t_s)
        elif vd is not None:
            est = self._estimate_held(vd, t_s)
        elif vp is not None:
            est = JointEstimate(float("nan"), Status.MISSING_DISTAL)
        else:
            est = JointEstimate(float("nan"), Status.MISSING_BOTH)
        used = (vp.ids if vp is not None else ()) + (vd.ids if vd is not None else ())
        est = replace(est, detections=dets_t, poses=tuple(poses.values()), markers_used=used)
        if est.has_angle:
            lo, hi = m.limits_deg
            if not lo <= est.angle_deg <= hi:
                est = replace(est, status=Status.OUT_OF_LIMITS)
            self._prev_angle, self._prev_t = est.angle_deg, t_s
            if est.status == Status.OK and t_s is not None and est.cam_T_prox is not None:
                self._last["prox"] = (_solution_from_T(est.cam_T_prox), t_s)
        return est

    def _estimate_pair(self, vp: _LinkView, vd: _LinkView, t_s: float | None) -> JointEstimate:
        s = self.settings
        if not s.constrained:
            return self._estimate_unconstrained(vp, vd)
        weights, scale_dets = self._corner_weights(vp.dets + vd.dets)
        cands = self._fit([(sp, sd) for sp in vp.starts for sd in vd.starts], vp.img, vd.img, vp.obj, vd.obj,
                          weights)
        n_points = len(vp.img) + len(vd.img)
        dof = 2 * n_points - self._cols_pair
        best, p_alt, alt_deg = self._decide(cands, dof, t_s, scale_dets)
        Rp, tp, td = best.x
        Rd = self._fitter.rotations(Rp, best.theta)
        sigma2 = self._corner_var(best.cost, dof, scale_dets)
        status = Status.AMBIGUOUS if p_alt > s.ambiguity_threshold else Status.OK
        angle = math.degrees(best.theta) if status == Status.OK else float("nan")
        cost = best.cost
        if weights is not None:  # the reprojection error in px, not in the weighted units
            r, _ = self._fitter.residuals(Rp[None], tp[None], np.array([best.theta]), td[None], vp.img, vd.img,
                                          vp.obj, vd.obj)
            cost = float(np.sum(r**2))
        return JointEstimate(
            angle_deg=angle,
            status=status,
            sigma_deg=math.degrees(best.sigma_theta * math.sqrt(sigma2)),
            reproj_px=math.sqrt(cost / n_points),
            swing_deg=self._swing_deg(vp, vd, Rp, Rd),
            ambiguity=p_alt,
            alt_angle_deg=alt_deg if status == Status.OK else math.degrees(best.theta),
            cam_T_prox=make_transform(Rp, tp),
            cam_T_dist=make_transform(Rd, td),
        )

    def _estimate_unconstrained(self, vp: _LinkView, vd: _LinkView) -> JointEstimate:
        """Each link's best planar solution on its own (the algorithm of the reference work, for comparison)."""
        sp, sd = vp.starts[0], vd.starts[0]
        twist, swing = self._relative_twist(sp.R, sd.R)
        return JointEstimate(
            angle_deg=math.degrees(twist),
            status=Status.OK,
            reproj_px=math.sqrt((sp.reproj_px**2 + sd.reproj_px**2) / 2),
            swing_deg=math.degrees(swing),
            ambiguity=max(vp.error_ratio, vd.error_ratio),
            cam_T_prox=make_transform(sp.R, sp.tvec),
            cam_T_dist=make_transform(sd.R, sd.tvec),
        )

    def _estimate_held(self, vd: _LinkView, t_s: float | None) -> JointEstimate:
        """The distal link alone. The hidden proximal link is replaced by its last pose for ``hold_s`` (the
        proximal link is the one that stays put); a hidden distal link leaves the angle unknown."""
        s = self.settings
        held = self._last.get("prox")
        if held is None or t_s is None or s.hold_s <= 0 or t_s - held[1] > s.hold_s or not s.constrained:
            return JointEstimate(float("nan"), Status.MISSING_PROXIMAL)
        cands = self._fit([(held[0], sol) for sol in vd.starts], None, vd.img, None, vd.obj)
        dof = 2 * len(vd.img) - self._cols_held
        best, p_alt, alt_deg = self._decide(cands, dof, t_s, vd.dets)
        Rp, tp, td = best.x
        Rd = self._fitter.rotations(Rp, best.theta)
        ambiguous = p_alt > s.ambiguity_threshold
        sigma2 = self._corner_var(best.cost, dof, vd.dets)
        return JointEstimate(
            angle_deg=float("nan") if ambiguous else math.degrees(best.theta),
            status=Status.AMBIGUOUS if ambiguous else Status.HELD_PROXIMAL,
            sigma_deg=math.degrees(best.sigma_theta * math.sqrt(sigma2)),
            reproj_px=math.sqrt(best.cost / len(vd.img)),
            ambiguity=p_alt,
            alt_angle_deg=alt_deg,
            cam_T_prox=make_transform(Rp, tp),
            cam_T_dist=make_transform(Rd, td),
        )


def _solution_from_T(T: np.ndarray) -> PoseSolution:
    return PoseSolution(matrix_to_rotvec(T[:3, :3]), T[:3, 3].copy(), float("nan"))
