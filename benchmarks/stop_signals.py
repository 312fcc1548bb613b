"""The logs after a stop: 'track sim' with --mcap and --rosbag stopped by SIGTERM, SIGINT and SIGHUP at random
moments of its run (its start included), and killed with SIGKILL then recovered with 'jointvision recover'.

For each stop it prints the signal, the moment (s after the start), the exit code, the CSV's rows and whether
the MCAP passed the indexed reader (its summary and footer read, as many /joint/angle messages as rows) and the
bag opened with rosbags (metadata.yaml in place, as many messages as rows with an angle). For each kill: the
messages recovered, and how many of the rows ready more than one second before the kill they hold.

    python benchmarks/stop_signals.py [--stops 20] [--kills 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import csv
import json
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


def start(folder: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "jointvision", "track", "sim", "--sim-duration-s", "60", "--out",
         str(folder / "a.csv"), "--mcap", str(folder / "run.mcap"), "--rosbag", str(folder / "bag")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def rows_of(folder: Path) -> list[dict]:
    try:
        with (folder / "a.csv").open() as fh:
            return list(csv.DictReader(fh))
    except FileNotFoundError:
        return []


def mcap_angles(path: Path) -> list[int]:
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError("no summary")
        return [json.loads(m.data)["frame"] for *_, m in reader.iter_messages(topics=["/joint/angle"])]


def bag_count(path: Path) -> int:
    with Reader(path) as r:
        return sum(1 for _ in r.messages())


def stop_once(folder: Path, sig: signal.Signals, delay_s: float) -> str:
    proc = start(folder)
    time.sleep(delay_s)
    proc.send_signal(sig)
    code = proc.wait(60)
    rows = rows_of(folder)
    verdict = []
    if (folder / "run.mcap").exists():
        try:
            n = len(mcap_angles(folder / "run.mcap"))
            verdict.append("mcap ok" if n == len(rows) else f"MCAP {n} OF {len(rows)}")
        except Exception as exc:  # noqa: BLE001 - the verdict
            verdict.append(f"MCAP BROKEN ({type(exc).__name__})")
    if (folder / "bag").exists():
        try:
            n = bag_count(folder / "bag")
            want = sum(1 for r in rows if r["angle_deg"])
            verdict.append("bag ok" if n == want else f"BAG {n} OF {want}")
        except Exception as exc:  # noqa: BLE001
            verdict.append(f"BAG BROKEN ({type(exc).__name__})")
    if list(folder.glob(".*.partial")):
        verdict.append("PARTIAL BAG LEFT")
    if not verdict:
        verdict.append("no log begun")
    return f"{sig.name:8s} {delay_s:5.2f} s  exit {code:4d}  rows {len(rows):4d}  " + ", ".join(verdict)


def kill_once(folder: Path, delay_s: float) -> str:
    proc = start(folder)
    time.sleep(delay_s)
    killed = time.monotonic()
    proc.kill()
    proc.wait(60)
    rows = rows_of(folder)
    out = subprocess.run([sys.executable, "-m", "jointvision", "recover", str(folder / "run.mcap")],
                         capture_output=True, text=True)
    frames = mcap_angles(folder / "run-recovered.mcap") if out.returncode == 0 else []
    due = {int(r["frame"]) for r in rows if float(r["ready_time_s"]) < killed - 1.0}
    partial = list(folder.glob(".bag.*.partial"))
    bag = subprocess.run([sys.executable, "-m", "jointvision", "recover", str(partial[0])], capture_output=True,
                         text=True) if partial else None
    return (f"SIGKILL  {delay_s:5.2f} s  rows {len(rows):4d}  mcap recovered {len(frames)} messages, "
            f"{len(due & set(frames))} of the {len(due)} rows ready 1 s before the kill; bag: "
            + (bag.stdout.strip() if bag is not None else "no temporary folder"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--stops", type=int, default=20)
    ap.add_argument("--kills", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.stops):
            folder = Path(tmp) / f"stop{i}"
            folder.mkdir()
            print(stop_once(folder, SIGNALS[i % len(SIGNALS)], rng.uniform(0.3, 5.0)), flush=True)
        for i in range(args.kills):
            folder = Path(tmp) / f"kill{i}"
            folder.mkdir()
            print(kill_once(folder, rng.uniform(4.0, 7.0)), flush=True)


if __name__ == "__main__":
    main()
