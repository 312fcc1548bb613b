"""Batch processing: many recordings tracked with one command, on every core or on a Dask cluster, safe to re-run.

``jointvision batch`` reads a manifest (CSV or TOML, one recording per row: ``source, camera, joint``, an optional
``name`` and per-row track options) or takes every video and image folder of a folder with shared settings.
Every row is checked before any work (unknown columns, missing files, bad options end in one line naming the
row). Each recording is tracked by the track workflow (``track_app.track_file``) in one process, so that frame
order and filters are those of ``jointvision track``; recordings run side by side in a local process pool (one
process per core) or as tasks on a Dask distributed cluster.

Each result is written under a temporary name and renamed when complete; beside it a key file holds the
fingerprint of its inputs (the source's files by size and modification time or by content hash, the camera,
joint and dictionary files by content, the options, the package's version) and its summary row. A re-run skips
the recordings whose fingerprint is unchanged and redoes the rest; a batch that is killed loses at most the
recordings in flight. A recording that fails is a row of ``summary.csv`` with its one-line error; the others go
on.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from .. import __version__
from ..camera.io import load_camera
from ..errors import ConfigError, JointVisionError, SourceError
from ..files import Fields, Outputs, atomic_write, check_integer, check_number, give_default_mode, read_toml, shown
from ..filters import FILTERS, make_filter
from ..io.frame import check_fps
from ..io.images import IMAGE_SUFFIXES, ImageFiles, natural_key
from ..joint.model import load_model
from .inputs import open_input
from .track import NO_JOINT_NOTE, track_file

#: progress callback: (recordings finished, recordings in all, a short text)
Progress = Callable[[int, int, str], None]

#: the manifest's columns: the required ones, then the optional ones (per-row track options)
REQUIRED_COLUMNS = ("source", "camera", "joint")
OPTION_COLUMNS = ("dictionary", "proximal_id", "distal_id", "marker_mm", "platform_mm", "axis", "fps", "filter",
                  "frames")
COLUMNS = (*REQUIRED_COLUMNS, "name", *OPTION_COLUMNS)
#: files that folder mode takes as videos (image folders are the sub-folders that hold images)
VIDEO_SUFFIXES = {".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mjpeg", ".mjpg", ".mpg", ".mpeg", ".wmv",
                  ".ts", ".h264", ".h265", ".hevc"}
#: columns of summary.csv
SUMMARY_COLUMNS = ["name", "state", "frames", "frames_measured", "angle_min_deg", "angle_max_deg", "statuses",
                   "fps", "error", "warnings", "source"]
#: columns of a track CSV that depend on timing (they differ between two runs of the same recording)
TIMING_COLUMNS = ("proc_ms", "capture_time_s", "ready_time_s", "latency_ms")
SUMMARY = "summary.csv"
STAMP = ".jointvision-batch"
KEY_SUFFIX = ".key.json"
PART_SUFFIX = ".part"
MAX_NAME = 200


# ------------------------------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class TrackOptions:
    """The options of 'jointvision track' that a manifest row may set (None: the joint file's or the default)."""

    dictionary: str | None = None
    proximal_id: int | None = None
    distal_id: int | None = None
    marker_mm: float | None = None
    platform_mm: float | None = None
    axis: str | None = None
    fps: float | None = None
    filter: str | None = None
    frames: int | None = None

    def over(self, defaults: TrackOptions) -> TrackOptions:
        """These options, with ``defaults`` where they are not set."""
        return TrackOptions(**{f.name: getattr(self, f.name) if getattr(self, f.name) is not None
                               else getattr(defaults, f.name) for f in fields(self)})

    def model_overrides(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("dictionary", "proximal_id", "distal_id", "marker_mm", "platform_mm",
                                               "axis")}

    @property
    def angle_filter(self) -> str:
        return self.filter or "none"


@dataclass(frozen=True)
class Recording:
    """One recording of a batch: its source (a video file, an image folder or a glob), camera and joint files,
    the name of its results and its options; ``where`` names its row for messages."""

    name: str
    source: str
    camera: Path
    joint: Path | None
    options: TrackOptions = field(default_factory=TrackOptions)
    where: str = ""


def _cell_value(column: str, text: str, what: str) -> Any:
    """A manifest cell as the type of its column; ConfigError naming ``what``."""
    if column in ("proximal_id", "distal_id", "frames"):
        try:
            value: Any = int(text)
        except ValueError:
            raise ConfigError(f"{what} must be a whole number, got {shown(text)}") from None
        return _check_option(column, value, what)
    if column in ("marker_mm", "platform_mm", "fps"):
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"{what} must be a number, got {shown(text)}") from None
        return _check_option(column, value, what)
    return _check_option(column, text, what)


