"""Kinematics of a one-DOF tendon-driven revolute joint.

Geometry (see ``kinematics.md`` and ``tendon_geometry.png``): a pin joint at the centre ``B`` of a tube of outer
diameter ``D`` joins a proximal and a distal link. Two inelastic tendons run along opposite sides of the tube at
``D/2`` from its axis. A tendon leaves the proximal link at its edge ``E`` (``l1`` from ``B`` along the axis) and
enters the distal link at its edge ``Dp`` (``l2`` from ``B``). At 0 deg the free span ``E Dp`` is straight, of length
``l = l1 + l2``.

* ``f(dL)``: magnitude of the joint angle when the tendon on the *inside* of the bend is shortened by ``dL``
  (mean -> extreme).
* ``g(dL)``: magnitude of the joint angle when the tendon on the *outside* of the bend is longer than ``l`` by
  ``dL`` (extreme -> mean).

Motor 1 pulls the tendon that bends the joint to negative angles, motor 2 the one that bends it to positive angles:

========  ==================  ==================
motor     'out' (mean->ext.)  'back' (ext.->mean)
========  ==================  ==================
1         theta = -f(dL)      theta = +g(dL)
2         theta = +f(dL)      theta = -g(dL)
========  ==================  ==================

Units: lengths in mm, public angles in degrees (``*_deg``); radians are used internally only (``*_rad``).

The triangle ``E B Dp`` is solved with the half-angle form of the law of cosines,
``tan(gamma/2) = sqrt((c - |a-b|)(c + |a-b|) / ((a+b-c)(a+b+c)))``, which is algebraically identical to
``gamma = arccos((a^2 + b^2 - c^2) / (2ab))`` but stays accurate at both ends of the valid ranges, where ``arccos``
loses about half of the significant digits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import tomli_w

from ..errors import ConfigError
from ..files import Fields, read_toml, write_text_atomic

ArrayLike = npt.ArrayLike
FloatOrArray = float | np.ndarray

MOTORS: tuple[int, int] = (1, 2)
DIRECTIONS: tuple[str, str] = ("out", "back")

# Relative tolerance for a user-supplied nominal tendon length l versus l1 + l2.
_L_REL_TOL = 1e-6
# Absolute slack (mm / deg) accepted at the ends of a valid range to absorb floating-point rounding.
_EPS_MM = 1e-12
_EPS_DEG = 1e-9


# --------------------------------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------------------------------


def _check_positive_finite(name: str, value: float, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a number in {unit}, got {value!r}") from exc
    if not math.isfinite(v) or v <= 0.0:
        raise ConfigError(f"{name} must be a positive finite length in {unit}, got {value!r}")
    return v


def _as_float_array(name: str, value: ArrayLike, unit: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be numeric ({unit}), got {value!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be finite ({unit}), got {value!r}")
    return arr


def _out(arr: np.ndarray, scalar_input: bool) -> FloatOrArray:
    return float(arr) if scalar_input else arr


def _check_range(name: str, arr: np.ndarray, lo: float, hi: float, unit: str, eps: float, what: str) -> None:
    bad = (arr < lo - eps) | (arr > hi + eps)
    if np.any(bad):
        first = float(arr[bad].flat[0]) if arr.ndim else float(arr)
        raise ConfigError(
            f"{name} = {first:.9g} {unit} is outside the valid range of {what}: [{lo:.9g}, {hi:.9g}] {unit}"
        )


def _half_angle(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """gamma = 2 atan2(sqrt(p), sqrt(q)) with p = (c-|a-b|)(c+|a-b|), q = (a+b-c)(a+b+c)."""
    return 2.0 * np.arctan2(np.sqrt(np.maximum(p, 0.0)), np.sqrt(np.maximum(q, 0.0)))


def check_motor(motor: int) -> int:
    """``motor`` if it is 1 or 2, else ConfigError."""
    if isinstance(motor, bool) or motor not in MOTORS:
        raise ConfigError(f"motor must be 1 or 2, got {motor!r}")
    return int(motor)


def check_direction(direction: str) -> str:
    """``direction`` if it is 'out' or 'back', else ConfigError."""
    if direction not in DIRECTIONS:
        raise ConfigError(f"direction must be 'out' (mean -> extreme) or 'back' (extreme -> mean), got {direction!r}")
    return direction


# --------------------------------------------------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TendonGeometry:
    """Joint geometry in mm.

    ``l1_mm``: joint centre B to the proximal link edge (tendon exit E), along the tube axis.
    ``l2_mm``: joint centre B to the distal link edge (tendon entry Dp), along the tube axis.
    ``diameter_mm``: outer tube diameter D; the tendons run at D/2 from the axis.
    ``l_mm``: optional nominal free tendon length at 0 deg; it must equal ``l1_mm + l2_mm`` (relative tolerance
    1e-6). The computations always use ``l1_mm + l2_mm``.
    """

    l1_mm: float
    l2_mm: float
    diameter_mm: float
    l_mm: float | None = None

    def __post_init__(self) -> None:
        l1 = _check_positive_finite("l1_mm", self.l1_mm, "mm")
        l2 = _check_positive_finite("l2_mm", self.l2_mm, "mm")
        _check_positive_finite("diameter_mm", self.diameter_mm, "mm")
        if self.l_mm is not None:
            lu = _check_positive_finite("l_mm", self.l_mm, "mm")
            if abs(lu - (l1 + l2)) > _L_REL_TOL * (l1 + l2):
                raise ConfigError(
                    f"l_mm = {lu:.9g} mm is inconsistent with the geometry: the straight tendon between E and Dp at "
                    f"0 deg must have length l1_mm + l2_mm = {l1 + l2:.9g} mm (relative tolerance {_L_REL_TOL:g})"
                )

    # -- basic lengths ------------------------------------------------------------------------------------------------
    @property
    def half_diameter_mm(self) -> float:
        """Tendon offset from the tube axis, D/2 (mm)."""
        return 0.5 * float(self.diameter_mm)

    @property
    def l(self) -> float:  # noqa: E743 - name fixed by the model
        """Nominal free tendon length at 0 deg, l = l1 + l2 (mm)."""
        return float(self.l1_mm) + float(self.l2_mm)

    @property
    def l_be(self) -> float:
        """|B E| = sqrt(l1^2 + (D/2)^2) (mm)."""
        return math.hypot(self.l1_mm, self.half_diameter_mm)

    @property
    def l_bd(self) -> float:
        """|B Dp| = sqrt(l2^2 + (D/2)^2) (mm)."""
        return math.hypot(self.l2_mm, self.half_diameter_mm)

    @property
    def alpha_rad(self) -> float:
        """Angle between the tube axis and B E: atan((D/2) / l1)."""
        return math.atan2(self.half_diameter_mm, self.l1_mm)

    @property
    def beta_rad(self) -> float:
        """Angle between the tube axis and B Dp: atan((D/2) / l2)."""
        return math.atan2(self.half_diameter_mm, self.l2_mm)

    @property
    def _abs_diff(self) -> float:
        """|l_be - l_bd|, computed without cancellation."""
        l1, l2 = float(self.l1_mm), float(self.l2_mm)
        return abs((l1 - l2) * (l1 + l2) / (self.l_be + self.l_bd))

    @property
    def f_max_dl_mm(self) -> float:
        """Largest shortening of the inside tendon: l - |l_be - l_bd| (gamma = 0)."""
        return self.l - self._abs_diff

    @property
    def g_max_dl_mm(self) -> float:
        """Largest lengthening of the outside tendon: l_be + l_bd - l (gamma = pi), computed without cancellation."""
        h2 = self.half_diameter_mm**2
        return h2 / (self.l_be + self.l1_mm) + h2 / (self.l_bd + self.l2_mm)

    @property
    def rest_angle_rad(self) -> float:
        """Angle E B Dp at 0 deg, pi - alpha - beta (computed from the triangle sides)."""
        return float(self._gamma_f(np.asarray(0.0)))

    @property
    def f_max_angle_deg(self) -> float:
        """Upper end of the range of f: pi - alpha - beta, in degrees."""
        return math.degrees(self.rest_angle_rad)

    @property
    def g_max_angle_deg(self) -> float:
        """Upper end of the range of g: alpha + beta, in degrees."""
        return math.degrees(math.pi - self.rest_angle_rad)

    @property
    def max_angle_deg(self) -> float:
        """Largest joint angle magnitude reachable with both tendons taut: min(pi - alpha - beta, alpha + beta)."""
        return min(self.f_max_angle_deg, self.g_max_angle_deg)

    # -- triangle solutions (internal, radians) ---------------------------------------------------------------------
    def _gamma_f(self, dl_mm: np.ndarray) -> np.ndarray:
        """Angle at B of the triangle with sides l_be, l_bd and chord c = l - dL."""
        a_b, ab_sum, l_ = self._abs_diff, self.l_be + self.l_bd, self.l
        p = (self.f_max_dl_mm - dl_mm) * (l_ + a_b - dl_mm)
        q = (self.g_max_dl_mm + dl_mm) * (ab_sum + l_ - dl_mm)
        return _half_angle(p, q)

    def _gamma_g(self, dl_mm: np.ndarray) -> np.ndarray:
        """Angle at B of the triangle with sides l_be, l_bd and chord c = l + dL."""
        a_b, ab_sum, l_ = self._abs_diff, self.l_be + self.l_bd, self.l
        p = (self.f_max_dl_mm + dl_mm) * (l_ + a_b + dl_mm)
        q = (self.g_max_dl_mm - dl_mm) * (ab_sum + l_ + dl_mm)
        return _half_angle(p, q)


def f_deg(geom: TendonGeometry, dl_mm: ArrayLike) -> FloatOrArray:
    """Joint angle magnitude (deg) for a shortening ``dl_mm`` (mm) of the inside tendon (mean -> extreme).

    f(dL) = pi - (alpha + beta + gamma), gamma = arccos((l_be^2 + l_bd^2 - (l - dL)^2) / (2 l_be l_bd)).
    Valid for 0 <= dL <= l - |l_be - l_bd|. Vectorised over ``dl_mm``.
    """
    scalar = np.ndim(dl_mm) == 0
    dl = _as_float_array("dL", dl_mm, "mm")
    _check_range("dL", dl, 0.0, geom.f_max_dl_mm, "mm", _EPS_MM, "f (mean -> extreme)")
    dl = np.clip(dl, 0.0, geom.f_max_dl_mm)
    theta_rad = geom.rest_angle_rad - geom._gamma_f(dl)
    return _out(np.degrees(theta_rad), scalar)


def g_deg(geom: TendonGeometry, dl_mm: ArrayLike) -> FloatOrArray:
    """Joint angle magnitude (deg) when the outside tendon is ``dl_mm`` (mm) longer than l (extreme -> mean).

    g(dL) = beta - psi, psi = pi - (alpha + gamma), gamma = arccos((l_be^2 + l_bd^2 - (l + dL)^2) / (2 l_be l_bd)).
    Valid for 0 <= dL <= l_be + l_bd - l. Vectorised over ``dl_mm``.
    """
    scalar = np.ndim(dl_mm) == 0
    dl = _as_float_array("dL", dl_mm, "mm")
    _check_range("dL", dl, 0.0, geom.g_max_dl_mm, "mm", _EPS_MM, "g (extreme -> mean)")
    dl = np.clip(dl, 0.0, geom.g_max_dl_mm)
    theta_rad = geom._gamma_g(dl) - geom.rest_angle_rad
    return _out(np.degrees(theta_rad), scalar)


def f_inverse_mm(geom: TendonGeometry, angle_deg: ArrayLike) -> FloatOrArray:
    """Shortening dL (mm) of the inside tendon that gives the joint angle magnitude ``|angle_deg|`` by f.

    Valid for 0 <= |angle| <= 180 - alpha - beta (deg). Vectorised.
    """
    scalar = np.ndim(angle_deg) == 0
    ang = np.abs(_as_float_array("angle", angle_deg, "deg"))
    _check_range("|angle|", ang, 0.0, geom.f_max_angle_deg, "deg", _EPS_DEG, "f (mean -> extreme)")
    theta_rad = np.minimum(np.radians(ang), geom.rest_angle_rad)
    gamma_rest = geom.rest_angle_rad
    gamma = gamma_rest - theta_rad
    a, b = geom.l_be, geom.l_bd
    c = np.sqrt(geom._abs_diff**2 + 4.0 * a * b * np.sin(0.5 * gamma) ** 2)
    # near theta = 0: l - c = (l^2 - c^2) / (l + c), l^2 - c^2 = 4ab sin(theta/2) sin((gamma_rest + gamma)/2)
    dl_small = 4.0 * a * b * np.sin(0.5 * theta_rad) * np.sin(0.5 * (gamma_rest + gamma)) / (geom.l + c)
    # near gamma = 0: dL = f_max - (c - |a - b|), c - |a - b| = 4ab sin^2(gamma/2) / (c + |a - b|)
    # (when l_be == l_bd and gamma == 0 both numerator and denominator vanish, and c - |a - b| = 0)
    denom = c + geom._abs_diff
    excess = 4.0 * a * b * np.sin(0.5 * gamma) ** 2 / np.where(denom > 0.0, denom, 1.0)
    dl_large = geom.f_max_dl_mm - np.where(denom > 0.0, excess, 0.0)
    dl = np.where(dl_small <= 0.5 * geom.f_max_dl_mm, dl_small, dl_large)
    return _out(np.clip(dl, 0.0, geom.f_max_dl_mm), scalar)


def g_inverse_mm(geom: TendonGeometry, angle_deg: ArrayLike) -> FloatOrArray:
    """Extra length dL (mm) of the outside tendon at the joint angle magnitude ``|angle_deg|`` (inverse of g).

    Valid for 0 <= |angle| <= alpha + beta (deg). Vectorised.
    """
    scalar = np.ndim(angle_deg) == 0
    ang = np.abs(_as_float_array("angle", angle_deg, "deg"))
    _check_range("|angle|", ang, 0.0, geom.g_max_angle_deg, "deg", _EPS_DEG, "g (extreme -> mean)")
    gamma_rest = geom.rest_angle_rad
    theta_rad = np.minimum(np.radians(ang), math.pi - gamma_rest)
    gamma = gamma_rest + theta_rad
    a, b = geom.l_be, geom.l_bd
    ab_sum = a + b
    c = np.sqrt(np.maximum(ab_sum**2 - 4.0 * a * b * np.cos(0.5 * gamma) ** 2, 0.0))
    # near theta = 0: c - l = (c^2 - l^2) / (c + l), c^2 - l^2 = 4ab sin(theta/2) sin((gamma + gamma_rest)/2)
    dl_small = 4.0 * a * b * np.sin(0.5 * theta_rad) * np.sin(0.5 * (gamma_rest + gamma)) / (geom.l + c)
    # near gamma = pi: dL = g_max - (a + b - c), a + b - c = 4ab cos^2(gamma/2) / (a + b + c)
    dl_large = geom.g_max_dl_mm - 4.0 * a * b * np.cos(0.5 * gamma) ** 2 / (ab_sum + c)
    dl = np.where(dl_small <= 0.5 * geom.g_max_dl_mm, dl_small, dl_large)
    return _out(np.clip(dl, 0.0, geom.g_max_dl_mm), scalar)


# --------------------------------------------------------------------------------------------------------------------
# servos and joint
# --------------------------------------------------------------------------------------------------------------------


#: the largest servo angle a tendon file may name: one turn either way, deg
MAX_SERVO_DEG = 360.0


@dataclass(frozen=True)
class Servo:
    """One motor: tendon change dL = r * phi (phi in rad, measured from ``taut_deg``).

    ``moment_arm_mm``: r in mm. ``taut_deg``: absolute servo angle at which its tendon is just taut with the joint at
    0 deg. Increasing the servo angle pulls the tendon in; decreasing it pays the tendon out.
    """

    moment_arm_mm: float
    taut_deg: float = 0.0

    def __post_init__(self) -> None:
        _check_positive_finite("moment_arm_mm", self.moment_arm_mm, "mm")
        if not math.isfinite(float(self.taut_deg)):
            raise ConfigError(f"taut_deg must be a finite angle in deg, got {self.taut_deg!r}")
        if abs(float(self.taut_deg)) > MAX_SERVO_DEG:
            raise ConfigError(f"taut_deg must be a servo angle within +-{MAX_SERVO_DEG:g} deg (one turn), got "
                              f"{self.taut_deg!r}")

    def pulled_mm(self, servo_deg: float) -> float:
        """Signed tendon change r * (servo - taut) in mm: > 0 pulled in, < 0 paid out."""
        return float(self.moment_arm_mm) * math.radians(float(servo_deg) - float(self.taut_deg))

    def servo_for_pulled_deg(self, pulled_mm: float) -> float:
        """Absolute servo angle (deg) for a signed tendon change ``pulled_mm`` (mm)."""
        return float(self.taut_deg) + math.degrees(float(pulled_mm) / float(self.moment_arm_mm))


@dataclass(frozen=True)
class Command:
    """One step of a command sequence.

    ``motor``/``direction``: the pulling motor and its regime for the move that ends at ``target_deg``.
    ``servo1_deg``/``servo2_deg``: absolute servo commands holding the joint at ``target_deg``.
    ``dl1_mm``/``dl2_mm``: signed tendon changes r * (servo - taut) of motors 1 and 2 (mm; > 0 pulled in,
    < 0 paid out).
    """

    target_deg: float
    motor: int
    direction: str
    servo1_deg: float
    servo2_deg: float
    dl1_mm: float
    dl2_mm: float


@dataclass(frozen=True)
class TendonJoint:
    """Two-motor antagonistic tendon joint.

    Motor 1 bends the joint to negative angles, motor 2 to positive angles. ``theta_max_deg`` is an optional
    mechanical limit on |theta| (deg); it may not exceed ``geometry.max_angle_deg``.
    """

    geometry: TendonGeometry
    motor1: Servo
    motor2: Servo
    theta_max_deg: float | None = None

    def __post_init__(self) -> None:
        if self.theta_max_deg is not None:
            t = float(self.theta_max_deg)
            if not math.isfinite(t) or t <= 0.0:
                raise ConfigError(f"theta_max_deg must be a positive finite angle in deg, got {self.theta_max_deg!r}")
            if t > self.geometry.max_angle_deg + _EPS_DEG:
                raise ConfigError(
                    f"theta_max_deg = {t:.9g} deg exceeds the geometric limit of this joint, "
                    f"{self.geometry.max_angle_deg:.9g} deg"
                )

    @property
    def limit_deg(self) -> float:
        """Largest commandable |theta| (deg): theta_max_deg if set, else the geometric limit."""
        if self.theta_max_deg is None:
            return self.geometry.max_angle_deg
        return float(self.theta_max_deg)

    def servo(self, motor: int) -> Servo:
        """The servo of motor 1 or 2."""
        return self.motor1 if check_motor(motor) == 1 else self.motor2

    def _check_limit(self, angle_deg: float) -> None:
        if self.theta_max_deg is not None and abs(angle_deg) > float(self.theta_max_deg) + _EPS_DEG:
            raise ConfigError(
                f"joint angle {angle_deg:.9g} deg is outside the mechanical limit "
                f"[{-float(self.theta_max_deg):.9g}, {float(self.theta_max_deg):.9g}] deg"
            )

    def angle_deg(self, motor: int, servo_deg: float, direction: str) -> float:
        """Signed joint angle (deg) from the absolute servo command ``servo_deg`` (deg) of ``motor``.

        'out': dL = r * (servo - taut) >= 0, the motor's tendon is on the inside; theta = -f (motor 1), +f (motor 2).
        'back': dL = r * (taut - servo) >= 0, how much the motor's tendon is still paid out; it is on the outside;
        theta = +g (motor 1), -g (motor 2).
        """
        motor = check_motor(motor)
        direction = check_direction(direction)
        s = self.servo(motor)
        pulled = s.pulled_mm(servo_deg)
        if direction == "out":
            dl = pulled
            if dl < -_EPS_MM:
                raise ConfigError(
                    f"servo angle {float(servo_deg):.9g} deg of motor {motor} gives dL = {dl:.9g} mm for 'out'; "
                    f"dL must be >= 0 mm, i.e. servo >= taut = {float(s.taut_deg):.9g} deg"
                )
            mag = float(f_deg(self.geometry, max(dl, 0.0)))
            theta = -mag if motor == 1 else mag
        else:
            dl = -pulled
            if dl < -_EPS_MM:
                raise ConfigError(
                    f"servo angle {float(servo_deg):.9g} deg of motor {motor} gives dL = {dl:.9g} mm for 'back'; "
                    f"dL must be >= 0 mm, i.e. servo <= taut = {float(s.taut_deg):.9g} deg"
                )
            mag = float(g_deg(self.geometry, max(dl, 0.0)))
            theta = mag if motor == 1 else -mag
        self._check_limit(theta)
        return theta

    def servo_deg(self, angle_deg: float) -> tuple[float, float]:
        """Absolute servo commands (motor1, motor2) in deg holding the joint at ``angle_deg`` (deg).

        The motor on the inside of the bend is pulled in by f^-1(|theta|); the other is paid out by g^-1(|theta|), so
        both tendons stay taut.
        """
        theta = float(angle_deg)
        if not math.isfinite(theta):
            raise ConfigError(f"angle_deg must be finite, got {angle_deg!r}")
        self._check_limit(theta)
        if theta == 0.0:
            return float(self.motor1.taut_deg), float(self.motor2.taut_deg)
        pull = float(f_inverse_mm(self.geometry, abs(theta)))
        pay = float(g_inverse_mm(self.geometry, abs(theta)))
        if theta > 0.0:
            return self.motor1.servo_for_pulled_deg(-pay), self.motor2.servo_for_pulled_deg(pull)
        return self.motor1.servo_for_pulled_deg(pull), self.motor2.servo_for_pulled_deg(-pay)

    def active_motor(self, from_deg: float, to_deg: float) -> tuple[int, str]:
        """Pulling motor and regime ('out' or 'back') for a move from ``from_deg`` to ``to_deg`` (deg).

        Away from 0: motor 2 'out' (to positive), motor 1 'out' (to negative). Towards 0: motor 1 'back' (from
        positive), motor 2 'back' (from negative). A move that crosses 0 must be split at 0 (``command_sequence``
        does this); a zero-length move has no pulling motor. Both raise ValueError.
        """
        a, b = float(from_deg), float(to_deg)
        if not (math.isfinite(a) and math.isfinite(b)):
            raise ConfigError(f"angles must be finite, got from_deg={from_deg!r}, to_deg={to_deg!r}")
        if a == b:
            raise ConfigError(f"move from {a:.9g} deg to {b:.9g} deg has zero length: no motor pulls")
        if a * b < 0.0:
            raise ConfigError(
                f"move from {a:.9g} deg to {b:.9g} deg crosses 0 deg; split it at 0 deg (command_sequence does this)"
            )
        if a >= 0.0 and b >= 0.0:
            return (2, "out") if b > a else (1, "back")
        return (1, "out") if b < a else (2, "back")

    def _command(self, current: float, target: float) -> Command:
        motor, direction = self.active_motor(current, target)
        s1, s2 = self.servo_deg(target)
        return Command(
            target_deg=float(target),
            motor=motor,
            direction=direction,
            servo1_deg=s1,
            servo2_deg=s2,
            dl1_mm=self.motor1.pulled_mm(s1),
            dl2_mm=self.motor2.pulled_mm(s2),
        )

    def command_sequence(self, targets_deg: Sequence[float], start_deg: float = 0.0) -> list[Command]:
        """Commands that move the joint through ``targets_deg`` (deg) starting at ``start_deg``.

        A move crossing 0 gets an intermediate 0-deg command; a target equal to the current angle is skipped.
        """
        current = float(start_deg)
        self._check_limit(current)
        commands: list[Command] = []
        for raw in targets_deg:
            target = float(raw)
            self._check_limit(target)
            if current * target < 0.0:
                commands.append(self._command(current, 0.0))
                current = 0.0
            if target != current:
                commands.append(self._command(current, target))
                current = target
        return commands


TENDON_FILE_HEADER = "# jointvision tendon joint (derived model): lengths in mm, angles in deg\n"


def save_tendon_joint(joint: TendonJoint, path: str | Path) -> None:
    """The derived model's design parameters as TOML (mm, deg), written atomically."""
    g = joint.geometry
    data: dict = {
        "geometry": {"l1_mm": g.l1_mm, "l2_mm": g.l2_mm, "diameter_mm": g.diameter_mm},
        "motor1": {"moment_arm_mm": joint.motor1.moment_arm_mm, "taut_deg": joint.motor1.taut_deg},
        "motor2": {"moment_arm_mm": joint.motor2.moment_arm_mm, "taut_deg": joint.motor2.taut_deg},
    }
    if joint.theta_max_deg is not None:
        data["theta_max_deg"] = joint.theta_max_deg
    write_text_atomic(path, TENDON_FILE_HEADER + tomli_w.dumps(data))


def load_tendon_joint(path: str | Path) -> TendonJoint:
    """Read a tendon model written by ``save_tendon_joint``; every field is checked."""
    f = Fields(read_toml(path, "tendon model"), path)
    g = f.table("geometry", required=True)
    motors = []
    for name in ("motor1", "motor2"):
        m = f.table(name, required=True)
        motors.append(Servo(m.number("moment_arm_mm", lo=0.0, lo_open=True, hi=1000.0),
                            m.number("taut_deg", 0.0, lo=-3600.0, hi=3600.0)))
    try:
        return TendonJoint(
            TendonGeometry(g.number("l1_mm", lo=0.0, lo_open=True, hi=1000.0),
                           g.number("l2_mm", lo=0.0, lo_open=True, hi=1000.0),
                           g.number("diameter_mm", lo=0.0, lo_open=True, hi=1000.0)),
            motors[0], motors[1], f.optional_number("theta_max_deg", lo=0.0, lo_open=True, hi=180.0),
        )
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
