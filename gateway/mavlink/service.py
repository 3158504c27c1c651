"""What the gateway answers on the wire: parameters, commands, message rates, and routing.

Every message a ground station sends reaches ``MavlinkService.poll``. What
is addressed to the gateway is answered on the link it came from; what is
not is forwarded to the other links, never back to its source, as
mavlink-router routes. With signing on, writes (PARAM_SET, commands, …)
that are unsigned or badly signed are refused and counted.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Hashable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from fusion.boards import Calibration
from gateway import __version__
from gateway.errors import UserError
from gateway.mavlink.endpoints import Endpoint
from gateway.mavlink.parameters import INT32, CalibrationParams, ParamStore, estimator_params, rate_params
from gateway.mavlink.publisher import MESSAGE_IDS, Publisher

log = logging.getLogger("imu-gateway")

GYRO_CALIBRATION_S = 3.0
# a still board's gyro scatters by noise and one count (~1 °/s on TS2); more is motion
GYRO_STILL_STD_DPS = 2.0
ACCEL_STILL_STD_G = 0.05
_CALIBRATION_GRACE_S = 5.0   # beyond the collection time, before "no frames"
_IFLAG_SIGNED = 0x01
_MAX_PARSERS = 64

# messages that change the gateway: refused unless signed when signing is on
WRITE_MESSAGES = frozenset({
    "PARAM_SET", "PARAM_EXT_SET", "COMMAND_LONG", "COMMAND_INT", "SETUP_SIGNING", "FILE_TRANSFER_PROTOCOL",
    "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
    "MISSION_WRITE_PARTIAL_LIST", "REQUEST_DATA_STREAM",
})

_FTP_NAK, _FTP_ACK = 129, 128
_FTP_TERMINATE_SESSION, _FTP_RESET_SESSIONS = 1, 2
_FTP_FILE_NOT_FOUND = 10
_FTP_HEADER = struct.Struct("<HBBBBBBI")

# REQUEST_DATA_STREAM's stream ids → the messages ArduPilot puts in them
_DATA_STREAMS = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("RAW_IMU", "SCALED_IMU", "HIGHRES_IMU"),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "SYSTEM_TIME"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "ATTITUDE_QUATERNION"),
}


def _message_id(param: float) -> int | None:
    """A message id carried in a float command parameter, or None for NaN, infinities and the like."""
    return int(param) if math.isfinite(param) and 0 <= param < 1 << 24 else None


class ProtocolVersionMessage(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (300), which pymavlink's common dialect lacks; packed by pymavlink itself."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    crc_extra = 217   # from the message definition, as mavgen computes it

    def __init__(self) -> None:
        super().__init__(self.id, self.msgname)

    def pack(self, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = struct.pack("<HHH8s8s", 200, 100, 200, bytes(8), bytes(8))
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


def load_signing_key(path: str) -> bytes:
    """A 32-byte secret from a file: raw, or 64 hex digits."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise UserError(f"signing key {path}: cannot read ({exc.strerror})") from None
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise UserError(f"signing key {path}: expected 32 raw bytes or 64 hex digits, got {len(data)} bytes")


@dataclass
class ServiceStats:
    received: int = 0
    bad_packets: int = 0
    forwarded: int = 0
    refused_unsigned: int = 0
    refused_bad_signature: int = 0
    refused_replayed: int = 0
    handler_errors: int = 0

    def summary(self) -> str:
        return (f"MAVLink in: {self.received} messages, {self.bad_packets} bad, {self.forwarded} forwarded, "
                f"refused {self.refused_unsigned} unsigned / {self.refused_bad_signature} badly signed / "
                f"{self.refused_replayed} replayed writes")


@dataclass
class _GyroCalibration:
    """Samples of a still board, collected from the pipeline's tap."""

    endpoint: Endpoint
    requester: tuple[int, int]
    needed: int
    deadline_s: float      # monotonic time by which the frames must have come
    gyro_counts: list[Sequence[int]] = field(default_factory=list)
    rates_dps: list[Sequence[float]] = field(default_factory=list)
    accel_g: list[Sequence[float]] = field(default_factory=list)


