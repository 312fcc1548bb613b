"""Devices of a lab run: the session clock, the servos (fake and Phidget), the EM tracker's frame-number time
stamps, the replay and simulated trackers."""

import math
import sys
import time

import numpy as np
import pytest

from jointvision.devices.clock import HostClock, ManualClock
from jointvision.devices.ndi import FrameClock, ReplayTracker, SimulatedTracker, record_em
from jointvision.devices.servo import FakeServo, PhidgetServo, ServoChannel, load_servo_channels
from jointvision.errors import ConfigError, DeviceError
from jointvision.validation.em import em_joint_angles, read_em_csv


def test_host_clock_counts_from_the_start():
    ticks = iter([100.0, 100.25, 101.5])
    clock = HostClock(monotonic=lambda: next(ticks), wall=lambda: 1.7e9)
    assert clock.now() == pytest.approx(0.25) and clock.now() == pytest.approx(1.5)
    assert clock.wall_start_iso().startswith("2023-11-14T22:13:20")


def test_manual_clock_keeps_the_wall_start():
    clock = ManualClock(wall=lambda: 1.7e9 + 0.25)
    clock.sleep(5.0)
    assert clock.now() == 5.0 and clock.wall_start_iso() == "2023-11-14T22:13:20.250Z"


class TestFakeServo:
    def test_moves_at_its_velocity_and_keeps_commands(self):
        clock = ManualClock()
        s = FakeServo((90.0, 90.0), velocity_deg_s=100.0, now=clock.now)
        s.set_target_deg(2, 110.0)
        clock.sleep(0.1)
        assert s.position_deg(2) == pytest.approx(100.0) and s.position_deg(1) == 90.0
        clock.sleep(0.5)
        assert s.position_deg(2) == pytest.approx(110.0)
        assert s.commands == [(0.0, 2, 110.0)]

    def test_unplugged(self):
        s = FakeServo(now=ManualClock().now, fail_after=1)
        s.set_target_deg(1, 80.0)
        with pytest.raises(DeviceError, match="unplugged"):
            s.set_target_deg(1, 70.0)

    def test_channel_range(self):
        s = FakeServo(now=ManualClock().now, channels={1: ServoChannel(0, max_position_deg=120.0),
                                                       2: ServoChannel(1)})
        with pytest.raises(ConfigError, match="outside its range"):
            s.set_target_deg(1, 150.0)


class _FakePhidget:
    """phidget22's RCServo as far as the driver uses it; ``attached`` False: every open times out."""

    class Exc(Exception):
        def __init__(self, code, details):
            super().__init__(details)
            self.code, self.details = code, details

    class Codes:
        EPHIDGET_TIMEOUT = 3

    def __init__(self, attached=True):
        self.attached = attached
        self.made = []

    def module(self):
        outer = self

        class RCServo:
            def __init__(self):
                self.calls = []
                self.engaged = False
                outer.made.append(self)

            moving = False

            def __getattr__(self, name):
                if name.startswith("set") or name in ("enableFailsafe", "resetFailsafe"):
                    return lambda *a: self.calls.append((name, *a))
                raise AttributeError(name)

            def setOnAttachHandler(self, h):  # noqa: N802
                self.on_attach = h

            def setOnDetachHandler(self, h):  # noqa: N802
                self.on_detach = h

            def setOnTargetPositionReachedHandler(self, h):  # noqa: N802
                self.on_reached = h

            def getIsMoving(self):  # noqa: N802
                return self.moving

            def getMinFailsafeTime(self):  # noqa: N802
                return 500

            def openWaitForAttachment(self, ms):  # noqa: N802
                self.calls.append(("open", ms))
                if not outer.attached:
                    raise outer.Exc(3, "No Phidgets were detected at all.")

            def setEngaged(self, on):  # noqa: N802
                self.engaged = on
                self.calls.append(("setEngaged", on))

            def getEngaged(self):  # noqa: N802
                return self.engaged

            def getPosition(self):  # noqa: N802
                return 91.5

            def close(self):
                self.calls.append(("close",))

        return RCServo, self.Exc, self.Codes


