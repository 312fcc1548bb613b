"""The live web view (``track --serve``): a page served by the tool itself, no internet needed.

- ``GET /`` and ``/app.js``: the page (the picture, a scrolling plot of the raw and filtered angle, status,
  buttons);
- ``GET /stream.mjpg``: the pictures as MJPEG (``multipart/x-mixed-replace``), the newest one whenever the client
  is ready; ``GET /frame.jpg``: the newest picture (``?after=SEQ``: one newer than that; the headers
  ``X-Picture-Seq``, ``X-Frame`` and ``X-Run`` say which picture, frame and run it is; the page shows it with the
  row of that frame, so that picture, number and plot agree);
- ``GET /events``: server-sent events, one JSON object per frame (``t_s, frame, angle_deg, angle_raw_deg,
  status, sigma_deg, fps, latency_ms, flags``), and ``event: state`` when recording or the zero change;
- ``GET /api/latest``: JSON ``t_s, frame, angle_deg, status, sigma_deg, fps`` (and the rest of an event);
- ``POST /api/zero``: record the zero from the next frames (the joint held at 0 deg);
- ``POST /api/record``: ``{"on": true}`` starts recording rows to a CSV, ``{"on": false}`` stops.

The estimator only hands each frame over (``put``): the newest frame waits in a latest-only slot for the view's
own thread, which draws and encodes at most ``max_fps`` pictures a second, and only while someone watches; a
frame that a newer one replaces before it was drawn is dropped (counted). Each client is served on a thread of
its own and always gets the newest picture: a slow one skips pictures, one that stops reading for
``WRITE_TIMEOUT_S`` is let go, one that leaves is noted; none of them can hold the estimator.

Bound to 127.0.0.1 unless told otherwise (an empty ``--host`` is refused; any other address than loopback is
warned about, with the addresses it is reached at). A request whose Host header is not exactly one
``name[:port]`` naming this server (loopback, the address it was reached at, the machine's name, the
``--host`` given; no userinfo, no second Host header) is refused (DNS rebinding), and so is one whose Origin is
not the page's own (another site's page posting to the buttons). A request body beyond ``_MAX_BODY`` bytes is
refused unread (413).
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Protocol

import numpy as np

from ..camera.model import CameraModel
from ..errors import ConfigError
from ..io.frame import Frame
from ..io.sinks import TrackRow
from ..joint.estimator import JointEstimate
from ..joint.model import JointModel
from .addresses import check_host, is_loopback, listening_addresses, network_warning, wildcard
from .messages import SessionClock, flags_of
from .overlay import draw_overlay, to_jpeg
from .queues import LatestSlot, SinkStats

#: a client that cannot take a picture or an event for this long is let go, s
WRITE_TIMEOUT_S = 10.0
#: rows kept for clients of /events that fall behind
ROW_RING = 600
#: how long a /frame.jpg request keeps the pictures coming without a stream client, s
PULL_KEEP_S = 3.0
_MAX_BODY = 1024
LOOPBACK_NAMES = {"127.0.0.1", "localhost", "::1", "[::1]"}

Say = Callable[[str], None]


class LiveActions(Protocol):
    """What the page's buttons ask the track for (``jointvision.app.live.LiveActions``)."""

    def request_zero(self) -> str: ...

    def set_recording(self, on: bool) -> str: ...

    def state(self) -> dict: ...


def _finite(v: float | None) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def row_json(row: TrackRow, fps: float | None, stamp: float | None = None) -> dict:
    """What the page and ``/api/latest`` get for a row (``stamp``: the frame's time on the session clock)."""
    return {
        "t_s": row.t_s,
        "stamp": stamp,
        "frame": row.frame,
        "angle_deg": _finite(row.angle_deg) if row.has_angle else None,
        "status": str(row.status),
        "sigma_deg": _finite(row.sigma_deg),
        "fps": fps,
        "angle_raw_deg": _finite(row.angle_raw_deg),
        "filtered": bool(row.filter),
        "latency_ms": _finite(row.latency_ms),
        "flags": flags_of(row),
        "dropped_frames": row.dropped_frames,
    }


