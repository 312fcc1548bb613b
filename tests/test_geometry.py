import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from jointvision.geometry import (
    angle_between_deg,
    apply_transform,
    average_rotations,
    axis_angle_matrix,
    axis_rotations,
    axis_to_text,
    check_axis,
    check_rotation,
    invert_transform,
    left_jacobians,
    make_transform,
    matrices_to_rotvecs,
    matrix_to_quaternion,
    matrix_to_rotvec,
    parse_axis,
    quaternion_to_matrix,
    right_jacobians_inv,
    rotation_angle_deg,
    rotvec_to_matrix,
    rotvecs_to_matrices,
    skews,
    swing_twist,
    swing_twists,
    tangent_basis,
)

finite = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = st.tuples(finite, finite, finite).filter(lambda v: np.linalg.norm(v) > 1e-3)
angle = st.floats(-math.pi + 1e-6, math.pi - 1e-6)


class TestRotvec:
    @given(vec3, angle)
    def test_round_trip(self, axis, a):
        r = np.asarray(axis) / np.linalg.norm(axis) * a
        R = rotvec_to_matrix(r)
        check_rotation(R)
        back = matrix_to_rotvec(R)
        assert np.allclose(rotvec_to_matrix(back), R, atol=1e-9)

    @given(vec3, angle)
    def test_quaternion_round_trip(self, axis, a):
        R = axis_angle_matrix(np.asarray(axis), a)
        assert np.allclose(quaternion_to_matrix(matrix_to_quaternion(R)), R, atol=1e-9)

    def test_small_angle(self):
        R = rotvec_to_matrix([1e-14, 0, 0])
        assert np.allclose(R, np.eye(3))


class TestAgainstScipy:
    """Every conversion agrees with scipy's Rotation, an independent implementation."""

    @given(vec3, angle)
    def test_rotvec_to_matrix(self, axis, a):
        r = np.asarray(axis) / np.linalg.norm(axis) * a
        np.testing.assert_allclose(rotvec_to_matrix(r), Rotation.from_rotvec(r).as_matrix(), atol=1e-12)

    @given(vec3, angle)
    def test_matrix_to_rotvec(self, axis, a):
        R = Rotation.from_rotvec(np.asarray(axis) / np.linalg.norm(axis) * a)
        np.testing.assert_allclose(matrix_to_rotvec(R.as_matrix()), R.as_rotvec(), atol=1e-9)

    @given(vec3, angle)
    def test_quaternions(self, axis, a):
        R = Rotation.from_rotvec(np.asarray(axis) / np.linalg.norm(axis) * a)
        x, y, z, w = R.as_quat(canonical=True)  # scipy: scalar last
        np.testing.assert_allclose(matrix_to_quaternion(R.as_matrix()), [w, x, y, z], atol=1e-12)
        np.testing.assert_allclose(quaternion_to_matrix([w, x, y, z]), R.as_matrix(), atol=1e-12)

    def test_batched(self):
        rng = np.random.default_rng(4)
        r = rng.normal(0, 1.2, (50, 3))
        r[0] = 0.0
        np.testing.assert_allclose(rotvecs_to_matrices(r), Rotation.from_rotvec(r).as_matrix(), atol=1e-12)
        axis = np.array([0.3, -0.4, 0.866])
        axis /= np.linalg.norm(axis)
        th = rng.uniform(-3, 3, 20)
        np.testing.assert_allclose(axis_rotations(axis, th), Rotation.from_rotvec(th[:, None] * axis).as_matrix(),
                                   atol=1e-12)

    @given(vec3, angle, vec3)
    def test_swing_twist(self, axis, a, other):
        """The twist is the rotation about the axis whose removal leaves a swing about a perpendicular axis."""
        R = Rotation.from_rotvec(np.asarray(other)) * Rotation.from_rotvec(np.asarray(axis) / np.linalg.norm(axis) * a)
        u = np.asarray(axis) / np.linalg.norm(axis)
        twist, swing = swing_twist(R.as_matrix(), u)
        rest = R * Rotation.from_rotvec(-twist * u)  # R = swing @ twist
        assert abs(rest.as_rotvec() @ u) < 1e-7
        assert rest.magnitude() == pytest.approx(swing, abs=1e-7)

    def test_batched_log_swing_twist_and_jacobians(self):
        rng = np.random.default_rng(7)
        r = rng.normal(0, 0.8, (40, 3))
        R = Rotation.from_rotvec(r).as_matrix()
        np.testing.assert_allclose(matrices_to_rotvecs(R), r, atol=1e-9)
        axis = check_axis([0.2, 1.0, -0.3])
        tw, sw = swing_twists(R, axis)
        for k in range(5):
            assert (tw[k], sw[k]) == pytest.approx(swing_twist(R[k], axis), abs=1e-9)
        # left Jacobian: exp(phi + e) ~ exp(J e) exp(phi) for a small e (scipy composes the rotations)
        e = 1e-6 * rng.normal(size=3)
        for phi in r[:5]:
            lhs = Rotation.from_rotvec(phi + e)
            rhs = Rotation.from_rotvec(left_jacobians(phi) @ e) * Rotation.from_rotvec(phi)
            assert (lhs * rhs.inv()).magnitude() < 1e-11
            # right Jacobian: exp(phi + Jr^-1 e) ~ exp(phi) exp(e)
            lhs = Rotation.from_rotvec(phi + right_jacobians_inv(phi) @ e)
            rhs = Rotation.from_rotvec(phi) * Rotation.from_rotvec(e)
            assert (lhs * rhs.inv()).magnitude() < 1e-11
        np.testing.assert_allclose(skews(r[:3]) @ np.ones(3), np.cross(r[:3], np.ones(3)), atol=1e-15)
        B = tangent_basis(axis)
        np.testing.assert_allclose(np.column_stack([B, axis]).T @ np.column_stack([B, axis]), np.eye(3), atol=1e-12)
        assert angle_between_deg([1, 0, 0], [1, 1, 0]) == pytest.approx(45.0)

    def test_transforms(self):
        R = Rotation.from_rotvec([0.2, -0.5, 1.0])
        T = make_transform(R.as_matrix(), [1.0, 2.0, 3.0])
        pts = np.random.default_rng(0).normal(size=(5, 3))
        np.testing.assert_allclose(apply_transform(T, pts), R.apply(pts) + [1.0, 2.0, 3.0], atol=1e-12)
        np.testing.assert_allclose(apply_transform(invert_transform(T), apply_transform(T, pts)), pts, atol=1e-12)


