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
  position (the lab runs' ``experiments`` stop) and every log ends at its last complete row.

``control.csv`` has one row per tick, written as it goes: ``t_s, target_deg, angle_deg`` (filtered vision),
``angle_raw_deg, true_angle_deg`` (the simulator's truth), ``servo1_deg, servo2_deg, mode, status``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from jointvision.errors import ConfigError, MeasurementError
from jointvision.files import check_number
from jointvision.tendon.fit import CalibratedModel
from jointvision.tendon.model import TendonJoint

CONTROL_COLUMNS = ["t_s", "target_deg", "angle_deg", "angle_raw_deg", "true_angle_deg", "servo1_deg", "servo2_deg",
                   "mode", "status"]
#: the settling band of the step-response metrics, deg
SETTLE_BAND_DEG = 0.5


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

    def __post_init__(self) -> None:
        for name in ("kp", "ki_per_s", "kd_s", "reference_tau_s", "vision_delay_s"):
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
                    raise MeasurementError(f"the vision has had no usable angle for {t_s - self._last_fresh_s:.2f} s "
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


# ------------------------------------------------------------------------------------------------- plans
@dataclass(frozen=True)
class Plan:
    """The desired angle over time: ``segments`` of (start s, target deg, kind) where kind is ``step`` (held
    from its start) or ``ramp`` (interpolated to the next segment's target: a trajectory); ``end_s`` when the
    run ends; ``mode`` names it (``to``, ``targets``, ``trajectory``, ``discrete``, ``continuous``)."""

    mode: str
    times_s: tuple[float, ...]
    targets_deg: tuple[float, ...]
    end_s: float
    interpolate: bool = False
    sweep: tuple[float, float, int, float] | None = None  # amplitude, period, cycles, rest (continuous)

    def target_deg(self, t_s: float) -> float:
        if self.sweep is not None:
            from jointvision.sim.lab import sweep_deg

            amp, period, cycles, rest = self.sweep
            return sweep_deg(t_s - rest, amp, period, cycles)
        k = int(np.searchsorted(self.times_s, t_s, side="right")) - 1
        if k < 0:
            return self.targets_deg[0]
        if not self.interpolate or k >= len(self.times_s) - 1:
            return self.targets_deg[k]
        t0, t1 = self.times_s[k], self.times_s[k + 1]
        a0, a1 = self.targets_deg[k], self.targets_deg[k + 1]
        return a0 + (a1 - a0) * (t_s - t0) / (t1 - t0)

    def step_index(self, t_s: float) -> int:
        return max(int(np.searchsorted(self.times_s, t_s, side="right")) - 1, 0)

    @property
    def steps(self) -> list[tuple[float, float, float]]:
        """The held steps: (start s, end s, target deg); none for a trajectory or a sweep."""
        if self.interpolate or self.sweep is not None:
            return []
        ends = (*self.times_s[1:], self.end_s)
        return list(zip(self.times_s, ends, self.targets_deg, strict=True))


def targets_plan(targets_deg: Sequence[float], hold_s: float, mode: str = "targets", start_s: float = 0.0) -> Plan:
    """Each target held ``hold_s``, after ``start_s`` at 0 deg."""
    check_number(hold_s, "--hold-s", lo=0.0, lo_open=True, hi=1e5)
    times = [k * hold_s + start_s for k in range(len(targets_deg))]
    targets = list(targets_deg)
    if start_s > 0:
        times, targets = [0.0, *times], [0.0, *targets]
    return Plan(mode, tuple(times), tuple(float(t) for t in targets), times[-1] + hold_s)


def _csv_rows(path: Path, what: str, columns: Sequence[str]) -> list[dict[str, str]]:
    """The rows of a CSV file that must have ``columns`` (ConfigError naming ``what`` otherwise)."""
    import csv

    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror}") from None
    except (UnicodeDecodeError, csv.Error):
        raise ConfigError(f"{what} {path} is not a text CSV file") from None
    if not rows or not set(columns) <= set(rows[0]):
        raise ConfigError(f"{what} {path} needs the columns {', '.join(columns)} and at least one row")
    return rows


def trajectory_plan(path: str | Path) -> Plan:
    """A trajectory file: CSV with columns ``t_s, angle_deg`` (increasing times), linearly interpolated."""
    path = Path(path)
    rows = _csv_rows(path, "the trajectory", ["t_s", "angle_deg"])
    times, angles = [], []
    for n, row in enumerate(rows, start=2):
        try:
            t, a = float(row["t_s"]), float(row["angle_deg"])
        except (TypeError, ValueError):
            raise ConfigError(f"{path} line {n}: t_s and angle_deg must be numbers") from None
        if not (math.isfinite(t) and math.isfinite(a)) or (times and t <= times[-1]) or t < 0:
            raise ConfigError(f"{path} line {n}: times must be finite, >= 0 and increasing, angles finite")
        times.append(t)
        angles.append(a)
    return Plan("trajectory", tuple(times), tuple(angles), times[-1], interpolate=True)


def sweep_plan(amplitude_deg: float, period_s: float, cycles: int, rest_s: float) -> Plan:
    """The lab runs' continuous sweep: a rest at 0 deg, ``cycles`` sine cycles through +-amplitude, a rest."""
    return Plan("continuous", (0.0,), (0.0,), 2 * rest_s + cycles * period_s,
                sweep=(float(amplitude_deg), float(period_s), int(cycles), float(rest_s)))


PLAN_MODES = ("--to", "--targets", "--trajectory", "--protocol")


def make_plan(to_deg: float | None = None, targets: str | None = None, trajectory: str | Path | None = None,
              protocol: str | None = None, hold_s: float = 3.0) -> Plan:
    """The plan of one of ``--to ANGLE``, ``--targets 10,25,40``, ``--trajectory FILE``, ``--protocol discrete``
    (the lab runs' discretized protocol, each target held ``hold_s``) or ``--protocol continuous`` (their sweep:
    a 1.5 s rest, two 8 s cycles through +-40 deg, a rest)."""
    from jointvision.tendon.actuation import parse_targets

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
        from jointvision.experiments import DiscreteSettings

        return targets_plan(DiscreteSettings().targets(), hold_s, "discrete")
    if protocol == "continuous":
        from jointvision.experiments import ContinuousSettings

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


def run_control(rig: Any, out_dir: Path, plan: Plan, settings: ControlSettings = ControlSettings()) -> ControlResult:
    """Drive the joint along ``plan`` on the rig (``experiments.Rig``) into the session folder ``out_dir``:
    one tick per camera frame, ``control.csv`` a row per tick (flushed), the session's other files as the lab
    runs write them; any stop leaves the servos at their safe position (``experiments``)."""
    from jointvision.experiments import _run
    from jointvision.filters import AngleKalman, FilterSettings
    from jointvision.io.sinks import RowLog
    from jointvision.joint.status import Status

    actuation = ActuationMap(rig.derived, rig.calibrated)
    ctrl = Controller(actuation, settings)
    counts = {"ticks": 0, "held": 0}

    def body(s: Any) -> None:
        s.angle_filter = AngleKalman(FilterSettings(stale_s=0.5))
        log = RowLog(Path(out_dir) / "control.csv", CONTROL_COLUMNS)
        try:
            safe = rig.safe_deg
            s.command(*safe, 0.0)
            ctrl.reset(safe, 0.0, s.now())
            t0: float | None = None
            while True:
                frame, _ = s.frame()
                row = s.last_row
                t = s.now()
                t0 = t if t0 is None else t0
                if t - t0 > plan.end_s:
                    break
                target = plan.target_deg(t - t0)
                s.step = plan.step_index(t - t0)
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
        finally:
            log.close()

    doc = {"plan": plan.mode, "model": actuation.model, "end_s": plan.end_s,
           **{k: v for k, v in vars(settings).items()}}
    res = _run("control", rig, out_dir, doc, body)
    return ControlResult(Path(out_dir), counts["ticks"], res.frames, counts["held"], plan, res.notes)


# ------------------------------------------------------------------------------------------------ metrics
@dataclass(frozen=True)
class StepMetrics:
    """One held step: rise time (10 -> 90 % of the step, s), overshoot past the target (deg, >= 0), settling
    time (from the step until the angle stays within ``SETTLE_BAND_DEG``, s; NaN if it never does) and the
    steady-state error (mean of angle - target over the last ``tail_s`` of the hold, deg)."""

    step: int
    t_start_s: float
    from_deg: float
    target_deg: float
    rise_s: float
    overshoot_deg: float
    settling_s: float
    steady_error_deg: float
    max_hold_move_deg: float

    def as_row(self) -> dict[str, object]:
        return dict(vars(self))


def step_metrics(t_s: np.ndarray, angle_deg: np.ndarray, steps: Sequence[tuple[float, float, float]],
                 tail_s: float = 0.5, band_deg: float = SETTLE_BAND_DEG) -> list[StepMetrics]:
    """The metrics of each step of ``steps`` ((start s, end s, target deg), times on ``t_s``'s clock) from the
    angle recorded ``angle_deg`` (NaN where unknown)."""
    t_s, angle_deg = np.asarray(t_s, float), np.asarray(angle_deg, float)
    out = []
    prev = 0.0
    for k, (a, b, target) in enumerate(steps):
        m = (t_s >= a) & (t_s < b) & np.isfinite(angle_deg)
        if m.sum() < 2:
            prev = target
            continue
        t, y = t_s[m] - a, angle_deg[m]
        size = target - prev
        nan = float("nan")
        if abs(size) > 1e-9:
            frac = (y - prev) / size
            i10, i90 = np.flatnonzero(frac >= 0.1), np.flatnonzero(frac >= 0.9)
            rise = float(t[i90[0]] - t[i10[0]]) if len(i10) and len(i90) else nan
            overshoot = max(float(np.max((y - target) * np.sign(size))), 0.0)
        else:
            rise, overshoot = nan, max(float(np.max(np.abs(y - target))), 0.0)
        outside = np.flatnonzero(np.abs(y - target) > band_deg)
        if not len(outside):
            settling = 0.0
        elif outside[-1] == len(y) - 1:
            settling = nan
        else:
            settling = float(t[outside[-1] + 1])
        tail = t >= (b - a) - tail_s
        steady = float(np.mean(y[tail] - target)) if tail.any() else nan
        settled = t >= settling if math.isfinite(settling) else np.zeros_like(t, bool)
        hold_move = float(np.ptp(y[settled])) if settled.sum() > 1 else nan
        out.append(StepMetrics(k, a, prev, target, rise, overshoot, settling, steady, hold_move))
        prev = target
    return out


def read_control_csv(path: str | Path) -> dict[str, np.ndarray]:
    """The numeric columns of a ``control.csv`` (empty cells NaN) and ``status``."""
    rows = _csv_rows(Path(path), "the control log", CONTROL_COLUMNS)

    def num(v: str) -> float:
        try:
            return float(v) if v != "" else float("nan")
        except ValueError:
            return float("nan")

    cols: dict[str, np.ndarray] = {c: np.array([num(r[c]) for r in rows]) for c in CONTROL_COLUMNS
                                   if c not in ("mode", "status")}
    cols["status"] = np.array([r["status"] for r in rows])
    cols["mode"] = np.array([r["mode"] for r in rows])
    return cols


def plot_control(cols: dict[str, np.ndarray], title: str = "") -> Any:
    """The figure of a run: target, vision (filtered and raw) and true angle over time; the error below; the
    servo commands at the bottom."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = cols["t_s"]
    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True, height_ratios=[3, 1.5, 1.5])
    ax[0].plot(t, cols["target_deg"], "k--", lw=1, label="target")
    ax[0].plot(t, cols["angle_raw_deg"], ".", ms=2, color="0.6", label="vision, per frame")
    ax[0].plot(t, cols["angle_deg"], lw=1.2, label="vision, filtered")
    if np.isfinite(cols["true_angle_deg"]).any():
        ax[0].plot(t, cols["true_angle_deg"], lw=1, label="true angle (simulator)")
    held = np.char.startswith(cols["status"].astype(str), "hold")
    if held.any():
        ax[0].plot(t[held], cols["target_deg"][held], "rx", ms=3, label="held (no usable vision)")
    ax[0].set_ylabel("joint angle (deg)")
    ax[0].legend(fontsize=8)
    ref = cols["true_angle_deg"] if np.isfinite(cols["true_angle_deg"]).any() else cols["angle_deg"]
    ax[1].plot(t, ref - cols["target_deg"], lw=1)
    ax[1].axhline(SETTLE_BAND_DEG, color="0.7", lw=0.8)
    ax[1].axhline(-SETTLE_BAND_DEG, color="0.7", lw=0.8)
    ax[1].set_ylim(-3, 3)
    ax[1].set_ylabel("angle - target (deg)")
    ax[2].plot(t, cols["servo1_deg"], lw=1, label="servo 1")
    ax[2].plot(t, cols["servo2_deg"], lw=1, label="servo 2")
    ax[2].set_ylabel("servo (deg)")
    ax[2].set_xlabel("t (s, session clock)")
    ax[2].legend(fontsize=8)
    if title:
        ax[0].set_title(title)
    fig.tight_layout()
    return fig
