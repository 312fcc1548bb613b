"""A simulated camera latency measured by 'latency' and removed from the lag between vision and the EM sensor:
the simulated rig's camera delivers its frames 80 ms after their exposure (pipelined, as a real one: the servos
and the EM sensor go on meanwhile); the EM sensor's own mean delay is 4 ms."""

from __future__ import annotations

import tomllib

import pytest
from typer.testing import CliRunner

from jointvision.cli import app

runner = CliRunner()
SWEEP = ["--cycles", "1", "--period-s", "2", "--rest-s", "0.6", "--sim-supersample", "1", "--sim-resolution",
         "320x240", "--sim-camera-latency-s", "0.08"]


def _lag_ms(tmp_path, name, *extra):
    r = runner.invoke(app, ["experiment", "continuous", "--sim", "--out", str(tmp_path / name), *SWEEP, *extra])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["analyze", "continuous", str(tmp_path / name), "--out", str(tmp_path / name / "rep")])
    assert r.exit_code == 0, r.output
    return r.output, tomllib.loads((tmp_path / name / "session.toml").read_text())


@pytest.mark.slow
def test_the_measured_latency_is_removed_from_the_lag(tmp_path):
    r = runner.invoke(app, ["latency", "sim", "--sim-camera-latency-s", "0.08", "--out", str(tmp_path / "l.toml")])
    assert r.exit_code == 0, r.output
    measured = tomllib.loads((tmp_path / "l.toml").read_text())["latency_s"]
    assert abs(measured - 0.08) < 0.005
    raw, _ = _lag_ms(tmp_path, "raw")
    fixed, session = _lag_ms(tmp_path, "fixed", "--latency", str(tmp_path / "l.toml"))
    lag = {k: float(out.split("EM lags vision by ")[1].split(" ms")[0]) for k, out in (("raw", raw), ("fixed", fixed))}
    # without it vision is stamped 80 ms late: the EM seems to lead by 80 less its own 4 ms (measured -78 ms);
    # with it the lag is the EM's own delay (measured -1.1 ms; the lag's resolution on a 2 s sweep is a few ms)
    assert lag["raw"] == pytest.approx(-76.0, abs=8.0)
    assert lag["fixed"] == pytest.approx(4.0, abs=8.0)
    cam = session["devices"]["camera"]
    assert session["devices"]["tracker"]["true_latency_s"] == 0.0
    assert cam["latency_s"] == pytest.approx(measured) and cam["true_latency_s"] == 0.08


@pytest.mark.parametrize("args,message", [
    (["--sim-camera-latency-s", "0.05"], "add --sim"),
    (["--sim", "--sim-em-latency-s", "-1"], "--sim-em-latency-s"),
    (["--sim", "--latency", "nope.toml"], "latency file nope.toml does not exist"),
    (["--sim", "--latency", "l.toml", "--camera-latency-ms", "5"], "not both"),
])
def test_bad_latency_options_are_one_line(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "l.toml").write_text("latency_s = 0.05\n")
    r = runner.invoke(app, ["experiment", "continuous", "--out", "s", *args])
    assert r.exit_code == 2 and message in r.output, r.output
    assert not (tmp_path / "s" / "session.toml").exists()