def _check_option(column: str, value: Any, what: str) -> Any:
    """The checks of the option's own type and range (the joint model checks the rest when it is loaded)."""
    if column in ("proximal_id", "distal_id"):
        return check_integer(value, what, lo=0)
    if column == "frames":
        return check_integer(value, what, lo=1)
    if column in ("marker_mm", "platform_mm"):
        return check_number(value, what, lo=0.0, lo_open=True, hi=1000.0)
    if column == "fps":
        return check_number(value, what, lo=0.0, lo_open=True, hi=10_000.0)
    if not isinstance(value, str):
        raise ConfigError(f"{what} must be a string, got {shown(value)}")
    if column == "filter":
        if value not in FILTERS:
            raise ConfigError(f"{what} must be one of {', '.join(FILTERS)}, got {shown(value)}")
    return value


def _path_from(base: Path, text: str) -> Path:
    p = Path(text).expanduser()
    return p if p.is_absolute() else base / p


def _source_from(base: Path, text: str) -> str:
    text = text.strip()
    if text.lower() == "sim" or (text.isascii() and text.isdigit()):  # no file: refused by check_recording
        return text
    return str(_path_from(base, text))


def _dictionary_from(base: Path, text: str) -> str:
    """A dictionary name as it is, a dictionary file relative to the manifest's folder."""
    p = _path_from(base, text)
    return str(p) if p.is_file() else text


def _recording(base: Path, values: dict[str, Any], where: str, camera: Path | None, joint: Path | None,
               defaults: TrackOptions) -> Recording:
    """A recording from a manifest row's values (strings for paths and names, typed options); empty paths take
    ``camera`` and ``joint`` (the command line's)."""
    source = (values.get("source") or "").strip()
    if not source:
        raise ConfigError(f"{where}: the source is empty")
    cam_text = (values.get("camera") or "").strip()
    cam = _path_from(base, cam_text) if cam_text else camera
    if cam is None:
        raise ConfigError(f"{where}: the camera is empty (give a camera file in the row or --camera)")
    joint_text = (values.get("joint") or "").strip()
    jnt = _path_from(base, joint_text) if joint_text else joint
    opts = {k: values[k] for k in OPTION_COLUMNS if values.get(k) not in (None, "")}
    if "dictionary" in opts:
        opts["dictionary"] = _dictionary_from(base, opts["dictionary"])
    name = (values.get("name") or "").strip() or default_name(source)
    return Recording(name, _source_from(base, source), cam, jnt, TrackOptions(**opts).over(defaults), where)


def read_manifest(path: Path, camera: Path | None = None, joint: Path | None = None,
                  defaults: TrackOptions | None = None) -> list[Recording]:
    """The recordings of a manifest: CSV (a header row naming the columns) or TOML (``[[recording]]`` tables).
    Paths in it are relative to its folder; ``camera``, ``joint`` and ``defaults`` fill what a row leaves empty.
    ConfigError naming the file and the row for an unknown column or a bad value."""
    path = Path(path)
    defaults = defaults or TrackOptions()
    if not path.is_file():
        raise ConfigError(f"manifest {path} does not exist")
    if path.suffix.lower() == ".toml":
        recs = _read_toml_manifest(path, camera, joint, defaults)
    else:
        recs = _read_csv_manifest(path, camera, joint, defaults)
    if not recs:
        raise ConfigError(f"manifest {path} holds no recording")
    return recs


