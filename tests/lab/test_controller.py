"""The controller (feedforward + PI, anti-windup, limits, safety) on fake devices with an injected clock, the
step-response metrics, the plans, and the closed loop on the simulated rig (small images, short runs)."""

import csv
import math
import tomllib

import numpy as np
import pytest

from jointvision.app import lab as lab_app
from jointvision.devices.clock import ManualClock
from jointvision.devices.servo import FakeServo
from jointvision.errors import ConfigError, DeviceError, MeasurementError, SourceError
from jointvision.lab.controller import ActuationMap, Controller, ControlSettings, Measurement
from jointvision.lab.protocols import targets_plan, trajectory_plan
from jointvision.lab.rig import LabOptions
from jointvision.sim.experiment import DESIGNED
from jointvision.sim.lab import TendonPlant
from jointvision.validation.control import CONTROL_COLUMNS, step_metrics, tracking_errors

from .test_experiment import _complete, _rows

DT = 1 / 30


class FakeLoop:
    """The controller driving FakeServo -> TendonPlant (the as-built joint, unlike the derived model), the
    "vision" the plant's true angle plus seeded noise, on a ManualClock."""

    def __init__(self, settings=ControlSettings(), noise_deg=0.03, **plant):
        self.clock = ManualClock()
        self.servos = FakeServo(DESIGNED.servo_deg(0.0), now=self.clock.now)
        self.plant = TendonPlant(self.servos, **plant)
        self.ctrl = Controller(ActuationMap(DESIGNED), settings)
        self.ctrl.reset(DESIGNED.servo_deg(0.0), 0.0, 0.0)
        self.rng = np.random.default_rng(0)
        self.noise_deg = noise_deg

    def tick(self, target, vision=None):
        self.clock.sleep(DT)
        t = self.clock.now()
        if vision is None:
            vision = Measurement(self.plant.angle_deg(t) + self.rng.normal(0, self.noise_deg), True)
        out = self.ctrl.step(t, target, vision)
        self.servos.set_target_deg(1, out.servo1_deg)
        self.servos.set_target_deg(2, out.servo2_deg)
        return out

    def run(self, target, seconds):
        return [self.tick(target) for _ in range(round(seconds / DT))]


