"""What the gateway relies on of pymavlink beyond its documented calls, pinned against the installed version.

The router tells signed from unsigned messages by ``get_signed()`` (gateway/mavlink/routing.py),
and the service queues each client's bytes in its parser's ``buf`` from ``buf_index`` on, freeing
what was parsed (gateway/mavlink/service.py): pymavlink has no public way for either.
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink

KEY = bytes(range(32))
_SIGNING_EPOCH_UNIX_S = 1420070400


def _now_10us() -> int:
    return int((time.time() - _SIGNING_EPOCH_UNIX_S) * 1e5)


def _heartbeats(n: int, key: bytes | None) -> list[bytes]:
    sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        sender.signing.secret_key = key
        sender.signing.link_id = 1
        sender.signing.timestamp = _now_10us()
        sender.signing.sign_outgoing = True
    return [bytes(sender.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(sender))
            for _ in range(n)]


def _parser(key: bytes | None) -> mavlink.MAVLink:
    """Set up as the service sets up a client's parser."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    if key is not None:
        parser.signing.secret_key = key
        parser.signing.timestamp = _now_10us()
        parser.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
    return parser


def _parse_all(parser: mavlink.MAVLink) -> list[mavlink.MAVLink_message]:
    out = []
    while (msg := parser.parse_char(b"")) is not None:
        out.append(msg)
    return out


def test_get_signed_tells_a_good_signature_from_none_and_from_a_wrong_key():
    parser = _parser(KEY)
    for packet, signed in ((_heartbeats(1, KEY)[0], True), (_heartbeats(1, None)[0], False),
                           (_heartbeats(1, bytes(32))[0], False)):
        msg = parser.parse_char(packet)
        assert msg is not None and msg.get_type() == "HEARTBEAT"      # let through, for the router to judge
        assert msg.get_signed() is signed


def test_bytes_queued_in_the_parsers_buffer_parse_in_turn_and_its_parsed_part_can_be_freed():
    packets = _heartbeats(3, None)
    stream = b"".join(packets)
    parser = _parser(None)
    parser.buf.extend(stream[:len(packets[0]) + 5])        # one whole packet and the start of the next
    assert parser.buf_len() == len(packets[0]) + 5
    first = parser.parse_char(b"")
    assert first is not None and bytes(first.get_msgbuf()) == packets[0]
    assert parser.parse_char(b"") is None                   # the next one is not whole yet
    assert parser.buf_index == len(packets[0])              # read up to here, the rest kept
    del parser.buf[:parser.buf_index]                       # what the service frees before queueing more
    parser.buf_index = 0
    parser.buf.extend(stream[len(packets[0]) + 5:])
    assert parser.buf_len() == len(stream) - len(packets[0])
    assert [bytes(m.get_msgbuf()) for m in _parse_all(parser)] == packets[1:]