class TestPhidgetServo:
    CHANNELS = {1: ServoChannel(0, serial_number=123, hub_port=2, min_position_deg=30.0, max_position_deg=150.0,
                                velocity_limit_deg_s=200.0),
                2: ServoChannel(1, serial_number=123, hub_port=2)}

    def test_configures_each_channel(self):
        fake = _FakePhidget()
        s = PhidgetServo(self.CHANNELS, 0.5, module=fake.module())
        calls = fake.made[0].calls
        assert ("setDeviceSerialNumber", 123) in calls and ("setHubPort", 2) in calls and ("setChannel", 0) in calls
        assert ("open", 500) in calls and ("setMinPosition", 30.0) in calls and ("setVelocityLimit", 200.0) in calls
        s.set_target_deg(1, 95.0)
        assert ("setTargetPosition", 95.0) in fake.made[0].calls and fake.made[0].engaged
        assert s.position_deg(1) == 91.5
        with pytest.raises(ConfigError, match="outside its range"):
            s.set_target_deg(1, 20.0)
        s.close()
        assert ("close",) in fake.made[1].calls

    def test_a_detach_is_noticed_and_an_attach_applies_the_settings_again(self):
        fake = _FakePhidget()
        s = PhidgetServo(self.CHANNELS, 0.5, module=fake.module())
        rc = fake.made[0]
        s.check()
        rc.on_detach(rc)  # the library's thread: the controller unplugged
        with pytest.raises(DeviceError, match="motor 1 was detached"):
            s.check()
        with pytest.raises(DeviceError, match="detached"):
            s.set_target_deg(1, 95.0)
        assert not s.wait_attached(0.0)
        before = rc.calls.count(("setVelocityLimit", 200.0))
        rc.on_attach(rc)  # back, reset: its limits, pulse widths, velocity and acceleration set again
        assert rc.calls.count(("setVelocityLimit", 200.0)) == before + 1 and ("setMinPulseWidth", 1000.0) in rc.calls
        assert s.wait_attached(0.0)
        s.check()
        s.set_target_deg(1, 95.0)

    def test_motion_reported_by_the_controller_and_disengaged(self):
        fake = _FakePhidget()
        s = PhidgetServo(self.CHANNELS, 0.5, module=fake.module())
        rc = fake.made[0]
        rc.moving = True
        s.set_target_deg(1, 95.0)
        assert s.is_moving(1)
        rc.on_reached(rc, 95.0)  # TargetPositionReached: the pulse width is at its target
        assert not s.is_moving(1)
        s.disengage()
        assert not rc.engaged and not fake.made[1].engaged

    def test_failsafe_and_its_heartbeat(self):
        fake = _FakePhidget()
        t = [0.0]
        channels = {1: ServoChannel(0, failsafe_ms=300), 2: ServoChannel(1, failsafe_ms=900)}
        s = PhidgetServo(channels, 0.5, module=fake.module(), monotonic=lambda: t[0])
        assert not any(c[0] == "enableFailsafe" for c in fake.made[0].calls)  # not before a run is live
        s.start_failsafe()
        # at least the controller's minimum (500 ms here)
        assert ("enableFailsafe", 500) in fake.made[0].calls and ("enableFailsafe", 900) in fake.made[1].calls
        t[0] = 0.05
        s.check()
        assert ("resetFailsafe",) not in fake.made[0].calls
        t[0] = 0.11  # a third of the shortest failsafe time passed: the timers are reset
        s.check()
        assert fake.made[0].calls.count(("resetFailsafe",)) == 1 and ("resetFailsafe",) in fake.made[1].calls

    def test_no_device_fails_in_bounded_time_naming_libusb(self):
        fake = _FakePhidget(attached=False)
        with pytest.raises(DeviceError, match=r"motor 1 \(serial number 123, hub port 2, channel 0\).*0.5 s.*libusb"):
            PhidgetServo(self.CHANNELS, 0.5, module=fake.module())

    def test_missing_library_names_the_extra(self, monkeypatch):
        monkeypatch.setitem(sys.modules, "Phidget22", None)
        monkeypatch.setitem(sys.modules, "Phidget22.Devices", None)
        monkeypatch.setitem(sys.modules, "Phidget22.Devices.RCServo", None)
        with pytest.raises(DeviceError, match=r"jointvision\[hardware\].*libusb"):
            PhidgetServo(self.CHANNELS)

    def test_native_library_missing_at_the_first_channel(self):
        fake = _FakePhidget()

        def no_library():
            raise OSError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")

        with pytest.raises(DeviceError, match=r"does not load \(libusb-1.0.so.0: cannot open.*apt-get install"):
            PhidgetServo(self.CHANNELS, 0.5, module=(no_library, fake.Exc, fake.Codes))

    def test_real_library_without_a_device(self):
        pytest.importorskip("Phidget22.Devices.RCServo")
        import ctypes.util

        # with libusb the library waits the time asked for the absent device (how long it took is not a unit
        # test's to judge); without it the library does not load, and the error names what is missing
        expected = r"within 0\.3 s.*libusb" if ctypes.util.find_library("usb-1.0") else r"does not load.*libusb"
        with pytest.raises(DeviceError, match=expected):
            PhidgetServo({1: ServoChannel(0, serial_number=4242)}, attach_timeout_s=0.3)


