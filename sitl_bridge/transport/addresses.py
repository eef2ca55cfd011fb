"""Where a link may go: MAVLink connection strings, the loopback rule and UDP ports.

``SCHEME:HOST:PORT`` with a scheme of :data:`SCHEMES`; a missing host means 127.0.0.1
(``udpin::4560``, ``udpin:4560``). Hosts are IPv4 addresses or ``localhost`` (no DNS lookups
that can hang). :class:`LinkError` names what is wrong with an address.
"""

from __future__ import annotations

import ipaddress
import socket

DEFAULT_HOST = "127.0.0.1"
#: Connection schemes a :class:`~sitl_bridge.transport.link.Link` accepts.
SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")


class LinkError(ValueError):
    """A connection string that cannot be used (malformed, or exposed without permission)."""


def parse_url(url: str) -> tuple[str, str, int]:
    """Check a connection string and split it: ``(scheme, host, port)``.

    Accepted: ``SCHEME:HOST:PORT`` with a scheme of :data:`SCHEMES`, an IPv4 address or
    ``localhost`` (an empty host means 127.0.0.1) and a port 1..65535 (0, "any free port", only
    for the listening schemes ``udpin``, ``udp`` and ``tcpin``).

    Raises
    ------
    LinkError
        With a message naming the problem.
    """
    if not isinstance(url, str) or not url:
        raise LinkError(f"bad MAVLink address {url!r}: expected SCHEME:HOST:PORT, e.g. udpout:127.0.0.1:14550")
    norm = normalize_url(url)
    parts = norm.split(":")
    if len(parts) != 3 or parts[0] not in SCHEMES:
        raise LinkError(f"bad MAVLink address {url!r}: expected SCHEME:HOST:PORT with SCHEME one of {', '.join(SCHEMES)}")
    scheme, host, port_text = parts
    if host == "localhost":
        host = DEFAULT_HOST
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise LinkError(f"bad MAVLink address {url!r}: host {host!r} is not an IPv4 address or localhost") from None
    if not port_text.isdigit():
        raise LinkError(f"bad MAVLink address {url!r}: port {port_text!r} is not a number")
    port = int(port_text)
    low = 0 if scheme in ("udpin", "udp", "tcpin") else 1
    if not low <= port <= 65535:
        raise LinkError(f"bad MAVLink address {url!r}: port {port} outside {low}..65535")
    return scheme, host, port


def is_loopback(host: str) -> bool:
    """Whether an IPv4 address is on the loopback network (127.0.0.0/8)."""
    return ipaddress.IPv4Address(host).is_loopback


def normalize_url(url: str) -> str:
    """Fill in 127.0.0.1 where a connection string has no host (``udpin::4560``, ``udpin:4560``)."""
    for scheme in ("udpin", "udpout", "udp", "tcp", "tcpin", "udpbcast"):
        prefix = scheme + ":"
        if url.startswith(prefix):
            rest = url[len(prefix) :]
            parts = rest.split(":")
            if len(parts) == 1 and parts[0].isdigit():
                return f"{prefix}{DEFAULT_HOST}:{parts[0]}"
            if len(parts) == 2 and parts[0] == "":
                return f"{prefix}{DEFAULT_HOST}:{parts[1]}"
            return url
    return url


def check_udp_port_free(host: str, port: int) -> None:
    """Raise :class:`LinkError` if UDP ``host:port`` cannot be bound now.

    pymavlink binds with SO_REUSEADDR, with which Linux lets two UDP sockets share a port (and
    gives the datagrams to one of them); this probe binds without it, so a port held by anyone
    is refused.
    """
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError as exc:
        raise LinkError(f"UDP {host}:{port} is not available: {exc.strerror or exc}") from None
    finally:
        s.close()


def free_udp_port(host: str = DEFAULT_HOST) -> int:
    """An ephemeral UDP port that is free right now (for tests and ``up``)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, 0))
        return int(s.getsockname()[1])
    finally:
        s.close()
