"""'jointvision latency SOURCE': a camera's delay from light to the host's time stamp, measured with the screen
as the light (``camera.latency`` for the method).

A live camera (an index) films a page the tool serves (``live.flash``), opened on a screen of this computer;
``sim`` films a simulated screen with a simulated camera whose latency is known (``sim.screen``), the check of
the analysis against the truth. The result goes to a TOML file (``latency_s`` and the delays' statistics) and
the flips one per row to a CSV beside it.
"""

from __future__ import annotations

import csv
import datetime as dt
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import tomli_w

from .. import stopping
from ..camera.latency import Flip, LatencyResult, flash_schedule, frame_level, measure_latency
from ..errors import ConfigError, SourceError
from ..files import Fields, Outputs, atomic_write, check_integer, check_number, read_toml, write_text_atomic
from ..io.capture import MAX_CAMERA_INDEX, MAX_LATENCY_S, CameraCapture, CameraSettings
from ..live.flash import FlashPage
from ..sim.screen import FlashingScreen, ScreenCamera

#: the per-flip table's columns
COLUMNS = ("flip", "flip_time_s", "bright", "frame", "frame_time_s", "delay_s")

Say = Callable[[str], None]
Progress = Callable[[int, int], None]


def _quiet(_: str) -> None:
    pass


@dataclass(frozen=True)
class LatencySettings:
    """``flashes`` flips at random intervals of ``min_interval_s``-``max_interval_s``; ``display_latency_s``:
    the screen's own delay (refresh and input lag), subtracted when known; the simulator's camera
    (``sim_camera_latency_s``, ``sim_fps``, ``sim_exposure_s``: default half the frame period)."""

    flashes: int = 40
    min_interval_s: float = 0.5
    max_interval_s: float = 0.9
    display_latency_s: float = 0.0
    seed: int = 0
    sim_camera_latency_s: float = 0.08
    sim_fps: float = 30.0
    sim_exposure_s: float | None = None

    def __post_init__(self) -> None:
        check_integer(self.flashes, "--flashes", lo=6, hi=10_000)
        check_number(self.min_interval_s, "--min-interval-s", lo=0.1, hi=60.0)
        check_number(self.max_interval_s, "--max-interval-s", lo=self.min_interval_s, hi=60.0)
        check_number(self.display_latency_s, "--display-latency-s", lo=0.0, hi=1.0)
        check_number(self.sim_camera_latency_s, "--sim-camera-latency-s", lo=0.0, hi=1.5)
        check_number(self.sim_fps, "--sim-fps", lo=1.0, hi=1000.0)
        if self.sim_exposure_s is not None:
            check_number(self.sim_exposure_s, "--sim-exposure-s", lo=1e-5, hi=1.0 / self.sim_fps)


@dataclass
class LatencyRun:
    """The measurement (``result``, its ``latency_s`` less ``display_latency_s``: ``camera_latency_s``), what
    it was measured on and, for the simulator, the true latency; the files written."""

    result: LatencyResult
    camera_latency_s: float
    source: str
    truth_s: float | None
    files: list[Path]


def _sim_frames(s: LatencySettings, offsets: list[float]) -> tuple[list[float], list[float], list[Flip]]:
    lead = 1.0
    screen = FlashingScreen([lead + t for t in offsets], display_latency_s=s.display_latency_s)
    cam = ScreenCamera(screen, lead + offsets[-1] + 1.0 + s.sim_camera_latency_s, fps=s.sim_fps,
                       latency_s=s.sim_camera_latency_s, exposure_s=s.sim_exposure_s, seed=s.seed)
    t, lv = [], []
    for f in cam:
        t.append(f.arrival_s)
        lv.append(frame_level(f.image))
    return t, lv, screen.flips


def _camera_frames(index: int, camera: CameraSettings | None, offsets: list[float], host: str, port: int,
                   say: Say, progress: Progress | None, wait_s: float,
                   capture_factory: Callable[[int], object] | None) -> tuple[list[float], list[float], list[Flip]]:
    if index > MAX_CAMERA_INDEX:
        raise SourceError(f"camera index {index} is out of range (0..{MAX_CAMERA_INDEX})")
    src = CameraCapture(index, camera, capture_factory=capture_factory)
    page = FlashPage(offsets, host, port)
    try:
        if page.warning:
            say(page.warning)
        say(f"open {page.url} on this computer's screen, in front of camera {index}, and press Start "
            f"({len(offsets)} flashes, about {offsets[-1] + 2:.0f} s)")
        t: list[float] = []
        lv: list[float] = []
        waited = time.monotonic()
        end = math.inf
        with stopping.checked():
            for frame in src:
                stopping.check()
                if frame.image is None and "stopped delivering" in frame.error:
                    raise SourceError(frame.error)
                if not page.started.is_set():
                    if time.monotonic() - waited > wait_s:
                        raise SourceError(f"nobody pressed Start on {page.url} within {wait_s:.0f} s")
                    continue
                if math.isinf(end):
                    end = page.start_s + page.lead_s + offsets[-1] + 2.0
                if frame.image is None:
                    continue
                t.append(frame.arrival_s)
                lv.append(frame_level(frame.image))
                if progress is not None:
                    progress(len(page.flips), len(offsets))
                flips = page.flips
                if frame.arrival_s > end or (page.done.is_set() and flips and frame.arrival_s > flips[-1].t_s + 1.0):
                    break
        return t, lv, page.flips
    finally:
        page.close()
        src.close()  # type: ignore[attr-defined]