def _read_csv_manifest(path: Path, camera: Path | None, joint: Path | None,
                       defaults: TrackOptions) -> list[Recording]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (UTF-8)") from None
    except OSError as exc:
        raise ConfigError(f"manifest {path} cannot be read: {exc.strerror}") from None
    try:
        rows = [(n, r) for n, r in enumerate(csv.reader(io.StringIO(text)), start=1)
                if any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    except csv.Error as exc:
        raise ConfigError(f"{path}: not a readable CSV ({exc})") from None
    if not rows:
        raise ConfigError(f"manifest {path} is empty: it needs a header row ({', '.join(REQUIRED_COLUMNS)}, ...)")
    _, header = rows[0]
    names = [h.strip() for h in header]
    for h in names:
        if h not in COLUMNS:
            raise ConfigError(f"{path}: unknown column {shown(h)} (columns: {', '.join(COLUMNS)})")
    dup = [h for h, c in Counter(names).items() if c > 1]
    if dup:
        raise ConfigError(f"{path}: column {shown(dup[0])} appears twice")
    missing = [c for c in REQUIRED_COLUMNS if c not in names]
    if missing:
        raise ConfigError(f"{path}: column {shown(missing[0])} is missing (required: {', '.join(REQUIRED_COLUMNS)})")
    recs = []
    for n, row in rows[1:]:
        where = f"{path}: row {n}"
        if len(row) != len(names):
            raise ConfigError(f"{where} has {len(row)} cells, the header {len(names)} (an empty cell still takes "
                              "its comma)")
        values: dict[str, Any] = {}
        for h, cell in zip(names, row, strict=False):
            cell = cell.strip()
            if cell and h in OPTION_COLUMNS:
                values[h] = _cell_value(h, cell, f"{where}: column '{h}'")
            else:
                values[h] = cell
        recs.append(_recording(path.parent, values, where, camera, joint, defaults))
    return recs


def _read_toml_manifest(path: Path, camera: Path | None, joint: Path | None,
                        defaults: TrackOptions) -> list[Recording]:
    top = Fields(read_toml(path, "manifest"), path)
    for key in top.data:
        if key != "recording":
            raise ConfigError(f"{path}: unknown field {shown(key)} (a manifest holds [[recording]] tables)")
    recs = []
    for i, f in enumerate(top.tables("recording")):
        where = f"{path}: recording {i + 1}"
        values: dict[str, Any] = {}
        for key, value in f.data.items():
            if key not in COLUMNS:
                raise ConfigError(f"{f.name(key)} is not known (fields: {', '.join(COLUMNS)})")
            if key in OPTION_COLUMNS:
                values[key] = _check_option(key, value, f.name(key))
            else:
                values[key] = f.string(key)
        for key in REQUIRED_COLUMNS[:1]:
            if key not in values:
                raise ConfigError(f"{f.name(key)} is missing")
        recs.append(_recording(path.parent, values, where, camera, joint, defaults))
    return recs


def default_name(source: str) -> str:
    """The results' name of a source: a video's stem, a folder's name, a glob's folder."""
    p = Path(source.rstrip("/\\"))
    if any(ch in source for ch in "*?["):
        parent = next((q for q in p.parents if not any(ch in q.name for ch in "*?[")), Path("."))
        return parent.name or "images"
    return p.stem if p.suffix.lower() in VIDEO_SUFFIXES else p.name


def folder_recordings(folder: Path, camera: Path | None, joint: Path | None,
                      defaults: TrackOptions | None = None) -> list[Recording]:
    """Every video file and every folder of images in ``folder`` (natural name order), with shared settings."""

    folder = Path(folder)
    if camera is None:
        raise ConfigError("--camera is required with a folder of recordings (a manifest names one per row)")
    try:
        entries = sorted(folder.iterdir(), key=natural_key)
    except OSError as exc:
        raise ConfigError(f"cannot read the folder {folder}: {exc.strerror}") from None
    recs = []
    for p in entries:
        if p.name.startswith("."):
            continue
        if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES:
            recs.append(Recording(p.stem, str(p), camera, joint, defaults or TrackOptions(), f"recording {p.name}"))
        elif p.is_dir():
            try:
                has_images = any(q.suffix.lower() in IMAGE_SUFFIXES for q in p.iterdir())
            except OSError:
                has_images = False
            if has_images:
                recs.append(Recording(p.name, str(p), camera, joint, defaults or TrackOptions(),
                                      f"recording {p.name}/"))
    if not recs:
        raise ConfigError(f"{folder} holds no video file ({', '.join(sorted(VIDEO_SUFFIXES))}) and no folder of "
                          "images")
    return recs


def recordings_from(spec: Path, camera: Path | None = None, joint: Path | None = None,
                    defaults: TrackOptions | None = None) -> list[Recording]:
    """A manifest file's recordings, or a folder's."""
    spec = Path(spec)
    if spec.is_dir():
        return folder_recordings(spec, camera, joint, defaults)
    return read_manifest(spec, camera, joint, defaults)


def _check_name(rec: Recording) -> None:
    n = rec.name
    bad = (not n or len(n) > MAX_NAME or n.startswith(".") or any(ch in n for ch in "/\\")
           or not n.isprintable() or n.lower() == Path(SUMMARY).stem)
    if bad:
        raise ConfigError(f"{rec.where}: {shown(n)} cannot name a result file (no '/', no leading '.', not "
                          "'summary'): set the name column")


# --------------------------------------------------------------------------------------------- checking
@dataclass(frozen=True)
class Task:
    """A checked recording, ready to run anywhere that sees the same files: its results' folder, the key of
    its inputs and the fingerprint the key was made from."""

    recording: Recording
    out_dir: Path
    key: str
    fingerprint: dict[str, Any]
    input_files: tuple[str, ...] = ()

    @property
    def csv_path(self) -> Path:
        return self.out_dir / f"{self.recording.name}.csv"

    @property
    def key_path(self) -> Path:
        return self.out_dir / f"{self.recording.name}{KEY_SUFFIX}"


_DIGESTS: dict[tuple[str, int, int], str] = {}


def _file_digest(path: Path) -> str:
    """SHA-256 of a file's content (remembered while its size and modification time stay: a batch's rows share
    their camera and joint files)."""
    try:
        st = path.stat()
        memo = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    except OSError as exc:
        raise ConfigError(f"{path} cannot be read: {exc.strerror}") from None
    if memo in _DIGESTS:
        return _DIGESTS[memo]
    h = hashlib.sha256()
    try:
        with path.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    except OSError as exc:
        raise ConfigError(f"{path} cannot be read: {exc.strerror}") from None
    _DIGESTS[memo] = h.hexdigest()
    return _DIGESTS[memo]


def _source_stamp(path: Path, content_hash: bool) -> list[Any]:
    try:
        st = path.stat()
    except OSError as exc:
        raise SourceError(f"{path} cannot be read: {exc.strerror}") from None
    if content_hash:
        return [str(path.resolve()), st.st_size, _file_digest(path)]
    return [str(path.resolve()), st.st_size, st.st_mtime_ns]


def _source_files(spec: str) -> list[Path]:
    """The files of a recording: the video, or the images of a folder or glob (SourceError when there are none).
    A video is not opened here: one that cannot be decoded fails alone, when it is tracked."""

    p = Path(spec)
    if p.is_dir() or (not p.exists() and any(ch in spec for ch in "*?[")):
        return list(ImageFiles.from_spec(spec).paths)
    if p.is_file():
        return [p]
    what = "image" if p.suffix.lower() in IMAGE_SUFFIXES else "video file"
    raise SourceError(f"{what} {p} does not exist")


def _source_fingerprint(media: Sequence[Path], content_hash: bool) -> dict[str, Any]:
    """The source's files in one digest (a folder may hold many thousands of images)."""
    stamps = json.dumps([_source_stamp(p, content_hash) for p in media])
    return {"files": len(media), "first": str(Path(media[0]).resolve()), "by": "content" if content_hash else
            "size+mtime", "sha256": hashlib.sha256(stamps.encode()).hexdigest()}


def check_recording(rec: Recording, out_dir: Path, content_hash: bool = False) -> Task:
    """The recording checked as 'jointvision track' would check it before reading a frame (the source opens,
    the camera and joint files load, the options are valid), with the key of its inputs. Errors name the row."""

    try:
        _check_name(rec)
        spec = rec.source.strip()
        if spec.lower() == "sim" or (spec.isascii() and spec.isdigit()):
            raise ConfigError(f"source {shown(spec)} is no recording: give a video file, an image folder or a glob")
        opts = rec.options
        load_camera(rec.camera)
        model, _ = load_model(rec.joint, **opts.model_overrides())
        make_filter(opts.angle_filter)
        check_fps(opts.fps)
        media = _source_files(spec)
    except JointVisionError as exc:
        raise type(exc)(f"{rec.where}: {exc}") from None
    dictionary = Path(model.dictionary) if Path(model.dictionary).is_file() else None
    fingerprint = {
        "version": __version__,
        "source": _source_fingerprint(media, content_hash),
        "camera": _file_digest(rec.camera),
        "joint": _file_digest(rec.joint) if rec.joint is not None else None,
        "dictionary": _file_digest(dictionary) if dictionary is not None else None,
        "options": asdict(opts),
    }
    key = hashlib.sha256(json.dumps(fingerprint, sort_keys=True).encode()).hexdigest()
    inputs = [rec.camera, *([rec.joint] if rec.joint else []), *([dictionary] if dictionary else []), *media]
    return Task(rec, Path(out_dir), key, fingerprint, tuple(str(p) for p in inputs))


def check_batch(recordings: Sequence[Recording], out_dir: Path, extra_inputs: Iterable[Path] = (),
                overwrite: bool = False, content_hash: bool = False) -> list[Task]:
    """Every recording checked, the names unique, the results' folder claimed (a folder holding result names
    that no batch wrote needs ``overwrite``), no result naming an input: all before any work."""
    out_dir = Path(out_dir)
    seen: dict[str, Recording] = {}
    for rec in recordings:
        _check_name(rec)
        other = seen.get(rec.name.casefold())
        if other is not None:
            raise ConfigError(f"{rec.where} and {other.where} both give results named {shown(rec.name)}: set the "
                              "name column")
        seen[rec.name.casefold()] = rec
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir} is not a folder")
    tasks = [check_recording(rec, out_dir, content_hash) for rec in recordings]
    results = [t.csv_path for t in tasks] + [out_dir / SUMMARY]
    outputs = Outputs([*extra_inputs, *_inputs_among(results, (p for t in tasks for p in t.input_files))],
                      overwrite=True)
    for p in results:
        outputs.add(p)
    outputs.check()
    _claim(out_dir, [t.csv_path.name for t in tasks] + [SUMMARY], overwrite)
    return [replace(t, input_files=()) for t in tasks]  # the tasks travel to the workers without the list


