"""The hinge-constrained fit of both marker poses to their refined corners.

    cam_R_dist = cam_R_prox @ Rot(axis, theta) @ zero_R

(10 parameters: proximal rotation and translation, theta, distal translation; 7 when the hinge point is
known and the distal position follows from theta) fitted to the 16 corner coordinates by a batched
Levenberg-Marquardt, from several starting points at once. With several markers on a link, the link's pose
is fitted to the corners of all of them (their points given in the link's frame). The residuals, their
Jacobian and the iterations run in compiled loops (numba): a frame's fit takes about 0.1 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
from numba import njit

from ..geometry import axis_angle_matrix
from ..markers.pose import compile_kernels as compile_pose_kernels


@njit(cache=True, error_model="numpy")
def _mul3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The product of two 3x3 matrices."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
    return out


@njit(cache=True, error_model="numpy")
def _rotation(k: np.ndarray, theta: float) -> np.ndarray:
    """Rotation by ``theta`` about the unit axis ``k``: cos I + sin [k]x + (1 - cos) k k^T."""
    c, s = math.cos(theta), math.sin(theta)
    v = 1.0 - c
    x, y, z = k[0], k[1], k[2]
    return np.array([[c + v * x * x, v * x * y - s * z, v * x * z + s * y],
                     [v * y * x + s * z, c + v * y * y, v * y * z - s * x],
                     [v * z * x - s * y, v * z * y + s * x, c + v * z * z]])


@njit(cache=True, error_model="numpy")
def _residuals_one(Rp: np.ndarray, tp: np.ndarray, theta: float, td: np.ndarray, P: np.ndarray, q: np.ndarray,
                   a_x_q: np.ndarray, axis: np.ndarray, hinge: np.ndarray, pinned: bool, free_prox: bool,
                   K: np.ndarray, mp: np.ndarray, md: np.ndarray, w: np.ndarray, r: np.ndarray, J: np.ndarray
                   ) -> None:
    """One start's weighted residuals ``r`` (m,) and Jacobian ``J`` (m, n), written in place (see
    ``HingeFit.residuals``)."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    RA = _mul3(Rp, _rotation(axis, theta))
    n_p = P.shape[0] if free_prox else 0
    th = 6 if free_prox else 0
    J[:] = 0.0
    V = np.empty(3)
    for i in range(n_p + q.shape[0]):
        if i < n_p:
            for a in range(3):
                V[a] = Rp[a, 0] * P[i, 0] + Rp[a, 1] * P[i, 1] + Rp[a, 2] * P[i, 2]
            o = tp
            mx, my = mp[i, 0], mp[i, 1]
        else:
            k = i - n_p
            for a in range(3):
                V[a] = RA[a, 0] * q[k, 0] + RA[a, 1] * q[k, 1] + RA[a, 2] * q[k, 2]
                if pinned:
                    V[a] += Rp[a, 0] * hinge[0] + Rp[a, 1] * hinge[1] + Rp[a, 2] * hinge[2]
            o = tp if pinned else td
            mx, my = md[k, 0], md[k, 1]
        X0, X1, X2 = V[0] + o[0], V[1] + o[1], V[2] + o[2]
        iz = 1.0 / X2
        x, y = X0 * iz, X1 * iz
        wx, wy = w[2 * i], w[2 * i + 1]
        r[2 * i] = (fx * x + cx - mx) * wx
        r[2 * i + 1] = (fy * y + cy - my) * wy
        # d uv / d X: rows (f / z) e_row + dz e_z
        D = np.array([[fx * iz, 0.0, -fx * x * iz], [0.0, fy * iz, -fy * y * iz]])
        for row in range(2):
            wr = wx if row == 0 else wy
            jr = J[2 * i + row]
            if free_prox:  # a left rotation increment delta of the points V: (d uv / d X) @ -[V]x
                jr[0] = (D[row, 2] * V[1] - D[row, 1] * V[2]) * wr
                jr[1] = (D[row, 0] * V[2] - D[row, 2] * V[0]) * wr
                jr[2] = (D[row, 1] * V[0] - D[row, 0] * V[1]) * wr
                if pinned or i < n_p:
                    for a in range(3):
                        jr[3 + a] = D[row, a] * wr
            if i >= n_p:
                k = i - n_p
                g = 0.0
                for a in range(3):  # d (RA q) / d theta = RA (axis x q)
                    g += D[row, a] * (RA[a, 0] * a_x_q[k, 0] + RA[a, 1] * a_x_q[k, 1] + RA[a, 2] * a_x_q[k, 2])
                jr[th] = g * wr
                if not pinned:
                    for a in range(3):
                        jr[th + 1 + a] = D[row, a] * wr


