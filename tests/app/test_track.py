"""'track' on the simulator: without a joint file it uses the simulated instrument's own zero and hinge."""

import math

import pytest

from jointvision.app import demo as demo_app
from jointvision.app import track as track_app
from jointvision.app.inputs import SimOptions
from jointvision.sim.motion import Motion


def _rms_error(joint_path, out_path) -> tuple[float, int, list[str]]:
    notes: list[str] = []
    rows = []
    sim = SimOptions(Motion(kind="smooth", duration_s=2.0), "near", 0)
    track_app.track_source("sim", joint_path, out_path=out_path, sim=sim, on_warning=notes.append,
                           on_row=rows.append)
    errs = [r.angle_deg - r.true_angle_deg for r in rows if r.has_angle]
    return math.sqrt(sum(e * e for e in errs) / len(errs)), len(rows) - len(errs), notes


@pytest.mark.slow
def test_sim_without_joint_file_is_as_accurate_as_with_the_demos(tmp_path):
    res = demo_app.demo(tmp_path / "demo", duration_s=1.0)
    with_joint, flagged_joint, _ = _rms_error(res.joint_path, tmp_path / "a.csv")
    without, flagged, notes = _rms_error(None, tmp_path / "b.csv")
    assert any("simulated instrument's own zero" in n for n in notes)
    assert flagged == flagged_joint == 0  # no frame 'ambiguous' (the zero taken as 0 made a third of them so)
    # measured: 0.042 deg without, 0.054 deg with the demo's joint file (2 s, near scene), ratio 0.77 (0.031
    # against 0.053 deg over 4 s); with the zero taken as 0 it was 1.8 deg and a third of the frames ambiguous
    print(f"RMS without {without:.4f} deg, with the demo's joint file {with_joint:.4f} deg")
    assert without <= 1.5 * with_joint
    assert without < 0.08
