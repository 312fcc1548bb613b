"""What every command shares: the consoles, the error wrapper, option types and progress bars."""


import functools
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

from ..errors import JointVisionError
from ..markers import DEFAULT_DICTIONARY
from ..sim import SCENE_NAMES


class Console:
    """Plain lines on standard output or standard error (no markup, no wrapping): what every command prints.
    (rich is loaded only for a progress bar, so that --help starts at once.)"""

    def __init__(self, stderr: bool = False) -> None:
        self.stderr = stderr

    def print(self, *objects: object, end: str = "\n") -> None:
        stream = sys.stderr if self.stderr else sys.stdout
        stream.write(" ".join(str(o) for o in objects) + end)
        stream.flush()


err = Console(stderr=True)
out = Console()


#: longest error message printed, characters (a malformed file may hold anything)
MAX_MESSAGE = 600


def one_line(text: str) -> str:
    """``text`` as one printable line of reasonable length."""
    line = "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)
    return line if len(line) <= MAX_MESSAGE else line[: MAX_MESSAGE - 3] + "..."


def quiet_libraries() -> None:
    """Keep OpenCV's, FFmpeg's and numpy's own messages off the console when a command runs (the command's own
    messages say what failed); loaded here, not at start-up, so that --help needs none of them."""
    import os
    import warnings

    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    import av
    import cv2
    import numpy as np

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    av.logging.set_level(None)
    np.seterr(all="ignore")  # overflow in a malformed input is caught by the checks, not printed
    warnings.simplefilter("ignore", RuntimeWarning)


def cli_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn the package's errors, and the system's refusals to read or write a file, into one line on stderr
    and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from .. import stopping

        restore = stopping.install()
        try:
            quiet_libraries()
            return fn(*args, **kwargs)
        except JointVisionError as exc:
            err.print(f"error: {one_line(str(exc))}")
            raise typer.Exit(2) from None
        except BrokenPipeError:  # the output was piped into a program that stopped reading: main() ends quietly
            raise
        except OSError as exc:  # a path too long, a file that vanished, a full disk, no permission
            name = f"{exc.filename}: " if exc.filename else ""
            err.print(f"error: {one_line(name + (exc.strerror or str(exc)))}")
            raise typer.Exit(2) from None
        except MemoryError:
            err.print("error: out of memory (is an input far larger than it should be?)")
            raise typer.Exit(2) from None
        except KeyboardInterrupt as exc:
            raise typer.Exit(interrupted(exc)) from None
        except (typer.Exit, typer.Abort):
            raise
        except Exception as exc:  # a bug: still one line, and what was written so far stays
            cause = stopping.signal_in(exc)
            if cause is not None:  # a signal inside a compiled kernel: a SystemError caused by it
                raise typer.Exit(interrupted(cause)) from None
            err.print(f"internal error: {type(exc).__name__}: {one_line(str(exc))}")
            raise typer.Exit(3) from None
        finally:
            restore()

    return wrapper


def interrupted(exc: KeyboardInterrupt) -> int:
    """Say that a signal (Ctrl-C, SIGTERM, SIGHUP) ended the command; returns the exit code (128 + its number)."""
    from ..stopping import Stopped

    name = f" by {exc.name}" if isinstance(exc, Stopped) else ""
    detail = getattr(exc, "detail", "")  # what the command did to stop (a lab run: where its servos are)
    err.print(one_line(f"interrupted{name}; {detail + '; ' if detail else ''}everything written so far is kept"))
    return exc.exit_code if isinstance(exc, Stopped) else 130


def warn(notes: list[str]) -> None:
    for n in notes:
        err.print(f"warning: {one_line(n)}")


def camera_settings(resolution: str | None, fourcc: str | None, exposure: float | None,
                    autofocus: bool | None) -> Any:
    """The live-camera options as the settings asked of the camera."""
    from ..io.capture import CameraSettings, parse_resolution

    return CameraSettings(parse_resolution(resolution), None, fourcc, exposure, autofocus)


def show_granted(granted: dict[str, object]) -> None:
    """What a live camera runs at (cameras silently refuse or round some requests)."""
    if granted:
        err.print("camera: " + ", ".join(f"{k} {v}" for k, v in granted.items()))


@contextmanager
def progress_bar(name: str, total: int | None) -> Iterator[Callable[..., None]]:
    """A progress bar on stderr, shown from the first update (an error before any work prints its line
    alone); yields ``update(done, info)`` (``update(done, info, total)`` when the total is known late)."""
    prog: Any = None
    task = None

    def update(done: int, info: str, new_total: int | None = None) -> None:
        nonlocal prog, task
        if prog is None:
            from rich.console import Console as RichConsole
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            console = RichConsole(stderr=True, soft_wrap=True, markup=False, highlight=False)
            prog = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("{task.fields[info]}"), TimeRemainingColumn(), console=console, transient=False)
            prog.start()
            task = prog.add_task(name, total=total if new_total is None else new_total, info="")
        prog.update(task, completed=done, info=info, **({} if new_total is None else {"total": new_total}))

    try:
        yield update
    finally:
        if prog is not None:
            prog.stop()


