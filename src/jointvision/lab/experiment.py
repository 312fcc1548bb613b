"""Lab runs: the reference work's experiments driven end to end on one clock, into one session folder.

``jointvision experiment discrete|continuous --out SESSION/`` commands the servos, tracks the camera and
records the EM sensor, every recorder stamping with the same monotonic host clock (``devices.clock``):

* ``session.toml``: devices, settings, versions, the camera, joint and tendon files used, the wall time at the
  start, and how the run ended (written at the start, updated at the end);
* ``vision.csv``: the track CSV of every frame (``t_s`` on the session clock), row by row;
* ``em.csv``: the EM log, one row per tool and sample, ``t_s`` from the device's frame numbers;
* ``commands.csv``: every servo command (``t_s, step, motor, servo_deg, target_deg``);
* ``protocol.csv``: one row per hold as it ends (the discrete protocol, with its hold times), or the rest
  holds of the continuous sweep.

Every way a run ends (done, an error, a device lost, the vision lost, Ctrl-C, SIGTERM, SIGHUP) goes through one
stop (``lab.safety``): the servos to their safe position (the tendons just taut at 0 deg; on vision loss,
by default, held where they were) at their velocity limit, confirmed from the device, then disengaged; every
file is closed at its last complete row and ``session.toml`` says why, when, where the servos ended and whether
the device confirmed it. The run's loop runs inside ``stopping.checked()`` and calls ``stopping.check()`` at
every frame: a signal ends the run between two frames, never inside a device call or a compiled kernel.
"""

from __future__ import annotations

import math
import platform
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import tomli_w

from .. import __version__, stopping
from ..devices.ndi import AURORA_FRAME_RATE_HZ, EM_COLUMNS, EmLog, ReferenceTracker
from ..errors import ConfigError, DeviceError, JointVisionError, MeasurementError, SourceError
from ..files import Fields, Outputs, atomic_write, read_toml, write_text_atomic
from ..io.frame import Frame
from ..io.sinks import CsvSink, RowLog
from ..pipeline.track import Tracker, apply_filter, row_for
from ..tendon.actuation import actuation_sequence
from ..tendon.model import TendonJoint, f_inverse_mm, g_inverse_mm
from .protocols import discretized_protocol, sweep_deg
from .rig import Rig
from .safety import StopOutcome, StopSettings, VisionLost, stop_reason, stop_servos

SESSION_FILES = ("session.toml", "vision.csv", "em.csv", "commands.csv", "protocol.csv")
COMMAND_COLUMNS = ["t_s", "step", "motor", "servo_deg", "target_deg"]
PROTOCOL_COLUMNS = ["step", "target_deg", "motor", "direction", "servo1_deg", "servo2_deg", "dl1_mm", "dl2_mm",
                    "dl_mm", "t_start_s", "t_end_s", "svg"]
SESSION_FORMAT = "jointvision.session"
#: a drift of the EM frame counter against the host clock beyond this (ppm) is warned of: a wrong frame rate
DRIFT_WARN_PPM = 200.0


@dataclass(frozen=True)
class DiscreteSettings:
    """The discretized protocol: 0 -> +max -> 0 -> -max -> 0 in ``step_deg`` steps (out and back); each hold
    waits ``settle_s`` after its command, then lasts until ``readings`` vision readings (at most
    ``max_hold_s``)."""

    step_deg: float = 5.0
    max_deg: float = 40.0
    readings: int = 15
    settle_s: float = 0.5
    max_hold_s: float = 10.0

    def targets(self) -> list[float]:

        return discretized_protocol(self.step_deg, self.max_deg)


@dataclass(frozen=True)
class ContinuousSettings:
    """The servo sweep: ``rest_s`` at 0 deg (the EM's zero), ``cycles`` sine cycles of ``period_s`` through
    +-``amplitude_deg`` (both servos commanded through the model at every frame), ``rest_s`` at 0 deg."""

    amplitude_deg: float = 40.0
    period_s: float = 8.0
    cycles: int = 2
    rest_s: float = 1.5
    settle_s: float = 0.5


@dataclass
class SessionResult:
    out_dir: Path
    holds: int
    frames: int
    em_samples: int
    notes: list[str] = field(default_factory=list)
    stop: StopOutcome | None = None


