"""Where MAVLink goes: ``udpout:``, ``udpin:`` and ``tlog:``, in mavutil's syntax.

Each endpoint sends whole packets and hands back what arrived on it
(``poll``), never blocking the per-frame path. A send that fails (no
listener yet, network down) is counted, not raised: a ground station that
comes and goes must not stop the gateway.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from typing import Protocol

from gateway.errors import UserError

log = logging.getLogger("imu-gateway")

_TLOG_STAMP = struct.Struct(">Q")
_UDP_CLIENT_TIMEOUT_S = 10.0
_MAX_DATAGRAM = 65535


class EndpointError(UserError):
    """An output URL that does not parse or cannot be opened."""


class Endpoint(Protocol):
    url: str
    send_errors: int

    def send(self, packet: bytes, time_us: int) -> None: ...
    def poll(self) -> list[bytes]: ...
    def close(self) -> None: ...


def parse_host_port(text: str, what: str) -> tuple[str, int]:
    """``HOST:PORT`` → (host, port), with an error that shows the expected form."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise EndpointError(f"{what}: expected HOST:PORT with a port 1-65535, got {text!r}")
    return host, int(port)


class _UdpEndpoint:
    def __init__(self, url: str) -> None:
        self.url = url
        self.send_errors = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)

    def _recv_all(self) -> list[tuple[bytes, tuple[str, int]]]:
        got = []
        while True:
            try:
                got.append(self.sock.recvfrom(_MAX_DATAGRAM))
            except (BlockingIOError, InterruptedError):
                return got
            except OSError:
                # an ICMP "port unreachable" from an earlier send surfaces here
                self.send_errors += 1
                return got

    def _sendto(self, packet: bytes, addr: tuple[str, int]) -> None:
        try:
            self.sock.sendto(packet, addr)
        except OSError:
            self.send_errors += 1

    def close(self) -> None:
        self.sock.close()


class UdpOut(_UdpEndpoint):
    """Sends to one ground station and takes its replies on the same bound socket."""

    def __init__(self, url: str, target: str) -> None:
        self.target = parse_host_port(target, url)
        super().__init__(url)
        try:
            self.target = socket.getaddrinfo(*self.target, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
        except socket.gaierror as exc:
            self.close()
            raise EndpointError(f"{url}: cannot resolve host ({exc.strerror})") from None
        # replies from a ground station on this machine need no wider socket
        self.sock.bind(("127.0.0.1" if self.target[0].startswith("127.") else "0.0.0.0", 0))

    def send(self, packet: bytes, time_us: int) -> None:
        self._sendto(packet, self.target)

    def poll(self) -> list[bytes]:
        return [data for data, _ in self._recv_all()]


class UdpIn(_UdpEndpoint):
    """Listens; sends to every client heard from in the last 10 s."""

    def __init__(self, url: str, address: str) -> None:
        host, port = parse_host_port(address, url)
        super().__init__(url)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.close()
            raise EndpointError(f"{url}: cannot listen ({exc.strerror})") from None
        self.clients: dict[tuple[str, int], float] = {}

    def send(self, packet: bytes, time_us: int) -> None:
        for addr in self.clients:
            self._sendto(packet, addr)

    def poll(self) -> list[bytes]:
        now = time.monotonic()
        got = self._recv_all()
        for _, addr in got:
            if addr not in self.clients:
                log.info("%s: client %s:%d connected", self.url, *addr)
            self.clients[addr] = now
        for addr, seen in list(self.clients.items()):
            if now - seen > _UDP_CLIENT_TIMEOUT_S:
                log.info("%s: client %s:%d silent for %.0f s, dropped", self.url, *addr, _UDP_CLIENT_TIMEOUT_S)
                del self.clients[addr]
        return [data for data, _ in got]


class TlogWriter:
    """A MAVLink telemetry log: each packet after its 8-byte big-endian µs timestamp."""

    def __init__(self, url: str, path: str) -> None:
        self.url = url
        self.send_errors = 0
        try:
            self.file = open(path, "wb")
        except OSError as exc:
            raise EndpointError(f"{url}: cannot write {path} ({exc.strerror})") from None

    def send(self, packet: bytes, time_us: int) -> None:
        try:
            self.file.write(_TLOG_STAMP.pack(time_us) + packet)
        except (OSError, ValueError):
            self.send_errors += 1

    def poll(self) -> list[bytes]:
        try:
            self.file.flush()
        except OSError:
            self.send_errors += 1
        return []

    def close(self) -> None:
        try:
            self.file.close()
        except OSError as exc:
            log.error("%s: closing the log failed (%s)", self.url, exc.strerror)


def open_endpoint(url: str) -> Endpoint:
    """An endpoint from a mavutil-style URL."""
    scheme, sep, rest = url.partition(":")
    if sep and rest:
        if scheme == "udpout":
            return UdpOut(url, rest)
        if scheme == "udpin":
            return UdpIn(url, rest)
        if scheme == "tlog":
            return TlogWriter(url, rest)
    raise EndpointError(
        f"output {url!r} not understood: use udpout:HOST:PORT, udpin:HOST:PORT or tlog:PATH"
    )
