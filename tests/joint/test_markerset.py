"""Marker sets per link: the joint file's further markers, the estimate from every visible marker, learning
their poses."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jointvision.errors import ConfigError, MeasurementError
from jointvision.geometry import make_transform, rotation_angle_deg
from jointvision.joint import JointEstimator, JointModel, Status, load_joint, save_joint
from jointvision.joint.markerset import learn_link_markers
from jointvision.joint.model import LinkMarker

from ..conftest import K_REF, synthetic_markers


def _pose(rotvec_deg, position_mm) -> np.ndarray:
    return make_transform(Rotation.from_rotvec(rotvec_deg, degrees=True).as_matrix(), position_mm)


T31 = _pose([0.0, 25.0, 0.0], [-13.0, 0.5, -1.5])
T43 = _pose([-20.0, 0.0, 5.0], [11.0, 1.0, -2.0])
MARKERS = {30: ("proximal", np.eye(4)), 31: ("proximal", T31), 42: ("distal", np.eye(4)), 43: ("distal", T43)}


def _known(marker_id: int, T: np.ndarray) -> LinkMarker:
    return LinkMarker(marker_id, 9.0, tuple(Rotation.from_matrix(T[:3, :3]).as_rotvec(degrees=True)),
                      tuple(T[:3, 3]))


SETS = JointModel(proximal_markers=(_known(31, T31),), distal_markers=(_known(43, T43),))


class TestJointFile:
    def test_round_trip(self, tmp_path):
        model = JointModel(proximal_markers=(_known(31, T31), LinkMarker(32, 6.0)), distal_markers=(_known(43, T43),))
        save_joint(model, tmp_path / "j.toml")
        back = load_joint(tmp_path / "j.toml")
        assert back == model
        assert back.marker_ids == (30, 31, 32, 42, 43)
        # only markers of known pose are used; the link's first marker is its frame
        ids = [i for i, _, _ in back.link_markers("proximal")]
        assert ids == [30, 31]
        assert np.allclose(back.link_markers("proximal")[1][2], T31, atol=1e-9)
        assert back.role(31) == "proximal 31" and back.role(42) == "distal"

    def test_single_marker_file_unchanged(self, tmp_path):
        save_joint(JointModel(), tmp_path / "j.toml")
        text = (tmp_path / "j.toml").read_text()
        assert "[proximal]" not in text and "markers" not in text.split("# [[proximal.markers]]")[1].split("\n", 2)[2]
        assert not load_joint(tmp_path / "j.toml").has_marker_sets

    @pytest.mark.parametrize("table,message", [
        ("[[proximal.markers]]\nid = 42\n", "used more than once"),
        ("[[distal.markers]]\nid = 43\nrotvec_deg = [0, 0, 0]\n", "both rotvec_deg and position_mm"),
        ("[[distal.markers]]\nid = 43\ncolour = 1\n", "unknown field"),
        ("[[distal.markers]]\nid = -1\n", "id"),
        ("[[distal.markers]]\nid = 43\nmarker_mm = 0\n", "marker_mm"),
        ("[distal]\nmarker = 3\n", "unknown field"),
    ])
    def test_bad_tables(self, tmp_path, table, message):
        path = tmp_path / "j.toml"
        path.write_text("[zero]\nrotvec_deg = [0, 0, 0]\n" + table)
        with pytest.raises(ConfigError, match=message):
            load_joint(path)

    def test_unknown_pose_is_not_used(self):
        with pytest.raises(ConfigError, match="learn-markers"):
            _ = LinkMarker(31).link_T_marker


class TestEstimatorWithMarkerSets:
    @pytest.mark.parametrize("hide", [(), (30,), (31,), (42,), (43,), (30, 43), (31, 42)])
    @pytest.mark.parametrize("angle", [-35.0, 0.0, 20.0])
    def test_exact_with_any_one_marker_of_a_link(self, hide, angle):
        dets = synthetic_markers(angle, MARKERS, hide=hide)
        est = JointEstimator(SETS, K_REF).estimate(dets)
        assert est.status == Status.OK
        # noise-free: measured up to 5.2e-11 deg, 3.5e-12 px
        assert est.angle_deg == pytest.approx(angle, abs=1e-9)
        assert est.reproj_px < 1e-9
        assert sorted(p.marker_id for p in est.poses) == sorted(set(MARKERS) - set(hide))
        assert est.markers_used == tuple(i for i in (30, 31, 42, 43) if i not in hide)

    def test_unrefined_marker_left_out_while_its_link_shows_a_refined_one(self):
        from dataclasses import replace

        rng = np.random.default_rng(2)
        dets = synthetic_markers(15.0, MARKERS)
        # marker 31's corners, not refined by the edge model, are off by a pixel
        dets = [replace(d, corners_ideal_px=d.corners_ideal_px + rng.normal(0, 1.0, (4, 2)), quality="fallback")
                if d.marker_id == 31 else d for d in dets]
        est = JointEstimator(SETS, K_REF).estimate(dets)
        assert est.markers_used == (30, 42, 43)
        assert est.angle_deg == pytest.approx(15.0, abs=1e-9)  # measured 5e-12
        # with the link's other marker hidden, the unrefined one is all there is, and is used
        alone = JointEstimator(SETS, K_REF).estimate([d for d in dets if d.marker_id != 30])
        assert alone.markers_used == (31, 42, 43) and alone.has_angle

    def test_link_wholly_hidden_is_flagged(self):
        est = JointEstimator(SETS, K_REF)
        assert est.estimate(synthetic_markers(10.0, MARKERS, hide=(42, 43))).status == Status.MISSING_DISTAL
        # without a recent proximal pose to hold, a hidden proximal link leaves no angle
        assert est.estimate(synthetic_markers(10.0, MARKERS, hide=(30, 31))).status == Status.MISSING_PROXIMAL

    def test_single_marker_joint_unchanged(self):
        # the further markers hidden, the estimate is the single-marker joint's, bit for bit
        rng = np.random.default_rng(4)
        for _ in range(5):
            dets = synthetic_markers(rng.uniform(-30, 30), MARKERS, noise_px=0.2, rng=rng, hide=(31, 43))
            a = JointEstimator(SETS, K_REF).estimate(dets)
            b = JointEstimator(JointModel(), K_REF).estimate(dets)
            assert a.angle_deg == b.angle_deg and a.sigma_deg == b.sigma_deg and a.status == b.status

    def test_second_marker_steadies_single_frames(self):
        # single frames without a prior, noisy corners: with one marker per link the worst frames are off by
        # degrees; with two per link (not coplanar) they are not, and the RMS error is several times smaller
        rng = np.random.default_rng(5)
        single, sets = [], []
        for _ in range(300):
            a = rng.uniform(-30, 30)
            dets = synthetic_markers(a, MARKERS, oblique_deg=22.0, azimuth_deg=rng.uniform(0, 360), noise_px=0.15,
                                     rng=rng)
            e_sets = JointEstimator(SETS, K_REF).estimate(dets)
            e_one = JointEstimator(SETS, K_REF).estimate([d for d in dets if d.marker_id in (30, 42)])
            sets.append(e_sets.angle_deg - a if e_sets.has_angle else np.nan)
            single.append(e_one.angle_deg - a if e_one.has_angle else np.nan)
        single, sets = np.abs(single), np.abs(sets)
        assert not np.isnan(sets).any()
        assert np.max(sets) < 1.6  # measured 1.21
        assert np.sum(single > 2.0) >= 4  # measured 6, up to 2.9 deg
        assert np.sqrt(np.mean(sets**2)) < 0.6 * np.sqrt(np.nanmean(single**2))  # measured 0.40x

    def test_one_marker_hidden_in_a_sequence(self):
        # the joint swinging +-30 deg, corner noise 0.1 px, the hinge point known; any one marker hidden costs
        # at most about 1.6x the RMS error of all four seen (measured 1.23-1.52x at this view)
        model = SETS.with_hinge(np.array([8.0, 0.0, -3.0]), np.array([16.0, 0.0, 0.0]), 0.0)
        rms = {}
        for hide in [(), (30,), (31,), (42,), (43,)]:
            rng = np.random.default_rng(3)
            est = JointEstimator(model, K_REF)
            errs = []
            for k in range(150):
                t = k / 30
                a = 30 * math.sin(math.pi * t)
                e = est.estimate(synthetic_markers(a, MARKERS, noise_px=0.1, rng=rng, hide=hide), t)
                assert e.has_angle
                errs.append(e.angle_deg - a)
            rms[hide] = math.sqrt(np.mean(np.square(errs)))
        for hide in [(30,), (31,), (42,), (43,)]:
            assert rms[hide] < 1.8 * rms[()], rms


def _calibration_frames(n: int, rng, noise_px: float = 0.1, hide_every=None) -> list:
    frames = []
    for k in range(n):
        hide = hide_every(k) if hide_every else ()
        frames.append(synthetic_markers(rng.uniform(-30, 30), MARKERS, rng.uniform(110, 150), rng.uniform(5, 40),
                                        rng.uniform(0, 360), noise_px=noise_px, rng=rng, hide=hide))
    return frames


class TestLearnLinkMarkers:
    def test_poses_learned(self):
        rng = np.random.default_rng(1)
        model = JointModel(proximal_markers=(LinkMarker(31),), distal_markers=(LinkMarker(43),))
        cal = learn_link_markers(model, K_REF, _calibration_frames(100, rng))
        learned = {m.marker_id: m for m in cal.markers}
        for i, T in ((31, T31), (43, T43)):
            m = learned[i]
            err_deg = rotation_angle_deg(m.link_T_marker[:3, :3].T @ T[:3, :3])
            err_mm = float(np.linalg.norm(m.link_T_marker[:3, 3] - T[:3, 3]))
            assert err_deg < 0.06 and err_mm < 0.02  # measured 0.029 deg, 0.013 mm (marker 31)
            assert err_deg < 4 * m.sigma_deg + 0.01 and err_mm < 4 * m.sigma_mm + 0.005
            assert 0.07 < m.rms_px < 0.15  # the corners' noise, 0.1 px; measured 0.113, 0.114
            assert m.frames == 100
        applied = cal.apply(model)
        assert all(e.known and e.fit_frames == 100 for e in applied.proximal_markers + applied.distal_markers)

    def test_outlier_frames_dropped(self):
        rng = np.random.default_rng(2)
        frames = _calibration_frames(60, rng)
        model = JointModel(proximal_markers=(LinkMarker(31),))
        clean = learn_link_markers(model, K_REF, frames).markers[0]
        for k in range(0, 60, 12):  # five frames with marker 31's corners thrown 6 px off
            for d in frames[k]:
                if d.marker_id == 31:
                    d.corners_ideal_px[:] += rng.normal(0, 6.0, (4, 2))
        cal = learn_link_markers(model, K_REF, frames)
        m = cal.markers[0]
        assert cal.frames_dropped == 5
        assert m.frames == 55
        # as if the five frames had not been there (0.17 deg from the truth, 2.4 sigma, with or without them)
        assert rotation_angle_deg(m.link_T_marker[:3, :3].T @ clean.link_T_marker[:3, :3]) < 0.02  # measured 0.017
        assert np.linalg.norm(m.link_T_marker[:3, 3] - clean.link_T_marker[:3, 3]) < 0.0045  # measured 0.0020
        assert rotation_angle_deg(m.link_T_marker[:3, :3].T @ T31[:3, :3]) < 4 * m.sigma_deg

    def test_known_poses_kept_unless_relearned(self):
        rng = np.random.default_rng(3)
        wrong = _known(31, _pose([0.0, 24.0, 0.0], [-13.0, 0.5, -1.5]))
        model = JointModel(proximal_markers=(wrong,), distal_markers=(LinkMarker(43),))
        frames = _calibration_frames(40, rng)
        cal = learn_link_markers(model, K_REF, frames)
        assert [m.marker_id for m in cal.markers] == [43]
        again = learn_link_markers(model, K_REF, frames, relearn=True)
        m31 = next(m for m in again.markers if m.marker_id == 31)
        assert rotation_angle_deg(m31.link_T_marker[:3, :3].T @ T31[:3, :3]) < 0.11  # measured 0.053

    def test_too_few_frames(self):
        rng = np.random.default_rng(4)
        # marker 43 is seen in 3 frames only
        frames = _calibration_frames(30, rng, hide_every=lambda k: () if k < 3 else (43,))
        model = JointModel(proximal_markers=(LinkMarker(31),), distal_markers=(LinkMarker(43),))
        with pytest.raises(MeasurementError, match=r"43 \(3 frames\) on the distal link"):
            learn_link_markers(model, K_REF, frames)

    def test_nothing_to_learn(self):
        with pytest.raises(MeasurementError, match="no further markers"):
            learn_link_markers(JointModel(), K_REF, [])
        with pytest.raises(MeasurementError, match="--relearn"):
            learn_link_markers(SETS, K_REF, [])