@contextmanager
def frame_counter(name: str, total: int | None, label: str) -> Iterator[Callable[[Any, bool], None]]:
    """A progress bar for 'zero' and 'hinge': yields ``on_frame(frame, used)``, counting frames and used ones."""
    with progress_bar(name, total) as update:
        seen = used = 0

        def on_frame(_frame: Any, ok: bool) -> None:
            nonlocal seen, used
            seen += 1
            used += ok
            update(seen, f"{label} {used}")

        yield on_frame


SourceArg = Annotated[
    str, typer.Argument(help="Camera index (0), video file, image folder, glob ('imgs/*.png') or 'sim'.")
]
CameraOpt = Annotated[
    Path | None,
    typer.Option("--camera", help="Camera file: OpenCV YAML/XML/JSON or ROS camera_info YAML (optional for 'sim')."),
]
JointOpt = Annotated[
    Path | None, typer.Option("--joint", help="Joint file (TOML) written by 'jointvision zero' (and 'hinge').")
]
DictOpt = Annotated[
    str | None,
    typer.Option(
        "--dictionary", help=f"Predefined dictionary name or dictionary YAML file (default {DEFAULT_DICTIONARY})."
    ),
]
ProxOpt = Annotated[int | None, typer.Option("--proximal-id", help="Id of the proximal marker (default 30).", min=0)]
DistOpt = Annotated[int | None, typer.Option("--distal-id", help="Id of the distal marker (default 42).", min=0)]
SizeOpt = Annotated[
    float | None, typer.Option("--marker-mm", help="Marker side in mm, black border included (default 9).")
]
PlatformOpt = Annotated[
    float | None,
    typer.Option("--platform-mm", help="Side of the white platform under each marker, mm (default: marker + 2)."),
]
AxisOpt = Annotated[
    str | None,
    typer.Option(
        "--axis", help="Hinge axis in the proximal marker frame: x, y, z, -x, -y, -z or 'ax,ay,az' (default y)."
    ),
]
FpsOpt = Annotated[float | None, typer.Option("--fps", help="Frame rate of an image sequence, for t_s (frames/s).")]
SimMotionOpt = Annotated[str, typer.Option("--sim-motion", help="sim source: 'smooth' or 'sweep'.")]
SimSceneOpt = Annotated[str, typer.Option("--sim-scene", help=f"sim source: {', '.join(SCENE_NAMES)}.")]
SimDurOpt = Annotated[float, typer.Option("--sim-duration-s", help="sim source: length of the smooth motion, s.")]
SimSeedOpt = Annotated[int, typer.Option("--sim-seed", help="sim source: random seed.", min=0, max=2**63 - 1)]
FramesOpt = Annotated[
    int | None,
    typer.Option("--frames", help="Use only the first N frames (a live camera: 'zero' and 'hinge' take 60).", min=1),
]
ResolutionOpt = Annotated[
    str | None, typer.Option("--resolution", help="Live camera: frame size to ask for, WIDTHxHEIGHT (px).")
]
FourccOpt = Annotated[
    str | None, typer.Option("--fourcc", help="Live camera: pixel format, e.g. MJPG (default from 1280x720) or YUYV.")
]
ExposureOpt = Annotated[
    float | None, typer.Option("--exposure", help="Live camera: fixed exposure in the camera's unit (V4L2: 100 us).")
]
AutofocusOpt = Annotated[
    bool | None, typer.Option("--autofocus/--no-autofocus", help="Live camera: autofocus on or off.")
]
OverwriteOpt = Annotated[bool, typer.Option("--overwrite", help="Replace output files that exist.")]
PageOpt = Annotated[str, typer.Option("--page", help="Paper: A5, A4, Letter, Legal, A3, Tabloid, A2, A1, A0 or "
                                       "WIDTHxHEIGHT in mm.")]


class LiveReport:
    """What a command prints of its live outputs: where each one is as it opens, what it says while the run
    goes on (a client that left, a port in use), what each sent and dropped at the end."""

    def __init__(self) -> None:
        self.opened: list = []

    def on_live(self, sinks: list) -> None:
        self.opened.extend(sinks)
        for s in sinks:
            if s.where:
                err.print(s.where)

    def on_message(self, message: str) -> None:
        err.print(one_line(message))

    def summary(self) -> None:
        for s in self.opened:
            err.print(s.stats.text)
