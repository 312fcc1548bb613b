"""The rig of a lab run: the devices on one clock (``Rig``), the options that choose them (``LabOptions``) and
the lab's real devices opened from them (``lab_rig``)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..camera.io import load_camera
from ..camera.model import CameraModel
from ..devices.clock import HostClock
from ..devices.ndi import AuroraTracker, ReferenceTracker
from ..devices.servo import PhidgetServo, ServoDriver, load_servo_channels
from ..errors import ConfigError
from ..io.capture import CameraCapture, CameraSettings
from ..io.frame import Frame, FrameSink
from ..io.threads import threaded
from ..joint.model import JointModel, load_model
from ..tendon.fit import CalibratedModel, load_calibrated
from ..tendon.model import TendonJoint, load_tendon_joint
from .safety import StopSettings


@dataclass
class Rig:
    """The devices of a run on one clock: ``now`` (s, monotonic), ``sleep`` and ``wall_start_iso`` of
    ``clock``; ``frames``: the camera's frames (``Frame.arrival_s`` on ``now``); ``tracker`` may be None (no
    EM sensor); ``derived``: the tendon model commands come from (``calibrated`` replaces the pulling motor's
    command where given); ``joint`` and ``camera``: what the vision pipeline tracks with; ``describe``: the
    devices as session.toml records them; ``files``: the input files used."""

    clock: Any
    servos: ServoDriver
    frames: Iterator[Frame]
    tracker: ReferenceTracker | None
    derived: TendonJoint
    joint: JointModel
    camera: CameraModel
    calibrated: CalibratedModel | None = None
    describe: dict[str, Any] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    extra_columns: Sequence[str] = ()
    close: Callable[[], None] = lambda: None
    next_frame_s: Callable[[], float] | None = None  # a simulated camera: when its next frame comes
    sinks: list[FrameSink] = field(default_factory=list)  # live outputs: each frame handed on
    stop: StopSettings = field(default_factory=StopSettings)  # how a run on it stops (lab.safety)
    em_tools: tuple[str, str] = ("1", "2")  # the EM tools (ports): proximal, distal

    @property
    def safe_deg(self) -> tuple[float, float]:
        """Where the servos go when a run ends or stops: the tendons just taut at 0 deg."""
        return self.derived.servo_deg(0.0)


# ------------------------------------------------------------------------------------------------ lab runs
@dataclass(frozen=True)
class LabOptions:
    """The devices of 'jointvision experiment': the simulated rig (``sim``: rendered camera of
    ``sim_resolution``, simulated EM sensor, a plant whose geometry differs from the derived model, with
    hysteresis; in simulated time unless ``simulated_time`` is False: the run takes what rendering and
    tracking take, whatever the machine's load), or the lab's: a camera index (``source``) with its ``camera``
    file and the ``joint`` file, the servos of ``servos`` (Phidget), the Aurora on ``serial_port``
    (``em=False``: none), the derived model ``tendon`` and optionally the ``calibrated`` one. ``stop``: how a
    run stops (``lab.safety.StopSettings``: the vision-loss policy and timeout, the confirmation's margin).
    ``em_tools``: the EM tools (ports or names), proximal and distal, that the EM watchdog and the analysis
    use."""

    sim: bool = False
    source: str = "0"
    camera: Path | None = None
    joint: Path | None = None
    tendon: Path | None = None
    calibrated: Path | None = None
    servos: Path | None = None
    serial_port: str | None = None
    em: bool = True
    sim_resolution: tuple[int, int] = (640, 480)
    seed: int = 0
    attach_timeout_s: float = 2.0
    sim_faults: dict[str, Any] = field(default_factory=dict)
    simulated_time: bool = True
    sim_supersample: int = 4
    sim_fps: float = 30.0
    sim_plant: dict[str, Any] = field(default_factory=dict)  # sim.lab.sim_lab's plant and camera options
    stop: StopSettings = field(default_factory=StopSettings)
    em_tools: tuple[str, str] = ("1", "2")
    em_rate_hz: float = 40.0  # the Aurora's frame rate (not reported by its library)


def lab_rig(opts: LabOptions) -> Rig:

    missing = [n for n, v in (("--camera", opts.camera), ("--joint", opts.joint), ("--tendon", opts.tendon),
                              ("--servos", opts.servos)) if v is None]
    if missing:
        raise ConfigError(f"a lab run needs {', '.join(missing)} (or --sim for the simulated rig)")
    camera = load_camera(opts.camera)
    joint, _ = load_model(opts.joint)
    derived = load_tendon_joint(opts.tendon)
    calibrated = load_calibrated(opts.calibrated) if opts.calibrated is not None else None
    channels = load_servo_channels(opts.servos)
    if not (opts.source.isascii() and opts.source.isdigit()):
        raise ConfigError(f"a lab run tracks a live camera: give its index as --source, not {opts.source!r}")
    clock = HostClock()
    servos = PhidgetServo(channels, opts.attach_timeout_s)
    tracker = None
    try:
        tracker = AuroraTracker(opts.serial_port, opts.em_rate_hz) if opts.em else None
        source = threaded(CameraCapture(int(opts.source), CameraSettings(), now=clock.now))
    except Exception:
        servos.close()
        if tracker is not None:
            tracker.close()
        raise

    def close() -> None:
        source.close()
        if tracker is not None:
            tracker.close()

    describe = {"camera": {"kind": "live", "index": int(opts.source)},
                "servos": {"kind": "phidget22 RCServo", **{f"motor{m}": vars(c) for m, c in channels.items()}},
                "tracker": {"kind": "NDI Aurora" if opts.em else "none", "serial_port": opts.serial_port or "auto"}}
    files = {k: str(v) for k, v in (("camera", opts.camera), ("joint", opts.joint), ("tendon", opts.tendon),
                                    ("calibrated", opts.calibrated), ("servos", opts.servos)) if v is not None}
    return Rig(clock, servos, iter(source), tracker, derived, joint, camera, calibrated, describe, files, (), close,
               stop=opts.stop, em_tools=opts.em_tools)
