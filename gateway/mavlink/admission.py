"""Who becomes a client of a ``udpin`` endpoint: an address that sent a valid MAVLink packet.

A UDP source address proves nothing: if one datagram made its sender a
client, a forged source address would buy a third party the telemetry
stream (on ``udpin:0.0.0.0``, a reflection and amplification source). So an
address becomes a client only once a datagram from it starts with a whole
MAVLink packet whose CRC checks (its message id known, so its CRC extra is)
and, where signing keeps unsigned listeners out, whose signature checks and
is newer than any before it (a recorded packet sent again from a forged
address fails). Until then nothing is sent to it: its datagrams are dropped
and counted by reason. A ground station's first HEARTBEAT admits it.

tcpin clients are admitted by the TCP handshake, which a forged address
cannot complete.
"""

from __future__ import annotations

import hashlib
import time

from pymavlink.dialects.v20 import common as mavlink

REASONS = ("not MAVLink", "unknown message id", "bad CRC", "unsigned", "bad signature")
_V1, _V2 = 0xFE, 0xFD
_V1_OVERHEAD, _V2_OVERHEAD, _SIGNATURE_BYTES = 8, 12, 13
_IFLAG_SIGNED = 0x01
_SIGNING_EPOCH_UNIX_S = 1420070400   # MAVLink's signing clock: 10 µs units since 2015-01-01


class Admission:
    """Judges the datagrams of addresses that are not clients yet; counts the ones it refuses."""

    def __init__(self) -> None:
        self.dropped = dict.fromkeys(REASONS, 0)
        self.signature_required = False
        self._mav = mavlink.MAVLink(None)

    def require_signature(self, key: bytes) -> None:
        """Admit only packets signed with ``key``, recent (within pymavlink's minute) and never seen before."""
        self._mav.signing.secret_key = key
        self._mav.signing.timestamp = int((time.time() - _SIGNING_EPOCH_UNIX_S) * 1e5)
        self.signature_required = True

    def refusal(self, datagram: bytes) -> str | None:
        """Why ``datagram`` does not make its sender a client (counted), or None if it does."""
        reason = self._judge(datagram)
        if reason is not None:
            self.dropped[reason] += 1
        return reason

    def _judge(self, data: bytes) -> str | None:
        if len(data) < _V1_OVERHEAD or data[0] not in (_V1, _V2):
            return "not MAVLink"
        signed = data[0] == _V2 and bool(data[2] & _IFLAG_SIGNED)
        size = data[1] + (_V1_OVERHEAD if data[0] == _V1 else _V2_OVERHEAD + (_SIGNATURE_BYTES if signed else 0))
        if len(data) < size:
            return "not MAVLink"
        if self.signature_required and not signed:
            return "unsigned"
        if self.signature_required and not self._signed_with_key(data[:size]):
            # checked before pymavlink, which notes a stream's timestamp before it checks the hash:
            # a badly signed packet stamped far ahead would otherwise lock the real stream out
            return "bad signature"
        try:
            msg = self._mav.decode(bytearray(data[:size]))
        except mavlink.MAVError as exc:
            text = str(exc)
            return "bad signature" if "signature" in text else "bad CRC" if "CRC" in text else "not MAVLink"
        except Exception:  # pymavlink raises a variety of errors on hostile bytes
            return "not MAVLink"
        return "unknown message id" if msg.get_type().startswith("UNKNOWN") else None

    def _signed_with_key(self, packet: bytes) -> bool:
        key = self._mav.signing.secret_key
        return hashlib.sha256(key + packet[:-6]).digest()[:6] == packet[-6:]

    @property
    def total(self) -> int:
        return sum(self.dropped.values())

    def summary(self) -> str:
        return f"{self.total} datagrams from non-clients dropped (" + ", ".join(
            f"{n} {reason}" for reason, n in self.dropped.items() if n) + ")"