class TestCheckRotation:
    def test_rejects_reflection(self):
        with pytest.raises(ValueError, match="reflection"):
            check_rotation(np.diag([1.0, 1.0, -1.0]))

    def test_rejects_shape_and_scale(self):
        with pytest.raises(ValueError, match="shape"):
            check_rotation(np.eye(2))
        with pytest.raises(ValueError, match="orthonormal"):
            check_rotation(2 * np.eye(3))


class TestSwingTwist:
    @given(vec3, angle)
    def test_pure_twist(self, axis, a):
        R = axis_angle_matrix(np.asarray(axis), a)
        twist, swing = swing_twist(R, np.asarray(axis))
        assert twist == pytest.approx(a, abs=1e-7)
        assert swing == pytest.approx(0.0, abs=1e-6)

    @given(vec3, angle, st.floats(-1.0, 1.0))
    def test_decomposition(self, axis, a, s):
        a_vec = check_axis(axis)
        perp = np.cross(a_vec, [0.3, -0.5, 0.8])
        perp /= np.linalg.norm(perp)
        R = axis_angle_matrix(perp, s) @ axis_angle_matrix(a_vec, a)
        twist, swing = swing_twist(R, a_vec)
        assert twist == pytest.approx(a, abs=1e-6)
        assert swing == pytest.approx(abs(s), abs=1e-6)

    def test_sign_right_hand(self):
        # +10 deg about +y turns +z towards +x
        R = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), math.radians(10))
        assert (R @ [0, 0, 1])[0] > 0
        assert math.degrees(swing_twist(R, [0, 1, 0])[0]) == pytest.approx(10)
        assert math.degrees(swing_twist(R, [0, -1, 0])[0]) == pytest.approx(-10)


class TestParseAxis:
    @pytest.mark.parametrize("text,expected", [("y", (0, 1, 0)), ("-z", (0, 0, -1)), ("1,0,0", (1, 0, 0)),
                                               ("0 3 4", (0, 0.6, 0.8))])
    def test_parses(self, text, expected):
        assert np.allclose(parse_axis(text), expected)

    @pytest.mark.parametrize("text", ["w", "0,0,0", "1,2", "nan,0,1", ""])
    def test_rejects(self, text):
        with pytest.raises(ValueError):
            parse_axis(text)

    @given(vec3)
    def test_text_round_trip(self, v):
        assert np.allclose(parse_axis(axis_to_text(np.asarray(v))), check_axis(v))


class TestAverageRotations:
    def test_robust_to_outliers(self):
        rng = np.random.default_rng(3)
        true = axis_angle_matrix(np.array([0.2, 1.0, 0.1]), 0.05)
        rs = [true @ rotvec_to_matrix(rng.normal(0, 0.002, 3)) for _ in range(40)]
        rs += [true @ axis_angle_matrix(np.array([1.0, 0, 0]), 1.2) for _ in range(5)]  # flipped poses
        mean, resid = average_rotations(rs)
        assert rotation_angle_deg(mean.T @ true) < 0.05
        assert (resid > 30).sum() == 5

    def test_empty(self):
        with pytest.raises(ValueError):
            average_rotations([])


@settings(max_examples=30)
@given(vec3, angle)
def test_rotation_angle(axis, a):
    assert rotation_angle_deg(axis_angle_matrix(np.asarray(axis), a)) == pytest.approx(abs(math.degrees(a)), abs=1e-6)
