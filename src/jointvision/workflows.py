"""Workflows: the step sequences that the CLI, the demo, the simulated experiments and the benchmarks call.

Each workflow checks its outputs before it processes anything (``files.Outputs``: never an input, an existing
file only with ``overwrite``, a folder that can be written), runs its steps, and writes its files atomically.
The rules of the set-up (the hinge is kept only where the pin model fits) are applied here and nowhere else.
Progress is reported through plain callbacks; nothing here prints.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from jointvision.camera.board import BoardSpec, save_board_spec
from jointvision.camera.calibration import CalibrationResult, View, calibrate_views, collect_views, plot_coverage
from jointvision.camera.checks import check_camera
from jointvision.camera.io import check_camera_path, load_camera, write_opencv_yaml, write_ros_yaml
from jointvision.camera.model import CameraModel
from jointvision.errors import ConfigError
from jointvision.files import Outputs, atomic_write, check_writable, write_text_atomic
from jointvision.filters import make_filter
from jointvision.io.capture import CameraCapture, CameraSettings
from jointvision.io.frame import Frame, FrameSink, FrameSource, check_fps
from jointvision.io.images import ImageFiles
from jointvision.io.sinks import FILTER_COLUMNS, MARKER_SET_COLUMNS, ChainCsvSink, CsvSink, TrackRow
from jointvision.io.sources import open_source
from jointvision.io.threads import FirstFrames, Paced, threaded
from jointvision.joint.chain import ChainModel, load_chain
from jointvision.joint.markerset import MarkerSetCalibration
from jointvision.joint.model import JointModel, load_model, save_joint
from jointvision.joint.setup import HingeCalibration, ZeroResult
from jointvision.lab.rig import LabOptions, lab_rig
from jointvision.pipeline.setup import JointCalibration, calibrate_joint, hinge_model, learn_markers_model, zero_model
from jointvision.pipeline.track import ChainTracker, FirstFrameChecked, Tracker, track, track_chain
from jointvision.sim.rig import CONTROL_SIM_PLANT, sim_rig
from jointvision.sim.scenes import Motion
from jointvision.sim.source import SimChainSource, SimSource, scene_spec

#: progress callback: (frames done, frames in all or None, a short text)
Progress = Callable[[int, int | None, str], None]
#: frames that 'zero' and 'hinge' take from a live camera unless told otherwise
LIVE_FRAMES = 60


def _report(progress: Progress | None, done: int, total: int | None, info: str) -> None:
    if progress is not None:
        progress(done, total, info)


def _count(source: object) -> int | None:
    n = len(source) if hasattr(source, "__len__") else 0  # type: ignore[arg-type]
    return n or None


# -------------------------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class SimOptions:
    """The simulated instrument as a source (``SOURCE`` = ``sim``)."""

    motion: Motion = field(default_factory=Motion)
    scene: str = "near"
    seed: int = 0
    occlude: dict[int, tuple[float, float]] | None = None
    tour: bool = False  # the camera goes around the instrument (a sequence to learn marker sets from)
    condition: str | None = None  # a hard scene of ``sim.hard.CONDITIONS`` (smear, plume, glare, motion blur)


@dataclass
class Input:
    """An opened source with its camera; ``files`` are the input files (the output guard protects them) and
    ``notes`` the warnings found on the way (a camera file that fails its checks)."""

    source: FrameSource
    camera: CameraModel
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    kind: str = "files"  # "files", "video", "camera" or "sim"
    granted: dict[str, object] = field(default_factory=dict)  # a live camera's actual settings

    @property
    def is_sim(self) -> bool:
        return self.kind == "sim"


def sim_axis(model: JointModel) -> str:
    """'y' or 'z': the simulated instrument bends about one of those; ConfigError for other axes."""
    for name, vec in (("y", (0.0, 1.0, 0.0)), ("z", (0.0, 0.0, 1.0))):
        if all(math.isclose(a, b, abs_tol=1e-9) for a, b in zip(model.axis, vec, strict=True)):
            return name
    raise ConfigError("the simulated instrument bends about y or z: use --axis y or --axis z with 'sim'")


def _sim_scene(sim: SimOptions) -> tuple[object, tuple[float, float]]:
    """The simulated scene (a name, or its spec changed by the hard condition) and the camera's drift, mm/s."""
    if sim.condition is None:
        return sim.scene, (0.0, 0.0)
    from jointvision.sim.hard import CONDITIONS
    from jointvision.sim.scenes import with_imaging

    c = CONDITIONS.get(sim.condition)
    if c is None:
        raise ConfigError(f"--sim-condition must be one of {', '.join(CONDITIONS)}, got {sim.condition!r}")
    return with_imaging(scene_spec(sim.scene), **c.imaging), c.pan_mm_s


def parse_hidden(specs: Sequence[str]) -> dict[int, tuple[float, float]] | None:
    """``--sim-hide`` values 'ID:START-END' (s) -> {id: (start_s, end_s)}; ConfigError for a malformed one."""
    hidden: dict[int, tuple[float, float]] = {}
    for spec in specs:
        try:
            marker, span = spec.split(":")
            start, end = span.split("-")
            i, t0, t1 = int(marker), float(start), float(end)
        except ValueError:
            raise ConfigError(f"--sim-hide takes ID:START-END (s), e.g. 30:2-4; got {spec!r}") from None
        if i < 0 or not (math.isfinite(t0) and math.isfinite(t1) and 0 <= t0 < t1):
            raise ConfigError(f"--sim-hide {spec!r}: the id must be >= 0 and 0 <= START < END")
        hidden[i] = (t0, t1)
    return hidden or None


