"""The one stop of a lab run (lab.safety) on the fake servos and a simulated clock: confirmed from the device
in the time the velocity limit takes, commanded-only when the device does not confirm, failed when it cannot
be commanded, a detached controller waited for, a second signal that cuts the wait short."""

import os
import signal

import pytest

from jointvision import stopping
from jointvision.devices.clock import ManualClock
from jointvision.devices.servo import FakeServo
from jointvision.errors import DeviceError, SourceError
from jointvision.lab.safety import StopSettings, VisionLost, stop_reason, stop_servos


def _servos(**kw):
    clock = ManualClock()
    return clock, FakeServo((90.0, 90.0), velocity_deg_s=100.0, now=clock.now, sleep=clock.sleep, **kw)


def test_confirmed_after_the_move_at_the_velocity_limit():
    clock, s = _servos()
    s.set_target_deg(1, 106.0)
    s.set_target_deg(2, 80.0)
    clock.sleep(1.0)
    out = stop_servos(s, {1: 90.0, 2: 90.0}, clock.now, clock.sleep)
    # a 16 deg move at 100 deg/s takes 0.16 s (polled every 10 ms): not "done" the instant it is sent
    assert out.servos_safe == "confirmed" and out.took_s == pytest.approx(0.16, abs=0.011)
    assert out.final_deg == {1: 90.0, 2: 90.0} and not any(s.engaged.values())
    assert out.position == "safe" and out.signal is None and not out.notes


def test_not_confirmed_in_time_is_commanded_only():
    clock, s = _servos()
    s.velocity_deg_s = 5.0  # slower than the controller's limit says: the move takes 2 s
    s.velocity_limit_deg_s = lambda motor: 100.0
    s.set_target_deg(1, 100.0)
    clock.sleep(2.0)
    out = stop_servos(s, {1: 90.0, 2: 90.0}, clock.now, clock.sleep, StopSettings(margin_s=0.5))
    # waited the travel at the limit (0.1 s) plus the margin, no longer
    assert out.servos_safe == "commanded-only" and out.took_s == pytest.approx(0.6, abs=0.011)
    assert "not confirmed within 0.60 s: motor 1 at 96.95 deg" in out.notes[0]  # 100 - 5 deg/s * 0.61 s


def test_an_unplugged_controller_fails():
    clock, s = _servos(fail_after=0)
    out = stop_servos(s, {1: 90.0, 2: 90.0}, clock.now, clock.sleep)
    assert out.servos_safe == "failed" and len(out.notes) >= 2 and "motor 1 could not be sent" in out.notes[0]
    assert out.final_deg == {1: None, 2: None}


def test_a_detached_controller_is_waited_for_and_commanded_again():
    clock, s = _servos(fail_at_s=0.5, reattach_after_s=0.8)
    s.set_target_deg(2, 180.0)  # moving at 100 deg/s when the controller detaches at 0.5 s
    clock.sleep(0.6)
    with pytest.raises(DeviceError, match="unplugged"):
        s.position_deg(2)
    assert s.true_deg(2) == pytest.approx(140.0)  # stopped where it was, unpowered
    clock.sleep(0.1)
    assert s.true_deg(2) == pytest.approx(140.0)
    out = stop_servos(s, {1: 90.0, 2: 90.0}, clock.now, clock.sleep)
    # back at 1.3 s (reset: disengaged, still), then the 50 deg move home in 0.5 s
    assert out.servos_safe == "confirmed" and out.took_s == pytest.approx(0.6 + 0.5, abs=0.011)
    assert s.true_deg(2) == 90.0


def test_a_controller_gone_longer_than_its_attach_timeout_fails():
    clock, s = _servos(fail_at_s=0.0, reattach_after_s=5.0)
    clock.sleep(0.1)
    out = stop_servos(s, {1: 90.0, 2: 90.0}, clock.now, clock.sleep, StopSettings(attach_timeout_s=2.0))
    assert out.servos_safe == "failed" and clock.now() < 0.2


def test_a_second_signal_cuts_the_wait_short():
    clock, s = _servos()
    s.set_target_deg(1, 150.0)
    clock.sleep(1.0)
    sleeps = []

    def sleep(dt):
        sleeps.append(dt)
        if len(sleeps) == 5:
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C again while the servos are on their way
        clock.sleep(dt)

    restore = stopping.install()
    try:
        with stopping.shielded() as signals:
            out = stop_servos(s, {1: 90.0, 2: 90.0}, clock.now, sleep, signals=signals)
    finally:
        restore()
    assert out.signal == "SIGINT" and out.servos_safe == "commanded-only" and stopping.pending() is None
    assert len(sleeps) == 5 and not any(s.engaged.values())  # disengaged all the same
    assert "SIGINT while stopping" in out.sentence()


def test_fake_servo_reports_its_motion_honestly():
    clock, s = _servos()
    assert not s.is_moving(1)
    s.set_target_deg(1, 100.0)
    clock.sleep(0.05)
    assert s.is_moving(1) and s.position_deg(1) == pytest.approx(95.0)
    clock.sleep(0.05)
    assert not s.is_moving(1) and s.position_deg(1) == pytest.approx(100.0)
    s.set_target_deg(1, 80.0)
    clock.sleep(0.05)
    s.disengage()  # no pulses: the servo stops where it is
    clock.sleep(1.0)
    assert s.position_deg(1) == pytest.approx(95.0) and not s.is_moving(1)


@pytest.mark.parametrize("error,reason", [
    (None, "done"), (stopping.Stopped(signal.SIGTERM), "SIGTERM"), (KeyboardInterrupt(), "SIGINT"),
    (VisionLost("x"), "vision-lost"), (DeviceError("x"), "device-lost"), (SourceError("x"), "device-lost"),
    (ValueError("x"), "error")])
def test_stop_reasons(error, reason):
    assert stop_reason(error) == reason
