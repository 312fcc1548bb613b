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

A device that fails mid-run (unplugged) stops the run: the servos are sent to their safe position (the
tendons just taut at 0 deg), every file is closed at its last complete row, ``session.toml`` says where the
run stopped, and a DeviceError (or SourceError) names the device.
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

import numpy as np
import tomli_w

from .. import __version__
from ..devices.ndi import EM_COLUMNS, EmLog, ReferenceTracker
from ..errors import ConfigError, DeviceError, JointVisionError, MeasurementError, SourceError
from ..files import Fields, Outputs, read_toml, write_text_atomic
from ..io.frame import Frame
from ..io.sinks import CsvSink, RowLog
from ..pipeline.track import Tracker, apply_filter, row_for
from ..tendon.actuation import actuation_sequence
from ..tendon.model import TendonJoint, f_inverse_mm, g_inverse_mm
from .protocols import discretized_protocol, sweep_deg
from .rig import Rig

SESSION_FILES = ("session.toml", "vision.csv", "em.csv", "commands.csv", "protocol.csv")
COMMAND_COLUMNS = ["t_s", "step", "motor", "servo_deg", "target_deg"]
PROTOCOL_COLUMNS = ["step", "target_deg", "motor", "direction", "servo1_deg", "servo2_deg", "dl1_mm", "dl2_mm",
                    "dl_mm", "t_start_s", "t_end_s", "svg"]
SESSION_FORMAT = "jointvision.session"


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


class EmRecorder:
    """Records the tracker into ``em.csv`` on a thread of its own (the tracker's reads block for its frame
    rate); an error of the device is kept in ``error`` for the run to see, the rows so far stay. On a
    virtual clock (a simulated run in simulated time) there is no thread: the run calls ``read_one`` when
    ``next_ready_s`` comes, in turn with its other events."""

    def __init__(self, tracker: ReferenceTracker, path: Path, now: Callable[[], float],
                 sleep: Callable[[float], None] | None = None) -> None:
        self.tracker, self.now, self.sleep = tracker, now, sleep
        self.log = EmLog(path)
        self.error: BaseException | None = None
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
        self.log.write(self.tracker.get_frame(), self.now())

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                data = self.tracker.get_frame()
                self.log.write(data, self.now())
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
    import cv2
    import numpy as np


    return {"jointvision": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "opencv": cv2.__version__, "platform": platform.platform()}


