"""Closed-loop control of the joint through the camera: ``jointvision control``.

Each control tick (one per camera frame) the desired angle is fed forward through the actuation map (the
calibrated model's line for the pulling motor where one is given, the derived tendon model otherwise) and
corrected by a PI(D) controller on the filtered vision angle:

* the correction acts on the commanded joint angle ``u = r + kp e + ki int(e) + kd de/dt``, which the
  actuation map turns into both servo commands; ``r`` is the reference: the target passed through a first-order
  lag of ``reference_tau_s`` (what the plant can follow), ``e`` the reference at the frame's capture time
  (``vision_delay_s`` before) minus the filtered vision angle;
* anti-windup: the integral is bounded (``integral_limit_deg``) and frozen while the command saturates (servo
  angle or rate limit, a correction of more than ``max_correction_deg``, the derived model's range) in the
  direction the error pushes;
* limits: servo commands within ``servo_limits_deg`` and changing by at most ``servo_rate_deg_s``;
* safety: a frame without a fresh accepted measurement (markers hidden, ambiguous, the filter coasting or
  stale) holds the last command and is flagged (``hold_vision``, ``hold_ambiguous``); an angle outside the
  joint limits stops the command from driving further that way (``limit``); no usable vision for
  ``stall_s``, Ctrl-C, a servo controller or camera that fails: the run stops, the servos go to their safe
  position (the lab runs' ``lab.experiment`` stop) and every log ends at its last complete row.

``control.csv`` has one row per tick, written as it goes: ``t_s, target_deg, angle_deg`` (filtered vision),
``angle_raw_deg, true_angle_deg`` (the simulator's truth), ``servo1_deg, servo2_deg, mode, status``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..files import check_number
from ..filters import AngleKalman, FilterSettings
from ..io.sinks import RowLog
from ..joint.status import Status
from ..tendon.actuation import parse_targets
from ..tendon.fit import CalibratedModel
from ..tendon.model import TendonJoint
from ..validation.control import CONTROL_COLUMNS, StepMetrics
from .experiment import ContinuousSettings, DiscreteSettings, run_session
from .protocols import Plan, sweep_plan, targets_plan, trajectory_plan
from .rig import Rig
from .safety import VisionLost


# ------------------------------------------------------------------------------------------------ settings
@dataclass(frozen=True)
class ControlSettings:
    """Tuning and limits of the controller (deg, s). ``open_loop``: feedforward only."""

    kp: float = 0.4
    ki_per_s: float = 4.0
    kd_s: float = 0.0
    integral_limit_deg: float = 10.0
    max_correction_deg: float = 15.0
    reference_tau_s: float = 0.12
    vision_delay_s: float = 0.05
    servo_limits_deg: tuple[float, float] = (0.0, 180.0)
    servo_rate_deg_s: float = 250.0
    joint_limits_deg: tuple[float, float] = (-45.0, 45.0)
    stall_s: float = 2.0
    open_loop: bool = False
    em_zero_s: float = 0.5  # with an EM sensor: the rest at 0 deg before the plan (the EM's zero)

    def __post_init__(self) -> None:
        for name in ("kp", "ki_per_s", "kd_s", "reference_tau_s", "vision_delay_s", "em_zero_s"):
            check_number(getattr(self, name), name, lo=0.0, hi=1e4)
        for name in ("integral_limit_deg", "max_correction_deg", "servo_rate_deg_s", "stall_s"):
            check_number(getattr(self, name), name, lo=0.0, lo_open=True, hi=1e5)
        for name in ("servo_limits_deg", "joint_limits_deg"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ConfigError(f"{name} must be two increasing finite angles in deg, got {(lo, hi)}")


# ----------------------------------------------------------------------------------------- actuation map
class ActuationMap:
    """Joint angle (deg) -> both servo commands (deg): the derived model's inverse (``TendonJoint.servo_deg``),
    the pulling motor's command from the calibrated model's line where ``calibrated`` is given (the regime
    ``out`` moving away from 0, ``back`` towards it)."""

    def __init__(self, derived: TendonJoint, calibrated: CalibratedModel | None = None) -> None:
        self.derived, self.calibrated = derived, calibrated
        self.model = "calibrated" if calibrated is not None else "derived"

    def servo_deg(self, angle_deg: float, from_deg: float = 0.0) -> tuple[float, float]:
        lim = self.derived.limit_deg
        a = min(max(float(angle_deg), -lim), lim)
        s1, s2 = self.derived.servo_deg(a)
        if self.calibrated is None or a == 0.0:
            return s1, s2
        motor, direction = (2, "out") if a > 0 else (1, "out")
        if abs(a) < abs(from_deg) and a * from_deg > 0:  # returning towards 0: the other motor pulls back
            motor, direction = (1, "back") if a > 0 else (2, "back")
        try:
            dl = self.calibrated.dl_mm(motor, a, direction)
        except ConfigError:
            return s1, s2  # no line for that regime: the derived model's command
        if motor == 1:
            return self.derived.motor1.servo_for_pulled_deg(dl), s2
        return s1, self.derived.motor2.servo_for_pulled_deg(dl)


# -------------------------------------------------------------------------------------------- controller
@dataclass
class Measurement:
    """What the vision says this tick: the filtered angle (None without one), whether the frame brought a fresh
    accepted measurement, and whether it was ambiguous."""

    angle_deg: float | None
    fresh: bool
    ambiguous: bool = False


@dataclass
class ControlOutput:
    servo1_deg: float
    servo2_deg: float
    command_deg: float
    reference_deg: float
    status: str


@dataclass
class Controller:
    """Feedforward + PI(D) + anti-windup + limits + the safety rules (see the module doc). ``step(t_s, ...)``
    is called once per tick with the time on the injected clock; it never sleeps."""

    actuation: ActuationMap
    settings: ControlSettings = field(default_factory=ControlSettings)
    integral_deg: float = 0.0
    _t: float | None = None
    _u: float = 0.0
    _ref: float | None = None
    _servo: tuple[float, float] | None = None
    _history: deque = field(default_factory=lambda: deque(maxlen=256))
    _last_fresh_s: float | None = None
    _prev_e: float | None = None
    _sat: int = 0  # the direction the last command saturated in (-1, 0, +1)

    def reset(self, servo_deg: tuple[float, float], angle_deg: float = 0.0, t_s: float | None = None) -> None:
        self._servo, self._u, self._ref, self._t = servo_deg, float(angle_deg), float(angle_deg), t_s
        self.integral_deg, self._prev_e, self._sat = 0.0, None, 0
        self._history.clear()
        self._last_fresh_s = t_s

    def _reference(self, t: float, target: float, dt: float) -> float:
        tau = self.settings.reference_tau_s
        ref = target if self._ref is None or tau <= 0 else self._ref + (target - self._ref) * (1 - math.exp(-dt / tau))
        self._ref = ref
        self._history.append((t, ref))
        return ref

    def _reference_at(self, t: float) -> float:
        for tk, rk in reversed(self._history):
            if tk <= t:
                return rk
        return self._history[0][1]

    def step(self, t_s: float, target_deg: float, vision: Measurement) -> ControlOutput:
        s = self.settings
        lo, hi = s.joint_limits_deg
        target = min(max(float(target_deg), lo), hi)
        dt = 0.0 if self._t is None else max(t_s - self._t, 0.0)
        self._t = t_s
        if self._last_fresh_s is None:
            self._last_fresh_s = t_s
        ref = self._reference(t_s, target, dt)
        status = "ok"
        u = ref
        if not s.open_loop:
            if not vision.fresh or vision.angle_deg is None:
                if t_s - self._last_fresh_s > s.stall_s:
                    raise VisionLost(f"the vision has had no usable angle for {t_s - self._last_fresh_s:.2f} s "
                                           f"(more than {s.stall_s:g} s): the camera stalled or lost the markers")
                status = "hold_ambiguous" if vision.ambiguous else "hold_vision"
                return self._output(self._servo_hold(), self._u, ref, status)
            self._last_fresh_s = t_s
            angle = float(vision.angle_deg)
            e = self._reference_at(t_s - s.vision_delay_s) - angle
            if not (s.integral_limit_deg and self._sat * e > 0):  # anti-windup: frozen while saturated that way
                self.integral_deg = min(max(self.integral_deg + s.ki_per_s * e * dt, -s.integral_limit_deg),
                                        s.integral_limit_deg)
            de = 0.0 if self._prev_e is None or dt <= 0 else (e - self._prev_e) / dt
            self._prev_e = e
            u = ref + s.kp * e + self.integral_deg + s.kd_s * de
            if angle > hi and u > self._u:  # outside the joint's limits: drive no further
                u, status = self._u, "limit"
            elif angle < lo and u < self._u:
                u, status = self._u, "limit"
        sat = 0
        lim = self.actuation.derived.limit_deg
        u_hi, u_lo = min(ref + s.max_correction_deg, lim), max(ref - s.max_correction_deg, -lim)
        if u > u_hi:
            u, sat = u_hi, 1
        elif u < u_lo:
            u, sat = u_lo, -1
        servo, servo_sat = self._limit_servo(self.actuation.servo_deg(u, self._u), dt)
        sat = servo_sat or sat
        self._sat = sat
        self._u = u
        self._servo = servo
        return self._output(servo, u, ref, status)

    def _servo_hold(self) -> tuple[float, float]:
        if self._servo is None:
            raise ConfigError("the controller has no command to hold: reset it with the servos' positions first")
        return self._servo

    def _limit_servo(self, want: tuple[float, float], dt: float) -> tuple[tuple[float, float], int]:
        """The commands within the servos' range and rate, and the direction of the joint angle in which they
        fell short (+1: motor 2 short of pulling in or motor 1 of paying out, -1 the other way, 0 none)."""
        s = self.settings
        smin, smax = s.servo_limits_deg
        prev = self._servo if self._servo is not None else want
        out = []
        for w, p in zip(want, prev, strict=True):
            c = min(max(w, smin), smax)
            step = s.servo_rate_deg_s * dt
            c = min(max(c, p - step), p + step) if self._servo is not None else c
            out.append(c)
        short = (want[1] - out[1]) - (want[0] - out[0])  # motor 2 bends to positive angles, motor 1 to negative
        return (out[0], out[1]), 0 if abs(short) < 1e-9 else (1 if short > 0 else -1)

    @staticmethod
    def _output(servo: tuple[float, float], u: float, ref: float, status: str) -> ControlOutput:
        return ControlOutput(servo[0], servo[1], u, ref, status)


PLAN_MODES = ("--to", "--targets", "--trajectory", "--protocol")


def make_plan(to_deg: float | None = None, targets: str | None = None, trajectory: str | Path | None = None,
              protocol: str | None = None, hold_s: float = 3.0) -> Plan:
    """The plan of one of ``--to ANGLE``, ``--targets 10,25,40``, ``--trajectory FILE``, ``--protocol discrete``
    (the lab runs' discretized protocol, each target held ``hold_s``) or ``--protocol continuous`` (their sweep:
    a 1.5 s rest, two 8 s cycles through +-40 deg, a rest)."""

    given = [n for n, v in zip(PLAN_MODES, (to_deg, targets, trajectory, protocol), strict=True) if v is not None]
    if len(given) != 1:
        raise ConfigError(f"give one of {', '.join(PLAN_MODES)}" + (f", not {' and '.join(given)}" if given else ""))
    if to_deg is not None:
        check_number(to_deg, "--to", lo=-180.0, hi=180.0)
        return targets_plan([to_deg], hold_s, "to")
    if targets is not None:
        return targets_plan(parse_targets(targets), hold_s)
    if trajectory is not None:
        return trajectory_plan(trajectory)
    if protocol == "discrete":
        return targets_plan(DiscreteSettings().targets(), hold_s, "discrete")
    if protocol == "continuous":
        c = ContinuousSettings()
        return sweep_plan(c.amplitude_deg, c.period_s, c.cycles, c.rest_s)
    raise ConfigError(f"--protocol is discrete or continuous, not {protocol!r}")


# --------------------------------------------------------------------------------------------- the loop
@dataclass
class ControlResult:
    out_dir: Path
    ticks: int
    frames: int
    held_ticks: int
    plan: Plan
    notes: list[str] = field(default_factory=list)
    metrics: list[StepMetrics] = field(default_factory=list)


def run_control(rig: Rig, out_dir: Path, plan: Plan, settings: ControlSettings = ControlSettings(),
                on_progress: Callable[[int, int, str], None] | None = None) -> ControlResult:
    """Drive the joint along ``plan`` on the rig (``lab.rig.Rig``) into the session folder ``out_dir``:
    one tick per camera frame, ``control.csv`` a row per tick (flushed), the session's other files as the lab
    runs write them; any stop leaves the servos at their safe position (``lab.experiment``).
    ``on_progress(s done, s in all, the target)`` after every tick (seconds of the plan, session clock)."""

    actuation = ActuationMap(rig.derived, rig.calibrated)
    ctrl = Controller(actuation, settings)
    counts = {"ticks": 0, "held": 0}
    total_s = max(math.ceil(plan.end_s), 1)

    def body(s: Any) -> None:
        s.angle_filter = AngleKalman(FilterSettings(stale_s=0.5))
        log = RowLog(Path(out_dir) / "control.csv", CONTROL_COLUMNS)
        try:
            safe = rig.safe_deg
            s.command(*safe, 0.0)
            if rig.tracker is not None and settings.em_zero_s > 0:  # the EM's zero: a rest at 0 deg first
                t_rest = s.now()
                s.wait(settings.em_zero_s)
                s.protocol.write({"step": 0, "target_deg": 0.0, "motor": 0, "direction": "zero",
                                  "servo1_deg": safe[0], "servo2_deg": safe[1], "dl1_mm": 0.0, "dl2_mm": 0.0,
                                  "dl_mm": 0.0, "t_start_s": t_rest, "t_end_s": s.now(), "svg": ""})
                s.holds += 1
            ctrl.reset(safe, 0.0, s.now())
            t0: float | None = None
            while True:
                frame, _ = s.frame()
                row = s.last_row
                t = s.now()
                t0 = t if t0 is None else t0
                if t - t0 > plan.end_s:
                    if on_progress is not None:
                        on_progress(total_s, total_s, f"{counts['ticks']} ticks")
                    break
                target = plan.target_deg(t - t0)
                step = plan.step_index(t - t0)
                s.step = step
                fresh = row.angle_raw_deg is not None and row.filter == "accepted"
                vision = Measurement(row.angle_deg, fresh, str(row.status_raw) == Status.AMBIGUOUS)
                out = ctrl.step(t, target, vision)
                s.command(out.servo1_deg, out.servo2_deg, target)
                log.write({"t_s": t, "target_deg": target, "angle_deg": row.angle_deg,
                           "angle_raw_deg": row.angle_raw_deg, "true_angle_deg": frame.truth_deg,
                           "servo1_deg": out.servo1_deg, "servo2_deg": out.servo2_deg,
                           "mode": "open_loop" if settings.open_loop else "closed_loop", "status": out.status})
                counts["ticks"] += 1
                counts["held"] += out.status.startswith("hold")
                if on_progress is not None:
                    on_progress(min(int(t - t0), total_s), total_s, f"target {target:6.1f} deg, {out.status}")
        finally:
            log.close()

    doc = {"plan": plan.mode, "model": actuation.model, "end_s": plan.end_s,
           **{k: v for k, v in vars(settings).items()}}
    res = run_session("control", rig, out_dir, doc, body)
    return ControlResult(Path(out_dir), counts["ticks"], res.frames, counts["held"], plan, res.notes)


