"""The stream for controllers: every estimate as JointState-shaped JSON (``messages``), over ZeroMQ PUB
(``--publish tcp://127.0.0.1:5556``) or as UDP datagrams (``--udp HOST:PORT``).

Neither waits. For a ZeroMQ subscriber that does not keep up, the publisher queues ``ZMQ_HWM`` messages
(``SNDHWM``) and the system's send buffer ``ZMQ_SNDBUF`` bytes more; then messages are dropped and counted
(the socket is an XPUB with ``XPUB_NODROP``, so that a full queue is seen instead of silently discarded; while
one subscriber's queue is full, the others miss those messages too). What the subscriber holds on its side is
its own setting: its ``RCVHWM`` (ZeroMQ's default 1000 messages) and its socket's receive buffer; every message
is either received or counted as dropped. The subscribers are counted as they connect and leave (the socket's
monitor events). A datagram the system cannot take at once is dropped and counted. An address in use is a
message, and tracking goes on without that stream.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Callable

from ..errors import ConfigError
from ..io.frame import Frame
from ..io.sinks import TrackRow
from ..joint.estimator import JointEstimate
from . import require
from .addresses import warn_if_exposed
from .messages import JointStateFormatter, SessionClock
from .queues import SinkStats

#: messages the publisher queues for a ZeroMQ subscriber before new ones are dropped (about 3 s at 30 fps)
ZMQ_HWM = 100
#: the publisher's system send buffer, bytes (a message is a few hundred bytes: about 20 more messages)
ZMQ_SNDBUF = 8192
#: largest datagram sent (a message is a few hundred bytes)
MAX_DATAGRAM = 8192

Say = Callable[[str], None]


def _quiet(_: str) -> None:
    pass


def encode(message: dict) -> bytes:
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()


def check_endpoint(endpoint: str) -> str:
    """A ZeroMQ endpoint to bind: ``tcp://HOST:PORT`` with a port 1-65535 (ZeroMQ would take a port beyond that,
    or ``*``, as 'any free one') or ``ipc://PATH``; ConfigError otherwise."""
    if endpoint.startswith("ipc://") and len(endpoint) > len("ipc://"):
        return endpoint
    if endpoint.startswith("tcp://"):
        host, sep, port = endpoint[len("tcp://"):].rpartition(":")
        if sep and host and port.isdigit() and 0 < int(port) < 65536:
            return endpoint
    raise ConfigError(f"--publish {endpoint!r}: give a ZeroMQ endpoint tcp://HOST:PORT with a port 1-65535, "
                      "such as tcp://127.0.0.1:5556, or ipc://PATH")