class EmRecorder:
    """Records the tracker into ``em.csv`` on a thread of its own, paced at the device's frame rate (the
    tracker's ``rate_hz``, else the Aurora's 40 Hz): one row per tool of each new frame number (a frame read
    twice is written once). A watchdog stops the run when the frame number has not advanced, or neither of
    ``tools`` was seen, for ``watchdog_frames`` reads in a row (a frozen or unplugged Aurora returns repeated
    frames or missing tools, not an error). An error of the device is kept in ``error`` for the run to see
    (``check``), the rows so far stay. On a virtual clock (a simulated run in simulated time) there is no
    thread: the run calls ``read_one`` when ``next_ready_s`` comes, in turn with its other events."""

    def __init__(self, tracker: ReferenceTracker, path: Path, now: Callable[[], float],
                 sleep: Callable[[float], None] | None = None, tools: tuple[str, str] = ("1", "2"),
                 watchdog_frames: int = 10) -> None:
        self.tracker, self.now, self.sleep = tracker, now, sleep
        self.rate_hz = float(getattr(tracker, "rate_hz", AURORA_FRAME_RATE_HZ))
        self.log = EmLog(path, self.rate_hz)
        self.tools, self.watchdog_frames = tuple(str(t) for t in tools), int(watchdog_frames)
        self.error: BaseException | None = None
        self.reads = 0
        self._last_frame = -math.inf
        self._stale = 0
        self._missing = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self.sleep is None:
            self._thread = threading.Thread(target=self._run, name="em-recorder", daemon=True)
            self._thread.start()

    def next_ready_s(self) -> float:
        """Virtual clock: when the tracker's next frame is ready (inf without a virtual clock)."""
        ready = getattr(self.tracker, "next_ready_s", None)
        return ready() if self.sleep is not None and ready is not None else math.inf

    def read_one(self) -> None:
        """Virtual clock: read the next frame at its time."""
        self.sleep(self.next_ready_s() - self.now())
        self.take(self.tracker.get_frame(), self.now())

    def take(self, data: Any, read_time_s: float) -> None:
        """One read: written if its frame number is new; the watchdog counts the reads that bring nothing."""
        self.reads += 1
        ports, frames, tracking = list(data[0]), list(data[2]), list(data[3])
        numbers = [float(f) for f in frames if f is not None and math.isfinite(float(f))]
        frame = max(numbers) if numbers else math.nan
        seen = {str(p) for p, tr in zip(ports, tracking, strict=False)
                if np.asarray(tr, float).size == 7 and np.all(np.isfinite(np.asarray(tr, float)))}
        new = not math.isfinite(frame) or frame > self._last_frame
        if new:
            self._stale = 0
            if math.isfinite(frame):
                self._last_frame = frame
            self.log.write(data, read_time_s)
        else:
            self._stale += 1
        self._missing = self._missing + 1 if not seen.intersection(self.tools) else 0
        n = self.watchdog_frames
        if self._stale >= n:
            raise DeviceError(f"the EM tracker's frame number has not advanced for {self._stale} reads (frozen, or "
                              "its cable pulled)")
        if self._missing >= n:
            raise DeviceError(f"the EM tracker has seen neither tool {' nor '.join(self.tools)} for {self._missing} "
                              "frames (a sensor unplugged, or out of the field)")

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        due = self.now()
        try:
            while not self._stop.is_set():
                self.take(self.tracker.get_frame(), self.now())
                due += period
                wait = due - self.now()
                if wait > 0:
                    self._stop.wait(wait)  # paced at the device's rate (not polled without pause)
                else:
                    due = self.now()
        except JointVisionError as exc:
            self.error = exc
        except Exception as exc:  # noqa: BLE001 - a driver's own exception: the run stops on it all the same
            self.error = DeviceError(f"the EM tracker failed: {exc}")

    def check(self) -> None:
        if self.error is not None:
            raise self.error

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.log.close()


def session_outputs(out_dir: Path, inputs: Sequence[Path | None], overwrite: bool,
                    extra: Sequence[str] = ()) -> None:
    """The session's files, checked before any device is touched (never an input; existing ones only with
    ``overwrite``)."""
    outputs = Outputs([p for p in inputs if p is not None], overwrite)
    for n in (*SESSION_FILES, *extra):
        outputs.add(out_dir / n)
    outputs.check()


def _versions() -> dict[str, str]:


    return {"jointvision": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "opencv": cv2.__version__, "platform": platform.platform()}


