"""'jointvision plan': the predicted precision against the tracker's own on rendered frames, the face-on warning,
the outputs and bad input."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from jointvision.app.plan import COLUMNS, PlanView, marker_view, plan_angles, plan_setup
from jointvision.camera.io import write_opencv_yaml
from jointvision.camera.model import CameraModel
from jointvision.geometry import rotvec_to_matrix
from jointvision.joint.model import JointModel, save_joint
from jointvision.pipeline.track import Tracker
from jointvision.sim.instrument import InstrumentGeometry, look_at, prox_T_dist
from jointvision.sim.render import Imaging, render
from jointvision.sim.scenes import sim_camera

from ..cli.test_bad_input import assert_one_line, run

#: a view from the +x side, 30 deg off the proximal marker's normal: a y bend turns the distal marker face-on
#: near +25 deg (it looks at the markers' centre)
SIDE_VIEW = PlanView(120.0, 30.0, 0.0, 0.0)


class TestPredictedAgainstRendered:
    """The predicted 1-sigma from the hinge fit's (J^T J)^-1 against the empirical std of the tracker's angle on
    rendered frames (near scene, 640x480, supersample 2), with the corner noise measured on the same frames.

    Measured (20 frames an angle): empirical / predicted 0.42 at -30 deg, 0.58 at 0 deg, 0.42 at 25 deg (face
    on); the corners' errors come from whole edge lines and are correlated, which the independent-corner model
    does not know: it is conservative by about 2x. Propagating the frames' own corner covariance through the
    same Jacobian gives the empirical std exactly at -30 and 0 deg."""

    def test_std_of_rendered_frames(self):
        cam, geom, model = sim_camera(), InstrumentGeometry(), JointModel()
        cam_T_prox = look_at(SIDE_VIEW.distance_mm, SIDE_VIEW.oblique_deg, SIDE_VIEW.azimuth_deg, 0.0,
                             (geom.spacing_mm / 2, 0.0, 0.0))
        imaging = Imaging(blur_px=0.6, noise_sigma=2.0, supersample=2)
        stds, predicted = [], []
        for angle in (-30.0, 0.0, 25.0):
            rng = np.random.default_rng(1)
            tracker = Tracker(model, cam, watch_axis=False)
            angles, corners = [], []
            for _ in range(12):
                est = tracker.process(render(cam, geom, cam_T_prox, angle, imaging, rng).image, None)
                assert est.has_angle
                dets = {d.marker_id: d for d in est.detections}
                angles.append(est.angle_deg)
                corners.append(np.concatenate([dets[i].corners_ideal_px for i in (30, 42)]).ravel())
            corner_sigma = float(np.sqrt(np.mean(np.var(np.array(corners), axis=0, ddof=1))))
            row = plan_angles(cam, model, geom, cam_T_prox, [angle], corner_sigma).rows[0]
            stds.append(float(np.std(angles, ddof=1)))
            predicted.append(row.sigma_rotation_only_deg)
        ratio = np.array(stds) / np.array(predicted)
        assert np.all((ratio > 0.2) & (ratio < 1.2)), (stds, predicted)
        # the face-on angle is the worst, measured and predicted alike
        assert stds[2] > 3 * max(stds[:2]) and predicted[2] > 3 * max(predicted[:2])


class TestPlanAngles:
    def test_independent_finite_difference(self):
        """The rotation-only sigma against a finite-difference Jacobian of the corners (10 parameters:
        proximal rotation and position, angle, distal position) built from the camera's projection alone."""
        cam, geom, model = sim_camera(), InstrumentGeometry(), JointModel()
        cam_T_prox = look_at(120.0, 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
        angle = 10.0
        s = 9.0 / 2
        obj = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], float)
        K = cam.K

        def pinhole(pts):
            return (pts[:, :2] / pts[:, 2:]) * [K[0, 0], K[1, 1]] + K[:2, 2]

        def corners(x):
            Rp = rotvec_to_matrix(x[0:3]) @ cam_T_prox[:3, :3]
            tp = cam_T_prox[:3, 3] + x[3:6]
            Rd = Rp @ rotvec_to_matrix(np.array([0.0, 1.0, 0.0]) * math.radians(angle + x[6]))
            td = (cam_T_prox @ prox_T_dist(geom, angle))[:3, 3] + x[7:10]
            return np.concatenate([pinhole(obj @ Rp.T + tp), pinhole(obj @ Rd.T + td)]).ravel()

        h = 1e-6
        J = np.array([(corners(np.eye(10)[k] * h) - corners(-np.eye(10)[k] * h)) / (2 * h) for k in range(10)]).T
        expected = 0.05 * math.sqrt(np.linalg.inv(J.T @ J)[6, 6])  # deg: x[6] is in deg
        row = plan_angles(cam, model, geom, cam_T_prox, [angle], 0.05).rows[0]
        assert row.sigma_rotation_only_deg == pytest.approx(expected, rel=1e-3)
        assert row.sigma_deg == row.sigma_rotation_only_deg  # no hinge point in the model
        assert row.sigma_pinned_deg < row.sigma_rotation_only_deg

    def test_marker_view(self):
        cam = sim_camera()
        face_on = np.eye(4)
        face_on[:3, :3] = np.diag([1.0, -1.0, -1.0])  # marker facing the camera
        face_on[:3, 3] = (0.0, 0.0, 120.0)
        v = marker_view(cam, face_on, 9.0)
        assert v.visible and v.view_tilt_deg == pytest.approx(0.0, abs=1e-6)
        assert v.side_px == pytest.approx(748.0 * 9.0 / 120.0, rel=0.02)
        far = face_on.copy()
        far[2, 3] = 1000.0
        assert "too small" in marker_view(cam, far, 9.0).hidden_reason
        away = face_on.copy()
        away[:3, :3] = np.eye(3)
        assert "turned away" in marker_view(cam, away, 9.0).hidden_reason
        aside = face_on.copy()
        aside[0, 3] = 60.0
        assert "out of view" in marker_view(cam, aside, 9.0).hidden_reason


