"""What the gateway answers on the wire: the inbound side of every endpoint, and the dispatch.

Every message a ground station sends reaches ``MavlinkService.poll``, which
takes it apart (one pymavlink parser per client), lets the router decide
whether it is taken and where it is forwarded (``routing``), and hands it to
the protocol that answers it: parameters (``param_protocol``), commands and
message rates (``commands``), the gyro calibration (``gyro_calibration``), the
accelerometer's level horizon and six-position calibration (``accel_calibration``),
MAVFTP (``ftp``) with the component metadata (``component_metadata``). Handlers
answer through a ``Responder``: to the client that asked, or to every link
where the protocol says broadcast.

Each poll has a budget: at most :data:`MESSAGES_PER_POLL` messages taken and
:data:`REPLIES_PER_POLL` replies built, clients served in turn; what is left
waits in its client's buffer for the next poll (a buffer over
:data:`CLIENT_BUFFER_BYTES` drops what arrives, counted). So no inbound
traffic, however heavy, keeps the live loop from the next frames for more
than a poll's worth of work.
"""

from __future__ import annotations

import logging
import os
import time
from collections import OrderedDict, deque
from pathlib import Path
from typing import Callable, Hashable, Protocol, Sequence

from pymavlink.dialects.v20 import common as mavlink

from fusion.boards import Calibration
from fusion.estimators.base import Estimator
from gateway.errors import UserError
from gateway.mavlink.accel_calibration import AccelCalibration, LevelCalibration
from gateway.mavlink.calibration_params import CalibrationParams
from gateway.mavlink.commands import CommandProtocol, QuietProtocols
from gateway.mavlink.component_metadata import ComponentMetadata
from gateway.mavlink.endpoints import Endpoint, dropped_summary
from gateway.mavlink.estimator_params import estimator_params
from gateway.mavlink.ftp import FtpProtocol
from gateway.mavlink.gyro_calibration import GyroCalibration, Tappable
from gateway.mavlink.param_protocol import ParamProtocol
from gateway.mavlink.parameters import ParamStore
from gateway.mavlink.publisher import Publisher
from gateway.mavlink.responder import Request, Responder
from gateway.mavlink.routing import Router
from gateway.mavlink.schedule import rate_params
from gateway.peerlog import peer_log

log = logging.getLogger("imu-gateway")

MESSAGES_PER_POLL = 64        # ~1.5 ms of pymavlink parsing and dispatch
REPLIES_PER_POLL = 32         # ~1.5 ms of encoding and sending
CLIENT_BUFFER_BYTES = 64 * 1024
_MAX_PARSERS = 64


def load_signing_key(path: str) -> bytes:
    """A 32-byte secret from a file: raw, or 64 hex digits; a key others can read or guess is warned about."""
    try:
        data = Path(path).read_bytes()
        mode = os.stat(path).st_mode
    except OSError as exc:
        raise UserError(f"signing key {path}: cannot read ({exc.strerror})") from None
    key = _key_bytes(data, path)
    if mode & 0o077:
        log.warning("signing key %s can be read by other users (mode %03o): chmod 600 %s", path, mode & 0o777, path)
    if not any(key):
        log.warning("signing key %s is all zeros: anyone can sign with it (README: MAVLink 2 signing says how to "
                    "make a good one)", path)
    return key


def _key_bytes(data: bytes, path: str) -> bytes:
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise UserError(f"signing key {path}: expected 32 raw bytes or 64 hex digits, got {len(data)} bytes")


