import csv
import json
import threading
import urllib.request

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from jointvision.cli import app
from jointvision.errors import ConfigError
from jointvision.sim.experiment import DESIGNED
from jointvision.tendon.model import save_tendon_joint
from jointvision.validation.drawn import LinesRecorder, lines_angle_deg, make_server

runner = CliRunner()


def test_lines_angle():
    assert lines_angle_deg([0, 100, 50, 100, 50, 100, 100, 50]) == pytest.approx(45.0)  # up the image: +
    assert lines_angle_deg([0, 0, 10, 0, 10, 0, 20, 10]) == pytest.approx(-45.0)
    with pytest.raises(ConfigError):
        lines_angle_deg([0, 0, 0, 0, 1, 1, 2, 2])


@pytest.fixture
def image(tmp_path):
    path = tmp_path / "side.png"
    cv2.imwrite(str(path), np.full((150, 200), 200, np.uint8))  # every point on the image
    return path


def test_measure_lines_points(image, tmp_path):
    out = tmp_path / "lines.csv"
    for pts in ("0,100,50,100,50,100,100,50", "0,0,10,0,10,0,20,10"):
        r = runner.invoke(app, ["measure-lines", str(image), "--points", pts, "--out", str(out)])
        assert r.exit_code == 0, r.output
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [round(float(x["angle_deg"]), 3) for x in rows] == [45.0, -45.0]
    r = runner.invoke(app, ["measure-lines", str(image), "--points", "1,2,3", "--out", str(out)])
    assert r.exit_code == 2


def test_page_records_clicks(image, tmp_path):
    server = make_server(LinesRecorder(image, tmp_path / "l.csv"))
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/"
        page = urllib.request.urlopen(url, timeout=5).read().decode()
        assert "data:image/png;base64," in page
        req = urllib.request.Request(url + "angle", data=json.dumps([0, 100, 50, 100, 50, 100, 100, 50]).encode(),
                                     method="POST")
        assert json.loads(urllib.request.urlopen(req, timeout=5).read())["angle_deg"] == pytest.approx(45.0)
        bad = urllib.request.Request(url + "angle", data=b"[1, 2]", method="POST")
        assert "eight" in json.loads(urllib.request.urlopen(bad, timeout=5).read())["error"]
    finally:
        server.shutdown()
    assert (tmp_path / "l.csv").read_text().count("\n") == 2


def test_actuate(tmp_path):
    save_tendon_joint(DESIGNED, tmp_path / "tendon.toml")
    r = runner.invoke(app, ["actuate", "20,-15,0", "--tendon", str(tmp_path / "tendon.toml"), "--out",
                            str(tmp_path / "seq.csv")])
    assert r.exit_code == 0, r.output
    with open(tmp_path / "seq.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(float(x["target_deg"]), int(x["motor"]), x["direction"]) for x in rows] == [
        (20.0, 2, "out"), (0.0, 1, "back"), (-15.0, 1, "out"), (0.0, 2, "back")]
    s1, s2 = DESIGNED.servo_deg(20.0)
    assert float(rows[0]["servo1_deg"]) == pytest.approx(s1) and float(rows[0]["servo2_deg"]) == pytest.approx(s2)
    assert runner.invoke(app, ["actuate", "200", "--tendon", str(tmp_path / "tendon.toml")]).exit_code == 2
