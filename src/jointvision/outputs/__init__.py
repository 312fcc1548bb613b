"""Angle sinks: where each frame's result goes. CSV here; every sink writes incrementally."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import IO, Protocol

from ..errors import ConfigError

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
]


class AngleSink(Protocol):
    def write(self, row: dict[str, object]) -> None: ...

    def close(self) -> None: ...


def _fmt(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        if not math.isfinite(value):
            return ""
        return f"{value:.6g}" if abs(value) < 1e6 else f"{value:.6f}"
    return str(value)


class CsvSink:
    """One row per frame, appended and flushed as it goes, so a crash loses at most the current row."""

    def __init__(self, path: str | Path, extra_columns: list[str] | None = None) -> None:
        self.path = Path(path)
        self.columns = CSV_COLUMNS + [c for c in (extra_columns or []) if c not in CSV_COLUMNS]
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh: IO[str] = self.path.open("w", newline="", encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot write {self.path}: {exc.strerror}") from None
        self._writer = csv.writer(self._fh)
        self._writer.writerow(self.columns)
        self._fh.flush()

    def write(self, row: dict[str, object]) -> None:
        self._writer.writerow([_fmt(row.get(c)) for c in self.columns])
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def read_angles_csv(path: str | Path) -> list[dict[str, str]]:
    """Read a CSV written by CsvSink (rows as dicts of strings)."""
    with Path(path).open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))