def write_latency(run: LatencyRun, settings: LatencySettings, out: Path, table: Path | None) -> None:
    """The TOML result (``out``) and the per-flip table (``table``, CSV)."""
    r = run.result
    doc: dict[str, object] = {
        "latency_s": round(run.camera_latency_s, 6),
        "uncertainty_s": round(r.uncertainty_s, 6),
        "source": run.source,
        "measured_at": dt.datetime.now(dt.UTC).astimezone().isoformat(timespec="seconds"),
        "method": "screen flashes filmed by the camera: mean of (level crossing - flip), see docs/latency.md",
        "display_latency_s": settings.display_latency_s,
        "delay_with_display_s": round(r.latency_s, 6),
        "median_delay_s": round(r.median_delay_s, 6),
        "p25_delay_s": round(r.p25_delay_s, 6),
        "p75_delay_s": round(r.p75_delay_s, 6),
        "min_delay_s": round(r.min_delay_s, 6),
        "max_delay_s": round(r.max_delay_s, 6),
        "rise_delay_s": round(r.rise_s, 6),
        "fall_delay_s": round(r.fall_s, 6),
        "frame_period_s": round(r.frame_period_s, 6),
        "flashes": r.flashes,
        "outliers": r.outliers,
        "missed": r.missed,
        "dark_level": round(r.dark_level, 1),
        "bright_level": round(r.bright_level, 1),
    }
    if run.truth_s is not None:
        doc["sim_camera_latency_s"] = run.truth_s
    write_text_atomic(out, "# jointvision latency: a camera's delay from light to host time stamp\n"
                      + tomli_w.dumps({k: v for k, v in doc.items() if not isinstance(v, float) or math.isfinite(v)}))
    if table is not None:
        def write(p: Path) -> None:
            with p.open("w", newline="", encoding="utf-8") as fh:
                w = csv.writer(fh, lineterminator="\n")
                w.writerow(COLUMNS)
                for k, d in enumerate(r.delays):
                    w.writerow([k, f"{d.flip.t_s:.6f}", int(d.flip.bright), d.frame,
                                "" if d.frame < 0 else f"{d.frame_t_s:.6f}",
                                "" if d.frame < 0 else f"{d.delay_s:.6f}"])

        atomic_write(table, write)


def load_latency(path: str | Path) -> float:
    """The camera's latency (s) from a latency file written by 'jointvision latency' (its ``latency_s``)."""
    f = Fields(read_toml(path, "latency file", " (write one with 'jointvision latency')"), path)
    return f.number("latency_s", lo=0.0, hi=MAX_LATENCY_S)


def camera_latency_s(latency_file: str | Path | None, camera_latency_ms: float = 0.0) -> float:
    """A camera's latency (s) as a command is given it: ``--latency FILE`` (``load_latency``) or
    ``--camera-latency-ms``, not both; ConfigError for both or for a latency out of range."""
    if latency_file is not None:
        if camera_latency_ms:
            raise ConfigError("give --latency or --camera-latency-ms, not both")
        return load_latency(latency_file)
    check_number(camera_latency_ms, "--camera-latency-ms", lo=0.0, hi=MAX_LATENCY_S * 1e3)
    return camera_latency_ms * 1e-3


def measure(spec: str, out: Path | None = Path("latency.toml"), settings: LatencySettings | None = None,
            camera: CameraSettings | None = None, host: str = "127.0.0.1", port: int = 8770,
            overwrite: bool = False, say: Say = _quiet, progress: Progress | None = None,
            wait_s: float = 300.0, capture_factory: Callable[[int], object] | None = None) -> LatencyRun:
    """'jointvision latency SOURCE' (``sim`` or a camera index): the flashes shown and filmed, the latency
    measured, written to ``out`` (TOML) and its per-flip table beside it (``out`` with ``.csv``). A camera is
    opened through OpenCV's VideoCapture (``capture_factory`` stands in for it in tests); Start has to be
    pressed on the page within ``wait_s``."""
    s = settings or LatencySettings()
    text = str(spec).strip()
    if text.lower() != "sim" and not (text.isascii() and text.isdigit()):
        raise ConfigError(f"latency SOURCE {text!r}: give a live camera's index (0) or 'sim'; video and image "
                          "files carry no capture time to measure")
    table = None if out is None else Path(out).with_suffix(".csv")
    if out is not None:
        if Path(out).suffix.lower() != ".toml":
            raise ConfigError(f"--out {out}: give a .toml file (the per-flip table goes beside it as .csv)")
        outputs = Outputs([], overwrite)
        outputs.add(out)
        outputs.add(table)  # type: ignore[arg-type]
        outputs.check()
    offsets = flash_schedule(s.flashes, s.min_interval_s, s.max_interval_s, s.seed)
    if text.lower() == "sim":
        t, lv, flips = _sim_frames(s, offsets)
        source, truth = "sim", s.sim_camera_latency_s
    else:
        t, lv, flips = _camera_frames(int(text), camera, offsets, host, port, say, progress, wait_s,
                                      capture_factory)
        source, truth = f"camera {int(text)}", None
    result = measure_latency(t, lv, flips)
    run = LatencyRun(result, result.latency_s - s.display_latency_s, source, truth,
                     [] if out is None else [Path(out), table])  # type: ignore[list-item]
    if out is not None:
        write_latency(run, s, Path(out), table)
    return run
