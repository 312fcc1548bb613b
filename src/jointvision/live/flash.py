"""The flashing screen of 'jointvision latency SOURCE': a page the tool serves, opened on the screen the camera
films (on the same computer: the page's times are this computer's clock).

- ``GET /``, ``/flash.js``: the page; pressing Start makes it full screen and flips it white and black;
- ``GET /schedule``: ``{"offsets_s": [...], "lead_s": s}``, the flips' times after the start;
- ``POST /start``, ``/flip`` (``{"i", "bright", "t_ms"}``: when the change was presented, ms since the epoch) and
  ``/done``: what the page did.

The page's times are turned into the host's monotonic clock (the one frames are stamped with) by the offset
between the two clocks taken when the server starts. Bound to 127.0.0.1 unless told otherwise; a request whose
Host header is not this server's, or whose body is larger than 1 kB, is refused.
"""

from __future__ import annotations

import json
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

from ..camera.latency import Flip
from ..errors import ConfigError
from .addresses import check_host, exposed_warning
from .web import LOOPBACK_NAMES, host_allowed

_MAX_BODY = 1024


class FlashPage:
    """The page's server on ``host``:``port`` (0: a free port) showing the flips ``offsets_s`` (s after the
    page's start, which comes ``lead_s`` after Start is pressed)."""

    def __init__(self, offsets_s: list[float], host: str = "127.0.0.1", port: int = 8770,
                 lead_s: float = 1.0) -> None:
        if not 0 <= port <= 65535:
            raise ConfigError(f"--port {port}: give 1-65535 (0 for a free one)")
        host = check_host(host)
        self.offsets_s, self.lead_s = list(offsets_s), float(lead_s)
        self.host = host
        # host monotonic = epoch - offset
        self._offset = time.time() - time.monotonic()
        self._lock = threading.Lock()
        self._flips: list[Flip] = []
        self.started = threading.Event()
        self.done = threading.Event()
        self.start_s = math.nan
        try:
            self._server = ThreadingHTTPServer((host, port), _handler(self))
        except OSError as exc:
            raise ConfigError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
        self._server.daemon_threads = True
        self.port = int(self._server.server_address[1])
        self._thread = threading.Thread(target=self._server.serve_forever, name="flash-page", daemon=True)
        self._thread.start()

    @property
    def warning(self) -> str:
        """What to say when the page is served beyond this computer ("" on loopback)."""
        return exposed_warning("--host", self.host, self.port, "the flashing page",
                               "its times are only right on this computer's screen")

    @property
    def url(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{h}:{self.port}/"

    def mono_s(self, epoch_ms: float) -> float:
        """A page time (ms since the epoch) on the host's monotonic clock (s)."""
        return epoch_ms / 1e3 - self._offset

    def record(self, kind: str, body: dict) -> None:
        if kind == "start":
            self.start_s = self.mono_s(float(body["t_ms"]))
            self.started.set()
        elif kind == "flip":
            t = float(body["t_ms"])
            if not math.isfinite(t):
                raise ValueError("t_ms")
            with self._lock:
                self._flips.append(Flip(self.mono_s(t), bool(body["bright"])))
        elif kind == "done":
            self.done.set()

    @property
    def flips(self) -> list[Flip]:
        with self._lock:
            return list(self._flips)

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()


def _handler(page: FlashPage) -> type[BaseHTTPRequestHandler]:
    files = resources.files("jointvision.live")
    body_of = {"/": (files.joinpath("flash.html").read_bytes(), "text/html; charset=utf-8"),
               "/flash.js": (files.joinpath("flash.js").read_bytes(), "text/javascript; charset=utf-8")}
    allowed = LOOPBACK_NAMES | {page.host.lower().strip("[]")}

    class Handler(BaseHTTPRequestHandler):
        server_version = "jointvision"

        def log_message(self, *args: object) -> None:
            pass

        def _send(self, code: int, body: bytes, kind: str) -> None:
            try:
                self.send_response(code)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)
            except OSError:
                pass

        def _allowed(self) -> bool:
            return host_allowed(self.headers, allowed, self.connection.getsockname()[0])

        def do_GET(self) -> None:  # noqa: N802
            if not self._allowed():
                self._send(403, b"forbidden", "text/plain")
            elif self.path == "/schedule":
                self._send(200, json.dumps({"offsets_s": page.offsets_s, "lead_s": page.lead_s}).encode(),
                           "application/json")
            elif self.path in body_of:
                self._send(200, *body_of[self.path])
            else:
                self._send(404, b"not found", "text/plain")

        def do_POST(self) -> None:  # noqa: N802
            if not self._allowed():
                self._send(403, b"forbidden", "text/plain")
                return
            try:
                length = int(self.headers.get("Content-Length", "0"))
            except ValueError:
                length = -1
            if not 0 <= length <= _MAX_BODY:
                self._send(413, b"body too large", "text/plain")
                self.close_connection = True
                return
            kind = self.path.strip("/")
            try:
                body = json.loads(self.rfile.read(length) or b"{}")
                if kind not in ("start", "flip", "done") or not isinstance(body, dict):
                    raise ValueError(kind)
                page.record(kind, body)
            except (ValueError, KeyError, TypeError):
                self._send(400, b"bad request", "text/plain")
                return
            self._send(200, b"{}", "application/json")

    return Handler
