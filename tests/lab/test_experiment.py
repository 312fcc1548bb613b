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
        assert doc["result"]["status"] == "complete" and doc["result"]["servos_safe"] == "confirmed"
        assert doc["result"]["stop_reason"] == "done" and doc["result"]["servos_final_deg"] == [90.0, 90.0]
        drift = doc["result"]["em_clock_drift_ppm"]  # the simulated Aurora keeps its 40 Hz exactly
        assert doc["result"]["em_frame_rate_hz"] == 40.0 and (drift == "nan" or abs(drift) < 100)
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
        assert float(err["calibrated model (fit)"]["rms_error_deg"]) < 1.0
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
    ({"tracker_fail_at_s": 1.6}, DeviceError, "confirmed"),
    ({"camera_fail_at_s": 1.6}, SourceError, "confirmed"),
    ({"servo_fail_after": 7}, DeviceError, "failed"),
])
def test_unplugged_mid_run(tmp_path, fault, error, safe):
    out = tmp_path / "s"
    opts = LabOptions(**SMALL, sim_faults=fault)
    with pytest.raises(error, match="the run stopped at step") as exc:
        lab_app.experiment("discrete", out, opts, FEW)
    doc = tomllib.loads((out / "session.toml").read_text())
    assert doc["result"]["status"] == "stopped" and doc["result"]["servos_safe"] == safe
    assert doc["result"]["stop_reason"] == "device-lost" and doc["result"]["servos_position"] == "safe"
    assert "unplugged" in doc["result"]["reason"] and 0 < doc["result"]["stopped_at_step"] < 13
    for name in ("vision.csv", "em.csv", "commands.csv", "protocol.csv"):
        assert _complete(out / name), name
    commands = _rows(out / "commands.csv")
    if safe == "confirmed":  # the servos went to the safe position (the tendons just taut at 0 deg), confirmed
        assert [(c["step"], c["motor"], float(c["servo_deg"])) for c in commands[-2:]] == [
            ("safe", "1", 90.0), ("safe", "2", 90.0)]
        assert doc["result"]["servos_final_deg"] == [90.0, 90.0]
        assert "at their safe position, confirmed" in str(exc.value)
    else:
        assert "could not be sent to their safe position" in str(exc.value) and commands[-1]["step"] != "safe"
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


def test_the_stop_waits_for_the_servos_at_their_velocity_limit(tmp_path):
    from jointvision.lab.experiment import run_discrete
    from jointvision.sim.rig import sim_rig

    out = tmp_path / "s"
    out.mkdir()
    # slow servos (20 deg/s): at 1.6 s, when the camera is unplugged, they are on their way to a hold
    rig = sim_rig(out, LabOptions(**SMALL, sim_plant={"servo_velocity_deg_s": 20.0},
                                  sim_faults={"camera_fail_at_s": 1.6}))
    servos, real = rig.servos, rig.servos.set_target_deg
    sent = []

    def spy(motor, deg):  # where each servo truly is when it is sent a target
        sent.append((motor, servos.true_deg(motor), deg))
        real(motor, deg)

    servos.set_target_deg = spy
    with pytest.raises(SourceError, match="at their safe position, confirmed by the controller"):
        run_discrete(rig, out, FEW)
    safe = rig.safe_deg
    assert [(m, d) for m, _, d in sent[-2:]] == [(1, safe[0]), (2, safe[1])]
    travel_s = max(abs(here - d) for _, here, d in sent[-2:]) / 20.0
    assert travel_s > 0.2
    doc = tomllib.loads((out / "session.toml").read_text())["result"]
    # the stop ended when the servos were there (polled every 10 ms), well within the travel time + 1 s
    assert travel_s <= doc["stop_took_s"] <= travel_s + 0.02
    assert doc["servos_safe"] == "confirmed" and doc["servos_final_deg"] == list(safe)
    assert [servos.true_deg(1), servos.true_deg(2)] == list(safe) and not any(servos.engaged.values())
    assert doc["ended_s"] == pytest.approx(doc["stopped_s"] + doc["stop_took_s"], abs=1e-6)


def test_a_signal_inside_a_compiled_kernel_is_the_signal(tmp_path, monkeypatch):
    import signal

    from jointvision import stopping
    from jointvision.pipeline.track import Tracker

    real, calls = Tracker.process, {"n": 0}

    def process(self, *a, **k):  # a signal inside a numba kernel surfaces as a SystemError caused by it
        calls["n"] += 1
        if calls["n"] == 12:
            try:
                raise stopping.Stopped(signal.SIGTERM)
            except stopping.Stopped as sig:
                raise SystemError("CPUDispatcher(...) returned a result with an exception set") from sig
        return real(self, *a, **k)

    monkeypatch.setattr(Tracker, "process", process)
    out = tmp_path / "s"
    with pytest.raises(stopping.Stopped) as exc:
        lab_app.experiment("discrete", out, LabOptions(**SMALL), FEW)
    assert exc.value.name == "SIGTERM" and "confirmed by the controller" in exc.value.detail
    doc = tomllib.loads((out / "session.toml").read_text())["result"]
    assert doc["stop_reason"] == "SIGTERM" and doc["servos_safe"] == "confirmed"
    wrapped = RuntimeError("outer")
    wrapped.__context__ = SystemError("inner")
    wrapped.__context__.__cause__ = KeyboardInterrupt()
    assert isinstance(stopping.signal_in(wrapped), KeyboardInterrupt) and stopping.signal_in(ValueError()) is None


