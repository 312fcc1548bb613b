"""The hinge axis from relative rotations (checked against scipy's rotations), its monitor, and the joint file."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jointvision.errors import ConfigError, MeasurementError
from jointvision.geometry import angle_between_deg
from jointvision.joint import JointEstimator, JointModel, load_joint, save_joint
from jointvision.joint.axis import AxisMonitor, RelativeRotation, fit_axis, observe, rotation_covariance
from jointvision.markers.pose import estimate_marker_pose, marker_object_points
from jointvision.sim.instrument import prox_T_dist
from jointvision.sim.scenes import instrument

from ..conftest import K_REF, look, project, synthetic_pair

TRUE_AXIS = np.array([0.04, 1.0, -0.03]) / np.linalg.norm([0.04, 1.0, -0.03])  # 2.9 deg from y
ZERO = Rotation.from_rotvec(np.radians([1.5, -1.0, 2.0])).as_matrix()


def _sweep(rng, n=40, axis=TRUE_AXIS, noise_deg=0.05, span=40.0):
    """n relative rotations Rot(axis, theta) zero with anisotropic noise drawn from each one's covariance."""
    out = []
    for _ in range(n):
        theta = rng.uniform(-span, span)
        A = rng.normal(size=(3, 3)) * math.radians(noise_deg) * rng.uniform(0.5, 3.0)
        cov = A @ A.T
        e = rng.multivariate_normal(np.zeros(3), cov)
        R = Rotation.from_rotvec(e) * Rotation.from_rotvec(axis * math.radians(theta)) * Rotation.from_matrix(ZERO)
        out.append(RelativeRotation(R.as_matrix(), cov))
    return out


class TestFitAxis:
    def test_recovers_axis_with_calibrated_uncertainty(self):
        rng = np.random.default_rng(3)
        errs, sigmas = [], []
        for _ in range(30):
            fit = fit_axis(_sweep(rng), ZERO, np.array([0.0, 1.0, 0.0]))
            errs.append(angle_between_deg(fit.axis, TRUE_AXIS))
            sigmas.append(fit.sigma_deg)
            # the angles are those of the sweep about the true axis
            assert fit.tilt_deg == pytest.approx(angle_between_deg(TRUE_AXIS, [0.0, 1.0, 0.0]),
                                                 abs=0.1)  # measured up to 0.048
        rms = math.sqrt(np.mean(np.square(errs)))
        assert rms < 0.06  # measured 0.027 deg
        # sigma is the largest semi-axis of the 2-d uncertainty, the RMS error its radial spread
        assert 0.5 < rms / np.mean(sigmas) < 2.5  # measured 1.27

    def test_angles_and_residuals(self):
        rng = np.random.default_rng(5)
        rots = _sweep(rng, n=20, noise_deg=0.0)
        fit = fit_axis(rots, ZERO, np.array([0.0, 1.0, 0.0]))
        # noise-free: exact to rounding (measured 0, 7e-15, 5e-15 deg; 1e-12 leaves room for other platforms)
        assert angle_between_deg(fit.axis, TRUE_AXIS) < 1e-12
        for r, a in zip(rots, fit.angles_deg, strict=True):
            expected = Rotation.from_matrix(r.prox_R_dist @ ZERO.T).as_rotvec() @ TRUE_AXIS
            assert a == pytest.approx(math.degrees(expected), abs=1e-12)
        assert np.abs(fit.residual_deg).max() < 1e-12

    def test_outliers_are_left_out(self):
        rng = np.random.default_rng(8)
        rots = _sweep(rng)
        for k in (3, 17):  # two frames with a flipped pose: tens of degrees off
            rots[k] = RelativeRotation(Rotation.from_rotvec([0.5, 0.2, 0.1]).as_matrix() @ rots[k].prox_R_dist,
                                       rots[k].cov)
        fit = fit_axis(rots, ZERO, np.array([0.0, 1.0, 0.0]))
        assert angle_between_deg(fit.axis, TRUE_AXIS) < 0.1  # measured 0.051
        assert np.isnan(fit.angles_deg[[3, 17]]).all()
        assert fit.frames_used >= 36

    def test_start_guess_fixes_the_sign_and_may_be_far(self):
        rng = np.random.default_rng(9)
        rots = _sweep(rng)
        far = Rotation.from_rotvec([math.radians(25.0), 0.0, 0.0]).apply([0.0, 1.0, 0.0])
        assert angle_between_deg(fit_axis(rots, ZERO, far).axis, TRUE_AXIS) < 0.025  # measured 0.012
        flipped = fit_axis(rots, ZERO, np.array([0.0, -1.0, 0.0]))
        assert angle_between_deg(flipped.axis, -TRUE_AXIS) < 0.025  # measured 0.012
        assert np.nanmean(flipped.angles_deg * fit_axis(rots, ZERO, far).angles_deg) < 0

    def test_needs_motion(self):
        rng = np.random.default_rng(1)
        with pytest.raises(MeasurementError, match="moved over only"):
            fit_axis(_sweep(rng, span=4.0), ZERO, np.array([0.0, 1.0, 0.0]))
        with pytest.raises(MeasurementError, match="several angles"):
            fit_axis(_sweep(rng, n=2), ZERO, np.array([0.0, 1.0, 0.0]))


