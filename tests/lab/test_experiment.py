"""'jointvision experiment' on the simulated rig (small images, few holds, simulated time): the session folder,
its analysis, and devices unplugged mid-run."""

import csv
import tomllib

import numpy as np
import pytest
from typer.testing import CliRunner

from jointvision.app import lab as lab_app
from jointvision.cli import app
from jointvision.errors import DeviceError, SourceError
from jointvision.lab.experiment import ContinuousSettings, DiscreteSettings
from jointvision.lab.rig import LabOptions

runner = CliRunner()
# 3 x 3 subsamples a pixel: fewer bias the corners (aliased edges) by up to 2 deg at this size
SMALL = {"sim": True, "sim_resolution": (320, 240), "sim_supersample": 3, "sim_fps": 15.0}
FEW = DiscreteSettings(step_deg=10.0, max_deg=30.0, readings=3, settle_s=0.1)


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _complete(path):
    """Every line of a CSV has the header's number of fields."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return len(rows) >= 1 and all(len(r) == len(rows[0]) for r in rows)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab") / "s"
    progress = []
    res = lab_app.experiment("discrete", out, LabOptions(**SMALL), FEW,
                             on_progress=lambda done, total, info: progress.append((done, total, info)))
    res.progress = progress
    return out, res


class TestDiscreteRun:
    def test_session_folder(self, session):
        out, res = session
        doc = tomllib.loads((out / "session.toml").read_text())
        assert doc["result"]["status"] == "complete" and doc["result"]["servos_safe"]
        assert doc["settings"]["readings"] == 3 and doc["files"]["tendon"] == "tendon.toml"
        assert doc["devices"]["tracker"]["kind"] == "simulated"
        # the simulated run, in simulated time, is still placed in the calendar (it read 1970-01-01)
        import datetime

        start = datetime.datetime.fromisoformat(doc["clock"]["wall_start"].replace("Z", "+00:00"))
        assert abs((datetime.datetime.now(datetime.UTC) - start).total_seconds()) < 3600
        protocol = _rows(out / "protocol.csv")
        assert [float(p["target_deg"]) for p in protocol] == [0, 10, 20, 30, 20, 10, 0, -10, -20, -30, -20, -10, 0]
        # progress as it goes, with the known total: every hold begun, then the end
        assert [(d, t) for d, t, _ in res.progress] == [(k, 13) for k in range(14)]
        assert res.progress[3][2] == "hold 4/13 at 30 deg"
        assert protocol[0]["direction"] == "zero" and protocol[4]["direction"] == "back"
        commands = _rows(out / "commands.csv")
        assert len(commands) == 2 * 13 + 2 and commands[-1]["step"] == "safe"
        vision = _rows(out / "vision.csv")
        t = np.array([float(v["t_s"]) for v in vision])
        assert np.all(np.diff(t) > 0)
        # every hold has its readings, on the clock the EM samples share
        for p in protocol:
            inside = [v for v in vision if float(p["t_start_s"]) <= float(v["t_s"]) < float(p["t_end_s"])
                      and v["angle_deg"]]
            assert len(inside) == 3
        em_t = np.array([float(r["t_s"]) for r in _rows(out / "em.csv")])
        assert em_t.min() < float(protocol[0]["t_start_s"]) and em_t.max() > float(protocol[-1]["t_end_s"]) - 0.05

    def test_analyze_the_session_recovers_the_truth(self, session, tmp_path):
        out, _ = session
        r = runner.invoke(app, ["analyze", "discrete", str(out), "--out", str(tmp_path / "rep")])
        assert r.exit_code == 0, r.output
        err = {e["method"]: e for e in _rows(tmp_path / "rep" / "errors.csv")}
        # the derived model misses the joint as built; the calibrated model fits it
        assert float(err["tendon kinematic model"]["rms_error_deg"]) > 2.0
        assert float(err["calibrated model"]["rms_error_deg"]) < 1.0
        steps = {int(s["step"]): s for s in _rows(tmp_path / "rep" / "steps.csv")}
        vision = _rows(out / "vision.csv")
        for p in _rows(out / "protocol.csv"):
            truth = [float(v["true_angle_deg"]) for v in vision
                     if float(p["t_start_s"]) <= float(v["t_s"]) < float(p["t_end_s"]) and v["angle_deg"]]
            s = steps[int(p["step"])]
            # vision within its noise of the truth; EM (0.3 deg RMS) within its own
            assert abs(float(s["vision_mean_deg"]) - np.mean(truth)) < 0.5
            assert abs(float(s["em_mean_deg"]) - np.mean(truth)) < 0.6
        # the plant's play shows as hysteresis between the visits
        hyst = {float(h["target_deg"]): h for h in _rows(tmp_path / "rep" / "hysteresis.csv")}
        assert float(hyst[20.0]["vision_back_minus_out_deg"]) > 0.2
        assert float(hyst[-20.0]["vision_back_minus_out_deg"]) < -0.2

    def test_outputs_checked_before_any_device(self, session):
        out, _ = session
        r = runner.invoke(app, ["experiment", "discrete", "--sim", "--out", str(out)])
        assert r.exit_code == 2 and "exists" in r.output and len(r.output.strip().splitlines()) == 1

    def test_lab_run_needs_its_files(self, tmp_path):
        r = runner.invoke(app, ["experiment", "discrete", "--out", str(tmp_path / "s")])
        assert r.exit_code == 2 and "--camera, --joint, --tendon, --servos" in r.output


@pytest.mark.parametrize("fault,error,safe", [
    ({"tracker_fail_at_s": 1.6}, DeviceError, True),
    ({"camera_fail_at_s": 1.6}, SourceError, True),
    ({"servo_fail_after": 7}, DeviceError, False),
])
def test_unplugged_mid_run(tmp_path, fault, error, safe):
    out = tmp_path / "s"
    opts = LabOptions(**SMALL, sim_faults=fault)
    with pytest.raises(error, match="the run stopped at step") as exc:
        lab_app.experiment("discrete", out, opts, FEW)
    doc = tomllib.loads((out / "session.toml").read_text())
    assert doc["result"]["status"] == "stopped" and doc["result"]["servos_safe"] is safe
    assert "unplugged" in doc["result"]["reason"] and 0 < doc["result"]["stopped_at_step"] < 13
    for name in ("vision.csv", "em.csv", "commands.csv", "protocol.csv"):
        assert _complete(out / name), name
    commands = _rows(out / "commands.csv")
    if safe:  # the servos went to the safe position: the tendons just taut at 0 deg
        assert [(c["step"], c["motor"], float(c["servo_deg"])) for c in commands[-2:]] == [
            ("safe", "1", 90.0), ("safe", "2", 90.0)]
        assert "sent to their safe position" in str(exc.value)
    else:
        assert "could not be sent to its safe position" in str(exc.value)
    assert len(_rows(out / "protocol.csv")) == doc["result"]["holds"] >= 2


def test_continuous_run_and_its_lag(tmp_path):
    out = tmp_path / "c"
    res = lab_app.experiment("continuous", out, LabOptions(**SMALL),
                               ContinuousSettings(amplitude_deg=30.0, period_s=2.5, cycles=1, rest_s=0.8,
                                                  settle_s=0.3))
    assert res.holds == 2
    r = runner.invoke(app, ["analyze", "continuous", str(out)])
    assert r.exit_code == 0, r.output
    lag = _rows(out / "report" / "lag.csv")[0]
    assert abs(float(lag["lag_s"])) < 0.005  # one clock: no lag
    stats = {s["alignment"]: s for s in _rows(out / "report" / "errors.csv")}
    assert float(stats["after the lag"]["rms_error_deg"]) < 1.0 and "after the lag, at rest" in stats


def test_taut_finds_where_each_tendon_becomes_taut(tmp_path):
    from dataclasses import replace

    from jointvision.lab.experiment import TautSettings
    from jointvision.sim.experiment import DESIGNED
    from jointvision.tendon.model import load_tendon_joint, save_tendon_joint

    # the file's guesses are off; the simulated joint's tendons are just taut at servo 90 deg
    path = tmp_path / "tendon.toml"
    save_tendon_joint(replace(DESIGNED, motor1=replace(DESIGNED.motor1, taut_deg=88.0),
                              motor2=replace(DESIGNED.motor2, taut_deg=91.0)), path)
    res = lab_app.taut(path, LabOptions(**SMALL),
                         TautSettings(slack_deg=4.0, step_deg=1.0, readings=3, settle_s=0.1))
    joint = load_tendon_joint(path)
    # found to 0.01 and 0.07 deg; the plant's friction play is 0.25 deg of servo each way
    assert joint.motor1.taut_deg == pytest.approx(90.0, abs=0.25)
    assert joint.motor2.taut_deg == pytest.approx(90.0, abs=0.25)
    assert [r.motor for r in res] == [1, 2] and joint.geometry == DESIGNED.geometry
