"""The live outputs' time stamps: every message carries its frame's own time on the session clock (the
simulator's frame times here), so that a log lasts as long as its source however fast it was processed, and the
JointState velocity is on the same time base."""

from __future__ import annotations

import functools
import json
import math
import time

import numpy as np
import pytest

from jointvision.app import inputs as inputs_app
from jointvision.app import live as live_app
from jointvision.app import track as track_app
from jointvision.io.frame import Frame
from jointvision.io.sinks import read_angles_csv
from jointvision.io.threads import Paced, threaded
from jointvision.joint.model import load_model
from jointvision.pipeline.setup import zero_model
from jointvision.sim.motion import Motion
from jointvision.sim.source import SimSource

from .live_frames import FrameList

mcap_reader = pytest.importorskip("mcap.reader")
pytest.importorskip("rosbags")

#: the frame rate the rendered frames are replayed at: slower than they are processed
FPS = 10.0
#: and for --realtime, faster
FAST_FPS = 1000.0


@functools.lru_cache(maxsize=1)
def zeroed_model():
    """The simulated joint with its zero measured on a few frames held at 0 deg (as 'zero' does)."""
    model, _ = load_model(None)
    src = SimSource(Motion(kind="sweep", amplitude_deg=0.0, frames_per_angle=6), "y", "near", 5)
    return zero_model(model, src.camera, src)[0]


@functools.lru_cache(maxsize=1)
def smooth_frames():
    """1 s of a smooth motion (30 frames), rendered once."""
    src = SimSource(Motion(kind="smooth", duration_s=1.0, period_s=2.0), "y", "near", 1)
    return list(src), src.camera


def run(tmp_path, realtime=False, fps=FPS):
    model = zeroed_model()
    frames, camera = smooth_frames()
    frames = [Frame(f.image, i / fps, i, truth_deg=f.truth_deg) for i, f in enumerate(frames)]
    source = threaded(FrameList(frames))  # read as 'track' reads a file: ahead, on a thread of its own
    inp = inputs_app.Input(Paced(source) if realtime else source, camera, kind="sim")
    opts = live_app.LiveOptions(mcap=tmp_path / "run.mcap", rosbag=tmp_path / "bag")
    t0 = time.monotonic()
    track_app.track_file(inp, model, tmp_path / "a.csv", live=opts, keep_rows=False)
    elapsed = time.monotonic() - t0
    rows = read_angles_csv(tmp_path / "a.csv")
    with open(tmp_path / "run.mcap", "rb") as fh:
        reader = mcap_reader.make_reader(fh)
        stats = reader.get_summary().statistics
        angles = [(m.log_time, json.loads(m.data)) for _, _, m in reader.iter_messages(topics=["/joint/angle"])]
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(tmp_path / "bag") as bag:
        states = [(t, store.deserialize_cdr(raw, c.msgtype)) for c, t, raw in bag.messages()]
    return rows, stats, angles, states, elapsed


def test_logs_last_as_long_as_the_source_and_velocity_is_true(tmp_path):
    began = time.time()
    rows, stats, angles, states, elapsed = run(tmp_path)
    t = np.array([float(r["t_s"]) for r in rows])
    source_s = t[-1] - t[0]
    process_s = float(rows[-1]["ready_time_s"]) - float(rows[0]["capture_time_s"])
    assert len(rows) == 30 and abs(process_s - source_s) > 0.3  # stamps of the processing would not fit
    assert (stats.message_end_time - stats.message_start_time) * 1e-9 == pytest.approx(source_s, abs=1 / FPS)
    t_angle = [float(r["t_s"]) for r in rows if r["angle_deg"]]
    bag_s = (states[-1][0] - states[0][0]) * 1e-9
    assert len(states) == len(t_angle) > 20 and bag_s == pytest.approx(t_angle[-1] - t_angle[0], abs=1 / FPS)
    # every message's stamp is its frame's time, from the first frame's
    for log_ns, m in angles:
        assert log_ns == pytest.approx(angles[0][0] + (m["t_s"] - t[0]) * 1e9, abs=1e3)
        assert m["stamp"] == pytest.approx(log_ns * 1e-9, abs=1e-6)
        assert began <= m["processed_time_s"] <= time.time()  # processing time: a field of its own
    for ns, s in states:
        assert s.header.stamp.sec * 10**9 + s.header.stamp.nanosec == ns
    # the velocity against the simulator's true one, frame pair by frame pair (same frames, true angles)
    by_frame = {int(r["frame"]): r for r in rows}
    got, true = [], []
    last = None
    for _, m in angles:
        if m["valid"] and last is not None and m["velocity"][0] is not None:
            a, b = by_frame[last["frame"]], by_frame[m["frame"]]
            true.append(math.radians((float(b["true_angle_deg"]) - float(a["true_angle_deg"]))
                                     / (float(b["t_s"]) - float(a["t_s"]))))
            got.append(m["velocity"][0])
        last = m if m["valid"] else last
    got, true = np.array(got), np.array(true)
    assert len(got) > 20 and np.ptp(true) > 0.5  # rad/s: the joint moves
    slope = float(np.sum(got * true) / np.sum(true * true))
    assert slope == pytest.approx(1.0, abs=0.02)
    bag_vel = np.array([s.velocity[0] for _, s in states if len(s.velocity)])
    np.testing.assert_allclose(bag_vel, got, rtol=1e-9)


def test_realtime_paces_and_drops_as_a_camera(tmp_path):
    """--realtime on a file processed slower than its frame rate: frames dropped and counted, the run as long
    as the source, the logs exactly as long."""
    rows, stats, _, _, _ = run(tmp_path, realtime=True, fps=FAST_FPS)
    t = np.array([float(r["t_s"]) for r in rows])
    dropped = sum(int(r["dropped_frames"]) for r in rows)
    assert dropped > 0 and len(rows) + dropped == 30
    assert (stats.message_end_time - stats.message_start_time) * 1e-9 == pytest.approx(t[-1] - t[0], abs=1e-6)
    assert t[-1] == pytest.approx(29 / FAST_FPS, abs=1e-6)  # the last frame is never dropped
    # shorter than working through every frame (the run does not fall behind its source: the frames that came
    # out meanwhile were dropped), however loaded the computer is
    run_s = float(rows[-1]["ready_time_s"]) - float(rows[0]["capture_time_s"])
    gaps = np.diff([float(r["ready_time_s"]) for r in rows])
    assert run_s < 0.7 * 29 * float(np.median(gaps))