class TestController:
    @pytest.mark.parametrize("target", [10.0, 25.0, -30.0])
    def test_closed_loop_removes_the_feedforward_bias(self, target):
        closed = FakeLoop()
        closed.run(target, 3.0)
        opened = FakeLoop(ControlSettings(open_loop=True))
        opened.run(target, 3.0)
        assert abs(closed.plant.angle_deg(closed.clock.now()) - target) < 0.2
        # the derived model alone misses the as-built plant by degrees (independent: the plant's truth)
        assert abs(opened.plant.angle_deg(opened.clock.now()) - target) > 1.0

    def test_stale_vision_holds_the_last_command(self):
        loop = FakeLoop()
        loop.run(20.0, 2.0)
        last = loop.tick(20.0)
        held = [loop.tick(30.0, Measurement(None, False)) for _ in range(10)]
        assert all(h.status == "hold_vision" for h in held)
        assert all((h.servo1_deg, h.servo2_deg) == (last.servo1_deg, last.servo2_deg) for h in held)
        assert loop.tick(30.0).status == "ok"  # vision back: driving again

    def test_ambiguous_vision_holds_and_is_flagged(self):
        loop = FakeLoop()
        loop.run(-15.0, 1.0)
        last = loop.tick(-15.0)
        out = loop.tick(-15.0, Measurement(12.0, False, ambiguous=True))
        assert out.status == "hold_ambiguous" and out.servo1_deg == last.servo1_deg

    def test_coasting_filter_holds_too(self):
        loop = FakeLoop()
        loop.run(5.0, 1.0)
        last = loop.tick(5.0)
        out = loop.tick(5.0, Measurement(9.0, False))  # a predicted angle, no measurement this frame
        assert out.status == "hold_vision" and out.servo2_deg == last.servo2_deg

    def test_no_vision_for_stall_s_stops(self):
        loop = FakeLoop(ControlSettings(stall_s=0.5))
        loop.run(5.0, 0.5)
        with pytest.raises(MeasurementError, match="no usable angle"):
            for _ in range(30):
                loop.tick(5.0, Measurement(None, False))

    def test_outside_the_joint_limits_it_drives_no_further(self):
        loop = FakeLoop(ControlSettings(joint_limits_deg=(-30.0, 30.0)))
        loop.run(30.0, 2.0)
        before = loop.ctrl._u
        outs = [loop.tick(30.0, Measurement(31.0 + k, True)) for k in range(5)]
        # the vision says the joint is past its limit and below the target is impossible: no further command
        assert all(o.status == "limit" or o.command_deg <= before + 1e-9 for o in outs)
        assert max(o.command_deg for o in outs) <= before + 1e-9
        # pulling back is allowed
        assert loop.tick(0.0, Measurement(31.0, True)).command_deg < before

    def test_servo_rate_and_range_limits(self):
        settings = ControlSettings(servo_rate_deg_s=30.0, servo_limits_deg=(75.0, 105.0))
        loop = FakeLoop(settings)
        outs = loop.run(40.0, 2.0)
        s2 = np.array([o.servo2_deg for o in outs])
        assert np.max(np.abs(np.diff(s2))) <= 30.0 * DT + 1e-9
        assert s2.max() == pytest.approx(105.0) and min(o.servo1_deg for o in outs) >= 75.0

    def test_anti_windup_freezes_the_integral_while_saturated(self):
        loop = FakeLoop(ControlSettings(servo_rate_deg_s=5.0, integral_limit_deg=10.0))
        loop.run(30.0, 1.0)  # the servos crawl: the error stays large, the command saturated at the rate
        assert abs(loop.ctrl.integral_deg) < 2.0  # integrated freely it would sit at its bound, 10
        wound = FakeLoop(ControlSettings(servo_rate_deg_s=1e4, integral_limit_deg=3.0, max_correction_deg=1e4))
        for _ in range(60):  # the joint stuck at 0 deg: unsaturated, the integral stops at its bound
            wound.tick(30.0, Measurement(0.0, True))
        assert wound.ctrl.integral_deg == pytest.approx(3.0)

    def test_bad_settings(self):
        with pytest.raises(ConfigError, match="servo_rate_deg_s"):
            ControlSettings(servo_rate_deg_s=0.0)
        with pytest.raises(ConfigError, match="joint_limits_deg"):
            ControlSettings(joint_limits_deg=(10.0, -10.0))


class TestActuationMap:
    def test_derived_is_the_models_inverse(self):
        assert ActuationMap(DESIGNED).servo_deg(25.0) == DESIGNED.servo_deg(25.0)

    def test_beyond_the_model_range_is_clamped(self):
        assert ActuationMap(DESIGNED).servo_deg(500.0) == DESIGNED.servo_deg(DESIGNED.limit_deg)


