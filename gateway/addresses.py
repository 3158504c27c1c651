"""``HOST:PORT`` as links (``tcp:``, ``udpin:``) and MAVLink outputs (``udpout:`` …) both write it."""

from __future__ import annotations

from gateway.errors import UserError


def parse_host_port(text: str, what: str, error: type[UserError] = UserError) -> tuple[str, int]:
    """``HOST:PORT`` → (host, port); ``error`` (the caller's own type) shows the expected form."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise error(f"{what}: expected HOST:PORT with a port 1-65535, got {text!r}")
    return host, int(port)
