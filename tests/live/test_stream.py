"""The stream for controllers: ZeroMQ PUB and UDP datagrams of JointState-shaped JSON."""

from __future__ import annotations

import json
import math
import socket
import statistics
import time

import pytest

from jointvision.errors import ConfigError
from jointvision.io.frame import Frame
from jointvision.io.sinks import TrackRow
from jointvision.joint.model import load_model
from jointvision.joint.status import Status
from jointvision.live.messages import JointStateFormatter, SessionClock, flags_of
from jointvision.live.publish import ZMQ_HWM, UdpPublisher, ZmqPublisher, parse_host_port
from jointvision.live.queues import DropQueue, LatestSlot
from jointvision.pipeline.track import row_for

from .live_frames import free_port

zmq = pytest.importorskip("zmq")


def rows(n=5, dt=1 / 30):
    return [TrackRow(frame=i, t_s=i * dt, status=Status.OK, angle_deg=10.0 + 3.0 * i, sigma_deg=0.2,
                     capture_time_s=time.monotonic(), latency_ms=5.0) for i in range(n)]



class TestJointStateFormatter:
    def test_units_and_shape(self):
        f = JointStateFormatter("elbow", clock=SessionClock(wall=lambda: 1000.25, mono=lambda: 0.0))
        a, b = rows(2)
        a.capture_time_s, b.capture_time_s = 1.0, 1.9  # read late: the stamps are the frames' own times
        m0, m1 = f.message(a), f.message(b)
        assert m1["name"] == ["elbow"]
        assert m1["position"][0] == pytest.approx(math.radians(13.0), abs=1e-12)
        # the velocity: 3 deg in 1/30 s = 90 deg/s, in rad/s
        assert m1["velocity"][0] == pytest.approx(math.radians(90.0), rel=1e-9)
        assert m0["velocity"] == [None]  # no frame before it
        assert m1["sigma"][0] == pytest.approx(math.radians(0.2))
        assert (m0["seq"], m1["seq"]) == (0, 1)
        assert m1["stamp"] == pytest.approx(1001.25 + 1 / 30)
        assert m1["header"]["stamp"] == {"sec": 1001, "nanosec": pytest.approx(283333333, abs=2)}
        assert m1["valid"] and m1["flags"] == []

    def test_a_live_camera_at_its_exposure(self):
        # the rows of a camera with a measured latency of 50 ms: arrived at 1.0 and 1.04 s, exposed 50 ms before
        frames = [Frame(None, t, k, arrival_s=t, latency_s=0.05) for k, t in enumerate((1.0, 1.04))]
        a, b = (row_for(fr, None, 1.0, load_model(None)[0], ready_s=fr.arrival_s + 0.02) for fr in frames)
        assert (a.capture_time_s, a.arrival_time_s) == (pytest.approx(0.95), 1.0)
        assert a.latency_ms == pytest.approx(70.0)  # from the exposure to the angle ready
        a.status = b.status = Status.OK
        a.angle_deg, b.angle_deg = 1.0, 4.0
        clock = SessionClock(live=True, wall=lambda: 1000.25, mono=lambda: 0.0)
        f = JointStateFormatter(clock=clock)
        m0, m1 = f.message(a), f.message(b)
        assert m0["stamp"] == pytest.approx(1001.25 - 0.05) and m1["stamp"] == pytest.approx(1001.29 - 0.05)
        assert m1["velocity"][0] == pytest.approx(math.radians(3.0 / 0.04))
        assert m0["processed_time_s"] == pytest.approx(1001.27)

    def test_no_angle(self):
        row = TrackRow(frame=3, t_s=0.1, status=Status.MISSING_DISTAL)
        m = JointStateFormatter().message(row)
        assert m["position"] == [None] and m["velocity"] == [None] and not m["valid"]
        assert m["flags"] == ["missing_distal"]
        json.dumps(m, allow_nan=False)  # valid JSON: no NaN

    def test_filter_rate_and_flags(self):
        row = TrackRow(frame=0, t_s=0.0, status=Status.COASTING, angle_deg=5.0, rate_deg_s=-20.0,
                       filter="coasting", status_raw="missing_distal", edge_quality="distal:weak_side")
        m = JointStateFormatter().message(row)
        assert m["velocity"][0] == pytest.approx(math.radians(-20.0))
        assert flags_of(row) == ["coasting", "raw:missing_distal", "distal:weak_side"]