#: a host name or IPv4 address (RFC 3986's reg-name without percent-encoding), and an optional port
_HOST_RE = re.compile(r"(?P<host>[a-z0-9](?:[a-z0-9.-]{0,253})?|\[(?P<v6>[0-9a-f:.]+)\])(?::(?P<port>[0-9]{1,5}))?")


def host_name(value: str) -> str | None:
    """The host of a Host header (``name[:port]``, ``[v6][:port]``), lower case, without the port; None for a
    value that is not one (userinfo, a path, spaces, a bare IPv6 address, a port beyond 65535)."""
    m = _HOST_RE.fullmatch(value.strip().lower())
    if m is None or (m.group("port") is not None and not 0 < int(m.group("port")) < 65536):
        return None
    return m.group("v6") or m.group("host")


def host_allowed(headers: object, allowed: set[str], local_address: str) -> bool:
    """Whether a request's Host header names this server: exactly one, a valid host (``host_name``) that is one
    of ``allowed`` or the address the request reached (``local_address``); else refused (DNS rebinding)."""
    hosts = headers.get_all("Host") or []  # type: ignore[attr-defined]
    if len(hosts) != 1:  # none, or two that could disagree
        return False
    name = host_name(hosts[0])
    return name is not None and (name in allowed or name == local_address.lower())


def _machine_names() -> set[str]:
    names = set()
    try:
        names |= {socket.gethostname().lower(), socket.getfqdn().lower()}
    except OSError:
        pass
    return names


def _bind_family(host: str) -> int:
    return socket.AF_INET6 if ":" in host else socket.AF_INET


