"""Reading and writing the package's files: TOML read with one-line errors, validated field access for every
loader, atomic writes, and the guard that keeps a command from destroying its inputs.

Every loader of a file format (camera, joint, board, tendon, calibrated model, protocol, dictionary) reads
its fields through :class:`Fields`, so that a wrong field is reported as ``file: field 'name' must be ...``.
"""

from __future__ import annotations

import functools
import inspect
import math
import os
import reprlib
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any, TypeVar

from .errors import ConfigError

_MISSING: Any = object()
_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 60
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = 6
_REPR.maxlevel = 2


def shown(value: Any) -> str:
    """A value for an error message: its repr, cut short (a malformed file may hold anything)."""
    return _REPR.repr(value)


def read_toml(path: str | Path, what: str, hint: str = "") -> dict[str, Any]:
    """The contents of a TOML file; ConfigError naming ``what`` when it is missing or not valid TOML."""
    import tomllib  # the command line's help imports this module: the TOML reader loads when a file is read

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{what} {path} does not exist{hint}")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{path}: arrays or tables nested too deeply to be a {what}") from None
    except OSError as exc:
        raise ConfigError(f"{what} {path} cannot be read: {exc.strerror}") from None


def check_number(
    value: Any, what: str, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """``value`` as a finite float within [lo, hi] (open ends with ``lo_open``/``hi_open``); ConfigError naming
    ``what`` otherwise. Booleans are not numbers."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{what} must be a number, got {shown(value)}")
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v):
        raise ConfigError(f"{what} must be a finite number, got {shown(value)}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ConfigError(f"{what} must be {'>' if lo_open else '>='} {lo:g}, got {shown(value)}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise ConfigError(f"{what} must be {'<' if hi_open else '<='} {hi:g}, got {shown(value)}")
    return v


def check_integer(value: Any, what: str, *, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int within [lo, hi]; 30.7, ``true`` and "30" are refused."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{what} must be a whole number, got {shown(value)}")
    if lo is not None and value < lo:
        raise ConfigError(f"{what} must be >= {lo}, got {value}")
    if hi is not None and value > hi:
        raise ConfigError(f"{what} must be <= {hi}, got {value}")
    return int(value)


class Fields:
    """Checked access to one table of a file; every error names the file and the field.

    ``Fields(data, "joint.toml").number("marker_mm", 9.0, lo=0.1, hi=1000)`` returns the field, its default
    when absent, or raises ConfigError ``joint.toml: field 'marker_mm' must be ...``.
    """

    def __init__(self, data: Any, source: str | Path, prefix: str = "") -> None:
        self.source = str(source)
        self.prefix = prefix
        if not isinstance(data, Mapping):
            where = f"field '{prefix.rstrip('.')}'" if prefix else "the file"
            raise ConfigError(f"{self.source}: {where} must be a table, got {shown(data)}")
        self.data = data

    def name(self, key: str) -> str:
        return f"{self.source}: field '{self.prefix}{key}'"

    def has(self, key: str) -> bool:
        return key in self.data

    def _get(self, key: str, default: Any) -> Any:
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            raise ConfigError(f"{self.source}: field '{self.prefix}{key}' is missing")
        return default

    def table(self, key: str, required: bool = False) -> Fields:
        """A sub-table (empty when absent and not ``required``)."""
        return Fields(self._get(key, _MISSING if required else {}), self.source, f"{self.prefix}{key}.")

    def tables(self, key: str) -> list[Fields]:
        """An array of tables (``[[key]]``); empty when absent."""
        value = self._get(key, [])
        if not isinstance(value, list):
            raise ConfigError(f"{self.name(key)} must be an array of tables, got {shown(value)}")
        return [Fields(v, self.source, f"{self.prefix}{key}[{i}].") for i, v in enumerate(value)]

    def number(self, key: str, default: Any = _MISSING, **limits: Any) -> float:
        value = self._get(key, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        return check_number(value, self.name(key), **limits)

    def optional_number(self, key: str, **limits: Any) -> float | None:
        return None if key not in self.data else self.number(key, **limits)

    def integer(self, key: str, default: Any = _MISSING, **limits: Any) -> int:
        value = self._get(key, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        return check_integer(value, self.name(key), **limits)

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        value = self._get(key, default)
        if not isinstance(value, bool):
            raise ConfigError(f"{self.name(key)} must be true or false, got {shown(value)}")
        return value

    def string(self, key: str, default: Any = _MISSING, choices: Sequence[str] | None = None) -> str:
        value = self._get(key, default)
        if not isinstance(value, str):
            raise ConfigError(f"{self.name(key)} must be a string, got {shown(value)}")
        if choices is not None and value not in choices:
            raise ConfigError(f"{self.name(key)} must be one of {', '.join(choices)}, got {shown(value)}")
        return value

    def numbers(self, key: str, n: int, default: Any = _MISSING, **limits: Any) -> tuple[float, ...]:
        """A list of exactly ``n`` finite numbers."""
        value = self._get(key, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if not isinstance(value, list | tuple) or len(value) != n:
            raise ConfigError(f"{self.name(key)} must be a list of {n} numbers, got {shown(value)}")
        return tuple(check_number(v, self.name(f"{key}[{i}]"), **limits) for i, v in enumerate(value))

    def optional_numbers(self, key: str, n: int, **limits: Any) -> tuple[float, ...] | None:
        return None if key not in self.data else self.numbers(key, n, **limits)


def current_umask() -> int:
    """The process's file-mode creation mask (read from /proc where it can be, without changing it)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def give_default_mode(path: str | Path) -> None:
    """Give ``path`` the mode a newly created file gets (0666 less the umask: 0644 under 022), as a private
    temporary file (mode 0600) must be given before it is renamed into place."""
    os.chmod(path, 0o666 & ~current_umask())


#: the files written atomically inside ``all_or_none``: (temporary file, its final path), renamed at its end
_PENDING: ContextVar[list[tuple[Path, Path]] | None] = ContextVar("jointvision_pending_writes", default=None)


@contextmanager
def all_or_none() -> Iterator[None]:
    """The files a command writes atomically inside the block are renamed into place together when it ends
    well; when it fails (an error, a full disk, Ctrl-C) none of them is, and their temporary files are removed:
    no command leaves a part of its outputs. A block inside another joins it."""
    if _PENDING.get() is not None:
        yield
        return
    token = _PENDING.set([])
    try:
        yield
        pending = _PENDING.get() or []
        while pending:
            tmp, path = pending[0]
            try:
                os.replace(tmp, path)
            except OSError as exc:
                raise ConfigError(f"cannot write {path}: {exc.strerror}") from None
            pending.pop(0)
    finally:
        for tmp, _ in _PENDING.get() or []:
            tmp.unlink(missing_ok=True)
        _PENDING.reset(token)


def atomic_write(path: str | Path, writer: Callable[[Path], None]) -> None:
    """Write ``path`` through a temporary file in the same folder, renamed into place when complete, so that a
    failure leaves the old file (or none) and never a half-written one. ``writer(tmp)`` writes the file; the
    temporary name keeps the suffix (OpenCV picks the format from it). The file gets the mode the umask gives
    a new file (0644 under 022), not the temporary file's private 0600. Inside ``all_or_none`` the rename waits
    for the block's end."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise ConfigError(f"cannot write {path}: {exc.strerror}") from None
    tmp = Path(name)
    pending = _PENDING.get()
    deferred = False
    try:
        writer(tmp)
        give_default_mode(tmp)
        if pending is not None:  # renamed with the command's other outputs (``all_or_none``)
            pending.append((tmp, path))
            deferred = True
        else:
            os.replace(tmp, path)
    except OSError as exc:
        raise ConfigError(f"cannot write {path}: {exc.strerror}") from None
    finally:
        if not deferred:
            tmp.unlink(missing_ok=True)


def write_text_atomic(path: str | Path, text: str) -> None:
    atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def _same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file (the same inode, or the same place once resolved)."""
    try:
        if a.exists() and b.exists() and os.path.samefile(a, b):
            return True
        return a.resolve() == b.resolve()
    except (OSError, RuntimeError, ValueError):  # a symlink loop, a name too long, a NUL byte
        return False


class Outputs:
    """The files a command will write, checked before it processes anything.

    A path is refused when it names one of the command's inputs (the camera, joint, board or tendon file, the
    video or an image of the source), when it exists and ``overwrite`` is not given, or when its folder cannot
    be written. ``in_place`` names an input the command is meant to update (the joint file for 'hinge')."""

    def __init__(self, inputs: Iterable[str | Path | None] = (), overwrite: bool = False) -> None:
        self.inputs = [Path(p) for p in inputs if p is not None]
        self.overwrite = overwrite
        self.paths: list[Path] = []
        self._in_place: set[Path] = set()

    def add_inputs(self, paths: Iterable[str | Path | None]) -> None:
        self.inputs += [Path(p) for p in paths if p is not None]

    def add(self, path: str | Path, in_place: bool = False) -> Path:
        p = Path(path)
        if p.name in ("", ".", "..") or str(path).endswith(("/", os.sep)):
            raise ConfigError(f"output {str(path)!r} is not a file name: give a file, e.g. --out result.csv")
        self.paths.append(p)
        if in_place:
            self._in_place.add(p)
        return p

    def check(self) -> None:
        """ConfigError for the first output that would destroy an input or another output, replace a file or fail
        to be written."""
        for i, p in enumerate(self.paths):
            for q in self.paths[:i]:
                if _same_file(p, q):
                    both = f"output {p} is given twice" if str(p) == str(q) else f"outputs {q} and {p} are one file"
                    raise ConfigError(f"{both}: give each output its own file")
            if p.is_dir():
                raise ConfigError(f"output {p} is a folder: give a file name")
            if p not in self._in_place:
                for q in self.inputs:
                    if _same_file(p, q):
                        raise ConfigError(f"output {p} is one of the inputs: choose another --out")
                if p.exists() and not self.overwrite:
                    raise ConfigError(f"output {p} exists: give --overwrite to replace it, or another --out")
            check_writable(p)


def check_writable(path: Path) -> None:
    """ConfigError unless a file can be created in the folder of ``path`` (the folder is made if missing)."""
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=".jointvision-check-", dir=folder)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise ConfigError(f"cannot write {path}: {exc.strerror or exc}") from None


