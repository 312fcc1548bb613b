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

from ..geometry import axis_angle_matrix

# [k]x = k @ _CROSS (3, 9) reshaped to (3, 3): the cross-product matrix of k
_CROSS = np.array([[0, 0, 0, 0, 0, -1, 0, 1, 0], [0, 0, 1, 0, 0, 0, -1, 0, 0], [0, -1, 0, 1, 0, 0, 0, 0, 0]], float)


_EYE3 = np.eye(3)


def _rodrigues(k: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Rotations by ``theta`` (B,) about unit axes ``k`` ((B, 3), or (3,) shared) -> (B, 3, 3):
    cos I + sin [k]x + (1 - cos) k k^T."""
    c, s = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    cross = (k @ _CROSS).reshape(k.shape[:-1] + (3, 3))
    return c * _EYE3 + s * cross + (1.0 - c) * (k[..., :, None] * k[..., None, :])


def _rotvecs_to_matrices(r: np.ndarray) -> np.ndarray:
    """Rodrigues for a batch of rotation vectors (B, 3), rad -> (B, 3, 3)."""
    theta = np.sqrt((r * r).sum(1))
    return _rodrigues(r / np.where(theta < 1e-12, 1.0, theta)[:, None], theta)


def _project_jac(X: np.ndarray, K: np.ndarray, rot: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Pinhole projection of camera-frame points X (..., 3) -> (uv (..., 2), d uv / d X (..., 2, 3), and with
    ``rot`` (..., 3) d uv / d delta (..., 2, 3) of a left rotation increment delta of the points ``rot``:
    (d uv / d X) @ -[rot]x)."""
    f, c = K[[0, 1], [0, 1]], K[[0, 1], [2, 2]]
    iz = (1.0 / X[..., 2])[..., None]
    xy = X[..., :2] * iz
    uv = f * xy + c
    D = np.zeros(X.shape[:-1] + (2, 3))
    fiz = f * iz  # (..., 2): fx / z, fy / z
    D[..., 0, 0], D[..., 1, 1] = fiz[..., 0], fiz[..., 1]
    D[..., 2] = dz = -f * xy * iz
    if rot is None:
        return uv, D, None
    # row i of D is f_i / z e_i + dz_i e_z: its product with -[V]x = [[0, V2, -V1], [-V2, 0, V0], [V1, -V0, 0]]
    M = (rot @ _CROSS).reshape(rot.shape[:-1] + (3, 3))  # [V]x
    return uv, D, dz[..., None] * -M[..., 2:3, :] - fiz[..., None] * M[..., :2, :]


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
        self._axis = np.asarray(self.axis, dtype=np.float64)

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
        return _rodrigues(self._axis, theta)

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
        """Residuals (B, m) in px and Jacobians (B, m, n); columns [delta(3), tp(3) if mp][theta][td(3)].

        Both links' points are projected together (numpy's cost is mostly per call at these sizes)."""
        free_prox = mp is not None
        ncols, th = self._columns(free_prox)
        B = theta.shape[0]
        P = self.obj if obj_p is None else obj_p
        q, a_x_q = self._distal_points(obj_d)
        n_p = len(P) if free_prox else 0
        n_all = n_p + len(q)
        RA = Rp @ self._axis_rotations(theta)
        V = np.empty((B, n_all, 3))  # the points relative to their link's origin, camera axes
        origin = np.empty((B, n_all, 3))
        if free_prox:
            V[:, :n_p] = P @ Rp.transpose(0, 2, 1)  # Rp obj, (B, N, 3)
            origin[:, :n_p] = tp[:, None, :]
        RAt = RA.transpose(0, 2, 1)
        V[:, n_p:] = q @ RAt
        if self.pinned:
            V[:, n_p:] += (Rp @ np.asarray(self.hinge_point))[:, None, :]
            origin[:, n_p:] = tp[:, None, :]
        else:
            origin[:, n_p:] = td[:, None, :]
        uv, D, C = _project_jac(V + origin, self.K, V if free_prox else None)
        J = np.zeros((B, n_all, 2, ncols))
        if free_prox:
            J[..., 0:3] = C
            if self.pinned:
                J[..., 3:6] = D
            else:
                J[:, :n_p, :, 3:6] = D[:, :n_p]
        Dd = D[:, n_p:]
        J[:, n_p:, :, th] = (Dd @ (a_x_q @ RAt)[..., None])[..., 0]
        if not self.pinned:
            J[:, n_p:, :, th + 1:th + 4] = Dd
        r = np.empty((B, n_all, 2))
        if free_prox:
            r[:, :n_p] = uv[:, :n_p] - mp
        r[:, n_p:] = uv[:, n_p:] - md
        return r.reshape(B, 2 * n_all), J.reshape(B, 2 * n_all, ncols)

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
        free_prox = mp is not None
        n, th_col = self._columns(free_prox)
        state = [Rp.copy(), tp.copy(), theta.astype(float).copy(), td.copy()]
        w = None if weights is None else np.repeat(np.asarray(weights, dtype=np.float64), 2)

        def residuals(*x):
            r, J = self.residuals(*x, mp, md, obj_p, obj_d)
            return (r, J) if w is None else (r * w, J * w[:, None])

        r, J = residuals(*state)
        cost = np.einsum("bi,bi->b", r, r)
        lam = np.full(cost.shape, 1e-6)
        active = np.ones(cost.shape, bool)
        eye = np.eye(n)
        idx = np.arange(n)
        for it in range(iters):
            Jt = J.transpose(0, 2, 1)
            JtJ = Jt @ J
            g = (Jt @ r[:, :, None])[:, :, 0]
            diag = JtJ[:, idx, idx] + 1e-12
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
            rn, Jn = residuals(*new)
            cn = np.einsum("bi,bi->b", rn, rn)
            better = (cn <= cost) & active
            # converged: the cost no longer falls, or the step no longer moves theta (1e-6 deg)
            done = better & ((cost - cn <= 1e-7 * cost + 1e-12) | (np.abs(dx[:, th_col]) < 2e-8))
            if better.all():  # (the common cases without a copy per array)
                state, r, J, cost = new, rn, Jn, cn
            elif better.any():
                for k, (old, nw) in enumerate(zip(state, new, strict=True)):
                    state[k] = np.where(better.reshape((-1,) + (1,) * (old.ndim - 1)), nw, old)
                r = np.where(better[:, None], rn, r)
                J = np.where(better[:, None, None], Jn, J)
                cost = np.where(better, cn, cost)
            lam = np.where(better, np.maximum(lam * 0.1, 1e-10), lam * 10)
            active &= ~done
        JtJ = J.transpose(0, 2, 1) @ J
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
