"""zero, hinge and track on an instrument whose proximal marker is glued off square (hinge axis tilted 3 deg)."""

import csv
import math

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from jointvision.camera.io import write_opencv_yaml
from jointvision.cli import app
from jointvision.joint import JointModel, load_joint
from jointvision.pipeline.setup import measure_zero_offset
from jointvision.pipeline.track import Tracker, track
from jointvision.sim.motion import Motion
from jointvision.sim.scenes import SCENES, instrument, sequence, sim_camera, with_imaging
from jointvision.sim.source import SimSource

runner = CliRunner()
TILT = instrument("y", axis_tilt_deg=3.0, axis_tilt_direction_deg=70.0)
FAST = with_imaging(SCENES["near"], supersample=3)
#: a smooth -40..40 deg motion of 45 frames
MOTION = Motion(kind="smooth", duration_s=1.5, period_s=1.5)


@pytest.fixture(scope="module")
def tilted(tmp_path_factory):
    root = tmp_path_factory.mktemp("tilted")
    write_opencv_yaml(sim_camera(), root / "camera.yaml")
    parts = {
        "zero": Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=4),
        "sweep": Motion(kind="sweep", amplitude_deg=40.0, step_deg=10.0, frames_per_angle=1),
        "move": MOTION,
    }
    truths = []
    for k, (name, motion) in enumerate(parts.items()):
        (root / name).mkdir()
        for i, (_, f) in enumerate(sequence(motion, "y", FAST, seed=k, geometry=TILT)):
            cv2.imwrite(str(root / name / f"{i:03d}.png"), f.image)
            if name == "move":
                truths.append(f.angle_deg)
    return root, np.array(truths)


def _angles(path):
    with open(path, newline="") as fh:
        return np.array([float(r["angle_deg"]) if r["angle_deg"] else math.nan for r in csv.DictReader(fh)])


def test_track_warns_then_hinge_calibrates(tilted, tmp_path):
    root, truths = tilted
    cam, joint = str(root / "camera.yaml"), tmp_path / "joint.toml"
    assert runner.invoke(app, ["zero", str(root / "zero"), "--camera", cam, "--out", str(joint)]).exit_code == 0
    r = runner.invoke(app, ["track", str(root / "move"), "--camera", cam, "--joint", str(joint), "--out",
                            str(tmp_path / "before.csv")])
    assert r.exit_code == 0, r.output
    assert r.output.count("warning: the hinge axis looks tilted about 3") == 1, r.output
    assert "jointvision hinge" in r.output
    before = _angles(tmp_path / "before.csv") - truths

    r = runner.invoke(app, ["hinge", str(root / "sweep"), "--camera", cam, "--joint", str(joint)])
    assert r.exit_code == 0, r.output
    assert "from the nominal y" in r.output and "hinge point" in r.output
    model = load_joint(joint)
    assert model.axis == (0.0, 1.0, 0.0)
    err = math.degrees(math.acos(np.clip(np.dot(model.angle_axis, TILT.true_axis), -1, 1)))
    assert err < 0.4  # measured 0.19 deg (9 frames from one view)
    assert model.calibrated_axis_sigma_deg < 0.15 and model.hinge_point_mm is not None

    r = runner.invoke(app, ["track", str(root / "move"), "--camera", cam, "--joint", str(joint), "--out",
                            str(tmp_path / "after.csv")])
    assert r.exit_code == 0, r.output
    assert "looks tilted" not in r.output
    after = _angles(tmp_path / "after.csv") - truths
    rms_before, rms_after = np.sqrt(np.nanmean(before**2)), np.sqrt(np.nanmean(after**2))
    assert rms_after < 0.25 and rms_before > 0.4  # measured 0.12 and 0.78 deg
    # a new zero keeps the calibrated axis (and says so), the hinge point goes
    r = runner.invoke(app, ["zero", str(root / "zero"), "--camera", cam, "--joint", str(joint), "--out",
                            str(tmp_path / "rezero.toml")])
    assert r.exit_code == 0 and "calibrated hinge axis" in r.output
    again = load_joint(tmp_path / "rezero.toml")
    assert again.calibrated_axis == model.calibrated_axis and again.hinge_point_mm is None
    # another nominal axis on the command line drops the calibration
    r = runner.invoke(app, ["track", str(root / "move"), "--camera", cam, "--joint", str(joint), "--axis", "z",
                            "--frames", "1"])
    assert r.exit_code == 0 and "calibrated axis" in r.output


def test_hinge_with_small_markers_saves_the_axis_alone(tilted, tmp_path):
    """Far scene (32 px), 18 frames from one view: only 4 of them give the angle well enough to locate the pin,
    too few to tell their noise from a misfit (0.13 mm RMS, unexplained <= 0.12 mm); the pin model is
    refused, the axis direction is still measured and saved."""
    root, _ = tilted
    far = with_imaging(SCENES["far"], supersample=2)
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    for i, (_, f) in enumerate(sequence(Motion(kind="sweep", amplitude_deg=40.0, step_deg=10.0,
                                               frames_per_angle=2), "y", far, seed=5, geometry=TILT)):
        cv2.imwrite(str(sweep / f"{i:03d}.png"), f.image)
    zero = tmp_path / "zero"
    zero.mkdir()
    for i, (_, f) in enumerate(sequence(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=6), "y", far,
                                        seed=6, geometry=TILT)):
        cv2.imwrite(str(zero / f"{i:03d}.png"), f.image)
    cam, joint = str(root / "camera.yaml"), tmp_path / "joint.toml"
    assert runner.invoke(app, ["zero", str(zero), "--camera", cam, "--out", str(joint)]).exit_code == 0
    r = runner.invoke(app, ["hinge", str(sweep), "--camera", cam, "--joint", str(joint)])
    assert r.exit_code == 0, r.output
    assert "no hinge point is saved" in r.output and "from the rotations alone" in r.output
    model = load_joint(joint)
    assert model.hinge_point_mm is None and model.calibrated_axis is not None
    err = math.degrees(math.acos(np.clip(np.dot(model.angle_axis, TILT.true_axis), -1, 1)))
    assert err < 1.3  # measured 0.64 deg (18 frames of 32 px markers from one view)


def test_no_false_alarm_on_the_far_scene():
    """An aligned joint seen with 32 px markers (noisy, JPEG): the misfit is noise, no warning."""
    scene = with_imaging(SCENES["far"], supersample=2)
    zsrc = SimSource(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=8), "y", scene, seed=3)
    tracker = Tracker(JointModel(), zsrc.camera)
    z = measure_zero_offset(zsrc, tracker)
    model = tracker.model.with_zero(z.prox_R_dist, z.spread_deg, z.frames_used, z.rest_offset_mm)
    src = SimSource(Motion(kind="smooth", duration_s=3.0, period_s=1.5), "y", scene, seed=4)
    tr = Tracker(model, src.camera)
    warnings: list[str] = []
    rows = [row for _, _, row in track(src, tr, on_warning=warnings.append)]
    assert len(rows) == 90
    assert tr.monitor is not None and tr.monitor.last_fit is not None  # it did look
    assert warnings == []