def sim_link_markers(model: JointModel) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The ids of the further markers the simulated instrument carries for ``model`` (its marker sets)."""
    return (tuple(e.marker_id for e in model.proximal_markers), tuple(e.marker_id for e in model.distal_markers))


def open_input(
    spec: str, model: JointModel, camera_path: Path | None = None, fps: float | None = None,
    sim: SimOptions | None = None, frames: int | None = None, live_frames: int | None = None,
    camera_settings: CameraSettings | None = None, realtime: bool = False, chain: ChainModel | None = None,
) -> Input:
    """Open SOURCE and its camera. ``frames`` keeps the first N frames (``live_frames`` for a live camera when
    ``frames`` is not given). The camera file is checked (its warnings are in ``notes``). The source is read on
    a thread of its own: every frame in order from files, the newest frame from a live camera. ``realtime``
    releases the frames of files and the simulator at the pace of their time stamps, as a camera would. With
    ``chain`` the simulator shows that chain of joints (``model`` is then its first joint)."""
    files: list[Path] = []
    notes: list[str] = []
    check_fps(fps)
    if spec.strip().lower() == "sim" and chain is not None:
        sim = sim or SimOptions()
        ids = (chain.joints[0].proximal_id, *(j.distal_id for j in chain.joints))
        src: FrameSource = SimChainSource(ids, sim.motion, sim.scene, sim.seed, sim.occlude)
        cam = load_camera(camera_path) if camera_path is not None else src.camera  # type: ignore[attr-defined]
    elif spec.strip().lower() == "sim":
        sim = sim or SimOptions()
        scene, pan = _sim_scene(sim)
        src = SimSource(sim.motion, sim_axis(model), scene, sim.seed, sim.occlude, pan_mm_s=pan,
                        link_markers=sim_link_markers(model), tour=sim.tour,
                        ids=(model.proximal_id, model.distal_id))
        cam = load_camera(camera_path) if camera_path is not None else src.camera  # type: ignore[attr-defined]
    else:
        if camera_path is None:
            raise ConfigError("--camera is required for real images: give the camera's calibration file")
        cam = load_camera(camera_path)
        notes += [f"{camera_path}: {w}" for w in check_camera(cam)]
        src = open_source(spec, fps, camera_settings)
    if camera_path is not None:
        files.append(Path(camera_path))
    files += _existing_files([model.dictionary])
    kinds = {SimSource: "sim", SimChainSource: "sim", CameraCapture: "camera", ImageFiles: "files"}
    kind = kinds.get(type(src), "video")
    granted = src.granted() if isinstance(src, CameraCapture) else {}
    if isinstance(src, ImageFiles):
        files += src.paths
    elif kind == "video":
        files.append(Path(spec))
    if frames is None and kind == "camera":
        frames = live_frames
    src = threaded(src)
    if realtime and kind != "camera":
        src = Paced(src)
    if frames is not None:
        src = FirstFrames(src, frames)
    return Input(src, cam, files, notes, kind, granted)


def _existing_files(names: Iterable[str]) -> list[Path]:
    """Those of ``names`` that are files (a dictionary given as a file, not by name)."""
    found = []
    for n in names:
        try:
            if Path(n).is_file():
                found.append(Path(n))
        except (OSError, ValueError):
            pass
    return found


def zero(
    inp: Input, model: JointModel, out_path: Path, joint_path: Path | None = None, overwrite: bool = False,
    on_frame: Callable[[Frame, bool], None] | None = None,
) -> tuple[JointModel, ZeroResult]:
    """'jointvision zero': measure the zero offset and write the joint file."""
    outputs = Outputs(inp.files + [joint_path], overwrite)
    outputs.add(out_path, in_place=joint_path is not None and Path(out_path) == Path(joint_path))
    outputs.check()
    try:
        model, res = zero_model(model, inp.camera, inp.source, on_frame)
    finally:
        inp.source.close()
    save_joint(model, out_path)
    return model, res


def hinge(
    inp: Input, model: JointModel, joint_path: Path, out_path: Path | None = None, overwrite: bool = False,
    on_frame: Callable[[Frame, bool], None] | None = None,
) -> tuple[JointModel, HingeCalibration, Path]:
    """'jointvision hinge': measure the hinge axis and locate the hinge, and update the joint file (or write
    ``out_path``)."""
    return _update_joint_file(inp, joint_path, out_path, overwrite,
                              lambda: hinge_model(model, inp.camera, inp.source, on_frame))


def learn_markers(
    inp: Input, model: JointModel, joint_path: Path, out_path: Path | None = None, relearn: bool = False,
    overwrite: bool = False, on_frame: Callable[[Frame, bool], None] | None = None,
) -> tuple[JointModel, MarkerSetCalibration, Path]:
    """'jointvision learn-markers': learn the links' further markers' poses and update the joint file (or write
    ``out_path``)."""
    return _update_joint_file(inp, joint_path, out_path, overwrite,
                              lambda: learn_markers_model(model, inp.camera, inp.source, relearn, on_frame))


def _update_joint_file(inp: Input, joint_path: Path, out_path: Path | None, overwrite: bool,
                       measure: Callable[[], tuple[JointModel, Any]]) -> tuple[JointModel, Any, Path]:
    """Measure on the input and write the joint file ``out_path`` (default: update ``joint_path``)."""
    target = Path(out_path or joint_path)
    outputs = Outputs(inp.files + [joint_path], overwrite)
    outputs.add(target, in_place=target == Path(joint_path))
    outputs.check()
    try:
        model, res = measure()
    finally:
        inp.source.close()
    save_joint(model, target)
    return model, res, target


# --------------------------------------------------------------------------------------------- tracking
def run_track(
    source: FrameSource, tracker: Tracker, out_path: Path | None = None, extra_columns: Sequence[str] = (),
    on_row: Callable[[TrackRow], None] | None = None, keep_rows: bool = True, angle_filter: str = "none",
    on_warning: Callable[[str], None] | None = None, sinks: Sequence[FrameSink] = (),
    actions: LiveActions | None = None,
) -> list[TrackRow]:
    """Track every frame of ``source``; rows go to the CSV at ``out_path`` (flushed as they go), to ``on_row``
    and, with their frame and estimate, to ``sinks`` (``jointvision.live``: each returns at once). ``actions``
    carries out the live view's buttons between frames. The first frame must fit the camera: a mismatch stops
    before any row is written. ``angle_filter``: 'kalman', 'one-euro' or 'none' (``filters``)."""
    filt = make_filter(angle_filter)
    if filt is not None:
        extra_columns = [*FILTER_COLUMNS, *extra_columns]
    if tracker.model.has_marker_sets:
        extra_columns = [*extra_columns, *MARKER_SET_COLUMNS]
    if actions is not None:
        actions.columns = list(extra_columns)
    sink: CsvSink | None = None
    rows: list[TrackRow] = []
    try:
        # without sinks or the live view's buttons nothing but the tracker looks at the images: video frames
        # are then decoded only in the region the markers need
        for frame, est, row in track(FirstFrameChecked(source, tracker.camera), tracker, angle_filter=filt,
                                     on_warning=on_warning, partial_decode=not sinks and actions is None):
            if sink is None and out_path is not None:
                sink = CsvSink(out_path, list(extra_columns))
            if sink is not None:
                sink.write(row)
            for s in sinks:
                s.put(frame, est, row)
            if actions is not None and actions.step(frame, row, tracker) and filt is not None:
                filt.reset()  # a new zero: the angle jumps
            if keep_rows:
                rows.append(row)
            if on_row is not None:
                on_row(row)
        if sink is None and out_path is not None:  # a source without frames: the header only
            CsvSink(out_path, list(extra_columns)).close()
    finally:
        source.close()
        if sink is not None:
            sink.close()
        if actions is not None:
            actions.close()
        close_sinks(sinks)
    return rows


def close_sinks(sinks: Iterable[FrameSink]) -> None:
    """Close every sink; the first one that could not finish its file raises its ConfigError afterwards."""
    failed: ConfigError | None = None
    for s in sinks:
        try:
            s.close()
        except ConfigError as exc:
            failed = failed or exc
    if failed is not None:
        raise failed


def track_file(
    inp: Input, model: JointModel, out_path: Path | None = None, joint_path: Path | None = None,
    overwrite: bool = False, on_row: Callable[[TrackRow], None] | None = None, angle_filter: str = "none",
    on_warning: Callable[[str], None] | None = None, live: LiveOptions | None = None,
    on_live: Callable[[list[FrameSink]], None] | None = None, on_message: Callable[[str], None] | None = None,
    keep_rows: bool = True,
) -> list[TrackRow]:
    """'jointvision track': the angle of every frame of the input, to a CSV when ``out_path`` is given (and
    returned unless ``keep_rows`` is off: a live session of hours would keep them all in memory);
    ``on_warning`` hears of a hinge axis that looks off (once). ``live``: the web view, streams and logs
    (``LiveOptions``); ``on_live`` gets the opened sinks before the first frame, ``on_message`` hears what
    they report while tracking goes on (a client that left, a port in use, the page's buttons)."""
    make_filter(angle_filter)  # a wrong name stops before any work
    outputs = Outputs(inp.files + [joint_path], overwrite)
    if out_path is not None:
        outputs.add(out_path)
    if live is not None:
        live.check_outputs(outputs)
    outputs.check()
    extra = ["true_angle_deg"] if inp.is_sim else []
    tracker = Tracker(model, inp.camera)
    if live is None or not live.any:
        return run_track(inp.source, tracker, out_path, extra, on_row, keep_rows, angle_filter=angle_filter,
                         on_warning=on_warning)
    say = on_message or (lambda _m: None)
    actions = LiveActions(live.record_dir, say) if live.serve else None
    try:
        sinks = open_live_sinks(live, inp.camera, lambda: tracker.model, actions, say)
    except BaseException:
        inp.source.close()
        raise
    if on_live is not None:
        on_live(sinks)
    return run_track(inp.source, tracker, out_path, extra, on_row, keep_rows, angle_filter=angle_filter,
                     on_warning=on_warning, sinks=sinks, actions=actions)


def load_chain_file(path: Path) -> ChainModel:
    """The chain file and its joints' files, every joint's ids checked against the dictionary."""
    from jointvision.markers.dictionary import load_dictionary

    chain = load_chain(path)
    d = load_dictionary(chain.joints[0].dictionary)
    for name, joint in zip(chain.names, chain.joints, strict=True):
        joint.check_ids(d, name)
    return chain


def track_chain_file(
    inp: Input, chain: ChainModel, out_path: Path | None = None, chain_path: Path | None = None,
    overwrite: bool = False, on_rows: Callable[[list[TrackRow]], None] | None = None, angle_filter: str = "none",
) -> int:
    """'jointvision track --chain': every joint's angle in every frame, to a CSV with a column group per joint
    (``ChainCsvSink``) written as it goes; ``on_rows`` gets each frame's rows. Returns the number of frames."""
    make_filter(angle_filter)
    outputs = Outputs(inp.files + [chain_path], overwrite)
    if out_path is not None:
        outputs.add(out_path)
    outputs.check()
    filters = None
    if angle_filter != "none":
        filters = [make_filter(angle_filter) for _ in chain.joints]
    extra = ([*FILTER_COLUMNS] if filters else []) + (["true_angle_deg"] if inp.is_sim else [])
    sink = None if out_path is None else ChainCsvSink(out_path, list(chain.names), extra)
    n = 0
    try:
        for _, _, rows in track_chain(FirstFrameChecked(inp.source, inp.camera), ChainTracker(chain, inp.camera),
                                      angle_filters=filters):  # type: ignore[arg-type]
            if sink is not None:
                sink.write(rows)
            if on_rows is not None:
                on_rows(rows)
            n += 1
    finally:
        inp.source.close()
        if sink is not None:
            sink.close()
    return n


# ----------------------------------------------------------------------------------------- live outputs
@dataclass
class LiveOptions:
    """The live outputs of 'track' (``jointvision.live``): the web view (``serve`` on ``host``:``port``, its
    recordings and zeros in ``record_dir``), ZeroMQ (``publish``: an endpoint) and UDP (``udp``: HOST:PORT)
    streams, an MCAP log and a ROS 2 bag. ``joint_name`` names the joint in the JointState messages."""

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

    @property
    def any(self) -> bool:
        return bool(self.serve or self.publish or self.udp or self.mcap or self.rosbag)

    def check_outputs(self, outputs: Outputs) -> None:
        """Add the files to ``outputs`` and check what ``Outputs`` cannot (a bag is a folder)."""
        from jointvision.live.logs import bag_is_replaceable

        if self.mcap is not None:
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


def open_live_sinks(live: LiveOptions, camera: CameraModel, model_of: Callable[[], JointModel],
                    actions: LiveActions | None, say: Callable[[str], None]) -> list[FrameSink]:
    """The sinks ``live`` asks for, streams first; ConfigError (and none left open) when one cannot be opened
    (a missing extra, a bad address); an address in use is a message and the others go on."""
    from jointvision.live.messages import WallClock

    clock = WallClock()
    sinks: list[FrameSink] = []
    try:
        if live.publish:
            from jointvision.live.publish import ZmqPublisher

            sinks.append(ZmqPublisher(live.publish, live.joint_name, say, clock))
        if live.udp:
            from jointvision.live.publish import UdpPublisher

            sinks.append(UdpPublisher(live.udp, live.joint_name, say, clock))
        if live.mcap is not None:
            from jointvision.live.logs import McapSink

            sinks.append(McapSink(live.mcap, camera, model_of(), live.joint_name, clock))
        if live.rosbag is not None:
            from jointvision.live.logs import RosbagSink

            sinks.append(RosbagSink(live.rosbag, live.joint_name, live.overwrite, clock))
        if live.serve:
            from jointvision.live.web import LiveView

            sinks.append(LiveView(camera, model_of, live.host, live.port, actions, say))
    except BaseException:
        close_sinks(sinks)
        raise
    return sinks


#: frames the live view's zero button measures the zero on (the joint held at 0 deg)
LIVE_ZERO_FRAMES = 15


def _unique(folder: Path, stem: str, suffix: str) -> Path:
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
      ``record_dir`` (a new name: nothing is replaced).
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
        return self._tell(f"recording the zero from the next {self.zero_frames} frames: hold the joint at 0 deg")

    def set_recording(self, on: bool) -> str:
        with self._lock:
            self._want_record = on
        return "recording starts" if on else "recording stops"

    def state(self) -> dict:
        return {"recording": str(self._recording) if self._recording else None, "rows_recorded": self._recorded,
                "zeroing": self.zeroing, "message": self.message}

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
            path = _unique(self.record_dir, f"track_{self.stamp()}", ".csv")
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
        tracker.set_model(model)
        path = _unique(self.record_dir, f"joint_zero_{self.stamp()}", ".toml")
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


def smooth_file(csv_path: Path, out_path: Path, method: str = "rts", width_s: float = 0.1,
                overwrite: bool = False) -> int:
    """'jointvision smooth': a recording written by 'track' smoothed offline (every frame estimated from the
    frames before and after it); the CSV comes back with ``angle_smoothed_deg`` and ``sigma_smoothed_deg``.
    Returns the number of frames with a smoothed angle."""
    import csv

    from jointvision.files import check_number
    from jointvision.filters import gaussian_smooth, rts_smooth

    if method not in ("rts", "gaussian"):
        raise ConfigError(f"--method must be rts or gaussian, got {method!r}")
    check_number(width_s, "--width-s", lo=0.001, hi=60.0)
    outputs = Outputs([csv_path], overwrite)
    outputs.add(out_path)
    outputs.check()
    rows = read_track_csv(csv_path)
    raw = "angle_raw_deg" if "angle_raw_deg" in rows[0] else "angle_deg"

    def col(name: str) -> np.ndarray:
        vals = []
        for r in rows:
            try:
                vals.append(float(r.get(name) or "nan"))
            except ValueError:
                vals.append(math.nan)
        return np.array(vals)

    t = col("t_s")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ConfigError(f"{csv_path}: column t_s must hold increasing time stamps")
    fn = rts_smooth if method == "rts" else gaussian_smooth
    res = fn(t, col(raw), col("sigma_deg")) if method == "rts" else fn(t, col(raw), col("sigma_deg"), width_s)
    fields = list(rows[0]) + [c for c in ("angle_smoothed_deg", "sigma_smoothed_deg") if c not in rows[0]]

    def write(p: Path) -> None:
        with p.open("w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=fields, lineterminator="\n")
            w.writeheader()
            for r, a, sg in zip(rows, res.angle_deg, res.sigma_deg, strict=True):
                w.writerow({**r, "angle_smoothed_deg": "" if not math.isfinite(a) else f"{a:.6g}",
                            "sigma_smoothed_deg": "" if not math.isfinite(sg) else f"{sg:.6g}"})

    atomic_write(out_path, write)
    return int(np.isfinite(res.angle_deg).sum())


def read_track_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV written by 'track' (ConfigError when it is not one)."""
    import csv

    if not Path(path).is_file():
        raise ConfigError(f"track CSV {path} does not exist")
    try:
        with Path(path).open(newline="", encoding="utf-8", errors="replace") as fh:
            rows = list(csv.DictReader(fh))
    except csv.Error as exc:
        raise ConfigError(f"{path}: not a readable CSV ({exc})") from None
    if not rows or not {"t_s", "angle_deg", "sigma_deg"} <= set(rows[0]):
        raise ConfigError(f"{path}: not a CSV written by 'jointvision track' (needs t_s, angle_deg, sigma_deg)")
    return rows


@dataclass(frozen=True)
class PlanView:
    """The camera's view of the joint as ``sim.render.look_at`` takes it (mm, deg)."""

    distance_mm: float = 120.0
    oblique_deg: float = 22.0
    azimuth_deg: float = 30.0
    roll_deg: float = 0.0


@dataclass
class PlanResult:
    plan: Any  # joint.plan.Plan
    camera_note: str  # which camera was used
    geometry: Any  # sim.render.InstrumentGeometry
    notes: list[str]
    csv_path: Path | None
    plot_path: Path | None


#: most angles a plan evaluates
MAX_PLAN_ANGLES = 100_000


def _plan_angles(model: JointModel, from_deg: float | None, to_deg: float | None, step_deg: float) -> np.ndarray:
    from jointvision.files import check_number

    lo = max(model.limits_deg[0], -60.0) if from_deg is None else check_number(from_deg, "--from-deg", lo=-180, hi=180)
    hi = min(model.limits_deg[1], 60.0) if to_deg is None else check_number(to_deg, "--to-deg", lo=-180, hi=180)
    step = check_number(step_deg, "--step-deg", lo=0.0, lo_open=True, hi=360.0)
    if not lo < hi:
        raise ConfigError(f"the angle range must be increasing: --from-deg {lo:g} --to-deg {hi:g}")
    if (hi - lo) / step > MAX_PLAN_ANGLES:
        raise ConfigError(f"--step-deg {step:g} gives more than {MAX_PLAN_ANGLES} angles: take a larger step")
    return np.arange(lo, hi + 1e-9 * step, step)


def plan_setup(
    camera_path: Path | None = None, joint_path: Path | None = None, axis: str | None = None,
    marker_mm: float | None = None, spacing_mm: float | None = None,
    hinge_mm: tuple[float, float, float] | None = None, view: PlanView | None = None,
    corner_sigma_px: float = 0.05, from_deg: float | None = None, to_deg: float | None = None,
    step_deg: float = 1.0, warn_deg: float | None = None, csv_path: Path | None = None,
    plot_path: Path | None = None, overwrite: bool = False,
) -> PlanResult:
    """'jointvision plan': the angle's predicted 1-sigma over the joint's range for a camera (default the
    simulator's), the joint file's markers and axis and the instrument's geometry (the markers ``spacing_mm``
    apart at rest, the hinge through ``hinge_mm``; the joint file's calibrated hinge where it has one) seen
    from ``view``, with ``corner_sigma_px`` of corner noise; the table to ``csv_path`` and its plot to
    ``plot_path`` (both optional)."""
    from dataclasses import replace

    from jointvision.files import check_number
    from jointvision.joint.plan import plan_angles, plot_plan
    from jointvision.sim.render import InstrumentGeometry, look_at
    from jointvision.sim.scenes import sim_camera

    outputs = Outputs([camera_path, joint_path], overwrite)
    for p in (csv_path, plot_path):
        if p is not None:
            outputs.add(p)
    if plot_path is not None and Path(plot_path).suffix.lower() not in (".png", ".pdf", ".svg"):
        raise ConfigError(f"--plot {plot_path}: give a .png, .pdf or .svg file")
    if csv_path is not None and plot_path is not None and Path(csv_path) == Path(plot_path):
        raise ConfigError("--out and --plot name the same file")
    outputs.check()
    view = view or PlanView()
    check_number(view.distance_mm, "--distance-mm", lo=1.0, hi=100_000.0)
    check_number(view.oblique_deg, "--oblique-deg", lo=0.0, hi=89.0)
    check_number(view.azimuth_deg, "--azimuth-deg", lo=-360.0, hi=360.0)
    check_number(view.roll_deg, "--roll-deg", lo=-360.0, hi=360.0)
    check_number(corner_sigma_px, "--corner-sigma-px", lo=0.0, lo_open=True, hi=10.0)
    if warn_deg is not None:
        check_number(warn_deg, "--warn-deg", lo=0.0, lo_open=True, hi=180.0)
    model, notes = load_model(joint_path, axis=axis, marker_mm=marker_mm)
    if camera_path is not None:
        camera = load_camera(camera_path)
        notes += [f"{camera_path}: {w}" for w in check_camera(camera)]
        camera_note = f"camera {camera_path}"
    else:
        camera = sim_camera()
        camera_note = "camera: the simulator's (sim.scenes.sim_camera, 640x480, fx 748 px); give --camera for yours"
    if camera.width == 0:
        raise ConfigError(f"{camera_path}: the camera file does not give the image size (image_width, image_height)")
    angles = _plan_angles(model, from_deg, to_deg, step_deg)
    default = InstrumentGeometry()
    if spacing_mm is None:
        spacing_mm = (float(np.linalg.norm(model.rest_offset_mm)) if model.rest_offset_mm is not None
                      else default.spacing_mm)
    check_number(spacing_mm, "--spacing-mm", lo=0.0, lo_open=True, hi=10_000.0)
    for v in hinge_mm or ():
        check_number(v, "--hinge-mm", lo=-10_000.0, hi=10_000.0)
    if model.has_hinge:
        if hinge_mm is not None:
            notes.append(f"{joint_path} has the calibrated hinge point: --hinge-mm is not used")
        hinge = model.hinge_point_mm
    else:
        # the simulator's: midway between the markers, as far below their plane
        hinge = (spacing_mm / 2, *default.hinge_point_mm[1:]) if hinge_mm is None else tuple(hinge_mm)
    if spacing_mm <= model.marker_mm:
        raise ConfigError(f"--spacing-mm {spacing_mm:g} must exceed the marker side ({model.marker_mm:g} mm): the "
                          "markers would overlap")
    geometry = replace(default, marker_mm=model.marker_mm, platform_mm=model.marker_mm + 2 * model.marker_mm
                       * model.platform_margin, spacing_mm=float(spacing_mm), hinge_axis=tuple(model.angle_axis),
                       hinge_point_mm=tuple(float(v) for v in hinge), mount_error_deg=model.zero_rotvec_deg,
                       proximal_id=model.proximal_id, distal_id=model.distal_id)
    cam_T_prox = look_at(view.distance_mm, view.oblique_deg, view.azimuth_deg, view.roll_deg,
                         (geometry.spacing_mm / 2, 0.0, 0.0))
    plan = plan_angles(camera, model, geometry, cam_T_prox, angles, corner_sigma_px, warn_deg)
    if not any(r.visible for r in plan.rows):
        mid = plan.rows[len(plan.rows) // 2]
        raise ConfigError(f"no angle of {angles[0]:g}..{angles[-1]:g} deg shows both markers from this view (at "
                          f"{mid.angle_deg:g} deg: {mid.warning}): change the view")
    if csv_path is not None:
        import csv

        from jointvision.joint.plan import COLUMNS

        def write(p: Path) -> None:
            with p.open("w", newline="", encoding="utf-8") as fh:
                w = csv.DictWriter(fh, fieldnames=COLUMNS, lineterminator="\n")
                w.writeheader()
                for r in plan.rows:
                    w.writerow(r.csv_row())

        atomic_write(csv_path, write)
    if plot_path is not None:
        title = (f"{camera_path.name if camera_path is not None else 'simulated camera'}, {view.distance_mm:g} mm, "
                 f"oblique {view.oblique_deg:g} deg, azimuth {view.azimuth_deg:g} deg, corner noise "
                 f"{corner_sigma_px:g} px")
        atomic_write(plot_path, lambda p: plot_plan(plan, str(p), title))
    return PlanResult(plan, camera_note, geometry, notes, csv_path, plot_path)


DEMO_STAMP = ".jointvision-demo"


def _claim_folder(folder: Path, stamp: str, names: Sequence[str], overwrite: bool = False) -> None:
    """A folder a command fills with its own files: refused when it holds any of ``names`` that this command
    did not write (no ``stamp`` file in it) unless ``overwrite``; the stamp is left for the next run."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot write the folder {folder}: {exc.strerror}") from None
    if not folder.is_dir():
        raise ConfigError(f"{folder} is not a folder")
    if not (folder / stamp).exists() and not overwrite:
        taken = [n for n in names if (folder / n).exists()]
        if taken:
            raise ConfigError(f"{folder} holds {', '.join(taken)} not written by this command: give another folder "
                              "or --overwrite")
    write_text_atomic(folder / stamp, "written by jointvision; its files here may be replaced by the next run\n")


@dataclass
class DemoResult:
    joint_path: Path
    csv_path: Path
    plot_path: Path
    calibration: JointCalibration
    rows: list[TrackRow]


def demo(
    out_dir: Path, axis: str = "y", duration_s: float = 4.0, scene: str = "near", seed: int = 0,
    on_row: Callable[[TrackRow], None] | None = None,
) -> DemoResult:
    """The main job on the simulated instrument: zero with the joint locked at 0 deg, the hinge from a sweep
    (kept only where the pin model fits), a smooth motion tracked with each marker hidden for a moment, the
    CSV and a plot of measured against true angle. ``out_dir`` is the demo's own folder (it may be reused)."""
    from jointvision.validation.report import plot_tracking

    model, _ = JointModel().with_overrides(axis=axis)
    ax = sim_axis(model)
    _claim_folder(out_dir, DEMO_STAMP, ["joint.toml", "angles.csv", "angles.png"])
    zsrc = SimSource(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=15), ax, scene, seed)
    hsrc = SimSource(Motion(kind="sweep", amplitude_deg=40.0, step_deg=10.0, frames_per_angle=2), ax, scene,
                     seed + 2)
    cal = calibrate_joint(model, zsrc.camera, zsrc, hsrc)
    joint_path = out_dir / "joint.toml"
    save_joint(cal.model, joint_path)
    # the proximal marker is hidden for 0.5 s (its last pose is held), then the distal marker for 0.3 s (no
    # angle: those rows are flagged)
    t_hide = duration_s * 0.4
    hide = {model.proximal_id: (t_hide, t_hide + 0.5), model.distal_id: (t_hide + 1.0, t_hide + 1.3)}
    src = SimSource(Motion(kind="smooth", duration_s=duration_s), ax, scene, seed + 1, hide)
    csv_path = out_dir / "angles.csv"
    rows = run_track(src, Tracker(cal.model, src.camera), csv_path, ["true_angle_deg"], on_row)
    plot_path = out_dir / "angles.png"
    atomic_write(plot_path, lambda p: plot_tracking(rows, p, title=f"simulated instrument, axis {axis}, "
                                                                  f"scene {scene}"))
    return DemoResult(joint_path, csv_path, plot_path, cal, rows)


# ----------------------------------------------------------------------------------------------- camera
def board_spec_from_options(board: Path | None, chessboard: str | None, square_mm: float | None) -> BoardSpec:
    """The board of 'calibrate': a board file, or a chessboard given by its inner corners and square size."""
    from jointvision.camera.board import load_board_spec

    if board is not None and chessboard is not None:
        raise ConfigError("give either --board or --chessboard, not both")
    if chessboard is not None:
        try:
            nx, ny = (int(v) for v in chessboard.lower().split("x"))
        except ValueError:
            raise ConfigError(f"--chessboard wants inner corners as COLSxROWS, e.g. 9x6, not {chessboard!r}") from None
        if square_mm is None:
            raise ConfigError("--chessboard needs --square-mm (the side of one square)")
        return BoardSpec(kind="chessboard", squares_x=nx, squares_y=ny, square_mm=square_mm)
    if board is None:
        raise ConfigError("give the board: --board board.toml (from 'jointvision board') or --chessboard 9x6")
    if square_mm is not None:
        raise ConfigError("--square-mm is for --chessboard; a board file holds its own sizes")
    return load_board_spec(board)


@dataclass
class CameraCalibration:
    result: CalibrationResult
    report: str
    written: list[Path]


def camera_output_paths(out_path: Path, ros: bool) -> dict[str, Path]:
    """The files 'calibrate' writes beside ``out_path``: the camera, optionally ROS, the report, coverage."""
    check_camera_path(out_path)
    stem = out_path.with_suffix("")
    paths = {"camera": out_path, "report": Path(f"{stem}_report.txt"), "coverage": Path(f"{stem}_coverage.png")}
    if ros:
        paths["ros"] = Path(f"{stem}_ros.yaml")
    return paths


def calibrate_camera(
    source_spec: str, spec: BoardSpec, out_path: Path, board_path: Path | None = None, ros: bool = False,
    views: int = 25, frames: int | None = None, overwrite: bool = False,
    on_view: Callable[[int, int | None, list[View], tuple[int, int]], None] | None = None,
) -> CameraCalibration:
    """'jointvision calibrate': board views from an image folder or glob (every image), a video or a live camera
    (only views that add information, until ``views``; Ctrl-C ends a live session and calibrates with the
    views taken), the camera solved with outlier rejection, and its files written."""
    paths = camera_output_paths(Path(out_path), ros)
    src: FrameSource = open_source(source_spec)
    inputs: list[Path | None] = [board_path]
    if isinstance(src, ImageFiles):
        inputs += src.paths
    elif not isinstance(src, CameraCapture):
        inputs.append(Path(source_spec))
    outputs = Outputs(inputs, overwrite)
    for p in paths.values():
        outputs.add(p)
    try:
        outputs.check()
    except ConfigError:
        src.close()
        raise
    if frames is not None:
        src = FirstFrames(src, frames)
    select = not isinstance(src, ImageFiles)
    total = _count(src)
    state: dict[str, Any] = {"views": [], "size": None}

    def stream() -> Iterator[tuple[np.ndarray | None, str]]:
        for f in src:
            if f.image is None and f.error.startswith("camera"):
                break
            yield f.image, (Path(f.file).name if f.file else f"frame {f.index}")
            if select and len(state["views"]) >= views:
                break

    def seen(n: int, found: list[View], size: tuple[int, int], _kept: bool) -> None:
        state["views"], state["size"] = found, size
        if on_view is not None:
            on_view(n, total, found, size)

    try:
        found, size = collect_views(stream(), spec, select=select, on_view=seen)
    except KeyboardInterrupt:  # a live session ended by hand: calibrate with the views taken
        found, size = state["views"], state["size"]
        if size is None:
            raise
    finally:
        src.close()
    res = calibrate_views(found, size)
    report = res.report(spec)
    write_opencv_yaml(res.camera, paths["camera"])
    if ros:
        write_ros_yaml(res.camera, paths["ros"])
    write_text_atomic(paths["report"], report + "\n")
    atomic_write(paths["coverage"], lambda p: plot_coverage(res, p))
    return CameraCalibration(res, report, list(paths.values()))


def _file_name(path: Path) -> None:
    if Path(path).name in ("", ".", "..") or str(path).endswith("/"):
        raise ConfigError(f"output {str(path)!r} is not a file name: give a file, e.g. --out board.pdf")


def board_files(spec: BoardSpec, out_path: Path, page: str = "A4", dpi: int = 300,
                overwrite: bool = False) -> list[Path]:
    """'jointvision board': the board as vector PDF (exact mm, scale bar, parameters), SVG, PNG at ``dpi`` and
    the board file (TOML) that 'calibrate --board' reads."""
    from jointvision.printing.layout import Drawing, board_page, charuco_rects
    from jointvision.printing.pdf import write_pdf
    from jointvision.printing.raster import write_png
    from jointvision.printing.svg import svg_string

    _file_name(out_path)
    stem = out_path.with_suffix("")
    paths = [out_path.with_suffix(".pdf"), Path(f"{stem}.svg"), Path(f"{stem}.png"), Path(f"{stem}.toml")]
    outputs = Outputs(_existing_files([spec.dictionary]), overwrite)
    for p in paths:
        outputs.add(p)
    outputs.check()
    drawing = board_page(spec, page)
    image = Drawing(spec.squares_x * spec.square_mm, spec.squares_y * spec.square_mm, charuco_rects(spec)).render(dpi)
    write_pdf(paths[0], [drawing])
    write_text_atomic(paths[1], svg_string(drawing))
    atomic_write(paths[2], lambda p: write_png(p, image, dpi))
    save_board_spec(spec, paths[3])
    return paths


def marker_files(dictionary: str, ids: Sequence[int], marker_mm: float, platform_mm: float, out_path: Path,
                 page: str = "A4", dpi: int = 600, overwrite: bool = False) -> tuple[list[Path], int]:
    """'jointvision markers': sheets of markers at exact scale (PDF) and one PNG per marker; returns
    (paths, pages)."""
    from jointvision.markers.dictionary import load_dictionary
    from jointvision.printing.layout import marker_png, marker_sheet
    from jointvision.printing.pdf import write_pdf
    from jointvision.printing.raster import write_png

    d = load_dictionary(dictionary)
    for i in ids:
        d.check_id(i)
    _file_name(out_path)
    pdf = out_path.with_suffix(".pdf")
    pngs = {i: Path(f"{out_path.with_suffix('')}_id{i}.png") for i in ids}
    outputs = Outputs(_existing_files([dictionary]), overwrite)
    for p in [pdf, *pngs.values()]:
        outputs.add(p)
    outputs.check()
    pages = marker_sheet(d.dictionary, d.spec, list(ids), marker_mm, platform_mm, page)
    images = {i: marker_png(d.dictionary, i, marker_mm, platform_mm, dpi) for i in ids}
    write_pdf(pdf, pages)
    for i, img in images.items():
        atomic_write(pngs[i], lambda p, img=img: write_png(p, img, dpi))
    return [pdf, *pngs.values()], len(pages)


# -------------------------------------------------------------------------------------------- validation
def _write_report(out_dir: Path, title: str, sections: list, tables: dict[str, list], pdf: bool) -> list[Path]:
    from jointvision.validation.report import write_html_report, write_pdf_report, write_tables_csv

    written = []
    for name, rows in tables.items():
        path = out_dir / f"{name}.csv"
        atomic_write(path, lambda p, rows=rows: write_tables_csv(rows, p))
        written.append(path)
    atomic_write(out_dir / "report.html", lambda p: write_html_report(p, title, sections))
    written.append(out_dir / "report.html")
    if pdf:
        atomic_write(out_dir / "report.pdf", lambda p: write_pdf_report(p, title, sections))
        written.append(out_dir / "report.pdf")
    return written


def _report_outputs(out_dir: Path, names: Iterable[str], inputs: Iterable[Path | None], overwrite: bool) -> None:
    outputs = Outputs(inputs, overwrite)
    for n in names:
        outputs.add(out_dir / n)
    outputs.check()


def _fit_rows(fits_by_reference: dict[str, dict]) -> list[dict[str, object]]:
    return [{"reference": ref, "motor": m, "direction": d, "slope_deg_per_mm": f.slope, "intercept_deg": f.intercept,
             "slope_se_deg_per_mm": f.slope_se, "intercept_se_deg": f.intercept_se, "r2": f.r2,
             "residual_se_deg": f.residual_se, "n": f.n}
            for ref, fits in fits_by_reference.items() for (m, d), f in sorted(fits.items())]


def discrete_report(
    protocol: Path, vision: Path, out_dir: Path, em: Path | None = None, em_tools: tuple[str, str] = ("1", "2"),
    em_axis: np.ndarray | None = None, tendon: Path | None = None, svg_dir: Path | None = None, gold: str = "em",
    pdf: bool = False, overwrite: bool = False, readings_per_hold: int | None = None, lines: Path | None = None,
    inputs: Sequence[Path] = (),
) -> Any:
    """'jointvision analyze discrete': every method against the gold standard (the zero hold left out), the
    precision of each hold and the hysteresis between visits of one angle, the calibrated model fitted to the
    gold standard (``calibrated.toml``) and to each reference, the report and its tables."""
    from jointvision.tendon.fit import save_calibrated
    from jointvision.tendon.model import load_tendon_joint
    from jointvision.validation.experiments import analyze_discrete, calibrated_model, plot_discrete

    names = ["errors.csv", "steps.csv", "precision.csv", "hysteresis.csv", "readings.csv", "calibrated_fits.csv",
             "report.html", "calibrated.toml"] + (["report.pdf"] if pdf else [])
    _report_outputs(out_dir, names, [protocol, vision, em, tendon, lines, *inputs], overwrite)
    model = load_tendon_joint(tendon) if tendon is not None else None
    res = analyze_discrete(protocol, vision, em, em_tools, em_axis, model, svg_dir, gold, readings_per_hold, lines)
    fits = _fit_rows({**({} if gold in res.fits_by_reference else {gold: res.fits}), **res.fits_by_reference})
    notes = [f"<p>warning: {n}</p>" for n in res.notes]
    sections = [
        (f"Errors against the gold standard ({gold}); the zero hold (the EM's reference) left out",
         [*notes, res.errors]),
        ("Per step", [res.steps]),
        ("Precision: the spread of the vision readings within each hold", [res.precision]),
        ("Hysteresis: the difference between visits of one target angle", [res.hysteresis]),
        ("Calibrated model: joint angle = slope * dL + intercept (dL = r (servo - taut) of the pulling motor)",
         [fits]),
        ("Plots", plot_discrete(res)),
    ]
    _write_report(out_dir, "Discretized angle measurements", sections,
                  {"errors": res.errors, "steps": res.steps, "precision": res.precision,
                   "hysteresis": res.hysteresis, "readings": res.readings, "calibrated_fits": fits}, pdf)
    if res.fits:
        save_calibrated(calibrated_model(res), out_dir / "calibrated.toml")
    return res


def continuous_report(
    vision: Path, em: Path, out_dir: Path, em_tools: tuple[str, str] = ("1", "2"), em_axis: np.ndarray | None = None,
    zero_s: float = 0.5, max_lag_s: float = 3.0, pdf: bool = False, overwrite: bool = False,
    inputs: Sequence[Path] = (), zero_window_s: tuple[float, float] | None = None,
) -> Any:
    """'jointvision analyze continuous': vision and EM on one time base, the lag (refused when it cannot be
    trusted), the errors as recorded and after alignment, at rest and in motion, the report."""
    from jointvision.files import check_number
    from jointvision.validation.experiments import analyze_continuous, plot_continuous

    check_number(zero_s, "--zero-s", lo=0.0, lo_open=True, hi=3600.0)
    check_number(max_lag_s, "--max-lag-s", lo=0.0, lo_open=True, hi=600.0)
    names = ["lag.csv", "errors.csv", "report.html"] + (["report.pdf"] if pdf else [])
    _report_outputs(out_dir, names, [vision, em, *inputs], overwrite)
    res = analyze_continuous(vision, em, em_tools, em_axis, zero_s, max_lag_s, zero_window_s=zero_window_s)
    summary = [{"lag_s": res.lag_s, "correlation": res.correlation, "em_sign": res.sign,
                "second_lag_s": res.second_lag_s, "second_correlation": res.second_correlation}]
    stats = [{"alignment": "as recorded", **res.stats_raw}, {"alignment": "after the lag", **res.stats_aligned}]
    for name, st in (("after the lag, at rest", res.stats_rest), ("after the lag, in motion", res.stats_motion)):
        if st is not None:
            stats.append({"alignment": name, **st})
    notes = [f"<p>warning: {n}</p>" for n in res.notes]
    _write_report(out_dir, "Continuous tracking against the EM sensor",
                  [("Lag of the EM signal behind vision", [*notes, summary]), ("Errors (vision - EM)", [stats]),
                   ("Overlay", [plot_continuous(res)])], {"lag": summary, "errors": stats}, pdf)
    return res


def experiment(kind: str, out_dir: Path, opts: LabOptions, settings: Any = None, overwrite: bool = False) -> Any:
    """'jointvision experiment discrete|continuous': the run into the session folder ``out_dir`` (see
    ``experiments``); its files are checked before any device is opened."""
    from jointvision.lab.experiment import (
        ContinuousSettings,
        DiscreteSettings,
        run_continuous,
        run_discrete,
        session_outputs,
    )

    if kind not in ("discrete", "continuous"):
        raise ConfigError(f"the experiment is discrete or continuous, not {kind!r}")
    inputs = [opts.camera, opts.joint, opts.tendon, opts.calibrated, opts.servos]
    session_outputs(out_dir, inputs, overwrite, ("joint.toml", "tendon.toml") if opts.sim else ())
    rig = sim_rig(out_dir, opts) if opts.sim else lab_rig(opts)
    if kind == "discrete":
        return run_discrete(rig, out_dir, settings or DiscreteSettings())
    return run_continuous(rig, out_dir, settings or ContinuousSettings())


def control(out_dir: Path, plan: Any, opts: LabOptions, settings: Any = None, overwrite: bool = False,
            report: bool = True, live: LiveOptions | None = None,
            on_live: Callable[[list[FrameSink]], None] | None = None,
            on_message: Callable[[str], None] | None = None) -> Any:
    """'jointvision control': the joint driven along ``plan`` (``control.Plan``) in closed loop (or open loop)
    into the session folder ``out_dir`` (the lab runs' files and ``control.csv``), then the report in
    ``out_dir/report``: step-response metrics and plots. ``--sim`` uses ``CONTROL_SIM_PLANT`` unless
    ``opts.sim_plant`` says otherwise. ``live``: the web view and the streams, as for 'track' (the page's
    zero and record buttons are not offered: the session folder records the run)."""
    from dataclasses import replace as _replace

    from jointvision.lab.controller import ControlSettings, run_control
    from jointvision.lab.experiment import session_outputs

    settings = settings or ControlSettings()
    inputs = [opts.camera, opts.joint, opts.tendon, opts.calibrated, opts.servos]
    extra = ("control.csv", "joint.toml", "tendon.toml") if opts.sim else ("control.csv",)
    report_names = ("report/report.html", "report/steps.csv") if report else ()
    session_outputs(out_dir, inputs, overwrite, (*extra, *report_names))
    if live is not None and live.any:
        live_outputs = Outputs([p for p in inputs if p is not None], overwrite)
        live.check_outputs(live_outputs)
        live_outputs.check()
    if opts.sim:
        opts = _replace(opts, sim_plant={**CONTROL_SIM_PLANT, **opts.sim_plant})
    rig = sim_rig(out_dir, opts) if opts.sim else lab_rig(opts)
    if live is not None and live.any:
        try:
            rig.sinks = open_live_sinks(live, rig.camera, lambda: rig.joint, None, on_message or (lambda _m: None))
        except BaseException:
            for close in (rig.servos.close, rig.close):
                close()
            raise
        if on_live is not None:
            on_live(rig.sinks)
    lo, hi = rig.joint.limits_deg
    lim = rig.derived.limit_deg
    settings = _replace(settings, joint_limits_deg=(max(lo, -lim, settings.joint_limits_deg[0]),
                                                    min(hi, lim, settings.joint_limits_deg[1])))
    res = run_control(rig, out_dir, plan, settings)
    if report:
        res.metrics = control_report(out_dir, plan)
    return res


def control_report(session: Path, plan: Any) -> Any:
    """The report of a control session: the step-response metrics of each held step (against the true angle on
    the simulator, the filtered vision angle otherwise) in ``report/steps.csv`` and ``report/report.html`` with
    the plots."""
    from jointvision.validation.control import plot_control, read_control_csv, step_metrics
    from jointvision.validation.report import figure_png

    cols = read_control_csv(session / "control.csv")
    truth = np.isfinite(cols["true_angle_deg"]).any()
    angle = cols["true_angle_deg"] if truth else cols["angle_deg"]
    t0 = cols["t_s"][0] if len(cols["t_s"]) else 0.0
    steps = [(a + t0, b + t0, target) for a, b, target in plan.steps]
    metrics = step_metrics(cols["t_s"], angle, steps)
    rows = [m.as_row() for m in metrics]
    vision_err = cols["angle_deg"] - cols["true_angle_deg"]
    summary = [{"ticks": len(cols["t_s"]), "held_ticks": int(np.char.startswith(cols["status"].astype(str),
                                                                                 "hold").sum()),
                "measured_against": "true angle (simulator)" if truth else "filtered vision angle",
                "tracking_rms_deg": float(np.sqrt(np.nanmean((angle - cols["target_deg"]) ** 2))),
                "vision_rms_vs_truth_deg": float(np.sqrt(np.nanmean(vision_err ** 2))) if truth else None}]
    fig = plot_control(cols, f"jointvision control: {plan.mode}")
    _write_report(session / "report", "Closed-loop control of the joint",
                  [("Run", [summary]), ("Step response (settling band 0.5 deg)", [rows]),
                   ("Plots", [figure_png(fig)])], {"steps": rows}, False)
    return metrics


def taut(tendon: Path, opts: LabOptions, settings: Any = None) -> Any:
    """'jointvision taut': per motor, the servo angle at which its tendon becomes taut at 0 deg (the servo
    stepped in until the vision angle starts to move), written to the tendon file's ``taut_deg`` (in place,
    atomically; the rest of the file kept)."""
    from dataclasses import replace as _replace

    from jointvision.lab.experiment import TautSettings, run_taut
    from jointvision.tendon.model import load_tendon_joint, save_tendon_joint

    outputs = Outputs([opts.camera, opts.joint, opts.servos])
    outputs.add(tendon, in_place=True)
    outputs.check()
    joint = load_tendon_joint(tendon)
    opts = _replace(opts, tendon=tendon)
    rig = sim_rig(None, opts) if opts.sim else lab_rig(opts)
    rig.derived = joint
    results = run_taut(rig, settings or TautSettings())
    new = {r.motor: r.taut_deg for r in results}
    joint = _replace(joint, motor1=_replace(joint.motor1, taut_deg=round(new[1], 3)),
                     motor2=_replace(joint.motor2, taut_deg=round(new[2], 3)))
    save_tendon_joint(joint, tendon)
    return results


def session_discrete_report(session: Path, out_dir: Path | None = None, pdf: bool = False, overwrite: bool = False,
                            **options: Any) -> Any:
    """'jointvision analyze discrete SESSION/': the discrete report from a session folder (its protocol,
    vision and EM recordings, the tendon model it used, the readings it asked of each hold)."""
    from jointvision.lab.experiment import read_session

    f = read_session(session)
    if f.kind != "discrete":
        raise ConfigError(f"{session} holds a {f.kind} run: use 'analyze {f.kind}'")
    options.setdefault("tendon", f.tendon)
    options.setdefault("readings_per_hold", f.readings)
    return discrete_report(f.protocol, f.vision, out_dir or session / "report", f.em, pdf=pdf, overwrite=overwrite,
                           inputs=[f.session], **options)


def session_continuous_report(session: Path, out_dir: Path | None = None, pdf: bool = False,
                              overwrite: bool = False, **options: Any) -> Any:
    """'jointvision analyze continuous SESSION/': the continuous report from a session folder (the EM zero from
    its first rest hold)."""
    from jointvision.lab.experiment import read_session
    from jointvision.validation.experiments import read_protocol

    f = read_session(session)
    if f.em is None:
        raise ConfigError(f"{session} has no EM recording to compare vision with")
    zero = next((p for p in read_protocol(f.protocol) if p["direction"] == "zero"), None) if f.protocol.is_file() \
        else None
    window = (float(zero["t_start_s"]), float(zero["t_end_s"])) if zero is not None else None
    return continuous_report(f.vision, f.em, out_dir or session / "report", pdf=pdf, overwrite=overwrite,
                             inputs=[f.session, f.protocol], zero_window_s=window, **options)


def simulate_experiment(kind: str, out_dir: Path, overwrite: bool = False, **options: Any) -> Any:
    """'jointvision simulate discrete|continuous': the experiment's files (as a lab records them) in
    ``out_dir``, with the simulated truth beside them."""
    from jointvision.sim import experiment

    names = {"discrete": ["protocol.csv", "vision.csv", "em.csv", "tendon.toml", "truth.csv", "svg"],
             "continuous": ["vision.csv", "em.csv"]}[kind]
    if not overwrite and out_dir.is_dir() and any((out_dir / n).exists() for n in names):
        taken = [n for n in names if (out_dir / n).exists()]
        raise ConfigError(f"{out_dir} holds {', '.join(taken)}: give --overwrite to replace them, or another --out")
    _report_outputs(out_dir, [n for n in names if n != "svg"], (), True)
    if kind == "discrete":
        return experiment.simulate_discrete(out_dir, **options)
    return experiment.simulate_continuous(out_dir, **options)