@pytest.mark.parametrize("policy", ["hold", "safe"])
def test_vision_loss_policy(tmp_path, policy):
    from jointvision.lab.safety import StopSettings, VisionLost

    out = tmp_path / "s"
    # the markers hidden from 1.2 s on: no usable angle for 1 s (the timeout) stops the run
    opts = LabOptions(**SMALL, sim_plant={"dropouts_s": ((1.2, 100.0),)},
                      stop=StopSettings(vision_loss=policy, vision_timeout_s=1.0))
    with pytest.raises(VisionLost, match="no usable angle for 1.0"):
        lab_app.experiment("discrete", out, opts, FEW)
    doc = tomllib.loads((out / "session.toml").read_text())
    res = doc["result"]
    assert res["stop_reason"] == "vision-lost" and res["servos_safe"] == "confirmed"
    assert doc["settings"]["stop"]["vision_loss"] == policy
    commands = _rows(out / "commands.csv")
    last = {c["motor"]: float(c["servo_deg"]) for c in commands if c["step"] not in ("hold", "safe")}
    held = [last["1"], last["2"]]
    assert held != [90.0, 90.0]  # the run was away from 0 deg when the vision went
    if policy == "hold":  # left where they were last sent, recorded as such
        # (commands.csv keeps 6 significant digits)
        assert res["servos_position"] == "held" and res["servos_final_deg"] == pytest.approx(held, abs=1e-4)
        assert [c["step"] for c in commands[-2:]] == ["hold", "hold"]
    else:
        assert res["servos_position"] == "safe" and res["servos_final_deg"] == [90.0, 90.0]
        assert [c["step"] for c in commands[-2:]] == ["safe", "safe"]


def test_vision_loss_options_are_checked():
    r = runner.invoke(app, ["experiment", "discrete", "--sim", "--out", "x", "--vision-loss", "drop"])
    assert r.exit_code == 2 and "--vision-loss is hold or safe, not 'drop'" in r.output


def test_em_recorder_one_row_per_new_frame_and_its_watchdog(tmp_path):
    from jointvision.lab.experiment import EmRecorder

    seen = np.array([[1.0, 0, 0, 0, 0, 0, 0]])
    gone = np.array([[np.nan] * 7])

    def frame(n, tools=(seen, seen)):
        return ["1", "2"], [0.0, 0.0], [n, n], list(tools), [0.1, 0.1]

    rec = EmRecorder(object(), tmp_path / "em.csv", lambda: 0.0, watchdog_frames=3)
    for n in (5, 5, 6, 7, 7):  # frames read twice are written once
        rec.take(frame(n), 0.0)
    assert rec.log.samples == 3 and rec.reads == 5
    rec.take(frame(8, (gone, gone)), 0.0)
    rec.take(frame(9, (gone, gone)), 0.0)
    with pytest.raises(DeviceError, match="seen neither tool 1 nor 2 for 3 frames"):
        rec.take(frame(10, (gone, gone)), 0.0)
    rec = EmRecorder(object(), tmp_path / "em2.csv", lambda: 0.0, watchdog_frames=3)
    rec.take(frame(1), 0.0)
    rec.take(frame(1), 0.0)
    rec.take(frame(1), 0.0)
    with pytest.raises(DeviceError, match="has not advanced for 3 reads"):
        rec.take(frame(1), 0.0)
    rec.log.close()


def test_em_recorder_is_paced_at_the_frame_rate(tmp_path):
    import time

    from jointvision.lab.experiment import EmRecorder

    class Instant:  # answers at once, a new frame each time (a busy loop would read thousands per second)
        rate_hz = 40.0
        n = 0

        def get_frame(self):
            self.n += 1
            q = np.array([[1.0, 0, 0, 0, 0, 0, 0]])
            return ["1", "2"], [0.0, 0.0], [self.n, self.n], [q, q], [0.1, 0.1]

    trk = Instant()
    rec = EmRecorder(trk, tmp_path / "em.csv", time.monotonic)
    rec.start()
    time.sleep(0.5)
    rec.stop()
    assert 15 <= rec.reads <= 22 and rec.log.samples == rec.reads  # 40 Hz for 0.5 s: 20
