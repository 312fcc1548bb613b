"""Speed against the video itself: for rendered 4K, 1080p and 640x480 sequences written as MJPEG and H.264,
the frame rate of OpenCV merely reading the file, of the reference work's naive pipeline, and of jointvision
end to end (file to CSV, start-up included), with where the time goes. ``jointvision bench`` prints it."""

from __future__ import annotations

import math
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..camera.model import CameraModel
from ..errors import ConfigError, SourceError
from ..files import claim_folder
from ..io.capture import CameraCapture
from ..io.sinks import CsvSink
from ..io.sources import open_source
from ..io.threads import Latest, threaded
from ..joint.model import JointModel
from ..markers.pose import marker_object_points
from ..pipeline.track import Tracker, track
from ..sim.camera import SimulatedCapture
from ..sim.instrument import look_at
from ..sim.render import Imaging, render
from ..sim.scenes import GEOMETRIES, sim_camera

RESOLUTIONS = {"4k": (3840, 2160), "1080p": (1920, 1080), "480p": (640, 480)}
#: the simulated live camera's loop: frames rendered, and the largest change of the joint angle between two
LIVE_FRAMES, LIVE_STEP_DEG = 8, 2.0
CODECS = ("mjpeg", "h264")


def machine() -> str:
    """Cores and CPU of this machine."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{os.cpu_count()} cores, {model}, Python {platform.python_version()}, OpenCV {cv2.__version__}"


def render_sequence(width: int, height: int, frames: int, seed: int = 0, angles_deg: np.ndarray | None = None
                    ) -> tuple[list[np.ndarray], CameraModel]:
    """Colour frames of the simulated joint swinging +-40 deg at 30 fps (up to 60 deg/s, 2 deg a frame), seen at
    120 mm; or at the joint angles ``angles_deg`` (one frame each)."""

    rng = np.random.default_rng(seed)
    cam = sim_camera(width, height)
    pose = look_at(120.0, 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
    imaging = Imaging(supersample=2, color=True, noise_sigma=2.0)
    angles = 40.0 * np.sin(2 * np.pi * np.arange(frames) / 30.0 / 4.0) if angles_deg is None else angles_deg
    return [render(cam, GEOMETRIES["y"], pose, float(a), imaging, rng).image for a in angles], cam


def write_video(path: Path, frames: list[np.ndarray], codec: str, fps: float = 30.0, jpeg_quality: int = 95
                ) -> Path:
    """MJPEG (OpenCV's own MJPEG writer at ``jpeg_quality``: the FFmpeg backend would ignore it and write about
    quality 45) or H.264 (PyAV's libx264, yuv420p, crf 18)."""
    h, w = frames[0].shape[:2]
    if codec == "mjpeg":
        writer = cv2.VideoWriter(str(path), cv2.CAP_OPENCV_MJPEG, cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
        if not writer.isOpened() or not writer.set(cv2.VIDEOWRITER_PROP_QUALITY, int(jpeg_quality)):
            raise SourceError(f"OpenCV's MJPEG writer cannot write {path} at quality {jpeg_quality}")
        for f in frames:
            writer.write(f)
        writer.release()
        return path
    import av

    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=int(fps))
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.options = {"crf": "18", "preset": "veryfast"}
        for f in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(f, format="bgr24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def opencv_read_fps(path: Path) -> float:
    """Frames per second of ``cv2.VideoCapture`` reading the file and nothing else."""
    t0 = time.perf_counter()
    cap = cv2.VideoCapture(str(path))
    n = 0
    while True:
        ok, _ = cap.read()
        if not ok:
            break
        n += 1
    cap.release()
    return n / (time.perf_counter() - t0)


def naive_fps(path: Path, camera: CameraModel, model: JointModel) -> float:
    """The reference work's pipeline: VideoCapture, the default ArUco detector on the full frame, one
    iterative PnP per marker, R = Rp^T Rd."""
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    detector = cv2.aruco.ArucoDetector(d, cv2.aruco.DetectorParameters())
    obj = marker_object_points(model.marker_mm)
    K, dist = np.array(camera.K), np.array(camera.dist)
    t0 = time.perf_counter()
    cap = cv2.VideoCapture(str(path))
    n = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        corners, ids, _ = detector.detectMarkers(img)
        if ids is not None:
            found = {int(i): c.reshape(4, 2) for c, i in zip(corners, ids.reshape(-1), strict=True)}
            if model.proximal_id in found and model.distal_id in found:
                Rs = []
                for i in (model.proximal_id, model.distal_id):
                    _, rvec, _ = cv2.solvePnP(obj, found[i], K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
                    Rs.append(cv2.Rodrigues(rvec)[0])
                _ = Rs[0].T @ Rs[1]
        n += 1
    cap.release()
    return n / (time.perf_counter() - t0)


@dataclass
class RunResult:
    fps: float
    frames: int
    measured: int
    stages_ms: dict[str, float] = field(default_factory=dict)  # median per frame


def jointvision_run(path: Path, camera: CameraModel, model: JointModel, csv_path: Path) -> RunResult:
    """jointvision end to end: the file opened (the fastest reader for its codec, on its own thread), every
    frame tracked, each row written to the CSV; start-up included."""

    t0 = time.perf_counter()
    source = threaded(open_source(str(path)))
    tracker = Tracker(model, camera)
    sink = CsvSink(csv_path)
    stages: dict[str, list[float]] = {k: [] for k in ("read", "decode", "detect", "refine", "estimate", "write")}
    n = measured = 0
    try:
        for frame, _est, row in track(source, tracker, partial_decode=True):
            w0 = time.perf_counter()
            sink.write(row)
            stages["write"].append((time.perf_counter() - w0) * 1e3)
            stages["read"].append(frame.read_ms)
            stages["decode"].append(frame.decode_ms)
            for k in ("detect", "refine", "estimate"):
                stages[k].append(tracker.last_timing.get(f"{k}_ms", math.nan))
            n += 1
            measured += row.has_angle
    finally:
        source.close()
        sink.close()
    elapsed = time.perf_counter() - t0
    med = {k: float(np.nanmedian(v)) if v and np.isfinite(v).any() else math.nan for k, v in stages.items()}
    return RunResult(n / elapsed, n, measured, med)


@dataclass
class BenchRow:
    resolution: str
    codec: str
    opencv_read_fps: float
    naive_fps: float
    jointvision_fps: float
    frames: int
    measured: int
    stages_ms: dict[str, float]

    @property
    def vs_read(self) -> float:
        return self.jointvision_fps / self.opencv_read_fps

    @property
    def vs_naive(self) -> float:
        return self.jointvision_fps / self.naive_fps


def run_bench(
    out_dir: Path, resolutions: list[str], codecs: list[str], frames: int = 90, repeats: int = 3,
    naive: bool = True, on_result: Callable[[BenchRow], None] | None = None, overwrite: bool = False,
    jpeg_quality: int = 95,
) -> list[BenchRow]:
    """Render, write and time every resolution and codec (median of ``repeats`` runs of each reader, the readers
    taking turns); MJPEG at ``jpeg_quality``."""

    claim_folder(out_dir, ".jointvision-bench",
                  [f"{r}_{c}.{e}" for r in resolutions for c in codecs for e in ("avi", "mp4", "csv")], overwrite)
    model = JointModel()
    rows = []
    for res in resolutions:
        w, h = RESOLUTIONS[res]
        images, cam = render_sequence(w, h, frames)
        for codec in codecs:
            path = write_video(out_dir / f"{res}_{codec}.{'avi' if codec == 'mjpeg' else 'mp4'}", images, codec,
                               jpeg_quality=jpeg_quality)
            # the readers take turns, repeat by repeat: a machine whose speed drifts slows them alike
            reads, naives, runs = [], [], []
            for _ in range(repeats):
                reads.append(opencv_read_fps(path))
                if naive:
                    naives.append(naive_fps(path, cam, model))
                runs.append(jointvision_run(path, cam, model, out_dir / f"{res}_{codec}.csv"))
            read = statistics.median(reads)
            nai = statistics.median(naives) if naive else math.nan
            best = sorted(runs, key=lambda r: r.fps)[len(runs) // 2]
            row = BenchRow(res, codec, read, nai, best.fps, best.frames, best.measured, best.stages_ms)
            rows.append(row)
            if on_result is not None:
                on_result(row)
    return rows


@dataclass
class LiveResult:
    resolution: str
    fps: float
    frames: int
    dropped: int
    latency_p50_ms: float
    latency_p95_ms: float


def live_loop_angles_deg(n: int = LIVE_FRAMES, step_deg: float = LIVE_STEP_DEG) -> np.ndarray:
    """The joint angles of the simulated live camera's loop, as a real joint moves: a swing between two
    turning points, ``n`` frames played forth and back (2 n - 2 a loop), as fast as the files' motion at its
    fastest (markers that jumped back at each loop would be searched for anew there)."""
    forth = step_deg * (n - 1) / math.pi * np.cos(np.pi * np.arange(n) / (n - 1))
    return np.concatenate([forth, forth[-2:0:-1]])


def live_latency(resolution: str, seconds: float = 4.0, fps: float = 30.0, jpeg: bool = True,
                 jpeg_quality: int = 95) -> LiveResult:
    """A simulated camera delivering ``fps`` (MJPG at ``jpeg_quality``: JPEG bytes, decoded once taken for
    processing) tracked live: the latency from capture to angle ready, and the frames dropped because
    processing was busy."""

    w, h = RESOLUTIONS[resolution]
    # each angle of the loop rendered once, played in the loop's order
    angles, order = np.unique(live_loop_angles_deg(), return_inverse=True)
    images, cam = render_sequence(w, h, angles.size, angles_deg=angles)
    cap = SimulatedCapture([images[k] for k in order], fps=fps, stop_after=int(seconds * fps), jpeg=jpeg,
                           jpeg_quality=jpeg_quality)
    source = Latest(CameraCapture(0, capture_factory=lambda i: cap, max_failures=1))
    latencies, n = [], 0
    try:
        for frame, _, row in track(source, Tracker(JointModel(), cam), partial_decode=True):
            if frame.image is None:
                break
            n += 1
            latencies.append(row.latency_ms)
    finally:
        source.close()
    return LiveResult(resolution, fps, n, int(source.dropped_total), float(np.percentile(latencies, 50)),
                      float(np.percentile(latencies, 95)))


def bench(resolutions: str, codecs: str, out_dir: Path | None = None, frames: int = 90, repeats: int = 3,
          naive: bool = True, on_result: Callable[[BenchRow], None] | None = None, overwrite: bool = False,
          jpeg_quality: int = 95) -> list[BenchRow]:
    """'jointvision bench': ``run_bench`` for the comma-separated ``resolutions`` and ``codecs`` (ConfigError for
    an unknown one), its videos in ``out_dir`` or in a temporary folder removed afterwards."""
    res = [r.strip().lower() for r in resolutions.split(",") if r.strip()]
    cod = [c.strip().lower() for c in codecs.split(",") if c.strip()]
    bad = [r for r in res if r not in RESOLUTIONS] + [c for c in cod if c not in CODECS]
    if bad or not res or not cod:
        raise ConfigError(f"unknown resolution or codec {', '.join(bad) or '(none given)'}: use "
                          f"{', '.join(RESOLUTIONS)} and {', '.join(CODECS)}")
    if out_dir is not None:
        return run_bench(out_dir, res, cod, frames, repeats, naive, on_result, overwrite, jpeg_quality)
    with tempfile.TemporaryDirectory() as tmp:
        return run_bench(Path(tmp), res, cod, frames, repeats, naive, on_result, overwrite, jpeg_quality)
