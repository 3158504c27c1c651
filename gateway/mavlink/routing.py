"""Routing and signing: which messages the gateway takes, and which it passes on to the other links.

As mavlink-router routes: what is not addressed only to the gateway goes to
the other links, never back to its source. With a signing key, writes
(PARAM_SET, commands, …) that are unsigned, badly signed or replayed are
refused and counted, and nothing unsigned is forwarded at all (an unsigned
MANUAL_CONTROL must not reach a vehicle behind the gateway because the
gateway let it through). Messages pymavlink cannot decode (unknown ids, whose
checksum cannot even be checked) are counted and dropped, never forwarded.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from gateway.mavlink.endpoints import Endpoint
from gateway.mavlink.packer import Identity
from gateway.mavlink.responder import Request

log = logging.getLogger("imu-gateway")

_IFLAG_SIGNED = 0x01

# messages that change the gateway: refused unless signed when signing is on
WRITE_MESSAGES = frozenset({
    "PARAM_SET", "PARAM_EXT_SET", "COMMAND_LONG", "COMMAND_INT", "SETUP_SIGNING", "FILE_TRANSFER_PROTOCOL",
    "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
    "MISSION_WRITE_PARTIAL_LIST", "REQUEST_DATA_STREAM",
    "COMMAND_ACK",         # a ground station's answer in the accelerometer calibration
})


@dataclass
class RoutingStats:
    received: int = 0
    bad_packets: int = 0
    unknown: int = 0
    forwarded: int = 0
    refused_unsigned: int = 0
    refused_bad_signature: int = 0
    refused_replayed: int = 0
    over_budget: int = 0       # datagrams or bytes dropped because a client sent more than a poll takes
    handler_errors: int = 0

    def summary(self) -> str:
        return (f"MAVLink in: {self.received} messages, {self.bad_packets} bad, {self.unknown} unknown, "
                f"{self.forwarded} forwarded, {self.over_budget} over budget, "
                f"refused {self.refused_unsigned} unsigned / {self.refused_bad_signature} badly signed / "
                f"{self.refused_replayed} replayed writes")


class Router:
    """Decides, per message, whether the gateway handles it and where it is forwarded."""

    def __init__(self, identity: Identity, endpoints: Sequence[Endpoint], signing_key: bytes | None,
                 time_us: Callable[[], int]) -> None:
        """``time_us``: the publisher's clock, for the tlog stamps of forwarded packets."""
        self.ident = identity
        self.endpoints = list(endpoints)
        self.signing_key = signing_key
        self.stats = RoutingStats()
        self._time_us = time_us
        self._warned: set[tuple[str, str]] = set()
        self._stream_stamps: dict[tuple[int, int, int], int] = {}

    def admit(self, request: Request) -> bool:
        """Whether the message may be handled (and forwarded); refusals counted and warned about once."""
        msg = request.msg
        header = msg.get_header()
        if (header.srcSystem, header.srcComponent) == (self.ident.sysid, self.ident.compid):
            return False   # our own packets, back through a loop of links
        name = msg.get_type()
        if name.startswith("UNKNOWN_"):
            self.stats.unknown += 1
            return False
        self.stats.received += 1
        if self.signing_key is None:
            return True
        if msg.get_signed():
            if self._replayed(msg) and name in WRITE_MESSAGES:
                self.stats.refused_replayed += 1
                self._warn_once("replayed", name, header, request.endpoint)
                return False
            request.endpoint.trust(request.client)
            return True
        if name in WRITE_MESSAGES:
            bad = bool(header.incompat_flags & _IFLAG_SIGNED)
            if bad:
                self.stats.refused_bad_signature += 1
            else:
                self.stats.refused_unsigned += 1
            self._warn_once("badly signed" if bad else "unsigned", name, header, request.endpoint)
            return False
        return True      # an unsigned read: answered, never forwarded (see route)

    def route(self, request: Request) -> bool:
        """Forward what is not only for the gateway; returns whether the gateway should handle it."""
        msg = request.msg
        target_sys = getattr(msg, "target_system", 0)
        target_comp = getattr(msg, "target_component", 0)
        for_us = target_sys in (0, self.ident.sysid) and target_comp in (0, self.ident.compid)
        only_us = target_sys == self.ident.sysid and target_comp == self.ident.compid
        if not only_us and (self.signing_key is None or msg.get_signed()):
            self._forward(request.endpoint, msg)
        return for_us

    def _replayed(self, msg: mavlink.MAVLink_message) -> bool:
        """A signed message not newer than the last one of its stream, on any link or port.

        pymavlink keeps stream timestamps per parser, and a parser is per client address, so
        a recorded packet sent again from another port would pass it.
        """
        buf = msg.get_msgbuf()
        header = msg.get_header()
        stream = (buf[-13], header.srcSystem, header.srcComponent)
        stamp = int.from_bytes(buf[-12:-6], "little")
        if stamp <= self._stream_stamps.get(stream, -1):
            return True
        self._stream_stamps[stream] = stamp
        return False

    def _warn_once(self, kind: str, name: str, header, endpoint: Endpoint) -> None:
        if (kind, name) not in self._warned:
            self._warned.add((kind, name))
            log.warning("refused %s %s from %d:%d on %s (signing is on)", kind, name,
                        header.srcSystem, header.srcComponent, endpoint.url)

    def _forward(self, source: Endpoint, msg: mavlink.MAVLink_message) -> None:
        packet = bytes(msg.get_msgbuf())
        for endpoint in self.endpoints:
            if endpoint is not source:
                endpoint.send(packet, self._time_us())
                self.stats.forwarded += 1