class LiveView:
    """``--serve``: the web view as a sink. ``model_of()`` gives the joint model in use (it changes when the zero
    is recorded); ``say`` hears of clients leaving and of a port in use."""

    def __init__(self, camera: CameraModel, model_of: Callable[[], JointModel], host: str = "127.0.0.1",
                 port: int = 8080, actions: LiveActions | None = None, say: Say | None = None,
                 max_fps: float = 30.0, max_width: int = 960, now: Callable[[], float] = time.monotonic,
                 clock: SessionClock | None = None) -> None:
        if not 0 <= port < 65536:
            raise ConfigError(f"--port {port}: give a port number 1-65535")
        host = check_host(host)
        self.camera, self.model_of, self.actions = camera, model_of, actions
        self.say = say or (lambda _m: None)
        self.max_fps, self.max_width, self.now = max_fps, max_width, now
        self.clock = clock
        self.stats = SinkStats("live view")
        self._frames: LatestSlot[tuple[np.ndarray, JointEstimate | None, TrackRow]] = LatestSlot()
        self._rows: deque[tuple[int, dict]] = deque(maxlen=ROW_RING)
        self._row_seq = 0
        self._row_cond = threading.Condition()
        self._times: deque[float] = deque()
        self._latest: dict | None = None
        self._jpeg: tuple[int, int, bytes] = (0, -1, b"")
        self._jpeg_cond = threading.Condition()
        self._stream_clients = 0
        self._clients_lock = threading.Lock()
        self._pull_until = 0.0
        self.closed = False
        self.run_id = f"{os.getpid()}-{time.time_ns()}"  # a new run (the tracker restarted): the page starts over
        self._allowed = LOOPBACK_NAMES | _machine_names()
        if not wildcard(host):
            self._allowed.add(host.strip("[]").lower())
        self.server = self._bind(host.strip("[]"), port)
        self.host = host
        self.port = self.server.server_address[1]
        self.addresses = listening_addresses(host)
        if not is_loopback(host):
            self.say(network_warning("--host", host, "the live view", [self._url(a) for a in self.addresses],
                                     "anyone who reaches it can see the picture and press its buttons"))
        self._threads = [threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.2},
                                          name="live-http", daemon=True),
                         threading.Thread(target=self._draw_loop, name="live-draw", daemon=True)]
        for t in self._threads:
            t.start()

    def _url(self, address: str) -> str:
        return f"http://{'[' + address + ']' if ':' in address else address}:{self.port}/"

    @property
    def url(self) -> str:
        """The page's address: the one bound, or for 0.0.0.0 (::) loopback."""
        return self._url(self.addresses[-1] if wildcard(self.host) else self.host.strip("[]"))

    @property
    def where(self) -> str:
        return f"live view on {self.url}"

    def _bind(self, host: str, port: int) -> ThreadingHTTPServer:
        handler = _make_handler(self)

        class Server(ThreadingHTTPServer):
            daemon_threads = True
            address_family = _bind_family(host)

            def handle_error(self, request: object, client_address: object) -> None:  # a client that went away
                pass

        try:
            return Server((host, port), handler)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE and port != 0:
                server = Server((host, 0), handler)
                self.say(f"--port {port} is in use (another program serves there): the live view is on port "
                         f"{server.server_address[1]} instead")
                return server
            if isinstance(exc, socket.gaierror) or exc.errno in (errno.EADDRNOTAVAIL, errno.EAFNOSUPPORT):
                raise ConfigError(f"--host {host!r}: not an address of this computer ({exc.strerror})") from None
            raise ConfigError(f"cannot serve on {host}:{port}: {exc.strerror or exc}") from None

    # ----------------------------------------------------------------- the estimator's side (returns at once)
    def put(self, frame: Frame | None, est: JointEstimate | None, row: TrackRow) -> None:
        t = row.ready_time_s if math.isfinite(row.ready_time_s) else self.now()
        self._times.append(t)
        while len(self._times) > 2 and t - self._times[0] > 1.0:
            self._times.popleft()
        span = self._times[-1] - self._times[0]
        fps = (len(self._times) - 1) / span if span > 0 else None
        item = row_json(row, fps, self.clock.stamp(row) if self.clock is not None else None)
        item["run"] = self.run_id
        with self._row_cond:
            self._row_seq += 1
            self._rows.append((self._row_seq, item))
            self._latest = item
            self._row_cond.notify_all()
        if frame is not None and frame.image is not None:
            self._frames.put((frame.image, est, row))

    # ----------------------------------------------------------------- the view's own thread
    def _watched(self) -> bool:
        return self._stream_clients > 0 or self.now() < self._pull_until

    def _draw_loop(self) -> None:
        last, last_t = 0, -math.inf
        while not self.closed:
            wait = 1.0 / self.max_fps - (self.now() - last_t)
            if wait > 0:
                time.sleep(wait)
            seq, item = self._frames.take(last, 0.5)
            if item is None or not self._watched():
                continue
            last, last_t = seq, self.now()
            image, est, row = item
            try:
                jpeg = to_jpeg(draw_overlay(image, est, row, self.model_of(), self.camera, self.max_width))
            except Exception as exc:  # noqa: BLE001 - a picture that cannot be drawn must not stop the view
                self.say(f"live view: a picture could not be drawn ({type(exc).__name__}: {exc})")
                continue
            with self._jpeg_cond:
                self._jpeg = (self._jpeg[0] + 1, row.frame, jpeg)
                self._jpeg_cond.notify_all()
            self.stats.sent += 1

    def next_jpeg(self, after: int, timeout_s: float) -> tuple[int, int, bytes] | None:
        with self._jpeg_cond:
            self._jpeg_cond.wait_for(lambda: self._jpeg[0] > after or self.closed, timeout_s)
            return self._jpeg if self._jpeg[0] > after else None

    def rows_after(self, seq: int, timeout_s: float) -> tuple[int, list[dict], int]:
        """(newest seq, the rows after ``seq``, how many were lost from the ring)."""
        with self._row_cond:
            self._row_cond.wait_for(lambda: self._row_seq > seq or self.closed, timeout_s)
            rows = [r for s, r in self._rows if s > seq]
            first = self._rows[0][0] if self._rows else self._row_seq + 1
            lost = max(0, first - seq - 1) if seq else 0
            return self._row_seq, rows, lost

    def latest(self) -> dict | None:
        return self._latest

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._frames.close()
        with self._row_cond:
            self._row_cond.notify_all()
        with self._jpeg_cond:
            self._jpeg_cond.notify_all()
        self.server.shutdown()
        self.server.server_close()
        self.stats.dropped = self._frames.dropped
        self.stats.note = "pictures drawn for the page; frames replaced before they were drawn are dropped"