class TestSwingKernels:
    """The fit's compiled residuals against scipy's rotations, its Gauss-Newton terms against differences."""

    @staticmethod
    def _problem(rng, n=25):
        from jointvision.joint.axis import _Problem

        Q = np.array([r.prox_R_dist for r in _sweep(rng, n=n, noise_deg=0.5)]) @ ZERO.T
        cov = np.array([r.cov for r in _sweep(rng, n=n)])
        a = TRUE_AXIS + rng.normal(0, 0.03, 3)
        return _Problem(Q, cov), a / np.linalg.norm(a), rng.uniform(-0.7, 0.7, n)

    def test_residuals_against_scipy(self):
        prob, a, theta = self._problem(np.random.default_rng(11))
        z = prob.residuals(a, theta)
        for i in range(len(theta)):
            d = (Rotation.from_matrix(prob.Q[i]) * Rotation.from_rotvec(theta[i] * a).inv()).as_rotvec()
            assert np.allclose(z[i], prob.Ct[i] @ d, rtol=1e-9, atol=1e-12)

    def test_normal_terms_against_differences(self):
        from jointvision.geometry import check_axis, tangent_basis
        from jointvision.joint.axis import _normal_terms

        prob, a, theta = self._problem(np.random.default_rng(12))
        w = np.random.default_rng(13).uniform(0.2, 1.0, len(theta))
        B = tangent_basis(a)
        htt, htu, huu, gt, gu = _normal_terms(prob.Q, prob.Ct, a, theta, w, B)
        h = 1e-6
        z = prob.residuals(a, theta)
        jt = np.stack([(prob.residuals(a, theta + h * e) - prob.residuals(a, theta - h * e))[i] / (2 * h)
                       for i, e in enumerate(np.eye(len(theta)))])
        ju = np.stack([(prob.residuals(check_axis(a + h * B[:, k]), theta)
                        - prob.residuals(check_axis(a - h * B[:, k]), theta)) / (2 * h) for k in range(2)], -1)
        assert np.allclose(htt, w * np.einsum("ni,ni->n", jt, jt) + 1e-18, rtol=1e-6)
        assert np.allclose(gt, w * np.einsum("ni,ni->n", jt, z), rtol=1e-6, atol=1e-12)
        assert np.allclose(htu, w[:, None] * np.einsum("ni,nik->nk", jt, ju), rtol=1e-5, atol=1e-9)
        assert np.allclose(huu, np.einsum("n,nik,nil->kl", w, ju, ju), rtol=1e-6)
        assert np.allclose(gu, np.einsum("n,nik,ni->k", w, ju, z), rtol=1e-5, atol=1e-9)


