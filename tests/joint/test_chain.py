"""Joint chains: the chain file, every joint's angle from one frame's detections, the chain's CSV."""

import csv
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from jointvision.cli import app
from jointvision.errors import ConfigError
from jointvision.geometry import axis_angle_matrix
from jointvision.io.sinks import ChainCsvSink, TrackRow
from jointvision.joint import JointModel, Status, save_joint
from jointvision.joint.chain import ChainEstimator, ChainModel, load_chain
from jointvision.markers.detect import MarkerDetection
from jointvision.markers.pose import marker_object_points
from jointvision.sim.scenes import SIM_MOUNT_ERROR_DEG

from ..conftest import K_REF, look, project

BASE = JointModel(proximal_id=30, distal_id=42)
TIP = JointModel(proximal_id=42, distal_id=45)
CHAIN = ChainModel(("base", "tip"), (BASE, TIP))


def _p_T_d(angle_deg: float) -> np.ndarray:
    A = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), math.radians(angle_deg))
    hp = np.array([8.0, 0.0, -3.0])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = A, hp + A @ (np.array([16.0, 0.0, 0.0]) - hp)
    return T


def chain_detections(angles_deg, ids=(30, 42, 45), noise_px=0.0, rng=None, hide=()):
    """Detections of a chain of joints like ``synthetic_pair``'s (y axis, hinge (8, 0, -3), 16 mm apart)."""
    rng = rng or np.random.default_rng(0)
    R, t = look(190.0, 22.0, 30.0, (16.0, 0.0, 0.0))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    links = [T]
    for a in angles_deg:
        links.append(links[-1] @ _p_T_d(a))
    out = []
    for i, L in zip(ids, links, strict=True):
        if i in hide:
            continue
        c = project(marker_object_points(9.0) @ L[:3, :3].T + L[:3, 3]) + rng.normal(0, noise_px, (4, 2))
        out.append(MarkerDetection(i, c, c.copy()))
    return out


class TestChainModel:
    def test_marker_ids(self):
        assert CHAIN.marker_ids == (30, 42, 45)

    @pytest.mark.parametrize("names,joints,message", [
        (("a",), (BASE,), "two or more joints"),
        (("a", "b"), (BASE, JointModel(proximal_id=43, distal_id=45)), "same markers"),
        (("a", "a"), (BASE, TIP), "must differ"),
        (("a", "a_alt"), (BASE, TIP), "starts with a_"),
        (("a", "tip-2"), (BASE, TIP), "letters, digits"),
        (("a", "b"), (BASE, JointModel(proximal_id=42, distal_id=45, marker_mm=8.0)), "two sizes"),
        (("a", "b", "c"), (BASE, TIP, JointModel(proximal_id=45, distal_id=30)), "neighbouring"),
    ])
    def test_bad_chains(self, names, joints, message):
        with pytest.raises(ConfigError, match=message):
            ChainModel(names, joints)

    def test_load_relative_to_the_chain_file(self, tmp_path):
        (tmp_path / "joints").mkdir()
        save_joint(BASE, tmp_path / "joints" / "base.toml")
        save_joint(TIP, tmp_path / "joints" / "tip.toml")
        (tmp_path / "chain.toml").write_text('[[joints]]\nname = "base"\nfile = "joints/base.toml"\n'
                                             '[[joints]]\nname = "tip"\nfile = "joints/tip.toml"\n')
        chain = load_chain(tmp_path / "chain.toml")
        assert chain.names == ("base", "tip") and chain.joints == (BASE, TIP)
        (tmp_path / "bad.toml").write_text('[[joints]]\nname = "base"\nfile = "joints/base.toml"\nzero = 1\n')
        with pytest.raises(ConfigError, match="unknown field"):
            load_chain(tmp_path / "bad.toml")


