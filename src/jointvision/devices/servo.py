"""The servos that pull the tendons: a small interface (``ServoDriver``), a fake for tests, and the Phidget RC
servo controller through phidget22 (``pip install 'jointvision[hardware]'``, imported when a Phidget is
opened; it needs the system's libusb-1.0).

Motors are numbered as in the tendon model: 1 bends the joint to negative angles, 2 to positive ones.
Positions are servo angles in deg."""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from ..errors import ConfigError, DeviceError
from ..files import Fields, read_toml

#: what a Phidget needs besides the Python package
LIBUSB_HINT = "the Phidget library needs libusb-1.0 (Debian: apt-get install libusb-1.0-0)"


class ServoDriver(Protocol):
    """Two servos, one per motor. ``set_target_deg`` commands a position (and engages the servo);
    ``position_deg`` is where the servo is as far as the controller knows, ``is_moving`` whether it is still on
    its way to its target; ``velocity_limit_deg_s`` the fastest it moves; ``check`` raises DeviceError once the
    controller is gone (a detach) and keeps the controller's failsafe from firing while a run is live;
    ``start_failsafe`` makes the controller drop the servos if the host stops calling (a run is live);
    ``wait_attached`` waits for a controller that went away to come back; ``disengage`` stops driving the
    servos (no pulses); ``close`` releases the device. A device that fails raises DeviceError."""

    def set_target_deg(self, motor: int, position_deg: float) -> None: ...

    def position_deg(self, motor: int) -> float: ...

    def is_moving(self, motor: int) -> bool: ...

    def velocity_limit_deg_s(self, motor: int) -> float: ...

    def check(self) -> None: ...

    def start_failsafe(self) -> None: ...

    def wait_attached(self, timeout_s: float) -> bool: ...

    def disengage(self) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class ServoChannel:
    """One RC servo on a Phidget controller: which device and channel, its pulse widths (us), the servo angle
    range they span (deg), and the limits of its motion (deg/s, deg/s^2)."""

    channel: int
    serial_number: int | None = None
    hub_port: int | None = None
    min_pulse_us: float = 1000.0
    max_pulse_us: float = 2000.0
    min_position_deg: float = 0.0
    max_position_deg: float = 180.0
    velocity_limit_deg_s: float = 300.0
    acceleration_deg_s2: float = 3000.0
    failsafe_ms: int = 1000

    def check(self, position_deg: float, motor: int) -> float:
        p = float(position_deg)
        if not (math.isfinite(p) and self.min_position_deg <= p <= self.max_position_deg):
            raise ConfigError(f"servo command {p:.6g} deg of motor {motor} is outside its range "
                              f"[{self.min_position_deg:g}, {self.max_position_deg:g}] deg")
        return p


def load_servo_channels(path: str | Path) -> dict[int, ServoChannel]:
    """A servo file (TOML): ``[motor1]`` and ``[motor2]`` with ``channel`` and optionally ``serial_number``,
    ``hub_port``, ``min_pulse_us``, ``max_pulse_us``, ``min_position_deg``, ``max_position_deg``,
    ``velocity_limit_deg_s``, ``acceleration_deg_s2``, ``failsafe_ms`` (the controller's failsafe while a run is
    live, 0: none); every field is checked."""
    f = Fields(read_toml(path, "servo file"), path)
    out = {}
    for motor in (1, 2):
        t = f.table(f"motor{motor}", required=True)
        ch = ServoChannel(
            channel=t.integer("channel", lo=0, hi=63),
            serial_number=t.integer("serial_number", None, lo=0),
            hub_port=t.integer("hub_port", None, lo=0, hi=63),
            min_pulse_us=t.number("min_pulse_us", 1000.0, lo=0.0, hi=10000.0),
            max_pulse_us=t.number("max_pulse_us", 2000.0, lo=0.0, hi=10000.0),
            min_position_deg=t.number("min_position_deg", 0.0, lo=-3600.0, hi=3600.0),
            max_position_deg=t.number("max_position_deg", 180.0, lo=-3600.0, hi=3600.0),
            velocity_limit_deg_s=t.number("velocity_limit_deg_s", 300.0, lo=0.0, lo_open=True, hi=1e5),
            acceleration_deg_s2=t.number("acceleration_deg_s2", 3000.0, lo=0.0, lo_open=True, hi=1e7),
            failsafe_ms=t.integer("failsafe_ms", 1000, lo=0, hi=60000),
        )
        if not ch.min_pulse_us < ch.max_pulse_us or not ch.min_position_deg < ch.max_position_deg:
            raise ConfigError(f"{path}: motor{motor}: min_pulse_us/min_position_deg must be below their max")
        out[motor] = ch
    return out