class ZmqPublisher:
    """``--publish ENDPOINT``: a ZeroMQ PUB socket bound to ``endpoint`` (``tcp://HOST:PORT`` or ``ipc://PATH``)
    sending one JSON message per frame. Subscribers connect with a SUB socket and subscribe to ``b""``."""

    def __init__(self, endpoint: str, joint_name: str = "joint", say: Say = _quiet,
                 clock: SessionClock | None = None) -> None:
        zmq = require("zmq", "--publish")
        self._zmq = zmq
        check_endpoint(endpoint)
        self.endpoint = endpoint
        self.stats = SinkStats("publish")
        self.subscribers = 0
        self.format = JointStateFormatter(joint_name, clock=clock)
        self._ctx = zmq.Context.instance()
        self._sock = self._ctx.socket(zmq.XPUB)
        self._sock.setsockopt(zmq.SNDHWM, ZMQ_HWM)
        self._sock.setsockopt(zmq.SNDBUF, ZMQ_SNDBUF)
        self._sock.setsockopt(zmq.XPUB_NODROP, 1)
        self._sock.setsockopt(zmq.LINGER, 200)
        self._monitor = None
        self.peak_subscribers = 0
        try:
            self._sock.bind(endpoint)
        except zmq.ZMQError as exc:
            self._sock.close(0)
            self._sock = None
            if exc.errno == zmq.EADDRINUSE:
                self.stats.note = f"{endpoint} in use: not published"
                say(f"--publish {endpoint}: the address is in use (another program publishes there); the "
                    "estimates are not published, tracking goes on")
                return
            raise ConfigError(f"--publish {endpoint!r}: {exc.strerror}") from None
        self.endpoint = self._sock.getsockopt_string(zmq.LAST_ENDPOINT) or endpoint
        self._monitor = self._sock.get_monitor_socket(zmq.EVENT_ACCEPTED | zmq.EVENT_DISCONNECTED)
        if self.endpoint.startswith("tcp://"):
            host, _, port = self.endpoint[len("tcp://"):].rpartition(":")
            warn_if_exposed("--publish", "0.0.0.0" if host == "*" else host, int(port), "ZeroMQ publishing", say)

    @property
    def where(self) -> str:
        return f"publishing on {self.endpoint} (ZeroMQ PUB, JointState-shaped JSON)" if self.active else ""

    @property
    def active(self) -> bool:
        return self._sock is not None

    def _subscriptions(self) -> None:
        """Count the subscribers that connected and left (monitor events); the XPUB's subscription notices are
        read too, so that they do not pile up."""
        zmq = self._zmq
        from zmq.utils.monitor import parse_monitor_message

        while True:
            try:
                self._sock.recv(zmq.NOBLOCK)
            except zmq.Again:
                break
        if self._monitor is None:
            return
        while True:
            try:
                event = parse_monitor_message(self._monitor.recv_multipart(zmq.NOBLOCK))["event"]
            except zmq.Again:
                break
            if event == zmq.EVENT_ACCEPTED:
                self.subscribers += 1
            elif event == zmq.EVENT_DISCONNECTED:
                self.subscribers = max(0, self.subscribers - 1)
            self.peak_subscribers = max(self.peak_subscribers, self.subscribers)
        self.stats.note = f"{self.peak_subscribers} subscriber(s) at most" if self.peak_subscribers else ""

    def put(self, frame: Frame | None, est: JointEstimate | None, row: TrackRow) -> None:
        if self._sock is None:
            return
        self._subscriptions()
        message = self.format.message(row)
        message["sent_time_s"] = self.format.clock.wall()
        try:
            self._sock.send(encode(message), self._zmq.NOBLOCK)
            self.stats.sent += 1
        except self._zmq.Again:  # a subscriber's queue is full
            self.stats.dropped += 1
        except self._zmq.ZMQError:  # the socket is going away: nothing to publish to
            self.stats.dropped += 1

    def close(self) -> None:
        if self._sock is not None:
            self._subscriptions()
            self._sock.disable_monitor()
            self._monitor.close(0)
            self._monitor = None
            self._sock.close()
            self._sock = None


def parse_host_port(text: str, option: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:9870`` for IPv6) as (host, port); ConfigError when it is not one."""
    host, sep, port = text.strip().rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"{option} {text!r}: give HOST:PORT, e.g. 127.0.0.1:9870")
    return host.strip("[]"), int(port)


class UdpPublisher:
    """``--udp HOST:PORT``: one JSON datagram per frame to ``HOST:PORT`` (MATLAB/Simulink, LabVIEW read them
    with their UDP receive blocks). The socket never waits: a datagram the system cannot take is dropped."""

    def __init__(self, target: str, joint_name: str = "joint", say: Say = _quiet,
                 clock: SessionClock | None = None) -> None:
        host, port = parse_host_port(target, "--udp")
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise ConfigError(f"--udp {target!r}: unknown host ({exc.strerror})") from None
        family, _, _, _, self.address = infos[0]
        self.target = target
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self.stats = SinkStats("udp")
        self.format = JointStateFormatter(joint_name, clock=clock)
        self._say = say
        self._told = False

    @property
    def where(self) -> str:
        return f"sending datagrams to {self.target} (JointState-shaped JSON)"

    def put(self, frame: Frame | None, est: JointEstimate | None, row: TrackRow) -> None:
        message = self.format.message(row)
        message["sent_time_s"] = self.format.clock.wall()
        data = encode(message)
        try:
            if len(data) > MAX_DATAGRAM:
                raise BlockingIOError("message too long")
            self._sock.sendto(data, self.address)
            self.stats.sent += 1
        except OSError as exc:  # a full buffer, no route, a refusal reported from an earlier datagram
            self.stats.dropped += 1
            if not self._told and not isinstance(exc, BlockingIOError):
                self._told = True
                self._say(f"--udp {self.target}: {exc.strerror or exc}; datagrams are dropped while it lasts, "
                          "tracking goes on")

    def close(self) -> None:
        self._sock.close()
