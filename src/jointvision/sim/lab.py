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

import bisect
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera.model import CameraModel
from ..devices.ndi import SimulatedTracker
from ..devices.servo import FakeServo
from ..errors import SourceError
from ..io.frame import Frame
from ..tendon.model import TendonJoint, f_deg, g_deg
from .experiment import AS_BUILT, DESIGNED
from .instrument import look_at
from .render import Imaging, render
from .scenes import instrument, sim_camera

#: friction play of the simulated pin joint, deg
PLAY_DEG = 0.6
#: the simulated EM sensor's error of the relative rotation, RMS deg
EM_NOISE_DEG = 0.3


class TendonPlant:
    """The joint as built (``built``) under the servo positions of ``servos`` (see the module doc); thread
    safe. ``angle_deg(t)``: the true joint angle at time t of the servos' clock.

    For closed-loop control the plant may also have: ``compliance`` (the pulling tendon stretches under the
    load of the bend: the joint falls short of the angle its tendon length allows by that fraction of it),
    ``tau_s`` (that stretch settles with this time constant: the joint follows its tendons with a first-order
    lag), and ``backlash_deg`` (servo deg of backlash between each servo horn and its tendon: reversing, the
    tendon does not move until the servo has turned through it). Times must then come in order (a time
    before the last one answers the last angle)."""

    def __init__(self, servos: FakeServo, built: TendonJoint = AS_BUILT, play_deg: float = PLAY_DEG,
                 compliance: float = 0.0, tau_s: float = 0.0, backlash_deg: float = 0.0) -> None:
        self.servos, self.built, self.play_deg = servos, built, float(play_deg)
        self.compliance, self.tau_s, self.backlash_deg = float(compliance), float(tau_s), float(backlash_deg)
        self._lock = threading.Lock()
        self._tendon_deg = 0.0  # where the tendons hold the joint
        self._angle_deg = 0.0  # where it is (after the play)
        self._dynamic = self.tau_s > 0 or self.backlash_deg > 0
        self._t = float(servos.now())  # the plant's state is at this time of the servos' clock
        self._horn = {1: servos.true_deg(1), 2: servos.true_deg(2)}  # the tendon side of the backlash
        # the static plant's states in time order (t, tendon, angle): a query of a moment that has passed (a
        # camera frame captured before the last EM sample) starts from the state then, and changes nothing
        self._states: list[tuple[float, float, float]] = [(self._t, 0.0, 0.0)]

    def _limits(self, s1: float, s2: float) -> tuple[float, float]:
        g = self.built.geometry
        dl1 = self.built.motor1.pulled_mm(s1)
        dl2 = self.built.motor2.pulled_mm(s2)
        hi = -float(f_deg(g, min(dl1, g.f_max_dl_mm))) if dl1 >= 0 else float(g_deg(g, min(-dl1, g.g_max_dl_mm)))
        lo = float(f_deg(g, min(dl2, g.f_max_dl_mm))) if dl2 >= 0 else -float(g_deg(g, min(-dl2, g.g_max_dl_mm)))
        if self.compliance > 0:  # the pulling tendon stretches: the joint falls short of its length's angle
            lo = lo * (1.0 - self.compliance) if lo > 0 else lo
            hi = hi * (1.0 - self.compliance) if hi < 0 else hi
        return lo, hi

    def _settle(self, s1: float, s2: float, dt_s: float | None) -> float:
        half_b = 0.5 * self.backlash_deg
        for motor, s in ((1, s1), (2, s2)):
            self._horn[motor] = min(max(self._horn[motor], s - half_b), s + half_b)
        lo, hi = self._limits(self._horn[1], self._horn[2])
        goal = 0.5 * (lo + hi) if lo > hi else min(max(self._tendon_deg, lo), hi)
        if dt_s is None or self.tau_s <= 0:
            self._tendon_deg = goal
        else:
            self._tendon_deg += (goal - self._tendon_deg) * (1.0 - math.exp(-dt_s / self.tau_s))
        half = 0.5 * self.play_deg
        self._angle_deg = min(max(self._angle_deg, self._tendon_deg - half), self._tendon_deg + half)
        return self._angle_deg

    def angle_deg(self, t: float | None = None) -> float:
        with self._lock:
            if not self._dynamic:
                t = float(self.servos.now()) if t is None else float(t)
                if t >= self._states[-1][0]:
                    angle = self._settle(self.servos.true_deg(1, t), self.servos.true_deg(2, t), None)
                    self._states.append((t, self._tendon_deg, self._angle_deg))
                    return angle
                k = max(bisect.bisect_right(self._states, t, key=lambda st: st[0]) - 1, 0)
                now_state = (self._tendon_deg, self._angle_deg)
                self._tendon_deg, self._angle_deg = self._states[k][1], self._states[k][2]
                try:
                    return self._settle(self.servos.true_deg(1, t), self.servos.true_deg(2, t), None)
                finally:
                    self._tendon_deg, self._angle_deg = now_state
            t = self.servos.now() if t is None else float(t)
            if t <= self._t:
                return self._angle_deg
            n = max(1, math.ceil((t - self._t) / 0.002))  # the servos' motion in steps of 2 ms at most
            dt = (t - self._t) / n
            for k in range(1, n + 1):
                tk = self._t + k * dt
                self._settle(self.servos.true_deg(1, tk), self.servos.true_deg(2, tk), dt)
            self._t = t
            return self._angle_deg


