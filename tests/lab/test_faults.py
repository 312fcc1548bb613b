"""Faults injected into simulated lab runs (--sim-fault), each with its expected behaviour: the run stops (or
goes on) as documented in sim.faults, the servos end confirmed where the stop sent them, within the travel at
the velocity limit plus 1 s (a detach: plus the time the controller was away), every file whole, session.toml
true."""

import tomllib

import pytest
from typer.testing import CliRunner

from jointvision.cli import app
from jointvision.errors import ConfigError
from jointvision.sim.faults import parse_sim_faults

from .test_experiment import _complete, _rows

RUN = ["experiment", "discrete", "--sim", "--sim-resolution", "320x240", "--sim-supersample", "1", "--step-deg",
       "10", "--max-deg", "30", "--readings", "3", "--settle-s", "0.1", "--vision-timeout-s", "1.0"]
SERVO_DEG_S = 300.0  # the simulated servos' velocity limit


@pytest.mark.parametrize("fault,reason,message,position,away_s", [
    ("servo-detach@1.5", "device-lost", "detached", "safe", 0.5),
    ("em-freeze@1.5", "device-lost", "frame number has not advanced for 10 reads", "safe", 0.0),
    ("camera-freeze@1.5", "device-lost", "the camera froze", "safe", 0.0),
    ("vision-loss@1.5:5", "vision-lost", "no usable angle for 1.0", "held", 0.0),
])
def test_a_fault_stops_the_run_safely(tmp_path, fault, reason, message, position, away_s):
    out = tmp_path / "s"
    r = CliRunner().invoke(app, [*RUN, "--out", str(out), "--sim-fault", fault])
    assert r.exit_code == 2 and message in r.output, r.output
    assert "confirmed by the controller" in r.output
    doc = tomllib.loads((out / "session.toml").read_text())["result"]
    assert doc["status"] == "stopped" and doc["stop_reason"] == reason and doc["servos_safe"] == "confirmed"
    assert doc["servos_position"] == position and doc["servos_final_deg"] == pytest.approx(
        doc["servos_target_deg"], abs=1e-9)
    if position == "safe":
        assert doc["servos_final_deg"] == [90.0, 90.0]
    # the stop's time: the controller away, then the travel at the velocity limit, plus at most 1 s
    commands = [c for c in _rows(out / "commands.csv") if c["step"] not in ("safe", "hold")]
    last = {c["motor"]: float(c["servo_deg"]) for c in commands}
    travel_s = max(abs(last[m] - t) for m, t in zip(("1", "2"), doc["servos_target_deg"], strict=True)) / SERVO_DEG_S
    assert doc["stop_took_s"] <= away_s + travel_s + 1.0
    t_fault = float(fault.split("@")[1].split(":")[0])
    assert t_fault < doc["stopped_s"] < t_fault + 1.2  # noticed within the watchdog's or timeout's time
    for name in ("vision.csv", "em.csv", "commands.csv", "protocol.csv"):
        assert _complete(out / name), name


def test_a_short_vision_loss_is_ridden_out(tmp_path):
    out = tmp_path / "s"
    r = CliRunner().invoke(app, [*RUN, "--out", str(out), "--sim-fault", "vision-loss@1.0:0.5", "--max-deg", "20"])
    assert r.exit_code == 0, r.output
    doc = tomllib.loads((out / "session.toml").read_text())["result"]
    assert doc["status"] == "complete" and doc["servos_safe"] == "confirmed"
    vision = _rows(out / "vision.csv")
    hidden = [v for v in vision if 1.05 < float(v["t_s"]) < 1.45]
    assert hidden and all(v["angle_deg"] == "" for v in hidden)


def test_fault_specs():
    assert parse_sim_faults(["vision-loss@2:1.5", "servo-detach@3", "em-freeze@4", "camera-freeze@5",
                             "vision-loss@9:1"]) == {
        "dropouts_s": ((2.0, 3.5), (9.0, 10.0)), "servo_detach_s": (3.0, 0.5), "em_freeze_at_s": 4.0,
        "camera_freeze_at_s": 5.0}
    assert parse_sim_faults(["servo-detach@3:5"])["servo_detach_s"] == (3.0, 5.0)
    for bad in ("vision-loss@2", "smoke@1", "em-freeze@x", "em-freeze@1:2", "camera-freeze"):
        with pytest.raises(ConfigError, match="--sim-fault"):
            parse_sim_faults([bad])


def test_sim_fault_needs_the_simulator():
    r = CliRunner().invoke(app, ["experiment", "discrete", "--out", "x", "--sim-fault", "em-freeze@1"])
    assert r.exit_code == 2 and "--sim-fault is for the simulated rig" in r.output
