"""``--igtl [HOST:]PORT``: the track as OpenIGTLink messages, for 3D Slicer (OpenIGTLinkIF) and PLUS clients.

A TCP server (127.0.0.1 unless a host is given) sends every client, for each frame (header version 1, the
frame's own time on the session clock, ``messages.SessionClock``, as the messages' time stamp):

- ``TRANSFORM`` ``ProximalToCamera`` and ``DistalToCamera``: the fitted marker poses in the camera
  frame (OpenCV's: x right, y down, z forward), mm, only for a marker whose pose the frame gave;
- ``TRANSFORM`` ``HingeToCamera``: the hinge frame (z along the hinge axis, through the hinge point when the
  joint file has one, turned by the angle) in the camera frame, mm, only for a frame with an angle;
- ``STRING`` ``JointAngleDeg``: the angle in degrees (``"12.3456"``), only for a frame with an angle;
- ``STRING`` ``JointStatus``: the frame's status (``ok``, ``ambiguous``, ``missing_distal``, ...), every frame.

Slicer's OpenIGTLinkIF makes a linear transform node of each TRANSFORM and a text node of each STRING, named by
the device name (Slicer's "XToY" naming; a version-1 header holds names of up to 20 characters). The messages
are packed by ``pyigtl`` (the extra ``jointvision[live]``). Each client has a queue of ``MAX_QUEUED_FRAMES``
frames: a client that does not keep up loses its oldest frames (counted as dropped), one that goes away is
noted; none of them holds the estimator.
"""

from __future__ import annotations

import socket
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from ..errors import ConfigError
from ..io.frame import Frame
from ..io.sinks import TrackRow
from ..joint.estimator import JointEstimate
from ..joint.model import JointModel
from . import require
from .addresses import parse_listen, warn_if_exposed
from .logs import hinge_T
from .messages import JointStateFormatter, SessionClock
from .queues import SinkStats

#: frames a client may have waiting before its oldest are dropped (about 3 s at 30 fps)
MAX_QUEUED_FRAMES = 100
#: a client that cannot take a frame's messages for this long is let go, s
SEND_TIMEOUT_S = 5.0
#: OpenIGTLink's registered port
DEFAULT_PORT = 18944

Say = Callable[[str], None]


def _quiet(_: str) -> None:
    pass


def parse_igtl_target(text: str) -> tuple[str, int]:
    """``--igtl [HOST:]PORT`` as (host, port) (``addresses.parse_listen``)."""
    return parse_listen(text, "--igtl", DEFAULT_PORT)


class _Client:
    def __init__(self, conn: socket.socket, address: str, stats: SinkStats, say: Say) -> None:
        self.conn, self.address, self.stats, self.say = conn, address, stats, say
        self.queue: deque[bytes] = deque()
        self.ready = threading.Condition()
        self.closed = False
        conn.settimeout(SEND_TIMEOUT_S)
        threading.Thread(target=self._send_loop, name=f"igtl-{address}", daemon=True).start()

    def push(self, data: bytes) -> None:
        with self.ready:
            if len(self.queue) >= MAX_QUEUED_FRAMES:
                self.queue.popleft()
                self.stats.dropped += 1
            self.queue.append(data)
            self.ready.notify()

    def _send_loop(self) -> None:
        while True:
            with self.ready:
                while not self.queue and not self.closed:
                    self.ready.wait(0.5)
                if self.closed:
                    break
                data = self.queue.popleft()
                self.ready.notify_all()
            try:
                self.conn.sendall(data)
                self.stats.sent += 1
            except OSError as exc:
                if not self.closed:
                    self.say(f"--igtl: client {self.address} went away ({exc.strerror or exc})")
                break
        self.close()

    def close(self) -> None:
        with self.ready:
            self.closed = True
            self.ready.notify()
        try:
            self.conn.close()
        except OSError:
            pass