@dataclass(frozen=True)
class SimView:
    """The simulated camera: image size, distance to the joint (mm), noise and blur."""

    width: int = 640
    height: int = 480
    distance_mm: float = 120.0
    imaging: Imaging = Imaging(blur_px=0.6, noise_sigma=2.0)


#: the simulated EM sensor's own latency, s: it shows the joint this late (a delay its frame numbers do not remove;
#: each frame then reaches the host 2-6 ms after it was measured, which the frame numbers do)
EM_LATENCY_S = 0.0


class RenderedCamera:
    """A live camera looking at the simulated instrument: each read waits for the next frame time (``fps`` on
    ``now``; a frame that is late is taken at once) and renders the instrument at the plant's angle at that
    moment; ``Frame.t_s`` and ``arrival_s`` are the capture time on ``now``, ``truth_deg`` the true angle.
    From ``fail_at_s`` on it fails as an unplugged camera does (SourceError). ``latency_s``: a frame is
    delivered that long after its capture (``arrival_s``; the read returns then); ``known_latency_s``: the latency
    the frames are said to have (a measurement of it, ``Frame.latency_s``); ``dropouts_s``: (start, end) spans of
    capture time in which the markers are hidden (a blank image: the vision has no angle); ``freeze_at_s``: from
    then on it delivers its last picture again at every frame (a driver re-delivering a stale buffer), with new
    time stamps."""

    def __init__(self, angle_deg: Callable[[float], float], axis: str = "y", view: SimView = SimView(),
                 fps: float = 30.0, now: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, seed: int = 0, fail_at_s: float | None = None,
                 latency_s: float = 0.0, dropouts_s: tuple[tuple[float, float], ...] = (),
                 freeze_at_s: float | None = None, known_latency_s: float = 0.0) -> None:
        self.latency_s, self.dropouts_s = float(latency_s), tuple(dropouts_s)
        self.known_latency_s = float(known_latency_s)
        self.freeze_at_s = freeze_at_s
        self._last: tuple[np.ndarray, float] | None = None
        self.angle_deg, self.fps, self.now, self.sleep = angle_deg, float(fps), now, sleep
        self.geometry = instrument(axis)
        self.camera: CameraModel = sim_camera(view.width, view.height)
        self.view = view
        self.cam_T_prox = look_at(view.distance_mm, 22.0, 30.0, 0.0, (self.geometry.spacing_mm / 2, 0.0, 0.0))
        self.rng = np.random.default_rng(seed)
        self.fail_at_s = fail_at_s
        self.index = 0
        self._next: float | None = None
        self._queue: deque[Frame] = deque()  # exposed, not delivered yet

    def next_capture_s(self) -> float:
        """When the next frame will be exposed."""
        return self.now() if self._next is None else max(self._next, self.now())

    def next_frame_s(self) -> float:
        """When the next frame will be delivered: the oldest exposed one's arrival, or the next exposure's."""
        if self._queue:
            return max(self._queue[0].arrival_s, self.now())
        return self.next_capture_s() + self.latency_s

    def capture(self) -> None:
        """Expose a frame now (the next exposure's time must have come: ``next_capture_s``); it is delivered by
        ``read`` its latency later. A run in simulated time calls this at each exposure, so that the servos
        and the EM sensor go on while the frame is on its way, as with a real camera's pipeline."""
        t = self.now()
        if self._next is None:
            self._next = t
        if self.fail_at_s is not None and t >= self.fail_at_s:
            raise SourceError("the camera stopped delivering frames (unplugged?)")
        self._next = max(self._next + 1.0 / self.fps, t)
        self._queue.append(self._expose(t))

    def read(self) -> Frame:
        """The next frame: the oldest exposed one (waiting for its arrival), or, when none was exposed ahead
        (``capture`` not called), one exposed at the next frame time and delivered its latency later."""
        if not self._queue:
            t = self.now()
            if self._next is not None and self._next > t:
                self.sleep(self._next - t)
            self.capture()
        frame = self._queue.popleft()
        if frame.arrival_s > self.now():
            self.sleep(frame.arrival_s - self.now())
        return frame

    def _expose(self, t: float) -> Frame:
        truth = float(self.angle_deg(t))
        if self.freeze_at_s is not None and t >= self.freeze_at_s and self._last is not None:
            img = self._last[0].copy()  # the stale buffer again
        else:
            img = render(self.camera, self.geometry, self.cam_T_prox, truth, self.view.imaging, self.rng).image
            if any(a <= t < b for a, b in self.dropouts_s):
                img = np.full_like(img, int(np.median(img)))
            self._last = (img, t)
        frame = Frame(img, t, self.index, "", truth_deg=truth, arrival_s=t + self.latency_s,
                      latency_s=self.known_latency_s)
        self.index += 1
        return frame

    def __iter__(self) -> Iterator[Frame]:
        while True:
            yield self.read()

    def close(self) -> None:
        pass