def _inputs_among(outputs: Sequence[Path], inputs: Iterable[str]) -> list[str]:
    """Those of ``inputs`` that are one of the ``outputs`` (a file that exists: one stat per input, not a
    comparison of every pair; a batch may read many thousands of images)."""
    ids = set()
    for p in outputs:
        try:
            st = p.stat()
        except (OSError, ValueError):
            continue
        ids.add((st.st_dev, st.st_ino))
    if not ids:
        return []
    found = []
    for q in inputs:
        try:
            st = os.stat(q)
        except (OSError, ValueError):
            continue
        if (st.st_dev, st.st_ino) in ids:
            found.append(q)
    return found


def _claim(out_dir: Path, names: Sequence[str], overwrite: bool) -> None:
    """The results' folder: one a batch wrote (its stamp), a new one, or any with ``overwrite``."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot write the folder {out_dir}: {exc.strerror}") from None
    if not (out_dir / STAMP).exists() and not overwrite:
        taken = [n for n in names if (out_dir / n).exists()]
        if taken:
            raise ConfigError(f"{out_dir} holds {', '.join(taken[:3])}{' ...' if len(taken) > 3 else ''} not written "
                              "by 'jointvision batch': give another --out or --overwrite")
    atomic_write(out_dir / STAMP, lambda p: p.write_text(
        "written by 'jointvision batch': its results here are replaced when their inputs change\n", encoding="utf-8"))


# ------------------------------------------------------------------------------------------ one recording
@dataclass
class Result:
    """What became of one recording: ``state`` done (tracked now), unchanged (its results were current) or
    failed (``error``, one line)."""

    name: str
    state: str
    frames: int = 0
    frames_measured: int = 0
    angle_min_deg: float = math.nan
    angle_max_deg: float = math.nan
    statuses: dict[str, int] = field(default_factory=dict)
    fps: float = math.nan
    error: str = ""
    warnings: list[str] = field(default_factory=list)
    source: str = ""
    time_s: float = 0.0

    def summary_row(self) -> dict[str, str]:
        def num(v: float, fmt: str) -> str:
            return "" if not math.isfinite(v) else format(v, fmt)

        return {"name": self.name, "state": self.state, "frames": str(self.frames),
                "frames_measured": str(self.frames_measured), "angle_min_deg": num(self.angle_min_deg, ".6g"),
                "angle_max_deg": num(self.angle_max_deg, ".6g"),
                "statuses": " ".join(f"{k}:{v}" for k, v in sorted(self.statuses.items())),
                "fps": num(self.fps, ".4g"), "error": self.error, "warnings": " | ".join(self.warnings),
                "source": self.source}

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Result:
        known = {f.name for f in fields(cls)}
        d = {k: (math.nan if v is None and k in ("angle_min_deg", "angle_max_deg", "fps") else v)
             for k, v in data.items() if k in known}
        return cls(**d)


def _one_line(text: str, limit: int = 600) -> str:
    line = " ".join("".join(ch if ch.isprintable() else " " for ch in text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _remove(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


def _stale_parts(task: Task) -> Iterator[Path]:
    """Temporary results of this recording left by a run that was killed."""
    prefix = f".{task.recording.name}.csv."
    try:
        for p in task.out_dir.iterdir():
            if p.name.startswith(prefix) and p.name.endswith(PART_SUFFIX):
                yield p
    except OSError:
        return


def stored_result(task: Task) -> Result | None:
    """The result of an earlier run whose inputs had the same key (its CSV still there), else None."""
    try:
        data = json.loads(task.key_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("key") != task.key:
        return None
    try:
        st = task.csv_path.stat()
    except OSError:
        return None
    if data.get("csv") != [st.st_size, st.st_mtime_ns]:  # the CSV was changed or replaced since
        return None
    try:
        res = Result.from_json(data["result"])
    except (KeyError, TypeError, ValueError):
        return None
    return replace(res, state="unchanged", time_s=0.0)


#: seconds between two reports of a recording's frames to the progress bar
FRAMES_EVERY_S = 0.5


def run_task(task: Task, on_frames: Callable[[int], None] | None = None) -> Result:
    """Track one recording with the track workflow: its CSV written under a temporary name and renamed when
    complete, then its key file. ``on_frames`` hears of the frames tracked so far, every ``FRAMES_EVERY_S``.
    Never raises: a failure is a ``failed`` result with the one-line error (and the recording's earlier results,
    made from other inputs, are removed)."""

    rec, opts = task.recording, task.recording.options
    t0 = time.perf_counter()
    counts: Counter[str] = Counter()
    state = {"frames": 0, "measured": 0, "lo": math.inf, "hi": -math.inf}
    notes: list[str] = []
    next_report = t0 + FRAMES_EVERY_S

    def on_row(row: Any) -> None:
        nonlocal next_report
        state["frames"] += 1
        if on_frames is not None and time.perf_counter() >= next_report:
            on_frames(state["frames"])
            next_report = time.perf_counter() + FRAMES_EVERY_S
        counts[str(row.status)] += 1
        if row.has_angle:
            state["measured"] += 1
            state["lo"] = min(state["lo"], row.angle_deg)
            state["hi"] = max(state["hi"], row.angle_deg)

    _remove(task.key_path)
    for p in _stale_parts(task):
        _remove(p)
    tmp: Path | None = None
    try:
        task.out_dir.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{rec.name}.csv.", suffix=PART_SUFFIX, dir=task.out_dir)
        os.close(fd)
        tmp = Path(name)
        model, model_notes = load_model(rec.joint, **opts.model_overrides())
        notes += model_notes
        if rec.joint is None:
            notes.append(NO_JOINT_NOTE)
        inp = open_input(rec.source, model, rec.camera, opts.fps, frames=opts.frames)
        notes += inp.notes
        try:
            track_file(inp, model, tmp, rec.joint, overwrite=True, on_row=on_row, angle_filter=opts.angle_filter,
                       on_warning=notes.append, keep_rows=False)
        finally:
            inp.source.close()
        elapsed = time.perf_counter() - t0
        give_default_mode(tmp)  # as 'track' writes it (the temporary file was private)
        os.replace(tmp, task.csv_path)
        tmp = None
        res = Result(rec.name, "done", state["frames"], state["measured"],
                     state["lo"] if state["measured"] else math.nan, state["hi"] if state["measured"] else math.nan,
                     dict(counts), state["frames"] / elapsed if elapsed > 0 else math.nan,
                     warnings=[_one_line(n) for n in notes], source=rec.source, time_s=elapsed)
        st = task.csv_path.stat()
        payload = {"key": task.key, "inputs": task.fingerprint, "csv": [st.st_size, st.st_mtime_ns],
                   "result": res.to_json()}
        atomic_write(task.key_path, lambda p: p.write_text(json.dumps(payload, indent=1) + "\n", encoding="utf-8"))
        return res
    except Exception as exc:  # every failure of one recording is a row of the summary
        if isinstance(exc, JointVisionError):
            why = str(exc)
        elif isinstance(exc, OSError):
            why = f"{exc.filename}: {exc.strerror or exc}" if exc.filename else (exc.strerror or str(exc))
        elif isinstance(exc, MemoryError):
            why = "out of memory"
        else:
            why = f"internal error: {type(exc).__name__}: {exc}"
        _remove(task.csv_path)
        return Result(rec.name, "failed", state["frames"], state["measured"], error=_one_line(why),
                      warnings=[_one_line(n) for n in notes], source=rec.source,
                      time_s=time.perf_counter() - t0)
    finally:
        if tmp is not None:
            _remove(tmp)


# ---------------------------------------------------------------------------------------------- runners
_FRAMES_QUEUE: Any = None


def _worker_init(batch_pid: int, frames_queue: Any) -> None:
    """A pool worker: it ends when the batch process ends (killed, it cannot say so), reports frames to
    ``frames_queue``, and leaves the cores to the other workers (one OpenCV thread)."""
    import signal

    global _FRAMES_QUEUE
    _FRAMES_QUEUE = frames_queue

    def watch() -> None:
        while True:
            try:
                os.kill(batch_pid, 0)
            except ProcessLookupError:
                os._exit(1)
            except OSError:
                pass
            time.sleep(0.2)

    threading.Thread(target=watch, name="batch-watch", daemon=True).start()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the batch's to handle
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:
        pass


def default_jobs() -> int:
    """One process per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def _pool_task(task: Task) -> Result:
    """``run_task`` in a pool worker, its frames reported to the batch."""
    queue, name = _FRAMES_QUEUE, task.recording.name
    return run_task(task, None if queue is None else lambda n: queue.put((name, n)))


