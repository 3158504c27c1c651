"""Where MAVLink goes: ``udpout:``, ``udpin:``, ``tcpin:`` and ``tlog:``, in mavutil's syntax.

Each endpoint sends whole packets and hands back what arrived on it, with
the client it came from (``poll``), never blocking the per-frame path. A
send that fails (no listener yet, a slow TCP client, network down) is
counted, not raised: a ground station that comes and goes must not stop
the gateway. Inbound sockets bind to 127.0.0.1 unless given an address.

``send`` goes to every listener; ``send_to`` to one client only (a reply).
udpin and tcpin keep at most :data:`MAX_CLIENTS` clients: a client silent
for :data:`CLIENT_TIMEOUT_S` (udpin) or :data:`TCP_IDLE_TIMEOUT_S` (tcpin,
connected but sending nothing, not even a HEARTBEAT) is dropped, and a
newcomer to a full table takes the place of the longest-silent client, so
idle connections or spoofed addresses cannot lock a real ground station out.
Clients heard fewer than :data:`ESTABLISHED_AFTER` times go first, so a flood
from ever new addresses churns among its own entries and cannot push out a
ground station that has been talking (HEARTBEATs once a second) all along.
"""

from __future__ import annotations

import socket
import time
from typing import Hashable, Iterable, Protocol, cast

from gateway.addresses import parse_host_port
from gateway.errors import EndpointError
from gateway.files.tlog import open_tlog
from gateway.mavlink.admission import Admission
from gateway.peerlog import escape_peer_text, peer_log

CLIENT_TIMEOUT_S = 10.0
TCP_IDLE_TIMEOUT_S = 30.0
MAX_CLIENTS = 32
ESTABLISHED_AFTER = 5             # datagrams (or reads) before a client is evicted only after the new ones
_MAX_DATAGRAM = 65535
_DATAGRAMS_PER_POLL = 64          # more waits in the socket's buffer for the next poll
_TCP_BACKLOG_BYTES = 256 * 1024   # a client this far behind loses packets, whole ones


class Endpoint(Protocol):
    """What the publisher, the service and the live loop use of an output (this module's and the tlog's)."""

    url: str

    @property
    def send_errors(self) -> int: ...

    # with signing on, a listener that has not sent a good signature gets nothing
    signed_listeners_only: bool

    @property
    def admission(self) -> Admission | None:
        """Who may become a client (udpin), with its refusals counted; None where the handshake or the
        user decides (tcpin, udpout, tlog)."""

    def send(self, packet: bytes, time_us: int) -> None: ...
    def send_to(self, packet: bytes, time_us: int, client: Hashable) -> None: ...
    def poll(self) -> list[tuple[bytes, Hashable]]: ...

    def selectables(self) -> list[socket.socket]:
        """The sockets whose readiness means ``poll`` has something to take: the live loop waits on
        them ([] for a file, served by housekeeping alone)."""

    def trust(self, client: Hashable) -> None: ...
    def close(self) -> None: ...


def dropped_summary(endpoints: Iterable[Endpoint]) -> str:
    """``URL: N datagrams from non-clients dropped (by reason)`` for each endpoint that dropped any."""
    return "; ".join(f"{endpoint.url}: {endpoint.admission.summary()}" for endpoint in endpoints
                     if endpoint.admission is not None and endpoint.admission.total)


def _listen_address(text: str, url: str) -> tuple[str, int]:
    """``PORT`` alone listens on 127.0.0.1; ``HOST:PORT`` where asked."""
    return ("127.0.0.1", int(text)) if text.isdigit() else parse_host_port(text, url, EndpointError)


class _Clients:
    """Peers heard from lately; with ``signed_only``, only those that proved the key."""

    def __init__(self, url: str, timeout_s: float) -> None:
        self.url = url
        self.timeout_s = timeout_s
        self.seen: dict[Hashable, float] = {}
        self.heard_count: dict[Hashable, int] = {}
        self.trusted: set[Hashable] = set()
        self.signed_listeners_only = False
        self.evicted = 0

    def heard(self, client: Hashable, now: float) -> Hashable | None:
        """Note ``client`` as heard now; returns the client it evicted from a full table, if any."""
        evicted = None
        if client not in self.seen:
            if len(self.seen) >= MAX_CLIENTS:
                new = [c for c in self.seen if self.heard_count.get(c, 0) < ESTABLISHED_AFTER]
                evicted = min(new or self.seen, key=self.seen.__getitem__)
                self.forget(evicted)
                self.evicted += 1
                peer_log.info(f"{self.url}: clients making room", "%s: %d clients, the most silent (%s) makes room",
                              self.url, MAX_CLIENTS, _show(evicted))
            peer_log.info(f"{self.url}: clients connected", "%s: client %s connected", self.url, _show(client))
        self.seen[client] = now
        self.heard_count[client] = self.heard_count.get(client, 0) + 1
        return evicted

    def forget(self, client: Hashable) -> None:
        self.seen.pop(client, None)
        self.heard_count.pop(client, None)
        self.trusted.discard(client)

    def expire(self, now: float) -> list[Hashable]:
        gone = [c for c, t in self.seen.items() if now - t > self.timeout_s]
        for client in gone:
            peer_log.info(f"{self.url}: silent clients dropped", "%s: client %s silent for %.0f s, dropped", self.url,
                          _show(client), self.timeout_s)
            self.forget(client)
        return gone

    def listeners(self) -> list[Hashable]:
        return [c for c in self.seen if c in self.trusted] if self.signed_listeners_only else list(self.seen)

    def trust(self, client: Hashable) -> None:
        if client in self.seen:
            self.trusted.add(client)


