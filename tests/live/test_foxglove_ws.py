"""``--foxglove``: the MCAP's channels over the Foxglove WebSocket protocol, received by a plain WebSocket
client speaking the protocol's documented messages (advertise, subscribe, binary message data), checked
against the estimates they came from."""

from __future__ import annotations

import json
import struct
import threading
import time

import numpy as np
import pytest

from jointvision.errors import ConfigError
from jointvision.live.foxglove_ws import FoxgloveServer, parse_foxglove_target

from .live_frames import free_port, sim_track

pytest.importorskip("foxglove")
ws_client = pytest.importorskip("websockets.sync.client")
TOPICS = {"/camera/image", "/camera/calibration", "/tf", "/joint/angle", "/joint_states"}


def _advertised(ws) -> dict[str, dict]:
    channels: dict[str, dict] = {}
    end = time.monotonic() + 10
    while not TOPICS <= set(channels):
        assert time.monotonic() < end, f"advertised only {sorted(channels)}"
        msg = ws.recv(timeout=10)
        if isinstance(msg, str):
            doc = json.loads(msg)
            if doc.get("op") == "advertise":
                channels.update({c["topic"]: c for c in doc["channels"]})
    return channels


def test_a_websocket_client_receives_the_mcap_channels_at_the_frame_rate():
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

    frames, ests, rows, camera, model = sim_track()
    server = FoxgloveServer(("127.0.0.1", 0), camera, model)
    try:
        with ws_client.connect(f"ws://127.0.0.1:{server.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            channels = _advertised(ws)
            assert channels["/tf"]["schemaName"] == "foxglove.FrameTransform"
            assert channels["/tf"]["encoding"] == "protobuf"
            assert channels["/joint/angle"]["encoding"] == "json"
            js = channels["/joint_states"]
            assert (js["schemaName"], js.get("schemaEncoding"), js["encoding"]) == ("sensor_msgs/msg/JointState",
                                                                                  "ros2msg", "cdr")
            subs = {k + 1: c["topic"] for k, c in enumerate(channels.values())}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": sid, "channelId": channels[topic]["id"]} for sid, topic in subs.items()]}))
            time.sleep(0.3)  # the subscription reaches the server before the frames
            n, fps = 30, 30.0

            def feed() -> None:
                t0 = time.monotonic()
                for i in range(n):
                    time.sleep(max(0.0, t0 + i / fps - time.monotonic()))
                    k = i % len(rows)
                    server.put(frames[k], ests[k], rows[k])

            feeder = threading.Thread(target=feed)
            feeder.start()
            got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in TOPICS}
            end = time.monotonic() + 20
            while len(got["/joint/angle"]) < n and time.monotonic() < end:
                msg = ws.recv(timeout=10)
                if isinstance(msg, bytes) and msg[0] == 0x01:
                    sid, t_ns = struct.unpack_from("<IQ", msg, 1)
                    got[subs[sid]].append((t_ns, msg[13:]))
            feeder.join()
    finally:
        server.close()
    assert len(got["/joint/angle"]) == n
    angles = [json.loads(p) for _, p in got["/joint/angle"]]
    expect = [rows[i % len(rows)] for i in range(n)]
    np.testing.assert_allclose([a["angle_deg"] for a in angles], [r.angle_deg for r in expect], atol=1e-9)
    # log time = the message's stamp (the frame's time), in ns
    assert all(abs(t - a["stamp"] * 1e9) < 2e3 for (t, _), a in zip(got["/joint/angle"], angles, strict=True))
    assert len(got["/camera/image"]) >= n // 2  # images may be dropped when the encoder is busy, counted
    assert len(got["/camera/calibration"]) == 1
    tfs = [FrameTransform.FromString(p) for _, p in got["/tf"]]
    prox = [tf for tf in tfs if tf.child_frame_id == "proximal_marker"]
    from jointvision.live.logs import pose_valid

    assert len(prox) == sum(1 for i in range(n) if pose_valid(expect[i]) and ests[i % len(rows)].cam_T_prox is not None)
    assert prox[0].parent_frame_id == "camera_optical_frame"
    assert len(got["/joint_states"]) == sum(1 for r in expect if r.has_angle) > 0
    t = prox[0].translation
    np.testing.assert_allclose([t.x, t.y, t.z], ests[0].cam_T_prox[:3, 3] / 1000, atol=1e-9)
    assert server.stats.sent == n


@pytest.mark.parametrize("text,expect", [("8765", ("127.0.0.1", 8765)), ("0.0.0.0:9000", ("0.0.0.0", 9000))])
def test_target(text, expect):
    assert parse_foxglove_target(text) == expect


@pytest.mark.parametrize("text", ["", "0", "70000", "h:", "x"])
def test_bad_target(text):
    with pytest.raises(ConfigError, match="--foxglove"):
        parse_foxglove_target(text)


def test_port_in_use_is_one_line():
    _, _, _, camera, model = sim_track()
    first = FoxgloveServer(("127.0.0.1", 0), camera, model)
    try:
        with pytest.raises(ConfigError, match="cannot serve there"):
            FoxgloveServer(("127.0.0.1", first.port), camera, model)
    finally:
        first.close()


def test_track_sim_serves_foxglove_through_the_cli(tmp_path):
    import subprocess
    import sys

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "jointvision", "track", "sim", "--realtime", "--sim-duration-s",
                             "3", "--foxglove", f"127.0.0.1:{port}", "--out", str(tmp_path / "a.csv")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    angles = []
    try:
        for _ in range(500):  # the server comes up once the command has loaded
            try:
                ws = ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
                break
            except OSError:
                time.sleep(0.02)
        with ws:
            channels = _advertised(ws)
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": channels["/joint/angle"]["id"]}]}))
            while True:
                try:
                    msg = ws.recv(timeout=30)
                except Exception:  # the server went away at the end of the track
                    break
                if isinstance(msg, bytes) and msg[0] == 0x01:
                    angles.append(json.loads(msg[13:])["angle_deg"])
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert f"ws://127.0.0.1:{port}" in out + err
    # 3 s at 30 fps, subscribed within the first second or so
    assert len(angles) >= 45 and all(a is None or -45 <= a <= 45 for a in angles)
