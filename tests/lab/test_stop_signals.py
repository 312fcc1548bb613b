"""SIGTERM and Ctrl-C sent at random times to a running 'jointvision experiment --sim': never an internal error
(exit 3), the servos at their safe position (confirmed), every file whole, session.toml true."""

import csv
import random
import signal
import subprocess
import sys
import time
import tomllib

import pytest

RUN = ["experiment", "discrete", "--sim", "--sim-resolution", "320x240", "--sim-supersample", "1", "--step-deg",
       "10", "--max-deg", "30", "--readings", "3", "--settle-s", "0.1"]
_rng = random.Random(31)
# the session runs for about 2.4 s once session.toml is written (13 holds)
CASES = [(sig, round(_rng.uniform(0.0, 2.0), 2)) for sig in (signal.SIGTERM, signal.SIGINT) for _ in range(2)]


def _whole(path):
    text = path.read_text()
    rows = list(csv.reader(text.splitlines()))
    return text.endswith("\n") and len(rows) >= 1 and all(len(r) == len(rows[0]) for r in rows)


@pytest.mark.parametrize("sig,delay_s", CASES)
def test_a_signal_at_a_random_time_stops_the_run_safely(tmp_path, sig, delay_s):
    out = tmp_path / "s"
    proc = subprocess.Popen([sys.executable, "-m", "jointvision", *RUN, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / "session.toml").exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(delay_s)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert "Traceback" not in err and "internal error" not in err, err
    doc = tomllib.loads((out / "session.toml").read_text())["result"]
    name = signal.Signals(sig).name
    if doc["status"] == "complete":  # the run ended before the signal came (while the command printed, or exited)
        assert proc.returncode in (0, 128 + sig, -sig)
    else:
        assert proc.returncode == 128 + sig and f"interrupted by {name}" in err, err
        assert "at their safe position, confirmed by the controller" in err
        assert doc["status"] == "stopped" and doc["stop_reason"] == name
    assert doc["servos_safe"] == "confirmed" and doc["servos_final_deg"] == [90.0, 90.0]
    for name in ("vision.csv", "em.csv", "commands.csv", "protocol.csv"):
        assert _whole(out / name), name
    assert len(list(csv.DictReader((out / "protocol.csv").open()))) == doc["holds"]