@njit(cache=True, error_model="numpy")
def _residuals(Rp: np.ndarray, tp: np.ndarray, theta: np.ndarray, td: np.ndarray, P: np.ndarray, q: np.ndarray,
               a_x_q: np.ndarray, axis: np.ndarray, hinge: np.ndarray, pinned: bool, free_prox: bool, K: np.ndarray,
               mp: np.ndarray, md: np.ndarray, w: np.ndarray, ncols: int) -> tuple[np.ndarray, np.ndarray]:
    """Weighted residuals (B, m) and Jacobians (B, m, n) of a batch of starts."""
    B = theta.shape[0]
    m = 2 * ((P.shape[0] if free_prox else 0) + q.shape[0])
    r = np.empty((B, m))
    J = np.empty((B, m, ncols))
    for b in range(B):
        _residuals_one(Rp[b], tp[b], theta[b], td[b], P, q, a_x_q, axis, hinge, pinned, free_prox, K, mp, md, w,
                       r[b], J[b])
    return r, J


@njit(cache=True, error_model="numpy")
def _solve(A: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, bool]:
    """x with A x = g by Gaussian elimination with partial pivoting; False when A is singular."""
    n = g.shape[0]
    M = A.copy()
    x = g.copy()
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(M[i, k]) > abs(M[p, k]):
                p = i
        if M[p, k] == 0.0:
            return x, False
        if p != k:
            for j in range(n):
                M[k, j], M[p, j] = M[p, j], M[k, j]
            x[k], x[p] = x[p], x[k]
        for i in range(k + 1, n):
            f = M[i, k] / M[k, k]
            for j in range(k, n):
                M[i, j] -= f * M[k, j]
            x[i] -= f * x[k]
    for k in range(n - 1, -1, -1):
        v = x[k]
        for j in range(k + 1, n):
            v -= M[k, j] * x[j]
        x[k] = v / M[k, k]
    return x, True


