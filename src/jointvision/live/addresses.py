"""The addresses the live outputs' servers listen on: an empty host refused, every other one but loopback warned
about with the addresses it is then reached at (the web view, ZeroMQ, Foxglove, OpenIGTLink)."""

from __future__ import annotations

import socket

from ..errors import ConfigError


def parse_listen(text: str, option: str, default_port: int) -> tuple[str, int]:
    """A server's ``[HOST:]PORT`` (``[::1]:PORT`` for IPv6) as (host, port): a port alone listens on 127.0.0.1;
    ConfigError naming ``option`` otherwise."""
    t = text.strip()
    host, sep, port = t.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", t
    host = host.strip("[]")
    if not port.isdigit() or not 0 < int(port) < 65536 or (sep and not host):
        raise ConfigError(f"{option} {text!r}: give [HOST:]PORT with a port 1-65535, e.g. {default_port} or "
                          f"127.0.0.1:{default_port}")
    return host, int(port)


def wildcard(host: str) -> bool:
    return host in ("0.0.0.0", "::", "[::]")


def listening_addresses(host: str) -> list[str]:
    """The addresses a server bound to ``host`` is reached at: ``host`` itself, or for 0.0.0.0 (::) every
    IPv4 (IPv6) address of this computer's network interfaces (Linux; elsewhere those its name resolves to,
    and loopback)."""
    if not wildcard(host):
        return [host.strip("[]")]
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    found: set[str] = {"::1" if family == socket.AF_INET6 else "127.0.0.1"}
    if family == socket.AF_INET:
        try:
            import fcntl
            import struct

            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for _, name in socket.if_nameindex():
                    try:
                        req = struct.pack("256s", name.encode()[:15])
                        found.add(socket.inet_ntoa(fcntl.ioctl(s.fileno(), 0x8915, req)[20:24]))  # SIOCGIFADDR
                    except OSError:  # an interface without an IPv4 address
                        pass
        except (ImportError, OSError, AttributeError):
            pass
    else:
        try:
            with open("/proc/net/if_inet6", encoding="ascii") as fh:
                for line in fh:
                    h = line.split()[0]
                    found.add(socket.inet_ntop(socket.AF_INET6, bytes.fromhex(h)))
        except OSError:
            pass
    try:
        found |= {str(i[4][0]) for i in socket.getaddrinfo(socket.gethostname(), None, family)}
    except OSError:
        pass
    return sorted(found, key=lambda a: (a in ("127.0.0.1", "::1"), a))


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a --host value) is this computer only."""
    import ipaddress

    h = host.strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def check_host(host: str, option: str = "--host") -> str:
    """``host`` as given, or ConfigError for an empty one (it would bind every interface while looking like a
    default)."""
    if not isinstance(host, str) or not host.strip():
        raise ConfigError(f"{option} {host!r}: give an address, e.g. 127.0.0.1 (this computer only) or 0.0.0.0 "
                          "(every network this computer is on)")
    return host.strip()


def network_warning(option: str, host: str, what: str, where: list[str], who: str = "") -> str:
    """The warning for ``what`` served on ``host`` (not loopback), listing ``where`` it is reached."""
    return (f"warning: {option} {host}: {what} is open to the network, on " + ", ".join(where)
            + (f" ({who})" if who else ""))


def exposed_warning(option: str, host: str, port: int, what: str,
                    who: str = "anyone who reaches it receives the track") -> str:
    """The warning for ``what`` on ``host``:``port`` with every address:port it is reached at; "" on loopback."""
    if is_loopback(host):
        return ""
    where = [f"[{a}]:{port}" if ":" in a else f"{a}:{port}" for a in listening_addresses(host)]
    return network_warning(option, host, what, where, who)


def warn_if_exposed(option: str, host: str, port: int, what: str, say: object) -> None:
    """``say`` the warning when ``host`` is not loopback, with every address:port it is reached at."""
    warning = exposed_warning(option, host, port, what)
    if warning:
        say(warning)  # type: ignore[operator]
