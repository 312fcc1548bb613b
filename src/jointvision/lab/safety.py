"""How a lab run ends: one stop for every way (done, an error, a device lost, the vision lost, Ctrl-C, SIGTERM,
SIGHUP).

The stop sends the servos to where they should end (their safe position, the tendons just taut at 0 deg; or,
when the vision was lost and the policy is ``hold``, where they were last sent), at the controller's velocity
limit, and waits until the device says they are there: not moving and within ``tolerance_deg`` of the target,
at most the travel at the velocity limit plus ``margin_s``. Then the servos are disengaged. What it achieved is
one of

* ``confirmed``: every servo reported at its target, not moving;
* ``commanded-only``: every target was sent, but the device did not confirm it in time (or a second signal
  cut the wait short);
* ``failed``: a servo could not be sent its target (the controller gone and not back within its attach
  timeout).

A second signal while the stop runs does not interrupt it (the stop runs inside ``stopping.shielded()``): it ends
the wait for the confirmation (the targets are sent; the servos are still disengaged), and it is reported with
the stop.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from .. import stopping
from ..errors import ConfigError, DeviceError, JointVisionError, MeasurementError, SourceError

#: the policies on vision loss: hold the servos where they are (the default), or send them to the safe position
VISION_LOSS_POLICIES = ("hold", "safe")
#: how a run can end, as session.toml's ``stop_reason`` says it
STOP_REASONS = ("done", "error", "device-lost", "vision-lost", "SIGINT", "SIGTERM", "SIGHUP")


class VisionLost(MeasurementError):
    """The camera works, but no usable angle has come for longer than the run's vision timeout."""


@dataclass(frozen=True)
class StopSettings:
    """How a run stops: on vision loss (no usable angle for ``vision_timeout_s``) the servos are held where they
    were last sent (``vision_loss`` ``hold``) or sent to their safe position without vision (``safe``); the wait
    for the device's confirmation lasts the travel at the velocity limit plus ``margin_s``; a servo within
    ``tolerance_deg`` of its target and not moving has reached it; a controller that detached is waited for
    ``attach_timeout_s`` before the stop gives up on it. A camera whose picture has not changed for
    ``camera_freeze_s`` is a camera lost (the servos to their safe position), as an EM tracker whose frame
    number has not advanced (or that has seen neither tool) for ``em_watchdog_frames`` reads."""

    vision_loss: str = "hold"
    vision_timeout_s: float = 2.0
    camera_freeze_s: float = 0.5
    margin_s: float = 1.0
    tolerance_deg: float = 0.5
    attach_timeout_s: float = 2.0
    poll_s: float = 0.01
    em_watchdog_frames: int = 10

    def __post_init__(self) -> None:
        if self.vision_loss not in VISION_LOSS_POLICIES:
            raise ConfigError(f"--vision-loss is {' or '.join(VISION_LOSS_POLICIES)}, not {self.vision_loss!r}")
        if not (math.isfinite(self.vision_timeout_s) and 0.05 <= self.vision_timeout_s <= 3600):
            raise ConfigError(f"--vision-timeout-s must be within [0.05, 3600] s, not {self.vision_timeout_s!r}")


@dataclass
class StopOutcome:
    """What the stop did: ``servos_safe`` (``confirmed``, ``commanded-only`` or ``failed``), where the servos were
    sent (``position``: ``safe`` or ``held``; ``target_deg`` per motor), where the device last reported them
    (``final_deg``, None where it could not say), when the stop began and how long it took (s on the session
    clock), a signal that came while it ran, and notes."""

    servos_safe: str
    position: str
    target_deg: dict[int, float]
    final_deg: dict[int, float | None]
    started_s: float
    took_s: float
    signal: str | None = None
    notes: list[str] = field(default_factory=list)
    cut_short: bool = False

    def as_doc(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "servos_safe": self.servos_safe, "servos_position": self.position,
            "servos_target_deg": [self.target_deg.get(1), self.target_deg.get(2)],
            "servos_final_deg": [_or_unknown(self.final_deg.get(1)), _or_unknown(self.final_deg.get(2))],
            "stop_took_s": self.took_s}
        if self.signal:
            doc["signal_while_stopping"] = self.signal
        return doc

    def sentence(self) -> str:
        if self.position == "safe":
            what = {"confirmed": "the servos are at their safe position, confirmed by the controller",
                    "commanded-only": "the servos were sent to their safe position, not confirmed by the controller",
                    "failed": "the servos could not be sent to their safe position"}[self.servos_safe]
        else:
            what = {"confirmed": "the servos are held where they were, confirmed by the controller",
                    "commanded-only": "the servos were sent to hold where they were, not confirmed by the controller",
                    "failed": "the servos could not be held where they were"}[self.servos_safe]
        if self.signal:
            what += f" ({self.signal} while stopping{' cut the wait short' if self.cut_short else ''})"
        return what