def read_csv_rows(path: Path, what: str, columns: Sequence[str]) -> list[dict[str, str]]:
    """The rows of a CSV file that must have ``columns`` (ConfigError naming ``what`` otherwise)."""
    import csv

    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror}") from None
    except (UnicodeDecodeError, csv.Error):
        raise ConfigError(f"{what} {path} is not a text CSV file") from None
    if not rows or not set(columns) <= set(rows[0]):
        raise ConfigError(f"{what} {path} needs the columns {', '.join(columns)} and at least one row")
    return rows


def claim_folder(folder: Path, stamp: str, names: Sequence[str], overwrite: bool = False) -> None:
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


#: the file a run keeps in an output folder while it writes there (its process id inside)
LOCK_NAME = ".jointvision.lock"
_F = TypeVar("_F", bound=Callable[..., Any])


def _lock_owner(lock: Path) -> int | None:
    """The process id in a lock file, or None when it is unreadable or that process has ended."""
    try:
        pid = int(lock.read_text(encoding="ascii").split()[0])
        os.kill(pid, 0)
    except (OSError, ValueError, IndexError):
        return None
    return pid


@contextmanager
def folder_claim(folder: str | Path) -> Iterator[Path]:
    """The output folder ``folder`` taken by this run while the block lasts (``LOCK_NAME`` created exclusively):
    a second run on it meanwhile gets a ConfigError instead of writing between or over this one's files. A lock
    left by a run that ended without removing it (its process gone) is taken over."""
    folder = Path(folder)
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot write the folder {folder}: {exc.strerror}") from None
    lock = folder / LOCK_NAME
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            pid = _lock_owner(lock)
            if pid is not None:
                raise ConfigError(f"{folder} is being written by another run (process {pid}): wait for it to end, "
                                  "or give another folder") from None
            lock.unlink(missing_ok=True)  # left by a run that is gone
            continue
        except OSError as exc:
            raise ConfigError(f"cannot write the folder {folder}: {exc.strerror}") from None
        break
    else:
        raise ConfigError(f"{folder} is being written by another run: wait for it to end, or give another folder")
    try:
        os.write(fd, f"{os.getpid()}\n".encode("ascii"))
    finally:
        os.close(fd)
    try:
        yield folder
    finally:
        lock.unlink(missing_ok=True)
        if created:
            _remove_if_empty(folder)


