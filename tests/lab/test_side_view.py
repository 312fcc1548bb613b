"""The reference work's third experiment: a side view filmed at the end of every hold, filed by hold
(``side/step_NNN.png``, named in protocol.csv's ``svg`` column), measured with 'measure-lines' and scored by
'analyze discrete --lines'. On the simulated rig the side view is rendered at the plant's true angle."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from jointvision.cli import app
from jointvision.sim.lab import SIDE_HINGE_PX

runner = CliRunner()


def _distal_angle_deg(path) -> float:
    """The distal link's direction in a still, from its dark pixels right of the hinge (principal axis), deg
    counter-clockwise in the picture: independent of how the still was drawn."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    ys, xs = np.nonzero(img < 120)
    hx, hy = SIDE_HINGE_PX
    keep = xs > hx + 30
    pts = np.c_[xs[keep] - hx, hy - ys[keep]].astype(float)
    _, _, vt = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)
    d = vt[0] if vt[0][0] > 0 else -vt[0]
    return float(np.degrees(np.arctan2(d[1], d[0])))


@pytest.mark.slow
def test_a_still_per_hold_measured_and_scored(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["experiment", "discrete", "--sim", "--out", "s", "--step-deg", "20", "--max-deg", "20",
                            "--readings", "3", "--sim-supersample", "1", "--sim-resolution", "320x240",
                            "--side-camera", "sim"])
    assert r.exit_code == 0, r.output
    with open("s/protocol.csv", newline="") as fh:
        holds = list(csv.DictReader(fh))
    with open("s/vision.csv", newline="") as fh:
        vision = list(csv.DictReader(fh))
    assert [h["svg"] for h in holds] == [f"side/step_{k:03d}.png" for k in range(len(holds))]
    for h in holds:
        # the true angle of the hold's last frame (the still is taken when the hold ends, the joint settled)
        last = [v for v in vision if float(v["t_s"]) <= float(h["t_end_s"])][-1]
        assert _distal_angle_deg(tmp_path / "s" / h["svg"]) == pytest.approx(float(last["true_angle_deg"]), abs=0.3)
        # two points along each link, as a person clicks them: the proximal one from the left towards the hinge
        hx, hy = SIDE_HINGE_PX
        a = np.radians(_distal_angle_deg(tmp_path / "s" / h["svg"]))
        pts = [hx - 200, hy, hx - 20, hy, hx + 20 * np.cos(a), hy - 20 * np.sin(a), hx + 200 * np.cos(a),
               hy - 200 * np.sin(a)]
        r = runner.invoke(app, ["measure-lines", f"s/{h['svg']}", "--out", "lines.csv", "--points",
                                ",".join(f"{v:.2f}" for v in pts)])
        assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["analyze", "discrete", "s", "--lines", "lines.csv", "--out", "rep"])
    assert r.exit_code == 0, r.output
    assert "drawn lines" in (tmp_path / "rep" / "report.html").read_text()


def test_side_camera_options(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["experiment", "discrete", "--sim", "--out", "s", "--side-camera", "3"])
    assert r.exit_code == 2 and "give 'sim'" in r.output, r.output
    r = runner.invoke(app, ["experiment", "discrete", "--out", "s", "--side-camera", "0", "--source", "0",
                            "--camera", "c.yaml", "--joint", "j.toml", "--tendon", "t.toml", "--servos", "s.toml"])
    assert r.exit_code == 2 and "a second camera (not --source 0" in r.output, r.output
    r = runner.invoke(app, ["experiment", "continuous", "--sim", "--out", "s", "--side-camera", "sim"])
    assert r.exit_code == 2 and "No such option: --side-camera" in r.output, r.output  # discrete only