FramesCallback = Callable[[str, int], None]


def _run_sequential(tasks: Sequence[Task], on_result: Callable[[Result], None],
                    on_frames: FramesCallback | None = None) -> None:
    for t in tasks:
        name = t.recording.name
        on_result(run_task(t, None if on_frames is None else lambda n, name=name: on_frames(name, n)))


def _run_pool(tasks: Sequence[Task], jobs: int, on_result: Callable[[Result], None],
              on_frames: FramesCallback | None = None) -> None:
    import multiprocessing
    import threading
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["jointvision.app.batch", "jointvision.app.track"])
    queue = ctx.SimpleQueue()

    def relay() -> None:  # the workers' frame counts, to the progress bar
        while (item := queue.get()) is not None:
            if on_frames is not None:
                on_frames(*item)

    relay_thread = threading.Thread(target=relay, name="batch-frames", daemon=True)
    relay_thread.start()
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init,
                               initargs=(os.getpid(), queue))
    try:
        pending = {pool.submit(_pool_task, t): t for t in tasks}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                t = pending.pop(fut)
                try:
                    on_result(fut.result())
                except BrokenProcessPool:
                    on_result(Result(t.recording.name, "failed", error="its worker process died (out of memory?)",
                                     source=t.recording.source))
    except BaseException:  # interrupted: the recordings in flight are dropped (their temporary files removed)
        for proc in list(getattr(pool, "_processes", {}).values()):
            proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        for t in tasks:
            for p in _stale_parts(t):
                _remove(p)
        raise
    finally:
        queue.put(None)
    pool.shutdown(wait=True)
    relay_thread.join(5)


