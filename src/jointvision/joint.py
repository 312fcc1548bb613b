"""JointModel (markers, hinge axis, zero offset, limits), its TOML file, and the JointEstimator.

The estimator fits both markers' poses jointly under the hinge constraint

    cam_R_dist = cam_R_prox @ Rot(axis, theta) @ zero_R

(10 parameters: proximal rotation and translation, theta, distal translation) to the 8 refined corners,
starting from every pairing of the two planar (IPPE) solutions of each marker. Wrong pairings cannot satisfy
the constraint and end with a much larger reprojection error; the remaining choice is scored by a likelihood
ratio (with the previous frame's angle as a prior in a sequence) and a frame whose evidence is not decisive is
flagged ``ambiguous`` instead of guessed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import tomli_w

from .detect import MarkerDetection
from .errors import ConfigError
from .geometry import (
    axis_angle_matrix,
    axis_to_text,
    check_axis,
    make_transform,
    matrix_to_rotvec,
    parse_axis,
    rotvec_to_matrix,
    swing_twist,
)
from .markers import DEFAULT_DICTIONARY
from .pose import MarkerPose, PoseSolution, estimate_marker_pose, marker_object_points
from .tomlfile import read_toml

STATUS_OK = "ok"
STATUS_MISSING_PROXIMAL = "missing_proximal"
STATUS_MISSING_DISTAL = "missing_distal"
STATUS_MISSING_BOTH = "missing_both"
STATUS_AMBIGUOUS = "ambiguous"
STATUS_OUT_OF_LIMITS = "out_of_limits"
STATUS_HELD_PROXIMAL = "held_proximal"
STATUS_BAD_FRAME = "bad_frame"
#: statuses whose angle a controller may use
ANGLE_STATUSES = (STATUS_OK, STATUS_OUT_OF_LIMITS, STATUS_HELD_PROXIMAL)


@dataclass(frozen=True)
class JointModel:
    """What the estimator must know about the instrument.

    axis : hinge axis in the proximal marker frame (unit vector)
    zero_rotvec_deg : prox_R_dist with the joint locked at 0 deg, as a rotation vector in degrees
    """

    dictionary: str = DEFAULT_DICTIONARY
    proximal_id: int = 30
    distal_id: int = 42
    marker_mm: float = 9.0
    axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    zero_rotvec_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    limits_deg: tuple[float, float] = (-90.0, 90.0)
    zero_spread_deg: float | None = None
    zero_frames: int | None = None
    rest_offset_mm: tuple[float, float, float] | None = None
    hinge_point_mm: tuple[float, float, float] | None = None
    hinge_rms_mm: float | None = None

    def __post_init__(self) -> None:
        if self.proximal_id == self.distal_id:
            raise ConfigError(f"proximal and distal ids must differ (both are {self.proximal_id})")
        if self.proximal_id < 0 or self.distal_id < 0:
            raise ConfigError("marker ids must be >= 0")
        if not (math.isfinite(self.marker_mm) and self.marker_mm > 0):
            raise ConfigError(f"marker size must be a positive length in mm, got {self.marker_mm}")
        try:
            axis = check_axis(self.axis)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        object.__setattr__(self, "axis", tuple(float(a) for a in axis))
        lo, hi = self.limits_deg
        if not lo < hi:
            raise ConfigError(f"joint limits must be increasing, got {self.limits_deg}")
        for name in ("zero_rotvec_deg", "rest_offset_mm", "hinge_point_mm"):
            v = getattr(self, name)
            if v is None:
                continue
            a = np.asarray(v, dtype=float)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ConfigError(f"{name} must be three finite numbers, got {v}")
            object.__setattr__(self, name, tuple(float(x) for x in a))

    @property
    def zero_R(self) -> np.ndarray:
        """prox_R_dist at 0 deg, shape (3, 3)."""
        return rotvec_to_matrix(np.radians(self.zero_rotvec_deg))

    def with_zero(
        self, prox_R_dist: np.ndarray, spread_deg: float, frames: int, rest_offset_mm: np.ndarray | None = None
    ) -> JointModel:
        """This model with a new zero offset (and the distal marker's position at 0 deg, when measured).
        A new zero invalidates the hinge point, which was measured relative to the old one."""
        return replace(
            self,
            zero_rotvec_deg=tuple(float(v) for v in np.degrees(matrix_to_rotvec(prox_R_dist))),
            zero_spread_deg=float(spread_deg),
            zero_frames=int(frames),
            rest_offset_mm=None if rest_offset_mm is None else tuple(float(v) for v in rest_offset_mm),
            hinge_point_mm=None,
            hinge_rms_mm=None,
        )

    def with_hinge(self, hinge_point_mm: np.ndarray, rest_offset_mm: np.ndarray, rms_mm: float) -> JointModel:
        return replace(
            self,
            hinge_point_mm=tuple(float(v) for v in hinge_point_mm),
            rest_offset_mm=tuple(float(v) for v in rest_offset_mm),
            hinge_rms_mm=float(rms_mm),
        )

    def to_toml(self) -> dict:
        d: dict = {
            "dictionary": self.dictionary,
            "proximal_id": self.proximal_id,
            "distal_id": self.distal_id,
            "marker_mm": self.marker_mm,
            "axis": axis_to_text(np.array(self.axis)),
            "limits_deg": list(self.limits_deg),
            "zero": {"rotvec_deg": list(self.zero_rotvec_deg)},
        }
        if self.zero_spread_deg is not None:
            d["zero"]["spread_deg"] = self.zero_spread_deg
        if self.zero_frames is not None:
            d["zero"]["frames"] = self.zero_frames
        if self.rest_offset_mm is not None:
            d["zero"]["distal_offset_mm"] = list(self.rest_offset_mm)
        if self.hinge_point_mm is not None:
            d["hinge"] = {"point_mm": list(self.hinge_point_mm)}
            if self.hinge_rms_mm is not None:
                d["hinge"]["fit_rms_mm"] = self.hinge_rms_mm
        return d


def save_joint(model: JointModel, path: str | Path) -> None:
    """Write the joint file (TOML)."""
    header = (
        "# jointvision joint file: markers, hinge axis (proximal marker frame) and zero offset\n"
        "# zero.rotvec_deg: relative rotation prox_R_dist with the joint locked at 0 deg (rotation vector, deg)\n"
        "# zero.distal_offset_mm: distal marker origin in the proximal marker frame at 0 deg\n"
        "# hinge.point_mm: a point of the hinge axis in the proximal marker frame (from 'jointvision hinge')\n"
    )
    Path(path).write_text(header + tomli_w.dumps(model.to_toml()), encoding="utf-8")


def load_joint(path: str | Path) -> JointModel:
    """Read a joint file written by ``save_joint`` (``jointvision zero``)."""
    data = read_toml(path, "joint file")
    try:
        zero = data.get("zero", {})
        hinge = data.get("hinge", {})
        axis = data.get("axis", "y")
        return JointModel(
            dictionary=str(data.get("dictionary", DEFAULT_DICTIONARY)),
            proximal_id=int(data.get("proximal_id", 30)),
            distal_id=int(data.get("distal_id", 42)),
            marker_mm=float(data.get("marker_mm", 9.0)),
            axis=tuple(parse_axis(axis) if isinstance(axis, str) else check_axis(axis)),
            zero_rotvec_deg=tuple(float(v) for v in zero.get("rotvec_deg", (0.0, 0.0, 0.0))),
            limits_deg=tuple(float(v) for v in data.get("limits_deg", (-90.0, 90.0))),
            zero_spread_deg=zero.get("spread_deg"),
            zero_frames=zero.get("frames"),
            rest_offset_mm=zero.get("distal_offset_mm"),
            hinge_point_mm=hinge.get("point_mm"),
            hinge_rms_mm=hinge.get("fit_rms_mm"),
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: malformed joint file ({exc})") from None


@dataclass(frozen=True)
class JointEstimate:
    """The angle of one frame and everything a consumer needs to decide whether to trust it."""

    angle_deg: float
    status: str
    sigma_deg: float = float("nan")
    reproj_px: float = float("nan")
    swing_deg: float = float("nan")
    ambiguity: float = float("nan")
    alt_angle_deg: float = float("nan")
    cam_T_prox: np.ndarray | None = None
    cam_T_dist: np.ndarray | None = None
    detections: tuple[MarkerDetection, ...] = ()

    @property
    def has_angle(self) -> bool:
        return self.status in ANGLE_STATUSES and math.isfinite(self.angle_deg)


@dataclass
class EstimatorSettings:
    """``ambiguity_threshold``: largest probability of the alternative pose pair accepted as decisive.
    ``ambiguity_tolerance_deg``: alternatives closer than this in angle are not an ambiguity.
    ``corner_sigma_floor_px``: the smallest corner noise assumed when weighing the evidence.
    ``prior_sigma_deg`` and ``max_rate_deg_s``: the previous frame's angle as a prior.
    ``hold_s``: how long the last pose of a hidden marker is used in its place (0 to switch off)."""

    ambiguity_threshold: float = 0.01
    ambiguity_tolerance_deg: float = 1.0
    corner_sigma_floor_px: float = 0.05
    prior_sigma_deg: float = 3.0
    max_rate_deg_s: float = 300.0
    hold_s: float = 1.0
    constrained: bool = True


@dataclass
class _Candidate:
    cost: float
    theta: float
    x: tuple[np.ndarray, np.ndarray, np.ndarray]  # cam_R_prox, cam_t_prox, cam_t_dist
    sigma_theta: float
    score: float = 0.0


def _project_jac(X: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of camera-frame points X (..., 3) -> (uv (..., 2), d uv / d X (..., 2, 3))."""
    fx, fy = K[0, 0], K[1, 1]
    iz = 1.0 / X[..., 2]
    x, y = X[..., 0] * iz, X[..., 1] * iz
    uv = np.stack([fx * x + K[0, 2], fy * y + K[1, 2]], axis=-1)
    D = np.zeros(X.shape[:-1] + (2, 3))
    D[..., 0, 0] = fx * iz
    D[..., 0, 2] = -fx * x * iz
    D[..., 1, 1] = fy * iz
    D[..., 1, 2] = -fy * y * iz
    return uv, D


def _cross_jac(D: np.ndarray, V: np.ndarray) -> np.ndarray:
    """D @ (-[V]x) for D (..., 2, 3) and V (..., 3): the Jacobian of a left rotation increment."""
    # -[V]x = [[0, V2, -V1], [-V2, 0, V0], [V1, -V0, 0]]
    v0, v1, v2 = V[..., None, 0], V[..., None, 1], V[..., None, 2]
    d0, d1, d2 = D[..., 0], D[..., 1], D[..., 2]
    return np.stack([-d1 * v2 + d2 * v1, d0 * v2 - d2 * v0, -d0 * v1 + d1 * v0], axis=-1)


def _rotvecs_to_matrices(r: np.ndarray) -> np.ndarray:
    """Rodrigues for a batch of rotation vectors (B, 3) -> (B, 3, 3)."""
    theta = np.linalg.norm(r, axis=1)
    safe = np.where(theta < 1e-12, 1.0, theta)
    k = r / safe[:, None]
    K = np.zeros((r.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], (1.0 - np.cos(theta))[:, None, None]
    return np.eye(3) + s * K + c * (K @ K)


@dataclass
class _HingeFit:
    """Levenberg-Marquardt fit of both marker poses under the hinge model, for a batch of starting points.

    State per start: cam_R_prox (updated on the left by exp(delta)), cam_t_prox, theta, cam_t_dist. The distal
    rotation is cam_R_prox Rot(axis, theta) zero_R. When the hinge geometry is known (``hinge_point`` on the
    axis and ``rest``, the distal marker origin at 0 deg, both in the proximal frame), the distal position
    follows from theta too: p + Rot(axis, theta) (rest - p). Without proximal corners the proximal pose is
    held fixed and only theta (and the distal translation, if free) is fitted.
    """

    K: np.ndarray
    obj: np.ndarray
    axis: np.ndarray
    zero_R: np.ndarray
    hinge_point: np.ndarray | None = None
    rest: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.pinned = self.hinge_point is not None and self.rest is not None
        # distal corners before Rot(axis, theta): zero_R obj (+ rest - p when the hinge geometry is known)
        self._q = self.obj @ self.zero_R.T
        if self.pinned:
            self._q = self._q + (np.asarray(self.rest) - np.asarray(self.hinge_point))
        self._a_x_q = np.cross(self.axis, self._q)  # d(Rot(a, theta) q)/d theta, before rotation
        a = self.axis
        self._ax = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])

    def _axis_rotations(self, theta: np.ndarray) -> np.ndarray:
        """Rot(axis, theta) for a batch of angles (B,) -> (B, 3, 3)."""
        s, c = np.sin(theta)[:, None, None], (1.0 - np.cos(theta))[:, None, None]
        return np.eye(3) + s * self._ax + c * (self._ax @ self._ax)

    def rotations(self, Rp: np.ndarray, theta: float) -> np.ndarray:
        return Rp @ axis_angle_matrix(self.axis, theta) @ self.zero_R

    def _columns(self, free_prox: bool) -> tuple[int, int]:
        """(number of parameters, index of theta)."""
        th = 6 if free_prox else 0
        return th + 1 + (0 if self.pinned else 3), th

    def residuals(
        self, Rp: np.ndarray, tp: np.ndarray, theta: np.ndarray, td: np.ndarray, mp: np.ndarray | None,
        md: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (B, m) in px and Jacobians (B, m, n); columns [delta(3), tp(3) if mp][theta][td(3)]."""
        free_prox = mp is not None
        ncols, th = self._columns(free_prox)
        B = theta.shape[0]
        nres = 16 if free_prox else 8
        r = np.empty((B, nres))
        J = np.zeros((B, nres, ncols))
        row = 0
        if free_prox:
            V = np.einsum("ij,bkj->bik", self.obj, Rp)  # Rp obj, (B, 4, 3)
            uv, D = _project_jac(V + tp[:, None, :], self.K)
            Jb = J[:, 0:8].reshape(B, 4, 2, ncols)
            Jb[..., 0:3] = _cross_jac(D, V)
            Jb[..., 3:6] = D
            r[:, 0:8] = (uv - mp).reshape(B, 8)
            row = 8
        RA = Rp @ self._axis_rotations(theta)
        V = np.einsum("ij,bkj->bik", self._q, RA)  # (B, 4, 3)
        if self.pinned:
            hp = np.einsum("j,bkj->bk", np.asarray(self.hinge_point), Rp)
            V = V + hp[:, None, :]
            origin = tp
        else:
            origin = td
        uv, D = _project_jac(V + origin[:, None, :], self.K)
        Jb = J[:, row:row + 8].reshape(B, 4, 2, ncols)
        if free_prox:
            Jb[..., 0:3] = _cross_jac(D, V)
            if self.pinned:
                Jb[..., 3:6] = D
        dX = np.einsum("ij,bkj->bik", self._a_x_q, RA)
        Jb[..., th] = np.einsum("bnij,bnj->bni", D, dX)
        if not self.pinned:
            Jb[..., th + 1:th + 4] = D
        r[:, row:row + 8] = (uv - md).reshape(B, 8)
        return r, J

    def fit(
        self, Rp: np.ndarray, tp: np.ndarray, theta: np.ndarray, td: np.ndarray, mp: np.ndarray | None,
        md: np.ndarray, iters: int = 20, drop_floor: float = 0.05**2,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Fit every start of the batch (Rp (B, 3, 3), tp (B, 3), theta (B,), td (B, 3)).

        Returns (Rp, tp, theta, td, cost (B,), var_theta_unit (B,)); var_theta_unit is (J^T J)^-1 at theta.
        ``drop_floor``: squared corner noise (px^2) below which cost differences are not worth pursuing."""
        free_prox = mp is not None
        n, th_col = self._columns(free_prox)
        state = [Rp.copy(), tp.copy(), theta.astype(float).copy(), td.copy()]
        r, J = self.residuals(*state, mp, md)
        cost = np.einsum("bi,bi->b", r, r)
        lam = np.full(cost.shape, 1e-6)
        active = np.ones(cost.shape, bool)
        eye = np.eye(n)
        for it in range(iters):
            JtJ = np.einsum("bij,bik->bjk", J, J)
            g = np.einsum("bij,bi->bj", J, r)
            diag = np.einsum("bii->bi", JtJ) + 1e-12
            A = JtJ + lam[:, None, None] * diag[:, :, None] * eye
            try:
                dx = -np.linalg.solve(A, g[..., None])[..., 0]
            except np.linalg.LinAlgError:
                dx = -np.einsum("bij,bj->bi", np.linalg.pinv(A), g)
            # stop where the linear model promises no worthwhile decrease; after a few iterations, also
            # stop starts whose cost is far above the best one (they can neither win nor cause ambiguity)
            active &= -np.einsum("bi,bi->b", g, dx) > 1e-8 * cost + 1e-12
            if it >= 3:
                active &= cost <= 25.0 * (cost.min() + 16 * drop_floor)
            if not active.any():
                break
            dx[~active] = 0.0
            new = self._step(state, dx, free_prox)
            rn, Jn = self.residuals(*new, mp, md)
            cn = np.einsum("bi,bi->b", rn, rn)
            better = (cn <= cost) & active
            # converged: the cost no longer falls, or the step no longer moves theta (1e-6 deg)
            done = better & ((cost - cn <= 1e-7 * cost + 1e-12) | (np.abs(dx[:, th_col]) < 2e-8))
            for k, (old, nw) in enumerate(zip(state, new, strict=True)):
                state[k] = np.where(better.reshape((-1,) + (1,) * (old.ndim - 1)), nw, old)
            r = np.where(better[:, None], rn, r)
            J = np.where(better[:, None, None], Jn, J)
            cost = np.where(better, cn, cost)
            lam = np.where(better, np.maximum(lam * 0.1, 1e-10), lam * 10)
            active &= ~done
        JtJ = np.einsum("bij,bik->bjk", J, J)
        try:
            var = np.linalg.inv(JtJ)[:, th_col, th_col]
        except np.linalg.LinAlgError:
            var = np.full(cost.shape, np.inf)
        Rp, tp, theta, td = state
        if self.pinned:
            A = self._axis_rotations(theta)
            p = np.asarray(self.hinge_point)
            td = np.einsum("bij,bj->bi", Rp, p + np.einsum("bij,j->bi", A, np.asarray(self.rest) - p)) + tp
        return Rp, tp, (theta + np.pi) % (2 * np.pi) - np.pi, td, cost, var

    def _step(self, state: list, dx: np.ndarray, free_prox: bool) -> list:
        Rp, tp, theta, td = state
        i = 0
        if free_prox:
            Rp = _rotvecs_to_matrices(dx[:, 0:3]) @ Rp
            tp = tp + dx[:, 3:6]
            i = 6
        theta = theta + dx[:, i]
        if not self.pinned:
            td = td + dx[:, i + 1:i + 4]
        return [Rp, tp, theta, td]


class JointEstimator:
    """Turns the detections of one frame into a JointEstimate; keeps the previous frame as a prior."""

    def __init__(self, model: JointModel, K: np.ndarray, settings: EstimatorSettings | None = None) -> None:
        self.model = model
        self.K = np.asarray(K, dtype=np.float64)
        self.settings = settings or EstimatorSettings()
        self.axis = np.asarray(model.axis)
        self.zero_R = model.zero_R
        self.obj = marker_object_points(model.marker_mm)
        self._fitter = _HingeFit(
            self.K, self.obj, self.axis, self.zero_R,
            None if model.hinge_point_mm is None else np.asarray(model.hinge_point_mm),
            None if model.rest_offset_mm is None else np.asarray(model.rest_offset_mm),
        )
        self._dof_pair = 16 - self._fitter._columns(True)[0]
        self._dof_held = 8 - self._fitter._columns(False)[0]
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
        return swing_twist(Rp.T @ Rd @ self.zero_R.T, self.axis)

    def _prior(self, t_s: float | None) -> tuple[float, float] | None:
        if self._prev_angle is None:
            return None
        dt = 0.0 if (t_s is None or self._prev_t is None) else max(0.0, t_s - self._prev_t)
        if dt > 2.0:
            return None
        s = self.settings
        return self._prev_angle, s.prior_sigma_deg + s.max_rate_deg_s * dt

    def _fit(self, starts: list[tuple[PoseSolution, PoseSolution]], mp: np.ndarray | None,
             md: np.ndarray) -> list[_Candidate]:
        """Fit the hinge model from each (proximal, distal) starting pose pair, all in one batch."""
        Rp = np.array([sp.R for sp, _ in starts])
        Rd = np.array([sd.R for _, sd in starts])
        theta0 = np.array([self._relative_twist(a, b)[0] for a, b in zip(Rp, Rd, strict=True)])
        tp = np.array([sp.tvec for sp, _ in starts])
        td = np.array([sd.tvec for _, sd in starts])
        floor = self.settings.corner_sigma_floor_px**2
        Rp, tp, theta, td, cost, var = self._fitter.fit(Rp, tp, theta0, td, mp, md, drop_floor=floor)
        return [
            _Candidate(float(cost[k]), float(theta[k]), (Rp[k], tp[k], td[k]), math.sqrt(max(float(var[k]), 0.0)))
            for k in range(len(starts))
        ]

    def _decide(
        self, cands: list[_Candidate], dof: int, t_s: float | None
    ) -> tuple[_Candidate, float, float]:
        """Choose among candidates: returns (best, probability of the alternative, alternative angle)."""
        s = self.settings
        best_cost = min(c.cost for c in cands)
        sigma2 = max(best_cost / max(dof, 1), s.corner_sigma_floor_px**2)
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

    def _swing_deg(self, poses: dict[int, MarkerPose], Rp: np.ndarray, Rd: np.ndarray) -> float:
        """Swing of the per-marker solutions closest to the fitted poses (the hinge model's misfit)."""
        def closest(mp: MarkerPose, R: np.ndarray) -> np.ndarray:
            return min((sol.R for sol in mp.solutions), key=lambda Rs: np.linalg.norm(Rs - R))
        m = self.model
        _, swing = self._relative_twist(closest(poses[m.proximal_id], Rp), closest(poses[m.distal_id], Rd))
        return math.degrees(swing)

    # -- main entry ----------------------------------------------------------------------------------
    def estimate(self, detections: list[MarkerDetection], t_s: float | None = None) -> JointEstimate:
        """The joint angle of one frame from its detections (others than the joint's ids are ignored)."""
        m = self.model
        dets = {d.marker_id: d for d in detections if d.marker_id in (m.proximal_id, m.distal_id)}
        poses = {
            i: estimate_marker_pose(i, d.corners_ideal_px, m.marker_mm, self.K) for i, d in dets.items()
        }
        poses = {i: p for i, p in poses.items() if p.solutions}
        has_p, has_d = m.proximal_id in poses, m.distal_id in poses
        dets_t = tuple(dets.values())
        if has_p and has_d:
            est = self._estimate_pair(poses, dets, t_s)
        elif has_p or has_d:
            est = self._estimate_held(poses, dets, t_s, has_p)
        else:
            est = JointEstimate(float("nan"), STATUS_MISSING_BOTH)
        est = replace(est, detections=dets_t)
        if est.has_angle:
            lo, hi = m.limits_deg
            if not lo <= est.angle_deg <= hi:
                est = replace(est, status=STATUS_OUT_OF_LIMITS)
            self._prev_angle, self._prev_t = est.angle_deg, t_s
            if est.status == STATUS_OK and t_s is not None and est.cam_T_prox is not None:
                self._last["prox"] = (_solution_from_T(est.cam_T_prox), t_s)
        return est

    def _estimate_pair(
        self, poses: dict[int, MarkerPose], dets: dict[int, MarkerDetection], t_s: float | None
    ) -> JointEstimate:
        m, s = self.model, self.settings
        pp, pd = poses[m.proximal_id], poses[m.distal_id]
        ip, idist = dets[m.proximal_id].corners_ideal_px, dets[m.distal_id].corners_ideal_px
        if not s.constrained:
            return self._estimate_unconstrained(pp, pd)
        cands = self._fit([(sp, sd) for sp in pp.solutions for sd in pd.solutions], ip, idist)
        best, p_alt, alt_deg = self._decide(cands, self._dof_pair, t_s)
        Rp, tp, td = best.x
        Rd = self._fitter.rotations(Rp, best.theta)
        reproj = math.sqrt(best.cost / 8)
        sigma2 = max(best.cost / self._dof_pair, s.corner_sigma_floor_px**2)
        status = STATUS_AMBIGUOUS if p_alt > s.ambiguity_threshold else STATUS_OK
        angle = math.degrees(best.theta) if status == STATUS_OK else float("nan")
        return JointEstimate(
            angle_deg=angle,
            status=status,
            sigma_deg=math.degrees(best.sigma_theta * math.sqrt(sigma2)),
            reproj_px=reproj,
            swing_deg=self._swing_deg(poses, Rp, Rd),
            ambiguity=p_alt,
            alt_angle_deg=alt_deg if status == STATUS_OK else math.degrees(best.theta),
            cam_T_prox=make_transform(Rp, tp),
            cam_T_dist=make_transform(Rd, td),
        )

    def _estimate_unconstrained(self, pp: MarkerPose, pd: MarkerPose) -> JointEstimate:
        """Each marker's best solution on its own (the algorithm of the reference work, for comparison)."""
        sp, sd = pp.best, pd.best
        twist, swing = self._relative_twist(sp.R, sd.R)
        return JointEstimate(
            angle_deg=math.degrees(twist),
            status=STATUS_OK,
            reproj_px=math.sqrt((sp.reproj_px**2 + sd.reproj_px**2) / 2),
            swing_deg=math.degrees(swing),
            ambiguity=max(pp.error_ratio, pd.error_ratio),
            cam_T_prox=make_transform(sp.R, sp.tvec),
            cam_T_dist=make_transform(sd.R, sd.tvec),
        )

    def _estimate_held(
        self, poses: dict[int, MarkerPose], dets: dict[int, MarkerDetection], t_s: float | None, has_p: bool
    ) -> JointEstimate:
        """One marker visible. A hidden proximal marker is replaced by its last pose for ``hold_s`` (the
        proximal link is the one that stays put); a hidden distal marker leaves the angle unknown."""
        m, s = self.model, self.settings
        if has_p:
            return JointEstimate(float("nan"), STATUS_MISSING_DISTAL)
        held = self._last.get("prox")
        if held is None or t_s is None or s.hold_s <= 0 or t_s - held[1] > s.hold_s or not s.constrained:
            return JointEstimate(float("nan"), STATUS_MISSING_PROXIMAL)
        ideal = dets[m.distal_id].corners_ideal_px
        cands = self._fit([(held[0], sol) for sol in poses[m.distal_id].solutions], None, ideal)
        best, p_alt, alt_deg = self._decide(cands, self._dof_held, t_s)
        Rp, tp, td = best.x
        Rd = self._fitter.rotations(Rp, best.theta)
        ambiguous = p_alt > s.ambiguity_threshold
        sigma2 = max(best.cost / self._dof_held, s.corner_sigma_floor_px**2)
        return JointEstimate(
            angle_deg=float("nan") if ambiguous else math.degrees(best.theta),
            status=STATUS_AMBIGUOUS if ambiguous else STATUS_HELD_PROXIMAL,
            sigma_deg=math.degrees(best.sigma_theta * math.sqrt(sigma2)),
            reproj_px=math.sqrt(best.cost / 4),
            ambiguity=p_alt,
            alt_angle_deg=alt_deg,
            cam_T_prox=make_transform(Rp, tp),
            cam_T_dist=make_transform(Rd, td),
        )


def _solution_from_T(T: np.ndarray) -> PoseSolution:
    return PoseSolution(matrix_to_rotvec(T[:3, :3]), T[:3, 3].copy(), float("nan"))


@dataclass
class ZeroResult:
    """Result of measuring the zero offset over many frames."""

    prox_R_dist: np.ndarray
    spread_deg: float
    frames_used: int
    frames_total: int
    residual_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rest_offset_mm: np.ndarray | None = None  # distal marker origin in the proximal frame at 0 deg


#: largest RMS misfit (mm) of the pin-joint model for the hinge to be used: above it the distal positions are
#: too noisy (small markers) or the joint is no pin, and the rotation-only model is the better one
PIN_MAX_RMS_MM = 0.1


@dataclass(frozen=True)
class HingeResult:
    """A point of the hinge axis and the distal marker origin at 0 deg, both in the proximal frame (mm)."""

    hinge_point_mm: np.ndarray
    rest_offset_mm: np.ndarray
    rms_mm: float
    frames_used: int
    angle_span_deg: float


def fit_hinge(
    angles_deg: np.ndarray, prox_t_dist_mm: np.ndarray, axis: np.ndarray, min_span_deg: float = 15.0
) -> HingeResult:
    """Least-squares pin-joint geometry from distal positions seen at several angles.

    Model: prox_t_dist(theta) = p + Rot(axis, theta) (rest - p), linear in (rest, p). The component of p
    along the axis is not observable; p is returned in the plane through ``rest`` perpendicular to the axis.
    """
    a = check_axis(axis)
    th = np.radians(np.asarray(angles_deg, dtype=float))
    t = np.asarray(prox_t_dist_mm, dtype=float).reshape(-1, 3)
    if th.size < 3:
        raise ConfigError(f"the hinge needs frames at several angles; only {th.size} usable frames")
    span = float(np.degrees(th.max() - th.min()))
    if span < min_span_deg:
        raise ConfigError(
            f"the joint moved over only {span:.1f} deg; move it over at least {min_span_deg:.0f} deg to "
            "locate the hinge"
        )
    M = np.array([np.hstack([A, np.eye(3) - A]) for A in (axis_angle_matrix(a, float(x)) for x in th)])
    keep = np.ones(th.size, bool)
    for _ in range(2):  # least squares, then again without the frames far off the first fit
        x, *_ = np.linalg.lstsq(M[keep].reshape(-1, 6), t[keep].reshape(-1), rcond=1e-10)
        dist = np.linalg.norm(np.einsum("nij,j->ni", M, x) - t, axis=1)
        keep = dist <= max(3.0 * float(np.median(dist)), 1e-6)
    rest, p = x[:3], x[3:]
    p = p - (p @ a - rest @ a) * a
    rms = float(np.sqrt(np.mean(dist[keep] ** 2)))
    return HingeResult(p, rest, rms, int(keep.sum()), span)


def measure_zero(relative_rotations: list[np.ndarray], frames_total: int) -> ZeroResult:
    """Robust average of prox_R_dist over the frames with the joint locked at 0 deg."""
    from .geometry import average_rotations

    if not relative_rotations:
        raise ConfigError("no frame showed both markers: cannot measure the zero offset")
    R, resid = average_rotations(relative_rotations)
    spread = float(np.sqrt(np.mean(resid**2)))
    return ZeroResult(R, spread, len(relative_rotations), frames_total, resid)
