"""The workflows: one rule for the hinge, used by the commands, the demo, the experiments and the benchmarks."""

from __future__ import annotations

import tomllib

from jointvision import workflows
from jointvision.io.sources import SimSource
from jointvision.joint import JointModel, setup
from jointvision.markers.detect import DetectorSettings
from jointvision.sim.scenes import Motion


def _sources(scene: str):
    zero = SimSource(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=8), "y", scene, 0)
    sweep = SimSource(Motion(kind="sweep", amplitude_deg=40.0, step_deg=10.0, frames_per_angle=2), "y", scene, 2)
    return zero, sweep


def test_hinge_kept_where_the_pin_model_fits():
    zero, sweep = _sources("near")
    cal = workflows.calibrate_joint(JointModel(), zero.camera, zero, sweep)
    assert cal.hinge is not None and cal.hinge.pin.rms_mm < 0.05
    assert cal.model.has_hinge and not cal.hinge_note


def test_hinge_refused_on_small_markers_everywhere():
    """32 px markers with the edge-centroid corners locate the hinge to ~0.2 mm only: the set-up keeps the
    rotation-only model, as 'hinge' does."""
    zero, sweep = _sources("far")
    cal = workflows.calibrate_joint(JointModel(), zero.camera, zero, sweep, DetectorSettings(refine="lines"))
    assert cal.hinge is not None and cal.hinge.pin.rms_mm > workflows.PIN_MAX_RMS_MM
    assert not cal.model.has_hinge and "hinge point not used" in cal.hinge_note
    assert cal.with_hinge_regardless().has_hinge


def test_demo_saves_no_refused_hinge(tmp_path, monkeypatch):
    monkeypatch.setattr(setup, "PIN_MAX_RMS_MM", 0.001)  # a rule no sweep passes
    res = workflows.demo(tmp_path, scene="far", duration_s=0.5)
    saved = tomllib.loads(res.joint_path.read_text())
    assert "point_mm" not in saved["hinge"] and "axis" in saved["hinge"] and "zero" in saved
    assert res.csv_path.is_file() and res.plot_path.is_file()
