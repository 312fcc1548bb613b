import math

import numpy as np
import pytest

from jointvision.errors import ConfigError, MeasurementError
from jointvision.geometry import axis_angle_matrix, rotation_angle_deg
from jointvision.joint import EstimatorSettings, JointEstimator, JointModel, Status, load_joint, save_joint
from jointvision.joint.setup import fit_hinge
from jointvision.markers.pose import estimate_marker_pose, marker_object_points

from ..conftest import K_REF, look, project, synthetic_cam_t_dist, synthetic_pair


class TestEstimateMarkerPose:
    def test_true_pose_among_solutions(self):
        obj = marker_object_points(9.0)
        R, t = look(120.0, 25.0, 40.0, (0.0, 0.0, 0.0))
        img = project(obj @ R.T + t)
        mp = estimate_marker_pose(30, img, 9.0, K_REF)
        assert len(mp.solutions) == 2
        best = mp.best
        assert rotation_angle_deg(best.R.T @ R) < 1e-4
        assert np.allclose(best.tvec, t, atol=1e-4)
        assert best.reproj_px < 1e-6
        # the other planar solution is a genuinely different orientation
        assert rotation_angle_deg(mp.solutions[1].R.T @ R) > 5

    def test_ambiguity_grows_with_noise_and_small_size(self):
        rng = np.random.default_rng(1)
        obj = marker_object_points(9.0)
        R, t = look(190.0, 10.0, 0.0, (0.0, 0.0, 0.0))
        img = project(obj @ R.T + t) + rng.normal(0, 0.3, (4, 2))
        assert estimate_marker_pose(30, img, 9.0, K_REF).error_ratio > 0.4  # measured: 0.77

    def test_reprojection_error_is_opencvs(self):
        """Each solution's RMS reprojection error against cv2.projectPoints, small and large rotations."""
        import cv2

        rng = np.random.default_rng(3)
        obj = marker_object_points(9.0)
        for az in (0.0, 25.0, 170.0):
            R, t = look(150.0, az, 35.0, (0.0, 0.0, 0.0))
            img = project(obj @ R.T + t) + rng.normal(0, 0.5, (4, 2))
            for sol in estimate_marker_pose(30, img, 9.0, K_REF).solutions:
                proj = cv2.projectPoints(obj, sol.rvec, sol.tvec, K_REF, None)[0].reshape(4, 2)
                want = np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1)))
                assert sol.reproj_px == pytest.approx(want, rel=1e-10, abs=1e-12)


