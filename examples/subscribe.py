"""Receive the joint angle that 'jointvision track' streams, and print it.

    jointvision track 0 --camera camera.yaml --joint joint.toml --publish tcp://127.0.0.1:5556
    python examples/subscribe.py tcp://127.0.0.1:5556          # ZeroMQ SUB (pip install pyzmq)

    jointvision track 0 --camera camera.yaml --joint joint.toml --udp 127.0.0.1:9870
    python examples/subscribe.py udp://127.0.0.1:9870          # UDP, the standard library only

Each message is JSON shaped like ROS sensor_msgs/JointState: ``position`` in rad, ``velocity`` in rad/s,
``sigma`` the position's 1-sigma in rad (null where the frame gave no angle: check ``valid``), ``stamp`` the
frame's own time (Unix time, s), ``seq``, ``status`` and ``flags``. The printed latency is from the frame's
time to its arrival here (same computer: the clocks agree; a replayed file's frames are stamped with their own
time from the start of the run, so this is the latency of a live camera only).
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import time
from collections.abc import Callable, Iterator


def zmq_messages(endpoint: str) -> Iterator[dict]:
    import zmq

    sub = zmq.Context.instance().socket(zmq.SUB)
    # queue next to nothing here: a reader that falls behind then gets what the publisher kept (its 100
    # messages) and the rest is counted as dropped there; ZeroMQ's default would queue 1000 more here
    sub.setsockopt(zmq.RCVHWM, 1)
    sub.setsockopt(zmq.RCVBUF, 4096)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(endpoint)
    try:
        while True:
            yield json.loads(sub.recv())
    finally:
        sub.close(0)


def udp_messages(address: str) -> Iterator[dict]:
    host, _, port = address.rpartition(":")
    rx = socket.socket(socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind((host.strip("[]"), int(port)))
    try:
        while True:
            yield json.loads(rx.recv(65536))
    finally:
        rx.close()


def main(argv: list[str] | None = None, out: Callable[[str], None] = print) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("address", help="tcp://HOST:PORT (ZeroMQ) or udp://HOST:PORT (datagrams, HOST to listen on)")
    ap.add_argument("--count", type=int, default=0, help="stop after this many messages (0: never)")
    args = ap.parse_args(argv)
    if args.address.startswith("udp://"):
        messages = udp_messages(args.address[len("udp://"):])
    else:
        messages = zmq_messages(args.address)
    n = 0
    for m in messages:
        latency_ms = (time.time() - m["stamp"]) * 1e3
        angle = f"{math.degrees(m['position'][0]):8.2f} deg" if m["valid"] else "       - deg"
        out(f"seq {m['seq']:>6}  {angle}  {m['status']:<16} latency {latency_ms:6.1f} ms  {' '.join(m['flags'])}")
        n += 1
        if args.count and n >= args.count:
            break
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
