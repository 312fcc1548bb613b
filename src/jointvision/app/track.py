"""'track' and 'smooth': the angle of every frame to a CSV (and the live outputs), a chain of joints, a
recording smoothed offline."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError, MeasurementError
from ..files import Outputs, atomic_write, check_number
from ..filters import gaussian_smooth, make_filter, rts_smooth
from ..io.capture import CameraSettings
from ..io.frame import FrameSink, FrameSource
from ..io.sinks import FILTER_COLUMNS, MARKER_SET_COLUMNS, ChainCsvSink, CsvSink, TrackRow
from ..joint.chain import ChainModel, load_chain
from ..joint.model import JointModel, load_model
from ..joint.status import Status
from ..markers.dictionary import load_dictionary
from ..pipeline.track import ChainTracker, FirstFrameChecked, Tracker, track, track_chain
from .inputs import Input, SimOptions, open_input
from .live import LiveActions, LiveOptions, close_sinks, open_live_sinks, session_clock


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
    if inp.kind == "camera" and live is not None and live.camera_latency_ms > 0:
        extra.append("arrival_time_s")  # capture_time_s is the exposure, this the arrival
    tracker = Tracker(model, inp.camera)
    if live is None or not live.any:
        return run_track(inp.source, tracker, out_path, extra, on_row, keep_rows, angle_filter=angle_filter,
                         on_warning=on_warning)
    say = on_message or (lambda _m: None)
    actions = LiveActions(live.record_dir, say) if live.serve else None
    try:
        sinks = open_live_sinks(live, inp.camera, lambda: tracker.model, actions, say,
                                session_clock(inp.kind == "camera"))
    except BaseException:
        inp.source.close()
        raise
    if on_live is not None:
        try:
            on_live(sinks)
        except BaseException:  # a stop signal while they are reported: every log finished all the same
            inp.source.close()
            close_sinks(sinks)
            raise
    return run_track(inp.source, tracker, out_path, extra, on_row, keep_rows, angle_filter=angle_filter,
                     on_warning=on_warning, sinks=sinks, actions=actions)


def load_chain_file(path: Path) -> ChainModel:
    """The chain file and its joints' files, every joint's ids checked against the dictionary."""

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


def smooth_file(csv_path: Path, out_path: Path, method: str = "rts", width_s: float = 0.1,
                overwrite: bool = False) -> int:
    """'jointvision smooth': a recording written by 'track' smoothed offline (every frame estimated from the
    frames before and after it); the CSV comes back with ``angle_smoothed_deg`` and ``sigma_smoothed_deg``.
    Returns the number of frames with a smoothed angle."""
    import csv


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
    angle, sigma = col(raw), col("sigma_deg")
    for name, values, ok in ((raw, angle, np.abs(angle) <= 360.0),
                             ("sigma_deg", sigma, (sigma > 0) & (sigma <= 360.0))):
        bad = np.flatnonzero(~np.isnan(values) & ~ok)
        if bad.size:
            k = int(bad[0])
            what = "an angle within +-360 deg" if name == raw else "a 1-sigma > 0 and <= 360 deg"
            raise ConfigError(f"{csv_path} line {k + 2}: {name} {rows[k][name]} is not {what} "
                              f"({bad.size} row(s) like it)")
    fn = rts_smooth if method == "rts" else gaussian_smooth
    res = fn(t, angle, sigma) if method == "rts" else fn(t, angle, sigma, width_s)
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


# ------------------------------------------------------------------------------------------- 'track' itself
#: the warning of a real source tracked without a joint file
NO_JOINT_NOTE = ("no joint file: the zero offset is taken as 0 (markers glued square); measure it with "
                 "'jointvision zero'")
#: the note of the simulator tracked without a joint file
SIM_JOINT_NOTE = ("no joint file: using the simulated instrument's own zero offset and hinge (known to the "
                  "simulator; a real source needs 'jointvision zero' and 'hinge')")


@dataclass
class TrackCounts:
    """What a track saw, counted row by row (a session of hours keeps no rows): frames, frames with an angle,
    frames that could not be processed (``bad_frame``) and the first of those, frames a live camera (or
    ``--realtime``) delivered while the estimator was busy and that were dropped (``dropped``)."""

    frames: int = 0
    angles: int = 0
    bad: int = 0
    first_bad: TrackRow | None = None
    with_marker: int = 0  # frames in which either marker was found
    dropped: int = 0

    def add(self, row: TrackRow) -> None:
        self.frames += 1
        self.angles += row.has_angle
        status = row.status_raw or row.status
        self.with_marker += status not in (Status.MISSING_BOTH, Status.BAD_FRAME)
        self.dropped += int(row.dropped_frames or 0)
        if row.status == "bad_frame":
            self.bad += 1
            self.first_bad = self.first_bad or row

    @property
    def bad_note(self) -> str:
        """Empty when every frame could be processed."""
        if self.first_bad is None:
            return ""
        return (f"{self.bad} of {self.frames} frames could not be processed (first: frame {self.first_bad.frame}: "
                f"{self.first_bad.error})")


class FrameRate:
    """The frame rate over the last second of rows, by their ready times (frames/s; None before two rows)."""

    def __init__(self) -> None:
        self.times: list[float] = []

    def add(self, row: TrackRow) -> None:
        self.times.append(row.ready_time_s)
        while len(self.times) > 2 and self.times[-1] - self.times[0] > 1.0:
            self.times.pop(0)

    @property
    def fps(self) -> float | None:
        span = self.times[-1] - self.times[0] if len(self.times) > 1 else 0.0
        return (len(self.times) - 1) / span if span > 0 else None


def track_source(
    source: str, joint_path: Path | None = None, camera_path: Path | None = None, out_path: Path | None = None,
    overrides: dict[str, object] | None = None, fps: float | None = None, frames: int | None = None,
    sim: SimOptions | None = None, camera_settings: CameraSettings | None = None, realtime: bool = False,
    angle_filter: str = "none", live: LiveOptions | None = None, overwrite: bool = False,
    on_open: Callable[[Input, list[str]], None] | None = None, on_row: Callable[[TrackRow], None] | None = None,
    on_warning: Callable[[str], None] | None = None, on_live: Callable[[list[FrameSink]], None] | None = None,
    on_message: Callable[[str], None] | None = None,
) -> TrackCounts:
    """'jointvision track SOURCE': the joint file with the command line's ``overrides``, SOURCE opened with its
    camera, every frame tracked (``track_file``) to ``out_path`` and the live outputs. ``on_open`` gets the
    opened input and the warnings found so far (the joint file's, the camera file's, a real source without a
    joint file) before the first frame; returns what was counted."""
    model, notes = load_model(joint_path, **(overrides or {}))
    latency_s = 0.0 if live is None else live.camera_latency_ms * 1e-3
    inp = open_input(source, model, camera_path, fps, sim, frames, camera_settings=camera_settings,
                     realtime=realtime, camera_latency_s=latency_s)
    if latency_s > 0 and inp.kind != "camera":
        notes.append(f"a camera latency ({latency_s * 1e3:g} ms) is for a live camera: {source} is not one, its "
                     "time stamps are kept")
    notes += inp.notes + ([NO_JOINT_NOTE] if joint_path is None and not inp.is_sim else [])
    sim_note = joint_path is None and inp.known_model is not None
    if sim_note:  # said with the first row (on_warning), so that a bad option's error stays the only line
        model = inp.known_model
        if on_warning is None:
            notes.append(SIM_JOINT_NOTE)
    if on_open is not None:
        on_open(inp, notes)
    counts = TrackCounts()

    def row_seen(row: TrackRow) -> None:
        if sim_note and counts.frames == 0 and on_warning is not None:
            on_warning(SIM_JOINT_NOTE)
        counts.add(row)
        if on_row is not None:
            on_row(row)

    track_file(inp, model, out_path, joint_path, overwrite, row_seen, angle_filter, on_warning=on_warning,
               live=live, on_live=on_live, on_message=on_message, keep_rows=False)
    if counts.frames and not counts.with_marker:
        raise MeasurementError(no_marker_message(model, counts, out_path))
    return counts


def no_marker_message(model: JointModel, counts: TrackCounts, out_path: Path | None) -> str:
    """What a track in which no frame showed either marker says (and exits non-zero with)."""
    if counts.bad == counts.frames:
        return f"none of the {counts.frames} frames could be processed (first: {counts.first_bad.error})"
    written = f" ({out_path} has every frame as missing_both)" if out_path is not None else ""
    return (f"no marker {model.proximal_id} or {model.distal_id} of {model.dictionary} was found in any of the "
            f"{counts.frames} frames{written}: are the markers in view, and is {model.dictionary} their dictionary "
            "(--dictionary, or the joint file's)?")


def check_chain_options(**given: object) -> None:
    """With --chain the joints come from the chain file and the rows go to --out: ConfigError naming the options
    given beside it (``given``: option name -> value, None or False when not given)."""
    used = [name for name, value in given.items() if value is not None and value is not False]
    if used:
        raise ConfigError(f"--chain takes its joints from the chain file and writes --out: not with {', '.join(used)}")


def track_chain_source(
    source: str, chain_path: Path, camera_path: Path | None = None, out_path: Path | None = None,
    fps: float | None = None, frames: int | None = None, sim: SimOptions | None = None,
    camera_settings: CameraSettings | None = None, realtime: bool = False, angle_filter: str = "none",
    overwrite: bool = False, on_open: Callable[[Input, ChainModel], None] | None = None,
    on_rows: Callable[[list[TrackRow]], None] | None = None,
) -> tuple[int, dict[str, int]]:
    """'jointvision track SOURCE --chain': every joint's angle in every frame (``track_chain_file``); returns the
    number of frames and, per joint, the frames with an angle."""
    chain = load_chain_file(chain_path)
    inp = open_input(source, chain.joints[0], camera_path, fps, sim, frames, camera_settings=camera_settings,
                     realtime=realtime, chain=chain)
    if on_open is not None:
        on_open(inp, chain)
    angles = dict.fromkeys(chain.names, 0)
    seen = [0]  # frames in which some joint saw a marker

    def rows_seen(rows: list[TrackRow]) -> None:
        for name, r in zip(chain.names, rows, strict=True):
            angles[name] += r.has_angle
        seen[0] += any((r.status_raw or r.status) not in (Status.MISSING_BOTH, Status.BAD_FRAME) for r in rows)
        if on_rows is not None:
            on_rows(rows)

    n = track_chain_file(inp, chain, out_path, chain_path, overwrite, rows_seen, angle_filter)
    if n and not seen[0]:
        ids = ", ".join(map(str, chain.marker_ids))
        written = f" ({out_path} has every frame as missing_both)" if out_path is not None else ""
        raise MeasurementError(f"no marker of the chain ({ids}, {chain.joints[0].dictionary}) was found in any of "
                               f"the {n} frames{written}: are the markers in view, and is that their dictionary?")
    return n, angles