def test_servo_file(tmp_path):
    (tmp_path / "s.toml").write_text("[motor1]\nchannel = 0\nserial_number = 7\n[motor2]\nchannel = 1\n"
                                     "max_position_deg = 160.0\n")
    ch = load_servo_channels(tmp_path / "s.toml")
    assert ch[1].serial_number == 7 and ch[2].max_position_deg == 160.0
    (tmp_path / "s.toml").write_text("[motor1]\nchannel = 0\n")
    with pytest.raises(ConfigError, match="motor2"):
        load_servo_channels(tmp_path / "s.toml")


class TestFrameNumberTimeStamps:
    def test_frame_clock_takes_the_least_delayed_read(self):
        fc = FrameClock(40.0)
        assert fc.stamp(0, 0.030) == pytest.approx(0.030)
        assert fc.stamp(1, 0.027) == pytest.approx(0.027)  # 2 ms after its measurement: the offset moves back
        assert fc.stamp(2, 0.090) == pytest.approx(0.052)

    def test_recorded_samples_carry_their_measurement_time(self, tmp_path):
        clock = ManualClock()
        rng = np.random.default_rng(1)
        delays = rng.uniform(0.0005, 0.030, 400)  # each read 0.5-30 ms after the measurement
        def angle(t):
            return 0.0 if t < 0.5 else 30 * math.sin(t - 0.5)

        trk = SimulatedTracker(angle, now=clock.now, sleep=clock.sleep, latency_s=lambda k: delays[k % 400],
                               catch_up=True)
        n = record_em(trk, tmp_path / "em.csv", 5.0, rate_hz=40.0, now=clock.now, sleep=clock.sleep)
        assert n >= 190
        rec = read_em_csv(tmp_path / "em.csv")
        measured = np.array(trk.measured_at[: rec.t_s.size])
        err = rec.t_s - measured
        assert np.abs(err[20:]).max() < 0.002  # the device's frame numbers: within 2 ms
        import csv

        with open(tmp_path / "em.csv", newline="") as fh:
            reads = np.array([float(r["read_time_s"]) for r in csv.DictReader(fh) if r["port"] == "1"])
        assert (reads[: measured.size] - measured).max() > 0.02  # stamping at the read is tens of ms late
        em = em_joint_angles(rec, "1", "2", axis=np.array([0.0, 1.0, 0.0]), zero_mask=rec.t_s < 0.4)
        assert np.nanmax(np.abs(em.angle_deg - [angle(t) for t in measured])) < 0.01

    def test_unplugged_tracker_keeps_the_rows(self, tmp_path):
        clock = ManualClock()
        trk = SimulatedTracker(lambda t: 0.0, now=clock.now, sleep=clock.sleep, fail_after=12)
        with pytest.raises(DeviceError, match="unplugged"):
            record_em(trk, tmp_path / "em.csv", 5.0, now=clock.now, sleep=clock.sleep)
        lines = (tmp_path / "em.csv").read_text().splitlines()
        assert len(lines) == 1 + 2 * 12 and all(len(x.split(",")) == 13 for x in lines)


