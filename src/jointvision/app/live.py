"""The live outputs of 'track' and 'control': the web view, the streams and the logs, and the web view's
buttons (record the zero, start and stop a recording)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from .. import stopping
from ..camera.model import CameraModel
from ..errors import ConfigError
from ..files import Outputs, check_number, check_writable
from ..io.frame import Frame, FrameSink
from ..io.sinks import CsvSink, TrackRow
from ..joint.model import JointModel, save_joint
from ..joint.setup import MAX_ZERO_SPREAD_DEG, ZeroResult
from ..pipeline.setup import zero_model
from ..pipeline.track import Tracker

if TYPE_CHECKING:
    from ..live.messages import SessionClock
    from ..live.recover import Recovered


# ----------------------------------------------------------------------------------------- live outputs
@dataclass
class LiveOptions:
    """The live outputs of 'track' (``jointvision.live``): the web view (``serve`` on ``host``:``port``, its
    recordings and zeros in ``record_dir``), ZeroMQ (``publish``: an endpoint) and UDP (``udp``: HOST:PORT)
    streams, an MCAP log, a ROS 2 bag, an OpenIGTLink server (``igtl``: [HOST:]PORT, for 3D Slicer) and a
    Foxglove WebSocket server (``foxglove``: [HOST:]PORT, the MCAP's channels live). ``joint_name`` names the
    joint in the JointState messages. ``camera_latency_ms``: a live camera's measured delay from exposure to
    delivery; its frames are stamped that much before they arrived."""

    serve: bool = False
    host: str = "127.0.0.1"
    port: int = 8080
    publish: str | None = None
    udp: str | None = None
    mcap: Path | None = None
    rosbag: Path | None = None
    record_dir: Path = Path("recordings")
    joint_name: str = "joint"
    overwrite: bool = False
    igtl: str | None = None
    foxglove: str | None = None
    camera_latency_ms: float = 0.0

    @property
    def any(self) -> bool:
        return bool(self.serve or self.publish or self.udp or self.mcap or self.rosbag or self.igtl
                    or self.foxglove)

    def check_outputs(self, outputs: Outputs) -> None:
        """Add the files to ``outputs`` and check what ``Outputs`` cannot (a bag is a folder)."""
        from ..live import check_extras
        from ..live.logs import bag_is_replaceable
        from ..live.web import check_host

        if self.serve:
            check_host(self.host)
        if self.publish:
            from ..live.publish import check_endpoint

            check_endpoint(self.publish)
        if self.mcap is not None:
            mcap = Path(self.mcap)
            if mcap.exists() and not mcap.is_dir() and not outputs.overwrite:
                raise ConfigError(f"output {mcap} exists: give --overwrite to replace it, or another --mcap")
            outputs.add(self.mcap)
        if self.rosbag is not None:
            bag = Path(self.rosbag)
            if bag.exists() and not outputs.overwrite:
                raise ConfigError(f"output {bag} exists: give --overwrite to replace it, or another --rosbag")
            if bag.exists() and not bag_is_replaceable(bag):
                raise ConfigError(f"output {bag} exists and is no ROS 2 bag: choose another --rosbag")
            check_writable(bag)
        if self.serve:
            if Path(self.record_dir).exists() and not Path(self.record_dir).is_dir():
                raise ConfigError(f"--record-dir {self.record_dir} is a file: give a folder")
            check_writable(Path(self.record_dir) / "track.csv")
        if not (0 <= self.port < 65536):
            raise ConfigError(f"--port {self.port}: give a port number 1-65535")
        check_number(self.camera_latency_ms, "--camera-latency-ms", lo=0.0, hi=MAX_CAMERA_LATENCY_MS)
        check_extras([option for option, given in (("--publish", self.publish), ("--mcap", self.mcap),
                                                   ("--rosbag", self.rosbag), ("--foxglove", self.foxglove),
                                                   ("--igtl", self.igtl)) if given])


#: the longest camera latency taken (ms)
MAX_CAMERA_LATENCY_MS = 5000.0


def session_clock(live_camera: bool) -> SessionClock:
    """The clock of a session's live outputs (``live.messages.SessionClock``): a live camera's frames at their
    exposure (their rows' ``capture_time_s``: the arrival less the camera's measured latency,
    ``--camera-latency-ms`` or ``--latency``), files and the simulator at their own time stamps."""
    from ..live.messages import SessionClock

    return SessionClock(live_camera)


def open_live_sinks(live: LiveOptions, camera: CameraModel, model_of: Callable[[], JointModel],
                    actions: LiveActions | None, say: Callable[[str], None],
                    clock: SessionClock | None = None) -> list[FrameSink]:
    """The sinks ``live`` asks for, streams first; ConfigError (and none left open) when one cannot be opened
    (a missing extra, a bad address); an address in use is a message and the others go on; a stop signal while
    they open closes them all, their logs finished. ``clock`` stamps
    every message with its frame's own time (``session_clock``; default: a file's or the simulator's)."""
    if clock is None:
        clock = session_clock(False)
    sinks: list[FrameSink] = []
    try:
        with stopping.checked():  # a stop signal meanwhile: raised once every sink is open, then all closed
            if live.publish:
                from ..live.publish import ZmqPublisher

                sinks.append(ZmqPublisher(live.publish, live.joint_name, say, clock))
            if live.udp:
                from ..live.publish import UdpPublisher

                sinks.append(UdpPublisher(live.udp, live.joint_name, say, clock))
            if live.igtl:
                from ..live.igtl import IgtlServer

                sinks.append(IgtlServer(live.igtl, model_of(), live.joint_name, say, clock))
            if live.foxglove:
                from ..live.foxglove_ws import FoxgloveServer

                sinks.append(FoxgloveServer(live.foxglove, camera, model_of(), live.joint_name, say, clock))
            if live.mcap is not None:
                from ..live.logs import McapSink

                sinks.append(McapSink(live.mcap, camera, model_of(), live.joint_name, clock))
            if live.rosbag is not None:
                from ..live.logs import RosbagSink

                sinks.append(RosbagSink(live.rosbag, live.joint_name, live.overwrite, clock))
            if live.serve:
                from ..live.web import LiveView

                sinks.append(LiveView(camera, model_of, live.host, live.port, actions, say, clock=clock))
        stopping.check()
    except BaseException:
        close_sinks(sinks)
        raise
    return sinks


#: frames the live view's zero button measures the zero on (the joint held at 0 deg)
LIVE_ZERO_FRAMES = 15


def unique_path(folder: Path, stem: str, suffix: str) -> Path:
    p = folder / f"{stem}{suffix}"
    n = 2
    while p.exists():
        p = folder / f"{stem}-{n}{suffix}"
        n += 1
    return p


class LiveActions:
    """The live view's buttons, carried out by the track between frames (``step``; the requests come from the
    web server's threads).

    - Record the zero: the next ``zero_frames`` frames (the joint held at 0 deg) are measured as 'zero' measures
      them, on a thread of their own; the new zero is used from the next frame on and saved as a joint file in
      ``record_dir`` (a new name: nothing is replaced). Frames that spread more than ``MAX_ZERO_SPREAD_DEG``
      (the joint moved) give no zero: it is refused, with a message saying so.
    - Start/stop recording: rows go to a new CSV in ``record_dir`` (the columns of ``--out``), row by row.
    """

    def __init__(self, record_dir: Path, say: Callable[[str], None] | None = None,
                 zero_frames: int = LIVE_ZERO_FRAMES, stamp: Callable[[], str] | None = None) -> None:
        self.record_dir = Path(record_dir)
        self.say = say or (lambda _m: None)
        self.zero_frames = zero_frames
        self.stamp = stamp or (lambda: time.strftime("%Y%m%d-%H%M%S"))
        self.columns: list[str] = []
        self.message = ""
        self.recordings: list[Path] = []
        self.zero_files: list[Path] = []
        self._lock = threading.Lock()
        self._want_zero = False
        self._want_record: bool | None = None
        self._collect: list[Frame] | None = None
        self._zero_thread: threading.Thread | None = None
        self._zero_result: tuple[JointModel, ZeroResult] | Exception | None = None
        self._recorder: CsvSink | None = None
        self._recording: Path | None = None
        self._recorded = 0

    # ---- the web server's side
    @property
    def zeroing(self) -> bool:
        return self._want_zero or self._collect is not None or self._zero_thread is not None

    def request_zero(self) -> str:
        with self._lock:
            if self.zeroing:
                return "a zero is being recorded"
            self._want_zero = True
        return self._tell(f"recording the zero from the next {self.zero_frames} frames: hold the joint at 0 deg, "
                          f"still (refused if they spread over {MAX_ZERO_SPREAD_DEG:g} deg RMS)")

    def set_recording(self, on: bool) -> str:
        with self._lock:
            self._want_record = on
        return "recording starts" if on else "recording stops"

    def state(self) -> dict:
        return {"recording": str(self._recording) if self._recording else None, "rows_recorded": self._recorded,
                "zeroing": self.zeroing, "message": self.message, "zero_max_spread_deg": MAX_ZERO_SPREAD_DEG}

    def _tell(self, message: str) -> str:
        self.message = message
        self.say(message)
        return message

    # ---- the track's side
    def step(self, frame: Frame, row: TrackRow, tracker: Tracker) -> bool:
        """Carry out the requests after ``row``; True when the tracker got a new zero."""
        with self._lock:
            want_record, self._want_record = self._want_record, None
            want_zero, self._want_zero = self._want_zero, False
            if want_zero:
                self._collect = []
        if want_record and self._recorder is None:
            path = unique_path(self.record_dir, f"track_{self.stamp()}", ".csv")
            try:
                self._recorder, self._recording, self._recorded = CsvSink(path, self.columns), path, 0
                self._tell(f"recording to {path}")
            except ConfigError as exc:
                self._tell(f"cannot record: {exc}")
        elif want_record is False and self._recorder is not None:
            self._stop_recording()
        if self._recorder is not None:
            try:
                self._recorder.write(row)
                self._recorded += 1
            except ConfigError as exc:
                self._recorder = self._recording = None
                self._tell(f"recording stopped: {exc}")
        if self._collect is not None and frame.image is not None:
            self._collect.append(frame)
            if len(self._collect) >= self.zero_frames:
                frames, self._collect = self._collect, None
                self._zero_thread = threading.Thread(target=self._measure_zero, args=(tracker, frames),
                                                     name="live-zero", daemon=True)
                self._zero_thread.start()
        if self._zero_thread is not None and not self._zero_thread.is_alive():
            self._zero_thread = None
            return self._apply_zero(tracker)
        return False

    def _measure_zero(self, tracker: Tracker, frames: list[Frame]) -> None:
        try:
            self._zero_result = zero_model(tracker.model, tracker.camera, frames)
        except Exception as exc:  # noqa: BLE001 - a zero that cannot be measured is a message, tracking goes on
            self._zero_result = exc

    def _apply_zero(self, tracker: Tracker) -> bool:
        result, self._zero_result = self._zero_result, None
        if isinstance(result, Exception) or result is None:
            self._tell(f"zero not recorded: {result}")
            return False
        model, res = result
        if res.spread_deg > MAX_ZERO_SPREAD_DEG:
            self._tell(f"zero not recorded: the joint moved (spread {res.spread_deg:.2f} deg RMS over "
                       f"{res.frames_total} frames, more than the {MAX_ZERO_SPREAD_DEG:g} deg 'zero' accepts): "
                       "hold it still at 0 deg and record again")
            return False
        tracker.set_model(model)
        path = unique_path(self.record_dir, f"joint_zero_{self.stamp()}", ".toml")
        try:
            save_joint(model, path)
            self.zero_files.append(path)
            where = f" -> {path}"
        except ConfigError as exc:
            where = f" (not saved: {exc})"
        self._tell(f"zero recorded from {res.frames_used}/{res.frames_total} frames, spread {res.spread_deg:.3f} deg "
                   f"RMS; used from now on{where}")
        return True

    def _stop_recording(self) -> None:
        if self._recorder is not None:
            self._recorder.close()
            self.recordings.append(self._recording)
            self._tell(f"recorded {self._recorded} rows -> {self._recording}")
        self._recorder = self._recording = None

    def close(self) -> None:
        self._stop_recording()


def close_sinks(sinks: Iterable[FrameSink]) -> None:
    """Close every sink; the first one that could not finish its file raises its ConfigError afterwards. A stop
    signal (``stopping``) that arrives meanwhile waits until every log is finished (an MCAP's summary and
    footer, a bag's metadata), then is raised."""
    failed: ConfigError | None = None
    with stopping.checked():
        for s in sinks:
            try:
                s.close()
            except ConfigError as exc:
                failed = failed or exc
    stopping.check()
    if failed is not None:
        raise failed


def recover_log(path: Path, out: Path | None = None, overwrite: bool = False) -> Recovered:
    """'jointvision recover': an MCAP or a bag's temporary folder left by a killed run, made whole
    (``live.recover``)."""
    from ..live.recover import recover

    return recover(Path(path), out, overwrite)
