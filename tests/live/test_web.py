"""The live web view's server: the API, the Host/Origin checks, a port in use, clients that leave or are slow,
and the buttons carried out by the track."""

from __future__ import annotations

import http.client
import json
import socket
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from jointvision.app import inputs as inputs_app
from jointvision.app import live as live_app
from jointvision.app import track as track_app
from jointvision.io.frame import Frame
from jointvision.io.sinks import read_angles_csv
from jointvision.joint.model import load_joint
from jointvision.live import web
from jointvision.live.web import LiveView
from jointvision.pipeline.setup import zero_model

from .live_frames import Cycling, sim_track


def request(view, path, method="GET", body=None, headers=None):
    conn = http.client.HTTPConnection("127.0.0.1", view.port, timeout=5)
    data = json.dumps(body).encode() if body is not None else None
    conn.request(method, path, body=data, headers=headers or {})
    r = conn.getresponse()
    out = r.status, r.getheader("Content-Type"), r.read()
    conn.close()
    return out


def wait_for(cond, timeout_s=10.0, what="the condition"):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def view():
    _, _, _, camera, model = sim_track()
    said = []
    v = LiveView(camera, lambda: model, port=0, say=said.append, max_fps=200)
    v.said = said
    yield v
    v.close()


def feed(view, n=None, noise=False):
    frames, ests, rows, _, _ = sim_track()
    rng = np.random.default_rng(0)
    for i in range(n or len(frames)):
        k = i % len(frames)
        img = rng.integers(0, 255, frames[k].image.shape, dtype=np.uint8) if noise else frames[k].image
        view.put(Frame(img, rows[k].t_s, i), ests[k], rows[k])


class TestApi:
    def test_latest(self, view):
        status, _, body = request(view, "/api/latest")
        assert status == 200 and json.loads(body)["status"] == "waiting"
        feed(view)
        _, _, rows, _, _ = sim_track()
        got = json.loads(request(view, "/api/latest")[2])
        last = rows[-1]
        assert {"t_s", "frame", "angle_deg", "status", "sigma_deg", "fps"} <= set(got)
        assert (got["frame"], got["status"], got["t_s"]) == (last.frame, str(last.status), last.t_s)
        good = next(r for r in rows if r.has_angle)
        view.put(None, None, good)
        got = json.loads(request(view, "/api/latest")[2])
        assert got["angle_deg"] == pytest.approx(good.angle_deg) and got["sigma_deg"] == pytest.approx(good.sigma_deg)

    def test_page_and_frame(self, view):
        status, kind, page = request(view, "/")
        assert status == 200 and kind.startswith("text/html") and b"/app.js" in page and b"http" not in page
        assert request(view, "/app.js")[0] == 200
        t = threading.Thread(target=feed, args=(view, 40), daemon=True)
        threading.Timer(0.2, t.start).start()
        status, kind, jpeg = request(view, "/frame.jpg")
        assert status == 200 and kind == "image/jpeg"
        import simplejpeg

        assert simplejpeg.decode_jpeg(jpeg).shape == (480, 640, 3)
        assert request(view, "/nothing")[0] == 404

    def test_each_picture_says_its_frame(self, view):
        """/frame.jpg?after=SEQ: a picture newer than SEQ, with its sequence number, its frame and the run (the
        page shows the number and plot of that very frame, and starts over when the run changes)."""
        frames, ests, rows, _, _ = sim_track()

        def slow_feed() -> None:
            for i in range(100):
                k = i % len(frames)
                view.put(Frame(frames[k].image, i / 30, i), ests[k], replace(rows[k], frame=i, t_s=i / 30))
                time.sleep(0.03)

        t = threading.Thread(target=slow_feed, daemon=True)
        t.start()
        seen = []
        after = 0
        for _ in range(3):
            conn = http.client.HTTPConnection("127.0.0.1", view.port, timeout=5)
            conn.request("GET", f"/frame.jpg?after={after}")
            r = conn.getresponse()
            r.read()
            assert r.status == 200 and r.getheader("X-Run") == view.run_id
            after = int(r.getheader("X-Picture-Seq"))
            seen.append((after, int(r.getheader("X-Frame"))))
            conn.close()
        assert [a for a, _ in seen] == sorted({a for a, _ in seen}) and seen[0][0] >= 1
        assert [f for _, f in seen] == sorted(f for _, f in seen)  # newer pictures are of later frames
        t.join(10)
        assert view.latest()["run"] == view.run_id

    def test_events(self, view):
        conn = http.client.HTTPConnection("127.0.0.1", view.port, timeout=5)
        conn.request("GET", "/events")
        r = conn.getresponse()
        assert r.getheader("Content-Type") == "text/event-stream"
        feed(view)
        _, _, rows, _, _ = sim_track()
        got = []
        while len(got) < len(rows):
            line = r.fp.readline()
            if line.startswith(b"data: "):
                got.append(json.loads(line[6:]))
        assert [g["frame"] for g in got] == [row.frame for row in rows]
        conn.close()


