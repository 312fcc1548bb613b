"""Batch processing against 'track' run on each recording one after the other, on this machine.

Eight short simulated recordings (MJPEG, 640x480, 2 s at 30 fps, a different view each) are tracked (a) by
'jointvision track' once per recording, one after the other, and (b) by one 'jointvision batch' (one process
per core), each as the command a user types (start-up included): --repeats pairs of runs, their order
alternating, and the median of the pairs' ratios (the machine's load average is printed: on a shared machine
it varies). Then the same batch on a Dask LocalCluster, and a batch killed half way (SIGTERM once a third of
the recordings are complete) and run again. Printed: the times and their ratio (target <= 0.65 on 2 cores),
whether every CSV equals track's (apart from the timing columns), and what the re-run after the kill
recomputed.

    python benchmarks/batch.py [--recordings 8] [--seconds 2] [--repeats 3] [--jobs N]
"""

from __future__ import annotations

import argparse
import csv
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from jointvision.app.batch import KEY_SUFFIX, read_results
from jointvision.app.bench import machine
from jointvision.joint.model import JointModel, save_joint
from jointvision.sim.recordings import render_motion, small_scene, write_camera, write_video

CLI = [sys.executable, "-c", "from jointvision.cli import main; main()"]


def load() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "-"


def run(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(CLI + args, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def sequential(root: Path, names: list[str], out: Path) -> float:
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    t0 = time.perf_counter()
    for n in names:
        run(["track", str(root / f"{n}.avi"), "--camera", str(root / "camera.yaml"), "--joint",
             str(root / "joint.toml"), "--out", str(out / f"{n}.csv")])
    return time.perf_counter() - t0


def batch(manifest: Path, out: Path, *extra: str) -> float:
    shutil.rmtree(out, ignore_errors=True)
    return run(["batch", str(manifest), "--out", str(out), *extra])


def same(a: Path, b: Path, names: list[str]) -> bool:
    return all(read_results(a / f"{n}.csv") == read_results(b / f"{n}.csv") for n in names)


def kill_and_resume(manifest: Path, out: Path, names: list[str], reference: Path) -> dict[str, object]:
    shutil.rmtree(out, ignore_errors=True)
    proc = subprocess.Popen(CLI + ["batch", str(manifest), "--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    target = max(1, len(names) // 3)
    while proc.poll() is None and len(list(out.glob(f"*{KEY_SUFFIX}"))) < target:
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    proc.wait()
    time.sleep(0.5)
    done = {p.name[: -len(KEY_SUFFIX)]: (out / f"{p.name[: -len(KEY_SUFFIX)]}.csv").stat().st_mtime_ns
            for p in out.glob(f"*{KEY_SUFFIX}")}
    t = run(["batch", str(manifest), "--out", str(out)])
    with (out / "summary.csv").open(newline="") as fh:
        states = {r["name"]: r["state"] for r in csv.DictReader(fh)}
    untouched = all((out / f"{n}.csv").stat().st_mtime_ns == m for n, m in done.items())
    return {"complete at the kill": len(done), "unchanged on re-run": sum(v == "unchanged" for v in states.values()),
            "recomputed": sum(v == "done" for v in states.values()), "completed ones untouched": untouched,
            "equal to uninterrupted": same(out, reference, names), "re-run s": t}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=2.0, help="length of each recording")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=None, help="batch processes (default: one per core)")
    ap.add_argument("--keep", type=Path, default=None, help="folder to keep the recordings and results in")
    args = ap.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="jointvision-batch-bench-"))
    root.mkdir(parents=True, exist_ok=True)
    scene = small_scene(640, 480, supersample=2)
    write_camera(root / "camera.yaml", scene)
    save_joint(JointModel(), root / "joint.toml")
    frames = int(round(args.seconds * 30))
    names = [f"rec{i}" for i in range(args.recordings)]
    for i, n in enumerate(names):
        if not (root / f"{n}.avi").exists():
            write_video(root / f"{n}.avi", render_motion(frames, seed=i, scene=scene))
    manifest = root / "manifest.csv"
    with manifest.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["source", "camera", "joint", "name"])
        for n in names:
            w.writerow([f"{n}.avi", "camera.yaml", "joint.toml", n])
    extra = ["--jobs", str(args.jobs)] if args.jobs else []
    print(machine())
    print(f"{len(names)} recordings of {frames} frames (640x480 MJPEG), median of {args.repeats} runs")
    print(f"load average before: {load()}")
    seq_t, bat_t = [], []
    for i in range(args.repeats):  # in pairs, the order alternating: the machine's other load hits both alike
        if i % 2:
            bat_t.append(batch(manifest, root / "batch", *extra))
            seq_t.append(sequential(root, names, root / "track"))
        else:
            seq_t.append(sequential(root, names, root / "track"))
            bat_t.append(batch(manifest, root / "batch", *extra))
    seq, bat = statistics.median(seq_t), statistics.median(bat_t)
    ratios = [b / s for s, b in zip(seq_t, bat_t, strict=True)]
    identical = same(root / "track", root / "batch", names)
    dask_t = batch(manifest, root / "dask", "--dask", "local", *extra)
    dask_identical = same(root / "track", root / "dask", names)
    resume = kill_and_resume(manifest, root / "resume", names, root / "track")
    print()
    print("| run | time s | per recording s | frames/s |")
    print("|---|---|---|---|")
    total = frames * len(names)
    for label, t in (("track, one after the other", seq), ("batch (local pool)", bat), ("batch --dask local", dask_t)):
        print(f"| {label} | {t:.1f} | {t / len(names):.2f} | {total / t:.1f} |")
    print(f"\nruns (s): track {', '.join(f'{t:.1f}' for t in seq_t)}; batch {', '.join(f'{t:.1f}' for t in bat_t)}; "
          f"ratio per pair {', '.join(f'{r:.2f}' for r in ratios)}; load average after: {load()}")
    print()
    print("| target | measured | met |")
    print("|---|---|---|")
    ratio = statistics.median(ratios)
    met = "yes" if ratio <= 0.65 else "no"
    print(f"| batch / sequential track <= 0.65 (median of the pairs) | {ratio:.2f} | {met} |")
    print(f"| identical CSVs (apart from timing columns) | {identical} | {'yes' if identical else 'no'} |")
    print(f"| Dask LocalCluster: identical CSVs | {dask_identical} | {'yes' if dask_identical else 'no'} |")
    ok = resume["completed ones untouched"] and resume["equal to uninterrupted"] and (
        resume["unchanged on re-run"] == resume["complete at the kill"])
    print(f"| kill (SIGTERM) and re-run: equal results, completed ones not recomputed | "
          f"{resume['complete at the kill']} complete at the kill, {resume['unchanged on re-run']} skipped, "
          f"{resume['recomputed']} recomputed, equal {resume['equal to uninterrupted']} | {'yes' if ok else 'no'} |")
    if args.keep is None:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
