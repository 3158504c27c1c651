"""Where MAVLink goes: ``udpout:``, ``udpin:``, ``tcpin:`` and ``tlog:``, in mavutil's syntax.

Each endpoint sends whole packets and hands back what arrived on it, with
the client it came from (``poll``), never blocking the per-frame path. A
send that fails (no listener yet, a slow TCP client, network down) is
counted, not raised: a ground station that comes and goes must not stop
the gateway. Inbound sockets bind to 127.0.0.1 unless given an address.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from typing import Hashable, Protocol

from gateway.errors import UserError

log = logging.getLogger("imu-gateway")

_TLOG_STAMP = struct.Struct(">Q")
CLIENT_TIMEOUT_S = 10.0
_MAX_DATAGRAM = 65535
_TCP_BACKLOG_BYTES = 256 * 1024   # a client this far behind loses packets, whole ones
_MAX_CLIENTS = 32


class EndpointError(UserError):
    """An output URL that does not parse or cannot be opened."""


class Endpoint(Protocol):
    url: str
    send_errors: int
    # with signing on, a listener that has not sent a good signature gets nothing
    signed_listeners_only: bool

    def send(self, packet: bytes, time_us: int) -> None: ...
    def poll(self) -> list[tuple[bytes, Hashable]]: ...
    def trust(self, client: Hashable) -> None: ...
    def close(self) -> None: ...



def parse_host_port(text: str, what: str) -> tuple[str, int]:
    """``HOST:PORT`` → (host, port), with an error that shows the expected form."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise EndpointError(f"{what}: expected HOST:PORT with a port 1-65535, got {text!r}")
    return host, int(port)


def _listen_address(text: str, url: str) -> tuple[str, int]:
    """``PORT`` alone listens on 127.0.0.1; ``HOST:PORT`` where asked."""
    return ("127.0.0.1", int(text)) if text.isdigit() else parse_host_port(text, url)


