"""The hinge-constrained fit of both marker poses to their refined corners.

    cam_R_dist = cam_R_prox @ Rot(axis, theta) @ zero_R

(10 parameters: proximal rotation and translation, theta, distal translation; 7 when the hinge point is
known and the distal position follows from theta) fitted to the 16 corner coordinates by a batched
Levenberg-Marquardt, from several starting points at once. With several markers on a link, the link's pose
is fitted to the corners of all of them (their points given in the link's frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import axis_angle_matrix, axis_rotations, rotvecs_to_matrices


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
        # distal corners before Rot(axis, theta): zero_R obj (+ rest - p when the hinge geometry is known)
        self._q = self.obj @ self.zero_R.T
        if self.pinned:
            self._q = self._q + (np.asarray(self.rest) - np.asarray(self.hinge_point))
        self._a_x_q = np.cross(self.axis, self._q)  # d(Rot(a, theta) q)/d theta, before rotation

    def _distal_points(self, obj_d: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(q, axis x q) of the distal link's points (the single marker's unless given)."""
        if obj_d is None:
            return self._q, self._a_x_q
        q = np.asarray(obj_d, dtype=np.float64) @ self.zero_R.T
        if self.pinned:
            q = q + (np.asarray(self.rest) - np.asarray(self.hinge_point))
        return q, np.cross(self.axis, q)
    def _axis_rotations(self, theta: np.ndarray) -> np.ndarray:
        """Rot(axis, theta) for a batch of angles (B,) -> (B, 3, 3)."""
        return axis_rotations(self.axis, theta)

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
        free_prox = mp is not None
        ncols, th = self._columns(free_prox)
        B = theta.shape[0]
        P = self.obj if obj_p is None else obj_p
        q, a_x_q = self._distal_points(obj_d)
        npr = 2 * len(P) if free_prox else 0
        nres = npr + 2 * len(q)
        r = np.empty((B, nres))
        J = np.zeros((B, nres, ncols))
        row = 0
        if free_prox:
            V = np.einsum("ij,bkj->bik", P, Rp)  # Rp obj, (B, N, 3)
            uv, D = _project_jac(V + tp[:, None, :], self.K)
            Jb = J[:, 0:npr].reshape(B, len(P), 2, ncols)
            Jb[..., 0:3] = _cross_jac(D, V)
            Jb[..., 3:6] = D
            r[:, 0:npr] = (uv - mp).reshape(B, npr)
            row = npr
        RA = Rp @ self._axis_rotations(theta)
        V = np.einsum("ij,bkj->bik", q, RA)  # (B, N, 3)
        if self.pinned:
            hp = np.einsum("j,bkj->bk", np.asarray(self.hinge_point), Rp)
            V = V + hp[:, None, :]
            origin = tp
        else:
            origin = td
        uv, D = _project_jac(V + origin[:, None, :], self.K)
        Jb = J[:, row:].reshape(B, len(q), 2, ncols)
        if free_prox:
            Jb[..., 0:3] = _cross_jac(D, V)
            if self.pinned:
                Jb[..., 3:6] = D
        dX = np.einsum("ij,bkj->bik", a_x_q, RA)
        Jb[..., th] = np.einsum("bnij,bnj->bni", D, dX)
        if not self.pinned:
            Jb[..., th + 1:th + 4] = D
        r[:, row:] = (uv - md).reshape(B, 2 * len(q))
        return r, J

    def fit(
        self, Rp: np.ndarray, tp: np.ndarray, theta: np.ndarray, td: np.ndarray, mp: np.ndarray | None,
        md: np.ndarray, iters: int = 20, drop_floor: float = 0.05**2, obj_p: np.ndarray | None = None,
        obj_d: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Fit every start of the batch (Rp (B, 3, 3), tp (B, 3), theta (B,), td (B, 3)) to the corners ``mp``
        (None: the proximal pose held) and ``md`` ((N, 2) ideal image, px; the points of ``obj_p``, ``obj_d``).

        Returns (Rp, tp, theta, td, cost (B,), var_theta_unit (B,)); var_theta_unit is (J^T J)^-1 at theta.
        ``drop_floor``: squared corner noise (px^2) below which cost differences are not worth pursuing."""
        free_prox = mp is not None
        n, th_col = self._columns(free_prox)
        state = [Rp.copy(), tp.copy(), theta.astype(float).copy(), td.copy()]
        r, J = self.residuals(*state, mp, md, obj_p, obj_d)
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
                active &= cost <= 25.0 * (cost.min() + max(16, r.shape[1]) * drop_floor)
            if not active.any():
                break
            dx[~active] = 0.0
            new = self._step(state, dx, free_prox)
            rn, Jn = self.residuals(*new, mp, md, obj_p, obj_d)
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
            Rp = rotvecs_to_matrices(dx[:, 0:3]) @ Rp
            tp = tp + dx[:, 3:6]
            i = 6
        theta = theta + dx[:, i]
        if not self.pinned:
            td = td + dx[:, i + 1:i + 4]
        return [Rp, tp, theta, td]