def stop_reason(error: BaseException | None) -> str:
    """How a run ended, one of ``STOP_REASONS``."""
    if error is None:
        return "done"
    if isinstance(error, stopping.Stopped):
        return error.name if error.name in STOP_REASONS else "SIGINT"
    if isinstance(error, KeyboardInterrupt):
        return "SIGINT"
    if isinstance(error, VisionLost):
        return "vision-lost"
    if isinstance(error, DeviceError | SourceError):
        return "device-lost"
    return "error"


def stop_servos(servos: Any, target_deg: dict[int, float], now: Callable[[], float],
                sleep: Callable[[float], None], settings: StopSettings = StopSettings(),
                position: str = "safe", signals: Sequence[int] = ()) -> StopOutcome:
    """Send each motor of ``target_deg`` there, wait for the device to confirm (see the module doc), disengage.
    ``signals``: the list ``stopping.shielded()`` collects signals in (the stop runs inside it): a signal there
    ends the wait and is returned in ``signal``."""
    t0 = now()
    notes: list[str] = []
    sent: dict[int, float] = {}
    failed = False
    for motor, deg in sorted(target_deg.items()):
        for attempt in (0, 1):
            try:
                servos.set_target_deg(motor, deg)
                sent[motor] = deg
                break
            except (JointVisionError, OSError) as exc:
                wait = getattr(servos, "wait_attached", None)
                if attempt == 0 and wait is not None and _safe_call(lambda w=wait: w(settings.attach_timeout_s)):
                    continue  # the controller came back (its settings applied again): send it once more
                failed = True
                notes.append(f"motor {motor} could not be sent to {deg:.2f} deg: {exc}")
                break
    # how long the moves take at the velocity limit (from where the device says each servo is)
    longest = 0.0
    for motor, deg in sent.items():
        here = _safe_call(lambda m=motor: servos.position_deg(m))
        v = _safe_call(lambda m=motor: servos.velocity_limit_deg_s(m)) or 0.0
        travel = abs(deg - here) if isinstance(here, float) else 180.0
        longest = max(longest, travel / v if v > 0 else 0.0)
    deadline = now() + longest + settings.margin_s
    reached: dict[int, bool] = {m: False for m in sent}
    final: dict[int, float | None] = {m: None for m in target_deg}
    while sent:
        for motor, deg in sent.items():
            pos = _safe_call(lambda m=motor: servos.position_deg(m))
            moving = _safe_call(lambda m=motor: servos.is_moving(m))
            final[motor] = pos if isinstance(pos, float) else None
            reached[motor] = (isinstance(pos, float) and moving is False
                              and abs(pos - deg) <= settings.tolerance_deg)
        if all(reached.values()):
            break
        if signals or now() >= deadline:
            break
        sleep(settings.poll_s)
    if sent and not all(reached.values()) and not signals:
        late = ", ".join(f"motor {m} at {final[m]:.2f}" if final[m] is not None else f"motor {m} (no position)"
                         for m, ok in reached.items() if not ok)
        notes.append(f"not confirmed within {longest + settings.margin_s:.2f} s: {late} deg")
    try:
        servos.disengage()
    except (JointVisionError, OSError, AttributeError) as exc:
        notes.append(f"the servos could not be disengaged: {exc}")
    status = "failed" if failed or not sent else ("confirmed" if all(reached.values()) else "commanded-only")
    cut = bool(signals) and bool(sent) and not all(reached.values())
    signal = stopping.name(signals[0]) if signals else None
    return StopOutcome(status, position, dict(target_deg), final, t0, now() - t0, signal, notes, cut)


def _or_unknown(v: float | None) -> float | str:
    return "unknown" if v is None else v


def _safe_call(fn: Callable[[], Any]) -> Any:
    """``fn()``, or None when the device fails to answer."""
    try:
        out = fn()
    except (JointVisionError, OSError, AttributeError):
        return None
    return float(out) if isinstance(out, int | float) and not isinstance(out, bool) else out