class _Clients:
    """Peers heard from lately; with ``signed_only``, only those that proved the key."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.seen: dict[Hashable, float] = {}
        self.trusted: set[Hashable] = set()
        self.signed_listeners_only = False

    def heard(self, client: Hashable, now: float) -> None:
        if client not in self.seen:
            if len(self.seen) >= _MAX_CLIENTS:
                return
            log.info("%s: client %s connected", self.url, _show(client))
        self.seen[client] = now

    def expire(self, now: float) -> list[Hashable]:
        gone = [c for c, t in self.seen.items() if now - t > CLIENT_TIMEOUT_S]
        for client in gone:
            log.info("%s: client %s silent for %.0f s, dropped", self.url, _show(client), CLIENT_TIMEOUT_S)
            del self.seen[client]
            self.trusted.discard(client)
        return gone

    def listeners(self) -> list[Hashable]:
        return [c for c in self.seen if c in self.trusted] if self.signed_listeners_only else list(self.seen)

    def trust(self, client: Hashable) -> None:
        if client in self.seen:
            self.trusted.add(client)


def _show(client: Hashable) -> str:
    return f"{client[0]}:{client[1]}" if isinstance(client, tuple) else str(client)


class _Listening:
    """An endpoint that learns its clients (udpin, tcpin)."""

    clients: _Clients

    @property
    def signed_listeners_only(self) -> bool:
        return self.clients.signed_listeners_only

    @signed_listeners_only.setter
    def signed_listeners_only(self, value: bool) -> None:
        self.clients.signed_listeners_only = value

    def trust(self, client: Hashable) -> None:
        self.clients.trust(client)


class _UdpEndpoint:
    def __init__(self, url: str) -> None:
        self.url = url
        self.send_errors = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)

    def _recv_all(self) -> list[tuple[bytes, tuple[str, int]]]:
        got = []
        while len(got) < 256:
            try:
                got.append(self.sock.recvfrom(_MAX_DATAGRAM))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # an ICMP "port unreachable" from an earlier send surfaces here
                self.send_errors += 1
                break
        return got

    def _sendto(self, packet: bytes, addr: tuple[str, int]) -> None:
        try:
            self.sock.sendto(packet, addr)
        except OSError:
            self.send_errors += 1

    def selectables(self) -> list[socket.socket]:
        """The sockets whose readiness means ``poll`` has something to take: the live loop waits on them."""
        return [self.sock]

    def close(self) -> None:
        self.sock.close()


class UdpOut(_UdpEndpoint):
    """Sends to one ground station and takes its replies on the same bound socket."""

    signed_listeners_only = False   # the user named this target

    def __init__(self, url: str, target: str) -> None:
        host, port = parse_host_port(target, url)
        super().__init__(url)
        try:
            self.target = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
        except socket.gaierror as exc:
            self.close()
            raise EndpointError(f"{url}: cannot resolve host ({exc.strerror})") from None
        # replies from a ground station on this machine need no wider socket
        self.sock.bind(("127.0.0.1" if self.target[0].startswith("127.") else "0.0.0.0", 0))

    def send(self, packet: bytes, time_us: int) -> None:
        self._sendto(packet, self.target)

    def poll(self) -> list[tuple[bytes, Hashable]]:
        return self._recv_all()

    def trust(self, client: Hashable) -> None:
        pass


class UdpIn(_Listening, _UdpEndpoint):
    """Listens; sends to every client heard from in the last 10 s."""

    def __init__(self, url: str, address: str) -> None:
        host, port = _listen_address(address, url)
        super().__init__(url)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.close()
            raise EndpointError(f"{url}: cannot listen ({exc.strerror})") from None
        self.clients = _Clients(url)

    def send(self, packet: bytes, time_us: int) -> None:
        for addr in self.clients.listeners():
            self._sendto(packet, addr)

    def poll(self) -> list[tuple[bytes, Hashable]]:
        now = time.monotonic()
        got = self._recv_all()
        for _, addr in got:
            self.clients.heard(addr, now)
        self.clients.expire(now)
        return [(data, addr) for data, addr in got if addr in self.clients.seen]


class TcpIn(_Listening):
    """Serves several TCP clients; each gets every packet, or loses whole ones when it falls behind."""

    def __init__(self, url: str, address: str) -> None:
        self.url = url
        self.send_errors = 0
        host, port = _listen_address(address, url)
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind((host, port))
            self.server.listen(8)
        except OSError as exc:
            self.server.close()
            raise EndpointError(f"{url}: cannot listen ({exc.strerror})") from None
        self.server.setblocking(False)
        self.clients = _Clients(url)
        self.sockets: dict[Hashable, socket.socket] = {}
        self.backlog: dict[Hashable, bytearray] = {}

    def _drop(self, client: Hashable, why: str) -> None:
        log.info("%s: client %s %s", self.url, _show(client), why)
        self.sockets.pop(client).close()
        self.backlog.pop(client, None)
        self.clients.seen.pop(client, None)
        self.clients.trusted.discard(client)

    def send(self, packet: bytes, time_us: int) -> None:
        for client in self.clients.listeners():
            pending = self.backlog[client]
            if len(pending) > _TCP_BACKLOG_BYTES:
                self.send_errors += 1
                continue
            pending += packet
            self._flush(client)

    def _flush(self, client: Hashable) -> None:
        pending = self.backlog.get(client)
        if not pending:
            return
        try:
            sent = self.sockets[client].send(pending)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(client, "lost")
            return
        del pending[:sent]

    def poll(self) -> list[tuple[bytes, Hashable]]:
        now = time.monotonic()
        while len(self.sockets) < _MAX_CLIENTS:
            try:
                sock, addr = self.server.accept()
            except (BlockingIOError, InterruptedError, OSError):
                break
            sock.setblocking(False)
            self.sockets[addr] = sock
            self.backlog[addr] = bytearray()
            self.clients.heard(addr, now)
        got = []
        for client, sock in list(self.sockets.items()):
            try:
                data = sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                self._flush(client)
                continue
            except OSError:
                data = b""
            if not data:
                self._drop(client, "disconnected")
                continue
            # a TCP client stays while connected, however quiet
            self.clients.seen[client] = now
            got.append((data, client))
            self._flush(client)
        return got

    def selectables(self) -> list[socket.socket]:
        return [self.server, *self.sockets.values()]

    def close(self) -> None:
        for client in list(self.sockets):
            self.sockets.pop(client).close()
        self.server.close()


class TlogWriter:
    """A MAVLink telemetry log: each packet after its 8-byte big-endian µs timestamp."""

    signed_listeners_only = False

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

    def poll(self) -> list[tuple[bytes, Hashable]]:
        try:
            self.file.flush()
        except OSError:
            self.send_errors += 1
        return []

    def trust(self, client: Hashable) -> None:
        pass

    def selectables(self) -> list[socket.socket]:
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
        if scheme == "tcpin":
            return TcpIn(url, rest)
        if scheme == "tlog":
            # rotation lives with the other file formats; it builds on TlogWriter above
            from gateway.files.tlog import open_tlog
            return open_tlog(url, rest)
    raise EndpointError(
        f"output {url!r} not understood: use udpout:HOST:PORT, udpin:[HOST:]PORT, tcpin:[HOST:]PORT or tlog:PATH[?size=100M&time=1h]"
    )
