"""Speed: detection + estimation per resolution (single thread, frames rendered beforehand), then the end-to-end
comparison of 'jointvision bench' (MJPEG and H.264 files: OpenCV read-only, the naive pipeline, jointvision
from file to CSV).

The joint moves 2 deg per frame (60 deg/s at 30 fps) back and forth over three rendered frames; the first
frame searches the whole image, the others the region around the markers of the frame before.

    python benchmarks/speed.py [--frames 60] [--no-bench]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from jointvision.cli import main as cli_main
from jointvision.joint import JointModel
from jointvision.pipeline import Tracker
from jointvision.sim.render import Imaging, look_at, render
from jointvision.sim.scenes import GEOMETRIES, sim_camera


def processing_table(frames: int) -> None:
    rng = np.random.default_rng(0)
    geom = GEOMETRIES["y"]
    print(f"{'resolution':<12}{'marker px':>10}{'first ms':>10}{'median ms':>11}{'p95 ms':>9}{'fps':>8}")
    for w, h in ((640, 480), (1920, 1080), (3840, 2160)):
        cam = sim_camera(w, h)
        T = look_at(120.0, 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
        images = [render(cam, geom, T, a, Imaging(supersample=2), rng).image for a in (0.0, 2.0, 4.0)]
        tracker = Tracker(JointModel(), cam)
        times = []
        side = 0.0
        for i in range(frames):
            t0 = time.perf_counter()
            est = tracker.process(images[(0, 1, 2, 1)[i % 4]], i / 30)
            times.append((time.perf_counter() - t0) * 1000)
            side = np.mean([d.side_px for d in est.detections])
        t = np.array(times)
        print(f"{w}x{h:<7}{side:10.0f}{t[0]:10.1f}{np.median(t[1:]):11.1f}{np.percentile(t[1:], 95):9.1f}"
              f"{1000 / np.median(t[1:]):8.0f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--no-bench", action="store_true", help="only the processing table")
    args = ap.parse_args()
    processing_table(args.frames)
    if not args.no_bench:
        print()
        cli_main(["bench"])


if __name__ == "__main__":
    main()
