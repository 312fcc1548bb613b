"""``--igtl``: the track as OpenIGTLink messages, received by pyigtl's own client (the library PLUS and Slicer
scripts use), checked against the estimates they came from."""

from __future__ import annotations

import time

import numpy as np
import pytest

from jointvision.errors import ConfigError
from jointvision.live.igtl import IgtlServer, parse_igtl_target
from jointvision.live.logs import hinge_T

from .live_frames import free_port, sim_track

pyigtl = pytest.importorskip("pyigtl")


class _Recorded(dict):
    """The client's incoming messages, every one of them kept in order (the client keeps the newest only)."""

    def __init__(self) -> None:
        super().__init__()
        self.log: list = []

    def __setitem__(self, key, value) -> None:
        self.log.append(value)
        super().__setitem__(key, value)


@pytest.fixture
def server():
    frames, ests, rows, camera, model = sim_track()
    srv = IgtlServer(("127.0.0.1", 0), model)
    yield srv, frames, ests, rows, model
    srv.close()


def _client(port: int):
    client = pyigtl.OpenIGTLinkClient("127.0.0.1", port, start_now=False)
    client.incoming_messages = _Recorded()
    client.start()
    return client


def _wait(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)


def test_pyigtl_client_receives_every_frame_at_the_frame_rate(server):
    srv, frames, ests, rows, model = server
    client = _client(srv.port)
    try:
        _wait(lambda: srv.clients == 1)
        n, fps = 30, 30.0
        t0 = time.monotonic()
        for i in range(n):
            time.sleep(max(0.0, t0 + i / fps - time.monotonic()))
            k = i % len(rows)
            srv.put(frames[k], ests[k], rows[k])
        sent = time.monotonic()
        log = client.incoming_messages.log
        _wait(lambda: sum(m.device_name == "JointStatus" for m in log) == n)
        # every frame's messages arrived as they were sent at 30 fps, not queued for long behind them
        assert time.monotonic() - sent < 1.0
        status = [m for m in log if m.device_name == "JointStatus"]
        assert [m.string for m in status] == [str(rows[i % len(rows)].status) for i in range(n)]
        # time stamped with the frame's own time (the simulator's t_s on the session clock), not the sending time
        stamps = np.array([m.timestamp for m in status])
        t_s = np.array([rows[i % len(rows)].t_s for i in range(n)])
        np.testing.assert_allclose(stamps - stamps[0], t_s - t_s[0], atol=1e-6)
        angles = [m for m in log if m.device_name == "JointAngleDeg"]
        with_angle = [rows[i % len(rows)] for i in range(n) if rows[i % len(rows)].has_angle]
        assert len(angles) == len(with_angle) > 0
        np.testing.assert_allclose([float(m.string) for m in angles], [r.angle_deg for r in with_angle], atol=1e-4)
        prox = [m for m in log if m.device_name == "ProximalToCamera"]
        expect = [ests[i % len(rows)].cam_T_prox for i in range(n) if ests[i % len(rows)].cam_T_prox is not None]
        assert len(prox) == len(expect)
        # float32 on the wire: 1e-6 relative (a 100 mm translation to 0.01 mm)
        np.testing.assert_allclose(prox[0].matrix, expect[0], rtol=1e-5, atol=1e-4)
        hinge = [m for m in log if m.device_name == "HingeToCamera"]
        k = next(i for i in range(len(rows)) if rows[i].has_angle)
        np.testing.assert_allclose(hinge[0].matrix, ests[k].cam_T_prox @ hinge_T(model, rows[k].angle_deg),
                                   rtol=1e-5, atol=1e-4)
        assert srv.stats.dropped == 0 and srv.stats.sent == n
    finally:
        client.stop()


def test_a_client_that_leaves_is_let_go(server):
    srv, frames, ests, rows, _ = server
    client = _client(srv.port)
    _wait(lambda: srv.clients == 1)
    client.stop()
    for _ in range(50):
        srv.put(frames[0], ests[0], rows[0])
        time.sleep(0.01)
        if srv.clients == 0:
            break
    assert srv.clients == 0


@pytest.mark.parametrize("text,expect", [("18944", ("127.0.0.1", 18944)), ("0.0.0.0:1", ("0.0.0.0", 1)),
                                         ("[::1]:5000", ("::1", 5000))])
def test_target(text, expect):
    assert parse_igtl_target(text) == expect


@pytest.mark.parametrize("text", ["", "0", "99999", "host:", ":80", "abc"])
def test_bad_target(text):
    with pytest.raises(ConfigError, match="--igtl"):
        parse_igtl_target(text)


def test_port_in_use(server):
    srv, *_ , model = server
    with pytest.raises(ConfigError, match="cannot listen"):
        IgtlServer(("127.0.0.1", srv.port), model)


def test_track_sim_serves_slicer_through_the_cli(tmp_path):
    import subprocess
    import sys

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "jointvision", "track", "sim", "--realtime", "--sim-duration-s",
                             "3", "--igtl", f"127.0.0.1:{port}", "--out", str(tmp_path / "a.csv")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = _client(port)
    try:
        out, err = proc.communicate(timeout=120)
    finally:
        client.stop()
    assert proc.returncode == 0, err
    assert f"OpenIGTLink on 127.0.0.1:{port}" in out + err
    log = client.incoming_messages.log
    angles = [float(m.string) for m in log if m.device_name == "JointAngleDeg"]
    hinge = [m for m in log if m.device_name == "HingeToCamera"]
    # 3 s at 30 fps, the client connected within the first second or so
    assert len(angles) >= 45 and len(hinge) == len(angles)
    assert all(-45 <= a <= 45 for a in angles)