def _remove_if_empty(folder: Path) -> None:
    try:
        folder.rmdir()  # only an empty folder: a failed first run leaves none behind
    except OSError:
        pass


def claims_folder(param: str) -> Callable[[_F], _F]:
    """A function that writes into the folder its argument ``param`` names, run under ``folder_claim``."""

    def wrap(fn: _F) -> _F:
        sig = inspect.signature(fn)

        @functools.wraps(fn)
        def run(*args: Any, **kwargs: Any) -> Any:
            with folder_claim(sig.bind(*args, **kwargs).arguments[param]):
                return fn(*args, **kwargs)

        return run  # type: ignore[return-value]

    return wrap


@contextmanager
def staged_folder(folder: str | Path) -> Iterator[Path]:
    """A temporary folder inside ``folder`` to write a command's files into; when the block ends well they are
    moved into ``folder`` (replacing those of the same name), when it fails (a full disk, an error, Ctrl-C) they
    are removed, so that the folder never holds a part of the outputs. An OSError becomes a ConfigError."""
    folder = Path(folder)
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=".jointvision-partial-", dir=folder))
    except OSError as exc:
        raise ConfigError(f"cannot write the folder {folder}: {exc.strerror}") from None
    try:
        try:
            yield stage
            for entry in sorted(stage.iterdir()):
                dest = folder / entry.name
                if dest.is_dir() and not dest.is_symlink():
                    shutil.rmtree(dest)
                os.replace(entry, dest)
        except OSError as exc:
            name = str(exc.filename or "")
            what = folder / Path(name).relative_to(stage) if name.startswith(str(stage)) else name
            raise ConfigError(f"cannot write {what or f'the files of {folder}'}: {exc.strerror or exc} (nothing "
                              "was kept)") from None
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        if created:
            _remove_if_empty(folder)