class _Session:
    """The open files of a run and the steps every kind of run shares."""

    def __init__(self, kind: str, rig: Rig, out_dir: Path, settings: dict[str, Any],
                 stop: StopSettings = StopSettings()) -> None:
        self.kind, self.rig, self.out_dir = kind, rig, Path(out_dir)
        self.now = rig.clock.now
        self.stop = stop
        self.doc: dict[str, Any] = {
            "format": SESSION_FORMAT, "version": 1, "kind": kind,
            "clock": {"what": "host monotonic clock, s since the session started",
                      "wall_start": rig.clock.wall_start_iso()},
            "devices": rig.describe, "settings": {**settings, "em_tools": list(rig.em_tools), "stop": vars(stop)},
            "files": rig.files,
            "versions": _versions(), "result": {"status": "running"},
        }
        self.write_session()
        self.vision = CsvSink(self.out_dir / "vision.csv", list(rig.extra_columns))
        self.commands = RowLog(self.out_dir / "commands.csv", COMMAND_COLUMNS)
        self.protocol = RowLog(self.out_dir / "protocol.csv", PROTOCOL_COLUMNS)
        virtual = getattr(rig.clock, "virtual", False)
        self.em = (EmRecorder(rig.tracker, self.out_dir / "em.csv", self.now, rig.clock.sleep if virtual else None,
                              rig.em_tools, stop.em_watchdog_frames) if rig.tracker is not None else None)
        if self.em is None:
            RowLog(self.out_dir / "em.csv", EM_COLUMNS).close()  # no EM sensor: the EM log's header only
        self.tracker = Tracker(rig.joint, rig.camera, watch_axis=False)
        self.angle_filter: Any = None  # filters.AngleKalman or OneEuro: vision.csv gets the filtered angle
        self.last_row: Any = None  # the row of the last frame
        self.frames = 0
        self.holds = 0
        self.step = 0
        # commands sent on a clock of their own (the continuous sweep): in simulated time at tick_hz between
        # camera frames, on a live rig at every frame
        self.ticker: Callable[[float], None] | None = None
        self.tick_hz = 100.0
        self.next_tick_s = 0.0
        self.last_command: dict[int, float] = {}  # the servo targets last sent (held on vision loss)
        self.last_vision_s: float | None = None  # when the last frame with an angle came
        self._prev_image: Any = None
        self._frozen_since: float | None = None
        self.on_frame: Callable[[], None] | None = None  # told after every frame (the progress of a run)

    def write_session(self) -> None:
        write_text_atomic(self.out_dir / "session.toml", tomli_w.dumps(_clean(self.doc)))

    def start(self) -> None:
        start_failsafe = getattr(self.rig.servos, "start_failsafe", None)
        if start_failsafe is not None:
            start_failsafe()
        if self.em is not None:
            self.em.start()

    def command(self, s1: float, s2: float, target_deg: float) -> None:
        for motor, deg in ((1, s1), (2, s2)):
            self.rig.servos.set_target_deg(motor, deg)
            self.last_command[motor] = float(deg)
            self.commands.write({"t_s": self.now(), "step": self.step, "motor": motor, "servo_deg": float(deg),
                                 "target_deg": float(target_deg)})

    def frame(self) -> tuple[Frame, float | None]:
        """The next camera frame, tracked and written; returns it with its angle (None when it has none). Each
        frame is a step of the run: a signal that came meanwhile stops it here (``stopping.check``), as a servo
        controller that detached, an EM tracker that failed, a camera whose picture froze, or the vision lost
        for longer than the stop settings' ``vision_timeout_s``."""
        stopping.check()
        servo_check = getattr(self.rig.servos, "check", None)
        if servo_check is not None:
            servo_check()  # a detach stops the run within one frame; the failsafe's heartbeat
        if self.em is not None:
            self.em.check()
        if self.rig.next_frame_s is not None:
            self.advance(self.rig.next_frame_s())
        elif self.ticker is not None:
            self.ticker(self.now())
        try:
            frame = next(self.rig.frames)
        except StopIteration:
            raise SourceError("the camera stopped delivering frames") from None
        if frame.image is None and "stopped delivering" in frame.error:
            raise SourceError(frame.error)
        frame = replace(frame, t_s=frame.exposure_s)  # the session clock: the exposure (arrival less the latency)
        self._check_frozen(frame)
        t0 = time.perf_counter()
        est = self.tracker.process(frame.image, frame.t_s) if frame.image is not None else None
        row = row_for(frame, est, (time.perf_counter() - t0) * 1e3, self.rig.joint, self.now())
        if self.angle_filter is not None:
            row = apply_filter(row, self.angle_filter)
        self.last_row = row
        self.vision.write(row)
        for s in self.rig.sinks:
            s.put(frame, est, row)
        self.frames += 1
        seen = row.angle_raw_deg if self.angle_filter is not None else row.angle_deg
        t = frame.t_s
        if seen is not None or self.last_vision_s is None:
            self.last_vision_s = t
        elif t - self.last_vision_s > self.stop.vision_timeout_s:
            raise VisionLost(f"the vision has had no usable angle for {t - self.last_vision_s:.2f} s (more than "
                             f"{self.stop.vision_timeout_s:g} s): the markers hidden or out of view")
        if self.on_frame is not None:
            self.on_frame()
        return frame, row.angle_deg

    def _check_frozen(self, frame: Frame) -> None:
        """A camera whose picture stopped changing (a driver re-delivering its last buffer): a sensor's noise
        makes two real frames differ, so identical pictures (not of one grey: a covered lens) for
        ``camera_freeze_s`` are a camera lost."""
        img, prev = frame.image, self._prev_image
        self._prev_image = img
        if img is None or prev is None or img.shape != prev.shape or not np.array_equal(img, prev) or (
                img.max() == img.min()):
            self._frozen_since = None
            return
        if self._frozen_since is None:
            self._frozen_since = frame.t_s
        elif frame.t_s - self._frozen_since >= self.stop.camera_freeze_s:
            raise SourceError(f"the camera's picture has not changed for {frame.t_s - self._frozen_since:.2f} s: "
                              "the camera froze")

    def advance(self, until_s: float) -> None:
        """Simulated time: the events due before ``until_s`` in their order: the EM sensor's frames, the
        ticks of ``ticker`` (commands sent at ``tick_hz`` between camera frames) and the simulated camera's
        exposures (its frames delivered their latency later)."""
        while True:
            t_em = self.em.next_ready_s() if self.em is not None else math.inf
            t_tick = self.next_tick_s if self.ticker is not None else math.inf
            t_cap = self.rig.next_capture_s() if self.rig.capture is not None else math.inf  # type: ignore[misc]
            first = min(t_em, t_tick, t_cap)
            if first > until_s:
                return
            if t_cap == first:
                self.rig.clock.sleep(t_cap - self.now())
                self.rig.capture()  # type: ignore[misc]
            elif t_tick == first:
                self.rig.clock.sleep(t_tick - self.now())
                self.ticker(self.now())
                self.next_tick_s = t_tick + 1.0 / self.tick_hz
            else:
                self.em.read_one()

    def wait(self, seconds: float) -> None:
        """Track frames for ``seconds`` (the servos settle, the joint rests)."""
        end = self.now() + seconds
        while self.now() < end:
            self.frame()

    def finish(self, error: BaseException | None) -> StopOutcome:
        """The one stop (``lab.safety``): the servos to their safe position (held where they were on vision loss
        with the ``hold`` policy), confirmed from the device, disengaged; devices stopped, files closed,
        session.toml updated. It runs inside ``stopping.shielded()``: a signal meanwhile only ends the wait for
        the confirmation, and is recorded (``signal_while_stopping``)."""
        with stopping.shielded() as signals:
            held = isinstance(error, VisionLost) and self.stop.vision_loss == "hold" and len(self.last_command) == 2
            s1, s2 = self.rig.safe_deg
            target = dict(self.last_command) if held else {1: s1, 2: s2}
            t_stop = self.now()
            outcome = stop_servos(self.rig.servos, target, self.now, self.rig.clock.sleep, self.stop,
                                  "held" if held else "safe", signals)
            notes = list(outcome.notes)

            def attempt(what: str, fn: Callable[[], Any]) -> None:
                try:
                    fn()
                except (JointVisionError, OSError) as exc:
                    notes.append(f"{what}: {exc}")

            for motor, deg in sorted(target.items()):
                if not any(n.startswith(f"motor {motor} could not") for n in outcome.notes):
                    row = {"t_s": t_stop, "step": "hold" if held else "safe", "motor": motor, "servo_deg": deg,
                           "target_deg": "" if held else 0.0}
                    attempt("commands.csv could not take the stop's command", lambda r=row: self.commands.write(r))
            if self.em is not None:
                attempt("the EM recording could not finish", self.em.stop)
            for log in (self.vision, self.commands, self.protocol):
                attempt(f"{log.path.name} could not be closed", log.close)
            for sink in self.rig.sinks:
                attempt("a live output could not finish", sink.close)
            for close in (self.rig.servos.close, self.rig.close):
                attempt("a device could not be closed", close)
            outcome.signal = outcome.signal or (stopping.name(signals[0]) if signals else None)
            outcome.notes = notes
            res: dict[str, Any] = {"status": "complete" if error is None else "stopped",
                                   "stop_reason": stop_reason(error), "stopped_s": t_stop,
                                   "stopped_wall": _wall_iso(self.rig.clock, t_stop), "holds": self.holds,
                                   "frames": self.frames, "em_samples": self.em.log.samples if self.em else 0,
                                   "em_frame_rate_hz": self.em.rate_hz if self.em else None,
                                   "em_clock_drift_ppm": self.em.log.clock.drift_ppm() if self.em else None,
                                   "ended_s": self.now(), **outcome.as_doc()}
            if error is not None:
                res["stopped_at_step"] = self.step
                res["reason"] = str(error) or type(error).__name__
            drift = res.get("em_clock_drift_ppm")
            if drift is not None and math.isfinite(drift) and abs(drift) > DRIFT_WARN_PPM:
                notes.append(f"the EM tracker's frame counter drifts {drift:+.0f} ppm against the host clock: is its "
                             f"frame rate {self.em.rate_hz:g} Hz right? (the EM time stamps drift with it)")
            if notes:
                res["notes"] = notes
            self.doc["result"] = res
            self.write_session()
        return outcome