class TestChecks:
    @pytest.mark.parametrize("headers", [{"Host": "evil.example:8080"}, {"Origin": "http://evil.example"},
                                         {"Origin": "null"}])
    def test_foreign_host_or_origin_refused(self, view, headers):
        assert request(view, "/api/latest", headers=headers)[0] == 403
        assert request(view, "/api/zero", "POST", {}, headers=headers)[0] == 403

    def test_own_origin_accepted(self, view):
        origin = {"Origin": f"http://127.0.0.1:{view.port}"}
        assert request(view, "/api/latest", headers=origin)[0] == 200
        assert request(view, "/api/latest", headers={"Host": f"localhost:{view.port}"})[0] == 200

    def test_bound_to_loopback(self, view):
        assert view.server.server_address[0] == "127.0.0.1"
        assert not any("warning" in m for m in view.said)

    @pytest.mark.parametrize("host", ["127.0.0.1:{port}@evil.example", "evil.example@127.0.0.1:{port}",
                                      "127.0.0.1:{port}/x", "127.0.0.1 :{port}", "127.0.0.1:99999", "",
                                      "[::1", "::1"])
    def test_host_header_parsed_strictly(self, view, host):
        raw(view, f"GET /api/latest HTTP/1.1\r\nHost: {host.format(port=view.port)}\r\n\r\n", 403)

    def test_a_second_host_header_refused(self, view):
        ok = f"Host: 127.0.0.1:{view.port}\r\n"
        raw(view, f"GET /api/latest HTTP/1.1\r\n{ok}\r\n", 200)
        raw(view, f"GET /api/latest HTTP/1.1\r\n{ok}Host: evil.example\r\n\r\n", 403)
        raw(view, f"GET /api/latest HTTP/1.1\r\n{ok}{ok}\r\n", 403)

    def test_a_large_body_refused_unread(self, tmp_path):
        """A POST announcing 1 GB is answered 413 at once (nothing read), and no zero is started."""
        _, _, _, camera, model = sim_track()
        actions = live_app.LiveActions(tmp_path)
        v = LiveView(camera, lambda: model, port=0, actions=actions)
        try:
            ok = f"Host: 127.0.0.1:{v.port}\r\n"
            t0 = time.monotonic()
            raw(v, f"POST /api/zero HTTP/1.1\r\n{ok}Content-Length: 1000000000\r\n\r\n{{}}", 413)
            assert time.monotonic() - t0 < 2.0 and not actions.zeroing
            raw(v, f"POST /api/zero HTTP/1.1\r\n{ok}Content-Length: -1\r\n\r\n", 400)
            raw(v, f"POST /api/zero HTTP/1.1\r\n{ok}Transfer-Encoding: chunked\r\n\r\n0\r\n\r\n", 400)
            assert not actions.zeroing
            raw(v, f"POST /api/zero HTTP/1.1\r\n{ok}Content-Length: 2\r\n\r\n{{}}", 200)
            assert actions.zeroing
        finally:
            v.close()

    def test_every_interface_warned_with_its_addresses(self):
        _, _, _, camera, model = sim_track()
        said = []
        v = LiveView(camera, lambda: model, host="0.0.0.0", port=0, say=said.append)
        try:
            warning = [m for m in said if m.startswith("warning: --host 0.0.0.0")]
            assert len(warning) == 1 and f"http://127.0.0.1:{v.port}/" in warning[0]
            assert v.addresses[-1] == "127.0.0.1" and v.url == f"http://127.0.0.1:{v.port}/"
            for a in v.addresses:  # every address listed is one it answers on
                if ":" not in a:
                    with socket.create_connection((a, v.port), timeout=2):
                        pass
        finally:
            v.close()

    @pytest.mark.parametrize("host", ["", "  "])
    def test_an_empty_host_refused(self, host):
        _, _, _, camera, model = sim_track()
        with pytest.raises(web.ConfigError, match="--host"):
            LiveView(camera, lambda: model, host=host, port=0)

    def test_port_in_use_is_a_message(self):
        _, _, _, camera, model = sim_track()
        with socket.socket() as busy:
            busy.bind(("127.0.0.1", 0))
            busy.listen()
            port = busy.getsockname()[1]
            said = []
            v = LiveView(camera, lambda: model, port=port, say=said.append)
            try:
                assert v.port != port and "in use" in said[0] and str(v.port) in said[0]
                assert request(v, "/api/latest")[0] == 200
            finally:
                v.close()


