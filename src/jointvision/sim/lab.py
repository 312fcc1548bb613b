"""The simulated lab for ``jointvision experiment --sim``: servos (``devices.servo.FakeServo``) pulling the
tendons of a joint whose true geometry differs from the derived model, with hysteresis; a camera rendering
the instrument at its true angle as a live camera delivers frames; a simulated EM sensor on the same clock.

The plant: each tendon is inelastic and may go slack. Motor 1's tendon allows the joint no further towards
positive angles than its length permits, motor 2's no further towards negative ones; between the two limits
(slack) the joint stays where it was, and friction in the pin adds a play of ``play_deg`` (the joint moves
only once the tendons pull it more than half the play away). Where the limits conflict (both tendons too
short) the tendons stretch and the joint settles midway.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from ..camera.model import CameraModel
from ..devices.ndi import SimulatedTracker
from ..devices.servo import FakeServo
from ..errors import SourceError
from ..io.sources import Frame
from ..tendon.model import TendonJoint, f_deg, g_deg
from .experiment import AS_BUILT, DESIGNED
from .render import Imaging, look_at, render
from .scenes import instrument, sim_camera

#: friction play of the simulated pin joint, deg
PLAY_DEG = 0.6
#: the simulated EM sensor's error of the relative rotation, RMS deg
EM_NOISE_DEG = 0.3


class TendonPlant:
    """The joint as built (``built``) under the servo positions of ``servos`` (see the module doc); thread
    safe. ``angle_deg(t)``: the true joint angle at time t of the servos' clock."""

    def __init__(self, servos: FakeServo, built: TendonJoint = AS_BUILT, play_deg: float = PLAY_DEG) -> None:
        self.servos, self.built, self.play_deg = servos, built, float(play_deg)
        self._lock = threading.Lock()
        self._tendon_deg = 0.0  # where the tendons hold the joint
        self._angle_deg = 0.0  # where it is (after the play)

    def _limits(self, s1: float, s2: float) -> tuple[float, float]:
        g = self.built.geometry
        dl1 = self.built.motor1.pulled_mm(s1)
        dl2 = self.built.motor2.pulled_mm(s2)
        hi = -float(f_deg(g, min(dl1, g.f_max_dl_mm))) if dl1 >= 0 else float(g_deg(g, min(-dl1, g.g_max_dl_mm)))
        lo = float(f_deg(g, min(dl2, g.f_max_dl_mm))) if dl2 >= 0 else -float(g_deg(g, min(-dl2, g.g_max_dl_mm)))
        return lo, hi

    def angle_deg(self, t: float | None = None) -> float:
        with self._lock:
            lo, hi = self._limits(self.servos.position_deg(1, t), self.servos.position_deg(2, t))
            if lo > hi:
                tendon = 0.5 * (lo + hi)
            else:
                tendon = min(max(self._tendon_deg, lo), hi)
            self._tendon_deg = tendon
            half = 0.5 * self.play_deg
            self._angle_deg = min(max(self._angle_deg, tendon - half), tendon + half)
            return self._angle_deg


@dataclass(frozen=True)
class SimView:
    """The simulated camera: image size, distance to the joint (mm), noise and blur."""

    width: int = 640
    height: int = 480
    distance_mm: float = 120.0
    imaging: Imaging = Imaging(blur_px=0.6, noise_sigma=2.0)


class RenderedCamera:
    """A live camera looking at the simulated instrument: each read waits for the next frame time (``fps`` on
    ``now``; a frame that is late is taken at once) and renders the instrument at the plant's angle at that
    moment; ``Frame.t_s`` and ``arrival_s`` are the capture time on ``now``, ``truth_deg`` the true angle.
    From ``fail_at_s`` on it fails as an unplugged camera does (SourceError)."""

    def __init__(self, angle_deg: Callable[[float], float], axis: str = "y", view: SimView = SimView(),
                 fps: float = 30.0, now: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, seed: int = 0, fail_at_s: float | None = None) -> None:
        self.angle_deg, self.fps, self.now, self.sleep = angle_deg, float(fps), now, sleep
        self.geometry = instrument(axis)
        self.camera: CameraModel = sim_camera(view.width, view.height)
        self.view = view
        self.cam_T_prox = look_at(view.distance_mm, 22.0, 30.0, 0.0, (self.geometry.spacing_mm / 2, 0.0, 0.0))
        self.rng = np.random.default_rng(seed)
        self.fail_at_s = fail_at_s
        self.index = 0
        self._next: float | None = None

    def next_frame_s(self) -> float:
        """When the next frame will be captured."""
        return self.now() if self._next is None else max(self._next, self.now())

    def read(self) -> Frame:
        t = self.now()
        if self._next is None:
            self._next = t
        if self._next > t:
            self.sleep(self._next - t)
            t = self.now()
        if self.fail_at_s is not None and t >= self.fail_at_s:
            raise SourceError("the camera stopped delivering frames (unplugged?)")
        self._next = max(self._next + 1.0 / self.fps, t)
        truth = float(self.angle_deg(t))
        img = render(self.camera, self.geometry, self.cam_T_prox, truth, self.view.imaging, self.rng).image
        frame = Frame(img, t, self.index, "", truth_deg=truth, arrival_s=t)
        self.index += 1
        return frame

    def __iter__(self) -> Iterator[Frame]:
        while True:
            yield self.read()

    def close(self) -> None:
        pass


@dataclass
class SimLab:
    """The simulated rig: servos, plant, camera and EM sensor on one clock."""

    servos: FakeServo
    plant: TendonPlant
    camera: RenderedCamera
    tracker: SimulatedTracker
    derived: TendonJoint = DESIGNED


def sim_lab(now: Callable[[], float], sleep: Callable[[float], None] = time.sleep, view: SimView = SimView(),
            fps: float = 30.0, seed: int = 0, servo_fail_after: int | None = None,
            tracker_fail_at_s: float | None = None, camera_fail_at_s: float | None = None,
            em_noise_deg: float = EM_NOISE_DEG, play_deg: float = PLAY_DEG, virtual: bool = False) -> SimLab:
    """The simulated rig on the clock ``now``; the ``*_fail*`` options unplug a device mid-run; ``virtual``: the
    clock is simulated time (the EM sensor is polled in turn and delivers every frame)."""
    s1, s2 = DESIGNED.servo_deg(0.0)
    servos = FakeServo((s1, s2), now=now, fail_after=servo_fail_after)
    plant = TendonPlant(servos, play_deg=play_deg)
    camera = RenderedCamera(plant.angle_deg, "y", view, fps, now, sleep, seed, camera_fail_at_s)
    axis = np.asarray(camera.geometry.hinge_axis, float)
    tracker = SimulatedTracker(plant.angle_deg, axis, now, sleep, noise_deg=em_noise_deg, seed=seed + 1,
                               latency_s=lambda k: 0.002 + 0.004 * ((k * 7919) % 10) / 10,
                               fail_at_s=tracker_fail_at_s, catch_up=virtual)
    return SimLab(servos, plant, camera, tracker)


def sweep_deg(t_s: float, amplitude_deg: float, period_s: float, cycles: int) -> float:
    """The continuous experiment's path: 0 -> +amplitude -> -amplitude -> 0, ``cycles`` times (a sine)."""
    if t_s <= 0 or t_s >= cycles * period_s:
        return 0.0
    return amplitude_deg * math.sin(2 * math.pi * t_s / period_s)
