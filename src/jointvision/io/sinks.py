"""Where each frame's result goes: the typed row of a frame, and the sinks that write rows incrementally.

``CsvSink`` writes the CSV of ``jointvision track --out``: one whole row per frame, flushed as it goes, so
that a crash loses at most the frame in flight and a full disk ends the file at the last complete row.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from ..errors import ConfigError
from ..joint.status import Status

if TYPE_CHECKING:
    pass

#: the CSV contract of ``jointvision track --out`` (more columns may be added, never renamed)
CSV_COLUMNS = [
    "frame",
    "file",
    "t_s",
    "angle_deg",
    "status",
    "sigma_deg",
    "reproj_error_px",
    "swing_deg",
    "ambiguity",
    "alt_angle_deg",
    "proximal_side_px",
    "distal_side_px",
    "proc_ms",
    "error",
    "capture_time_s",
    "ready_time_s",
    "latency_ms",
    "dropped_frames",
    "blur_px",
    "edge_quality",
]
#: columns of a filtered track (``--filter``)
FILTER_COLUMNS = ["angle_raw_deg", "status_raw", "rate_deg_s", "filter"]
#: time stamps, written with microseconds whatever their size
TIME_COLUMNS = {"t_s", "capture_time_s", "ready_time_s", "arrival_time_s"}
#: columns written only when the source knows them
OPTIONAL_COLUMNS = ["true_angle_deg", "arrival_time_s"]
#: columns of a joint with several markers on a link
MARKER_SET_COLUMNS = ["markers_used"]

_NAN = float("nan")


@dataclass
class TrackRow:
    """One frame's result, as written to the CSV (see the README for every column's meaning)."""

    frame: int
    t_s: float
    status: Status
    file: str = ""
    angle_deg: float | None = None
    sigma_deg: float = _NAN
    reproj_error_px: float = _NAN
    swing_deg: float = _NAN
    ambiguity: float = _NAN
    alt_angle_deg: float = _NAN
    proximal_side_px: float | None = None
    distal_side_px: float | None = None
    proc_ms: float = _NAN
    error: str = ""
    capture_time_s: float = _NAN  # host monotonic clock, when the frame was exposed (arrival less the latency)
    ready_time_s: float = _NAN  # host monotonic clock, when its angle was ready
    latency_ms: float = _NAN
    dropped_frames: int = 0
    arrival_time_s: float = _NAN  # host monotonic clock, when the frame arrived (a live camera with a latency)
    blur_px: float | None = None  # the markers' edge blur (Gaussian sigma) as the edge model estimates it, px
    edge_quality: str = ""  # ok, or which marker's corners are weak or unrefined
    angle_raw_deg: float | None = None  # filtered tracks: the per-frame angle
    status_raw: str = ""  # filtered tracks: the per-frame status
    rate_deg_s: float = _NAN  # filtered tracks: the angle's rate of change
    filter: str = ""  # filtered tracks: accepted, outlier, coasting or stale
    markers_used: str = ""  # joints with marker sets: the ids of the markers the angle was fitted to
    true_angle_deg: float | None = None

    @property
    def has_angle(self) -> bool:
        return self.angle_deg is not None and math.isfinite(self.angle_deg)

    def get(self, column: str, default: object = None) -> object:
        """The value of a CSV column (``default`` for a column the row does not have)."""
        return getattr(self, column, default)


ROW_FIELDS = tuple(f.name for f in fields(TrackRow))


class AngleSink(Protocol):
    """Where rows go: a CSV file, a stream, a live view. ``write`` must not block the estimator for long."""

    def write(self, row: TrackRow) -> None: ...

    def close(self) -> None: ...


def format_value(value: object, column: str = "") -> str:
    """A value as the CSV writes it: empty for None and NaN, 6 significant digits for floats, time stamps to
    the microsecond."""
    if value is None:
        return ""
    if isinstance(value, float):
        if not math.isfinite(value):
            return ""
        if column in TIME_COLUMNS:
            return f"{value:.6f}"
        return f"{value:.6g}" if abs(value) < 1e6 else f"{value:.6f}"
    return str(value)


class _RowFile:
    """A CSV written as it goes: the header at once, then each row whole with one system call; if the disk
    refuses one (full, removed), the file is cut back to the last complete row and a ConfigError says why."""

    def __init__(self, path: str | Path, header: list[str]) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)  # less the umask
        except OSError as exc:
            raise ConfigError(f"cannot write {self.path}: {exc.strerror}") from None
        self._size = 0
        self._buf = io.StringIO()
        self._writer = csv.writer(self._buf, lineterminator="\n")
        self._emit(header)

    def _emit(self, values: list[str]) -> None:
        self._buf.seek(0)
        self._buf.truncate()
        self._writer.writerow(values)
        data = self._buf.getvalue().encode("utf-8")
        try:
            written = os.write(self._fd, data)
            while written < len(data):
                written += os.write(self._fd, data[written:])
        except OSError as exc:
            try:
                os.ftruncate(self._fd, self._size)
            except OSError:
                pass
            self.close()
            raise ConfigError(f"cannot write {self.path}: {exc.strerror}; it ends with the last complete row") from None
        self._size += len(data)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


class CsvSink(_RowFile):
    """One row per frame, appended and flushed as it goes (each row whole, see ``_RowFile``)."""

    def __init__(self, path: str | Path, extra_columns: list[str] | None = None) -> None:
        self.columns = CSV_COLUMNS + [c for c in (extra_columns or []) if c not in CSV_COLUMNS]
        unknown = [c for c in self.columns if c not in ROW_FIELDS]
        if unknown:
            raise ValueError(f"unknown CSV column(s) {unknown}")
        super().__init__(path, self.columns)

    def write(self, row: TrackRow) -> None:
        self._emit([format_value(getattr(row, c), c) for c in self.columns])


#: a chain's CSV (``jointvision track --chain``): these columns of each joint, named ``<joint>_<column>``
CHAIN_JOINT_COLUMNS = ["angle_deg", "status", "sigma_deg", "reproj_error_px", "swing_deg", "ambiguity",
                       "alt_angle_deg", "edge_quality", "markers_used"]
#: and these of the frame, before and after the joints' groups
CHAIN_FRAME_COLUMNS = (["frame", "file", "t_s"], ["proc_ms", "error", "capture_time_s", "ready_time_s", "latency_ms",
                                                  "dropped_frames"])


def chain_columns(names: list[str], joint_columns: list[str]) -> list[str]:
    """The header of a chain's CSV: the frame's columns, then one group of ``joint_columns`` per joint."""
    first, last = CHAIN_FRAME_COLUMNS
    columns = first + [f"{n}_{c}" for n in names for c in joint_columns] + last
    twice = sorted({c for c in columns if columns.count(c) > 1})
    if twice:
        raise ConfigError(f"the chain's CSV would have the column(s) {', '.join(twice)} twice: rename the joints")
    return columns


class ChainCsvSink(_RowFile):
    """The CSV of a chain: one row per frame with a column group per joint (``chain_columns``), each row whole
    and flushed as it goes (see ``_RowFile``). ``extra_columns`` join every joint's group (the filter's, the
    true angle's)."""

    def __init__(self, path: str | Path, names: list[str], extra_columns: list[str] | None = None) -> None:
        self.names = list(names)
        self.joint_columns = CHAIN_JOINT_COLUMNS + [c for c in (extra_columns or []) if c not in CHAIN_JOINT_COLUMNS]
        unknown = [c for c in self.joint_columns if c not in ROW_FIELDS]
        if unknown:
            raise ValueError(f"unknown CSV column(s) {unknown}")
        self.columns = chain_columns(self.names, self.joint_columns)
        super().__init__(path, self.columns)

    def write(self, rows: list[TrackRow]) -> None:
        """The frame's row from its joints' rows (in the chain's order; the frame's columns from the first)."""
        first, last = CHAIN_FRAME_COLUMNS
        values = [format_value(getattr(rows[0], c), c) for c in first]
        for row in rows:
            values += [format_value(getattr(row, c), c) for c in self.joint_columns]
        values += [format_value(getattr(rows[0], c), c) for c in last]
        self._emit(values)


def read_angles_csv(path: str | Path) -> list[dict[str, str]]:
    """Read a CSV written by CsvSink (rows as dicts of strings)."""
    with Path(path).open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


class RowLog(_RowFile):
    """A CSV of named columns written as it goes, each row whole (see ``_RowFile``): numbers with ``digits``
    significant figures, None and NaN empty. For the session logs of an experiment (commands, protocol)."""

    def __init__(self, path: str | Path, columns: list[str], digits: int = 9) -> None:
        self.columns = list(columns)
        self.digits = digits
        super().__init__(path, self.columns)

    def _cell(self, v: object) -> str:
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return ""
        if isinstance(v, float):
            return f"{v:.{self.digits}g}"
        return str(v)

    def write(self, row: dict[str, object]) -> None:
        self._emit([self._cell(row.get(c)) for c in self.columns])