#: the simulated side view: image size (px), hinge position (px), links' length and width (px)
SIDE_SIZE = (640, 480)
SIDE_HINGE_PX = (300.0, 260.0)
SIDE_LINK_PX, SIDE_WIDTH_PX = 240.0, 22


def side_view(angle_deg: float, rng: np.random.Generator) -> np.ndarray:
    """A still of the joint seen from the side (the camera looking along the hinge axis), grey 8-bit
    (``SIDE_SIZE``): the proximal link dark from the left to the hinge, the distal link from the hinge turned by
    ``angle_deg`` (counter-clockwise in the picture for a positive angle), on a light background, slightly
    blurred, with noise; what the drawn-line reference is measured on ('measure-lines')."""
    w, h = SIDE_SIZE
    img = np.full((h, w), 205, np.uint8)
    hx, hy = SIDE_HINGE_PX
    a = math.radians(angle_deg)
    ends = ((hx - SIDE_LINK_PX, hy), (hx + SIDE_LINK_PX * math.cos(a), hy - SIDE_LINK_PX * math.sin(a)))
    for x, y in ends:  # drawn at 1/16 px (shift 4)
        cv2.line(img, (int(round(hx * 16)), int(round(hy * 16))), (int(round(x * 16)), int(round(y * 16))), 45,
                 SIDE_WIDTH_PX, cv2.LINE_AA, 4)
    img = cv2.GaussianBlur(img, (0, 0), 1.0).astype(np.float64) + rng.normal(0.0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


@dataclass
class SimLab:
    """The simulated rig: servos, plant, camera and EM sensor on one clock."""

    servos: FakeServo
    plant: TendonPlant
    camera: RenderedCamera
    tracker: SimulatedTracker
    derived: TendonJoint = DESIGNED
    em_latency_s: float = EM_LATENCY_S


def sim_lab(now: Callable[[], float], sleep: Callable[[float], None] = time.sleep, view: SimView = SimView(),
            fps: float = 30.0, seed: int = 0, servo_fail_after: int | None = None,
            tracker_fail_at_s: float | None = None, camera_fail_at_s: float | None = None,
            em_noise_deg: float = EM_NOISE_DEG, play_deg: float = PLAY_DEG, virtual: bool = False,
            servo_velocity_deg_s: float = 300.0, dead_band_deg: float = 0.0, compliance: float = 0.0,
            tau_s: float = 0.0, backlash_deg: float = 0.0, latency_s: float = 0.0,
            dropouts_s: tuple[tuple[float, float], ...] = (), servo_detach_s: tuple[float, float] | None = None,
            em_freeze_at_s: float | None = None, camera_freeze_at_s: float | None = None,
            em_latency_s: float = EM_LATENCY_S, known_latency_s: float = 0.0) -> SimLab:
    """The simulated rig on the clock ``now``; the ``*_fail*`` options unplug a device mid-run; ``virtual``: the
    clock is simulated time (the EM sensor is polled in turn and delivers every frame). The servos' speed and
    dead band, the plant's tendon elasticity (``compliance``, ``tau_s``), backlash and friction play
    (``TendonPlant``) and the camera's latency and dropouts (``RenderedCamera``) are for closed-loop control.
    Injected faults: ``servo_detach_s`` (at, for how long: the servo controller detached, then attached again,
    reset), ``em_freeze_at_s`` (the EM tracker repeats its last frame from then on), ``camera_freeze_at_s``
    (the camera repeats its last picture), ``dropouts_s`` (the markers hidden: a vision loss).
    ``latency_s``: the camera's true latency (``known_latency_s``: what its frames say it is);
    ``em_latency_s``: the EM sensor's own latency: it shows the joint that long late (each frame then reaches the
    host 2-6 ms after it was measured; the EM log's time stamps, from its frame numbers, remove that part)."""
    s1, s2 = DESIGNED.servo_deg(0.0)
    detach_at, detach_for = servo_detach_s if servo_detach_s is not None else (None, None)
    servos = FakeServo((s1, s2), servo_velocity_deg_s, now=now, fail_after=servo_fail_after,
                       dead_band_deg=dead_band_deg, fail_at_s=detach_at, reattach_after_s=detach_for, sleep=sleep)
    plant = TendonPlant(servos, play_deg=play_deg, compliance=compliance, tau_s=tau_s, backlash_deg=backlash_deg)
    camera = RenderedCamera(plant.angle_deg, "y", view, fps, now, sleep, seed, camera_fail_at_s, latency_s,
                            dropouts_s, camera_freeze_at_s, known_latency_s)
    axis = np.asarray(camera.geometry.hinge_axis, float)
    tracker = SimulatedTracker(plant.angle_deg, axis, now, sleep, noise_deg=em_noise_deg, seed=seed + 1,
                               latency_s=lambda k: 0.002 + 0.004 * ((k * 7919) % 10) / 10, delay_s=em_latency_s,
                               fail_at_s=tracker_fail_at_s, catch_up=virtual, freeze_at_s=em_freeze_at_s)
    return SimLab(servos, plant, camera, tracker, em_latency_s=em_latency_s)


