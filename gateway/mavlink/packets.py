"""MAVLink 2 packets of the publisher's telemetry, framed from field values without pymavlink's objects.

pymavlink packs a packet through a message object, a header object, a CRC object and a bytearray:
~10 µs when warm, but the live loop sends its 85 packets a second just after waking, when all of
that code and data is cold again (~110 µs a packet for building and packing, measured in the live
gateway). Here a packet is two ``struct`` calls and one CRC call on the same bytes. pymavlink stays
the reference: tests/test_packets.py checks every published message against its packing, and a
signed link, or a message with array fields, is packed by pymavlink itself.
"""

from __future__ import annotations

import inspect
import struct
from typing import Any, Sequence

from fastcrc import crc16
from pymavlink.dialects.v20 import common as mavlink

_MAGIC_V2 = b"\xfd"
_HEADER = struct.Struct("<BBBBBBHB")    # after the magic: length, incompat, compat, seq, sysid, compid, msgid (24 bits)
_CRC = struct.Struct("<H")
_x25 = crc16.mcrf4xx                    # MAVLink's CRC-16/MCRF4XX (X.25), as pymavlink's own fast path


class PacketFormat:
    """One message type: field values in the order its ``*_encode`` takes them → packet bytes."""

    def __init__(self, name: str) -> None:
        """``name``: the message's name in the common dialect (``ATTITUDE``)."""
        self.name = name
        message_class = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
        self.message_class = message_class
        self._msgid_low, self._msgid_high = message_class.id & 0xFFFF, message_class.id >> 16
        self._crc_extra = bytes((message_class.crc_extra,))
        self._payload = message_class.unpacker
        names = list(message_class.fieldnames)
        # the wire carries fields largest type first (ordered_fieldnames); encode takes them as declared
        self._wire_order = tuple(names.index(field) for field in message_class.ordered_fieldnames)
        # fields left out (extensions) take the defaults of pymavlink's encode
        encode = getattr(mavlink.MAVLink, f"{name.lower()}_encode")
        self._defaults = tuple(p.default for p in list(inspect.signature(encode).parameters.values())[1:])
        self._plain = not any(message_class.array_lengths)

    def _complete(self, values: Sequence[Any]) -> Sequence[Any]:
        if len(values) < len(self._defaults):
            return (*values, *self._defaults[len(values):])
        return values

    def message(self, values: Sequence[Any]) -> mavlink.MAVLink_message:
        """The pymavlink message of these values (a reply to a request, a reference)."""
        return self.message_class(*self._complete(values))

    def pack(self, values: Sequence[Any], mav: mavlink.MAVLink) -> bytes:
        """The packet ``mav`` (its ids, sequence and signing) would send for ``values``."""
        if mav.signing.sign_outgoing or not self._plain:
            return self.message(values).pack(mav)
        values = self._complete(values)
        payload = self._payload.pack(*[values[i] for i in self._wire_order])
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:   # MAVLink 2 drops the payload's trailing zero bytes
            n -= 1
        body = _HEADER.pack(n, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                            self._msgid_low, self._msgid_high) + payload[:n]
        return _MAGIC_V2 + body + _CRC.pack(_x25(body + self._crc_extra))
