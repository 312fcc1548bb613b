"""The actuation map: the servo commands that move the joint through a list of target angles, from the
derived tendon model or, where it has been measured, the calibrated one."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..errors import ConfigError
from .fit import CalibratedModel
from .model import TendonJoint


@dataclass(frozen=True)
class ActuationStep:
    """One target: the pulling motor and its regime, both servo commands (deg), and which model gave them."""

    target_deg: float
    motor: int
    direction: str
    servo1_deg: float
    servo2_deg: float
    model: str  # "derived" or "calibrated"

    def as_row(self) -> dict[str, object]:
        return {"target_deg": self.target_deg, "motor": self.motor, "direction": self.direction,
                "servo1_deg": self.servo1_deg, "servo2_deg": self.servo2_deg, "model": self.model}


def parse_targets(text: str) -> list[float]:
    """Target angles from ``"20,-15,0"`` (deg)."""
    try:
        values = [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise ConfigError(f"targets must be angles in deg separated by commas, e.g. 20,-15,0, not {text!r}") from None
    if not values:
        raise ConfigError("give at least one target angle, e.g. 20,-15,0")
    return values


def actuation_sequence(
    joint: TendonJoint, targets_deg: Sequence[float], start_deg: float = 0.0,
    calibrated: CalibratedModel | None = None,
) -> list[ActuationStep]:
    """The commands for ``targets_deg`` from ``start_deg``: the derived model's (moves across 0 split at 0), with
    the pulling motor's servo replaced by the calibrated model's inverse where ``calibrated`` is given."""
    steps = []
    for c in joint.command_sequence(targets_deg, start_deg):
        s1, s2 = c.servo1_deg, c.servo2_deg
        if calibrated is not None and c.target_deg != 0.0:
            try:
                dl = calibrated.dl_mm(c.motor, c.target_deg, c.direction)
            except ConfigError as exc:
                raise ConfigError(f"the calibrated model cannot command motor {c.motor} {c.direction}: {exc}") from None
            if c.motor == 1:
                s1 = joint.motor1.servo_for_pulled_deg(dl)
            else:
                s2 = joint.motor2.servo_for_pulled_deg(dl)
        steps.append(ActuationStep(c.target_deg, c.motor, c.direction, s1, s2,
                                   "calibrated" if calibrated is not None else "derived"))
    return steps
