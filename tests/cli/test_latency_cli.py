"""'jointvision latency': the simulated camera's known latency measured end to end, the files it writes, and the
sources it refuses."""

from __future__ import annotations

import csv
import tomllib

import pytest
from typer.testing import CliRunner

from jointvision.app.latency import COLUMNS
from jointvision.cli import app

runner = CliRunner()


@pytest.mark.parametrize("latency_s", [0.04, 0.08, 0.12])
def test_latency_sim_measures_the_simulated_cameras_latency(tmp_path, latency_s):
    out = tmp_path / "latency.toml"
    r = runner.invoke(app, ["latency", "sim", "--sim-camera-latency-s", str(latency_s), "--out", str(out)])
    assert r.exit_code == 0, r.output
    doc = tomllib.loads(out.read_text())
    # measured: within 0.3 ms at 40, 80 and 120 ms (30 fps, 40 flashes); the goal is 5 ms
    assert abs(doc["latency_s"] - latency_s) < 0.002
    assert doc["sim_camera_latency_s"] == latency_s and doc["flashes"] == 40 and doc["missed"] == 0
    assert doc["uncertainty_s"] < 0.002
    assert "true latency" in r.output
    with (tmp_path / "latency.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == COLUMNS and len(rows) == 40
    assert all(abs(float(row["delay_s"]) - latency_s) < 0.02 for row in rows)


def test_display_latency_is_subtracted(tmp_path):
    out = tmp_path / "l.toml"
    r = runner.invoke(app, ["latency", "sim", "--display-latency-s", "0.02", "--out", str(out)])
    assert r.exit_code == 0, r.output
    doc = tomllib.loads(out.read_text())
    # the simulated screen shows each flip 20 ms late: in the delay, not in the camera's latency
    assert abs(doc["delay_with_display_s"] - 0.10) < 0.002 and abs(doc["latency_s"] - 0.08) < 0.002


@pytest.mark.parametrize("args,message", [
    (["latency", "video.mp4"], "give a live camera's index"),
    (["latency", "sim", "--out", "x.csv"], "give a .toml file"),
    (["latency", "sim", "--flashes", "2"], "--flashes"),
    (["latency", "sim", "--sim-camera-latency-s", "-1"], "--sim-camera-latency-s"),
    (["latency", "sim", "--max-interval-s", "0.2"], "--max-interval-s"),
])
def test_bad_input_is_one_line(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output
    assert not (tmp_path / "latency.toml").exists()


def test_an_existing_result_is_kept(tmp_path):
    out = tmp_path / "latency.toml"
    out.write_text("latency_s = 1.0\n")
    r = runner.invoke(app, ["latency", "sim", "--out", str(out)])
    assert r.exit_code == 2 and "--overwrite" in r.output
    assert out.read_text() == "latency_s = 1.0\n"


class _FakeVideoCapture:
    """cv2.VideoCapture standing in for a camera: the simulated instrument's frames, as a webcam gives them."""

    def __init__(self, _index):
        from tests.live.live_frames import sim_track

        self.images = [f.image for f in sim_track()[0]]
        self.k = 0

    def isOpened(self):  # noqa: N802
        return True

    def set(self, *_a):
        return True

    def get(self, *_a):
        return 0.0

    def read(self):
        import cv2

        img = self.images[self.k % len(self.images)]
        self.k += 1
        return True, cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img

    def release(self):
        pass


def test_track_a_camera_with_its_latency_file(tmp_path, monkeypatch):
    import jointvision.io.capture as capture
    from jointvision.camera.io import write_opencv_yaml
    from jointvision.sim.scenes import sim_camera

    monkeypatch.setattr(capture.cv2, "VideoCapture", _FakeVideoCapture)
    write_opencv_yaml(sim_camera(), tmp_path / "camera.yaml")
    (tmp_path / "latency.toml").write_text("latency_s = 0.0825\n")
    out = tmp_path / "a.csv"
    r = runner.invoke(app, ["track", "0", "--camera", str(tmp_path / "camera.yaml"), "--latency",
                            str(tmp_path / "latency.toml"), "--frames", "5", "--out", str(out)])
    assert r.exit_code == 0, r.output
    with out.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 5
    for row in rows:
        # the frame was exposed 82.5 ms before it arrived; the latency counts from the exposure
        assert float(row["arrival_time_s"]) - float(row["capture_time_s"]) == pytest.approx(0.0825, abs=2e-6)
        assert float(row["latency_ms"]) > 82.5


@pytest.mark.parametrize("args,message", [
    (["--latency", "missing.toml"], "latency file missing.toml does not exist"),
    (["--latency", "bad.toml", "--camera-latency-ms", "10"], "not both"),
    (["--latency", "bad.toml"], "latency_s"),
])
def test_track_latency_bad_input(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text("latency_s = -1\n")
    r = runner.invoke(app, ["track", "sim", "--sim-duration-s", "0.2", *args])
    assert r.exit_code == 2 and message in r.output, r.output


def test_track_sim_with_a_latency_says_it_is_for_a_camera(tmp_path):
    (tmp_path / "l.toml").write_text("latency_s = 0.05\n")
    out = tmp_path / "a.csv"
    r = runner.invoke(app, ["track", "sim", "--sim-duration-s", "0.3", "--latency", str(tmp_path / "l.toml"),
                            "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "is for a live camera" in r.output
    with out.open(newline="") as fh:
        assert "arrival_time_s" not in next(csv.reader(fh))