def _show(client: Hashable) -> str:
    return escape_peer_text(f"{client[0]}:{client[1]}" if isinstance(client, tuple) else str(client))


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
    admission: Admission | None = None

    def __init__(self, url: str) -> None:
        self.url = url
        self.send_errors = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)

    def _recv_all(self) -> list[tuple[bytes, Hashable]]:
        got: list[tuple[bytes, Hashable]] = []
        while len(got) < _DATAGRAMS_PER_POLL:
            try:
                got.append(self.sock.recvfrom(_MAX_DATAGRAM))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # an ICMP "port unreachable" from an earlier send surfaces here
                self.send_errors += 1
                break
        return got

    def _sendto(self, packet: bytes, addr: Hashable) -> None:
        try:
            self.sock.sendto(packet, cast("tuple[str, int]", addr))
        except OSError:
            self.send_errors += 1

    def selectables(self) -> list[socket.socket]:
        return [self.sock]

    def close(self) -> None:
        self.sock.close()


class UdpOut(_UdpEndpoint):
    """Sends to one ground station and takes its replies on the same bound socket."""

    signed_listeners_only = False   # the user named this target

    def __init__(self, url: str, target: str) -> None:
        host, port = parse_host_port(target, url, EndpointError)
        super().__init__(url)
        try:
            address = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
            self.target = (str(address[0]), int(address[1]))
        except socket.gaierror as exc:
            self.close()
            raise EndpointError(f"{url}: cannot resolve host ({exc.strerror})") from None
        # replies from a ground station on this machine need no wider socket
        self.sock.bind(("127.0.0.1" if self.target[0].startswith("127.") else "0.0.0.0", 0))

    def send(self, packet: bytes, time_us: int) -> None:
        self._sendto(packet, self.target)

    def send_to(self, packet: bytes, time_us: int, client: Hashable) -> None:
        """A reply goes where the replies come from: a ground station may answer from another port."""
        self._sendto(packet, client if isinstance(client, tuple) else self.target)

    def poll(self) -> list[tuple[bytes, Hashable]]:
        return self._recv_all()

    def trust(self, client: Hashable) -> None:
        pass


class UdpIn(_Listening, _UdpEndpoint):
    """Listens; sends to every client heard from in the last 10 s.

    An address becomes a client only by a datagram that starts with a valid MAVLink packet
    (:mod:`gateway.mavlink.admission`); the others are dropped, counted in ``admission.dropped``.
    """

    admission: Admission

    def __init__(self, url: str, address: str) -> None:
        host, port = _listen_address(address, url)
        super().__init__(url)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.close()
            raise EndpointError(f"{url}: cannot listen ({exc.strerror})") from None
        self.clients = _Clients(url, CLIENT_TIMEOUT_S)
        self.admission = Admission()

    def send(self, packet: bytes, time_us: int) -> None:
        for addr in self.clients.listeners():
            self._sendto(packet, addr)

    def send_to(self, packet: bytes, time_us: int, client: Hashable) -> None:
        if client in self.clients.seen:
            self._sendto(packet, client)

    def poll(self) -> list[tuple[bytes, Hashable]]:
        now = time.monotonic()
        taken = []
        for data, addr in self._recv_all():
            new = addr not in self.clients.seen
            if new and self.admission.refusal(data) is not None:
                continue
            self.clients.heard(addr, now)
            if new and self.admission.signature_required:
                self.clients.trust(addr)     # its signature was checked
            taken.append((data, addr))
        self.clients.expire(now)
        return [(data, addr) for data, addr in taken if addr in self.clients.seen]


class TcpIn(_Listening):
    """Serves several TCP clients; each gets every packet, or loses whole ones when it falls behind."""

    admission = None      # the TCP handshake admits: a forged address cannot complete it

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
        self.clients = _Clients(url, TCP_IDLE_TIMEOUT_S)
        self.sockets: dict[Hashable, socket.socket] = {}
        self.backlog: dict[Hashable, bytearray] = {}

    def _drop(self, client: Hashable, why: str) -> None:
        peer_log.info(f"{self.url}: clients {why}", "%s: client %s %s", self.url, _show(client), why)
        sock = self.sockets.pop(client, None)
        if sock is not None:
            sock.close()
        self.backlog.pop(client, None)
        self.clients.forget(client)

    def send(self, packet: bytes, time_us: int) -> None:
        for client in self.clients.listeners():
            self.send_to(packet, time_us, client)

    def send_to(self, packet: bytes, time_us: int, client: Hashable) -> None:
        pending = self.backlog.get(client)
        if pending is None:
            return
        if len(pending) > _TCP_BACKLOG_BYTES:
            self.send_errors += 1
            return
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
        for _ in range(8):          # accepted a few per poll; a full table makes room (see the docstring)
            try:
                sock, addr = self.server.accept()
            except (BlockingIOError, InterruptedError, OSError):
                break
            sock.setblocking(False)
            evicted = self.clients.heard(addr, now)
            if evicted is not None:
                self._drop(evicted, "dropped for a newcomer")
            self.sockets[addr] = sock
            self.backlog[addr] = bytearray()
        for client in self.clients.expire(now):
            self._drop(client, "sent nothing, dropped")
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
            self.clients.heard(client, now)
            got.append((data, client))
            self._flush(client)
        return got

    def selectables(self) -> list[socket.socket]:
        return [self.server, *self.sockets.values()]

    def close(self) -> None:
        for client in list(self.sockets):
            self.sockets.pop(client).close()
        self.server.close()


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
        if scheme == "tlog":      # the tlog format (writing, rotating, reading) lives with the other file formats
            return open_tlog(url, rest)
    raise EndpointError(
        f"output {url!r} not understood: use udpout:HOST:PORT, udpin:[HOST:]PORT, tcpin:[HOST:]PORT "
        "or tlog:PATH[?size=100M&time=1h]"
    )
