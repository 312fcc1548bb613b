import math

import numpy as np
import pytest

from jointvision.errors import ConfigError
from jointvision.geometry import axis_angle_matrix, matrix_to_quaternion, rotvec_to_matrix
from jointvision.validation.drawn import svg_angle_deg
from jointvision.validation.em import ToolTrack, em_joint_angles, read_em_csv, write_em_log


def _recording(angles_deg, axis=(0.0, 1.0, 0.0), seed=0):
    """Two sensors glued at arbitrary orientations; the distal one turns about the hinge axis."""
    rng = np.random.default_rng(seed)
    base = rotvec_to_matrix(rng.normal(0, 1, 3))  # proximal sensor in the field generator frame
    mount = rotvec_to_matrix(rng.normal(0, 0.3, 3))  # distal sensor relative to proximal at 0 deg
    n = len(angles_deg)
    qp, qd = np.zeros((n, 4)), np.zeros((n, 4))
    for k, a in enumerate(angles_deg):
        qp[k] = matrix_to_quaternion(base)
        qd[k] = matrix_to_quaternion(base @ axis_angle_matrix(np.array(axis), math.radians(a)) @ mount)
    pos = np.zeros((n, 3))
    return {"1": ToolTrack("1", qp, pos, np.zeros(n)), "2": ToolTrack("2", qd, pos + 10, np.zeros(n))}


ANGLES = np.concatenate([np.zeros(20), np.linspace(0, 40, 100), np.linspace(40, -30, 100)])


def test_log_round_trip_and_angles(tmp_path):
    t = np.arange(ANGLES.size) / 40
    write_em_log(tmp_path / "em.csv", t, _recording(ANGLES))
    rec = read_em_csv(tmp_path / "em.csv")
    assert sorted(rec.tools) == ["1", "2"] and np.allclose(rec.t_s, t, atol=1e-6)
    em = em_joint_angles(rec, "1", "2", axis=None, sign_reference=(t, ANGLES))
    assert np.allclose(em.angle_deg, ANGLES, atol=1e-4)
    # the axis found is the hinge axis in the proximal sensor's frame (the sensor is glued arbitrarily)
    assert np.all(em.swing_deg < 1e-3)


def test_ndi_wide_export(tmp_path):
    rec = _recording(ANGLES[:60])
    lines = ["Frame,Port,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error,Port,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error"]
    for k in range(60):
        row = [str(1000 + k)]
        for name in ("1", "2"):
            tr = rec[name]
            row += [name, *(f"{v:.8f}" for v in tr.quaternion[k]), *(f"{v:.3f}" for v in tr.position_mm[k]), "0.1"]
        lines.append(",".join(row))
    lines[5] = lines[5].replace(lines[5].split(",")[2], "MISSING", 1)  # a dropped sample
    (tmp_path / "ndi.csv").write_text("\n".join(lines) + "\n")
    data = read_em_csv(tmp_path / "ndi.csv", fps=40)
    assert data.t_s[1] == pytest.approx(1 / 40)
    em = em_joint_angles(data, "1", "2", axis=np.array([0.0, 1.0, 0.0]) @ np.eye(3), zero_mask=np.arange(60) < 20)
    assert np.isnan(em.angle_deg[4])
    # the hinge axis given in the proximal sensor's frame: here the mount is arbitrary, so estimate it instead
    em = em_joint_angles(data, "1", "2", zero_mask=np.arange(60) < 20, sign_reference=(data.t_s, ANGLES[:60]))
    assert np.nanmax(np.abs(em.angle_deg - ANGLES[:60])) < 1e-4


@pytest.mark.parametrize("text,message", [("", "empty"), ("a,b\n1,2\n", "no Q0"), ("t_s,port,q0\n", "empty")])
def test_bad_em_files(tmp_path, text, message):
    (tmp_path / "x.csv").write_text(text)
    with pytest.raises(ConfigError, match=message):
        read_em_csv(tmp_path / "x.csv")


def test_missing_tool(tmp_path):
    write_em_log(tmp_path / "em.csv", np.arange(5) / 40, _recording(np.zeros(5)))
    with pytest.raises(ConfigError, match="no tool '7'"):
        em_joint_angles(read_em_csv(tmp_path / "em.csv"), "1", "7")


class TestSvgAngle:
    def test_inkscape_relative_paths_and_transforms(self, tmp_path):
        (tmp_path / "a.svg").write_text(
            '<svg xmlns="http://www.w3.org/2000/svg" width="100mm" height="100mm" viewBox="0 0 100 100">'
            '<g transform="translate(10,5) rotate(20)"><path d="m 10,50 40,0"/>'
            '<path d="M 50,50 L 84.641016,30"/></g></svg>')
        assert svg_angle_deg(tmp_path / "a.svg") == pytest.approx(30.0, abs=1e-4)

    def test_line_elements_negative_angle(self, tmp_path):
        (tmp_path / "b.svg").write_text(
            '<svg xmlns="http://www.w3.org/2000/svg"><line x1="0" y1="0" x2="10" y2="0"/>'
            '<line x1="10" y1="0" x2="20" y2="10"/></svg>')
        assert svg_angle_deg(tmp_path / "b.svg") == pytest.approx(-45.0)

    def test_one_line_only(self, tmp_path):
        (tmp_path / "c.svg").write_text(
            '<svg xmlns="http://www.w3.org/2000/svg"><line x1="0" y1="0" x2="1" y2="0"/></svg>')
        with pytest.raises(ConfigError, match="found 1 line"):
            svg_angle_deg(tmp_path / "c.svg")