class FakeServo:
    """Two servos that move towards their targets at ``velocity_deg_s`` on the clock ``now`` (at most that fast,
    as a controller's velocity limit moves them) and report where they are and whether they are still moving;
    every command is kept in ``commands`` (time, motor, deg). ``dead_band_deg``: a command closer than that to
    the servo's present target does not move it (as an RC servo's pulse-width dead band). ``start_deg``: where
    each is.

    Failures, as a controller gives them: after ``fail_after`` commands it is unplugged for good (every call
    raises DeviceError, the commands before stay); from ``fail_at_s`` on it is detached (its servos stop where
    they are, unpowered; every call raises DeviceError) and, ``reattach_after_s`` later (None: never), attached
    again as a controller that was reset: disengaged, holding still until it is commanded. ``true_deg`` is
    where a servo really is (the simulated plant's input; it never fails)."""

    def __init__(self, start_deg: tuple[float, float] = (90.0, 90.0), velocity_deg_s: float = 300.0,
                 now: Callable[[], float] = time.monotonic, fail_after: int | None = None,
                 fail_at_s: float | None = None, channels: dict[int, ServoChannel] | None = None,
                 dead_band_deg: float = 0.0, reattach_after_s: float | None = None,
                 sleep: Callable[[float], None] | None = None) -> None:
        self.now, self.velocity_deg_s = now, float(velocity_deg_s)
        self.sleep = sleep
        self.dead_band_deg = float(dead_band_deg)
        self.fail_after, self.fail_at_s, self.reattach_after_s = fail_after, fail_at_s, reattach_after_s
        self.channels = channels
        t = now()
        # per motor: the position at the last command, when it was given, and the target
        self._from = {1: float(start_deg[0]), 2: float(start_deg[1])}
        self._since = {1: t, 2: t}
        self._target = dict(self._from)
        # every motion segment (since, from, target) per motor: the truth at a past time stays right after
        # later commands (a simulated sensor may measure a moment that has passed)
        self._history: dict[int, list[tuple[float, float, float]]] = {m: [(t, self._from[m], self._from[m])]
                                                                       for m in (1, 2)}
        self.engaged = {1: False, 2: False}
        self.commands: list[tuple[float, int, float]] = []
        self.closed = False
        self.detaches = 0  # detaches the servos went through (their motion stopped there)

    # -------------------------------------------------------------------------------------------- state
    def _detached_span(self) -> tuple[float, float] | None:
        if self.fail_at_s is None:
            return None
        end = math.inf if self.reattach_after_s is None else self.fail_at_s + self.reattach_after_s
        return self.fail_at_s, end

    def _sync(self, t: float) -> None:
        """Apply a detach that happened by ``t``: the servos stop where they were then, disengaged."""
        span = self._detached_span()
        if span is not None and t >= span[0] and self.detaches == 0:
            for motor in (1, 2):
                p = self._motion(motor, span[0])
                self._set(motor, span[0], p, p)
                self.engaged[motor] = False
            self.detaches = 1

    @property
    def attached(self) -> bool:
        """Whether the controller answers now."""
        t = self.now()
        if self.fail_after is not None and len(self.commands) >= self.fail_after:
            return False
        span = self._detached_span()
        return span is None or not (span[0] <= t < span[1])

    @property
    def unplugged(self) -> bool:
        return not self.attached

    def _answer(self) -> float:
        t = self.now()
        self._sync(t)
        if self.fail_after is not None and len(self.commands) >= self.fail_after:
            raise DeviceError("the servo controller was unplugged")
        if not self.attached:
            raise DeviceError("the servo controller detached (unplugged, or its power lost)")
        return t

    def _set(self, motor: int, t: float, p0: float, target: float) -> None:
        self._from[motor], self._target[motor], self._since[motor] = p0, target, t
        self._history[motor].append((t, p0, target))

    def _motion(self, motor: int, t: float) -> float:
        since, p0, target = self._since[motor], self._from[motor], self._target[motor]
        if t < since:  # a moment before the last command: the segment that was moving then
            hist = self._history[motor]
            k = bisect.bisect_right(hist, t, key=lambda seg: seg[0]) - 1
            since, p0, target = hist[max(k, 0)]
        step = self.velocity_deg_s * max(t - since, 0.0)
        return target if abs(target - p0) <= step else p0 + math.copysign(step, target - p0)

    # ------------------------------------------------------------------------------------ the interface
    def set_target_deg(self, motor: int, position_deg: float) -> None:
        t = self._answer()
        if self.channels is not None:
            position_deg = self.channels[motor].check(position_deg, motor)
        self.commands.append((t, motor, float(position_deg)))
        if abs(float(position_deg) - self._target[motor]) < self.dead_band_deg:
            self.engaged[motor] = True
            return
        self._set(motor, t, self._motion(motor, t), float(position_deg))
        self.engaged[motor] = True

    def true_deg(self, motor: int, t: float | None = None) -> float:
        """Where the servo is at ``t`` (now by default), whatever the controller's state."""
        t = self.now() if t is None else t
        self._sync(t)
        return self._motion(motor, t)

    def position_deg(self, motor: int, t: float | None = None) -> float:
        if t is not None:  # the plant's own query of the truth at a time (kept for the plant's callers)
            return self.true_deg(motor, t)
        t = self._answer()
        return self._motion(motor, t)

    def is_moving(self, motor: int) -> bool:
        t = self._answer()
        return self.engaged[motor] and self._motion(motor, t) != self._target[motor]

    def target_deg(self, motor: int) -> float:
        return self._target[motor]

    def velocity_limit_deg_s(self, motor: int) -> float:
        return self.velocity_deg_s

    def check(self) -> None:
        self._answer()

    def start_failsafe(self) -> None:
        pass

    def wait_attached(self, timeout_s: float) -> bool:
        """Wait (on ``sleep``, the clock's) for a detached controller to come back; True once it answers."""
        if self.attached:
            return True
        span = self._detached_span()
        if span is None or self.sleep is None or span[1] - self.now() > timeout_s:
            return False
        self.sleep(span[1] - self.now())
        return self.attached

    def disengage(self) -> None:
        t = self._answer()
        for motor in (1, 2):
            p = self._motion(motor, t)
            self._set(motor, t, p, p)
            self.engaged[motor] = False

    def close(self) -> None:
        self.closed = True