class TestJointEstimator:
    @pytest.mark.parametrize("axis,hinge", [((0, 1, 0), (8, 0, -3)), ((0, 0, 1), (9, 0, 0)), ((1, 0, 0), (8, 0, -3))])
    @pytest.mark.parametrize("angle", [-40.0, -12.5, 0.0, 7.0, 40.0])
    def test_exact_projection(self, axis, hinge, angle):
        spacing = 18.0 if axis == (0, 0, 1) else 16.0
        dets = synthetic_pair(angle, axis, hinge, spacing_mm=spacing)
        est = JointEstimator(JointModel(axis=axis), K_REF).estimate(dets)
        assert est.status == Status.OK
        assert est.angle_deg == pytest.approx(angle, abs=1e-4)
        assert est.swing_deg < 1e-3
        assert est.reproj_px < 1e-4

    def test_zero_offset_removed(self):
        zero = axis_angle_matrix(np.array([0.3, -0.2, 1.0]), math.radians(2.5))
        dets = synthetic_pair(15.0, zero_R=zero)
        model = JointModel().with_zero(zero, 0.0, 1)
        assert JointEstimator(model, K_REF).estimate(dets).angle_deg == pytest.approx(15.0, abs=1e-4)
        # without the zero the hinge model does not fit: the misfit shows in the reprojection error
        wrong = JointEstimator(JointModel(), K_REF).estimate(dets)
        assert wrong.reproj_px > 0.3  # measured: 0.64 px
        # and no angle is given for it (measured: the two hinge solutions fit alike, ambiguous)
        assert wrong.status == Status.AMBIGUOUS and not wrong.has_angle and math.isnan(wrong.angle_deg)

    def test_noise_accuracy_and_uncertainty(self):
        rng = np.random.default_rng(7)
        errs, sig = [], []
        for _ in range(60):
            a = rng.uniform(-40, 40)
            dets = synthetic_pair(a, noise_px=0.03, rng=rng, azimuth_deg=rng.uniform(0, 360),
                                  oblique_deg=rng.uniform(15, 30), distance_mm=rng.uniform(105, 135))
            est = JointEstimator(JointModel(), K_REF).estimate(dets)
            assert est.has_angle
            errs.append(est.angle_deg - a)
            sig.append(est.sigma_deg)
        rms = math.sqrt(np.mean(np.square(errs)))
        assert rms < 0.25  # measured: 0.123 deg
        # the reported uncertainty is of the right size (within a factor of two of the actual error)
        assert 0.5 < rms / math.sqrt(np.mean(np.square(sig))) < 2.0

    def test_hinge_fit_needs_no_polished_marker_poses(self, monkeypatch):
        """The hinge fit starts from the markers' raw planar (IPPE) solutions: over noisy views, frontal ones
        (the two planar solutions close) included, it finds the fit it finds from solutions polished per marker
        by OpenCV's Levenberg-Marquardt: as good a reprojection error, the same status, uncertainty and
        ambiguity, and the angle within a twentieth of its uncertainty (measured: 0.04 in a frontal view with
        0.3 px noise, where the valley is flat; 1e-3 of it or less in the rest)."""
        from jointvision.joint import estimator as estimator_module

        rng = np.random.default_rng(11)
        views = [dict(angle_deg=rng.uniform(-40, 40), noise_px=rng.choice([0.05, 0.3]), azimuth_deg=rng.uniform(0, 360),
                      oblique_deg=rng.uniform(0, 45), distance_mm=rng.uniform(100, 200)) for _ in range(40)]
        raw = estimator_module.estimate_marker_pose
        runs = {}
        for polished in (False, True):
            if polished:
                monkeypatch.setattr(estimator_module, "estimate_marker_pose", lambda *a: raw(*a[:4], refine=True))
            est = JointEstimator(JointModel(), K_REF)
            runs[polished] = [est.estimate(synthetic_pair(rng=np.random.default_rng(i), **v))
                              for i, v in enumerate(views)]
        n_ambiguous = 0
        for a, b in zip(runs[False], runs[True], strict=True):
            assert a.status == b.status
            assert a.reproj_px <= b.reproj_px * (1 + 1e-4)
            assert a.sigma_deg == pytest.approx(b.sigma_deg, rel=5e-2)  # measured: 2 % in the frontal view
            if b.status == Status.AMBIGUOUS:
                # both without an angle; the alternative's own flat valley moves its probability (0.36 / 0.50)
                n_ambiguous += 1
                assert math.isnan(a.angle_deg) and math.isnan(b.angle_deg) and a.ambiguity > 0.01
            else:
                assert a.has_angle and b.has_angle
                assert abs(a.angle_deg - b.angle_deg) <= 0.05 * b.sigma_deg
                assert a.ambiguity == pytest.approx(b.ambiguity, abs=1e-6)  # measured: 2e-9
        assert 0 < n_ambiguous < 10  # both cases seen: measured 5 of the 40 views ambiguous

    def test_uncertainty_from_the_edge_fits(self):
        # with each marker's corner uncertainty from its edge fits, sigma_deg pools it with the residual's
        # estimate and follows it; without it (other refinements), the residual with its floor as before
        from dataclasses import replace

        dets = synthetic_pair(12.0, noise_px=0.01, rng=np.random.default_rng(3))
        est = JointEstimator(JointModel(), K_REF)
        plain = est.estimate(dets).sigma_deg
        small = est.estimate([replace(d, corner_sigma_px=0.01) for d in dets]).sigma_deg
        large = est.estimate([replace(d, corner_sigma_px=0.1) for d in dets]).sigma_deg
        assert small < plain  # the floor (0.05 px) no longer dominates
        assert large / small > 3.0  # the edge fits' uncertainty carries through
        s = est.settings
        dof = 16 - 10  # 16 corner coordinates, 10 parameters of the rotation-only hinge model
        r2 = s.residual_scale**2 * (est.estimate(dets).reproj_px**2 * 8 / dof)

        def pooled(corner_px):
            return (dof * r2 + s.edge_dof * s.edge_scale**2 * corner_px**2) / (dof + s.edge_dof)

        assert large / plain == pytest.approx(math.sqrt(pooled(0.1)) / s.corner_sigma_floor_px, rel=1e-6)
        assert large / small == pytest.approx(math.sqrt(pooled(0.1) / pooled(0.01)), rel=1e-6)

    def test_ambiguity_weighs_the_rival_with_the_claimed_corner_noise(self):
        """The rival pose pairing is weighed with the corner noise that sigma_deg states, not with the best fit's
        residual alone: on real images the edge fits' noise is several times the residual (the poses absorb
        much of it), and a rival that only the too small residual rules out is flagged. Where the corners carry
        no noise of their own, the residual with its floor, as before."""
        from dataclasses import replace

        dets = synthetic_pair(5.0, noise_px=0.02, rng=np.random.default_rng(4), distance_mm=190, oblique_deg=6,
                              azimuth_deg=30)
        est = JointEstimator(JointModel(), K_REF)
        plain = est.estimate(dets)
        claimed = {c: est.estimate([replace(d, corner_sigma_px=c) for d in dets]) for c in (0.1, 0.2)}
        assert plain.status == Status.OK and 0 < plain.ambiguity < 1e-5  # measured 1.0e-7
        s = est.settings
        dof = 16 - 10
        r2 = s.residual_scale**2 * plain.reproj_px**2 * 8 / dof

        def logit(p):
            return math.log((1 - p) / p)

        def pooled(corner_px):
            return max((dof * r2 + s.edge_dof * s.edge_scale**2 * corner_px**2) / (dof + s.edge_dof),
                       s.corner_sigma_floor_px**2)

        # the log-odds of the rival scale with 1 / the variance weighing it (delta / (2 sigma^2))
        assert logit(claimed[0.1].ambiguity) / logit(plain.ambiguity) == pytest.approx(
            s.corner_sigma_floor_px**2 / pooled(0.1), rel=1e-3)
        assert logit(claimed[0.2].ambiguity) / logit(claimed[0.1].ambiguity) == pytest.approx(
            pooled(0.1) / pooled(0.2), rel=1e-3)
        # decisive with 0.1 px of corner noise (measured p 0.0065), not with 0.2 (0.20)
        assert claimed[0.1].status == Status.OK and claimed[0.2].status == Status.AMBIGUOUS
        assert not claimed[0.2].has_angle and claimed[0.1].angle_deg == pytest.approx(plain.angle_deg, abs=1e-9)

    def test_blur_bias_in_sigma(self):
        # a blurred marker's corners carry a systematic error of blur_bias_px * blur^2 px, in quadrature
        from dataclasses import replace

        dets = synthetic_pair(12.0, noise_px=0.01, rng=np.random.default_rng(3))
        est = JointEstimator(JointModel(), K_REF)
        s = est.settings
        sharp = est.estimate([replace(d, corner_sigma_px=0.02, blur_px=0.0) for d in dets])
        blurred = est.estimate([replace(d, corner_sigma_px=0.02, blur_px=5.0) for d in dets])
        dof = 16 - 10
        var0 = (dof * s.residual_scale**2 * sharp.reproj_px**2 * 8 / dof + s.edge_dof * s.edge_scale**2 * 0.02**2) / (
            dof + s.edge_dof)
        expected = math.sqrt(var0 + (s.blur_bias_px * 25.0) ** 2) / math.sqrt(var0)
        assert blurred.sigma_deg / sharp.sigma_deg == pytest.approx(expected, rel=1e-6)
        assert blurred.angle_deg == sharp.angle_deg  # the weights of the fit do not change

    def test_no_flips_where_naive_flips(self):
        """Small, noisy, nearly frontal markers: per-marker choice flips; the joint estimate does not."""
        rng = np.random.default_rng(11)
        naive_big, joint_big, n_ambiguous = 0, 0, 0
        for _ in range(80):
            a = rng.uniform(-40, 40)
            dets = synthetic_pair(a, noise_px=0.25, rng=rng, distance_mm=rng.uniform(160, 200),
                                  oblique_deg=rng.uniform(5, 20), azimuth_deg=rng.uniform(0, 360))
            naive = JointEstimator(JointModel(), K_REF, EstimatorSettings(constrained=False)).estimate(dets)
            est = JointEstimator(JointModel(), K_REF).estimate(dets)
            naive_big += abs(naive.angle_deg - a) > 20
            if est.status == Status.AMBIGUOUS:
                n_ambiguous += 1
                assert math.isnan(est.angle_deg)
            else:
                joint_big += abs(est.angle_deg - a) > 20
                # what remains is noise, of the size the estimate reports
                assert abs(est.angle_deg - a) < 7 * est.sigma_deg
        assert naive_big >= 3
        assert joint_big == 0
        assert n_ambiguous < 25

    def test_sequence_prior_resolves_ambiguity(self):
        rng = np.random.default_rng(5)
        settings = EstimatorSettings()
        single_amb, seq_amb, seq_wrong = 0, 0, 0
        est_seq = JointEstimator(JointModel(), K_REF, settings)
        for k in range(120):
            a = 20 * math.sin(k / 15)
            dets = synthetic_pair(a, noise_px=0.3, rng=rng, distance_mm=190, oblique_deg=8, azimuth_deg=70)
            single_amb += JointEstimator(JointModel(), K_REF).estimate(dets).status == Status.AMBIGUOUS
            e = est_seq.estimate(dets, t_s=k / 30)
            seq_amb += e.status == Status.AMBIGUOUS
            seq_wrong += e.has_angle and abs(e.angle_deg - a) > 20
        assert seq_wrong == 0
        assert seq_amb <= single_amb

    def test_views_without_time_stamps_are_independent(self):
        # an estimator reused for single views (no t_s) judges each as a fresh one would: no prior from the last
        rng = np.random.default_rng(5)
        reused = JointEstimator(JointModel(), K_REF)
        differ = 0
        for _ in range(40):
            dets = synthetic_pair(rng.uniform(-30, 30), noise_px=0.3, rng=rng, distance_mm=190, oblique_deg=8,
                                  azimuth_deg=70)
            fresh, again = JointEstimator(JointModel(), K_REF).estimate(dets), reused.estimate(dets)
            differ += (fresh.status, fresh.ambiguity) != (again.status, again.ambiguity)
        assert differ == 0

    def test_missing_markers(self):
        dets = synthetic_pair(10.0)
        est = JointEstimator(JointModel(), K_REF)
        assert est.estimate([dets[1]]).status == Status.MISSING_PROXIMAL
        assert est.estimate([dets[0]]).status == Status.MISSING_DISTAL
        assert est.estimate([]).status == Status.MISSING_BOTH
        assert not est.estimate([]).has_angle

    def test_hidden_proximal_is_held(self):
        est = JointEstimator(JointModel(), K_REF, EstimatorSettings(hold_s=1.0))
        assert est.estimate(synthetic_pair(5.0), t_s=0.0).status == Status.OK
        e = est.estimate([synthetic_pair(12.0)[1]], t_s=0.5)
        assert e.status == Status.HELD_PROXIMAL
        assert e.angle_deg == pytest.approx(12.0, abs=1e-3)
        # too long hidden: no angle
        assert est.estimate([synthetic_pair(12.0)[1]], t_s=1.6).status == Status.MISSING_PROXIMAL

    def test_limits(self):
        est = JointEstimator(JointModel(limits_deg=(-30.0, 30.0)), K_REF).estimate(synthetic_pair(35.0))
        assert est.status == Status.OUT_OF_LIMITS
        assert est.angle_deg == pytest.approx(35.0, abs=1e-3)