class TestChainEstimator:
    @pytest.mark.parametrize("angles", [(0.0, 0.0), (25.0, -30.0), (-35.0, 12.0)])
    def test_exact(self, angles):
        ests = ChainEstimator(CHAIN, K_REF).estimate(chain_detections(angles))
        assert [e.status for e in ests] == [Status.OK, Status.OK]
        for e, a in zip(ests, angles, strict=True):
            assert e.angle_deg == pytest.approx(a, abs=1e-9)  # noise-free: measured up to 4e-13

    def test_middle_link_hidden(self):
        # the middle link is the distal one of the base joint and the moving proximal one of the tip joint:
        # neither angle is known, and the tip joint never holds the middle link's last pose
        est = ChainEstimator(CHAIN, K_REF)
        est.estimate(chain_detections((10.0, 5.0)), 0.0)
        ests = est.estimate(chain_detections((10.0, 5.0), hide=(42,)), 0.033)
        assert [e.status for e in ests] == [Status.MISSING_DISTAL, Status.MISSING_PROXIMAL]

    def test_base_hidden_is_held_for_the_base_joint_only(self):
        est = ChainEstimator(CHAIN, K_REF)
        est.estimate(chain_detections((10.0, 5.0)), 0.0)
        ests = est.estimate(chain_detections((12.0, 5.0), hide=(30,)), 0.033)
        # noise-free: measured 1.9e-11 and 3.4e-12 deg
        assert ests[0].status == Status.HELD_PROXIMAL and ests[0].angle_deg == pytest.approx(12.0, abs=1e-9)
        assert ests[1].status == Status.OK and ests[1].angle_deg == pytest.approx(5.0, abs=1e-9)


def test_chain_csv(tmp_path):
    sink = ChainCsvSink(tmp_path / "c.csv", ["base", "tip"], ["true_angle_deg"])
    rows = [TrackRow(frame=3, t_s=0.1, status=Status.OK, angle_deg=1.5, true_angle_deg=1.4, proc_ms=7.0),
            TrackRow(frame=3, t_s=0.1, status=Status.MISSING_DISTAL)]
    sink.write(rows)
    sink.close()
    with open(tmp_path / "c.csv", newline="") as fh:
        got = list(csv.DictReader(fh))
    assert got[0]["frame"] == "3" and got[0]["base_angle_deg"] == "1.5" and got[0]["base_true_angle_deg"] == "1.4"
    assert got[0]["tip_angle_deg"] == "" and got[0]["tip_status"] == "missing_distal" and got[0]["proc_ms"] == "7"


runner = CliRunner()


def test_track_sim_chain(tmp_path):
    # each joint of the simulated chain is the simulated joint (its distal marker glued off by the same
    # rotation, which is their zero here)
    zero = JointModel().with_zero(axis_angle_matrix(np.array(SIM_MOUNT_ERROR_DEG),
                                                    math.radians(float(np.linalg.norm(SIM_MOUNT_ERROR_DEG)))),
                                  0.0, 1)
    from dataclasses import replace

    save_joint(zero, tmp_path / "base.toml")
    save_joint(replace(zero, proximal_id=42, distal_id=45), tmp_path / "tip.toml")
    (tmp_path / "chain.toml").write_text('[[joints]]\nname = "base"\nfile = "base.toml"\n'
                                         '[[joints]]\nname = "tip"\nfile = "tip.toml"\n')
    res = runner.invoke(app, ["track", "sim", "--chain", str(tmp_path / "chain.toml"), "--out",
                              str(tmp_path / "c.csv"), "--sim-duration-s", "1"])
    assert res.exit_code == 0, res.output
    with open(tmp_path / "c.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 30
    for name in ("base", "tip"):
        err = np.array([float(r[f"{name}_angle_deg"]) - float(r[f"{name}_true_angle_deg"]) for r in rows])
        assert np.abs(err).max() < 0.8, name  # the rotation-only model; measured 0.34 (base), 0.37 (tip)
    # the joints move out of step
    assert abs(float(rows[10]["base_true_angle_deg"]) - float(rows[10]["tip_true_angle_deg"])) > 5.0


def test_track_chain_refuses_single_joint_options(tmp_path):
    res = runner.invoke(app, ["track", "sim", "--chain", str(tmp_path / "c.toml"), "--joint", "j.toml"])
    assert res.exit_code == 2 and "--chain" in res.output and "--joint" in res.output
