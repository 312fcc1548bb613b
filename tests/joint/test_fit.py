"""The compiled hinge fit against independent references: its Jacobian against finite differences of its
residuals, its minimum against scipy's least_squares on the same model."""

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from jointvision.joint.fit import HingeFit
from jointvision.markers.pose import marker_object_points

from ..conftest import K_REF

OBJ = marker_object_points(9.0)


def _problem(seed: int, pinned: bool) -> tuple[HingeFit, tuple, np.ndarray, np.ndarray]:
    """A fit, a start near the truth (Rp, tp, theta, td, each batched by 1) and noisy corners of both markers."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    zero_R = Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix()
    hinge, rest = (rng.normal(0, 3, 3), rng.normal(0, 3, 3) + [12.0, 0, 0]) if pinned else (None, None)
    fit = HingeFit(K_REF, OBJ, axis, zero_R, hinge, rest)
    Rp = (Rotation.from_rotvec(rng.normal(0, 0.4, 3)) * Rotation.from_rotvec([np.pi, 0, 0])).as_matrix()
    tp, theta = np.array([0.0, 0.0, 120.0]) + rng.normal(0, 5, 3), rng.uniform(-0.8, 0.8)
    Rd = Rp @ Rotation.from_rotvec(axis * theta).as_matrix() @ zero_R
    if pinned:
        td = Rp @ (hinge + Rotation.from_rotvec(axis * theta).as_matrix() @ (rest - hinge)) + tp
    else:
        td = tp + Rp @ [12.0, 0.0, 0.0]

    def image(R: np.ndarray, t: np.ndarray) -> np.ndarray:
        X = OBJ @ R.T + t
        uv = X[:, :2] / X[:, 2:]
        return uv * K_REF[[0, 1], [0, 1]] + K_REF[[0, 1], [2, 2]] + rng.normal(0, 0.2, (4, 2))

    Rp0 = Rotation.from_rotvec(rng.normal(0, 0.03, 3)).as_matrix() @ Rp
    start = (Rp0[None], (tp + rng.normal(0, 1, 3))[None], np.array([theta + 0.05]), (td + rng.normal(0, 1, 3))[None])
    return fit, start, image(Rp, tp), image(Rd, td)


def _moved(state: tuple, k: int, h: float, free_prox: bool) -> tuple:
    """The state with parameter ``k`` moved by ``h``: a left rotation increment, then tp, theta, td."""
    Rp, tp, theta, td = (x.copy() for x in state)
    if free_prox and k < 3:
        d = np.zeros(3)
        d[k] = h
        Rp = Rotation.from_rotvec(d).as_matrix() @ Rp[0]
        return Rp[None], tp, theta, td
    k -= 6 if free_prox else 0
    if k < 0:
        tp[0, k + 3] += h
    elif k == 0:
        theta[0] += h
    else:
        td[0, k - 1] += h
    return Rp, tp, theta, td


@pytest.mark.parametrize("pinned", [False, True])
@pytest.mark.parametrize("free_prox", [True, False])
def test_jacobian_matches_finite_differences(pinned, free_prox):
    fit, start, mp, md = _problem(1, pinned)
    mp = mp if free_prox else None
    _, J = fit.residuals(*start, mp, md)
    assert J.shape[2] == (6 if free_prox else 0) + (1 if pinned else 4)
    for k in range(J.shape[2]):
        h = 1e-6
        rp, _ = fit.residuals(*_moved(start, k, h, free_prox), mp, md)
        rm, _ = fit.residuals(*_moved(start, k, -h, free_prox), mp, md)
        numeric = (rp - rm)[0] / (2 * h)
        # measured: at most 6.1e-8 of the column's largest entry apart
        np.testing.assert_allclose(J[0, :, k], numeric, rtol=1e-6, atol=1.5e-7 * np.abs(numeric).max())


@pytest.mark.parametrize("seed", [2, 3, 4])
@pytest.mark.parametrize("pinned", [False, True])
def test_minimum_matches_scipy_least_squares(seed, pinned):
    fit, start, mp, md = _problem(seed, pinned)
    weights = np.random.default_rng(seed).uniform(0.5, 1.0, 8)
    Rp, tp, theta, td, cost, var = fit.fit(*start, mp, md, weights=weights)

    def residual(x: np.ndarray) -> np.ndarray:
        R = Rotation.from_rotvec(x[:3]).as_matrix()
        r, _ = fit.residuals(R[None], x[3:6][None], x[6:7], (x[7:10] if not pinned else start[3][0])[None], mp, md)
        return r[0] * np.repeat(weights, 2)

    x0 = np.concatenate([Rotation.from_matrix(start[0][0]).as_rotvec(), start[1][0], start[2],
                         [] if pinned else start[3][0]])
    ref = least_squares(residual, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    # the fit stops once a step gains less than 1e-7 of the cost: within about 2e-6 rad of the minimum
    # measured over the six cases: cost 6.5e-9 relative, theta 1.7e-6 rad, tp 7.3e-5 mm, var 2.5e-5 relative
    assert cost[0] == pytest.approx(2 * ref.cost, rel=1.5e-8)
    assert theta[0] == pytest.approx((ref.x[6] + np.pi) % (2 * np.pi) - np.pi, abs=4e-6)
    np.testing.assert_allclose(tp[0], ref.x[3:6], atol=1.5e-4)
    # the angle's variance per unit noise: (J^T J)^-1 at the minimum, from scipy's Jacobian there
    assert var[0] == pytest.approx(np.linalg.inv(ref.jac.T @ ref.jac)[6, 6], rel=5e-5)
