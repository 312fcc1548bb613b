"""The hinge axis's direction from the relative rotations of a sweep, and a monitor that notices a wrong axis.

With the zero offset removed every relative rotation of a pin joint is a rotation about the same axis:
``prox_R_dist_i zero_R^T = Rot(a, theta_i)``. Each frame's per-marker poses give a measured relative rotation
with a covariance (from the projection Jacobians of both markers' corners), and the axis is the weighted
least-squares solution of

    min over a, theta_1..n   sum_i rho(d_i^T Sigma_i^-1 d_i),    d_i = log(Q_i Rot(a, theta_i)^T)

(the swing of every frame about ``a``, measured in its own uncertainty; rho: Huber, gross outliers dropped).
The per-frame angles are eliminated by a Schur complement, so the cost is linear in the number of frames.
The corner noise scale is estimated from the residuals, which makes the axis's covariance self-calibrated.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np
from numba import njit

from ..errors import MeasurementError
from ..geometry import (
    angle_between_deg,
    axis_to_text,
    check_axis,
    matrices_to_rotvecs,
    rotvecs_to_matrices,
    swing_twists,
    tangent_basis,
)
from ..markers.pose import estimate_marker_pose, marker_object_points
from .estimator import JointEstimate
from .status import Status

#: median of the chi-square distribution with 2 degrees of freedom (a frame's swing residual has two)
_CHI2_2_MEDIAN = 2.0 * math.log(2.0)
#: the smallest residual scale taken from the data (whitened for 1 px corner noise: 1e-9 px): exact rotations
#: leave only rounding, which must not weigh frames or leave them out
_SCALE2_FLOOR = 1e-18


@dataclass(frozen=True)
class RelativeRotation:
    """One frame's measured prox_R_dist (from the two markers' own poses) and its uncertainty.

    cov : covariance (3, 3) of a left perturbation of ``prox_R_dist`` in the proximal marker frame, rad^2,
        for a corner noise of 1 px (scale it by the corner variance)
    """

    prox_R_dist: np.ndarray
    cov: np.ndarray


def rotation_covariance(R: np.ndarray, t: np.ndarray, marker_mm: float, K: np.ndarray) -> np.ndarray:
    """Covariance (3, 3) of a marker's orientation (left perturbation, camera frame, rad^2) estimated from
    its four corners with 1 px independent noise: the rotation block of (J^T J)^-1 of the 6-dof pose."""
    return np.linalg.pinv(_pose_information(R, t, marker_mm, K))[:3, :3]


def _pose_information(R: np.ndarray, t: np.ndarray, marker_mm: float, K: np.ndarray) -> np.ndarray:
    """J^T J (6, 6) of a marker's 6-dof pose (left rotation increment, translation) from its four corners."""
    return _information(np.ascontiguousarray(R, dtype=np.float64),
                        np.ascontiguousarray(t, dtype=np.float64).reshape(3),
                        marker_object_points(marker_mm), float(K[0, 0]), float(K[1, 1]))


