"""The set-up and the demo: one hinge rule, used by the commands, the demo, the experiments and the benchmarks."""

from __future__ import annotations

import tomllib
from dataclasses import replace

from jointvision.app import demo as demo_app
from jointvision.joint import JointModel, setup
from jointvision.joint.setup import PIN_MAX_RMS_MM
from jointvision.pipeline.setup import calibrate_joint
from jointvision.sim.motion import Motion
from jointvision.sim.source import SimSource


def _sources(scene: str, frames_per_angle: int = 2):
    zero = SimSource(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=8), "y", scene, 0)
    sweep = SimSource(Motion(kind="sweep", amplitude_deg=40.0, step_deg=10.0, frames_per_angle=frames_per_angle),
                      "y", scene, 2)
    return zero, sweep


def test_hinge_kept_where_the_pin_model_fits():
    zero, sweep = _sources("near")
    cal = calibrate_joint(JointModel(), zero.camera, zero, sweep)
    assert cal.hinge is not None and cal.hinge.pin.rms_mm < 0.05
    assert cal.model.has_hinge and not cal.hinge_note


def test_noise_of_small_markers_is_no_misfit():
    """32 px markers: the distal positions scatter by 0.1 mm, which is noise and says nothing against the pin;
    the hinge is kept (pinned, the far scene's angle is more precise: benchmarks/accuracy.py)."""
    zero, sweep = _sources("far", frames_per_angle=4)
    cal = calibrate_joint(JointModel(), zero.camera, zero, sweep)
    pin = cal.hinge.pin
    assert pin.rms_mm > PIN_MAX_RMS_MM  # measured 0.126 mm
    assert abs(pin.noise_mm - pin.rms_mm) < 0.03 and pin.unexplained_mm < 0.09  # 0.116, 0.082 mm
    assert cal.model.has_hinge and not cal.hinge_note


def test_hinge_refused_where_the_joint_is_no_pin():
    """A joint whose distal link also slides along the axis (0.1 mm per 10 deg) is no pin: the misfit changes
    with the angle and is not the frames' noise; the set-up keeps the rotation-only model, as 'hinge' does."""
    zero, sweep = _sources("near")
    sweep.geometry = replace(sweep.geometry, axial_slide_mm_per_deg=0.01)
    cal = calibrate_joint(JointModel(), zero.camera, zero, sweep)
    pin = cal.hinge.pin
    assert pin.unexplained_mm > 0.2 and pin.noise_mm < 0.07  # measured 0.254, 0.050 mm
    assert not cal.model.has_hinge and "hinge point not used" in cal.hinge_note
    assert cal.with_hinge_regardless().has_hinge


def test_demo_saves_no_refused_hinge(tmp_path, monkeypatch):
    monkeypatch.setattr(setup, "PIN_MAX_RMS_MM", 0.001)  # a rule no sweep passes
    res = demo_app.demo(tmp_path, scene="far", duration_s=0.5)
    saved = tomllib.loads(res.joint_path.read_text())
    assert "point_mm" not in saved["hinge"] and "axis" in saved["hinge"] and "zero" in saved
    assert res.csv_path.is_file() and res.plot_path.is_file()
