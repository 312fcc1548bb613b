"""``--foxglove [HOST:]PORT``: the MCAP's channels served live over the Foxglove WebSocket protocol, so that the
Foxglove app (*Open connection*, *Foxglove WebSocket*, ``ws://127.0.0.1:8765``) shows the track as it is made.

The server is Foxglove's own (``foxglove-sdk``, the extra ``jointvision[live]``); the messages are those of
``--mcap`` (``logs.McapSink``, the same topics, schemas and encodings, time stamped alike), made on the same
kind of worker thread: the estimator never waits for a client or the JPEG encoder. Each client has the SDK's
queue of ``BACKLOG`` messages; a client that does not keep up loses the oldest.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType

from ..camera.model import CameraModel
from ..errors import ConfigError
from ..joint.model import JointModel
from . import require
from .addresses import parse_listen, warn_if_exposed
from .logs import McapSink
from .messages import SessionClock
from .queues import SinkStats

#: Foxglove's default WebSocket port
DEFAULT_PORT = 8765
#: messages queued per client before the oldest are dropped (the SDK's backlog)
BACKLOG = 1024

Say = Callable[[str], None]


def parse_foxglove_target(text: str) -> tuple[str, int]:
    """``--foxglove [HOST:]PORT`` as (host, port) (``addresses.parse_listen``)."""
    return parse_listen(text, "--foxglove", DEFAULT_PORT)


class _SdkWriter:
    """What ``McapSink`` writes with (an MCAP writer's ``register_schema``, ``register_channel``,
    ``add_message``, ``finish``), writing to the SDK's channels of one context served by one server."""

    def __init__(self, fg: ModuleType, host: str, port: int) -> None:
        self._fg = fg
        self.context = fg.Context()
        try:
            self.server = fg.start_server(name="jointvision", host=host, port=port, context=self.context,
                                          message_backlog_size=BACKLOG)
        except Exception as exc:  # the SDK raises its own error types for an address in use or refused
            raise ConfigError(f"--foxglove {host}:{port}: cannot serve there ({exc})") from None
        self.port = int(self.server.port)
        self._schemas: list[tuple[str, str, bytes]] = []
        self._channels: list[object] = []

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        self._schemas.append((name, encoding, data))
        return len(self._schemas)

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        name, encoding, data = self._schemas[schema_id - 1]
        schema = self._fg.Schema(name=name, encoding=encoding, data=data)
        self._channels.append(self._fg.Channel(topic, message_encoding=message_encoding, schema=schema,
                                               context=self.context))
        return len(self._channels) - 1

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        self._channels[channel_id].log(data, log_time=log_time)  # type: ignore[attr-defined]

    def flush(self) -> None:
        """Nothing to flush: every message is sent as it is logged."""

    def finish(self) -> None:
        for ch in self._channels:
            ch.close()  # type: ignore[attr-defined]
        self.server.stop()


class _NoFile:
    def close(self) -> None:
        pass


class FoxgloveServer(McapSink):
    """The Foxglove WebSocket server on ``target`` (``[HOST:]PORT``; (host, 0) picks a free port, for tests)
    with the MCAP's channels (see ``logs``)."""

    def __init__(self, target: str | tuple[str, int], camera: CameraModel, model: JointModel,
                 joint_name: str = "joint", say: Say | None = None, clock: SessionClock | None = None) -> None:
        self._fg = require("foxglove", "--foxglove")
        self._target = parse_foxglove_target(target) if isinstance(target, str) else target
        super().__init__(f"foxglove://{self._target[0]}:{self._target[1]}", camera, model, joint_name, clock)
        self.stats = SinkStats("foxglove")
        warn_if_exposed("--foxglove", self.host, self.port, "the Foxglove WebSocket server", say or (lambda _m: None))

    def _open_writer(self, mcap_writer: object) -> object:
        self._fh = _NoFile()
        self._sdk = _SdkWriter(self._fg, *self._target)
        return self._sdk

    def _discard(self) -> None:
        if self._fh is not None:
            self._fh = None
            self._sdk.server.stop()

    @property
    def host(self) -> str:
        return self._target[0]

    @property
    def port(self) -> int:
        return self._sdk.port

    @property
    def where(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"serving Foxglove WebSocket on ws://{h}:{self.port} (the MCAP's channels, live)"