def test_replay_tracker_replays_a_recording(tmp_path):
    clock = ManualClock()
    trk = SimulatedTracker(lambda t: 20 * math.sin(3 * t), now=clock.now, sleep=clock.sleep, noise_deg=0.2)
    record_em(trk, tmp_path / "a.csv", 1.0, now=clock.now, sleep=clock.sleep)
    replay = ReplayTracker(tmp_path / "a.csv", now=clock.now, sleep=clock.sleep)
    with pytest.raises(DeviceError, match="ended"):
        record_em(replay, tmp_path / "b.csv", 10.0, now=clock.now, sleep=clock.sleep)
    a, b = read_em_csv(tmp_path / "a.csv"), read_em_csv(tmp_path / "b.csv")
    assert np.array_equal(a.frame, b.frame)
    assert np.allclose(a.tools["2"].quaternion, b.tools["2"].quaternion, atol=1e-9)
    assert np.allclose(np.diff(a.t_s), np.diff(b.t_s), atol=1e-5)  # at the recorded pace


def test_simulated_tracker_on_a_thread_with_the_host_clock(tmp_path):
    from jointvision.lab.experiment import EmRecorder

    clock = HostClock()
    trk = SimulatedTracker(lambda t: 10.0, now=clock.now)
    rec = EmRecorder(trk, tmp_path / "em.csv", clock.now)
    rec.start()
    time.sleep(0.3)
    rec.stop()
    em = read_em_csv(tmp_path / "em.csv")
    # consecutive device frames, 25 ms apart on the host clock (the offset settles on the least delayed read;
    # on a busy machine a thread woken late moves it by a few ms before it settles)
    # (a frame not read in time is gone, as on the device: then 50 ms)
    steps = np.diff(em.t_s) / 0.025
    assert 4 <= em.t_s.size <= 14 and np.all(np.abs(steps - np.round(steps)) < 0.2) and np.all(steps >= 0.8)
    assert np.median(np.abs(steps - np.round(steps))) < 0.02


def test_frame_clock_drift_against_the_host_clock():
    rng = np.random.default_rng(5)
    fc = FrameClock(40.0)
    for k in range(400):  # 10 s of frames that come at 40.04 Hz, not 40: each read 1-20 ms late
        fc.stamp(1000 + k, k / 40.04 + rng.uniform(0.001, 0.020))
    # the frame numbers run 1000 ppm fast against the host clock
    assert fc.drift_ppm() == pytest.approx(1e6 * (1 - 40.04 / 40.0), abs=30)
    exact = FrameClock(40.0)
    for k in range(400):
        exact.stamp(k, k / 40.0 + rng.uniform(0.001, 0.020))
    assert abs(exact.drift_ppm()) < 30 and math.isnan(FrameClock().drift_ppm())


def test_fake_servo_truth_at_a_past_moment():
    clock = ManualClock()
    s = FakeServo((90.0, 90.0), velocity_deg_s=100.0, now=clock.now)
    s.set_target_deg(1, 110.0)
    clock.sleep(0.1)
    s.set_target_deg(1, 80.0)  # turned back at 100 deg
    clock.sleep(0.1)
    # a sensor measuring 50 ms ago sees the first move, not the second one's start point
    assert s.true_deg(1, 0.05) == pytest.approx(95.0) and s.true_deg(1, 0.15) == pytest.approx(95.0)
    assert s.true_deg(1) == pytest.approx(90.0) and s.true_deg(1, -1.0) == 90.0


def test_static_plant_answers_a_past_moment_from_its_state_then():
    from jointvision.sim.experiment import DESIGNED
    from jointvision.sim.lab import TendonPlant

    def run(order):
        clock = ManualClock()
        servos = FakeServo(DESIGNED.servo_deg(0.0), velocity_deg_s=100.0, now=clock.now)
        plant = TendonPlant(servos)
        servos.set_target_deg(2, DESIGNED.servo_deg(20.0)[1])
        servos.set_target_deg(1, DESIGNED.servo_deg(20.0)[0])
        clock.sleep(0.5)
        return {t: plant.angle_deg(t) for t in order}

    in_order = run([0.05, 0.10, 0.15, 0.40])
    late = run([0.05, 0.40, 0.10, 0.15])  # a camera frame captured before the last EM sample
    assert late == pytest.approx(in_order, abs=1e-12) and in_order[0.40] > in_order[0.10] > 0.5