class TestJointModel:
    def test_file_round_trip(self, tmp_path):
        m = JointModel(dictionary="DICT_ARUCO_ORIGINAL", proximal_id=860, distal_id=759, marker_mm=14.5,
                       axis=(0.0, 0.0, 1.0)).with_zero(axis_angle_matrix(np.array([1.0, 2, 3]), 0.03), 0.12, 40)
        save_joint(m, tmp_path / "j.toml")
        back = load_joint(tmp_path / "j.toml")
        assert back == m

    @pytest.mark.parametrize("kwargs", [dict(proximal_id=3, distal_id=3), dict(marker_mm=-1.0),
                                        dict(axis=(0.0, 0.0, 0.0)), dict(limits_deg=(10.0, -10.0))])
    def test_invalid(self, kwargs):
        with pytest.raises(ConfigError):
            JointModel(**kwargs)

    def test_malformed_file(self, tmp_path):
        p = tmp_path / "bad.toml"
        p.write_text("proximal_id = [\n")
        with pytest.raises(ConfigError, match="not valid TOML"):
            load_joint(p)
        p.write_text('axis = "sideways"\n[zero]\nrotvec_deg = [0.0, 0.0, 0.0]\n')
        with pytest.raises(ConfigError, match="field 'axis'"):
            load_joint(p)
        with pytest.raises(ConfigError, match="does not exist"):
            load_joint(tmp_path / "none.toml")


