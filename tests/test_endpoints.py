"""Endpoints on real loopback sockets: who gets telemetry, and what comes back."""

from __future__ import annotations

import socket
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gateway.mavlink import endpoints
from gateway.mavlink.endpoints import EndpointError, dropped_summary, open_endpoint
from harness.process import free_port


def poll_until(endpoint, predicate, timeout_s: float = 2.0):
    deadline = time.monotonic() + timeout_s
    got = []
    while time.monotonic() < deadline:
        got += endpoint.poll()
        if predicate(got):
            return got
        time.sleep(0.01)
    raise AssertionError(f"timed out; got {got}")


def test_udpin_sends_to_clients_it_heard_and_drops_silent_ones(monkeypatch):
    monkeypatch.setattr(endpoints, "CLIENT_TIMEOUT_S", 0.3)
    port = free_port()
    ep = open_endpoint(f"udpin:{port}")            # a bare port listens on 127.0.0.1 only
    assert ep.sock.getsockname() == ("127.0.0.1", port)
    a, b = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        for s in (a, b):
            s.settimeout(1.0)
            s.sendto(HEARTBEAT, ("127.0.0.1", port))
        got = poll_until(ep, lambda g: len(g) == 2)
        assert {data for data, _ in got} == {HEARTBEAT}
        ep.send(b"telemetry", 0)
        assert a.recv(100) == b"telemetry" and b.recv(100) == b"telemetry"
        time.sleep(0.4)
        a.sendto(b"still here", ("127.0.0.1", port))     # a client's later datagrams go to the parser as they are
        poll_until(ep, lambda g: len(g) == 1)
        ep.send(b"only a", 0)
        assert a.recv(100) == b"only a"
        b.settimeout(0.2)
        with pytest.raises(socket.timeout):
            b.recv(100)
    finally:
        a.close(), b.close(), ep.close()


def _packet(sign_key: bytes | None = None, src_system: int = 255) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=src_system)
    if sign_key is not None:
        mav.signing.secret_key = sign_key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav))


HEARTBEAT = _packet()


def _bad_crc(packet: bytes) -> bytes:
    return packet[:-2] + bytes([packet[-2] ^ 0xFF]) + packet[-1:]