@njit(cache=True, error_model="numpy")
def _fit_batch(Rp: np.ndarray, tp: np.ndarray, theta: np.ndarray, td: np.ndarray, P: np.ndarray, q: np.ndarray,
               a_x_q: np.ndarray, axis: np.ndarray, hinge: np.ndarray, pinned: bool, free_prox: bool, K: np.ndarray,
               mp: np.ndarray, md: np.ndarray, w: np.ndarray, iters: int, drop_floor: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The batched Levenberg-Marquardt of ``HingeFit.fit`` (the starts in place) -> (cost, var_theta_unit)."""
    th = 6 if free_prox else 0
    n = th + 1 + (0 if pinned else 3)
    B = theta.shape[0]
    m = 2 * ((P.shape[0] if free_prox else 0) + q.shape[0])
    r, J = _residuals(Rp, tp, theta, td, P, q, a_x_q, axis, hinge, pinned, free_prox, K, mp, md, w, n)
    cost = np.empty(B)
    for b in range(B):
        cost[b] = np.dot(r[b], r[b])
    lam = np.full(B, 1e-6)
    active = np.ones(B, np.bool_)
    rn = np.empty(m)
    Jn = np.empty((m, n))
    A = np.empty((n, n))
    g = np.empty(n)
    dx = np.zeros((B, n))
    for it in range(iters):
        for b in range(B):
            dx[b] = 0.0
            if not active[b]:
                continue
            _normal_equations(J[b], r[b], A, g)
            for i in range(n):
                A[i, i] += lam[b] * (A[i, i] + 1e-12)
            x, ok = _solve(A, g)  # (never singular in exact arithmetic: no step, and the start stops, if it is)
            if ok:
                dx[b] = -x
            # stop where the linear model promises no worthwhile decrease
            if -np.dot(g, dx[b]) <= 1e-8 * cost[b] + 1e-12:
                active[b] = False
        if it >= 3:  # after a few iterations, also stop starts whose cost is far above the best one
            limit = 25.0 * (cost.min() + max(16, m) * drop_floor)
            for b in range(B):
                if cost[b] > limit:
                    active[b] = False
        if not active.any():
            break
        for b in range(B):
            if not active[b]:
                continue
            R_new = Rp[b]
            t_new = tp[b]
            i = 0
            if free_prox:
                R_new = _mul3(_rotation_vector(dx[b, 0:3]), Rp[b])
                t_new = tp[b] + dx[b, 3:6]
                i = 6
            th_new = theta[b] + dx[b, i]
            d_new = td[b] if pinned else td[b] + dx[b, i + 1:i + 4]
            _residuals_one(R_new, t_new, th_new, d_new, P, q, a_x_q, axis, hinge, pinned, free_prox, K, mp, md,
                           w, rn, Jn)
            cn = np.dot(rn, rn)
            if cn <= cost[b]:
                # converged: the cost no longer falls, or the step no longer moves theta (1e-6 deg)
                done = (cost[b] - cn <= 1e-7 * cost[b] + 1e-12) or abs(dx[b, th]) < 2e-8
                Rp[b] = R_new
                tp[b] = t_new
                theta[b] = th_new
                td[b] = d_new
                r[b] = rn
                J[b] = Jn
                cost[b] = cn
                lam[b] = max(lam[b] * 0.1, 1e-10)
                if done:
                    active[b] = False
            else:
                lam[b] *= 10.0
    var = np.empty(B)
    e = np.zeros(n)
    e[th] = 1.0
    for b in range(B):
        _normal_equations(J[b], r[b], A, g)
        x, ok = _solve(A, e)
        var[b] = x[th] if ok else np.inf
    return cost, var


@njit(cache=True, error_model="numpy")
def _rotation_vector(r: np.ndarray) -> np.ndarray:
    """The rotation matrix of the rotation vector ``r`` (rad)."""
    t = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    return _rotation(r / (t if t >= 1e-12 else 1.0), t)


@njit(cache=True, error_model="numpy")
def _normal_equations(J: np.ndarray, r: np.ndarray, A: np.ndarray, g: np.ndarray) -> None:
    """J^T J into ``A`` and J^T r into ``g``."""
    m, n = J.shape
    for i in range(n):
        v = 0.0
        for k in range(m):
            v += J[k, i] * r[k]
        g[i] = v
        for j in range(i, n):
            v = 0.0
            for k in range(m):
                v += J[k, i] * J[k, j]
            A[i, j] = v
            A[j, i] = v


@cache
def compile_kernels() -> None:
    """Compile the fit's kernels, or load them from numba's cache, once per process: called where a fit is set
    up, so that its first frame is not the slow one (the markers' pose kernel with them)."""
    compile_pose_kernels()
    pts, img = np.zeros((1, 3)), np.zeros((1, 2))
    _fit_batch(np.eye(3)[None], np.zeros((1, 3)), np.zeros(1), np.zeros((1, 3)), pts, pts, pts, np.ones(3), np.zeros(3),
               False, True, np.eye(3), img, img, np.ones(4), 0, 0.0)
    _residuals(np.eye(3)[None], np.zeros((1, 3)), np.zeros(1), np.zeros((1, 3)), pts, pts, pts, np.ones(3), np.zeros(3),
               False, True, np.eye(3), img, img, np.ones(4), 10)


@dataclass
class HingeFit:
    """Levenberg-Marquardt fit of both marker poses under the hinge model, for a batch of starting points.

    State per start: cam_R_prox (updated on the left by exp(delta)), cam_t_prox, theta, cam_t_dist. The distal
    rotation is cam_R_prox Rot(axis, theta) zero_R. When the hinge geometry is known (``hinge_point`` on the
    axis and ``rest``, the distal marker origin at 0 deg, both in the proximal frame), the distal position
    follows from theta too: p + Rot(axis, theta) (rest - p). Without proximal corners the proximal pose is
    held fixed and only theta (and the distal translation, if free) is fitted.

    ``obj`` (4, 3) is a single marker's corners; a fit can be given other points instead (``obj_p``, ``obj_d``:
    (N, 3) in the proximal and distal link frames, the corners of every visible marker of the link).
    """

    K: np.ndarray
    obj: np.ndarray
    axis: np.ndarray
    zero_R: np.ndarray
    hinge_point: np.ndarray | None = None
    rest: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.pinned = self.hinge_point is not None and self.rest is not None
        self._axis = np.asarray(self.axis, dtype=np.float64)
        self._hinge = np.zeros(3) if self.hinge_point is None else np.asarray(self.hinge_point, dtype=np.float64)
        self._K = np.ascontiguousarray(self.K, dtype=np.float64)
        self._obj = np.ascontiguousarray(self.obj, dtype=np.float64)
        self._q, self._a_x_q = self._link_points(self.obj)
        compile_kernels()

    def _link_points(self, obj_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q, axis x q) of distal link points: the points before Rot(axis, theta), zero_R obj (+ rest - p when
        the hinge geometry is known), and d(Rot q)/d theta there."""
        q = np.asarray(obj_d, dtype=np.float64) @ np.asarray(self.zero_R).T
        if self.pinned:
            q = q + (np.asarray(self.rest) - self._hinge)
        return np.ascontiguousarray(q), np.ascontiguousarray(np.cross(self._axis, q))

    def _distal_points(self, obj_d: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(q, axis x q) of the distal link's points (the single marker's unless given)."""
        return (self._q, self._a_x_q) if obj_d is None else self._link_points(obj_d)

    def _problem(self, mp: np.ndarray | None, md: np.ndarray, obj_p: np.ndarray | None, obj_d: np.ndarray | None,
                 weights: np.ndarray | None = None) -> tuple:
        """The kernels' arguments after the starts: (points, q, axis x q, axis, hinge point, pinned, free_prox,
        K, proximal and distal image points, the residuals' weights)."""
        free_prox = mp is not None
        P = self._obj if obj_p is None else np.ascontiguousarray(obj_p, dtype=np.float64)
        q, a_x_q = self._distal_points(obj_d)
        m = (len(P) if free_prox else 0) + len(q)
        w = np.ones(2 * m) if weights is None else np.repeat(np.asarray(weights, dtype=np.float64), 2)
        img_p = np.zeros((0, 2)) if mp is None else np.ascontiguousarray(mp, dtype=np.float64).reshape(-1, 2)
        img_d = np.ascontiguousarray(md, dtype=np.float64).reshape(-1, 2)
        return P, q, a_x_q, self._axis, self._hinge, self.pinned, free_prox, self._K, img_p, img_d, w

    @staticmethod
    def _starts(Rp: np.ndarray, tp: np.ndarray, theta: np.ndarray, td: np.ndarray) -> tuple:
        """Contiguous float copies of a batch of starts (the kernels change them in place)."""
        return tuple(np.array(x, dtype=np.float64, order="C") for x in (Rp, tp, np.asarray(theta).reshape(-1), td))

    def rotations(self, Rp: np.ndarray, theta: float) -> np.ndarray:
        return Rp @ axis_angle_matrix(self.axis, theta) @ self.zero_R

    def _columns(self, free_prox: bool) -> tuple[int, int]:
        """(number of parameters, index of theta)."""
        th = 6 if free_prox else 0
        return th + 1 + (0 if self.pinned else 3), th

    def residuals(
        self, Rp: np.ndarray, tp: np.ndarray, theta: np.ndarray, td: np.ndarray, mp: np.ndarray | None,
        md: np.ndarray, obj_p: np.ndarray | None = None, obj_d: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (B, m) in px and Jacobians (B, m, n); columns [delta(3), tp(3) if mp][theta][td(3)]."""
        ncols, _ = self._columns(mp is not None)
        return _residuals(*self._starts(Rp, tp, theta, td), *self._problem(mp, md, obj_p, obj_d), ncols)

    def fit(
        self, Rp: np.ndarray, tp: np.ndarray, theta: np.ndarray, td: np.ndarray, mp: np.ndarray | None,
        md: np.ndarray, iters: int = 20, drop_floor: float = 0.05**2, obj_p: np.ndarray | None = None,
        obj_d: np.ndarray | None = None, weights: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Fit every start of the batch (Rp (B, 3, 3), tp (B, 3), theta (B,), td (B, 3)) to the corners ``mp``
        (None: the proximal pose held) and ``md`` ((N, 2) ideal image, px; the points of ``obj_p``, ``obj_d``).

        Returns (Rp, tp, theta, td, cost (B,), var_theta_unit (B,)); var_theta_unit is (J^T J)^-1 at theta.
        ``drop_floor``: squared corner noise (px^2) below which cost differences are not worth pursuing.
        ``weights``: one per point (proximal points first, as the residuals), each point's residual multiplied
        by it (the cost and var_theta_unit are then in the units of a point of weight 1)."""
        Rp, tp, theta, td = self._starts(Rp, tp, theta, td)
        cost, var = _fit_batch(Rp, tp, theta, td, *self._problem(mp, md, obj_p, obj_d, weights), iters, drop_floor)
        if self.pinned:
            p = self._hinge
            for b in range(len(theta)):
                td[b] = Rp[b] @ (p + _rotation(self._axis, theta[b]) @ (np.asarray(self.rest) - p)) + tp[b]
        return Rp, tp, (theta + np.pi) % (2 * np.pi) - np.pi, td, cost, var