def raw(view, text, status):
    """Send ``text`` as it is (http.client would mend it) and check the response's status."""
    with socket.create_connection(("127.0.0.1", view.port), timeout=5) as s:
        s.sendall(text.encode())
        head = s.recv(4096).decode("latin-1")
    assert head.split(" ", 2)[1] == str(status), head


def stream_client(view, rcvbuf=None):
    s = socket.socket()
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.connect(("127.0.0.1", view.port))
    s.sendall(f"GET /stream.mjpg HTTP/1.1\r\nHost: 127.0.0.1:{view.port}\r\n\r\n".encode())
    return s


class TestClients:
    def test_client_that_leaves(self, view):
        s = stream_client(view)
        wait_for(lambda: view._stream_clients == 1, what="the stream client")
        feed(view, 5)
        assert b"multipart/x-mixed-replace" in s.recv(4096)
        s.close()
        wait_for(lambda: view.said, what="the message")  # noticed at the next picture
        assert "disconnected" in view.said[0] and "tracking goes on" in view.said[0]

    def test_slow_client_is_let_go_and_never_holds_put(self, view, monkeypatch):
        monkeypatch.setattr(web, "WRITE_TIMEOUT_S", 0.5)
        s = stream_client(view, rcvbuf=4096)  # connects, then never reads
        wait_for(lambda: view._stream_clients == 1, what="the stream client")
        done = 0
        t_end = time.monotonic() + 20
        while not view.said and time.monotonic() < t_end:
            feed(view, 7, noise=True)  # pictures that do not compress: the buffers fill at once
            done += 7
            time.sleep(0.01)
        assert view.said and "stopped reading" in view.said[0]
        assert view._frames.seq == done  # every frame was taken: the client never held the estimator
        s.close()