def _stranger_gets(ep, port: int, datagrams: list[bytes]) -> bytes:
    """What a new address receives after sending ``datagrams`` to ``ep`` while it sends telemetry."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(0.05)
        for d in datagrams:
            s.sendto(d, ("127.0.0.1", port))
        got = b""
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            ep.poll()
            ep.send(b"telemetry", 0)
            try:
                got += s.recv(100)
            except socket.timeout:
                pass
        return got


def test_udpin_sends_nothing_to_an_address_before_a_valid_mavlink_packet_and_counts_why():
    port = free_port()
    ep = open_endpoint(f"udpin:{port}")
    try:
        unknown_id = bytearray(HEARTBEAT)
        unknown_id[7] = 0xF0    # message id 0xF0 does not exist: its CRC cannot be checked
        datagrams = [b"\x00", b"\xfd", b"\xfd" * 40, _bad_crc(HEARTBEAT), HEARTBEAT[:-1], bytes(unknown_id)]
        assert _stranger_gets(ep, port, datagrams) == b""
        assert ep.admission.dropped == {"not MAVLink": 4, "unknown message id": 1, "bad CRC": 1, "unsigned": 0,
                                        "bad signature": 0}
        assert ep.clients.seen == {}
        assert dropped_summary([ep]) == (f"udpin:{port}: 6 datagrams from non-clients dropped "
                                         "(4 not MAVLink, 1 unknown message id, 1 bad CRC)")
        assert _stranger_gets(ep, port, [b"\x00", HEARTBEAT]).startswith(b"telemetry")
    finally:
        ep.close()


def test_with_signing_a_udpin_address_becomes_a_client_only_by_a_good_fresh_signature():
    key = bytes(range(32))
    port = free_port()
    ep = open_endpoint(f"udpin:{port}")
    ep.admission.require_signature(key)
    ep.signed_listeners_only = True
    try:
        signed = _packet(key)
        time.sleep(0.01)   # the wrong key's packet stamped later: it must not lock the right one out
        assert _stranger_gets(ep, port, [HEARTBEAT, _packet(bytes(32))]) == b""
        assert (ep.admission.dropped["unsigned"], ep.admission.dropped["bad signature"]) == (1, 1)
        assert _stranger_gets(ep, port, [signed]).startswith(b"telemetry")
        # the same signed packet from another (forged) address: not newer than the one seen, refused
        assert _stranger_gets(ep, port, [signed]) == b""
        assert ep.admission.dropped["bad signature"] == 2
    finally:
        ep.close()


def test_tcpin_serves_several_clients_and_forgets_a_closed_one():
    port = free_port()
    ep = open_endpoint(f"tcpin:127.0.0.1:{port}")
    a = socket.create_connection(("127.0.0.1", port), timeout=1)
    b = socket.create_connection(("127.0.0.1", port), timeout=1)
    try:
        poll_until(ep, lambda g: len(ep.sockets) == 2)
        ep.send(b"x" * 1000, 0)
        assert a.recv(2000) == b"x" * 1000 and b.recv(2000) == b"x" * 1000
        a.sendall(b"from a")
        got = poll_until(ep, lambda g: g)
        assert got[0][0] == b"from a"
        b.close()
        poll_until(ep, lambda g: len(ep.sockets) == 1)
        ep.send(b"after", 0)
        assert a.recv(100) == b"after"
    finally:
        a.close(), ep.close()


def test_tlog_records_are_big_endian_microseconds_then_the_packet(tmp_path):
    path = tmp_path / "x.tlog"
    ep = open_endpoint(f"tlog:{path}")
    ep.send(b"\xfdabc", 1_700_000_000_123_456)
    ep.close()
    data = path.read_bytes()
    assert struct.unpack(">Q", data[:8])[0] == 1_700_000_000_123_456 and data[8:] == b"\xfdabc"


def test_udpout_keeps_sending_until_the_ground_station_comes_up():
    port = free_port()
    ep = open_endpoint(f"udpout:127.0.0.1:{port}")
    for _ in range(5):
        ep.send(b"nobody listens", 0)
        ep.poll()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", port))
    gcs.settimeout(1.0)
    try:
        ep.send(b"hello", 0)
        data, gateway_addr = gcs.recvfrom(100)
        assert data == b"hello"
        gcs.sendto(b"reply", gateway_addr)       # QGC answers the sender's address
        assert [d for d, _ in poll_until(ep, lambda g: g)] == [b"reply"]
    finally:
        gcs.close(), ep.close()


@pytest.mark.parametrize("url", ["udp:127.0.0.1:14550", "udpout:nowhere", "udpout:127.0.0.1:99999", "tlog:",
                                 "serial:/dev/ttyS0"])
def test_bad_urls_say_what_is_accepted(url):
    with pytest.raises(EndpointError, match="udpout:HOST:PORT|HOST:PORT"):
        open_endpoint(url)


def test_a_reply_goes_to_the_udpin_client_that_asked_only():
    port = free_port()
    ep = open_endpoint(f"udpin:{port}")
    asker, bystander = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        for s in (asker, bystander):
            s.settimeout(0.3)
            s.sendto(HEARTBEAT, ("127.0.0.1", port))
        got = poll_until(ep, lambda g: len(g) == 2)
        asker_addr = next(addr for _, addr in got if addr[1] == asker.getsockname()[1])
        ep.send_to(b"for you", 0, asker_addr)
        assert asker.recv(100) == b"for you"
        with pytest.raises(socket.timeout):
            bystander.recv(100)
    finally:
        asker.close(), bystander.close(), ep.close()


def test_a_full_udpin_table_makes_room_by_dropping_the_longest_silent(monkeypatch):
    monkeypatch.setattr(endpoints, "MAX_CLIENTS", 2)
    port = free_port()
    ep = open_endpoint(f"udpin:{port}")
    a, b, c = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3))
    try:
        a.sendto(HEARTBEAT, ("127.0.0.1", port))
        poll_until(ep, lambda g: len(g) == 1)
        b.sendto(HEARTBEAT, ("127.0.0.1", port))
        poll_until(ep, lambda g: len(g) == 1)
        c.sendto(HEARTBEAT, ("127.0.0.1", port))          # a newcomer: a, silent longest, makes room
        poll_until(ep, lambda g: len(g) == 1)
        assert {port for _, port in ep.clients.seen} == {b.getsockname()[1], c.getsockname()[1]}
    finally:
        a.close(), b.close(), c.close(), ep.close()


def test_idle_tcpin_clients_are_dropped_and_a_full_table_admits_a_newcomer(monkeypatch):
    monkeypatch.setattr(endpoints, "MAX_CLIENTS", 3)
    monkeypatch.setattr(endpoints, "TCP_IDLE_TIMEOUT_S", 0.5)
    port = free_port()
    ep = open_endpoint(f"tcpin:127.0.0.1:{port}")
    idle = [socket.create_connection(("127.0.0.1", port), timeout=1) for _ in range(3)]
    try:
        poll_until(ep, lambda g: len(ep.sockets) == 3)
        station = socket.create_connection(("127.0.0.1", port), timeout=1)   # a full table: still let in
        poll_until(ep, lambda g: station.getsockname() in ep.sockets)
        assert len(ep.sockets) == 3
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and len(ep.sockets) > 1:
            station.sendall(b"heartbeat")          # the real ground station talks; the idle ones do not
            ep.poll()
            time.sleep(0.05)
        assert list(ep.sockets) == [station.getsockname()]
        ep.send(b"telemetry", 0)
        assert station.recv(100) == b"telemetry"
        station.close()
    finally:
        for s in idle:
            s.close()
        ep.close()


def test_a_flood_from_new_addresses_cannot_push_out_a_ground_station_that_has_been_talking(monkeypatch):
    monkeypatch.setattr(endpoints, "MAX_CLIENTS", 3)
    port = free_port()
    ep = open_endpoint(f"udpin:{port}")
    station = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoofers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(20)]
    try:
        for _ in range(endpoints.ESTABLISHED_AFTER):       # a few heartbeats: established
            station.sendto(HEARTBEAT, ("127.0.0.1", port))
            poll_until(ep, lambda g: len(g) == 1)
        time.sleep(0.05)
        for s in spoofers:                                  # newer than the station's last word
            s.sendto(HEARTBEAT, ("127.0.0.1", port))
            poll_until(ep, lambda g: len(g) == 1)
        assert station.getsockname()[1] in {p for _, p in ep.clients.seen}
        assert len(ep.clients.seen) == 3
    finally:
        station.close(), ep.close()
        for s in spoofers:
            s.close()