class TestQueues:
    def test_drop_queue_counts(self):
        q = DropQueue(2)
        assert q.put(1) and q.put(2) and not q.put(3)
        assert q.dropped == 1 and q.get(0) == (True, 1)

    def test_latest_slot_keeps_newest(self):
        s = LatestSlot()
        for i in range(5):
            s.put(i)
        seq, item = s.take(0, 0.1)
        assert (seq, item, s.dropped) == (5, 4, 4)
        assert s.take(seq, 0.01) == (5, None)


def subscriber(endpoint):
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.LINGER, 0)
    sub.connect(endpoint)
    return sub


def wait_joined(pub, sub, row):
    """Publish until the subscriber hears (ZeroMQ's subscriptions take a moment to arrive)."""
    for _ in range(200):
        pub.put(None, None, row)
        if sub.poll(10):
            while sub.poll(0):
                sub.recv()
            return
    raise AssertionError("the subscriber never joined")


class TestZmqPublisher:
    def test_loopback_latency_and_content(self):
        endpoint = f"tcp://127.0.0.1:{free_port()}"
        pub = ZmqPublisher(endpoint, "joint")
        sub = subscriber(endpoint)
        try:
            wait_joined(pub, sub, rows(1)[0])
            # the publisher reads the subscription notices as it publishes: the message that first reached the
            # subscriber may have gone out before its notice was read, the next one comes after it
            pub.put(None, None, rows(1)[0])
            assert sub.poll(1000)
            sub.recv()
            assert pub.subscribers == 1
            lat_ms = []
            for row in rows(50):
                pub.put(None, None, row)
                assert sub.poll(1000)
                msg = json.loads(sub.recv())
                lat_ms.append((time.time() - msg["sent_time_s"]) * 1e3)
                assert msg["frame"] == row.frame
                assert msg["position"][0] == pytest.approx(math.radians(row.angle_deg))
            med = statistics.median(lat_ms)
            print(f"ZeroMQ loopback latency: median {med:.3f} ms, max {max(lat_ms):.3f} ms")  # the benchmarks' to judge
            assert pub.stats.dropped == 0
        finally:
            sub.close()
            pub.close()

    def test_slow_subscriber_drops_counted(self):
        endpoint = f"tcp://127.0.0.1:{free_port()}"
        pub = ZmqPublisher(endpoint)
        sub = subscriber(endpoint)
        sub.setsockopt(zmq.RCVHWM, 1)
        try:
            wait_joined(pub, sub, rows(1)[0])
            sent0 = pub.stats.sent
            row = rows(1)[0]
            n = 0
            while pub.stats.dropped < 100 and n < 200_000:  # never read: the queues fill (the system's socket
                pub.put(None, None, row)  # buffers too: about 5000 here), then messages are dropped
                n += 1
            assert pub.stats.dropped == 100  # counted, and put() never waited
            assert pub.stats.sent - sent0 + pub.stats.dropped == n
        finally:
            sub.close()
            pub.close()

    @pytest.mark.parametrize(("rcvhwm", "rcvbuf", "most"), [(1, 4096, ZMQ_HWM + 30), (None, None, 600)])
    def test_a_stalled_subscriber_gets_what_was_queued_the_rest_counted(self, rcvhwm, rcvbuf, most):
        """600 messages at 1 kHz to a subscriber that reads none until the end: it gets what the publisher's queue
        (ZMQ_HWM), the system's buffers and its own RCVHWM held; every other message is counted as dropped.
        With RCVHWM 1 and a small receive buffer (examples/subscribe.py) that is about ZMQ_HWM; with ZeroMQ's
        defaults (RCVHWM 1000) the subscriber's own queue takes all 600."""
        endpoint = f"tcp://127.0.0.1:{free_port()}"
        pub = ZmqPublisher(endpoint)
        sub = zmq.Context.instance().socket(zmq.SUB)
        if rcvhwm is not None:
            sub.setsockopt(zmq.RCVHWM, rcvhwm)
            sub.setsockopt(zmq.RCVBUF, rcvbuf)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.setsockopt(zmq.LINGER, 0)
        sub.connect(endpoint)
        try:
            wait_joined(pub, sub, rows(1)[0])
            sent0, dropped0 = pub.stats.sent, pub.stats.dropped
            for row in rows(600):
                pub.put(None, None, row)
                time.sleep(0.001)
            time.sleep(0.3)
            got = []
            while sub.poll(200):
                got.append(json.loads(sub.recv())["frame"])
            dropped = pub.stats.dropped - dropped0
            assert pub.stats.sent - sent0 == len(got) and len(got) + dropped == 600
            assert got == sorted(got) and got[0] == 0  # the oldest kept, the newest dropped
            assert 0.9 * ZMQ_HWM <= len(got) <= most
        finally:
            sub.close()
            pub.close()

    def test_subscribers_counted_as_they_come_and_go(self):
        endpoint = f"tcp://127.0.0.1:{free_port()}"
        pub = ZmqPublisher(endpoint)
        subs = [subscriber(endpoint) for _ in range(3)]
        try:
            for sub in subs:
                wait_joined(pub, sub, rows(1)[0])
            assert pub.subscribers == 3
            subs.pop().close()
            for _ in range(100):
                pub.put(None, None, rows(1)[0])
                if pub.subscribers == 2:
                    break
                time.sleep(0.01)
            assert pub.subscribers == 2
        finally:
            for sub in subs:
                sub.close()
            pub.close()
        assert pub.stats.note == "3 subscriber(s) at most"

    def test_address_in_use_is_a_message(self):
        endpoint = f"tcp://127.0.0.1:{free_port()}"
        first = ZmqPublisher(endpoint)
        said = []
        try:
            second = ZmqPublisher(endpoint, say=said.append)
            assert not second.active and "in use" in said[0] and "tracking goes on" in said[0]
            second.put(None, None, rows(1)[0])  # does nothing, raises nothing
            second.close()
        finally:
            first.close()

    @pytest.mark.parametrize("endpoint", ["127.0.0.1:5556", "tcp://nohost.invalid.:x"])
    def test_bad_endpoint(self, endpoint):
        with pytest.raises(ConfigError, match="--publish"):
            ZmqPublisher(endpoint)


