"""Rotations and transforms: checks, Rodrigues, swing-twist decomposition, robust rotation averaging.

All arrays are float64. Names say their frames: ``prox_R_dist`` rotates vectors from the distal marker frame
into the proximal marker frame.
"""

from __future__ import annotations

import math
import reprlib
from collections.abc import Sequence

import numpy as np

AXIS_NAMES = {
    "x": (1.0, 0.0, 0.0),
    "y": (0.0, 1.0, 0.0),
    "z": (0.0, 0.0, 1.0),
    "-x": (-1.0, 0.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "-z": (0.0, 0.0, -1.0),
}


def check_rotation(R: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
    """Return ``R`` as a float64 (3, 3) array if it is a proper rotation, else raise ``ValueError``.

    R : array, shape (3, 3)
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"rotation must have shape (3, 3), got {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ValueError("rotation contains non-finite values")
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > tolerance:
        raise ValueError(f"matrix is not orthonormal (max |R^T R - I| = {err:.2e})")
    det = np.linalg.det(R)
    if det < 0:
        raise ValueError(f"matrix is a reflection, not a rotation (det = {det:.3f})")
    return R


def check_axis(axis: Sequence[float] | np.ndarray) -> np.ndarray:
    """Return ``axis`` normalised to a unit (3,) vector, or raise ``ValueError`` if it is not a direction."""
    try:
        a = np.asarray(axis, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"axis must be three finite numbers, got {reprlib.repr(axis)}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"axis must be three finite numbers, got {reprlib.repr(axis)}")
    if abs(float(np.linalg.norm(a)) - 1.0) < 1e-14:  # unit already: kept as it is (a file read and saved again)
        return a.copy()
    big = float(np.abs(a).max())
    if big < 1e-12:
        raise ValueError(f"axis {reprlib.repr(axis)} has zero length: it is not a direction")
    a = a / big  # no overflow in the norm of huge components
    return a / np.linalg.norm(a)


def parse_axis(text: str) -> np.ndarray:
    """Parse ``x``, ``y``, ``z``, ``-x``, ``-y``, ``-z`` or three numbers (``"0,1,0"`` or ``"0 1 0"``)."""
    key = text.strip().lower()
    if key in AXIS_NAMES:
        return np.array(AXIS_NAMES[key])
    parts = key.replace(",", " ").split()
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(
            f"axis {reprlib.repr(text)} is not x, y, z, -x, -y, -z or three numbers such as '0,1,0'"
        ) from None
    return check_axis(values)


def axis_to_text(axis: np.ndarray) -> str:
    """The shortest text that ``parse_axis`` reads back as ``axis``."""
    a = check_axis(axis)
    for name, v in AXIS_NAMES.items():
        if np.allclose(a, v, atol=1e-12):
            return name
    return ",".join(f"{c:.9g}" for c in a)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix of v, shape (3, 3)."""
    x, y, z = np.asarray(v, dtype=np.float64)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (3,) in radians -> rotation matrix (3, 3)."""
    r = np.asarray(rotvec, dtype=np.float64).reshape(3)
    theta = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    if theta < 1e-12:
        return np.eye(3) + skew(r)
    x, y, z = r / theta
    c, s = math.cos(theta), math.sin(theta)
    C = 1.0 - c
    return np.array([
        [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
        [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
        [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
    ])


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Inverse Rodrigues: rotation matrix (3, 3) -> rotation vector (3,) in radians, angle in [0, pi]."""
    q = matrix_to_quaternion(R)
    w, v = q[0], q[1:]
    s = np.linalg.norm(v)
    if s < 1e-15:
        return 2.0 * v  # small-angle limit
    angle = 2.0 * np.arctan2(s, w)
    return v / s * angle


def rotvecs_to_matrices(rotvecs: np.ndarray) -> np.ndarray:
    """Rodrigues for a batch: rotation vectors (B, 3) in radians -> rotation matrices (B, 3, 3)."""
    r = np.asarray(rotvecs, dtype=np.float64).reshape(-1, 3)
    theta = np.linalg.norm(r, axis=1)
    safe = np.where(theta < 1e-12, 1.0, theta)
    return axis_rotations(r / safe[:, None], theta)


def axis_rotations(axes: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    """Rotations by ``angles_rad`` (B,) about unit ``axes`` ((3,) shared, or (B, 3)) -> (B, 3, 3)."""
    th = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
    k = np.broadcast_to(np.asarray(axes, dtype=np.float64), (th.size, 3))
    K = np.zeros((th.size, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], (1.0 - np.cos(th))[:, None, None]
    return np.eye(3) + s * K + c * (K @ K)


def skews(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices for a batch: vectors (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=np.float64)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def matrices_to_rotvecs(R: np.ndarray) -> np.ndarray:
    """Inverse Rodrigues for a batch: rotations (..., 3, 3) -> rotation vectors (..., 3), radians. Exact for
    angles well below pi (residuals, increments); use ``matrix_to_rotvec`` near pi."""
    R = np.asarray(R, dtype=np.float64)
    c = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(c)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.sin(th)
    f = np.where(th < 1e-6, 0.5 + th**2 / 12.0, th / (2.0 * np.where(s < 1e-12, 1.0, s)))
    return w * f[..., None]


def swing_twists(R: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``swing_twist`` for a batch of rotations (n, 3, 3) about one unit ``axis``: (twist, swing), radians."""
    a = check_axis(axis)
    rv = matrices_to_rotvecs(R)
    th = np.linalg.norm(rv, axis=-1)
    w = np.cos(th / 2)
    p = np.sin(th / 2) * (rv @ a) / np.maximum(th, 1e-15)
    twist = 2.0 * np.arctan2(p, w)
    swing = 2.0 * np.arccos(np.minimum(1.0, np.hypot(w, p)))
    return twist, swing


def left_jacobians(phi: np.ndarray) -> np.ndarray:
    """Left Jacobians of SO(3) at rotation vectors (..., 3) -> (..., 3, 3): d exp(phi + e) = exp(J e) exp(phi)."""
    phi = np.asarray(phi, dtype=np.float64)
    th = np.linalg.norm(phi, axis=-1)[..., None, None]
    S = skews(phi)
    small = th < 1e-6
    safe = np.where(small, 1.0, th)
    a = np.where(small, 0.5, (1.0 - np.cos(safe)) / safe**2)
    b = np.where(small, 1.0 / 6.0, (safe - np.sin(safe)) / safe**3)
    return np.eye(3) + a * S + b * (S @ S)


def right_jacobians_inv(phi: np.ndarray) -> np.ndarray:
    """Inverse right Jacobians of SO(3) at rotation vectors (..., 3) -> (..., 3, 3)."""
    phi = np.asarray(phi, dtype=np.float64)
    th = np.linalg.norm(phi, axis=-1)[..., None, None]
    S = skews(phi)
    small = th < 1e-4
    safe = np.where(small, 1.0, th)
    c = np.where(small, 1.0 / 12.0, 1.0 / safe**2 - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)))
    return np.eye(3) + 0.5 * S + c * (S @ S)


def tangent_basis(axis: np.ndarray) -> np.ndarray:
    """Two unit vectors (3, 2) completing ``axis`` to a right-handed orthonormal frame."""
    a = check_axis(axis)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ a) * a
    e1 /= np.linalg.norm(e1)
    # a x e1 written out (np.cross costs 20 times more on two 3-vectors)
    e2 = np.array([a[1] * e1[2] - a[2] * e1[1], a[2] * e1[0] - a[0] * e1[2], a[0] * e1[1] - a[1] * e1[0]])
    return np.column_stack([e1, e2])


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two directions, deg."""
    c = float(np.clip(check_axis(a) @ check_axis(b), -1.0, 1.0))
    return math.degrees(math.acos(c))


def axis_angle_matrix(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotation by ``angle_rad`` about ``axis`` (right-hand rule)."""
    return rotvec_to_matrix(check_axis(axis) * angle_rad)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> rotation matrix (3, 3)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_angle_deg(R: np.ndarray) -> float:
    """Magnitude of the rotation R in degrees, in [0, 180]."""
    return float(np.degrees(np.linalg.norm(matrix_to_rotvec(R))))


def relative_rotation(cam_R_prox: np.ndarray, cam_R_dist: np.ndarray) -> np.ndarray:
    """prox_R_dist = cam_R_prox^T cam_R_dist (equation 4.1 of the reference work)."""
    return np.asarray(cam_R_prox).T @ np.asarray(cam_R_dist)


def swing_twist(R: np.ndarray, axis: np.ndarray) -> tuple[float, float]:
    """Split R = R_swing @ R_twist with R_twist about ``axis``; return (twist, swing) angles in radians.

    The twist is signed (right-hand rule about ``axis``) in (-pi, pi]; the swing is the magnitude of the
    remaining rotation about an axis perpendicular to ``axis``, in [0, pi].
    """
    return swing_twist_unit(R, check_axis(axis))


def swing_twist_unit(R: np.ndarray, axis: np.ndarray) -> tuple[float, float]:
    """``swing_twist`` about an ``axis`` that is a unit (3,) vector already (as ``check_axis`` returns it): no
    checks, and on Python floats (numpy costs more per call than these few products), for callers that split
    many rotations about one axis."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, dtype=np.float64).tolist()
    # the quaternion (w, x, y, z), w >= 0, as matrix_to_quaternion finds it
    tr = m00 + m11 + m22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0:
        n = -n
    w, x, y, z = (c / n for c in q)
    a0, a1, a2 = axis.tolist()
    p = x * a0 + y * a1 + z * a2
    twist = 2.0 * math.atan2(p, w)
    if twist > math.pi:
        twist -= 2 * math.pi
    elif twist <= -math.pi:
        twist += 2 * math.pi
    # swing quaternion = q * conj(q_twist); its scalar part is sqrt(w^2 + p^2)
    swing = 2.0 * math.acos(min(1.0, math.hypot(w, p)))
    return twist, swing


def make_transform(R: np.ndarray | None = None, t: np.ndarray | Sequence[float] | None = None) -> np.ndarray:
    """4x4 homogeneous transform from rotation (3, 3) and translation (3,) (identity parts when omitted)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def apply_transform(a_T_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Points (n, 3) in frame b -> frame a."""
    return np.asarray(points_b, dtype=np.float64) @ a_T_b[:3, :3].T + a_T_b[:3, 3]


def invert_transform(a_T_b: np.ndarray) -> np.ndarray:
    """b_T_a from a_T_b (4, 4)."""
    R = a_T_b[:3, :3]
    t = a_T_b[:3, 3]
    return make_transform(R.T, -R.T @ t)


def average_rotations(
    rotations: Sequence[np.ndarray], outlier_deg: float = 3.0, iterations: int = 30
) -> tuple[np.ndarray, np.ndarray]:
    """Robust mean of rotations: geodesic median (Weiszfeld), then mean of the inliers.

    Returns (R_mean (3, 3), residual_deg (n,)) where residual_deg is each input's angular distance to the
    mean. Inputs farther than ``outlier_deg`` from the median (and farther than 3 robust sigmas) are left
    out of the final mean.
    """
    Rs = [check_rotation(R, 1e-4) for R in rotations]
    if not Rs:
        raise ValueError("no rotations to average")
    # chordal L2 mean as the start
    M = np.sum(Rs, axis=0)
    U, _, Vt = np.linalg.svd(M)
    R_est = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    for _ in range(iterations):
        vs = np.array([matrix_to_rotvec(R_est.T @ R) for R in Rs])
        d = np.linalg.norm(vs, axis=1)
        w = 1.0 / np.maximum(d, 1e-9)
        step = (vs * w[:, None]).sum(0) / w.sum()
        R_est = R_est @ rotvec_to_matrix(step)
        if np.linalg.norm(step) < 1e-12:
            break
    resid = np.degrees([np.linalg.norm(matrix_to_rotvec(R_est.T @ R)) for R in Rs])
    mad = 1.4826 * float(np.median(resid))
    keep = resid <= max(outlier_deg, 3.0 * mad)
    vs = np.array([matrix_to_rotvec(R_est.T @ R) for R, k in zip(Rs, keep, strict=True) if k])
    R_mean = R_est @ rotvec_to_matrix(vs.mean(0))
    resid = np.degrees([np.linalg.norm(matrix_to_rotvec(R_mean.T @ R)) for R in Rs])
    return R_mean, np.asarray(resid)
