"""The parameter protocol: PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET over a ParamStore.

Every value travels as REAL32 holding its number (see ``param_wire.to_wire``). A list request is
streamed a few values per poll, not answered in one go, so a client that asks
again and again cannot stall the telemetry. A refused PARAM_SET is answered at
once with PARAM_ERROR (what MAVSDK and current ground stations wait for) and
the unchanged PARAM_VALUE (what older ones wait for); the log and the
STATUSTEXT say why once, not once per retry.
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from typing import Hashable

from pymavlink.dialects.v20 import common as mavlink

from gateway.mavlink.param_wire import from_wire, to_wire
from gateway.mavlink.parameters import ParamStore, Refusal
from gateway.mavlink.responder import Request, Responder
from gateway.peerlog import escape_peer_text, peer_log

log = logging.getLogger("imu-gateway")

REFUSAL_QUIET_S = 10.0   # the same refusal again within this is a retry: answered, not logged again
_MAX_STREAMS = 64        # list requests in progress at once (one per client)


class ParamProtocol:
    """Answers the parameter messages for one store."""

    def __init__(self, store: ParamStore, responder: Responder) -> None:
        self.store = store
        self.responder = responder
        # (endpoint id, client) → [request, next index]: PARAM_REQUEST_LIST answers in progress
        self._streams: OrderedDict[tuple[int, Hashable], list] = OrderedDict()
        self._refusals_logged: dict[tuple[Hashable, str], float] = {}
        self.refused = 0
        self.handlers = {"PARAM_REQUEST_LIST": self.request_list, "PARAM_REQUEST_READ": self.request_read,
                         "PARAM_SET": self.set}

    def value(self, index: int) -> mavlink.MAVLink_message:
        param = self.store.params[index]
        return self.responder.mav.param_value_encode(param.name.encode(), *to_wire(param.get()),
                                                     len(self.store), index)

    def broadcast(self, name: str) -> None:
        """Every ground station sees a changed value (as the protocol asks)."""
        self.responder.broadcast(self.value(self.store.index[name]))

    # -- reading ------------------------------------------------------------------------------------

    def request_list(self, request: Request) -> None:
        key = (id(request.endpoint), request.client)
        if key not in self._streams and len(self._streams) >= _MAX_STREAMS:
            self._streams.popitem(last=False)
        self._streams[key] = [request, 0]     # asked again: start again, not twice

    @property
    def streaming(self) -> bool:
        return bool(self._streams)

    def pump(self, budget: int) -> int:
        """Send up to ``budget`` PARAM_VALUEs of the lists in progress, in turn; returns how many."""
        sent = 0
        while self._streams and sent < budget:
            for key in list(self._streams):
                request, index = self._streams[key]
                self.responder.reply(request, self.value(index))
                sent += 1
                if index + 1 >= len(self.store):
                    del self._streams[key]
                else:
                    self._streams[key][1] = index + 1
                if sent >= budget:
                    break
        return sent

    def request_read(self, request: Request) -> None:
        msg = request.msg
        found = self.store.find(msg.param_id if msg.param_index < 0 else None, msg.param_index)
        if found is None:
            self._error(request, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        self.responder.reply(request, self.value(found[0]))

    # -- writing ------------------------------------------------------------------------------------

    def set(self, request: Request) -> None:
        msg = request.msg
        found = self.store.find(msg.param_id)
        if found is None:
            self._refuse(request, None, Refusal(f"no parameter {escape_peer_text(msg.param_id)}",
                                                mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST))
            return
        index, param = found
        value = from_wire(param, msg.param_type, msg.param_value)
        refused = value if isinstance(value, Refusal) else self.store.set(param.name, value)
        if refused is not None:
            self._refuse(request, index, Refusal(f"{param.name}: {refused}" if isinstance(value, Refusal)
                                                 else refused, refused.code))
            return
        peer_log.info("parameters set", "parameter %s set to %g %s", param.name, param.get(), param.unit)
        self.broadcast(param.name)

    def _error(self, request: Request, code: int, index: int = -1) -> None:
        msg = request.msg
        self.responder.reply(request, self.responder.mav.param_error_encode(
            *request.sender, msg.param_id.encode()[:16], index, code))

    def _refuse(self, request: Request, index: int | None, refusal: Refusal) -> None:
        """PARAM_ERROR and the unchanged PARAM_VALUE at once; the reason logged once per client and text."""
        self.refused += 1
        self._error(request, refusal.code, -1 if index is None else index)
        if index is not None:
            self.responder.reply(request, self.value(index))
        now = time.monotonic()
        key = (request.client, str(refusal))
        if now - self._refusals_logged.get(key, -REFUSAL_QUIET_S) >= REFUSAL_QUIET_S:
            if len(self._refusals_logged) > 256:
                self._refusals_logged.clear()
            peer_log.warning("PARAM_SET refusals", "PARAM_SET refused: %s", refusal)
            self.responder.statustext(request, mavlink.MAV_SEVERITY_WARNING, refusal)
        self._refusals_logged[key] = now