class TestStepMetrics:
    def test_first_order_response(self):
        t = np.arange(0, 3, 0.001)
        tau = 0.2
        y = 20 * (1 - np.exp(-t / tau)) + 0.1  # steady error 0.1
        (m,) = step_metrics(t, y, [(0.0, 3.0, 20.0)])
        # 10 -> 90 % of the step (2 and 18 deg) of a first-order lag offset by 0.1 deg
        t10, t90 = -tau * math.log(1 - 1.9 / 20), -tau * math.log(1 - 17.9 / 20)
        assert m.rise_s == pytest.approx(t90 - t10, abs=2e-3)
        assert m.settling_s == pytest.approx(tau * math.log(20 / 0.6), abs=2e-3)  # |20.1 - 20 e - 20| < 0.5
        # a steady offset is no overshoot: a first-order lag never passes its final value
        assert m.overshoot_deg == pytest.approx(0.0, abs=1e-4)
        assert m.steady_error_deg == pytest.approx(0.1, abs=1e-4)

    def test_overshoot_against_the_final_value(self):
        t = np.arange(0, 4, 0.0005)
        zeta, wn = 0.3, 12.0
        wd = wn * math.sqrt(1 - zeta ** 2)
        unit = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t))
        y = 19.0 * unit  # settles 1 deg short of the 20 deg target
        (m,) = step_metrics(t, y, [(0.0, 4.0, 20.0)])
        # a second-order system's peak passes its final value by exp(-zeta pi / sqrt(1 - zeta^2)) of the step
        assert m.overshoot_deg == pytest.approx(19.0 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2)),
                                                rel=1e-3)
        assert m.steady_error_deg == pytest.approx(-1.0, abs=1e-3)

    def test_tracking_split_into_steps_and_holds(self):
        t = np.arange(0, 2, 0.01)
        y = np.where(t < 0.5, 0.0, 10.0) + 0.2  # 0.5 s away from the target, then 0.2 deg off
        metrics = step_metrics(t, y, [(0.0, 2.0, 10.0)])
        e = tracking_errors(t, y, np.full(t.shape, 10.0), [(0.0, 2.0, 10.0)], metrics)
        assert metrics[0].settling_s == pytest.approx(0.5)
        assert e["tracking_rms_steps_deg"] == pytest.approx(9.8) and e["tracking_rms_holds_deg"] == pytest.approx(0.2)
        assert e["tracking_rms_deg"] == pytest.approx(math.sqrt((50 * 9.8 ** 2 + 150 * 0.2 ** 2) / 200))

    def test_never_settling_is_nan(self):
        t = np.linspace(0, 1, 50)
        (m,) = step_metrics(t, np.full(50, 5.0), [(0.0, 1.0, 10.0)])
        assert math.isnan(m.settling_s) and m.steady_error_deg == pytest.approx(-5.0)


class TestPlans:
    def test_targets(self):
        p = targets_plan([10, 25], 3.0)
        assert p.target_deg(0.1) == 10 and p.target_deg(3.1) == 25 and p.end_s == 6.0
        assert p.steps == [(0.0, 3.0, 10.0), (3.0, 6.0, 25.0)]

    def test_trajectory(self, tmp_path):
        path = tmp_path / "traj.csv"
        path.write_text("t_s,angle_deg\n0,0\n1,10\n2,-10\n")
        p = trajectory_plan(path)
        assert p.target_deg(0.5) == pytest.approx(5.0) and p.target_deg(1.5) == pytest.approx(0.0)
        assert p.end_s == 2.0 and p.steps == []

    @pytest.mark.parametrize("text,match", [("t,a\n0,1\n", "columns"), ("t_s,angle_deg\n1,0\n0,1\n", "increasing"),
                                            ("t_s,angle_deg\n0,x\n", "numbers")])
    def test_bad_trajectory(self, tmp_path, text, match):
        path = tmp_path / "traj.csv"
        path.write_text(text)
        with pytest.raises(ConfigError, match=match):
            trajectory_plan(path)


# ---------------------------------------------------------------------------------------------- simulated loop
SMALL = {"sim": True, "sim_resolution": (320, 240), "sim_supersample": 3, "em": False}


@pytest.fixture(scope="module")
def step_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("control") / "s"
    opts = LabOptions(**SMALL, sim_plant={"dropouts_s": ((2.2, 2.7),)})
    progress = []
    res = lab_app.control(out, targets_plan([15.0], 2.5), opts,
                          on_progress=lambda done, total, info: progress.append((done, total)))
    res.progress = progress
    return out, res


