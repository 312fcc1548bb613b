"""Faults injected into a simulated lab run (``--sim-fault``), each with the behaviour a run must show:

* ``vision-loss@T:DURATION``: the markers hidden from T for DURATION s. Shorter than the vision timeout the run
  goes on (``control`` holds its last command meanwhile); longer, the run stops as a vision loss, the servos
  held where they were (``--vision-loss hold``) or sent to their safe position (``safe``), confirmed.
* ``servo-detach@T`` (or ``servo-detach@T:DURATION``, 0.5 s by default): the servo controller detaches at T
  (its servos stop where they are, unpowered) and attaches again DURATION s later, reset. The run stops at the
  next frame (device lost); the stop waits for the controller (its attach timeout) and sends the servos to their
  safe position, confirmed; a controller away longer than that: ``servos_safe = "failed"``.
* ``em-freeze@T``: the EM tracker repeats its last frame from T on (its frame number stops advancing). The EM
  watchdog stops the run after that many frames (device lost), the servos to their safe position, confirmed.
* ``camera-freeze@T``: the camera delivers its last picture again from T on. After ``camera_freeze_s``
  (0.5 s) of identical pictures the run stops (camera lost), the servos to their safe position, confirmed.

T is s on the session clock (the simulated rig's clock starts at 0 when it is made).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ..errors import ConfigError

FAULT_KINDS = ("vision-loss", "servo-detach", "em-freeze", "camera-freeze")
#: how long an injected servo-detach lasts unless given, s
DETACH_S = 0.5


def _number(text: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (0.0 <= v <= 1e5):
        raise ConfigError(f"--sim-fault {spec!r}: {text!r} is not a time in s (0 or more)")
    return v


def parse_sim_faults(specs: Sequence[str]) -> dict[str, Any]:
    """The ``sim.lab.sim_lab`` options of ``--sim-fault`` specs (see the module doc); ConfigError naming a bad
    one."""
    out: dict[str, Any] = {}
    for spec in specs:
        kind, at, rest = spec.partition("@")[0].strip(), spec.partition("@")[2], ""
        if ":" in at:
            at, rest = at.split(":", 1)
        if kind not in FAULT_KINDS or not at:
            raise ConfigError(f"--sim-fault wants KIND@T (KIND one of {', '.join(FAULT_KINDS)}; vision-loss@T:"
                              f"DURATION), not {spec!r}")
        t = _number(at, spec)
        if kind == "vision-loss":
            if not rest:
                raise ConfigError(f"--sim-fault {spec!r}: vision-loss wants @T:DURATION")
            out.setdefault("dropouts_s", [])
            out["dropouts_s"].append((t, t + _number(rest, spec)))
        elif kind == "servo-detach":
            out["servo_detach_s"] = (t, _number(rest, spec) if rest else DETACH_S)
        elif rest:
            raise ConfigError(f"--sim-fault {spec!r}: {kind} wants @T only")
        elif kind == "em-freeze":
            out["em_freeze_at_s"] = t
        else:
            out["camera_freeze_at_s"] = t
    if "dropouts_s" in out:
        out["dropouts_s"] = tuple(out["dropouts_s"])
    return out