class TestPlanSetup:
    def test_face_on_distal_flagged(self):
        """Out-of-plane (y) bend: the worst angle is where the distal marker faces the camera, it is warned of as
        such, and the hinge point's constraint makes it several times better."""
        res = plan_setup(axis="y", view=SIDE_VIEW, step_deg=1.0)
        plan = res.plan
        worst = plan.worst
        assert worst.distal.view_tilt_deg < 5.0
        assert 20.0 <= worst.angle_deg <= 30.0
        assert "face-on" in worst.warning
        face = [g for g in plan.warning_groups() if "face-on" in g[2]]  # one run of angles, around the worst
        assert len(face) == 1 and face[0][0] < worst.angle_deg < face[0][1]
        assert worst.sigma_deg > 2 * plan.warn_deg  # twice the median by default
        assert worst.sigma_pinned_deg < worst.sigma_rotation_only_deg / 3
        # angles away from face-on are not warned of unless a marker is hidden
        quiet = [r for r in plan.rows if r.visible and r.distal.view_tilt_deg > 40.0]
        assert quiet and not any(r.warning for r in quiet)
        assert "simulator" in res.camera_note

    def test_in_plane_bend_even(self):
        """A z bend turns the distal marker in its own plane: the sigma hardly changes over the range."""
        plan = plan_setup(axis="z", step_deg=10.0).plan
        s = plan.sigmas()
        assert np.isfinite(s).all() and s.max() < 1.3 * s.min()
        assert not plan.warnings

    def test_joint_file_with_hinge_uses_pinned(self, tmp_path):
        geom = InstrumentGeometry()
        model = JointModel(limits_deg=(-30.0, 30.0)).with_zero(np.eye(3), 0.01, 10, np.array([16.0, 0.0, 0.0]))
        model = model.with_hinge(np.array(geom.hinge_point_mm), np.array([16.0, 0.0, 0.0]), 0.01)
        save_joint(model, tmp_path / "joint.toml")
        res = plan_setup(joint_path=tmp_path / "joint.toml", view=SIDE_VIEW, step_deg=5.0)
        assert res.plan.pinned
        angles = [r.angle_deg for r in res.plan.rows]
        assert angles[0] == -30.0 and angles[-1] == 30.0  # the joint's limits
        assert all(r.sigma_deg == r.sigma_pinned_deg for r in res.plan.rows if r.visible)


class TestCommand:
    def test_outputs(self, capsys, tmp_path):
        cam = CameraModel(sim_camera().K, np.zeros(5), 640, 480)
        write_opencv_yaml(cam, tmp_path / "camera.yaml")
        out, plot = tmp_path / "plan.csv", tmp_path / "plan.png"
        args = ["plan", "--camera", tmp_path / "camera.yaml", "--axis", "y", "--oblique-deg", "30", "--azimuth-deg",
                "0", "--step-deg", "5", "--out", out, "--plot", plot]
        code, stdout, stderr = run(capsys, *args)
        assert code == 0, stderr
        assert "sigma median" in stdout and "worst" in stdout
        assert "angle_deg" not in stdout and len(stdout.splitlines()) < 8  # the table is in the CSV, not printed
        assert "face-on" in stderr
        with out.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert tuple(rows[0]) == COLUMNS
        assert len(rows) == 25 and rows[0]["angle_deg"] == "-60"
        assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        code, _, stderr = run(capsys, *args)  # the outputs exist now
        assert_one_line(code, stderr, "--overwrite")

    @pytest.mark.parametrize("args,message", [
        (["--camera", "{tmp}/missing.yaml"], "does not exist"),
        (["--hinge-mm", "1,2"], "--hinge-mm"),
        (["--step-deg", "abc"], "step-deg"),
        (["--step-deg", "0"], "--step-deg"),
        (["--from-deg", "20", "--to-deg", "10"], "increasing"),
        (["--oblique-deg", "95"], "--oblique-deg"),
        (["--corner-sigma-px", "-1"], "--corner-sigma-px"),
        (["--axis", "sideways"], "axis"),
        (["--distance-mm", "5"], "no angle"),
        (["--distance-mm", "3000"], "too small"),
        (["--plot", "{tmp}/plan.txt"], ".png"),
        (["--out", "{tmp}/joint.toml", "--joint", "{tmp}/joint.toml"], "one of the inputs"),
    ])
    def test_bad_input(self, capsys, tmp_path, args, message):
        save_joint(JointModel(), tmp_path / "joint.toml")
        code, _, stderr = run(capsys, "plan", *[a.format(tmp=tmp_path) for a in args])
        assert_one_line(code, stderr, message)
