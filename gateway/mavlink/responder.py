"""What every protocol handler shares: the request it answers and the way it answers.

A reply goes to the one client that asked (on udpin/tcpin, the address or
connection it came from), never to every client of that endpoint; what the
protocol says to broadcast (a changed parameter's PARAM_VALUE) goes to every
link. The responder counts what it sends, so the service can keep each poll
within its budget of replies.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable

from pymavlink.dialects.v20 import common as mavlink

from gateway.mavlink.endpoints import Endpoint
from gateway.mavlink.packer import LinkPackers


@dataclass(frozen=True)
class Request:
    """One message from a ground station, and where it came from."""

    endpoint: Endpoint
    client: Hashable
    msg: mavlink.MAVLink_message

    @property
    def sender(self) -> tuple[int, int]:
        """(system id, component id) of the asker, the target of a COMMAND_ACK or PARAM_ERROR."""
        header = self.msg.get_header()
        return header.srcSystem, header.srcComponent


class Responder:
    """Sends handlers' answers with each link's packer and sequence, the telemetry's own."""

    def __init__(self, packers: LinkPackers) -> None:
        self.packers = packers
        self.mav = packers.mav        # the *_encode methods
        self.sent = 0                 # messages sent on behalf of requests, for the poll budget

    def reply(self, request: Request, msg: mavlink.MAVLink_message) -> None:
        self.packers.send_to(msg, request.endpoint, request.client)
        self.sent += 1

    def broadcast(self, msg: mavlink.MAVLink_message) -> None:
        self.packers.send(msg)
        self.sent += 1

    def statustext(self, request: Request | None, severity: int, text: str) -> None:
        """A STATUSTEXT to the asker (to every link when ``request`` is None)."""
        msg = self.mav.statustext_encode(severity, text.encode()[:50])
        if request is None:
            self.broadcast(msg)
        else:
            self.reply(request, msg)
