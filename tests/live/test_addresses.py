"""Every live server on an address other than loopback warns, listing the addresses it is reached at; on
loopback none does. The addresses listed are ones it answers on."""

from __future__ import annotations

import socket

import pytest

from jointvision.live.addresses import check_host, is_loopback, listening_addresses
from jointvision.live.publish import ZmqPublisher

from .live_frames import free_port, sim_track


def open_server(kind: str, host: str, say):
    _, _, _, camera, model = sim_track()
    if kind == "publish":
        pytest.importorskip("zmq")
        return ZmqPublisher(f"tcp://{host}:{free_port()}", say=say)
    if kind == "igtl":
        pytest.importorskip("pyigtl")
        from jointvision.live.igtl import IgtlServer

        return IgtlServer((host, 0), model, say=say)
    pytest.importorskip("foxglove")
    from jointvision.live.foxglove_ws import FoxgloveServer

    return FoxgloveServer((host, 0), camera, model, say=say)


@pytest.mark.parametrize("kind", ["publish", "igtl", "foxglove"])
def test_every_server_warns_off_loopback(kind):
    said: list[str] = []
    server = open_server(kind, "127.0.0.1", said.append)
    server.close()
    assert not any(m.startswith("warning") for m in said)
    server = open_server(kind, "0.0.0.0", said.append)
    try:
        port = int(server.endpoint.rsplit(":", 1)[1]) if kind == "publish" else server.port
        (warning,) = [m for m in said if m.startswith("warning")]
        option = {"publish": "--publish", "igtl": "--igtl", "foxglove": "--foxglove"}[kind]
        assert warning.startswith(f"warning: {option} 0.0.0.0: ") and f"127.0.0.1:{port}" in warning
        for a in listening_addresses("0.0.0.0"):
            assert f"{a}:{port}" in warning
            with socket.create_connection((a, port), timeout=2):  # it answers there
                pass
    finally:
        server.close()


def test_addresses():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost") and is_loopback("127.1.2.3")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.0.2.1")
    assert listening_addresses("192.0.2.1") == ["192.0.2.1"]
    every = listening_addresses("0.0.0.0")
    assert every[-1] == "127.0.0.1" and all(":" not in a for a in every)
    with pytest.raises(Exception, match="give an address"):
        check_host(" ")
