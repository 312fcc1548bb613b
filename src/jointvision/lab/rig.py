"""The rig of a lab run: the devices on one clock (``Rig``), the options that choose them (``LabOptions``) and
the lab's real devices opened from them (``lab_rig``)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..camera.io import load_camera
from ..camera.model import CameraModel
from ..devices.clock import HostClock
from ..devices.ndi import AuroraTracker, ReferenceTracker
from ..devices.servo import PhidgetServo, ServoDriver, load_servo_channels
from ..errors import ConfigError
from ..files import check_number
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
    # a simulated camera in simulated time: when it next exposes a frame, and the exposure (a frame is
    # delivered its latency later, while the servos and the EM sensor go on)
    next_capture_s: Callable[[], float] | None = None
    capture: Callable[[], None] | None = None
    # a second camera filming the joint from the side (the drawn-line reference): a still of it now
    side_view: Callable[[], np.ndarray] | None = None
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
    use. ``camera_latency_s``: the camera's measured latency ('jointvision latency'): its frames are stamped at
    their exposure, their arrival less it (the simulated camera's true latency is ``sim_plant``'s
    ``latency_s``). ``side_camera``: a second camera's index, filming the joint from the side for the
    drawn-line reference (a still per hold of 'experiment discrete'); with ``sim``: ``sim``, a rendered side
    view."""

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
    camera_latency_s: float = 0.0
    side_camera: str | None = None


#: the largest simulated camera or EM latency, s
MAX_SIM_LATENCY_S = 2.0


def sim_latencies(sim: bool, camera_s: float | None, em_s: float | None) -> dict[str, float]:
    """``sim.lab.sim_lab``'s options for the simulated camera's and EM sensor's true latencies (s) given on the
    command line (``--sim-camera-latency-s``, ``--sim-em-latency-s``); ConfigError without ``--sim``."""
    given = {k: v for k, v in (("latency_s", camera_s), ("em_latency_s", em_s)) if v is not None}
    if given and not sim:
        raise ConfigError("--sim-camera-latency-s and --sim-em-latency-s are for the simulated rig: add --sim")
    for key, v in given.items():
        check_number(v, "--sim-camera-latency-s" if key == "latency_s" else "--sim-em-latency-s", lo=0.0,
                     hi=MAX_SIM_LATENCY_S)
    return given


def check_sim_options(opts: LabOptions, allowed: tuple[str, ...] = ()) -> None:
    """ConfigError when ``--sim`` is given with a lab device's file or port (other than ``allowed``): the
    simulated rig builds its own camera, joint and tendon model and would ignore them."""
    if not opts.sim:
        return
    given = [f"--{name.replace('_', '-')}" for name in ("camera", "joint", "tendon", "servos", "serial_port")
             if name not in allowed and getattr(opts, name) is not None]
    if given:
        raise ConfigError(f"{', '.join(given)}: for a lab run; --sim builds its own camera, joint and tendon model "
                          "(drop them, or drop --sim)")


def lab_rig(opts: LabOptions) -> Rig:

    if opts.side_camera is not None and not (opts.side_camera.isascii() and opts.side_camera.isdigit()
                                             and opts.side_camera != opts.source):
        raise ConfigError(f"--side-camera {opts.side_camera!r}: give the index of a second camera (not --source "
                          f"{opts.source}; 'sim' only with --sim)")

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
    tracker = source = side = None
    try:
        tracker = AuroraTracker(opts.serial_port, opts.em_rate_hz) if opts.em else None
        source = threaded(CameraCapture(int(opts.source), CameraSettings(), now=clock.now,
                                       latency_s=opts.camera_latency_s))
        side = CameraCapture(int(opts.side_camera)) if opts.side_camera is not None else None
    except Exception:
        servos.close()
        for device in (tracker, source):
            if device is not None:
                device.close()
        raise

    def close() -> None:
        source.close()  # type: ignore[union-attr]
        if side is not None:
            side.close()
        if tracker is not None:
            tracker.close()

    describe = {"camera": {"kind": "live", "index": int(opts.source), "latency_s": opts.camera_latency_s},
                "servos": {"kind": "phidget22 RCServo", **{f"motor{m}": vars(c) for m, c in channels.items()}},
                "tracker": {"kind": "NDI Aurora" if opts.em else "none", "serial_port": opts.serial_port or "auto"}}
    files = {k: str(v) for k, v in (("camera", opts.camera), ("joint", opts.joint), ("tendon", opts.tendon),
                                    ("calibrated", opts.calibrated), ("servos", opts.servos)) if v is not None}
    if side is not None:
        describe["side_camera"] = {"kind": "live", "index": int(opts.side_camera)}  # type: ignore[arg-type]
    extra = ("arrival_time_s",) if opts.camera_latency_s else ()  # capture_time_s is the exposure, this the arrival
    return Rig(clock, servos, iter(source), tracker, derived, joint, camera, calibrated, describe, files, extra, close,
               stop=opts.stop, em_tools=opts.em_tools, side_view=None if side is None else side.still)