class MavlinkService:
    """Answers ground stations for the running pipeline."""

    def __init__(self, publisher: Publisher, params: ParamStore, endpoints: Sequence[Endpoint],
                 set_tap: Callable[[Callable | None], None], calibration: Callable[[], Calibration],
                 sample_rate_hz: float, signing_key: bytes | None = None, unsigned_listeners: bool = True) -> None:
        self.publisher = publisher
        self.calibration = calibration
        self.params = params
        self.endpoints = list(endpoints)
        self.ident = publisher.identity
        self.sample_rate_hz = sample_rate_hz
        self.stats = ServiceStats()
        self._set_tap = set_tap
        self._parsers: dict[tuple[int, Hashable], mavlink.MAVLink] = {}
        self._calibration: _GyroCalibration | None = None
        self._warned: set[tuple[str, str]] = set()
        self._stream_stamps: dict[tuple[int, int, int], int] = {}
        self.signing_key = signing_key
        if signing_key is not None:
            signing = publisher.mav.signing
            signing.secret_key = signing_key
            signing.sign_outgoing = True
            # MAVLink's signing clock: 10 µs units since 2015-01-01
            signing.timestamp = int((time.time() - 1420070400) * 1e5)
            for endpoint in self.endpoints:
                endpoint.signed_listeners_only = not unsigned_listeners
        self._handlers = {
            "PARAM_REQUEST_LIST": self._param_request_list, "PARAM_REQUEST_READ": self._param_request_read,
            "PARAM_SET": self._param_set, "COMMAND_LONG": self._command, "COMMAND_INT": self._command,
            "MISSION_REQUEST_LIST": self._mission_request_list, "TIMESYNC": self._timesync,
            "FILE_TRANSFER_PROTOCOL": self._ftp, "REQUEST_DATA_STREAM": self._request_data_stream,
        }

    def describe(self) -> str:
        """The counters a user reads in the log: what came in, what was refused, what failed to go out."""
        send_errors = sum(endpoint.send_errors for endpoint in self.endpoints)
        return self.stats.summary() + (f", {send_errors} send errors" if send_errors else "")

    # -- receiving and routing ------------------------------------------------------------------

    def poll(self) -> list[mavlink.MAVLink_message]:
        """Take and handle what arrived on every endpoint; returns the messages taken."""
        taken = []
        for endpoint in self.endpoints:
            for data, client in endpoint.poll():
                for msg in self._parse(endpoint, client, data):
                    taken.append(msg)
                    try:
                        self._dispatch(endpoint, client, msg)
                    except Exception:  # a message no handler foresaw must not stop the live loop
                        self.stats.handler_errors += 1
                        log.exception("handling %s from %s failed; going on", msg.get_type(), endpoint.url)
        self._check_calibration_deadline()
        return taken

    def _parser(self, endpoint: Endpoint, client: Hashable) -> mavlink.MAVLink:
        key = (id(endpoint), client)
        parser = self._parsers.get(key)
        if parser is None:
            if len(self._parsers) >= _MAX_PARSERS:
                self._parsers.pop(next(iter(self._parsers)))
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            if self.signing_key is not None:
                parser.signing.secret_key = self.signing_key
                # a new stream must be recent, not merely signed: pymavlink accepts a first timestamp
                # within a minute of this one (0 would accept a packet recorded at any time)
                parser.signing.timestamp = self.publisher.mav.signing.timestamp
                # unsigned and badly signed messages are let through here and judged in _dispatch
                parser.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
            self._parsers[key] = parser
        return parser

    def _parse(self, endpoint: Endpoint, client: Hashable, data: bytes) -> list[mavlink.MAVLink_message]:
        try:
            msgs = self._parser(endpoint, client).parse_buffer(data) or []
        except Exception:  # pymavlink raises a variety of errors on hostile bytes; none may stop us
            self.stats.bad_packets += 1
            self._parsers.pop((id(endpoint), client), None)
            return []
        good = []
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.stats.bad_packets += 1
            else:
                good.append(msg)
        return good

    def _dispatch(self, endpoint: Endpoint, client: Hashable, msg: mavlink.MAVLink_message) -> None:
        header = msg.get_header()
        if (header.srcSystem, header.srcComponent) == (self.ident.sysid, self.ident.compid):
            return   # our own packets, back through a loop of links
        self.stats.received += 1
        name = msg.get_type()
        if self.signing_key is not None:
            if msg._signed:
                if self._replayed(msg) and name in WRITE_MESSAGES:
                    self.stats.refused_replayed += 1
                    self._warn_once("replayed", name, header, endpoint)
                    return
                endpoint.trust(client)
            elif name in WRITE_MESSAGES:
                bad = bool(header.incompat_flags & _IFLAG_SIGNED)
                if bad:
                    self.stats.refused_bad_signature += 1
                else:
                    self.stats.refused_unsigned += 1
                self._warn_once("badly signed" if bad else "unsigned", name, header, endpoint)
                return
        target_sys = getattr(msg, "target_system", 0)
        target_comp = getattr(msg, "target_component", 0)
        for_us = target_sys in (0, self.ident.sysid) and target_comp in (0, self.ident.compid)
        only_us = target_sys == self.ident.sysid and target_comp == self.ident.compid
        if not only_us:
            self._forward(endpoint, msg)
        handler = self._handlers.get(name)
        if for_us and handler is not None:
            handler(endpoint, msg)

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
        packet = msg.get_msgbuf()
        for endpoint in self.endpoints:
            if endpoint is not source:
                endpoint.send(bytes(packet), self.publisher.time_us)
                self.stats.forwarded += 1

    def _reply(self, endpoint: Endpoint, msg: mavlink.MAVLink_message) -> None:
        self.publisher.send(msg, [endpoint])

    def _statustext(self, endpoint: Endpoint | None, severity: int, text: str) -> None:
        msg = self.publisher.mav.statustext_encode(severity, text.encode()[:50])
        self.publisher.send(msg, None if endpoint is None else [endpoint])

    # -- parameters -----------------------------------------------------------------------------

    def _param_value(self, index: int) -> mavlink.MAVLink_message:
        param = self.params.params[index]
        return self.publisher.mav.param_value_encode(param.name.encode(), float(param.get()), param.kind,
                                                     len(self.params), index)

    def _param_request_list(self, endpoint: Endpoint, msg: mavlink.MAVLink_message) -> None:
        for index in range(len(self.params)):
            self._reply(endpoint, self._param_value(index))

    def _param_request_read(self, endpoint: Endpoint, msg: mavlink.MAVLink_message) -> None:
        found = self.params.find(msg.param_id if msg.param_index < 0 else None, msg.param_index)
        if found is None:
            self._statustext(endpoint, mavlink.MAV_SEVERITY_WARNING,
                             f"no parameter {msg.param_id or msg.param_index}")
            return
        self._reply(endpoint, self._param_value(found[0]))

    def _param_set(self, endpoint: Endpoint, msg: mavlink.MAVLink_message) -> None:
        found = self.params.find(msg.param_id)
        if found is None:
            self._statustext(endpoint, mavlink.MAV_SEVERITY_WARNING, f"no parameter {msg.param_id}")
            return
        index, param = found
        refused: str | None
        if msg.param_type not in (param.kind, 0) and not (param.kind == INT32 and msg.param_type in (
                mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT8,
                mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_UINT32)):
            refused = f"{param.name} is {'INT32' if param.kind == INT32 else 'REAL32'}"
        else:
            refused = self.params.set(param.name, float(msg.param_value))
        if refused:
            log.warning("PARAM_SET refused: %s", refused)
            self._reply(endpoint, self._param_value(index))
            self._statustext(endpoint, mavlink.MAV_SEVERITY_WARNING, refused)
            return
        log.info("parameter %s set to %g %s", param.name, param.get(), param.unit)
        self.publisher.send(self._param_value(index))   # every ground station sees the change

    # -- commands -------------------------------------------------------------------------------

    def _ack(self, endpoint: Endpoint, msg: mavlink.MAVLink_message, result: int, command: int | None = None) -> None:
        header = msg.get_header()
        self._reply(endpoint, self.publisher.mav.command_ack_encode(
            msg.command if command is None else command, result, 0, 0, header.srcSystem, header.srcComponent))

    def _command(self, endpoint: Endpoint, msg: mavlink.MAVLink_message) -> None:
        cmd = msg.command
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._set_message_interval(endpoint, msg)
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            self._request_message(endpoint, msg, _message_id(msg.param1))
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._request_message(endpoint, msg, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        elif cmd == mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            self._request_message(endpoint, msg, ProtocolVersionMessage.id)
        elif cmd == mavlink.MAV_CMD_PREFLIGHT_CALIBRATION:
            self._preflight_calibration(endpoint, msg)
        else:
            self._ack(endpoint, msg, mavlink.MAV_RESULT_UNSUPPORTED)

    def _message_name(self, msg_id: int | None) -> str | None:
        return next((name for name, i in MESSAGE_IDS.items() if i == msg_id), None)

    def _set_message_interval(self, endpoint: Endpoint, msg: mavlink.MAVLink_message) -> None:
        name = self._message_name(_message_id(msg.param1))
        interval_us = msg.param2
        if name is None or not math.isfinite(interval_us) or (interval_us < 0 and interval_us != -1):
            self._statustext(endpoint, mavlink.MAV_SEVERITY_WARNING,
                             f"message {msg.param1:g} is not sent by this IMU" if name is None
                             else f"bad interval {interval_us}")
            self._ack(endpoint, msg, mavlink.MAV_RESULT_DENIED)
            return
        hz = None if interval_us == 0 else 0.0 if interval_us == -1 else min(1e6 / interval_us, self.sample_rate_hz)
        self.publisher.set_rate(endpoint, name, hz)
        log.info("%s: %s at %s", endpoint.url, name, "its default rate" if hz is None else f"{hz:g} Hz")
        self._ack(endpoint, msg, mavlink.MAV_RESULT_ACCEPTED)

    def _request_data_stream(self, endpoint: Endpoint, msg: mavlink.MAVLink_message) -> None:
        names = (PUBLISHED_STREAMS if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
                 else _DATA_STREAMS.get(msg.req_stream_id, ()))
        for name in names:
            if msg.start_stop == 0:
                self.publisher.set_rate(endpoint, name, 0.0)
            elif msg.req_message_rate > 0:
                # a stream request starts the attitude quaternion only when asked by name
                if name != "ATTITUDE_QUATERNION" or self.publisher.defaults_hz[name] > 0:
                    self.publisher.set_rate(endpoint, name, float(msg.req_message_rate))

    def _request_message(self, endpoint: Endpoint, msg: mavlink.MAVLink_message, msg_id: int | None) -> None:
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            reply = self._autopilot_version()
        elif msg_id == ProtocolVersionMessage.id:
            reply = ProtocolVersionMessage()
        else:
            name = self._message_name(msg_id)
            reply = self.publisher.build(name) if name else None
        if reply is None:
            self._ack(endpoint, msg, mavlink.MAV_RESULT_DENIED)
            return
        self._ack(endpoint, msg, mavlink.MAV_RESULT_ACCEPTED)
        self._reply(endpoint, reply)

    def _autopilot_version(self) -> mavlink.MAVLink_message:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        parts = [int(p) if p.isdigit() else 0 for p in __version__.split("+")[0].split(".")[:3]]
        major, minor, patch = (parts + [0, 0, 0])[:3]
        version = (major << 24) | (minor << 16) | (patch << 8) | 0xFF   # 0xFF: a release
        return self.publisher.mav.autopilot_version_encode(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                           0, 0, 0)

    def _preflight_calibration(self, endpoint: Endpoint, msg: mavlink.MAVLink_message) -> None:
        if msg.get_type() == "COMMAND_LONG":
            others = (msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        else:
            others = (msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        if msg.param1 != 1 or any(others):
            self._ack(endpoint, msg, mavlink.MAV_RESULT_UNSUPPORTED)
            self._statustext(endpoint, mavlink.MAV_SEVERITY_INFO, "this IMU calibrates its gyro only (param1=1)")
            return
        if self._calibration is not None:
            self._ack(endpoint, msg, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
            return
        header = msg.get_header()
        self._calibration = _GyroCalibration(endpoint, (header.srcSystem, header.srcComponent),
                                             int(GYRO_CALIBRATION_S * self.sample_rate_hz),
                                             time.monotonic() + GYRO_CALIBRATION_S + _CALIBRATION_GRACE_S)
        self._set_tap(self._collect)
        self._ack(endpoint, msg, mavlink.MAV_RESULT_IN_PROGRESS)
        self._statustext(endpoint, mavlink.MAV_SEVERITY_INFO, f"gyro calibration: hold still {GYRO_CALIBRATION_S:g} s")
        log.info("gyro calibration requested on %s: collecting %.0f s", endpoint.url, GYRO_CALIBRATION_S)

    def _collect(self, t_s: float, counts: Sequence[int] | None, sample: Sequence[float], _attitude) -> None:
        cal = self._calibration
        if cal is None:
            return   # finished on an earlier frame of the same chunk
        if counts is None:
            self._finish_calibration("gyro calibration needs protocol 1 (raw counts)", mavlink.MAV_RESULT_FAILED)
            return
        cal.gyro_counts.append(counts[3:])
        cal.rates_dps.append(sample[3:])
        cal.accel_g.append(sample[:3])
        if len(cal.gyro_counts) >= cal.needed:
            self._finish_gyro_calibration()

    def _finish_gyro_calibration(self) -> None:
        import numpy as np  # only here: the calibration is rare, the service per-frame free

        cal = self._calibration
        assert cal is not None, "called while a calibration collects"
        rate_std = np.std(np.asarray(cal.rates_dps), axis=0).max()
        accel_std = np.std(np.asarray(cal.accel_g), axis=0).max()
        if rate_std > GYRO_STILL_STD_DPS or accel_std > ACCEL_STILL_STD_G:
            self._finish_calibration(f"gyro cal refused: board moved ({rate_std:.1f} deg/s, {accel_std:.2f} g std)",
                                     mavlink.MAV_RESULT_FAILED)
            return
        volts = np.mean(np.asarray(cal.gyro_counts, dtype=float), axis=0) * self.calibration().volts_per_count
        for axis, bias_v in zip("XYZ", volts, strict=False):
            refused = self.params.set(f"CAL_W{axis}_BIAS", float(bias_v))
            if refused:
                self._finish_calibration(f"gyro calibration failed: {refused}", mavlink.MAV_RESULT_FAILED)
                return
        for axis in "XYZ":
            self.publisher.send(self._param_value(self.params.index[f"CAL_W{axis}_BIAS"]))
        text = "gyro bias " + " ".join(f"{v:.4f}" for v in volts) + " V"
        log.info("gyro calibration done: %s", text)
        self._finish_calibration(text, mavlink.MAV_RESULT_ACCEPTED)

    def _check_calibration_deadline(self) -> None:
        if self._calibration is not None and time.monotonic() > self._calibration.deadline_s:
            self._finish_calibration("gyro calibration failed: no frames from the IMU", mavlink.MAV_RESULT_FAILED)

    def _finish_calibration(self, text: str, result: int) -> None:
        cal = self._calibration
        assert cal is not None, "called while a calibration collects"
        self._calibration = None
        self._set_tap(None)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            log.warning("%s", text)
        self._reply(cal.endpoint, self.publisher.mav.command_ack_encode(
            mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, result, 0, 0, *cal.requester))
        self._statustext(cal.endpoint, mavlink.MAV_SEVERITY_INFO if result == mavlink.MAV_RESULT_ACCEPTED
                         else mavlink.MAV_SEVERITY_WARNING, text)

    # -- the rest of the microservices ------------------------------------------------------------

    def _mission_request_list(self, endpoint: Endpoint, msg: mavlink.MAVLink_message) -> None:
        header = msg.get_header()
        self._reply(endpoint, self.publisher.mav.mission_count_encode(
            header.srcSystem, header.srcComponent, 0, getattr(msg, "mission_type", 0)))

    def _timesync(self, endpoint: Endpoint, msg: mavlink.MAVLink_message) -> None:
        if msg.tc1 == 0:
            self._reply(endpoint, self.publisher.mav.timesync_encode(self.publisher.time_us * 1000, msg.ts1))

    def _ftp(self, endpoint: Endpoint, msg: mavlink.MAVLink_message) -> None:
        """No files here: NAK FileNotFound at once, so MAVProxy falls back to PARAM_REQUEST_LIST."""
        seq, session, opcode = _FTP_HEADER.unpack_from(bytes(msg.payload))[:3]
        reply_code = _FTP_ACK if opcode in (_FTP_TERMINATE_SESSION, _FTP_RESET_SESSIONS) else _FTP_NAK
        size = 0 if reply_code == _FTP_ACK else 1
        payload = _FTP_HEADER.pack((seq + 1) & 0xFFFF, session, reply_code, size, opcode, 0, 0, 0)
        payload += bytes([_FTP_FILE_NOT_FOUND if size else 0]) + bytes(251 - _FTP_HEADER.size - 1)
        header = msg.get_header()
        self._reply(endpoint, self.publisher.mav.file_transfer_protocol_encode(
            0, header.srcSystem, header.srcComponent, list(payload)))


PUBLISHED_STREAMS = tuple(name for names in _DATA_STREAMS.values() for name in names)


def board_key(board_path: str) -> str:
    """How overrides name a board: the shipped ones by their config/ path, others by absolute path,
    so a board file made by `calibrate` is never mistaken for the one it started from."""
    return board_path if board_path.startswith("config/") else str(Path(board_path).resolve())


def build_service(pipeline, endpoints: Sequence[Endpoint], params_path: str | None,
                  signing_key: bytes | None = None, unsigned_listeners: bool = False) -> MavlinkService:
    """The parameter table over a running pipeline (overrides applied) and the service answering for it."""
    publisher = pipeline.publisher
    calibration = CalibrationParams(pipeline.calibration, install=pipeline.set_calibration)
    cal = pipeline.calibration
    store = ParamStore(calibration.params() + estimator_params(pipeline.estimator)
                       + rate_params(publisher.defaults_hz, publisher.set_default_rate),
                       params_path, board_key=board_key(cal.board.path),
                       range_key=f"{board_key(cal.board.path)} {cal.accel_range}")
    store.load()
    return MavlinkService(publisher, store, endpoints, set_tap=lambda tap: setattr(pipeline, "tap", tap),
                          calibration=lambda: calibration.calibration, sample_rate_hz=pipeline.clock.rate_hz,
                          signing_key=signing_key, unsigned_listeners=unsigned_listeners)