class MavlinkService:
    """Answers ground stations for the running pipeline."""

    def __init__(self, publisher: Publisher, params: ParamStore, endpoints: Sequence[Endpoint],
                 pipeline: Tappable, calibration: Callable[[], Calibration], sample_rate_hz: float,
                 signing_key: bytes | None = None, unsigned_listeners: bool = True) -> None:
        self.publisher = publisher
        self.params = params
        self.endpoints = list(endpoints)
        self.signing_key = signing_key
        if signing_key is not None:
            # MAVLink's signing clock: 10 µs units since 2015-01-01
            publisher.sign(signing_key, int((time.time() - 1420070400) * 1e5))
            for endpoint in self.endpoints:
                endpoint.signed_listeners_only = not unsigned_listeners
                if endpoint.admission is not None and not unsigned_listeners:
                    endpoint.admission.require_signature(signing_key)
        self.router = Router(publisher.identity, self.endpoints, signing_key, lambda: publisher.time_us)
        self.stats = self.router.stats
        self.responder = Responder(publisher.packers)
        self.param_protocol = ParamProtocol(params, self.responder)
        self.gyro = GyroCalibration(pipeline, calibration, params, self.responder, sample_rate_hz,
                                    self.param_protocol.broadcast)
        self.level = LevelCalibration(pipeline, calibration, params, self.responder, sample_rate_hz,
                                      self.param_protocol.broadcast)
        self.accel = AccelCalibration(pipeline, calibration, params, self.responder, sample_rate_hz,
                                      self.param_protocol.broadcast)
        self.metadata = ComponentMetadata(params, calibration().board.name)
        self.ftp = FtpProtocol(self.responder, self.metadata.files)
        commands = CommandProtocol(publisher, self.responder, self.gyro, self.level, self.accel, sample_rate_hz,
                                   self.metadata)
        self._handlers: dict[str, Callable[[Request], None]] = {}
        for protocol in (self.param_protocol, commands, QuietProtocols(publisher, self.responder), self.ftp):
            self._handlers.update(protocol.handlers)
        self._parsers: OrderedDict[tuple[int, Hashable], tuple[Endpoint, Hashable, mavlink.MAVLink]] = OrderedDict()
        self._ready: deque[tuple[int, Hashable]] = deque()   # clients with bytes waiting, in turn
        self._in_turn: set[tuple[int, Hashable]] = set()

    def describe(self) -> str:
        """The counters a user reads in the log: what came in, what was refused, what failed to go out."""
        send_errors = sum(endpoint.send_errors for endpoint in self.endpoints)
        refused = self.param_protocol.refused
        dropped = dropped_summary(self.endpoints)
        return (self.stats.summary() + (f", {refused} PARAM_SET refused" if refused else "")
                + (f", {send_errors} send errors" if send_errors else "") + (f"; {dropped}" if dropped else ""))

    @property
    def busy(self) -> bool:
        """Work left over from the last poll (buffered messages, parameter lists being sent): poll again soon."""
        return bool(self._ready) or self.param_protocol.streaming or self.ftp.streaming

    def close(self) -> None:
        """Save pending parameter changes."""
        self.params.close()

    # -- receiving ------------------------------------------------------------------------------

    def poll(self) -> list[mavlink.MAVLink_message]:
        """Take what arrived on every endpoint and handle it, within this poll's budget; returns the
        messages handled."""
        for endpoint in self.endpoints:
            for data, client in endpoint.poll():
                self._buffer(endpoint, client, data)
        self.responder.sent = 0
        taken: list[mavlink.MAVLink_message] = []
        parsed = 0
        while self._ready and parsed < MESSAGES_PER_POLL and self.responder.sent < REPLIES_PER_POLL:
            key = self._ready.popleft()
            entry = self._parsers.get(key)
            msg = None if entry is None else self._next_message(key, entry[2])
            if entry is None or msg is None:
                self._in_turn.discard(key)     # this client's bytes are used up: out of the turn
                continue
            endpoint, client, _parser = entry
            self._ready.append(key)
            parsed += 1
            if msg.get_type() == "BAD_DATA":
                self.stats.bad_packets += 1
                continue
            taken.append(msg)
            self._handle(Request(endpoint, client, msg))
        self.param_protocol.pump(max(0, REPLIES_PER_POLL - self.responder.sent))
        self.ftp.pump(max(0, REPLIES_PER_POLL - self.responder.sent))
        peer_log.flush()
        self.gyro.poll()
        self.level.poll()
        self.accel.poll()
        return taken

    def _buffer(self, endpoint: Endpoint, client: Hashable, data: bytes) -> None:
        key = (id(endpoint), client)
        entry = self._parsers.get(key)
        if entry is None:
            if len(self._parsers) >= _MAX_PARSERS:
                self._parsers.popitem(last=False)
            entry = self._parsers[key] = (endpoint, client, self._new_parser())
        else:
            self._parsers.move_to_end(key)
        parser = entry[2]
        if parser.buf_len() + len(data) > CLIENT_BUFFER_BYTES:
            self.stats.over_budget += 1
            return
        # pymavlink has no public way to queue bytes without parsing them (parse_char parses one
        # message at once) nor to free what it parsed (only once its buffer is empty, which a
        # client that keeps sending never lets happen): its parser's buf and buf_index are used
        # as tests/test_pymavlink_use.py pins them
        if parser.buf_index:
            del parser.buf[:parser.buf_index]
            parser.buf_index = 0
        parser.buf.extend(data)
        if key not in self._in_turn:
            self._in_turn.add(key)
            self._ready.append(key)

    def _new_parser(self) -> mavlink.MAVLink:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        if self.signing_key is not None:
            parser.signing.secret_key = self.signing_key
            # a new stream must be recent, not merely signed: pymavlink accepts a first timestamp
            # within a minute of this one (0 would accept a packet recorded at any time)
            parser.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            # unsigned and badly signed messages are let through here and judged by the router
            parser.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
        return parser

    def _next_message(self, key: tuple[int, Hashable], parser: mavlink.MAVLink) -> mavlink.MAVLink_message | None:
        try:
            return parser.parse_char(b"")
        except Exception:  # pymavlink raises a variety of errors on hostile bytes; none may stop us
            self.stats.bad_packets += 1
            self._parsers.pop(key, None)
            return None

    def _handle(self, request: Request) -> None:
        if not self.router.admit(request):
            return
        for_us = self.router.route(request)
        handler = self._handlers.get(request.msg.get_type())
        if for_us and handler is not None:
            try:
                handler(request)
            except Exception:  # a message no handler foresaw must not stop the live loop
                self.stats.handler_errors += 1
                peer_log.exception("handler failures", "handling %s from %s failed; going on",
                                   request.msg.get_type(), request.endpoint.url)


