"""Who the gateway is on the MAVLink network, and each link's packer: sequence, signing, packing.

Each link has its own pymavlink packer, so each link's packets count 0, 1, 2 … with no gap, whatever
the other links get (MAVLink 2 only asks that a component's sequence grows per packet; one sequence
shared by all links would show a link at 10 Hz a gap at every packet a 50 Hz link got in between, and
ground stations read gaps as radio loss). The price is one pack per due link instead of one per
message. A reply to one client of a udpin/tcpin link takes that link's next number, so another
client of the same link sees a gap there (one sequence per client would mean one pack per client for
every telemetry packet). Telemetry and replies share the packers: the publisher and the responder
both send through them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Hashable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from gateway.mavlink.endpoints import Endpoint
from gateway.mavlink.packets import PacketFormat
from gateway.mavlink.schedule import PUBLISHED

FORMATS = {name: PacketFormat(name) for name in PUBLISHED}


@dataclass(frozen=True)
class Identity:
    """Who the gateway is on the MAVLink network."""

    sysid: int
    compid: int
    mav_type: int
    autopilot: int

    @classmethod
    def for_component(cls, component: str, sysid: int) -> "Identity":
        """``vehicle``: component 1, a helicopter QGC shows; ``imu``: component 200 beside an autopilot."""
        if component == "imu":
            return cls(sysid, mavlink.MAV_COMP_ID_IMU, mavlink.MAV_TYPE_IMU, mavlink.MAV_AUTOPILOT_INVALID)
        return cls(sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_TYPE_HELICOPTER,
                   mavlink.MAV_AUTOPILOT_GENERIC)


class LinkPackers:
    """One packer per endpoint; packets are stamped with ``time_us()``, the sample clock (tlog stamps)."""

    def __init__(self, identity: Identity, endpoints: Sequence[Endpoint], time_us: Callable[[], int]) -> None:
        self.identity = identity
        self.endpoints = list(endpoints)
        self.time_us = time_us
        # builds the messages (its *_encode methods), and packs for an endpoint that is not a link
        self.mav = self._packer()
        self._packers = [self._packer() for _ in self.endpoints]
        self._of = {id(endpoint): packer for endpoint, packer in zip(self.endpoints, self._packers, strict=True)}

    def _packer(self) -> mavlink.MAVLink:
        return mavlink.MAVLink(None, srcSystem=self.identity.sysid, srcComponent=self.identity.compid)

    def sign(self, key: bytes, timestamp: int) -> None:
        """Sign every packet from now on; each link is its own signing stream (its link id)."""
        for link_id, packer in enumerate([self.mav] + self._packers):
            packer.signing.secret_key = key
            packer.signing.sign_outgoing = True
            packer.signing.link_id = link_id & 0xFF
            packer.signing.timestamp = timestamp

    def _packer_of(self, endpoint: Endpoint) -> mavlink.MAVLink:
        return self._of.get(id(endpoint), self.mav)

    def _pack(self, msg: mavlink.MAVLink_message, endpoint: Endpoint) -> bytes:
        packer = self._packer_of(endpoint)
        packet = msg.pack(packer)
        packer.seq = (packer.seq + 1) & 0xFF     # MAVLink.send() would; pack() alone does not
        return packet

    def send(self, msg: mavlink.MAVLink_message, endpoints: Sequence[Endpoint] | None = None) -> None:
        """Send to ``endpoints`` (all when None), packed with each link's sequence."""
        time_us = self.time_us()
        for endpoint in endpoints if endpoints is not None else self.endpoints:
            endpoint.send(self._pack(msg, endpoint), time_us)

    def send_fields(self, name: str, values: tuple, endpoints: Sequence[Endpoint]) -> None:
        """A published message from its field values (the telemetry path: gateway/mavlink/packets.py)."""
        packet_format, time_us = FORMATS[name], self.time_us()
        for endpoint in endpoints:
            packer = self._packer_of(endpoint)
            endpoint.send(packet_format.pack(values, packer), time_us)
            packer.seq = (packer.seq + 1) & 0xFF

    def send_to(self, msg: mavlink.MAVLink_message, endpoint: Endpoint, client: Hashable) -> None:
        """A reply for the one client of ``endpoint`` that asked (on udpin/tcpin; the target elsewhere)."""
        endpoint.send_to(self._pack(msg, endpoint), self.time_us(), client)