def _run_dask(tasks: Sequence[Task], address: str, jobs: int, on_result: Callable[[Result], None]) -> None:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ConfigError("--dask needs Dask distributed: pip install 'jointvision[cluster]'") from None
    cluster = None
    try:
        if address.strip().lower() == "local":
            cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(cluster)
        else:
            client = Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        if cluster is not None:
            cluster.close()
        raise ConfigError(f"cannot reach the Dask scheduler {shown(address)}: {_one_line(str(exc))}") from None
    try:
        futures = {client.submit(run_task, t, key=f"jointvision-batch-{t.recording.name}-{t.key[:12]}", pure=False):
                   t for t in tasks}
        try:
            for fut in as_completed(futures):
                t = futures[fut]
                try:
                    on_result(fut.result())
                except Exception as exc:  # a worker lost: that recording failed, the others go on
                    on_result(Result(t.recording.name, "failed", source=t.recording.source,
                                     error=_one_line(f"Dask: {type(exc).__name__}: {exc}")))
        except BaseException:  # interrupted: the cluster drops the recordings not finished
            client.cancel(list(futures))
            raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ------------------------------------------------------------------------------------------------ batch
class _SummaryLog:
    """summary.csv written row by row as recordings finish (a killed batch keeps its rows), and at the end
    rewritten in the manifest's order."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh = path.open("w", newline="", encoding="utf-8")
        self._w = csv.DictWriter(self._fh, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
        self._w.writeheader()
        self._fh.flush()

    def write(self, res: Result) -> None:
        self._w.writerow(res.summary_row())
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def write_summary(path: Path, results: Sequence[Result]) -> None:
    def write(p: Path) -> None:
        with p.open("w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
            w.writeheader()
            for r in results:
                w.writerow(r.summary_row())

    atomic_write(path, write)


@contextmanager
def _lock(out_dir: Path) -> Iterator[None]:
    """One batch at a time writes a results' folder."""
    try:
        import fcntl
    except ImportError:  # not on this system: no lock
        yield
        return
    path = out_dir / f"{STAMP}.lock"
    try:
        fh = path.open("a")
    except OSError as exc:
        raise ConfigError(f"cannot write {path}: {exc.strerror}") from None
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ConfigError(f"another 'jointvision batch' is writing {out_dir}: wait for it or give another --out") \
                from None
        yield
    finally:
        fh.close()


