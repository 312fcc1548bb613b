"""'jointvision learn-markers' and tracking with marker sets on the simulated instrument."""

import csv

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from jointvision.cli import app
from jointvision.joint import load_joint
from jointvision.sim.scenes import link_marker_place

runner = CliRunner()

LISTED = "[zero]\nrotvec_deg = [0, 0, 0]\n\n[[proximal.markers]]\nid = 31\n\n[[distal.markers]]\nid = 43\n"


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    root = tmp_path_factory.mktemp("sets")
    (root / "listed.toml").write_text(LISTED)
    res = runner.invoke(app, ["learn-markers", "sim", "--joint", str(root / "listed.toml"), "--out",
                              str(root / "learned.toml"), "--frames", "40"])
    assert res.exit_code == 0, res.output
    return root, res.output


def test_learn_markers_sim(learned):
    root, output = learned
    assert "proximal marker 31" in output and "distal marker 43" in output
    model = load_joint(root / "learned.toml")
    for link, marker in (("proximal", model.proximal_markers[0]), ("distal", model.distal_markers[0])):
        rot_deg, pos_mm = link_marker_place(link, 0)
        R = Rotation.from_rotvec(marker.rotvec_deg, degrees=True) * Rotation.from_rotvec(rot_deg, degrees=True).inv()
        assert R.magnitude() < np.radians(0.1)  # measured 0.02 deg
        assert np.linalg.norm(np.subtract(marker.position_mm, pos_mm)) < 0.02  # measured 0.003 mm
        assert marker.fit_frames == 40 and marker.fit_rms_px < 0.1
    # the file given is untouched
    assert (root / "listed.toml").read_text() == LISTED


def test_track_with_a_marker_hidden(learned, tmp_path):
    root, _ = learned
    res = runner.invoke(app, ["zero", "sim", "--joint", str(root / "learned.toml"), "--out", str(tmp_path / "j.toml")])
    assert res.exit_code == 0, res.output
    assert load_joint(tmp_path / "j.toml").proximal_markers == load_joint(root / "learned.toml").proximal_markers
    out = tmp_path / "angles.csv"
    res = runner.invoke(app, ["track", "sim", "--joint", str(tmp_path / "j.toml"), "--out", str(out),
                              "--sim-duration-s", "2", "--sim-hide", "30:0-1", "--sim-hide", "43:1-2"])
    assert res.exit_code == 0, res.output
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 60
    assert all(r["angle_deg"] for r in rows)  # no frame without an angle: each link always shows a marker
    assert all(r["markers_used"] == ("31 42 43" if float(r["t_s"]) < 1 else "30 31 42") for r in rows)
    err = np.array([float(r["angle_deg"]) - float(r["true_angle_deg"]) for r in rows])
    assert np.abs(err).max() < 1.0  # the rotation-only model (no hinge measured); measured 0.48 (RMS 0.18)


@pytest.mark.parametrize("spec", ["30", "30:2", "x:1-2", "30:3-1", "-1:0-1"])
def test_sim_hide_malformed(spec):
    res = runner.invoke(app, ["track", "sim", "--sim-hide", spec, "--frames", "1"])
    assert res.exit_code == 2
    assert "--sim-hide" in res.output and "Traceback" not in res.output


def test_learn_markers_without_further_markers(tmp_path):
    (tmp_path / "j.toml").write_text("[zero]\nrotvec_deg = [0, 0, 0]\n")
    res = runner.invoke(app, ["learn-markers", "sim", "--joint", str(tmp_path / "j.toml"), "--frames", "3"])
    assert res.exit_code == 2
    assert "no further markers" in res.output