class IgtlServer:
    """The OpenIGTLink server (see the module's text) on ``target`` (``[HOST:]PORT``; ``port`` 0 given as a
    number picks a free one, for tests)."""

    def __init__(self, target: str | tuple[str, int], model: JointModel, joint_name: str = "joint",
                 say: Say = _quiet, clock: SessionClock | None = None) -> None:
        self._igtl = require("pyigtl", "--igtl")
        host, port = parse_igtl_target(target) if isinstance(target, str) else target
        self.model = model
        self.stats = SinkStats("igtl")
        self.format = JointStateFormatter(joint_name, clock=clock)
        self._say = say
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise ConfigError(f"--igtl {host}:{port}: cannot listen there ({exc.strerror or exc})") from None
        self._sock.listen(8)
        self.host, self.port = host, int(self._sock.getsockname()[1])
        warn_if_exposed("--igtl", host, self.port, "OpenIGTLink", say)
        self._closed = False
        threading.Thread(target=self._accept_loop, name="igtl-accept", daemon=True).start()

    @property
    def where(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"serving OpenIGTLink on {h}:{self.port} (TRANSFORM and STRING messages, for 3D Slicer)"

    @property
    def clients(self) -> int:
        with self._lock:
            return sum(not c.closed for c in self._clients)

    def _accept_loop(self) -> None:
        while not self._closed:
            try:
                conn, addr = self._sock.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(conn, f"{addr[0]}:{addr[1]}", self.stats, self._say)
            threading.Thread(target=self._drain, args=(client,), daemon=True).start()
            with self._lock:
                self._clients = [c for c in self._clients if not c.closed] + [client]
                self.stats.note = f"{len(self._clients)} client(s)"

    @staticmethod
    def _drain(client: _Client) -> None:
        """Read and discard what a client sends (Slicer sends its own messages), until it goes away."""
        while not client.closed:
            try:
                if not client.conn.recv(4096):
                    break
            except TimeoutError:
                continue
            except OSError:
                break
        client.close()

    def messages(self, est: JointEstimate | None, row: TrackRow) -> list[object]:
        """The frame's OpenIGTLink messages (pyigtl objects), time stamped with the frame's own time."""
        igtl = self._igtl
        stamp = float(self.format.message(row)["stamp"])
        out: list[object] = []
        prox = None if est is None else est.cam_T_prox
        dist = None if est is None else est.cam_T_dist
        if prox is not None:
            out.append(igtl.TransformMessage(np.asarray(prox), timestamp=stamp, device_name="ProximalToCamera"))
        if dist is not None:
            out.append(igtl.TransformMessage(np.asarray(dist), timestamp=stamp, device_name="DistalToCamera"))
        if row.has_angle:
            if prox is not None:
                out.append(igtl.TransformMessage(np.asarray(prox) @ hinge_T(self.model, row.angle_deg),
                                                 timestamp=stamp, device_name="HingeToCamera"))
            out.append(igtl.StringMessage(f"{row.angle_deg:.4f}", timestamp=stamp, device_name="JointAngleDeg"))
        out.append(igtl.StringMessage(str(row.status), timestamp=stamp, device_name="JointStatus"))
        return out

    def put(self, frame: Frame | None, est: JointEstimate | None, row: TrackRow) -> None:
        with self._lock:
            clients = [c for c in self._clients if not c.closed]
        if not clients:
            self.format.message(row)  # keeps the formatter's velocity and sequence going
            return
        data = b"".join(m.pack() for m in self.messages(est, row))  # type: ignore[attr-defined]
        for c in clients:
            c.push(data)

    def close(self, flush_s: float = 1.0) -> None:
        """Stop listening; each client's queued frames are sent for up to ``flush_s``, then it is let go."""
        self._closed = True
        try:
            self._sock.close()
        except OSError:
            pass
        with self._lock:
            clients = list(self._clients)
        deadline = time.monotonic() + flush_s
        for c in clients:
            with c.ready:
                while c.queue and not c.closed and time.monotonic() < deadline:
                    c.ready.wait(0.01)
            c.close()
