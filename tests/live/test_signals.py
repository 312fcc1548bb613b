"""The logs are whole after any catchable signal: 'track' stopped by SIGINT, SIGTERM or SIGHUP at a random moment
of its run leaves an MCAP with its summary and footer (the indexed reader reads it) and a finished ROS 2 bag (its
metadata.yaml in place, rosbags opens it), with as many messages as the CSV has rows; stopped while it starts
(the logs being opened), it leaves either no log or whole ones."""

from __future__ import annotations

import csv
import random
import signal
import subprocess
import sys
import time

import pytest

mcap_reader = pytest.importorskip("mcap.reader")
pytest.importorskip("rosbags")

#: (signal, seed of the moment it is sent)
CASES = [(signal.SIGTERM, 1), (signal.SIGTERM, 2), (signal.SIGINT, 3), (signal.SIGHUP, 4), (signal.SIGHUP, 5)]


def start(tmp_path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "jointvision", "track", "sim", "--sim-duration-s", "60", "--out",
         str(tmp_path / "a.csv"), "--mcap", str(tmp_path / "run.mcap"), "--rosbag", str(tmp_path / "bag")],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, sig: signal.Signals) -> str:
    try:
        proc.send_signal(sig)
        return proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def check_mcap(path) -> int:
    """The number of /joint/angle messages of a whole MCAP (its summary, footer and chunk index read)."""
    with path.open("rb") as fh:
        reader = mcap_reader.make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        angles = list(reader.iter_messages(topics=["/joint/angle"]))
    assert bool(summary.chunk_indexes) == (summary.statistics.message_count > 0)  # stopped before any frame
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    assert len(angles) == counts.get("/joint/angle", 0)
    return len(angles)


def check_bag(path) -> int:
    from rosbags.rosbag2 import Reader

    assert (path / "metadata.yaml").is_file()
    with Reader(path) as r:
        assert r.message_count == sum(1 for _ in r.messages())
        return r.message_count


def rows_written(path) -> int:
    try:
        return max(0, path.read_text().count("\n") - 1)
    except FileNotFoundError:
        return 0


@pytest.mark.parametrize(("sig", "seed"), CASES, ids=[f"{s.name}-{n}" for s, n in CASES])
def test_logs_whole_after_a_signal(tmp_path, sig, seed):
    delay_s = random.Random(seed).uniform(0.0, 1.0)
    csv_path = tmp_path / "a.csv"
    proc = start(tmp_path)
    deadline = time.monotonic() + 60
    while rows_written(csv_path) < 2:  # the frame loop runs
        if proc.poll() is not None or time.monotonic() > deadline:
            finish(proc, signal.SIGKILL)
            pytest.fail("the track did not start")
        time.sleep(0.02)
    time.sleep(delay_s)
    err = finish(proc, sig)
    assert proc.returncode == 128 + sig, err
    assert f"interrupted by {sig.name}" in err
    rows = list(csv.DictReader(csv_path.open()))
    assert check_mcap(tmp_path / "run.mcap") == len(rows) > 0
    assert check_bag(tmp_path / "bag") == sum(1 for r in rows if r["angle_deg"])
    assert not list(tmp_path.glob(".*.partial"))


@pytest.mark.parametrize(("sig", "seed"), CASES[:3], ids=[f"{s.name}-{n}" for s, n in CASES[:3]])
def test_stopped_while_starting(tmp_path, sig, seed):
    """A signal at a random moment of the start: before the handlers are set the process just ends (no file
    yet); after, with exit code 128 + the signal, and any log that was begun is whole."""
    proc = start(tmp_path)
    time.sleep(random.Random(seed).uniform(0.3, 2.5))
    err = finish(proc, sig)
    if proc.returncode == -sig:  # ended by the signal itself: nothing was written
        assert not list(tmp_path.iterdir())
        return
    assert proc.returncode == 128 + sig, err
    if (tmp_path / "run.mcap").exists():
        check_mcap(tmp_path / "run.mcap")
    if (tmp_path / "bag").exists():
        check_bag(tmp_path / "bag")
    assert not list(tmp_path.glob(".*.partial"))


def test_recover_after_kill_9(tmp_path):
    """Killed (SIGKILL: nothing can finish the logs), then 'jointvision recover': every message up to a flush
    before the last second is back, in order, in a whole MCAP and a whole bag; what readers open."""
    from jointvision.cli import main
    from jointvision.live.logs import FLUSH_EVERY_S

    csv_path = tmp_path / "a.csv"
    proc = start(tmp_path)
    deadline = time.monotonic() + 60
    while rows_written(csv_path) < 2:
        if proc.poll() is not None or time.monotonic() > deadline:
            finish(proc, signal.SIGKILL)
            pytest.fail("the track did not start")
        time.sleep(0.02)
    time.sleep(2.5)
    killed_s = time.monotonic()  # the same clock as the CSV's ready_time_s (host monotonic)
    finish(proc, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    rows = list(csv.DictReader(csv_path.open()))
    with pytest.raises(Exception):  # noqa: B017, PT011 - what the indexed reader does with such a file
        with (tmp_path / "run.mcap").open("rb") as fh:
            mcap_reader.make_reader(fh).get_summary().statistics  # noqa: B018
    partial = list(tmp_path.glob(".bag.*.partial"))
    assert len(partial) == 1 and not (tmp_path / "bag").exists()

    assert main(["recover", str(tmp_path / "run.mcap")]) == 0
    assert main(["recover", str(partial[0])]) == 0
    n = check_mcap(tmp_path / "run-recovered.mcap")
    with (tmp_path / "run-recovered.mcap").open("rb") as fh:
        import json

        frames = [json.loads(m.data)["frame"] for *_, m in
                  mcap_reader.make_reader(fh).iter_messages(topics=["/joint/angle"])]
    assert frames == [int(r["frame"]) for r in rows[:n]]  # in order, none missing
    due = FLUSH_EVERY_S + 0.3  # a flush a second, and the writer's lag behind the estimator
    assert n >= sum(1 for r in rows if float(r["ready_time_s"]) < killed_s - due) > 10
    bag_n = check_bag(tmp_path / "bag")
    assert bag_n >= sum(1 for r in rows if r["angle_deg"] and float(r["ready_time_s"]) < killed_s - due) > 5
    assert bag_n <= sum(1 for r in rows if r["angle_deg"])
    assert main(["recover", str(partial[0])]) == 2  # the bag exists now: not replaced without --overwrite
