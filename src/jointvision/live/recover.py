"""``jointvision recover``: what a killed run (``kill -9``, a power cut) wrote of its logs, as whole files.

The logs are flushed about once a second while they are written (``logs.FLUSH_EVERY_S``): an MCAP's finished
chunks, a bag's committed messages. A run stopped by a signal it can catch finishes them itself; one that was
killed leaves

- an MCAP without its summary and footer: read record by record up to the last whole one and written again,
  whole, as ``<name>-recovered.mcap`` (or ``out``);
- a bag's temporary folder ``.<name>.<random>.partial/<name>`` (its sqlite3 storage, no ``metadata.yaml``): its
  committed messages written again as the bag ``<name>`` beside it (or ``out``).

The input is never changed.
"""

from __future__ import annotations

import re
import sqlite3
import struct
from dataclasses import dataclass
from pathlib import Path

from ..errors import ConfigError
from . import require

#: the name of a bag's temporary folder (``logs.RosbagSink``)
PARTIAL_BAG = re.compile(r"^\.(?P<name>.+)\.[0-9a-f]{8}\.partial$")


@dataclass(frozen=True)
class Recovered:
    """What was recovered: the file or folder written, its messages and their time span (log time, Unix ns;
    0 without messages)."""

    out: Path
    messages: int
    start_ns: int = 0
    end_ns: int = 0

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9 if self.messages else 0.0


def _free(out: Path, overwrite: bool) -> None:
    if out.exists() and not overwrite:
        raise ConfigError(f"output {out} exists: give --overwrite to replace it, or another --out")


def recover_mcap(path: Path, out: Path | None = None, overwrite: bool = False) -> Recovered:
    """The messages of an MCAP up to its last whole record, with their schemas and channels, as a whole MCAP."""
    stream_reader = require("mcap.stream_reader", "recover")
    records = require("mcap.records", "recover")
    mcap_exceptions = require("mcap.exceptions", "recover")
    mcap_writer = require("mcap.writer", "recover")
    out = Path(out) if out is not None else path.with_name(f"{path.stem}-recovered.mcap")
    if out.resolve() == path.resolve():
        raise ConfigError(f"--out {out}: give another file than the one to recover")
    _free(out, overwrite)
    tmp = out.with_name(f".{out.name}.partial")
    n, first, last = 0, 0, 0
    try:
        with path.open("rb") as src, tmp.open("wb") as dst:
            w = mcap_writer.Writer(dst, compression=mcap_writer.CompressionType.NONE)
            schemas: dict[int, int] = {}
            channels: dict[int, int] = {}
            started = False
            try:
                for rec in stream_reader.StreamReader(src).records:
                    if isinstance(rec, records.Header):
                        w.start(profile=rec.profile, library=rec.library)
                        started = True
                    elif not started:
                        raise ConfigError(f"{path}: no MCAP header: not an MCAP file")
                    elif isinstance(rec, records.Schema) and rec.id not in schemas:
                        schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                    elif isinstance(rec, records.Channel) and rec.id not in channels:
                        channels[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                              schemas.get(rec.schema_id, 0), rec.metadata)
                    elif isinstance(rec, records.Message) and rec.channel_id in channels:
                        w.add_message(channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                                      rec.sequence)
                        first = rec.log_time if n == 0 else min(first, rec.log_time)
                        last = max(last, rec.log_time)
                        n += 1
                    elif isinstance(rec, records.Metadata):
                        w.add_metadata(rec.name, rec.metadata)
            except (mcap_exceptions.McapError, struct.error, EOFError, ValueError):
                pass  # the end of what was written: a record cut short
            if not started:
                raise ConfigError(f"{path}: no MCAP header: not an MCAP file, or nothing was written")
            w.finish()
        tmp.replace(out)
    except OSError as exc:
        raise ConfigError(f"cannot recover {path}: {exc.strerror or exc}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return Recovered(out, n, first, last)


def _storage(path: Path) -> tuple[Path, str]:
    """The sqlite3 storage of a bag's temporary folder (the ``.partial`` folder or the bag folder in it), and the
    bag's name."""
    m = PARTIAL_BAG.match(path.name)
    if m is not None:
        path = path / m.group("name")
    db = path / f"{path.name}.db3"
    if not db.is_file():
        raise ConfigError(f"{path}: no {db.name} in it: not the temporary folder of a ROS 2 bag being written")
    return db, path.name


def partial_bag_target(path: Path) -> Path:
    """Where the bag of a temporary folder was to go: ``<name>`` beside ``.<name>.<random>.partial``."""
    m = PARTIAL_BAG.match(path.name)
    if m is not None:
        return path.with_name(m.group("name"))
    m = PARTIAL_BAG.match(path.parent.name)
    if m is not None:
        return path.parent.with_name(m.group("name"))
    return path.with_name(f"{path.name}-recovered")


def recover_bag(path: Path, out: Path | None = None, overwrite: bool = False) -> Recovered:
    """The committed messages of a bag whose writer was killed, as a whole ROS 2 bag (sqlite3, like the
    original)."""
    rosbag2 = require("rosbags.rosbag2", "recover")
    typesys = require("rosbags.typesys", "recover")
    db, _ = _storage(path)
    out = Path(out) if out is not None else partial_bag_target(path)
    if out.exists():
        if not overwrite:
            raise ConfigError(f"output {out} exists: give --overwrite to replace it, or another --out")
        from .logs import bag_is_replaceable

        if not bag_is_replaceable(out):
            raise ConfigError(f"output {out} exists and is no ROS 2 bag: choose another --out")
    try:
        conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    except sqlite3.Error as exc:
        raise ConfigError(f"{db}: cannot be read ({exc})") from None
    tmp = out.with_name(f".{out.name}.recovering")
    store = typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)
    n, first, last = 0, 0, 0
    try:
        topics = conn.execute("SELECT id, name, type, serialization_format FROM topics").fetchall()
        writer = rosbag2.Writer(tmp / out.name, version=8)
        tmp.mkdir()
        writer.open()
        try:
            conns = {}
            for tid, name, msgtype, fmt in topics:
                conns[tid] = writer.add_connection(name, msgtype, typestore=store, serialization_format=fmt)
            for tid, t_ns, data in conn.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id"):
                if tid in conns:
                    writer.write(conns[tid], t_ns, data)
                    first = t_ns if n == 0 else min(first, t_ns)
                    last = max(last, t_ns)
                    n += 1
        finally:
            writer.close()
        if out.exists():
            import shutil

            shutil.rmtree(out)
        (tmp / out.name).rename(out)
    except sqlite3.Error as exc:
        raise ConfigError(f"{db}: cannot be read ({exc})") from None
    except (OSError, rosbag2.WriterError) as exc:
        raise ConfigError(f"cannot write {out}: {exc}") from None
    finally:
        conn.close()
        if tmp.exists():
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)
    return Recovered(out, n, first, last)


def recover(path: Path, out: Path | None = None, overwrite: bool = False) -> Recovered:
    """An MCAP file or a bag's temporary folder, recovered (see the module)."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path} does not exist")
    if path.is_file():
        return recover_mcap(path, out, overwrite)
    if (path / "metadata.yaml").exists():
        raise ConfigError(f"{path} is a whole ROS 2 bag (it has its metadata.yaml): nothing to recover")
    return recover_bag(path, out, overwrite)