def _wall_iso(clock: Any, t_s: float) -> str:
    """The wall time (ISO 8601 UTC) of ``t_s`` on the session clock."""
    wall = float(getattr(clock, "wall_start_s", 0.0)) + float(t_s)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(wall)) + f".{int(wall % 1 * 1000):03d}Z"


def _clean(v: Any) -> Any:
    """A TOML-able copy: None left out, tuples as lists, NaN as a string."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items() if x is not None}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


def run_session(kind: str, rig: Rig, out_dir: Path, settings: dict[str, Any],
                body: Callable[[_Session], None], stop: StopSettings | None = None) -> SessionResult:
    """Run ``body`` on a new session and stop it, however it ends, with the one stop (``_Session.finish``).
    The whole run is inside ``stopping.checked()``: a signal is raised at the next frame (``stopping.check``),
    the stop runs (signals meanwhile collected, see ``finish``), and the signal's ``Stopped`` is raised again
    with ``detail`` saying how the stop went."""
    with stopping.checked():
        error: BaseException | None = None
        try:
            session = _Session(kind, rig, out_dir, settings, stop or rig.stop)
        except BaseException:
            for close in (rig.servos.close, rig.close):
                try:
                    close()
                except (JointVisionError, OSError):
                    pass
            raise
        try:
            stopping.check()  # a signal while the devices opened
            session.start()
            body(session)
        except BaseException as exc:  # noqa: BLE001 - every way a run ends goes through the one stop
            error = stopping.signal_in(exc) or exc  # a signal inside a compiled kernel is the signal
        outcome = session.finish(error)
    em_samples = session.em.log.samples if session.em else 0
    if error is None:
        notes = list(outcome.notes)
        if outcome.signal:
            notes.append(f"{outcome.signal} came while the finished run stopped: {outcome.sentence()}")
        return SessionResult(Path(out_dir), session.holds, session.frames, em_samples, notes, outcome)
    where = f"the run stopped at step {session.step}"
    if isinstance(error, KeyboardInterrupt):
        error.detail = f"{where}; {outcome.sentence()}"  # type: ignore[attr-defined]
        raise error
    message = (f"{where} ({error}); {outcome.sentence()}; the files in {out_dir} end at their last complete row")
    if isinstance(error, SourceError):
        raise SourceError(message) from None
    if isinstance(error, VisionLost):
        raise VisionLost(message) from None
    if isinstance(error, ConfigError):
        raise ConfigError(message) from None
    if isinstance(error, JointVisionError):
        raise DeviceError(message) from None
    raise error


#: the folder of a discrete run's side-view stills, one per hold
SIDE_DIR = "side"


def _side_still(rig: Rig, out_dir: Path, step: int) -> str:
    """The side view's still at the end of hold ``step`` as ``side/step_NNN.png`` in the session folder (the
    name the protocol's ``svg`` column gives, for 'measure-lines' and 'analyze discrete --lines'); "" without a
    side camera."""
    if rig.side_view is None:
        return ""
    name = f"{SIDE_DIR}/step_{step:03d}.png"
    ok, png = cv2.imencode(".png", rig.side_view())
    if not ok:
        raise SourceError("the side camera's still could not be encoded")
    atomic_write(out_dir / name, lambda p: p.write_bytes(png.tobytes()))
    return name


#: a run's progress: (done, total, what it is doing), told as it goes
Progress = Callable[[int, int, str], None]


def run_discrete(rig: Rig, out_dir: Path, settings: DiscreteSettings = DiscreteSettings(),
                 on_progress: Progress | None = None) -> SessionResult:
    """The discretized-angle experiment: the zero hold, then each target of the protocol through the derived
    (or calibrated) model, each hold kept until ``settings.readings`` vision readings after the settling
    time; the protocol is written hold by hold with its times. ``on_progress`` hears of every hold begun
    (holds done, holds in all) and of the end."""
    commands = actuation_sequence(rig.derived, settings.targets(), 0.0, rig.calibrated)  # refused before any move

    def body(s: _Session) -> None:
        s1, s2 = rig.safe_deg
        holds = [(0.0, 0, "zero", s1, s2)] + [(c.target_deg, c.motor, c.direction, c.servo1_deg, c.servo2_deg)
                                             for c in commands]
        for k, (target, motor, direction, c1, c2) in enumerate(holds):
            s.step = k
            if on_progress is not None:
                on_progress(k, len(holds), f"hold {k + 1}/{len(holds)} at {target:g} deg")
            s.command(c1, c2, target)
            s.wait(settings.settle_s)
            n, t_first, t_last = 0, None, None
            deadline = s.now() + settings.max_hold_s
            while n < settings.readings and s.now() < deadline:
                frame, angle = s.frame()
                t_first = frame.t_s if t_first is None else t_first
                if angle is not None:
                    n += 1
                    t_last = frame.t_s
            if t_first is None:
                continue
            dl1 = rig.derived.motor1.pulled_mm(c1)
            dl2 = rig.derived.motor2.pulled_mm(c2)
            dl = 0.0 if motor == 0 else (dl1 if motor == 1 else dl2)
            # the hold: from its first frame to its last reading, a margin of 0.1 ms each way for the rounding
            # of the time stamps in the CSVs (frames are tens of ms apart)
            end = (t_last if t_last is not None else t_first) + 1e-4
            side = _side_still(rig, s.out_dir, k)
            s.protocol.write({"step": k, "target_deg": target, "motor": motor, "direction": direction,
                              "servo1_deg": c1, "servo2_deg": c2, "dl1_mm": dl1, "dl2_mm": dl2, "dl_mm": dl,
                              "t_start_s": t_first - 1e-4, "t_end_s": end, "svg": side})
            s.holds += 1
        if on_progress is not None:
            on_progress(len(holds), len(holds), f"{s.holds} holds")

    doc = {"step_deg": settings.step_deg, "max_deg": settings.max_deg, "readings": settings.readings,
           "settle_s": settings.settle_s, "max_hold_s": settings.max_hold_s,
           "model": "calibrated" if rig.calibrated is not None else "derived"}
    return run_session("discrete", rig, out_dir, doc, body)


def run_continuous(rig: Rig, out_dir: Path, settings: ContinuousSettings = ContinuousSettings(),
                   on_progress: Progress | None = None) -> SessionResult:
    """The servo sweep: a rest at 0 deg (the protocol's zero hold: the EM's zero), the sweep through
    +-amplitude (both servos commanded through the derived model at every frame of a live rig, at 100 Hz in
    simulated time), a rest at 0 deg. ``on_progress`` hears after every frame of the seconds of the run done
    and in all (on the session clock)."""

    rig.derived.servo_deg(settings.amplitude_deg)  # refused before any move
    rig.derived.servo_deg(-settings.amplitude_deg)

    def rest(s: _Session, step: int) -> None:
        s.step = step
        s1, s2 = rig.safe_deg
        s.command(s1, s2, 0.0)
        s.wait(settings.settle_s)
        t0 = s.now()
        s.wait(max(settings.rest_s - settings.settle_s, 0.1))
        s.protocol.write({"step": step, "target_deg": 0.0, "motor": 0, "direction": "zero", "servo1_deg": s1,
                          "servo2_deg": s2, "dl1_mm": 0.0, "dl2_mm": 0.0, "dl_mm": 0.0, "t_start_s": t0,
                          "t_end_s": s.now(), "svg": ""})
        s.holds += 1

    total_s = math.ceil(2 * max(settings.rest_s, settings.settle_s + 0.1) + settings.cycles * settings.period_s)
    phases = {0: "rest at 0 deg", 1: "sweep", 2: "rest at 0 deg"}

    def body(s: _Session) -> None:
        if on_progress is not None:
            s.on_frame = lambda: on_progress(min(int(s.now()), total_s), total_s, f"{phases.get(s.step, '')}, "
                                             f"{s.now():.1f} s")
        rest(s, 0)
        s.step = 1
        t0 = s.now()

        def tick(t: float) -> None:
            target = sweep_deg(t - t0, settings.amplitude_deg, settings.period_s, settings.cycles)
            s.command(*rig.derived.servo_deg(target), target)

        s.ticker, s.next_tick_s = tick, t0
        while s.now() - t0 < settings.cycles * settings.period_s:
            s.frame()
        s.ticker = None
        rest(s, 2)

    doc = {"amplitude_deg": settings.amplitude_deg, "period_s": settings.period_s, "cycles": settings.cycles,
           "rest_s": settings.rest_s, "settle_s": settings.settle_s,
           "servo_travel_deg": _travel(rig.derived, settings.amplitude_deg)}
    return run_session("continuous", rig, out_dir, doc, body)


def _travel(joint: TendonJoint, amplitude_deg: float) -> list[float]:
    hi, lo = joint.servo_deg(amplitude_deg), joint.servo_deg(-amplitude_deg)
    return [abs(hi[0] - lo[0]), abs(hi[1] - lo[1])]


# ------------------------------------------------------------------------------------------ session folders
@dataclass(frozen=True)
class SessionFiles:
    """What ``analyze discrete|continuous SESSION/`` reads from a session folder."""

    kind: str
    protocol: Path
    vision: Path
    em: Path | None
    tendon: Path | None
    readings: int | None
    session: Path
    em_tools: tuple[str, str] = ("1", "2")


def read_session(folder: str | Path) -> SessionFiles:
    """The files of a session folder written by 'jointvision experiment' (ConfigError naming what is wrong)."""

    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError(f"session folder {folder} does not exist")
    path = folder / "session.toml"
    f = Fields(read_toml(path, "session file", hint=": not a folder written by 'jointvision experiment'"), path)
    if f.data.get("format") != SESSION_FORMAT:
        raise ConfigError(f"{f.name('format')} must be {SESSION_FORMAT!r}: not a session of 'jointvision experiment'")
    kind = f.string("kind", choices=("discrete", "continuous"))
    files = f.table("files")
    tendon = files.string("tendon", "")
    em = folder / "em.csv"
    settings = f.table("settings")
    readings = settings.integer("readings", None, lo=1)
    tools = settings.data.get("em_tools", ["1", "2"])
    if not (isinstance(tools, list) and len(tools) == 2 and all(isinstance(t, str) and t for t in tools)):
        raise ConfigError(f"{path}: settings.em_tools must be two tool names, proximal and distal")
    tendon_path = None
    if tendon:
        tendon_path = Path(tendon) if Path(tendon).is_absolute() else folder / tendon
    return SessionFiles(kind, folder / "protocol.csv", folder / "vision.csv", em if _has_rows(em) else None,
                        tendon_path, readings, path, (tools[0], tools[1]))


def _has_rows(path: Path) -> bool:
    try:
        with path.open(encoding="utf-8", errors="replace") as fh:
            return bool(fh.readline()) and bool(fh.readline())
    except OSError:
        return False


# ------------------------------------------------------------------------------------------------------ taut
@dataclass(frozen=True)
class TautSettings:
    """'jointvision taut': each motor in turn, both tendons first paid out ``slack_deg`` below their current
    ``taut_deg``; then the motor's servo is stepped by ``step_deg`` (each step ``settle_s``, then the median of
    ``readings`` vision angles) until the angle has moved ``threshold_deg`` from where it rested, at most
    ``max_travel_deg`` past its current ``taut_deg``."""

    slack_deg: float = 15.0
    step_deg: float = 0.5
    readings: int = 5
    settle_s: float = 0.3
    threshold_deg: float = 0.4
    max_travel_deg: float = 30.0


@dataclass(frozen=True)
class TautResult:
    """One motor: the servo angle at which its tendon became taut at 0 deg (deg), from ``steps`` steps; the
    angle the joint rested at (deg) and where the search ended (deg)."""

    motor: int
    taut_deg: float
    rest_deg: float
    last_deg: float
    steps: int


def _median_angle(tracker: Tracker, frames: Iterator[Frame], readings: int, max_frames: int = 200) -> float:
    vals: list[float] = []
    for _ in range(max_frames):
        try:
            frame = next(frames)
        except StopIteration:
            raise SourceError("the camera stopped delivering frames") from None
        if frame.image is None:
            if "stopped delivering" in frame.error:
                raise SourceError(frame.error)
            continue
        est = tracker.process(frame.image, frame.exposure_s)
        if est.has_angle:
            vals.append(est.angle_deg)
            if len(vals) >= readings:
                break
    if not vals:
        raise MeasurementError("the camera shows the joint's markers in no frame: no angle to watch")
    return float(np.median(vals))


def _taut_change_mm(joint: TendonJoint, motor: int, angle_deg: float) -> float:
    """The tendon change r (servo - taut) of ``motor`` that makes its tendon just taut at ``angle_deg``."""

    a = min(abs(float(angle_deg)), joint.geometry.max_angle_deg)
    inside = (motor == 1 and angle_deg < 0) or (motor == 2 and angle_deg > 0)
    return float(f_inverse_mm(joint.geometry, a)) if inside else -float(g_inverse_mm(joint.geometry, a))


def run_taut(rig: Rig, settings: TautSettings = TautSettings()) -> list[TautResult]:
    """Find, per motor, the servo angle at which its tendon becomes taut with the joint at 0 deg: step the servo
    in (the other tendon slack) until the vision angle starts to move; the taut angle is where the line through
    the first steps that moved meets the resting angle, moved to 0 deg through the model when the joint rested
    off 0 (left there by the other motor's search). The servos end (or, on a failure, stop) paid out."""
    tracker = Tracker(rig.joint, rig.camera, watch_axis=False)
    taut = {1: rig.derived.motor1.taut_deg, 2: rig.derived.motor2.taut_deg}
    slack = {m: taut[m] - settings.slack_deg for m in (1, 2)}
    out = []

    def go(motor: int, deg: float) -> None:
        rig.servos.set_target_deg(motor, deg)

    def settle() -> None:
        end = rig.clock.now() + settings.settle_s
        while rig.clock.now() < end:
            next(rig.frames)

    try:
        for motor in (1, 2):
            go(1, slack[1])
            go(2, slack[2])
            settle()
            rest = _median_angle(tracker, rig.frames, settings.readings)
            pos, moved, steps = slack[motor], [], 0
            while pos < taut[motor] + settings.max_travel_deg and len(moved) < 2:
                pos += settings.step_deg
                steps += 1
                go(motor, pos)
                settle()
                angle = _median_angle(tracker, rig.frames, settings.readings)
                if abs(angle - rest) > settings.threshold_deg or moved:
                    moved.append((pos, angle))
            if len(moved) < 2:
                raise MeasurementError(
                    f"motor {motor}: the joint did not move up to servo {pos:.1f} deg ({settings.max_travel_deg:g} "
                    "deg past its taut_deg): is the tendon attached, does the camera see the joint?")
            (p1, a1), (p2, a2) = moved
            slope = (a2 - a1) / (p2 - p1)
            found = p1 - (a1 - rest) / slope if slope != 0 else p1 - settings.step_deg
            found = min(max(found, p1 - settings.step_deg), p1)  # between the last still step and the first moved
            # the tendon became taut at the angle the joint rested at (a slack joint stays where it was left):
            # at 0 deg it is taut where the model says its tendon change differs by that angle's
            found -= math.degrees(_taut_change_mm(rig.derived, motor, rest) / rig.derived.servo(motor).moment_arm_mm)
            out.append(TautResult(motor, float(found), rest, pos, steps))
            go(motor, slack[motor])
    finally:
        for motor in (1, 2):
            try:
                go(motor, slack[motor])
            except (JointVisionError, OSError):
                pass
        for close in (rig.servos.close, rig.close):
            try:
                close()
            except (JointVisionError, OSError):
                pass
    return out
