"""The live outputs of 'track': what they cost the estimator, and how fast the stream arrives.

1. Streaming sinks at 30 fps: frames of the simulator (with their estimates) handed at 30 fps to every sink at
   once (ZeroMQ PUB with a subscriber reading, UDP with a receiver, MCAP, ROS 2 bag, the web view with a page
   watching the MJPEG stream and the events); printed per sink and in all: the median, 95th percentile and
   largest time ``put`` took on the estimator's thread (target: < 1 ms median in all), and what each dropped.
2. The web view and a slow client: the tracker run as fast as it goes on the same frames, without the web
   view, with it and a client reading at full speed, and with it and a client that reads 2 kB every 0.1 s
   (frames per second, the median time per frame and the estimator thread's CPU time per frame; target: the
   same within the run-to-run spread).
3. Loopback latency: ZeroMQ and UDP, from ``put`` to the subscriber's receive (``sent_time_s``) and from the
   frame's capture (``stamp``) to the receive.

    python benchmarks/live.py [--frames 300] [--track-frames 60]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from jointvision.io.frame import Frame
from jointvision.joint.model import load_model
from jointvision.live.logs import McapSink, RosbagSink
from jointvision.live.messages import SessionClock
from jointvision.live.publish import UdpPublisher, ZmqPublisher
from jointvision.live.web import LiveView
from jointvision.pipeline.track import Tracker, track
from jointvision.sim.motion import Motion
from jointvision.sim.source import SimSource


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


class Reader(threading.Thread):
    """An HTTP client of the web view reading ``path``: at full speed, or ``chunk`` bytes every ``pause_s``."""

    def __init__(self, port: int, path: str, chunk: int = 65536, pause_s: float = 0.0) -> None:
        super().__init__(daemon=True)
        self.port, self.path, self.chunk, self.pause_s = port, path, chunk, pause_s
        self.bytes = 0
        self.stop = threading.Event()
        self.start()

    def run(self) -> None:
        s = socket.socket()
        if self.pause_s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.connect(("127.0.0.1", self.port))
        s.sendall(f"GET {self.path} HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\n\r\n".encode())
        s.settimeout(1.0)
        while not self.stop.is_set():
            try:
                data = s.recv(self.chunk)
            except TimeoutError:
                continue
            except OSError:
                break
            if not data:
                break
            self.bytes += len(data)
            if self.pause_s:
                time.sleep(self.pause_s)
        s.close()


def sim_frames(n: int) -> tuple[list, list, list, object, object]:
    model, _ = load_model(None)
    src = SimSource(Motion(kind="smooth", duration_s=n / 30.0, amplitude_deg=40.0), "y", "near", 1)
    out = list(track(src, Tracker(model, src.camera)))
    return [f for f, _, _ in out], [e for _, e, _ in out], [r for _, _, r in out], src.camera, model


def streaming_cost(frames: list, ests: list, rows: list, camera, model, n: int, folder: Path) -> None:
    import zmq

    clock = SessionClock()
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    sinks = {
        "publish": ZmqPublisher(endpoint, clock=clock),
        "udp": UdpPublisher(f"127.0.0.1:{rx.getsockname()[1]}", clock=clock),
        "mcap": McapSink(folder / "run.mcap", camera, model, clock=clock),
        "rosbag": RosbagSink(folder / "bag", clock=clock),
        "live view": LiveView(camera, lambda: model, port=0),
    }
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(endpoint)
    latency = {"publish": [], "udp": []}
    capture = {"publish": [], "udp": []}
    stop = threading.Event()

    def receive(name, get):
        while not stop.is_set():
            data = get()
            if data is None:
                continue
            now = time.time()
            m = json.loads(data)
            latency[name].append((now - m["sent_time_s"]) * 1e3)
            capture[name].append((now - m["stamp"]) * 1e3)

    def zmq_get():
        return sub.recv() if sub.poll(200) else None

    def udp_get():
        try:
            return rx.recv(65536)
        except TimeoutError:
            return None

    threads = [threading.Thread(target=receive, args=a, daemon=True) for a in (("publish", zmq_get),
                                                                             ("udp", udp_get))]
    for t in threads:
        t.start()
    view = sinks["live view"]
    page = [Reader(view.port, "/stream.mjpg"), Reader(view.port, "/events")]
    time.sleep(0.5)  # the subscriber joins, the page connects
    cost = {k: [] for k in sinks}
    total = []
    t0 = time.monotonic()
    for i in range(n):
        k = i % len(frames)
        wait = t0 + i / 30.0 - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        now = time.monotonic()
        row = rows[k]
        row.capture_time_s = now
        frame = Frame(frames[k].image, i / 30.0, i, arrival_s=now)
        a = time.perf_counter()
        for name, s in sinks.items():
            b = time.perf_counter()
            s.put(frame, ests[k], row)
            cost[name].append((time.perf_counter() - b) * 1e3)
        total.append((time.perf_counter() - a) * 1e3)
    time.sleep(0.5)
    stop.set()
    for t in threads:
        t.join()
    for r in page:
        r.stop.set()
    for s in sinks.values():
        s.close()
    sub.close(0)
    rx.close()
    size = (folder / "run.mcap").stat().st_size / 1e6
    print(f"\n1. streaming sinks at 30 fps, {n} frames of {frames[0].image.shape[1]}x{frames[0].image.shape[0]}: "
          "time put() takes on the estimator's thread, ms")
    print(f"{'sink':<12}{'median':>9}{'p95':>9}{'max':>9}   sent / dropped")
    for name, values in cost.items():
        st = sinks[name].stats
        print(f"{name:<12}{statistics.median(values):9.3f}{pct(values, 95):9.3f}{max(values):9.3f}   "
              f"{st.sent} / {st.dropped}" + (f"  ({st.note})" if name == "mcap" and st.note else ""))
    med = statistics.median(total)
    print(f"{'all five':<12}{med:9.3f}{pct(total, 95):9.3f}{max(total):9.3f}   target < 1 ms median: "
          f"{'met' if med < 1.0 else 'NOT met'}")
    print(f"   (MCAP file {size:.1f} MB; the page read {page[0].bytes / 1e6:.1f} MB of MJPEG, "
          f"{page[1].bytes / 1e3:.0f} kB of events)")
    print("\n3. loopback latency, ms (median / p95 / max)")
    for name in ("publish", "udp"):
        lat, cap = latency[name], capture[name]
        print(f"{name:<8} put -> received {statistics.median(lat):7.3f} / {pct(lat, 95):7.3f} / {max(lat):7.3f}"
              f"   capture -> received {statistics.median(cap):7.3f} / {pct(cap, 95):7.3f}   ({len(lat)} messages)")


def estimator_run(frames: list, camera, model, n: int, client: str | None) -> tuple[float, float, float, int]:
    """(frames per second over the run, median per-frame time ms, the estimator thread's CPU ms per frame,
    pictures drawn) of tracking ``n`` frames as fast as it goes, with the web view and a client or without."""
    view = LiveView(camera, lambda: model, port=0) if client is not None else None
    readers = []
    if view is not None:
        fast = client == "fast"
        readers = [Reader(view.port, "/stream.mjpg", 65536 if fast else 2048, 0.0 if fast else 0.1),
                   Reader(view.port, "/events", 65536 if fast else 2048, 0.0 if fast else 0.1)]
        time.sleep(0.3)
    tracker = Tracker(model, camera)
    src = [Frame(frames[i % len(frames)].image, i / 30.0, i) for i in range(n)]
    per_frame = []
    t0, c0 = time.perf_counter(), time.thread_time()
    last = t0
    for frame, est, row in track(src, tracker):
        if view is not None:
            view.put(frame, est, row)
        now = time.perf_counter()
        per_frame.append((now - last) * 1e3)
        last = now
    wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    shown = 0
    if view is not None:
        for r in readers:
            r.stop.set()
        view.close()
        shown = view.stats.sent
    return n / wall, statistics.median(per_frame), cpu / n * 1e3, shown


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--frames", type=int, default=300, help="frames handed to the sinks at 30 fps")
    ap.add_argument("--track-frames", type=int, default=60, help="frames tracked per run in part 2")
    ap.add_argument("--repeats", type=int, default=3, help="runs per case in part 2 (median printed)")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}")
    frames, ests, rows, camera, model = sim_frames(30)
    with tempfile.TemporaryDirectory() as tmp:
        streaming_cost(frames, ests, rows, camera, model, args.frames, Path(tmp))
    print(f"\n2. the estimator with the web view, {args.track_frames} frames as fast as it goes, {args.repeats} runs "
          "per case taken in turn (medians; the per-frame median and the estimator thread's CPU time are the "
          "figures least disturbed by other load on the machine)")
    cases = (("no web view", None), ("web view, fast client", "fast"), ("web view, slow client", "slow"))
    runs: dict[str, list] = {label: [] for label, _ in cases}
    for _ in range(args.repeats):
        for label, client in cases:
            runs[label].append(estimator_run(frames, camera, model, args.track_frames, client))
    print(f"{'':<24}{'fps':>7}{'per frame ms':>14}{'thread CPU ms':>15}{'pictures':>10}")
    base = None
    for label, _ in cases:
        r = runs[label]
        fps, frame_ms, cpu_ms = (statistics.median(x[k] for x in r) for k in range(3))
        base = base or frame_ms
        print(f"{label:<24}{fps:7.1f}{frame_ms:14.1f}{cpu_ms:15.1f}{statistics.median(x[3] for x in r):10.0f}"
              f"   per frame {frame_ms / base:4.2f}x")

if __name__ == "__main__":
    main()