class _Session:
    """The open files of a run and the steps every kind of run shares."""

    def __init__(self, kind: str, rig: Rig, out_dir: Path, settings: dict[str, Any]) -> None:
        self.kind, self.rig, self.out_dir = kind, rig, Path(out_dir)
        self.now = rig.clock.now
        self.doc: dict[str, Any] = {
            "format": SESSION_FORMAT, "version": 1, "kind": kind,
            "clock": {"what": "host monotonic clock, s since the session started",
                      "wall_start": rig.clock.wall_start_iso()},
            "devices": rig.describe, "settings": settings, "files": rig.files, "versions": _versions(),
            "result": {"status": "running"},
        }
        self.write_session()
        self.vision = CsvSink(self.out_dir / "vision.csv", list(rig.extra_columns))
        self.commands = RowLog(self.out_dir / "commands.csv", COMMAND_COLUMNS)
        self.protocol = RowLog(self.out_dir / "protocol.csv", PROTOCOL_COLUMNS)
        virtual = getattr(rig.clock, "virtual", False)
        self.em = (EmRecorder(rig.tracker, self.out_dir / "em.csv", self.now, rig.clock.sleep if virtual else None)
                   if rig.tracker is not None else None)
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
        self.on_frame: Callable[[], None] | None = None  # told after every frame (the progress of a run)

    def write_session(self) -> None:
        write_text_atomic(self.out_dir / "session.toml", tomli_w.dumps(_clean(self.doc)))

    def start(self) -> None:
        if self.em is not None:
            self.em.start()

    def command(self, s1: float, s2: float, target_deg: float) -> None:
        for motor, deg in ((1, s1), (2, s2)):
            self.rig.servos.set_target_deg(motor, deg)
            self.commands.write({"t_s": self.now(), "step": self.step, "motor": motor, "servo_deg": float(deg),
                                 "target_deg": float(target_deg)})

    def frame(self) -> tuple[Frame, float | None]:
        """The next camera frame, tracked and written; returns it with its angle (None when it has none)."""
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
        frame = replace(frame, t_s=frame.arrival_s)  # the session clock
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
        if self.on_frame is not None:
            self.on_frame()
        return frame, row.angle_deg

    def advance(self, until_s: float) -> None:
        """Simulated time: the events due before ``until_s`` in their order: the EM sensor's frames and the
        ticks of ``ticker`` (commands sent at ``tick_hz`` between camera frames)."""
        while True:
            t_em = self.em.next_ready_s() if self.em is not None else math.inf
            t_tick = self.next_tick_s if self.ticker is not None else math.inf
            if min(t_em, t_tick) > until_s:
                return
            if t_tick <= t_em:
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

    def finish(self, error: BaseException | None) -> list[str]:
        """Servos to the safe position, devices stopped, files closed, session.toml updated; returns notes."""
        notes = []
        s1, s2 = self.rig.safe_deg
        safe_ok = True
        for motor, deg in ((1, s1), (2, s2)):
            try:
                self.rig.servos.set_target_deg(motor, deg)
                self.commands.write({"t_s": self.now(), "step": "safe", "motor": motor, "servo_deg": deg,
                                     "target_deg": 0.0})
            except (JointVisionError, OSError) as exc:
                safe_ok = False
                notes.append(f"motor {motor} could not be sent to its safe position {deg:.2f} deg: {exc}")
        if self.em is not None:
            self.em.stop()
        for log in (self.vision, self.commands, self.protocol):
            log.close()
        for s in self.rig.sinks:
            try:
                s.close()
            except (JointVisionError, OSError) as exc:
                notes.append(f"a live output could not finish: {exc}")
        try:
            self.rig.servos.close()
        except (JointVisionError, OSError):
            pass
        try:
            self.rig.close()
        except (JointVisionError, OSError):
            pass
        res: dict[str, Any] = {"status": "complete" if error is None else "stopped", "holds": self.holds,
                               "frames": self.frames, "em_samples": self.em.log.samples if self.em else 0,
                               "ended_s": self.now(), "servos_safe": safe_ok}
        if error is not None:
            res["stopped_at_step"] = self.step
            res["reason"] = str(error) or type(error).__name__
        if notes:
            res["notes"] = notes
        self.doc["result"] = res
        self.write_session()
        return notes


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
         body: Callable[[_Session], None]) -> SessionResult:
    session = _Session(kind, rig, out_dir, settings)
    error: BaseException | None = None
    try:
        session.start()
        body(session)
    except (JointVisionError, KeyboardInterrupt) as exc:
        error = exc
    except Exception as exc:
        error = exc
    notes = session.finish(error)
    em_samples = session.em.log.samples if session.em else 0
    if error is not None:
        if isinstance(error, KeyboardInterrupt):
            raise error
        safe = "the servos were sent to their safe position" if not notes else "; ".join(notes)
        message = (f"the run stopped at step {session.step} ({error}); {safe}; the files in {out_dir} end at their "
                   "last complete row")
        if isinstance(error, SourceError):
            raise SourceError(message) from None
        if isinstance(error, ConfigError):
            raise ConfigError(message) from None
        if isinstance(error, JointVisionError):
            raise DeviceError(message) from None
        raise error
    return SessionResult(Path(out_dir), session.holds, session.frames, em_samples, notes)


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
            s.protocol.write({"step": k, "target_deg": target, "motor": motor, "direction": direction,
                              "servo1_deg": c1, "servo2_deg": c2, "dl1_mm": dl1, "dl2_mm": dl2, "dl_mm": dl,
                              "t_start_s": t_first - 1e-4, "t_end_s": end, "svg": ""})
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
    readings = f.table("settings").integer("readings", None, lo=1)
    tendon_path = None
    if tendon:
        tendon_path = Path(tendon) if Path(tendon).is_absolute() else folder / tendon
    return SessionFiles(kind, folder / "protocol.csv", folder / "vision.csv", em if _has_rows(em) else None,
                        tendon_path, readings, path)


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
        est = tracker.process(frame.image, frame.arrival_s)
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