#: a pin joint: hinge point, distal position at 0 deg and axis (mm, proximal frame)
PIN_P, PIN_REST, PIN_AXIS = np.array([8.0, 0.0, -3.0]), np.array([16.0, 0.2, 0.1]), np.array([0.0, 1.0, 0.0])


def _pin_positions(angles_deg: np.ndarray) -> np.ndarray:
    """The distal positions of that pin joint at ``angles_deg``."""
    return np.array([PIN_P + axis_angle_matrix(PIN_AXIS, math.radians(t)) @ (PIN_REST - PIN_P) for t in angles_deg])


class TestFitHinge:
    def test_recovers_pin(self):
        rng = np.random.default_rng(0)
        angles = rng.uniform(-40, 40, 30)
        pos = _pin_positions(angles)
        res = fit_hinge(angles, pos + rng.normal(0, 0.005, pos.shape), PIN_AXIS)
        assert np.allclose(res.rest_offset_mm, PIN_REST, atol=0.006)  # measured: 0.0030 mm
        # p is returned in the plane through r perpendicular to the axis
        assert np.allclose(res.hinge_point_mm, [8.0, 0.2, -3.0], atol=0.004)  # measured: 0.0018 mm
        assert res.rms_mm < 0.016  # measured: 0.0081 mm

    def test_not_a_pin(self):
        angles = np.linspace(-40, 40, 20)
        pos = np.array([[16.0 + 0.02 * t, 0.0, 0.01 * t * t] for t in angles])  # sliding, not turning
        res = fit_hinge(angles, pos, np.array([0.0, 1.0, 0.0]))
        assert res.rms_mm > 0.25 and res.unexplained_mm > 0.25 and not res.accepted

    @pytest.mark.parametrize("seed", range(8))
    def test_noise_told_from_misfit(self, seed):
        """Depth-dominated noise (0.14 mm along z) alone: the frame-to-frame noise is the misfit and the pin is
        kept although the misfit exceeds 0.1 mm; a slide along the axis (0.005 mm/deg, 0.115 mm RMS over the
        angles) under the same noise, or three times the noise (too much to tell), is refused."""
        rng = np.random.default_rng(seed)
        a = PIN_AXIS
        angles = rng.uniform(-40, 40, 40)
        pos = _pin_positions(angles)
        noise = rng.normal(0, 1, pos.shape) * np.array([0.03, 0.03, 0.14])
        res = fit_hinge(angles, pos + noise, a)
        true_mm = math.sqrt(np.mean(np.sum(noise**2, axis=1)))
        assert abs(res.noise_mm / true_mm - 1) < 0.3  # measured -25 % to +8 % over these seeds
        assert res.accepted and res.unexplained_mm < 0.09  # measured 0.044-0.085 mm
        slid = fit_hinge(angles, pos + noise + np.outer(0.005 * angles, a), a)
        assert not slid.accepted and abs(slid.noise_mm / true_mm - 1) < 0.3
        assert not fit_hinge(angles, pos + 3 * noise, a).accepted  # unexplained bound 0.13-0.26 mm

    def test_needs_motion(self):
        with pytest.raises(MeasurementError, match="moved over only"):
            fit_hinge(np.array([0.0, 2.0, 4.0]), np.zeros((3, 3)), np.array([0.0, 1.0, 0.0]))
        with pytest.raises(MeasurementError, match="several angles"):
            fit_hinge(np.array([0.0]), np.zeros((1, 3)), np.array([0.0, 1.0, 0.0]))