class TestSimulatedLoop:
    def test_session_folder_and_control_csv(self, step_session):
        out, res = step_session
        with open(out / "control.csv", newline="") as fh:
            assert next(csv.reader(fh)) == CONTROL_COLUMNS
        assert _complete(out / "control.csv") and len(_rows(out / "control.csv")) == res.ticks > 60
        # progress after every tick, in seconds of the plan's 3 s, ending with the total
        assert len(res.progress) == res.ticks + 1 and res.progress[-1] == (3, 3)
        assert [d for d, _ in res.progress] == sorted(d for d, _ in res.progress)
        doc = tomllib.loads((out / "session.toml").read_text())
        assert doc["kind"] == "control" and doc["result"]["status"] == "complete"
        assert doc["devices"]["plant"]["backlash_deg"] == 0.5
        assert (out / "report" / "report.html").stat().st_size > 10000
        assert _rows(out / "report" / "steps.csv")[0]["target_deg"] == "15.0"

    def test_reaches_the_target_on_the_true_angle(self, step_session):
        out, res = step_session
        (m,) = res.metrics
        # against the plant's truth; at 320x240 the vision itself is biased by up to ~0.3 deg
        assert abs(m.steady_error_deg) < 0.6 and m.settling_s < 1.5

    def test_dropout_holds_the_tip(self, step_session):
        out, _ = step_session
        rows = _rows(out / "control.csv")
        t0 = float(rows[0]["t_s"])
        held = [r for r in rows if r["status"] == "hold_vision"]
        assert len(held) >= 12  # 0.5 s at 30 fps (less the filter's frame at each end)
        truth = [float(r["true_angle_deg"]) for r in rows if 2.0 <= float(r["t_s"]) <= 2.9]
        assert max(truth) - min(truth) < 0.5
        assert all(r["angle_raw_deg"] == "" for r in held) and float(held[0]["t_s"]) - t0 > 1.0

    def test_with_an_em_sensor_the_steps_are_scored_against_it_and_vision(self, tmp_path):
        out = tmp_path / "s"
        res = lab_app.control(out, targets_plan([15.0, -10.0], 1.5), LabOptions(**{**SMALL, "em": True}))
        zero = _rows(out / "protocol.csv")
        assert [r["direction"] for r in zero] == ["zero"]  # the EM's zero: a 0.5 s rest at 0 deg first
        assert float(zero[0]["t_end_s"]) - float(zero[0]["t_start_s"]) >= 0.45
        rows = _rows(out / "report" / "steps.csv")
        against = ["true angle (simulator)", "EM sensor", "vision (filtered)"]
        assert [r["against"] for r in rows] == against * 2
        by = {(r["against"], r["step"]): r for r in rows}
        for step in ("0", "1"):
            truth, em = by[(against[0], step)], by[(against[1], step)]
            # the EM sensor (0.3 deg RMS a sample, zeroed on its own rest) sees the truth's steady error
            assert abs(float(em["steady_error_deg"]) - float(truth["steady_error_deg"])) < 0.3
        assert [m.step for m in res.metrics] == [0, 1]  # the truth's, the first reference
        html = (out / "report" / "report.html").read_text()
        assert "while holding it" in html and "EM sensor" in html

    def test_open_loop_shows_the_models_bias(self, tmp_path):
        res = lab_app.control(tmp_path / "s", targets_plan([30.0], 1.0), LabOptions(**SMALL),
                                ControlSettings(open_loop=True))
        assert abs(res.metrics[0].steady_error_deg) > 2.0
        assert {r["mode"] for r in _rows(tmp_path / "s" / "control.csv")} == {"open_loop"}


@pytest.mark.parametrize("fault,error,safe", [
    ({"camera_fail_at_s": 1.0}, SourceError, "confirmed"),
    ({"servo_fail_after": 30}, DeviceError, "failed"),
])
def test_device_failure_mid_run(tmp_path, fault, error, safe):
    out = tmp_path / "s"
    with pytest.raises(error, match="the run stopped"):
        lab_app.control(out, targets_plan([10.0], 3.0), LabOptions(**SMALL, sim_faults=fault))
    doc = tomllib.loads((out / "session.toml").read_text())
    assert doc["result"]["status"] == "stopped" and doc["result"]["servos_safe"] == safe
    assert _complete(out / "control.csv") and _complete(out / "commands.csv")
    if safe == "confirmed":
        assert [(c["step"], float(c["servo_deg"])) for c in _rows(out / "commands.csv")[-2:]] == [
            ("safe", 90.0), ("safe", 90.0)]