class TestObservations:
    def test_rotation_covariance_matches_monte_carlo(self):
        rng = np.random.default_rng(2)
        obj = marker_object_points(9.0)
        R, t = look(150.0, 25.0, 40.0, (0.0, 0.0, 0.0))
        clean = project(obj @ R.T + t)
        sigma_px = 0.05
        errs = []
        for _ in range(400):
            sols = estimate_marker_pose(30, clean + rng.normal(0, sigma_px, clean.shape), 9.0, K_REF).solutions
            Rs = min(sols, key=lambda s: np.linalg.norm(s.R - R)).R
            errs.append(Rotation.from_matrix(Rs @ R.T).as_rotvec())  # left perturbation, camera frame
        emp = np.cov(np.array(errs).T)
        pred = rotation_covariance(R, t, 9.0, K_REF) * sigma_px**2
        # each direction's variance within 25 % (measured -11 %, -3 %, +3 %)
        for v in np.linalg.eigh(pred)[1].T:
            assert v @ emp @ v == pytest.approx(v @ pred @ v, rel=0.25)

    def test_observe_exact(self):
        dets = synthetic_pair(25.0, axis=tuple(TRUE_AXIS), zero_R=ZERO)
        est = JointEstimator(JointModel(), K_REF).estimate(dets)
        obs = observe(est, 9.0, K_REF, 30, 42)
        truth = Rotation.from_rotvec(TRUE_AXIS * math.radians(25.0)).as_matrix() @ ZERO
        assert np.abs(obs.prox_R_dist - truth).max() < 1e-12  # measured 4e-14
        assert np.all(np.linalg.eigvalsh(obs.cov) > 0)


def _monitor_sequence(axis, noise_px, distance_mm, n=90, seed=0):
    """A smooth -40..40 deg motion seen from a fixed camera, corners with noise; returns the warnings."""
    rng = np.random.default_rng(seed)
    est = JointEstimator(JointModel(), K_REF)
    mon = AxisMonitor(np.array([0.0, 1.0, 0.0]), np.eye(3), 9.0, 30, 42)
    warnings = []
    for k in range(n):
        dets = synthetic_pair(40.0 * math.sin(2 * math.pi * k / 60), axis=tuple(axis), noise_px=noise_px,
                              rng=rng, distance_mm=distance_mm)
        msg = mon.update(est.estimate(dets, t_s=k / 30), K_REF)
        if msg:
            warnings.append(msg)
    return warnings, mon


class TestAxisMonitor:
    def test_warns_once_for_a_2_deg_tilt(self):
        tilted = Rotation.from_rotvec([0.0, 0.0, math.radians(2.0)]).apply([0.0, 1.0, 0.0])
        warnings, mon = _monitor_sequence(tilted, 0.03, 120.0)
        assert len(warnings) == 1
        assert "tilted about 2.0 deg" in warnings[0] and "jointvision hinge" in warnings[0]
        assert angle_between_deg(mon.last_fit.axis, tilted) < 0.04  # measured 0.018 deg

    @pytest.mark.parametrize("noise_px,distance_mm", [(0.03, 120.0), (0.25, 180.0)])
    def test_silent_when_aligned(self, noise_px, distance_mm):
        warnings, mon = _monitor_sequence([0.0, 1.0, 0.0], noise_px, distance_mm)
        assert warnings == []
        assert mon.last_fit is not None  # it did look


class TestSimulatedTilt:
    @pytest.mark.parametrize("axis,direction,expected", [
        ("y", 0.0, (0.0, 0.0, 1.0)), ("y", 90.0, (1.0, 0.0, 0.0)), ("z", 0.0, (1.0, 0.0, 0.0)),
        ("z", 90.0, (0.0, 1.0, 0.0)),
    ])
    def test_true_axis(self, axis, direction, expected):
        geom = instrument(axis, axis_tilt_deg=3.0, axis_tilt_direction_deg=direction)
        nominal = np.asarray(geom.hinge_axis, float)
        assert angle_between_deg(geom.true_axis, nominal) == pytest.approx(3.0, abs=1e-12)  # measured 4e-14
        # tilted towards the named direction
        assert (geom.true_axis - nominal) @ np.asarray(expected) > 0.05
        zero = prox_T_dist(geom, 0.0)[:3, :3]
        for angle in (-30.0, 20.0):
            Q = Rotation.from_matrix(prox_T_dist(geom, angle)[:3, :3] @ zero.T).as_rotvec()
            np.testing.assert_allclose(Q, geom.true_axis * math.radians(angle), atol=1e-12)

    def test_aligned_unchanged(self):
        geom = instrument("y")
        np.testing.assert_allclose(geom.true_axis, geom.hinge_axis)
        np.testing.assert_allclose(geom.prox_R_link, np.eye(3))