class PhidgetServo:
    """The two servos on Phidget RC servo controllers (phidget22 ``RCServo``): each channel is opened with its
    serial number, hub port and channel, waits at most ``attach_timeout_s`` for the device (phidget22 then
    raises EPHIDGET_TIMEOUT: a DeviceError naming the device and libusb), gets its pulse widths, position
    range, velocity and acceleration limits, and is engaged at its first target.

    A channel that detaches (the controller unplugged, its power lost) is noticed at once by its detach handler:
    the next ``check`` (once per control period) raises DeviceError. When it attaches again its attach handler
    applies the settings again (a controller that was reset has lost them) and ``wait_attached`` returns.
    ``start_failsafe`` enables the controller's failsafe (``failsafe_ms`` of the servo file): from then on a
    host that stops calling (hung, killed) leaves the servos disengaged after that time instead of pulling;
    every call to the driver resets the failsafe timer when a third of it has passed (the heartbeat).
    ``is_moving`` is the controller's ``IsMoving`` (false once its ``TargetPositionReached`` event came for the
    present target); ``position_deg`` its ``Position``: where the controller drives the servo (it cannot
    measure the servo)."""

    def __init__(self, channels: dict[int, ServoChannel], attach_timeout_s: float = 2.0,
                 module: Any = None, monotonic: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        rc_servo, phidget_exception, error_code = _phidget22() if module is None else module
        self.channels = channels
        self.attach_timeout_s = float(attach_timeout_s)
        self._rc: dict[int, Any] = {}
        self._exc = phidget_exception
        self._monotonic, self._sleep = monotonic, sleep
        self._lock = threading.Lock()
        self._detached: dict[int, bool] = {}
        self._reached: dict[int, bool] = {}
        self._failsafe = False
        self._beat_s = -math.inf
        self.attaches = {m: 0 for m in channels}  # attach events seen per motor (the first at the open)
        try:
            for motor, ch in sorted(channels.items()):
                rc = rc_servo()
                if ch.serial_number is not None:
                    rc.setDeviceSerialNumber(int(ch.serial_number))
                if ch.hub_port is not None:
                    rc.setHubPort(int(ch.hub_port))
                rc.setChannel(int(ch.channel))
                rc.setOnAttachHandler(lambda _ch, m=motor: self._on_attach(m))
                rc.setOnDetachHandler(lambda _ch, m=motor: self._on_detach(m))
                rc.setOnTargetPositionReachedHandler(lambda _ch, _pos, m=motor: self._on_reached(m))
                try:
                    rc.openWaitForAttachment(int(round(attach_timeout_s * 1000)))
                except phidget_exception as exc:
                    if getattr(exc, "code", None) == getattr(error_code, "EPHIDGET_TIMEOUT", 3):
                        where = ", ".join(f"{k} {v}" for k, v in (("serial number", ch.serial_number),
                                                                  ("hub port", ch.hub_port),
                                                                  ("channel", ch.channel)) if v is not None)
                        raise DeviceError(
                            f"no Phidget RC servo controller for motor {motor} ({where}) answered within "
                            f"{attach_timeout_s:g} s: is it plugged in? ({LIBUSB_HINT})") from None
                    raise
                self._rc[motor] = rc
                self._detached[motor] = False
                self._configure(motor)
        except DeviceError:
            self.close()
            raise
        except phidget_exception as exc:
            self.close()
            raise DeviceError(f"the Phidget servo controller refused its set-up: {_details(exc)}") from None
        except OSError as exc:  # the native library (libphidget22, libusb) loads at the first channel made
            self.close()
            raise DeviceError(f"the Phidget library does not load ({exc}): {LIBUSB_HINT}") from None

    # --------------------------------------------------------------------------------------- handlers
    def _configure(self, motor: int) -> None:
        ch, rc = self.channels[motor], self._rc[motor]
        rc.setMinPulseWidth(float(ch.min_pulse_us))
        rc.setMaxPulseWidth(float(ch.max_pulse_us))
        rc.setMinPosition(float(ch.min_position_deg))
        rc.setMaxPosition(float(ch.max_position_deg))
        rc.setVelocityLimit(float(ch.velocity_limit_deg_s))
        rc.setAcceleration(float(ch.acceleration_deg_s2))
        if self._failsafe and ch.failsafe_ms > 0:
            rc.enableFailsafe(int(ch.failsafe_ms))

    def _on_attach(self, motor: int) -> None:
        """The library's thread: the channel (re)attached; settings applied again after a detach."""
        with self._lock:
            self.attaches[motor] = self.attaches.get(motor, 0) + 1
            if motor in self._rc and self._detached.get(motor):
                try:
                    self._configure(motor)
                except self._exc:  # gone again at once: the next call says so
                    return
                self._detached[motor] = False

    def _on_detach(self, motor: int) -> None:
        with self._lock:
            self._detached[motor] = True

    def _on_reached(self, motor: int) -> None:
        self._reached[motor] = True

    def _call(self, motor: int, what: Callable[[Any], Any]) -> Any:
        if self._detached.get(motor):
            raise DeviceError(f"the servo controller of motor {motor} was detached (unplugged, or its power lost)")
        try:
            out = what(self._rc[motor])
            self._heartbeat()
            return out
        except self._exc as exc:
            raise DeviceError(f"the servo of motor {motor} stopped answering: {_details(exc)}") from None

    def _heartbeat(self) -> None:
        if not self._failsafe:
            return
        t = self._monotonic()
        periods = [c.failsafe_ms for c in self.channels.values() if c.failsafe_ms > 0]
        if not periods or t - self._beat_s < min(periods) / 3000.0:
            return
        self._beat_s = t
        for rc in self._rc.values():
            rc.resetFailsafe()

    # ------------------------------------------------------------------------------------ the interface
    def set_target_deg(self, motor: int, position_deg: float) -> None:
        p = self.channels[motor].check(position_deg, motor)

        def go(rc: Any) -> None:
            self._reached[motor] = False
            rc.setTargetPosition(p)
            if not rc.getEngaged():
                rc.setEngaged(True)

        self._call(motor, go)

    def position_deg(self, motor: int) -> float:
        return float(self._call(motor, lambda rc: rc.getPosition()))

    def is_moving(self, motor: int) -> bool:
        moving = bool(self._call(motor, lambda rc: rc.getIsMoving()))
        return moving and not self._reached.get(motor, False)

    def velocity_limit_deg_s(self, motor: int) -> float:
        return float(self.channels[motor].velocity_limit_deg_s)

    def check(self) -> None:
        for motor in self._rc:
            if self._detached.get(motor):
                raise DeviceError(f"the servo controller of motor {motor} was detached (unplugged, or its power "
                                  "lost)")
        try:
            self._heartbeat()
        except self._exc as exc:
            raise DeviceError(f"the servo controller stopped answering: {_details(exc)}") from None

    def start_failsafe(self) -> None:
        """The controller's failsafe on for every channel with ``failsafe_ms`` > 0 (at least the controller's
        minimum); the run's calls keep it from firing."""
        try:
            for motor, rc in self._rc.items():
                ms = int(self.channels[motor].failsafe_ms)
                if ms > 0:
                    rc.enableFailsafe(max(ms, int(rc.getMinFailsafeTime())))
        except self._exc as exc:
            raise DeviceError(f"the servo controller refused its failsafe: {_details(exc)}") from None
        self._failsafe = True
        self._beat_s = self._monotonic()

    def wait_attached(self, timeout_s: float) -> bool:
        end = self._monotonic() + timeout_s
        while any(self._detached.values()):
            if self._monotonic() >= end:
                return False
            self._sleep(0.01)
        return True

    def disengage(self) -> None:
        for motor in self._rc:
            self._call(motor, lambda rc: rc.setEngaged(False))

    def close(self) -> None:
        for rc in self._rc.values():
            try:
                rc.close()
            except Exception:  # noqa: BLE001 - already gone
                pass
        self._rc = {}


def _details(exc: BaseException) -> str:
    return str(getattr(exc, "details", None) or exc)


def _phidget22() -> tuple[Any, Any, Any]:
    try:
        from Phidget22.Devices.RCServo import RCServo
        from Phidget22.ErrorCode import ErrorCode
        from Phidget22.Phidget import Phidget
        from Phidget22.PhidgetException import PhidgetException

        Phidget.getLibraryVersion()  # the native library (libphidget22, libusb) loads at its first call
    except ImportError:
        raise DeviceError("the Phidget servo controller needs phidget22: pip install 'jointvision[hardware]' "
                          f"({LIBUSB_HINT})") from None
    except OSError as exc:  # the native library does not load
        raise DeviceError(f"the Phidget library does not load ({exc}): {LIBUSB_HINT}") from None
    return RCServo, PhidgetException, ErrorCode