def test_ctrl_c_sends_the_servos_safe(tmp_path, monkeypatch):
    from jointvision.lab.controller import Controller as C

    calls = {"n": 0}
    real = C.step

    def interrupted(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 20:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(C, "step", interrupted)
    out = tmp_path / "s"
    with pytest.raises(KeyboardInterrupt):
        lab_app.control(out, targets_plan([10.0], 3.0), LabOptions(**SMALL))
    doc = tomllib.loads((out / "session.toml").read_text())
    assert doc["result"]["status"] == "stopped" and doc["result"]["servos_safe"] == "confirmed"
    assert doc["result"]["stop_reason"] == "SIGINT"
    assert len(_rows(out / "control.csv")) == 19 and _complete(out / "control.csv")
    assert [c["step"] for c in _rows(out / "commands.csv")[-2:]] == ["safe", "safe"]


def test_outputs_checked_before_any_device(step_session):
    out, _ = step_session
    with pytest.raises(ConfigError, match="exists"):
        lab_app.control(out, targets_plan([5.0], 1.0), LabOptions(**SMALL))


class TestCli:
    def test_targets_on_the_simulator(self, tmp_path):
        from typer.testing import CliRunner

        from jointvision.cli import app

        out = tmp_path / "s"
        r = CliRunner().invoke(app, ["control", "--out", str(out), "--targets", "-5,5", "--hold-s", "0.8", "--sim",
                                     "--sim-resolution", "320x240", "--sim-supersample", "3", "--no-em"])
        assert r.exit_code == 0, r.output
        assert "-5.0 deg: rise" in r.output and "5.0 deg: rise" in r.output
        steps = _rows(out / "report" / "steps.csv")
        assert [(float(s["target_deg"]), s["against"]) for s in steps] == [
            (t, a) for t in (-5.0, 5.0) for a in ("true angle (simulator)", "vision (filtered)")]

    def test_streams_every_frame(self, tmp_path):
        """--udp (as --publish and --serve): each tracked frame of the run goes to the live outputs."""
        import json
        import socket

        from typer.testing import CliRunner

        from jointvision.cli import app

        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(2.0)
        out = tmp_path / "s"
        r = CliRunner().invoke(app, ["control", "--out", str(out), "--to", "5", "--hold-s", "0.5", "--sim",
                                     "--sim-resolution", "320x240", "--sim-supersample", "3", "--no-em",
                                     "--udp", f"127.0.0.1:{rx.getsockname()[1]}"])
        assert r.exit_code == 0, r.output
        got = {}
        try:
            while True:
                m = json.loads(rx.recv(65536))
                got[m["frame"]] = m
        except TimeoutError:
            pass
        rx.close()
        vision = _rows(out / "vision.csv")
        assert len(vision) > 10 and len(got) == len(vision)
        for row in vision:
            m = got[int(row["frame"])]
            if row["angle_deg"]:  # the CSV keeps 6 significant digits
                assert m["position"][0] == pytest.approx(math.radians(float(row["angle_deg"])), rel=1e-5)
            else:
                assert m["valid"] is False

    @pytest.mark.parametrize("args,match", [
        (["--to", "5", "--targets", "1,2"], "give one of"),
        ([], "give one of"),
        (["--trajectory", "missing.csv"], "cannot read the trajectory"),
        (["--to", "5"], "a lab run needs --camera"),
        (["--protocol", "zigzag"], "discrete or continuous"),
        (["--to", "5", "--sim", "--hold-s", "0"], "--hold-s"),
    ])
    def test_bad_input_is_one_line(self, tmp_path, capsys, args, match):
        from jointvision.cli import main

        code = main(["control", "--out", str(tmp_path / "s"), *args])
        err = capsys.readouterr().err.strip()
        assert code == 2 and err.startswith("error: ") and match in err and "\n" not in err


class TestSimulatedPlant:
    """The plant's parts for control, each against the plant without it."""

    def _plant(self, **kw):
        clock = ManualClock()
        servos = FakeServo(DESIGNED.servo_deg(0.0), velocity_deg_s=1e6, now=clock.now)
        return clock, servos, TendonPlant(servos, play_deg=0.0, **kw)

    def _drive(self, clock, servos, plant, angle, seconds=1.0):
        s1, s2 = DESIGNED.servo_deg(angle)
        servos.set_target_deg(1, s1)
        servos.set_target_deg(2, s2)
        clock.sleep(seconds)
        return plant.angle_deg(clock.now())

    def test_servo_dead_band(self):
        clock = ManualClock()
        s = FakeServo((90.0, 90.0), now=clock.now, dead_band_deg=0.2)
        s.set_target_deg(1, 90.15)
        clock.sleep(1.0)
        assert s.position_deg(1) == 90.0 and len(s.commands) == 1
        s.set_target_deg(1, 90.3)
        clock.sleep(1.0)
        assert s.position_deg(1) == pytest.approx(90.3)

    def test_compliance_falls_short_by_its_fraction(self):
        rigid = self._drive(*self._plant(tau_s=1e-3), 30.0)
        elastic = self._drive(*self._plant(tau_s=1e-3, compliance=0.05), 30.0)
        # where the pulling tendon alone holds the joint it falls short by the whole fraction; where both tendons
        # are too short (the as-built plant at 30 deg) it settles midway, short by half of it
        assert 0.95 * rigid - 1e-6 <= elastic <= 0.975 * rigid + 1e-6 and rigid > 20.0

    def test_elastic_lag_is_first_order(self):
        clock, servos, plant = self._plant(tau_s=0.1)
        final = self._drive(*self._plant(tau_s=1e-3), 20.0)
        at_tau = self._drive(clock, servos, plant, 20.0, 0.1)
        assert at_tau == pytest.approx(final * (1 - math.exp(-1)), rel=0.03)

    def test_backlash_swallows_a_small_reversal(self):
        clock, servos, plant = self._plant(backlash_deg=1.0)
        a = self._drive(clock, servos, plant, 20.0)
        s1, s2 = servos.target_deg(1), servos.target_deg(2)
        servos.set_target_deg(2, s2 - 0.8)  # motor 2 pays out less than the backlash: its tendon stays
        servos.set_target_deg(1, s1 + 0.8)
        clock.sleep(0.5)
        assert plant.angle_deg(clock.now()) == pytest.approx(a, abs=1e-9)
        servos.set_target_deg(2, s2 - 3.0)
        servos.set_target_deg(1, s1 + 3.0)
        clock.sleep(0.5)
        assert plant.angle_deg(clock.now()) < a - 1.0

    def test_camera_latency_and_dropout(self):
        from jointvision.sim.lab import RenderedCamera, SimView

        clock = ManualClock()
        cam = RenderedCamera(lambda t: 0.0, view=SimView(160, 120, 30.0), now=clock.now, sleep=clock.sleep,
                             latency_s=0.03, dropouts_s=((0.05, 0.1),))
        f0, f1, f2 = cam.read(), cam.read(), cam.read()
        assert f0.arrival_s - f0.t_s == pytest.approx(0.03) and clock.now() == pytest.approx(f2.t_s + 0.03)
        assert f1.t_s == pytest.approx(1 / 30) and np.ptp(f1.image) > 50
        assert np.ptp(f2.image) == 0  # captured at 0.067 s, in the dropout: no markers


def test_a_vision_loss_holds_the_servos_where_they_are(tmp_path):
    from jointvision.lab.safety import StopSettings, VisionLost

    out = tmp_path / "s"
    opts = LabOptions(**SMALL, sim_plant={"dropouts_s": ((1.5, 100.0),)},
                      stop=StopSettings(vision_timeout_s=0.5))
    with pytest.raises(VisionLost, match="no usable angle"):
        lab_app.control(out, targets_plan([15.0], 5.0), opts)
    doc = tomllib.loads((out / "session.toml").read_text())["result"]
    assert doc["stop_reason"] == "vision-lost" and doc["servos_position"] == "held"
    assert doc["servos_safe"] == "confirmed" and doc["servos_final_deg"] != [90.0, 90.0]
    held = [r for r in _rows(out / "control.csv") if r["status"] == "hold_vision"]
    last = _rows(out / "control.csv")[-1]  # the controller held its last command until the timeout
    # (within the simulated servos' 0.1 deg dead band: a command that close does not move them)
    assert held and doc["servos_final_deg"] == pytest.approx(
        [float(last["servo1_deg"]), float(last["servo2_deg"])], abs=0.1)
