"""The speed benchmark: jointvision against OpenCV merely reading the same video."""


from pathlib import Path
from typing import Annotated

import typer

from .common import OverwriteOpt, cli_errors, out


def register(app: typer.Typer) -> None:
    app.command()(bench)


@cli_errors
def bench(
    frames: Annotated[int, typer.Option("--frames", help="Frames per sequence (30 fps).", min=10, max=3000)] = 90,
    repeats: Annotated[int, typer.Option("--repeats", help="Runs of each reader; the median is shown.", min=1,
                                         max=20)] = 3,
    resolutions: Annotated[str, typer.Option("--resolutions", help="Comma separated: 4k, 1080p, 480p.")] = (
        "4k,1080p,480p"),
    codecs: Annotated[str, typer.Option("--codecs", help="Comma separated: mjpeg, h264.")] = "mjpeg,h264",
    naive: Annotated[bool, typer.Option("--naive/--no-naive", help="Also time the reference work's pipeline.")] = True,
    live: Annotated[bool, typer.Option("--live/--no-live", help="Also the latency of a simulated camera.")] = True,
    jpeg_quality: Annotated[int, typer.Option("--jpeg-quality", help="JPEG quality of the MJPEG files (OpenCV's "
                                              "MJPEG writer: at 95 as large as libjpeg's) and of the simulated "
                                              "camera's frames, as a camera's MJPG setting.", min=10,
                                              max=100)] = 95,
    out_dir: Annotated[Path | None, typer.Option("--out", "--out-dir", help="Keep the videos and CSVs in this "
                                                 "folder (--out-dir: the old spelling).")] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Render 4K, 1080p and 640x480 sequences of the simulated joint, write them as MJPEG and H.264, and print
    for each the frame rate of OpenCV merely reading the file, of the reference work's naive pipeline
    (full-frame default detector, per-marker PnP) and of jointvision end to end (file to CSV, start-up
    included), the ratios, and where jointvision's time goes (median ms per frame)."""
    from ..app.bench import bench, live_latency, machine

    out.print(f"machine: {machine()}")
    out.print(f"MJPEG frames at JPEG quality {jpeg_quality}; H.264 by libx264 at crf 18")
    out.print(f"{'video':<13}{'read-only':>10}{'naive':>8}{'jointvision':>12}{'x read':>8}{'x naive':>8}"
              f"{'measured':>10}   stages ms/frame: read decode | detect refine estimate write")

    def show(r: object) -> None:
        s = r.stages_ms  # type: ignore[attr-defined]
        out.print(f"{r.resolution + ' ' + r.codec:<13}{r.opencv_read_fps:8.1f}  {r.naive_fps:6.1f}  "  # type: ignore[attr-defined]
                  f"{r.jointvision_fps:10.1f}  {r.vs_read:6.2f}  {r.vs_naive:6.2f}  "  # type: ignore[attr-defined]
                  f"{r.measured:>4}/{r.frames:<4}   {s['read']:5.1f} {s['decode']:6.1f} | {s['detect']:6.1f} "  # type: ignore[attr-defined]
                  f"{s['refine']:6.1f} {s['estimate']:8.1f} {s['write']:5.2f}")

    rows = bench(resolutions, codecs, out_dir, frames, repeats, naive, show, overwrite, jpeg_quality)
    out.print("fps: frames per second (median of the runs); x read: jointvision / OpenCV read-only, "
              "x naive: jointvision / naive pipeline; read and decode run on the reader thread beside the rest")
    out.print("targets: 4k mjpeg >= 1.5x read and >= 3x naive; 1080p mjpeg >= 1.5x read; 4k h264 >= 1.0x read")
    if live:
        out.print("live: a simulated MJPG camera at 30 fps (frame period 33.3 ms), tracked as it delivers")
        out.print(f"{'camera':<10}{'frames':>8}{'dropped':>9}{'latency p50 ms':>16}{'p95 ms':>9}")
        for r in dict.fromkeys(row.resolution for row in rows):
            lv = live_latency(r, jpeg_quality=jpeg_quality)
            out.print(f"{r:<10}{lv.frames:8d}{lv.dropped:9d}{lv.latency_p50_ms:16.1f}{lv.latency_p95_ms:9.1f}")
        out.print("target: latency p95 below one frame period (33.3 ms); frames that come while one is processed "
                  "are dropped, never queued")