def board_key(board_path: str) -> str:
    """How overrides name a board: the shipped ones by their config/ path, others by absolute path,
    so a board file made by `calibrate` is never mistaken for the one it started from."""
    return board_path if board_path.startswith("config/") else str(Path(board_path).resolve())


class Steerable(Tappable, Protocol):
    """What of the pipeline (:class:`gateway.pipeline.Pipeline`) the service steers."""

    @property
    def sample_rate_hz(self) -> float: ...

    def steering(self) -> tuple[Publisher | None, Estimator, Calibration]: ...
    def set_calibration(self, calibration: Calibration) -> None: ...


def build_service(pipeline: Steerable, endpoints: Sequence[Endpoint], params_path: str | None,
                  signing_key: bytes | None = None, unsigned_listeners: bool = False) -> MavlinkService:
    """The parameter table over a running pipeline (overrides applied) and the service answering for it."""
    publisher, estimator, cal = pipeline.steering()
    if publisher is None:
        raise ValueError("a MAVLink service needs a pipeline built with outputs (endpoints, even none)")
    calibration = CalibrationParams(cal, install=pipeline.set_calibration)
    store = ParamStore(calibration.params() + estimator_params(estimator)
                       + rate_params(publisher.defaults_hz, publisher.set_default_rate),
                       params_path, board_key=board_key(cal.board.path),
                       range_key=f"{board_key(cal.board.path)} {cal.accel_range}")
    store.load()
    return MavlinkService(publisher, store, endpoints, pipeline, calibration=lambda: calibration.calibration,
                          sample_rate_hz=pipeline.sample_rate_hz, signing_key=signing_key,
                          unsigned_listeners=unsigned_listeners)