@dataclass
class BatchResult:
    results: list[Result]
    summary_path: Path
    elapsed_s: float
    backend: str

    def count(self, state: str) -> int:
        return sum(1 for r in self.results if r.state == state)

    @property
    def frames_tracked(self) -> int:
        return sum(r.frames for r in self.results if r.state == "done")


def run_batch(
    tasks: Sequence[Task], out_dir: Path, jobs: int | None = None, dask: str | None = None,
    progress: Progress | None = None, now: Callable[[], float] = time.monotonic,
) -> BatchResult:
    """Run the checked ``tasks`` (``check_batch``): recordings whose results are current are skipped, the rest
    tracked sequentially (``jobs`` 1), in a local process pool of ``jobs`` processes (default one per core), or
    on the Dask cluster at ``dask`` ('local': a LocalCluster of ``jobs`` workers). ``progress`` hears of each
    recording finished, and (local runs) of the frames tracked every ``FRAMES_EVERY_S``: (finished, in all,
    'N done, N failed, N unchanged, F fps', the frame rate over all recordings since the start). summary.csv is
    written as recordings finish and, at the end, in the tasks' order."""
    out_dir = Path(out_dir)
    if jobs is not None:
        check_integer(jobs, "--jobs", lo=1, hi=1024)
    jobs = jobs or default_jobs()
    t0 = now()
    results: dict[str, Result] = {}
    counts: Counter[str] = Counter()
    frames = 0
    in_flight: dict[str, int] = {}  # frames tracked so far of the recordings running
    lock = threading.Lock()

    def report() -> None:
        if progress is not None:
            elapsed = now() - t0
            n = frames + sum(in_flight.values())
            rate = f"{n / elapsed:.1f}" if elapsed > 0 else "-"
            progress(len(results), len(tasks), f"{counts['done']} done, {counts['failed']} failed, "
                                               f"{counts['unchanged']} unchanged, {rate} fps")

    def on_frames(name: str, n: int) -> None:
        with lock:
            if name not in results:
                in_flight[name] = n
                report()

    with _lock(out_dir):
        log = _SummaryLog(out_dir / SUMMARY)

        def on_result(res: Result) -> None:
            nonlocal frames
            with lock:
                results[res.name] = res
                in_flight.pop(res.name, None)
                counts[res.state] += 1
                if res.state == "done":
                    frames += res.frames
                log.write(res)
                report()

        try:
            todo = []
            for t in tasks:
                stored = stored_result(t)
                if stored is not None:
                    on_result(stored)
                else:
                    todo.append(t)
            n = min(jobs, len(todo)) if todo else 1
            if not todo:
                backend = "nothing to track"
            elif dask is not None:
                backend = f"dask {dask}"
                _run_dask(todo, dask, n, on_result)
            elif n <= 1:
                backend = "sequential"
                _run_sequential(todo, on_result, on_frames)
            else:
                backend = f"{n} processes"
                _run_pool(todo, n, on_result, on_frames)
        finally:
            log.close()
        ordered = [results[t.recording.name] for t in tasks if t.recording.name in results]
        write_summary(out_dir / SUMMARY, ordered)
    return BatchResult(ordered, out_dir / SUMMARY, now() - t0, backend)


def batch(
    spec: Path, out_dir: Path, camera: Path | None = None, joint: Path | None = None,
    defaults: TrackOptions | None = None, jobs: int | None = None, dask: str | None = None,
    overwrite: bool = False, content_hash: bool = False, progress: Progress | None = None,
) -> BatchResult:
    """'jointvision batch': the recordings of a manifest (or a folder) checked, then run (``run_batch``)."""
    if jobs is not None:
        check_integer(jobs, "--jobs", lo=1, hi=1024)
    if dask is not None and not dask.strip():
        raise ConfigError("--dask wants a scheduler address (tcp://host:8786) or 'local'")
    recs = recordings_from(spec, camera, joint, defaults)
    tasks = check_batch(recs, out_dir, [spec] if Path(spec).is_file() else [], overwrite, content_hash)
    return run_batch(tasks, out_dir, jobs, dask, progress)


def read_results(path: Path, drop: Sequence[str] = TIMING_COLUMNS) -> list[dict[str, str]]:
    """A track CSV's rows without its timing columns (for comparing two runs of the same recording)."""
    with Path(path).open(newline="", encoding="utf-8") as fh:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(fh)]