class TestUdpPublisher:
    def test_datagrams(self):
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(2.0)
        pub = UdpPublisher(f"127.0.0.1:{rx.getsockname()[1]}", "wrist")
        try:
            lat_ms = []
            for row in rows(20):
                pub.put(None, None, row)
                msg = json.loads(rx.recv(65536))
                lat_ms.append((time.time() - msg["sent_time_s"]) * 1e3)
                assert msg["name"] == ["wrist"] and msg["frame"] == row.frame
                assert msg["position"][0] == pytest.approx(math.radians(row.angle_deg))
            print(f"UDP loopback latency: median {statistics.median(lat_ms):.3f} ms")
            assert pub.stats.sent == 20 and pub.stats.dropped == 0
        finally:
            rx.close()
            pub.close()

    def test_nobody_listening(self):
        said = []
        pub = UdpPublisher(f"127.0.0.1:{free_port(socket.SOCK_DGRAM)}", say=said.append)
        for row in rows(10):
            pub.put(None, None, row)  # a refusal (ICMP) is a drop and one message at most
        assert pub.stats.sent + pub.stats.dropped == 10 and len(said) <= 1
        pub.close()

    @pytest.mark.parametrize("text", ["nohost", "host:", ":9870", "127.0.0.1:0", "127.0.0.1:70000", "h:p"])
    def test_bad_target(self, text):
        with pytest.raises(ConfigError, match="--udp"):
            parse_host_port(text, "--udp")

    def test_ipv6_target(self):
        assert parse_host_port("[::1]:9870", "--udp") == ("::1", 9870)


class TestSubscriberExample:
    def test_example_prints_the_stream(self):
        import importlib.util
        import threading
        from pathlib import Path

        path = Path(__file__).resolve().parents[2] / "examples" / "subscribe.py"
        spec = importlib.util.spec_from_file_location("subscribe_example", path)
        example = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(example)
        endpoint = f"tcp://127.0.0.1:{free_port()}"
        pub = ZmqPublisher(endpoint)
        lines = []
        t = threading.Thread(target=example.main, args=([endpoint, "--count", "3"], lines.append), daemon=True)
        t.start()
        try:
            row = rows(1)[0]
            for _ in range(300):  # until the example has joined and heard three
                pub.put(None, None, row)
                t.join(0.01)
                if not t.is_alive():
                    break
            assert len(lines) == 3
            assert f"{row.angle_deg:8.2f} deg" in lines[0] and "ok" in lines[0]
        finally:
            pub.close()
