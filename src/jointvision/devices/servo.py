"""The servos that pull the tendons: a small interface (``ServoDriver``), a fake for tests, and the Phidget RC
servo controller through phidget22 (``pip install 'jointvision[hardware]'``, imported when a Phidget is
opened; it needs the system's libusb-1.0).

Motors are numbered as in the tendon model: 1 bends the joint to negative angles, 2 to positive ones.
Positions are servo angles in deg."""

from __future__ import annotations

import math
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
    """Two servos, one per motor. ``set_target_deg`` commands a position; ``position_deg`` is where the servo
    is (as far as the controller knows); ``close`` releases the device. A device that fails raises
    DeviceError."""

    def set_target_deg(self, motor: int, position_deg: float) -> None: ...

    def position_deg(self, motor: int) -> float: ...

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

    def check(self, position_deg: float, motor: int) -> float:
        p = float(position_deg)
        if not (math.isfinite(p) and self.min_position_deg <= p <= self.max_position_deg):
            raise ConfigError(f"servo command {p:.6g} deg of motor {motor} is outside its range "
                              f"[{self.min_position_deg:g}, {self.max_position_deg:g}] deg")
        return p


def load_servo_channels(path: str | Path) -> dict[int, ServoChannel]:
    """A servo file (TOML): ``[motor1]`` and ``[motor2]`` with ``channel`` and optionally ``serial_number``,
    ``hub_port``, ``min_pulse_us``, ``max_pulse_us``, ``min_position_deg``, ``max_position_deg``,
    ``velocity_limit_deg_s``, ``acceleration_deg_s2``; every field is checked."""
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
        )
        if not ch.min_pulse_us < ch.max_pulse_us or not ch.min_position_deg < ch.max_position_deg:
            raise ConfigError(f"{path}: motor{motor}: min_pulse_us/min_position_deg must be below their max")
        out[motor] = ch
    return out


class FakeServo:
    """Two servos that move towards their targets at ``velocity_deg_s`` on the clock ``now``; every command is
    kept in ``commands`` (time, motor, deg). ``fail_after`` commands, or from ``fail_at_s`` on, it raises
    DeviceError as an unplugged controller does (the commands before stay). ``start_deg``: where each is.
    ``dead_band_deg``: a command closer than that to the servo's present target does not move it (as an RC
    servo's pulse-width dead band)."""

    def __init__(self, start_deg: tuple[float, float] = (90.0, 90.0), velocity_deg_s: float = 300.0,
                 now: Callable[[], float] = time.monotonic, fail_after: int | None = None,
                 fail_at_s: float | None = None, channels: dict[int, ServoChannel] | None = None,
                 dead_band_deg: float = 0.0) -> None:
        self.now, self.velocity_deg_s = now, float(velocity_deg_s)
        self.dead_band_deg = float(dead_band_deg)
        self.fail_after, self.fail_at_s = fail_after, fail_at_s
        self.channels = channels
        t = now()
        # per motor: the position at the last command, when it was given, and the target
        self._from = {1: float(start_deg[0]), 2: float(start_deg[1])}
        self._since = {1: t, 2: t}
        self._target = dict(self._from)
        self.commands: list[tuple[float, int, float]] = []
        self.closed = False

    @property
    def unplugged(self) -> bool:
        return ((self.fail_after is not None and len(self.commands) >= self.fail_after)
                or (self.fail_at_s is not None and self.now() >= self.fail_at_s))

    def set_target_deg(self, motor: int, position_deg: float) -> None:
        if self.unplugged:
            raise DeviceError("the servo controller was unplugged")
        if self.channels is not None:
            position_deg = self.channels[motor].check(position_deg, motor)
        t = self.now()
        self.commands.append((t, motor, float(position_deg)))
        if abs(float(position_deg) - self._target[motor]) < self.dead_band_deg:
            return
        self._from[motor] = self.position_deg(motor, t)
        self._since[motor] = t
        self._target[motor] = float(position_deg)

    def position_deg(self, motor: int, t: float | None = None) -> float:
        t = self.now() if t is None else t
        p0, target = self._from[motor], self._target[motor]
        step = self.velocity_deg_s * max(t - self._since[motor], 0.0)
        return target if abs(target - p0) <= step else p0 + math.copysign(step, target - p0)

    def target_deg(self, motor: int) -> float:
        return self._target[motor]

    def close(self) -> None:
        self.closed = True


class PhidgetServo:
    """The two servos on Phidget RC servo controllers (phidget22 ``RCServo``): each channel is opened with its
    serial number, hub port and channel, waits at most ``attach_timeout_s`` for the device (phidget22 then
    raises EPHIDGET_TIMEOUT: a DeviceError naming the device and libusb), gets its pulse widths, position
    range, velocity and acceleration limits, and is engaged at its first target."""

    def __init__(self, channels: dict[int, ServoChannel], attach_timeout_s: float = 2.0,
                 module: Any = None) -> None:
        rc_servo, phidget_exception, error_code = _phidget22() if module is None else module
        self.channels = channels
        self._rc: dict[int, Any] = {}
        self._exc = phidget_exception
        try:
            for motor, ch in sorted(channels.items()):
                rc = rc_servo()
                if ch.serial_number is not None:
                    rc.setDeviceSerialNumber(int(ch.serial_number))
                if ch.hub_port is not None:
                    rc.setHubPort(int(ch.hub_port))
                rc.setChannel(int(ch.channel))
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
                rc.setMinPulseWidth(float(ch.min_pulse_us))
                rc.setMaxPulseWidth(float(ch.max_pulse_us))
                rc.setMinPosition(float(ch.min_position_deg))
                rc.setMaxPosition(float(ch.max_position_deg))
                rc.setVelocityLimit(float(ch.velocity_limit_deg_s))
                rc.setAcceleration(float(ch.acceleration_deg_s2))
        except DeviceError:
            self.close()
            raise
        except phidget_exception as exc:
            self.close()
            raise DeviceError(f"the Phidget servo controller refused its set-up: {_details(exc)}") from None

    def set_target_deg(self, motor: int, position_deg: float) -> None:
        p = self.channels[motor].check(position_deg, motor)
        try:
            rc = self._rc[motor]
            rc.setTargetPosition(p)
            if not rc.getEngaged():
                rc.setEngaged(True)
        except self._exc as exc:
            raise DeviceError(f"the servo of motor {motor} stopped answering: {_details(exc)}") from None

    def position_deg(self, motor: int) -> float:
        try:
            return float(self._rc[motor].getPosition())
        except self._exc as exc:
            raise DeviceError(f"the servo of motor {motor} stopped answering: {_details(exc)}") from None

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