class TestButtons:
    def run_live(self, tmp_path, frames, fps=15.0):
        _, _, _, camera, model = sim_track()
        src = Cycling(frames, fps=fps, limit=2000)
        inp = inputs_app.Input(src, camera, kind="sim")
        opts = live_app.LiveOptions(serve=True, port=0, record_dir=tmp_path / "rec")
        state = {}
        said = []
        t = threading.Thread(target=lambda: state.setdefault("rows", track_app.track_file(
            inp, model, tmp_path / "a.csv", live=opts, on_live=lambda s: state.setdefault("view", s[-1]),
            on_message=said.append)), daemon=True)
        t.start()
        wait_for(lambda: "view" in state, what="the view")
        return src, t, state, said

    def test_record_and_zero(self, tmp_path):
        frames, _, rows, _, _ = sim_track()
        src, t, state, said = self.run_live(tmp_path, frames[:1])  # the joint held at -30 deg
        view = state["view"]
        try:
            wait_for(lambda: view.latest() is not None, what="a frame")
            r = json.loads(request(view, "/api/record", "POST", {"on": True})[2])
            assert r["message"] == "recording starts"
            wait_for(lambda: view.actions.state()["rows_recorded"] >= 3, what="recorded rows")
            path = view.actions.state()["recording"]
            request(view, "/api/record", "POST", {"on": False})
            wait_for(lambda: view.actions.state()["recording"] is None, what="the recording to stop")
            assert request(view, "/api/record", "POST", {"on": "yes"})[0] == 400
            got = read_angles_csv(path)
            assert len(got) >= 3 and list(got[0]) == list(read_angles_csv(tmp_path / "a.csv")[0])
            r = json.loads(request(view, "/api/zero", "POST", {})[2])
            assert "hold the joint at 0 deg" in r["message"]
            wait_for(lambda: "zero recorded" in view.actions.state()["message"], 60, "the zero")
            zero_file = view.actions.zero_files[0]
            zeroed = load_joint(zero_file)
            # what 'jointvision zero' measures on the same frames, about the sim's axis by its true angle (one
            # view of 32-55 px markers: 1.0 deg off here)
            _, _, _, camera, model = sim_track()
            offline, _ = zero_model(model, camera, [frames[0]] * live_app.LIVE_ZERO_FRAMES)
            np.testing.assert_allclose(zeroed.zero_rotvec_deg, offline.zero_rotvec_deg, atol=1e-6)
            assert zeroed.zero_rotvec_deg[1] == pytest.approx(rows[0].true_angle_deg, abs=2.0)
            n = view.latest()["frame"]
            wait_for(lambda: view.latest()["frame"] > n + 3, what="frames after the zero")
            after = json.loads(request(view, "/api/latest")[2])
            # the same view that was zeroed, status ok: measured 0.0009-0.0052 deg over four runs (the frames the
            # live zero took, and the prior from the frame before, depend on the threads' timing)
            assert after["status"] == "ok" and after["angle_deg"] is not None
            assert abs(after["angle_deg"]) < 0.02
        finally:
            src.stop.set()
            t.join(30)
        assert not t.is_alive() and len(state["rows"]) > 0
        assert any("zero recorded" in m for m in said)

    def test_zero_refused_while_the_joint_moves(self, tmp_path):
        """The sweep (+-30 deg) under Record zero: refused with the spread and the limit 'zero' uses, nothing saved
        and the zero in use unchanged."""
        from jointvision.joint.setup import MAX_ZERO_SPREAD_DEG

        frames, _, _, _, model = sim_track()
        src, t, state, said = self.run_live(tmp_path, frames)
        view = state["view"]
        try:
            wait_for(lambda: view.latest() is not None, what="a frame")
            r = json.loads(request(view, "/api/zero", "POST", {})[2])
            assert f"refused if they spread over {MAX_ZERO_SPREAD_DEG:g} deg RMS" in r["message"]
            wait_for(lambda: "zero not recorded" in view.actions.state()["message"], 60, "the refusal")
            message = view.actions.state()["message"]
            spread = float(message.split("spread ")[1].split(" deg")[0])
            assert "the joint moved" in message and spread > MAX_ZERO_SPREAD_DEG
            assert view.actions.zero_files == [] and not list((tmp_path / "rec").glob("joint_zero_*"))
            assert view.model_of().zero_rotvec_deg == model.zero_rotvec_deg
        finally:
            src.stop.set()
            t.join(30)

    def test_tracking_goes_on_when_a_client_leaves(self, tmp_path):
        frames, _, _, _, _ = sim_track()
        src, t, state, said = self.run_live(tmp_path, frames, fps=30)
        view = state["view"]
        s = stream_client(view)
        s.recv(100)
        s.close()
        wait_for(lambda: view.latest() is not None and view.latest()["frame"] >= 10, 30, "ten frames")
        src.stop.set()
        t.join(30)
        assert len(state["rows"]) >= 10 and len(read_angles_csv(tmp_path / "a.csv")) == len(state["rows"])