@njit(cache=True, error_model="numpy")
def _information(R: np.ndarray, t: np.ndarray, obj: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """``_pose_information`` in a compiled loop: per corner (rows 2k, 2k + 1) D = d uv / d P and D -[X_k]x."""
    J = np.zeros((8, 6))
    for k in range(4):
        X = np.empty(3)
        for r in range(3):
            X[r] = obj[k, 0] * R[r, 0] + obj[k, 1] * R[r, 1] + obj[k, 2] * R[r, 2]
        x, y, z = X[0] + t[0], X[1] + t[1], X[2] + t[2]
        D = ((fx / z, 0.0, -fx * x / z**2), (0.0, fy / z, -fy * y / z**2))
        minus_skew = ((0.0, X[2], -X[1]), (-X[2], 0.0, X[0]), (X[1], -X[0], 0.0))
        for r in range(2):
            for c in range(3):
                J[2 * k + r, 3 + c] = D[r][c]
                J[2 * k + r, c] = D[r][0] * minus_skew[0][c] + D[r][1] * minus_skew[1][c] + D[r][2] * minus_skew[2][c]
    return J.T @ J


def observe(est: JointEstimate, marker_mm: float, K: np.ndarray, proximal_id: int,
            distal_id: int) -> RelativeRotation | None:
    """The relative rotation of the two markers' own poses in a frame the estimator fitted (status ``ok``):
    of each marker's two planar solutions the one closest to the fitted pose, with its covariance."""
    if est.status != Status.OK or est.cam_T_prox is None or est.cam_T_dist is None:
        return None
    dets = {d.marker_id: d for d in est.detections}
    if proximal_id not in dets or distal_id not in dets:
        return None
    known = {p.marker_id: p for p in est.poses}
    chosen = []
    for mid, T in ((proximal_id, est.cam_T_prox), (distal_id, est.cam_T_dist)):
        pose = known.get(mid) or estimate_marker_pose(mid, dets[mid].corners_ideal_px, marker_mm, K)
        if not pose.solutions:
            return None
        sol = min(pose.solutions, key=lambda s: float(np.square(s.R - T[:3, :3]).sum()))
        chosen.append((sol.R, sol.tvec))
    (Rp, tp), (Rd, td) = chosen
    # both markers' rotation_covariance in one call (four corners fix a pose: the inverse exists, and costs a
    # sixth of the pseudo-inverse)
    info = np.stack([_pose_information(Rp, tp, marker_mm, K), _pose_information(Rd, td, marker_mm, K)])
    try:
        cov_p, cov_d = np.linalg.inv(info)[:, :3, :3]
    except np.linalg.LinAlgError:
        cov_p, cov_d = np.linalg.pinv(info)[:, :3, :3]
    cov = Rp.T @ (cov_p + cov_d) @ Rp
    return RelativeRotation(Rp.T @ Rd, cov)


@dataclass(frozen=True)
class AxisFit:
    """The hinge axis's direction estimated from relative rotations (proximal marker frame).

    sigma_deg : 1-sigma uncertainty of the direction in its least certain direction, deg
    cov_rad2 : covariance (2, 2) of the direction in the tangent ``basis`` (3, 2), rad^2
    angles_deg : each rotation's angle about the axis (NaN for the outliers left out)
    residual_deg : each rotation's misfit d_i (rotation vector, proximal frame, deg; (n, 3)), its swing about
        the axis
    corner_sigma_px : the corner noise the residuals imply (the scale of the rotations' covariances)
    swing_deg : median swing about the estimated axis (what noise alone leaves)
    start_swing_deg : median swing about the starting axis
    tilt_deg : angle between the estimate and the starting axis
    """

    axis: np.ndarray
    sigma_deg: float
    cov_rad2: np.ndarray
    basis: np.ndarray
    angles_deg: np.ndarray
    residual_deg: np.ndarray
    frames_used: int
    corner_sigma_px: float
    swing_deg: float
    start_swing_deg: float
    tilt_deg: float
    span_deg: float

    def tilt_evidence(self, nominal: np.ndarray) -> float:
        """How clearly the frames show the tilt from ``nominal``: the swing the tilt explains at the median
        angle, over the noise (robust sigma) of the residual swings along the tilt's direction. Noise alone
        (a fixed view's systematic pose errors included) stays near 1-1.5."""
        d = self.axis - check_axis(nominal)
        n = float(np.linalg.norm(d))
        inl = np.isfinite(self.angles_deg)
        if n < 1e-12 or not inl.any():
            return 0.0
        explained = self.tilt_deg * math.radians(float(np.median(np.abs(self.angles_deg[inl]))))
        noise = 1.4826 * float(np.median(np.abs(self.residual_deg[inl] @ (d / n))))
        return explained / max(noise, 1e-9)

    def z_score(self, direction: np.ndarray) -> float:
        """How many sigmas (Mahalanobis) ``direction`` is from the estimate."""
        d = check_axis(direction)
        if d @ self.axis < 0:
            d = -d
        u = self.basis.T @ (d - self.axis)
        try:
            return float(math.sqrt(max(u @ np.linalg.solve(self.cov_rad2, u), 0.0)))
        except np.linalg.LinAlgError:
            return 0.0


# ---- the swing least squares' residuals and normal equations, frame by frame in compiled loops (without the
# interpreter lock: the monitor's fits run beside tracking), on scalars and work arrays made once
@njit(cache=True, nogil=True, error_model="numpy")
def _swing(Qi: np.ndarray, a: np.ndarray, theta: float, M: np.ndarray, d: np.ndarray) -> None:
    """d = log(Q_i Rot(a, theta)^T) as a rotation vector (``geometry.matrices_to_rotvecs``); M: work (3, 3)."""
    c, s = math.cos(theta), math.sin(theta)
    v = 1.0 - c
    x, y, z = a[0], a[1], a[2]
    R = ((c + v * x * x, v * x * y - s * z, v * x * z + s * y),
         (v * y * x + s * z, c + v * y * y, v * y * z - s * x),
         (v * z * x - s * y, v * z * y + s * x, c + v * z * z))
    for r in range(3):
        for k in range(3):
            M[r, k] = Qi[r, 0] * R[k][0] + Qi[r, 1] * R[k][1] + Qi[r, 2] * R[k][2]
    cth = min(max((M[0, 0] + M[1, 1] + M[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    th = math.acos(cth)
    sn = math.sin(th)
    f = 0.5 + th * th / 12.0 if th < 1e-6 else th / (2.0 * (sn if sn >= 1e-12 else 1.0))
    d[0], d[1], d[2] = (M[2, 1] - M[1, 2]) * f, (M[0, 2] - M[2, 0]) * f, (M[1, 0] - M[0, 1]) * f


@njit(cache=True, nogil=True, error_model="numpy")
def _times_skew_poly(A: np.ndarray, v: np.ndarray, p: float, q: float, out: np.ndarray) -> None:
    """out = A (I + p [v]x + q [v]x^2), with [v]x^2 = v v^T - |v|^2 I."""
    n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    S = ((0.0, -v[2], v[1]), (v[2], 0.0, -v[0]), (-v[1], v[0], 0.0))
    for r in range(3):
        for k in range(3):
            acc = 0.0
            for m in range(3):
                e = (1.0 - q * n2 if m == k else 0.0) + p * S[m][k] + q * v[m] * v[k]
                acc += A[r, m] * e
            out[r, k] = acc


@njit(cache=True, nogil=True, error_model="numpy")
def _misfits(Q: np.ndarray, Ct: np.ndarray, a: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The whitened swings z_i = C_i^T d_i (n, 3)."""
    z = np.empty((Q.shape[0], 3))
    M, d = np.empty((3, 3)), np.empty(3)
    for i in range(Q.shape[0]):
        _swing(Q[i], a, theta[i], M, d)
        for r in range(3):
            z[i, r] = Ct[i, r, 0] * d[0] + Ct[i, r, 1] * d[1] + Ct[i, r, 2] * d[2]
    return z


@njit(cache=True, nogil=True, error_model="numpy")
def _normal_terms(Q: np.ndarray, Ct: np.ndarray, a: np.ndarray, theta: np.ndarray, w: np.ndarray,
                  B: np.ndarray) -> tuple:
    """The Gauss-Newton terms at (a, theta) with weights w: per frame h_tt, h_tu (2,), g_t, and summed h_uu
    (2, 2), g_u (2,); theta's and the axis's tangent coordinates' (basis ``B``) derivatives of z through the
    inverse right Jacobian of the swing and the left Jacobian of theta a."""
    n = Q.shape[0]
    htt, htu, gt = np.empty(n), np.empty((n, 2)), np.empty(n)
    huu, gu = np.zeros((2, 2)), np.zeros(2)
    M, d, phi, CJ, CJJ = np.empty((3, 3)), np.empty(3), np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    jt, ju, z = np.empty(3), np.empty((3, 2)), np.empty(3)
    for i in range(n):
        th = theta[i]
        _swing(Q[i], a, th, M, d)
        t = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        c = 1.0 / 12.0 if t < 1e-4 else 1.0 / t**2 - (1.0 + math.cos(t)) / (2.0 * t * math.sin(t))
        _times_skew_poly(Ct[i], d, 0.5, c, CJ)
        for r in range(3):
            phi[r] = a[r] * th
        t = abs(th)
        al = 0.5 if t < 1e-6 else (1.0 - math.cos(t)) / t**2
        bl = 1.0 / 6.0 if t < 1e-6 else (t - math.sin(t)) / t**3
        _times_skew_poly(CJ, phi, al, bl, CJJ)
        for r in range(3):
            z[r] = Ct[i, r, 0] * d[0] + Ct[i, r, 1] * d[1] + Ct[i, r, 2] * d[2]
            jt[r] = -(CJ[r, 0] * a[0] + CJ[r, 1] * a[1] + CJ[r, 2] * a[2])
            for k in range(2):
                ju[r, k] = -(CJJ[r, 0] * B[0, k] + CJJ[r, 1] * B[1, k] + CJJ[r, 2] * B[2, k]) * th
        wi = w[i]
        htt[i] = wi * (jt[0] * jt[0] + jt[1] * jt[1] + jt[2] * jt[2]) + 1e-18
        gt[i] = wi * (jt[0] * z[0] + jt[1] * z[1] + jt[2] * z[2])
        for k in range(2):
            htu[i, k] = wi * (jt[0] * ju[0, k] + jt[1] * ju[1, k] + jt[2] * ju[2, k])
            gu[k] += wi * (ju[0, k] * z[0] + ju[1, k] * z[1] + ju[2, k] * z[2])
            for m in range(2):
                huu[k, m] += wi * (ju[0, k] * ju[0, m] + ju[1, k] * ju[1, m] + ju[2, k] * ju[2, m])
    return htt, htu, huu, gt, gu


@cache
def compile_kernels() -> None:
    """Compile the swing fit's kernels, or load them from numba's cache, once per process: called where a
    monitor is made, so that no fit running beside tracking compiles them."""
    Q, Ct, a, th = np.eye(3)[None], np.eye(3)[None], np.array([0.0, 1.0, 0.0]), np.zeros(1)
    _misfits(Q, Ct, a, th)
    _normal_terms(Q, Ct, a, th, np.ones(1), np.eye(3)[:, :2].copy())
    _pose_information(np.eye(3), np.array([0.0, 0.0, 100.0]), 9.0, np.eye(3))


class _Problem:
    """The weighted swing least squares for fixed data: residuals, Jacobians, Gauss-Newton steps."""

    def __init__(self, Q: np.ndarray, cov: np.ndarray) -> None:
        self.Q = Q
        # whitening: C C^T = cov^-1, residual z = C^T d has unit covariance (for 1 px corner noise)
        floor = math.radians(1e-4) ** 2 * np.eye(3)
        self.Ct = np.ascontiguousarray(np.swapaxes(np.linalg.cholesky(np.linalg.inv(cov + floor)), -1, -2))

    def residuals(self, a: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return _misfits(self.Q, self.Ct, np.ascontiguousarray(a, dtype=np.float64), np.asarray(theta, np.float64))

    def solve(
        self, a: np.ndarray, theta: np.ndarray, w: np.ndarray, iterations: int = 30
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gauss-Newton with weights ``w`` per frame; returns (axis, angles, S) with S the Schur-complement
        information matrix of the axis's tangent coordinates. Frames of weight 0 still follow with their angle
        (a vanishing weight), so that a frame left out can be judged again at the new axis."""
        w = np.maximum(w, 1e-9)

        def cost(a_: np.ndarray, th_: np.ndarray) -> float:
            return float(np.sum(w * np.sum(self.residuals(a_, th_) ** 2, axis=1)))

        c0 = cost(a, theta)
        S = np.zeros((2, 2))
        for _ in range(iterations):
            B = tangent_basis(a)
            htt, htu, huu, gt, gu = _normal_terms(self.Q, self.Ct, np.ascontiguousarray(a, dtype=np.float64),
                                                  np.asarray(theta, np.float64), w, B)
            S = huu - np.einsum("nk,nl->kl", htu / htt[:, None], htu)
            b = gu - np.einsum("nk,n->k", htu, gt / htt)
            try:
                du = -np.linalg.solve(S + 1e-12 * np.eye(2), b)
            except np.linalg.LinAlgError:
                break
            dth = -(gt + htu @ du) / htt
            step = 1.0
            while step > 1e-3:
                a_new = check_axis(a + B @ (step * du))
                th_new = theta + step * dth
                c_new = cost(a_new, th_new)
                if c_new <= c0:
                    break
                step *= 0.5
            else:
                break
            converged = c0 - c_new <= 1e-12 * max(c0, 1e-30) or np.linalg.norm(step * du) < 1e-10
            a, theta, c0 = a_new, th_new, c_new
            if converged:
                break
        return a, theta, S


def fit_axis(
    rotations: Sequence[RelativeRotation], zero_R: np.ndarray, start_axis: np.ndarray,
    min_span_deg: float = 15.0, huber_k: float = 2.0, reject_k: float = 6.0,
) -> AxisFit:
    """The hinge axis (proximal marker frame) that best explains ``rotations`` after removing ``zero_R``.

    ``start_axis`` is the starting guess and fixes the sign of the axis. The fit starts from it and from the
    angle-weighted principal direction of the rotation vectors, and keeps the better solution; frames whose
    swing residual is over ``reject_k`` sigmas are left out, those over ``huber_k`` sigmas weighted down.
    """
    a0 = check_axis(start_axis)
    if len(rotations) < 3:
        raise MeasurementError(f"the hinge axis needs frames at several angles; only {len(rotations)} usable frames")
    zR = np.asarray(zero_R, dtype=float)
    Q = np.array([r.prox_R_dist for r in rotations]) @ zR.T
    cov = np.array([r.cov for r in rotations])
    prob = _Problem(Q, cov)
    rv = matrices_to_rotvecs(Q)

    def twists(a: np.ndarray) -> np.ndarray:
        return swing_twists(Q, a)[0]

    th0 = twists(a0)
    span = float(np.degrees(th0.max() - th0.min()))
    if span < min_span_deg:
        raise MeasurementError(
            f"the joint moved over only {span:.1f} deg; move it over at least {min_span_deg:.0f} deg to "
            "estimate the hinge axis"
        )
    # angle-weighted principal direction of the rotation vectors (each frame weighted by its precision)
    prec = 1.0 / np.maximum(np.trace(cov, axis1=1, axis2=2), 1e-18)
    _, vecs = np.linalg.eigh(np.einsum("n,ni,nj->ij", prec, rv, rv))
    a_pca = vecs[:, -1] if vecs[:, -1] @ a0 >= 0 else -vecs[:, -1]

    best = None
    for a_init in (a0, a_pca) if angle_between_deg(a0, a_pca) > 0.5 else (a0,):
        a, theta = a_init, twists(a_init)
        w = np.ones(len(Q))
        for _ in range(8):  # iteratively reweighted: scale from the residuals, Huber weights, outliers out
            a, theta, S = prob.solve(a, theta, w)
            m2 = np.sum(prob.residuals(a, theta) ** 2, axis=1)
            scale2 = max(float(np.median(m2[w > 0] if (w > 0).any() else m2)) / _CHI2_2_MEDIAN, _SCALE2_FLOOR)
            m = np.sqrt(m2 / scale2)
            w_new = np.where(m > reject_k, 0.0, np.minimum(1.0, huber_k / np.maximum(m, 1e-12)))
            if np.allclose(w_new, w, atol=1e-3):
                break
            w = w_new
        robust = float(np.sum(np.where(m > reject_k, reject_k**2, np.where(m <= huber_k, m**2,
                                                                              2 * huber_k * m - huber_k**2))))
        if best is None or robust < best[0]:
            best = (robust, a, theta, w, S, scale2, m2)
    _, a, theta, w, S, scale2, m2 = best
    inl = w > 0
    if inl.sum() < 3:
        raise MeasurementError("too few frames agree on a hinge axis: is this a pin joint?")
    # the weighted residual variance per degree of freedom (2 per frame, minus the axis's 2)
    dof = max(2 * int(inl.sum()) - 2, 1)
    s2 = float(np.sum(w * m2)) / dof
    try:
        cov_u = s2 * np.linalg.inv(S)
    except np.linalg.LinAlgError:
        cov_u = np.full((2, 2), np.inf)
    sigma = math.degrees(math.sqrt(max(float(np.linalg.eigvalsh(cov_u).max()), 0.0)))
    swing_fit = swing_twists(Q, a)[1]
    swing_start = swing_twists(Q, a0)[1]
    angles = np.where(inl, np.degrees(theta), np.nan)
    resid = np.degrees(matrices_to_rotvecs(Q @ np.swapaxes(rotvecs_to_matrices(theta[:, None] * a), -1, -2)))
    return AxisFit(
        axis=a, sigma_deg=sigma, cov_rad2=cov_u, basis=tangent_basis(a), angles_deg=angles, residual_deg=resid,
        frames_used=int(inl.sum()), corner_sigma_px=math.sqrt(s2), swing_deg=float(np.degrees(np.median(swing_fit))),
        start_swing_deg=float(np.degrees(np.median(swing_start))), tilt_deg=angle_between_deg(a, a0),
        span_deg=span,
    )


class AxisMonitor:
    """Watches a track with the nominal hinge axis for the signature of a wrong axis.

    Every ``every`` usable frames (later every quarter of the frames kept), once there are ``min_frames`` of
    which ``side_frames`` and a share ``side_share`` at ``side_deg`` or more on either side of 0 deg, the axis
    is estimated from the frames seen so far (the last ``max_frames``). ``update`` returns one warning (and
    only once) when the estimate is

    - at least ``warn_tilt_deg`` and ``swing_factor`` times the median swing about it (what noise leaves)
      from the nominal axis,
    - ``z_threshold`` sigmas away from it,
    - and explains at least ``evidence`` times the swing noise along its tilt (``AxisFit.tilt_evidence``).

    The joint must be seen on both sides of 0 deg: a fixed view's systematic pose errors grow with the angle
    much as a tilt's swing does, and on one side only nothing tells them from a tilt (on the simulator's 32 px
    markers they mimic up to 2.4 deg); seen on both sides they mimic up to about 1 deg, with little evidence.
    """

    def __init__(
        self, axis: np.ndarray, zero_R: np.ndarray, marker_mm: float, proximal_id: int, distal_id: int,
        min_frames: int = 40, every: int = 30, side_deg: float = 10.0, side_frames: int = 10, side_share: float = 0.25,
        warn_tilt_deg: float = 1.0, swing_factor: float = 2.5, z_threshold: float = 5.0, evidence: float = 3.0,
        max_frames: int = 600,
    ) -> None:
        self.axis = check_axis(axis)
        self.zero_R = np.asarray(zero_R, dtype=float)
        self.marker_mm, self.proximal_id, self.distal_id = marker_mm, proximal_id, distal_id
        self.min_frames, self.every, self.side_deg, self.side_frames = min_frames, every, side_deg, side_frames
        self.side_share = side_share
        self.warn_tilt_deg, self.swing_factor = warn_tilt_deg, swing_factor
        self.z_threshold, self.evidence = z_threshold, evidence
        self._obs: deque[RelativeRotation] = deque(maxlen=max_frames)
        self._reproj: deque[float] = deque(maxlen=max_frames)
        self._angles: deque[float] = deque(maxlen=max_frames)
        self._since = 0
        self.warned = False
        self.last_fit: AxisFit | None = None
        self._running: threading.Thread | None = None
        self._result: tuple[AxisFit, float] | None = None
        compile_kernels()

    def update(self, est: JointEstimate, K: np.ndarray) -> str | None:
        """Add one frame's estimate; returns the warning the first time the axis shows to be off.

        The fits run on a thread of their own (3-8 ms for 90-600 frames, mostly without the interpreter lock):
        a live track never waits for them; their verdict comes with a later frame."""
        if self.warned:
            return None
        message = self._verdict()
        if message is not None:
            return message
        obs = observe(est, self.marker_mm, K, self.proximal_id, self.distal_id)
        if obs is None:
            return None
        self._obs.append(obs)
        self._reproj.append(est.reproj_px)
        self._angles.append(est.angle_deg)
        self._since += 1
        # checks get rarer as the frames pile up (each fit costs time in proportion to their number)
        if self._running is not None or len(self._obs) < self.min_frames or self._since < max(
                self.every, len(self._obs) // 4):
            return None
        angles = np.array(self._angles)
        if min((angles <= -self.side_deg).sum(), (angles >= self.side_deg).sum()) < max(
                self.side_frames, self.side_share * angles.size):
            return None
        self._since = 0
        self._start(list(self._obs), float(np.median(self._reproj)))
        return None

    def finish(self) -> str | None:
        """Wait for a fit in progress and return its warning, if any (at the end of a recording)."""
        if self._running is not None:
            self._running.join()
        return None if self.warned else self._verdict()

    def _start(self, obs: list[RelativeRotation], reproj_px: float) -> None:
        def work() -> None:
            try:
                self._result = (fit_axis(obs, self.zero_R, self.axis, min_span_deg=2 * self.side_deg), reproj_px)
            except MeasurementError:
                self._result = None

        self._running = threading.Thread(target=work, name="jointvision-axis", daemon=True)
        self._running.start()

    def _verdict(self) -> str | None:
        if self._running is None or self._running.is_alive():
            return None
        self._running = None
        result, self._result = self._result, None
        if result is None:
            return None
        fit, reproj_px = result
        self.last_fit = fit
        if (fit.tilt_deg < max(self.warn_tilt_deg, self.swing_factor * fit.swing_deg)
                or fit.z_score(self.axis) < self.z_threshold or fit.tilt_evidence(self.axis) < self.evidence):
            return None
        self.warned = True
        return (
            f"the hinge axis looks tilted about {fit.tilt_deg:.1f} deg from {axis_to_text(self.axis)} in the "
            f"proximal marker frame (median swing {fit.start_swing_deg:.2f} deg where noise alone gives "
            f"{fit.swing_deg:.2f} deg, reprojection error {reproj_px:.3f} px, over "
            f"{fit.frames_used} frames): the angles are off by up to a few tenths of a degree per degree of tilt; "
            "run 'jointvision hinge' on a sweep of the joint to calibrate the axis"
        )