class TestJointFile:
    def test_round_trip_with_calibrated_axis(self, tmp_path):
        m = (JointModel().with_zero(ZERO, 0.05, 30, np.array([16.0, 0.1, 0.0]))
             .with_axis(TRUE_AXIS, 0.03, 40).with_hinge(np.array([8.0, 0.0, -3.0]), np.array([16.0, 0, 0]), 0.02))
        save_joint(m, tmp_path / "j.toml")
        text = (tmp_path / "j.toml").read_text()
        assert 'axis = "y"' in text and "axis_sigma_deg = 0.03" in text
        back = load_joint(tmp_path / "j.toml")
        assert back == m
        np.testing.assert_allclose(back.angle_axis, TRUE_AXIS)
        assert back.axis == (0.0, 1.0, 0.0)

    def test_old_file_loads(self, tmp_path):
        p = tmp_path / "old.toml"
        p.write_text('dictionary = "DICT_4X4_50"\nproximal_id = 30\ndistal_id = 42\nmarker_mm = 9.0\naxis = "y"\n'
                     "limits_deg = [-90.0, 90.0]\n\n[zero]\nrotvec_deg = [1.5, -1.0, 2.0]\nspread_deg = 0.05\n"
                     "frames = 30\ndistal_offset_mm = [16.0, 0.0, 0.0]\n\n[hinge]\npoint_mm = [8.0, 0.0, -3.0]\n"
                     "fit_rms_mm = 0.03\n")
        m = load_joint(p)
        assert m.calibrated_axis is None and m.angle_axis == (0.0, 1.0, 0.0)
        assert m.hinge_point_mm == (8.0, 0.0, -3.0)

    def test_calibration_lifecycle(self):
        m = JointModel().with_axis(TRUE_AXIS, 0.03, 40).with_hinge(np.zeros(3), np.array([16.0, 0, 0]), 0.02)
        # a new zero keeps the axis (it belongs to the proximal marker) but drops the hinge point
        z = m.with_zero(ZERO, 0.05, 30)
        assert z.calibrated_axis == m.calibrated_axis and z.hinge_point_mm is None
        # a new axis drops the point located about the old one
        assert m.with_axis([0.0, 1.0, 0.0], 0.02, 40).hinge_point_mm is None
        assert m.without_calibration().angle_axis == (0.0, 1.0, 0.0)

    def test_estimator_uses_the_calibrated_axis(self):
        dets = synthetic_pair(25.0, axis=tuple(TRUE_AXIS), noise_px=0.0)
        nominal = JointEstimator(JointModel(), K_REF).estimate(dets)
        calibrated = JointEstimator(JointModel().with_axis(TRUE_AXIS, 0.03, 40), K_REF).estimate(dets)
        # noise-free: measured 1.3e-12 deg, swing 0, 1e-13 px (nominal: swing 1.24 deg, 0.19 px)
        assert calibrated.angle_deg == pytest.approx(25.0, abs=1e-10)
        assert calibrated.swing_deg < 1e-10 and nominal.swing_deg > 1e-3
        assert calibrated.reproj_px < 1e-10 and nominal.reproj_px > 1e-4

    def test_opposite_axis_refused(self):
        with pytest.raises(ConfigError, match="points away"):
            JointModel(calibrated_axis=(0.0, -1.0, 0.0))