class TestPinnedModel:
    PINNED = JointModel(rest_offset_mm=(16.0, 0.0, 0.0), hinge_point_mm=(8.0, 0.0, -3.0))

    @pytest.mark.parametrize("angle", [-35.0, 0.0, 22.0])
    def test_exact(self, angle):
        est = JointEstimator(self.PINNED, K_REF).estimate(synthetic_pair(angle))
        assert est.status == Status.OK
        assert est.angle_deg == pytest.approx(angle, abs=1e-4)
        assert np.allclose(est.cam_T_dist[:3, 3], synthetic_cam_t_dist(angle), atol=1e-3)

    def test_more_precise_where_a_marker_is_face_on(self):
        """Camera tilted about the hinge axis: at 22 deg the distal marker faces the camera."""
        rng = np.random.default_rng(4)
        e_rot, e_pin = [], []
        for _ in range(40):
            dets = synthetic_pair(22.0, noise_px=0.03, rng=rng, oblique_deg=22.0, azimuth_deg=0.0)
            e_rot.append(JointEstimator(JointModel(), K_REF).estimate(dets).angle_deg - 22.0)
            e_pin.append(JointEstimator(self.PINNED, K_REF).estimate(dets).angle_deg - 22.0)
        rms_rot, rms_pin = np.sqrt(np.mean(np.square(e_rot))), np.sqrt(np.mean(np.square(e_pin)))
        assert rms_pin < 0.45 * rms_rot  # measured: 0.21x

    def test_fallback_corners_weighted_down(self):
        """A marker whose corners carry no uncertainty of their own (the edge model did not fit it) beside one
        whose do: its corners count as fallback_sigma_px in the fit and in sigma_deg, not as the other's."""
        from dataclasses import replace

        from jointvision.markers.detect import QUALITY_FALLBACK

        def fallback(d, corners):
            return replace(d, corners_px=corners, corners_ideal_px=corners, quality=QUALITY_FALLBACK)

        same = EstimatorSettings(fallback_sigma_px=1e-9)  # weighted as the refined corners
        rng = np.random.default_rng(5)
        e_same, e_w = [], []
        for _ in range(30):
            prox, dist = synthetic_pair(22.0, noise_px=0.02, rng=rng)
            bad = dist.corners_ideal_px + rng.normal(0, 0.3, (4, 2))
            pair = [replace(prox, corner_sigma_px=0.02), fallback(dist, bad)]
            e_same.append(JointEstimator(self.PINNED, K_REF, same).estimate(pair).angle_deg - 22.0)
            e_w.append(JointEstimator(self.PINNED, K_REF).estimate(pair).angle_deg - 22.0)
        assert np.sqrt(np.mean(np.square(e_w))) < 0.9 * np.sqrt(np.mean(np.square(e_same)))
        # corners off consistently (those of the distal marker at 22.5 deg): no residual shows it, sigma_deg
        # counts the fallback's noise all the same
        off = synthetic_pair(22.5)[1]
        pair = [replace(synthetic_pair(22.0)[0], corner_sigma_px=0.02), fallback(off, off.corners_ideal_px)]
        plain = JointEstimator(JointModel(), K_REF, same).estimate(pair)
        est = JointEstimator(JointModel(), K_REF).estimate(pair)
        assert est.angle_deg == pytest.approx(22.5, abs=1e-6)  # measured: 2e-12 off
        assert est.sigma_deg > 5.0 * plain.sigma_deg and est.sigma_deg > 0.5  # measured: 10x, 1.03 deg

    def test_held_proximal(self):
        est = JointEstimator(self.PINNED, K_REF)
        est.estimate(synthetic_pair(0.0), t_s=0.0)
        e = est.estimate([synthetic_pair(-18.0)[1]], t_s=0.3)
        assert e.status == Status.HELD_PROXIMAL
        assert e.angle_deg == pytest.approx(-18.0, abs=1e-3)

    def test_new_zero_drops_hinge(self):
        m = self.PINNED.with_zero(np.eye(3), 0.1, 10, np.array([16.0, 0.0, 0.0]))
        assert m.hinge_point_mm is None and m.rest_offset_mm == (16.0, 0.0, 0.0)


def test_platform_in_the_joint_file(tmp_path):
    m = JointModel(marker_mm=14.5, platform_mm=18.5)
    assert m.platform_margin == pytest.approx(2.0 / 14.5)
    assert JointModel().platform_margin == pytest.approx(1.0 / 9.0)  # 9 mm on 11 mm, as 'markers' prints them
    save_joint(m, tmp_path / "j.toml")
    assert load_joint(tmp_path / "j.toml").platform_mm == 18.5
    with pytest.raises(ConfigError):
        JointModel(marker_mm=9.0, platform_mm=8.0)
