"""Bad input ends in one line and exit code 2 (or is handled correctly), never in a traceback or an internal error;
outputs never destroy inputs. Every case runs the real entry point, ``jointvision.cli.main``."""

from __future__ import annotations

import csv
import json
import os
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from jointvision.camera.io import write_opencv_yaml
from jointvision.cli import main
from jointvision.errors import ConfigError
from jointvision.io import sinks
from jointvision.io.sinks import CsvSink, TrackRow
from jointvision.joint.status import Status
from jointvision.sim.experiment import DESIGNED
from jointvision.sim.motion import Motion
from jointvision.sim.scenes import sequence, sim_camera
from jointvision.tendon.model import save_tendon_joint
from jointvision.validation.drawn import LinesRecorder, make_server


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def assert_one_line(code, err, message):
    assert code == 2, err
    assert "internal error" not in err and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") and message in lines[0], err


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Rendered frames (the joint locked at 0 deg), the camera, a measured joint file, a tendon model."""
    root = tmp_path_factory.mktemp("lab")
    (root / "imgs").mkdir()
    for i, (_, f) in enumerate(sequence(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=3), seed=3)):
        cv2.imwrite(str(root / "imgs" / f"f{i}.png"), f.image)
    write_opencv_yaml(sim_camera(), root / "camera.yaml")
    assert main(["zero", str(root / "imgs"), "--camera", str(root / "camera.yaml"), "--out",
                 str(root / "joint.toml")]) == 0
    save_tendon_joint(DESIGNED, root / "tendon.toml")
    return root


def _track(lab, *extra):
    return ["track", lab / "imgs", "--camera", lab / "camera.yaml", "--joint", lab / "joint.toml", *extra]


K_TEXT = "[748.0, 0.0, 317.0, 0.0, 749.0, 249.0, 0.0, 0.0, 1.0]"


def _opencv_camera(data="748., 0., 317., 0., 749., 249., 0., 0., 1.", width=640, height=480):
    return ("%YAML:1.0\n---\n"
            f"image_width: {width}\nimage_height: {height}\n"
            "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            f"   data: [ {data} ]\n"
            "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
            "   data: [ 0., 0., 0., 0., 0. ]\n")


def _ros_camera(width="640", model="plumb_bob", k=K_TEXT):
    return (f"image_width: {width}\nimage_height: 480\ncamera_name: c\n"
            f"camera_matrix: {{rows: 3, cols: 3, data: {k}}}\n"
            f"distortion_model: {model}\n"
            "distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n")


class TestCameraFiles:
    @pytest.mark.parametrize("text,message", [
        (_opencv_camera(data="748., 0., 317., 0., 749., 249., 0., 0., 2."), "must have the form"),
        (_opencv_camera(data="748., 5., 317., 0., 749., 249., 0., 0., 1."), "skew"),
        (_opencv_camera(data="748., 0., 1e300, 0., 749., 249., 0., 0., 1."), "principal point"),
        (_opencv_camera(data="-748., 0., 317., 0., 749., 249., 0., 0., 1."), "focal lengths"),
        (_ros_camera(model="equidistant"), "equidistant"),
        (_ros_camera(width='"640"'), "field 'image_width' must be a whole number"),
        (_ros_camera(k="[1, 2, 3]"), "camera_matrix.data"),
        ("camera_matrix: [1, 2\n", "not valid YAML"),
    ])
    def test_refused(self, lab, tmp_path, capsys, text, message):
        cam = tmp_path / "cam.yaml"
        cam.write_text(text)
        code, _, err = run(capsys, "track", lab / "imgs", "--camera", cam, "--joint", lab / "joint.toml")
        assert_one_line(code, err, message)

    def test_other_aspect_ratio_stops_before_any_row(self, lab, tmp_path, capsys):
        cam = tmp_path / "square.yaml"
        cam.write_text(_opencv_camera(width=640, height=640))
        out = tmp_path / "a.csv"
        code, _, err = run(capsys, "track", lab / "imgs", "--camera", cam, "--joint", lab / "joint.toml",
                           "--out", out)
        assert_one_line(code, err, "aspect ratio")
        assert not out.exists()

    @pytest.mark.parametrize("suffix", [".xml", ".json", ".yml"])
    def test_calibrate_writes_what_track_reads(self, data_dir, tmp_path, capsys, suffix):
        board = tmp_path / "b.toml"
        board.write_text('squares_x = 5\nsquares_y = 7\nsquare_mm = 40.0\nmarker_mm = 20.0\n')
        out = tmp_path / f"cam{suffix}"
        code, _, err = run(capsys, "calibrate", data_dir / "img_0*.jpg", "--board", board, "--out", out)
        assert code == 0, err
        code, text, _ = run(capsys, "camera-check", out)
        assert code in (0, 1) and "fx 457" in text  # the same camera read back

    def test_calibrate_refuses_unknown_suffix_before_work(self, data_dir, tmp_path, capsys):
        board = tmp_path / "b.toml"
        board.write_text('squares_x = 5\nsquares_y = 7\nsquare_mm = 40.0\nmarker_mm = 20.0\n')
        code, _, err = run(capsys, "calibrate", data_dir / "img_0*.jpg", "--board", board, "--out",
                           tmp_path / "cam.txt")
        assert_one_line(code, err, "suffixes")


class TestJointFiles:
    @pytest.mark.parametrize("text,message", [
        ("", "no [zero] table"),
        ("proximal_id = 30\n", "no [zero] table"),
        ('zero = "abc"\n', "field 'zero' must be a table"),
        ("hinge = 5\n[zero]\nrotvec_deg = [0.0, 0.0, 0.0]\n", "field 'hinge' must be a table"),
        ("proximal_id = 30.7\n[zero]\nrotvec_deg = [0.0, 0.0, 0.0]\n", "field 'proximal_id' must be a whole"),
        ("distal_id = true\n[zero]\nrotvec_deg = [0.0, 0.0, 0.0]\n", "field 'distal_id' must be a whole"),
        ("marker_mm = 1e300\n[zero]\nrotvec_deg = [0.0, 0.0, 0.0]\n", "field 'marker_mm' must be <="),
        ("[zero]\nrotvec_deg = [0.0, nan, 0.0]\n", "rotvec_deg[1]' must be a finite number"),
        ("[zero]\nrotvec_deg = [0.0, 0.0]\n", "must be a list of 3 numbers"),
        ("limits_deg = [10.0, -10.0]\n[zero]\nrotvec_deg = [0.0, 0.0, 0.0]\n", "increasing"),
        ("marker_m = 9.0\n[zero]\nrotvec_deg = [0.0, 0.0, 0.0]\n", "unknown field(s) marker_m"),
    ])
    def test_refused(self, lab, tmp_path, capsys, text, message):
        joint = tmp_path / "joint.toml"
        joint.write_text(text)
        code, _, err = run(capsys, "track", lab / "imgs", "--camera", lab / "camera.yaml", "--joint", joint)
        assert_one_line(code, err, message)


class TestOptions:
    @pytest.mark.parametrize("fps", ["-1", "nan", "inf", "0"])
    def test_fps(self, lab, capsys, fps):
        code, _, err = run(capsys, *_track(lab, "--fps", fps))
        assert_one_line(code, err, "--fps")

    def test_camera_index_too_large(self, lab, capsys):
        code, _, err = run(capsys, "track", "99999999999999999999", "--camera", lab / "camera.yaml")
        assert_one_line(code, err, "out of range")

    def test_dpi_too_large(self, tmp_path, capsys):
        code, _, err = run(capsys, "board", "--dpi", "100000", "--out", tmp_path / "b.pdf")
        assert_one_line(code, err, "--dpi")
        assert not (tmp_path / "b.pdf").exists()

    def test_sim_duration(self, capsys):
        code, _, err = run(capsys, "track", "sim", "--sim-duration-s", "1e9")
        assert_one_line(code, err, "--sim-duration-s")

    def test_dictionary_file_too_big(self, lab, tmp_path, capsys):
        d = tmp_path / "dict.yml"
        d.write_text('%YAML:1.0\nnmarkers: 2\nmarkersize: 100000\nmarker_0: "1010"\nmarker_1: "0101"\n')
        code, _, err = run(capsys, *_track(lab, "--dictionary", d))
        assert_one_line(code, err, "markersize")

    def test_dictionary_file_bad_marker(self, lab, tmp_path, capsys):
        d = tmp_path / "dict.yml"
        d.write_text('%YAML:1.0\nnmarkers: 2\nmarkersize: 2\nmarker_0: "1010"\nmarker_1: "01"\n')
        code, _, err = run(capsys, *_track(lab, "--dictionary", d))
        assert_one_line(code, err, "marker_1")

    def test_port_out_of_range(self, lab, capsys):
        code, _, err = run(capsys, "measure-lines", lab / "imgs" / "f0.png", "--port", "70000")
        assert_one_line(code, err, "--port")

    def test_board_and_chessboard(self, lab, tmp_path, capsys):
        board = tmp_path / "b.toml"
        board.write_text("squares_x = 5\n")
        code, _, err = run(capsys, "calibrate", lab / "imgs", "--board", board, "--chessboard", "9x6",
                           "--out", tmp_path / "c.yaml")
        assert_one_line(code, err, "not both")

    def test_unknown_option(self, lab, capsys):
        code, _, err = run(capsys, *_track(lab, "--frobnicate"))
        assert_one_line(code, err, "--frobnicate")

    def test_negative_first_target(self, lab, capsys):
        code, out, err = run(capsys, "actuate", "-15,20", "--tendon", lab / "tendon.toml")
        assert code == 0, err
        assert "-15.00 deg: motor 1 out" in out and "20.00 deg: motor 2 out" in out

    @pytest.mark.parametrize("targets,message", [("a,b", "targets must be angles"), ("90", "outside"),
                                                 ("nan", "must be finite")])
    def test_bad_targets(self, lab, capsys, targets, message):
        code, _, err = run(capsys, "actuate", targets, "--tendon", lab / "tendon.toml")
        assert_one_line(code, err, message)


def _write_csv(path, header, rows):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


PROTOCOL_HEADER = ["step", "target_deg", "motor", "direction", "servo1_deg", "servo2_deg", "dl1_mm", "dl2_mm",
                   "dl_mm", "t_start_s", "t_end_s", "svg"]


def _protocol(path, n=6, motor=2, svg=""):
    rows = [[0, 0, 0, "zero", 90, 90, 0, 0, 0, 0.0, 1.0, svg]]
    for k in range(1, n):
        rows.append([k, 5 * k, motor, "out", 90, 90 + 5 * k, 0, 0.1 * k, 0.1 * k, float(k), k + 1.0, svg])
    _write_csv(path, PROTOCOL_HEADER, rows)


def _vision(path, t):
    _write_csv(path, ["frame", "t_s", "angle_deg", "status"], [[i, f"{x:.3f}", "1.0", "ok"] for i, x in enumerate(t)])


class TestAnalysisInputs:
    def test_motor_7(self, tmp_path, capsys):
        _protocol(tmp_path / "p.csv", motor=7)
        _vision(tmp_path / "v.csv", np.arange(0, 6, 0.1))
        code, _, err = run(capsys, "analyze", "discrete", "--protocol", tmp_path / "p.csv", "--vision",
                           tmp_path / "v.csv", "--gold", "vision", "--out", tmp_path / "r")
        assert_one_line(code, err, "'motor' one of 0, 1, 2")

    def test_different_runs(self, tmp_path, capsys):
        _protocol(tmp_path / "p.csv", n=17)
        _vision(tmp_path / "v.csv", np.arange(14.0, 30.0, 0.1))  # only the last 3 holds overlap
        code, _, err = run(capsys, "analyze", "discrete", "--protocol", tmp_path / "p.csv", "--vision",
                           tmp_path / "v.csv", "--gold", "vision", "--out", tmp_path / "r")
        assert_one_line(code, err, "3 of the protocol's 17 holds")

    def test_svg_outside_folder(self, tmp_path, capsys):
        _protocol(tmp_path / "p.csv", svg="../../etc/passwd")
        _vision(tmp_path / "v.csv", np.arange(0, 6, 0.1))
        (tmp_path / "svg").mkdir()
        code, _, err = run(capsys, "analyze", "discrete", "--protocol", tmp_path / "p.csv", "--vision",
                           tmp_path / "v.csv", "--gold", "vision", "--svg-dir", tmp_path / "svg", "--out",
                           tmp_path / "r")
        assert_one_line(code, err, "outside --svg-dir")

    def test_em_without_qz(self, tmp_path, capsys):
        _write_csv(tmp_path / "em.csv", ["t_s", "frame", "port", "q0", "qx", "qy", "x_mm", "y_mm", "z_mm"],
                   [[0.1 * i, i, p, 1, 0, 0, 0, 0, 0] for i in range(20) for p in ("1", "2")])
        _vision(tmp_path / "v.csv", np.arange(0, 2, 0.1))
        code, _, err = run(capsys, "analyze", "continuous", "--vision", tmp_path / "v.csv", "--em",
                           tmp_path / "em.csv", "--out", tmp_path / "r")
        assert_one_line(code, err, "qz")

    @pytest.mark.parametrize("value", ["nan", "-1", "inf"])
    def test_max_lag(self, tmp_path, capsys, value):
        code, _, err = run(capsys, "analyze", "continuous", "--vision", tmp_path / "v.csv", "--em",
                           tmp_path / "em.csv", "--max-lag-s", value, "--out", tmp_path / "r")
        assert_one_line(code, err, "--max-lag-s")

    def test_all_timestamps_equal(self, tmp_path, capsys):
        _write_csv(tmp_path / "em.csv", ["t_s", "frame", "port", "q0", "qx", "qy", "qz", "x_mm", "y_mm", "z_mm"],
                   [[0.0, i, p, 1, 0, 0, 0, 0, 0, 0] for i in range(20) for p in ("1", "2")])
        _vision(tmp_path / "v.csv", np.zeros(20))
        code, _, err = run(capsys, "analyze", "continuous", "--vision", tmp_path / "v.csv", "--em",
                           tmp_path / "em.csv", "--out", tmp_path / "r")
        assert_one_line(code, err, "")

    def test_protocol_servo_angle_the_model_rejects(self, lab, tmp_path, capsys):
        rows = [[0, 0, 0, "zero", 90, 90, 0, 0, 0, 0.0, 1.0, ""],
                [1, 5, 2, "out", 90, 10, 0, 0, 0.1, 1.0, 2.0, ""]]  # servo 2 below taut: no 'out' angle
        _write_csv(tmp_path / "p.csv", PROTOCOL_HEADER, rows)
        _vision(tmp_path / "v.csv", np.arange(0, 2, 0.1))
        code, _, err = run(capsys, "analyze", "discrete", "--protocol", tmp_path / "p.csv", "--vision",
                           tmp_path / "v.csv", "--tendon", lab / "tendon.toml", "--gold", "vision", "--out",
                           tmp_path / "r")
        assert_one_line(code, err, "servo")


def test_image_folder_in_natural_order(lab, tmp_path, capsys):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for name in ("img10.png", "img2.png", "img1.png"):
        (folder / name).write_bytes((lab / "imgs" / "f0.png").read_bytes())
    code, _, err = run(capsys, "track", folder, "--camera", lab / "camera.yaml", "--joint", lab / "joint.toml",
                       "--out", tmp_path / "a.csv")
    assert code == 0, err
    with open(tmp_path / "a.csv") as fh:
        assert [os.path.basename(r["file"]) for r in csv.DictReader(fh)] == ["img1.png", "img2.png", "img10.png"]


class TestOutputs:
    def test_never_overwrites_the_camera(self, lab, tmp_path, capsys):
        cam = tmp_path / "c.yaml"
        cam.write_bytes((lab / "camera.yaml").read_bytes())
        code, _, err = run(capsys, "track", lab / "imgs", "--camera", cam, "--joint", lab / "joint.toml", "--out",
                           cam)
        assert_one_line(code, err, "is one of the inputs")
        assert cam.read_bytes() == (lab / "camera.yaml").read_bytes()

    def test_never_overwrites_an_image_or_the_joint(self, lab, capsys):
        before = (lab / "imgs" / "f1.png").read_bytes()
        code, _, err = run(capsys, *_track(lab, "--out", lab / "imgs" / "f1.png", "--overwrite"))
        assert_one_line(code, err, "is one of the inputs")
        assert (lab / "imgs" / "f1.png").read_bytes() == before
        code, _, err = run(capsys, *_track(lab, "--out", lab / "joint.toml", "--overwrite"))
        assert_one_line(code, err, "is one of the inputs")

    def test_existing_output_needs_overwrite(self, lab, tmp_path, capsys):
        out = tmp_path / "a.csv"
        out.write_text("keep me\n")
        code, _, err = run(capsys, *_track(lab, "--out", out))
        assert_one_line(code, err, "--overwrite")
        assert out.read_text() == "keep me\n"
        code, _, err = run(capsys, *_track(lab, "--out", out, "--overwrite"))
        assert code == 0, err
        assert out.read_text().startswith("frame,")

    def test_zero_checks_its_output_before_the_frames(self, lab, tmp_path, capsys):
        blocker = tmp_path / "file"
        blocker.write_text("x")
        code, _, err = run(capsys, "zero", lab / "imgs", "--camera", lab / "camera.yaml", "--out",
                           blocker / "joint.toml")
        assert_one_line(code, err, "cannot write")

    def test_demo_reuses_its_folder(self, tmp_path, capsys):
        for _ in range(2):
            code, _, err = run(capsys, "demo", "--out-dir", tmp_path, "--duration-s", "0.5")
            assert code == 0, err


def test_csv_keeps_whole_rows_on_a_full_disk(tmp_path, monkeypatch):
    path = tmp_path / "a.csv"
    sink = CsvSink(path)
    sink.write(TrackRow(frame=0, t_s=0.0, status=Status.OK, angle_deg=1.5))
    good = path.read_bytes()
    real_write = os.write

    def full(fd, data):  # the disk takes part of the row, then is full
        real_write(fd, data[:7])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(sinks.os, "write", full)
    with pytest.raises(ConfigError, match="No space left on device"):
        sink.write(TrackRow(frame=1, t_s=0.1, status=Status.OK, angle_deg=2.5))
    assert path.read_bytes() == good
    assert good.decode().splitlines()[-1].startswith("0,,0.000000,1.5,ok")


class TestLinesPage:
    @pytest.fixture
    def server(self, lab, tmp_path):
        rec = LinesRecorder(lab / "imgs" / "f0.png", tmp_path / "lines.csv")
        srv = make_server(rec)
        import threading

        threading.Thread(target=srv.serve_forever, daemon=True).start()
        yield srv, rec
        srv.shutdown()

    def _request(self, srv, path="/", method="GET", body=None, headers=None):
        url = f"http://127.0.0.1:{srv.server_address[1]}{path}"
        req = urllib.request.Request(url, data=body, method=method, headers=headers or {})
        try:
            with urllib.request.urlopen(req, timeout=5) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read()

    def test_foreign_host_and_origin_refused(self, server):
        srv, rec = server
        assert self._request(srv, headers={"Host": "evil.example"})[0] == 403
        pts = json.dumps([0, 0, 10, 0, 10, 0, 20, 10]).encode()
        code, _ = self._request(srv, "/angle", "POST", pts, {"Origin": "http://evil.example"})
        assert code == 403 and not rec.out_path.exists()
        code, body = self._request(srv, "/angle", "POST", pts, {"Origin": "http://127.0.0.1:8000"})
        assert code == 200 and json.loads(body)["angle_deg"] == pytest.approx(-45.0)

    def test_only_its_endpoint(self, server):
        srv, rec = server
        assert self._request(srv, "/other")[0] == 404
        assert self._request(srv, "/other", "POST", b"[1]")[0] == 404
        assert self._request(srv, "/angle", "PUT", b"[1]")[0] == 405
        assert not rec.out_path.exists()

    def test_write_failure_reported(self, server):
        srv, rec = server
        rec.out_path.mkdir()  # the CSV cannot be opened for appending
        code, body = self._request(srv, "/angle", "POST", json.dumps([0, 0, 10, 0, 10, 0, 20, 10]).encode())
        assert code == 200 and "cannot write" in json.loads(body)["error"]

    def test_client_that_disconnects(self, server):
        import socket

        srv, _ = server
        s = socket.create_connection(("127.0.0.1", srv.server_address[1]))
        s.sendall(b"POST /angle HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 100\r\n\r\n[1,")
        s.close()
        assert self._request(srv)[0] == 200  # still serving


class TestHostileInputs:
    """Inputs no camera makes: still one line each (found by generating many malformed inputs)."""

    def test_huge_axis_components(self, lab, tmp_path, capsys):
        joint = tmp_path / "j.toml"
        joint.write_text("axis = [1e308, 1e308, 0.0]\n[zero]\nrotvec_deg = [0.0, 0.0, 0.0]\n")
        code, _, err = run(capsys, "track", lab / "imgs", "--camera", lab / "camera.yaml", "--joint", joint,
                           "--frames", "1")
        assert code == 0, err  # the direction (1, 1, 0) / sqrt 2 is a direction

    @pytest.mark.parametrize("source", ["²", "x" * 300 + ".avi", "a\nb"])
    def test_strange_sources(self, lab, capsys, source):
        code, _, err = run(capsys, "track", source, "--camera", lab / "camera.yaml")
        assert_one_line(code, err, "")

    def test_file_name_too_long(self, lab, capsys):
        code, _, err = run(capsys, "track", lab / "imgs", "--camera", "x" * 300 + ".yaml")
        assert_one_line(code, err, "")

    def test_negative_seed(self, capsys):
        code, _, err = run(capsys, "track", "sim", "--sim-seed", "-1")
        assert_one_line(code, err, "--sim-seed")

    def test_csv_field_too_long(self, tmp_path, capsys):
        (tmp_path / "em.csv").write_text("t_s,frame,port,q0,qx,qy,qz,x_mm,y_mm,z_mm,quality\n0,0,1,1,0,0,0,0,0,0,"
                                         + "9" * 200_000 + "\n")
        _vision(tmp_path / "v.csv", np.arange(0, 2, 0.1))
        code, _, err = run(capsys, "analyze", "continuous", "--vision", tmp_path / "v.csv", "--em",
                           tmp_path / "em.csv", "--out", tmp_path / "r")
        assert_one_line(code, err, "not a readable CSV")

    @pytest.mark.parametrize("body", ['<line x1="abc" y1="0" x2="1" y2="1"/>', '<g transform="translate()">'
                                      '<path d="M0,0 L1,1"/></g>', '<path d="M 0 0 1"/>',
                                      "<g>" * 3000 + "</g>" * 3000, "not svg at all"])
    def test_malformed_svg(self, tmp_path, capsys, body):
        from jointvision.validation.drawn import svg_angle_deg

        p = tmp_path / "a.svg"
        p.write_text(f'<svg xmlns="http://www.w3.org/2000/svg">{body}</svg>')
        with pytest.raises(ConfigError):
            svg_angle_deg(p)

    def test_image_claiming_a_huge_size_is_flagged(self, lab, tmp_path, capsys):
        import struct
        import zlib

        folder = tmp_path / "imgs"
        folder.mkdir()
        (folder / "a.png").write_bytes((lab / "imgs" / "f0.png").read_bytes())
        ihdr = struct.pack(">IIBBBBB", 50000, 50000, 8, 0, 0, 0, 0)
        chunk = b"IHDR" + ihdr
        (folder / "b.png").write_bytes(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + chunk
                                       + struct.pack(">I", zlib.crc32(chunk)))
        code, _, err = run(capsys, "track", folder, "--camera", lab / "camera.yaml", "--joint", lab / "joint.toml",
                           "--out", tmp_path / "a.csv")
        assert code == 0, err
        with open(tmp_path / "a.csv") as fh:
            rows = list(csv.DictReader(fh))
        assert rows[1]["status"] == "bad_frame" and rows[1]["error"]

    @pytest.mark.parametrize("out", [".", "/", ""])
    def test_output_that_is_no_file_name(self, tmp_path, capsys, out):
        code, _, err = run(capsys, "board", "--out", out)
        assert_one_line(code, err, "not a file name")

    def test_dictionary_file_is_an_input(self, lab, tmp_path, capsys, data_dir):
        d = tmp_path / "d.yml"
        d.write_bytes((data_dir / "tutorial_dict.yml").read_bytes())
        before = d.read_bytes()
        code, _, err = run(capsys, "track", "sim", "--frames", "1", "--dictionary", d, "--proximal-id", "0",
                           "--distal-id", "1", "--out", d, "--overwrite")
        assert_one_line(code, err, "is one of the inputs")
        assert d.read_bytes() == before

    def test_tiny_board_markers(self, tmp_path, capsys):
        code, _, err = run(capsys, "board", "--marker-mm", "0.01", "--out", tmp_path / "b.pdf")
        assert_one_line(code, err, "at least a tenth")

    def test_demo_keeps_files_it_did_not_write(self, tmp_path, capsys):
        (tmp_path / "angles.csv").write_text("my measurements\n")
        code, _, err = run(capsys, "demo", "--out-dir", tmp_path, "--duration-s", "0.5")
        assert_one_line(code, err, "not written by this command")
        assert (tmp_path / "angles.csv").read_text() == "my measurements\n"


def assert_error_line(code, err, message):
    """Exit 2 and one line ``error: ...`` naming ``message`` (a progress bar or a warning may precede it)."""
    assert code == 2, err
    assert "internal error" not in err and "Traceback" not in err
    errors = [line for line in err.strip().splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and message in errors[0], err


@pytest.fixture(scope="module")
def hostile(tmp_path_factory, lab):
    """Files a new user may hand the commands by mistake."""
    from jointvision.joint.model import JointModel, save_joint

    root = tmp_path_factory.mktemp("hostile")
    (root / "deep.toml").write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    (root / "late.csv").write_text("t_s,angle_deg\n0,0\n1e9,10\n")
    (root / "huge.csv").write_text("t_s,angle_deg\n0,0\n2,1e300\n")
    save_joint(JointModel(proximal_id=30, distal_id=42), root / "a.toml")
    save_joint(JointModel(proximal_id=42, distal_id=45), root / "b.toml")
    (root / "chain.toml").write_text('[[joints]]\nname = "a"\nfile = "a.toml"\n'
                                     '[[joints]]\nname = "a_alt"\nfile = "b.toml"\n')
    (root / "pair.toml").write_text('[[joints]]\nname = "base"\nfile = "a.toml"\n'
                                    '[[joints]]\nname = "tip"\nfile = "b.toml"\n')
    save_tendon_joint(DESIGNED, root / "tendon.toml")
    text = (root / "tendon.toml").read_text()
    (root / "taut.toml").write_text(text.replace("taut_deg = ", "taut_deg = -500.0 #", 1))
    assert main(["track", "sim", "--frames", "4", "--out", str(root / "t.csv")]) == 0
    with open(root / "t.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for name, column, value in (("sigma.csv", "sigma_deg", "-1"), ("wide.csv", "sigma_deg", "1e308"),
                                ("angle.csv", "angle_deg", "1e308")):
        with open(root / name, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows([{**r, column: value} if k == 2 else r for k, r in enumerate(rows)])
    (root / "text.png").write_text("not an image\n")
    cv2.imwrite(str(root / "side.png"), np.full((100, 120), 200, np.uint8))
    (root / "manifest.csv").write_text("source,camera,joint\nimgs\n")
    cam = (lab / "camera.yaml").read_text()
    (root / "cam0.yaml").write_text(cam.replace("image_width: 640", "image_width: 0").replace(
        "image_height: 480", "image_height: 0"))
    (root / "blank").mkdir()
    for i in range(2):
        cv2.imwrite(str(root / "blank" / f"b{i}.png"), np.full((480, 640), 128, np.uint8))
    return root


#: (argument list with {h} for the hostile files' folder and {lab} for the lab's, the message's words)
HOSTILE = [
    (["track", "sim", "--frames", "2", "--joint", "{h}/deep.toml"], "nested too deeply"),
    (["control", "--sim", "--trajectory", "{h}/late.csv", "--out", "{tmp}/s"], "beyond 3600 s"),
    (["control", "--sim", "--trajectory", "{h}/huge.csv", "--out", "{tmp}/s"], "outside +-180 deg"),
    (["control", "--sim", "--targets", "10,1e300", "--out", "{tmp}/s"], "must be <= 180"),
    (["track", "sim", "--frames", "2", "--out", "{tmp}/x.dat", "--mcap", "{tmp}/x.dat"], "given twice"),
    (["track", "sim", "--frames", "2", "--chain", "{h}/chain.toml", "--out", "{tmp}/c.csv"], "starts with a_"),
    (["actuate", "10", "--tendon", "{h}/taut.toml"], "taut_deg must be a servo angle within +-360"),
    (["smooth", "{h}/sigma.csv", "--out", "{tmp}/s.csv"], "sigma_deg -1 is not"),
    (["smooth", "{h}/wide.csv", "--out", "{tmp}/s.csv"], "sigma_deg 1e308 is not"),
    (["smooth", "{h}/angle.csv", "--out", "{tmp}/s.csv"], "angle_deg 1e308 is not an angle"),
    (["experiment", "discrete", "--sim", "--tendon", "{h}/nope.toml", "--out", "{tmp}/e"], "--tendon: for a lab run"),
    (["measure-lines", "{h}/text.png", "--points", "1,1,50,50,1,1,50,10", "--out", "{tmp}/l.csv"],
     "cannot be read as an image"),
    (["measure-lines", "{h}/side.png", "--points", "1,1,1e9,50,1,1,50,10", "--out", "{tmp}/l.csv"],
     "outside the image (120x100 px)"),
    (["markers", "--ids", "30,30", "--out", "{tmp}/m.pdf"], "30 given twice"),
    (["track", "sim", "--frames", "2", "--sim-hide", "99:0-1", "--out", "{tmp}/h.csv"],
     "99 not in the simulated scene"),
    (["batch", "{h}/manifest.csv", "--out", "{tmp}/b"], "has 1 cells, the header 3"),
    (["camera-check", "{h}/cam0.yaml"], "'image_width' must be 1-100000 px"),
    (["track", "{lab}/imgs", "--camera", "{lab}/camera.yaml", "--dictionary", "DICT_5X5_50", "--out", "{tmp}/w.csv"],
     "no marker 30 or 42 of DICT_5X5_50 was found in any of the"),
    (["track", "{h}/blank", "--camera", "{lab}/camera.yaml", "--out", "{tmp}/b.csv"],
     "no marker 30 or 42 of DICT_4X4_50 was found in any of the 2 frames"),
    (["track", "{h}/blank", "--camera", "{lab}/camera.yaml", "--chain", "{h}/pair.toml", "--out", "{tmp}/b.csv"],
     "no marker of the chain (30, 42, 45, DICT_4X4_50) was found in any of the 2 frames"),
]


class TestFirstHourInputs:
    @pytest.mark.parametrize(("argv", "message"), HOSTILE, ids=[f"{a[0]}-{m[:24]}" for a, m in HOSTILE])
    def test_one_line_and_exit_2(self, hostile, lab, tmp_path, capsys, argv, message):
        before = {p: p.read_bytes() for p in hostile.rglob("*") if p.is_file()}
        code, _, err = run(capsys, *(a.format(h=hostile, lab=lab, tmp=tmp_path) for a in argv))
        assert_error_line(code, err, message)
        assert {p: p.read_bytes() for p in hostile.rglob("*") if p.is_file()} == before
        # nothing half-written: only a track's complete CSV of missing_both frames may be left
        left = [p.name for p in tmp_path.rglob("*") if p.is_file()]
        assert left == [] or (message.startswith("no marker") and left in (["w.csv"], ["b.csv"])), left

    def test_a_full_disk_leaves_no_partial_outputs(self, tmp_path, capsys, monkeypatch):
        import errno

        from jointvision.sim import experiment as sim_experiment

        def full(*_args, **_kwargs):
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(sim_experiment, "write_em_log", full)  # after protocol.csv, svg/ and vision.csv
        code, _, err = run(capsys, "simulate", "discrete", "--out", tmp_path / "sim", "--step-deg", "20",
                           "--readings", "2")
        assert_error_line(code, err, "No space left on device")
        assert not (tmp_path / "sim").exists()
        (tmp_path / "old").mkdir()
        (tmp_path / "old" / "notes.txt").write_text("mine\n")
        code, _, err = run(capsys, "simulate", "discrete", "--out", tmp_path / "old", "--step-deg", "20",
                           "--readings", "2")
        assert_error_line(code, err, "No space left on device")
        assert sorted(p.name for p in (tmp_path / "old").iterdir()) == ["notes.txt"]

    @pytest.mark.parametrize("command", ["board", "analyze"])
    def test_a_full_disk_leaves_no_part_of_a_command_s_files(self, tmp_path, capsys, monkeypatch, command):
        import errno

        from jointvision.app import prints, reports

        def full(*_args, **_kwargs):
            raise OSError(errno.ENOSPC, "No space left on device")

        if command == "board":  # the PNG, after the PDF and the SVG
            monkeypatch.setattr(prints, "write_png", full)
            argv = ["board", "--dpi", "72", "--out", tmp_path / "out" / "b.pdf"]
        else:  # the report's HTML, after its tables
            from jointvision.sim.experiment import simulate_continuous

            simulate_continuous(tmp_path / "exp", duration_s=4.0)
            monkeypatch.setattr(reports, "write_html_report", full)
            argv = ["analyze", "continuous", "--vision", tmp_path / "exp" / "vision.csv", "--em",
                    tmp_path / "exp" / "em.csv", "--out", tmp_path / "out"]
        code, _, err = run(capsys, *argv)
        assert_error_line(code, err, "No space left on device")
        assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())

    def test_a_folder_being_written_is_not_taken_twice(self, tmp_path, capsys):
        from jointvision.files import LOCK_NAME, folder_claim

        out = tmp_path / "R"
        out.mkdir()
        (out / LOCK_NAME).write_text(f"{os.getppid()}\n")  # a run that is still going
        code, _, err = run(capsys, "simulate", "continuous", "--out", out, "--duration-s", "1")
        assert_error_line(code, err, f"being written by another run (process {os.getppid()})")
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]
        with pytest.raises(ConfigError, match="another run"), folder_claim(tmp_path / "S"), folder_claim(
                tmp_path / "S"):
            pass
        (out / LOCK_NAME).write_text("999999999\n")  # left by a run that has ended
        with folder_claim(out):
            assert (out / LOCK_NAME).read_text().split()[0] == str(os.getpid())
        assert not (out / LOCK_NAME).exists()