def _page(name: str) -> bytes:
    return resources.files("jointvision.live").joinpath(name).read_bytes()


def _make_handler(view: LiveView) -> type[BaseHTTPRequestHandler]:
    page, script = _page("page.html"), _page("app.js")

    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"
        server_version = "jointvision"

        def log_message(self, *args: object) -> None:
            pass

        @property
        def client(self) -> str:
            return f"{self.client_address[0]}:{self.client_address[1]}"

        def _head(self, code: int, kind: str, length: int | None = None,
                  extra: dict[str, str] | None = None) -> None:
            self.send_response(code)
            self.send_header("Content-Type", kind)
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("Content-Security-Policy",
                             "default-src 'self'; img-src 'self' blob:; style-src 'self' 'unsafe-inline'")
            for k, v in (extra or {}).items():
                self.send_header(k, v)
            if length is not None:
                self.send_header("Content-Length", str(length))
            else:
                self.send_header("Connection", "close")
            self.end_headers()

        def _send(self, code: int, body: bytes, kind: str, extra: dict[str, str] | None = None) -> None:
            try:
                self._head(code, kind, len(body), extra)
                self.wfile.write(body)
            except OSError:  # the client went away
                self.close_connection = True

        def _json(self, code: int, body: object) -> None:
            self._send(code, json.dumps(body, allow_nan=False).encode(), "application/json")

        def _allowed(self) -> bool:
            if not host_allowed(self.headers, view._allowed, self.connection.getsockname()[0]):
                return False
            host = self.headers["Host"]
            origin = self.headers.get("Origin")
            return origin is None or origin.strip().lower() == f"http://{host.strip().lower()}"

        def do_GET(self) -> None:  # noqa: N802
            if not self._allowed():
                self._json(403, {"error": "refused: a request from another site or for another host"})
                return
            path = self.path.split("?", 1)[0]
            if path == "/":
                self._send(200, page, "text/html; charset=utf-8")
            elif path == "/app.js":
                self._send(200, script, "text/javascript; charset=utf-8")
            elif path == "/api/latest":
                latest = view.latest()
                body = dict(latest) if latest is not None else {"t_s": None, "frame": None, "angle_deg": None,
                                                                  "status": "waiting", "sigma_deg": None,
                                                                  "fps": None}
                if view.actions is not None:
                    body["state"] = view.actions.state()
                self._json(200, body)
            elif path == "/frame.jpg":
                view._pull_until = view.now() + PULL_KEEP_S
                query = self.path.partition("?")[2]
                after = next((int(v) for k, _, v in (q.partition("=") for q in query.split("&"))
                              if k == "after" and v.isdigit()), 0)
                got = view.next_jpeg(after, 2.0)
                if got is None:
                    self._json(503, {"error": "no picture yet"})
                else:
                    self._send(200, got[2], "image/jpeg",
                               {"X-Picture-Seq": str(got[0]), "X-Frame": str(got[1]), "X-Run": view.run_id})
            elif path == "/stream.mjpg":
                self._stream()
            elif path == "/events":
                self._events()
            else:
                self._json(404, {"error": "not found"})

        def do_POST(self) -> None:  # noqa: N802
            if not self._allowed():
                self._json(403, {"error": "refused: a request from another site or for another host"})
                return
            path = self.path.split("?", 1)[0]
            lengths = self.headers.get_all("Content-Length") or ["0"]
            try:
                n = int(lengths[0]) if len(lengths) == 1 and lengths[0].strip().isdigit() else -1
            except ValueError:
                n = -1
            if n > _MAX_BODY:  # never read: the request is refused and the connection closed
                self.close_connection = True
                self._json(413, {"error": f"the request body is limited to {_MAX_BODY} bytes"})
                return
            if n < 0 or self.headers.get("Transfer-Encoding"):
                self.close_connection = True
                self._json(400, {"error": "give the body's Content-Length (one, a number)"})
                return
            try:
                body = json.loads(self.rfile.read(n)) if n > 0 else {}
            except (ValueError, OSError):
                body = None
            if not isinstance(body, dict):
                self._json(400, {"error": "the request must be a small JSON object"})
            elif view.actions is None:
                self._json(404, {"error": "not found"})
            elif path == "/api/zero":
                self._json(200, {"message": view.actions.request_zero(), "state": view.actions.state()})
            elif path == "/api/record":
                on = body.get("on")
                if not isinstance(on, bool):
                    self._json(400, {"error": 'give {"on": true} or {"on": false}'})
                else:
                    self._json(200, {"message": view.actions.set_recording(on), "state": view.actions.state()})
            else:
                self._json(404, {"error": "not found"})

        def do_PUT(self) -> None:  # noqa: N802
            self._json(405, {"error": "method not allowed"})

        do_DELETE = do_PATCH = do_PUT  # noqa: N815

        def _stream(self) -> None:
            """MJPEG: the newest picture whenever the previous one was taken."""
            self.close_connection = True
            sent = skipped = 0
            last = view._jpeg[0]
            why = "left"
            with view._clients_lock:
                view._stream_clients += 1
            try:
                self.connection.settimeout(WRITE_TIMEOUT_S)
                self._head(200, "multipart/x-mixed-replace; boundary=jpegframe")
                while not view.closed:
                    got = view.next_jpeg(last, 0.5)
                    if got is None:
                        if self._gone():
                            raise ConnectionResetError
                        continue
                    n, _, data = got
                    skipped += max(0, n - last - 1) if sent else 0
                    last = n
                    self.wfile.write(b"--jpegframe\r\nContent-Type: image/jpeg\r\nContent-Length: "
                                     + str(len(data)).encode() + b"\r\n\r\n" + data + b"\r\n")
                    sent += 1
                why = "was let go: the live view ended"
            except TimeoutError:
                why = f"stopped reading for {WRITE_TIMEOUT_S:g} s and was let go"
            except OSError:
                why = "disconnected"
            finally:
                with view._clients_lock:
                    view._stream_clients -= 1
            if not view.closed:
                view.say(f"live view: client {self.client} {why} after {sent} pictures ({skipped} skipped while it "
                         "was busy); tracking goes on")

        def _gone(self) -> bool:
            """Whether the client closed its side (seen while no picture is coming)."""
            try:
                ready, _, _ = select.select([self.connection], [], [], 0)
                return bool(ready) and self.connection.recv(1, socket.MSG_PEEK) == b""
            except (OSError, ValueError):
                return True

        def _events(self) -> None:
            """Server-sent events: every row, and the buttons' state when it changes."""
            self.close_connection = True
            seq, _, _ = view.rows_after(0, 0.0)
            seq = max(0, seq - 1)  # the newest row first
            state = None
            try:
                self.connection.settimeout(WRITE_TIMEOUT_S)
                self._head(200, "text/event-stream")
                while not view.closed:
                    seq, rows, _lost = view.rows_after(seq, 1.0)
                    chunks = [b"data: " + json.dumps(r, allow_nan=False).encode() + b"\n\n" for r in rows]
                    if view.actions is not None:
                        now_state = view.actions.state()
                        if now_state != state:
                            state = now_state
                            chunks.append(b"event: state\ndata: " + json.dumps(state).encode() + b"\n\n")
                    self.wfile.write(b"".join(chunks) if chunks else b": still here\n\n")
            except OSError:  # gone, or too slow: the browser reconnects by itself
                pass

    return Handler
