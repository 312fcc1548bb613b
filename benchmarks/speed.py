"""Speed: detection + estimation per resolution (single thread, frames rendered beforehand), the decoding of one
JPEG frame (whole, down to the tracked region's bottom, the region only), then the end-to-end
comparison of 'jointvision bench' (MJPEG and H.264 files: OpenCV read-only, the naive pipeline, jointvision
from file to CSV).

The joint moves 2 deg per frame (60 deg/s at 30 fps) back and forth over three rendered frames; the first
frame searches the whole image, the others the region around the markers of the frame before.

    python benchmarks/speed.py [--frames 60] [--no-bench]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from jointvision.cli import main as cli_main
from jointvision.io.jpeg import decode_gray, decode_gray_region, decode_gray_top
from jointvision.joint import JointModel
from jointvision.pipeline.track import Tracker
from jointvision.sim.instrument import look_at
from jointvision.sim.render import Imaging, render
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


def decoding_table(repeats: int) -> None:
    """One simulated colour frame as a JPEG at quality 95 (a camera's MJPG frame), decoded to grey on one
    thread: OpenCV in colour (what ``VideoCapture.read`` does), whole, the rows down to the bottom of the region
    tracking asks for (the markers still: no room for motion but the spare pixels), and that region only
    (median ms)."""
    print(f"{'resolution':<12}{'region px':>20}{'opencv ms':>11}{'whole ms':>10}{'top rows ms':>13}{'region ms':>11}")
    for w, h in ((640, 480), (1920, 1080), (3840, 2160)):
        cam = sim_camera(w, h)
        T = look_at(120.0, 22.0, 30.0, 0.0, (8.0, 0.0, 0.0))
        rng = np.random.default_rng(1)
        image = render(cam, GEOMETRIES["y"], T, 0.0, Imaging(supersample=2, color=True, noise_sigma=2.0), rng).image
        data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
        tracker = Tracker(JointModel(), cam)
        for i in range(2):
            tracker.process(decode_gray(data), i / 30)
        box = tracker.box_needed(8)
        if box is None:
            print(f"{w}x{h:<7} the markers were not tracked")
            continue
        ways = {"opencv": (cv2.imdecode, np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR),
                "whole": (decode_gray, data), "top": (decode_gray_top, data, box[3]),
                "region": (decode_gray_region, data, box)}
        times: dict[str, list[float]] = {k: [] for k in ways}
        for _ in range(repeats):  # the ways take turns: a machine whose speed drifts slows them alike
            for k, (f, *args) in ways.items():
                t0 = time.perf_counter()
                f(*args)
                times[k].append((time.perf_counter() - t0) * 1e3)
        med = {k: float(np.median(v)) for k, v in times.items()}
        region = f"{box[2] - box[0]}x{box[3] - box[1]}+{box[0]}+{box[1]}"
        print(f"{w}x{h:<7}{region:>20}{med['opencv']:11.2f}{med['whole']:10.2f}{med['top']:13.2f}{med['region']:11.2f}",
              flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--no-bench", action="store_true", help="only the processing and decoding tables")
    args = ap.parse_args()
    processing_table(args.frames)
    print()
    decoding_table(args.frames)
    if not args.no_bench:
        print()
        cli_main(["bench"])


if __name__ == "__main__":
    main()
