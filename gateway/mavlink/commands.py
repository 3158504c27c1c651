"""Commands (COMMAND_LONG/COMMAND_INT), message rates, and the small "nothing here" answers.

Every command is acknowledged: what the gateway does not do is UNSUPPORTED
at once, so a ground station never waits for a timeout.
"""

from __future__ import annotations

import logging
import math
import struct

from pymavlink.dialects.v20 import common as mavlink

from gateway import __version__
from gateway.mavlink.gyro_calibration import GyroCalibration
from gateway.mavlink.publisher import MESSAGE_IDS, Publisher
from gateway.mavlink.responder import Request, Responder
from gateway.peerlog import peer_log

log = logging.getLogger("imu-gateway")

# what AUTOPILOT_VERSION advertises: integers in parameters are byte-wise (see parameters.to_wire)
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)

# REQUEST_DATA_STREAM's stream ids → the messages ArduPilot puts in them
DATA_STREAMS = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("RAW_IMU", "SCALED_IMU", "HIGHRES_IMU"),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "SYSTEM_TIME"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "ATTITUDE_QUATERNION"),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("VIBRATION",),
}
PUBLISHED_STREAMS = tuple(name for names in DATA_STREAMS.values() for name in names)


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


class CommandProtocol:
    """COMMAND_LONG/COMMAND_INT and REQUEST_DATA_STREAM."""

    def __init__(self, publisher: Publisher, responder: Responder, gyro: GyroCalibration,
                 sample_rate_hz: float) -> None:
        self.publisher = publisher
        self.responder = responder
        self.gyro = gyro
        self.sample_rate_hz = sample_rate_hz
        self.handlers = {"COMMAND_LONG": self.command, "COMMAND_INT": self.command,
                         "REQUEST_DATA_STREAM": self.request_data_stream}

    def _ack(self, request: Request, result: int) -> None:
        self.responder.reply(request, self.responder.mav.command_ack_encode(
            request.msg.command, result, 0, 0, *request.sender))

    def command(self, request: Request) -> None:
        msg = request.msg
        cmd = msg.command
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._set_message_interval(request)
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            self._request_message(request, _message_id(msg.param1))
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._request_message(request, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        elif cmd == mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            self._request_message(request, ProtocolVersionMessage.id)
        elif cmd == mavlink.MAV_CMD_PREFLIGHT_CALIBRATION:
            self._preflight_calibration(request)
        else:
            self._ack(request, mavlink.MAV_RESULT_UNSUPPORTED)

    @staticmethod
    def _message_name(msg_id: int | None) -> str | None:
        return next((name for name, i in MESSAGE_IDS.items() if i == msg_id), None)

    def _set_message_interval(self, request: Request) -> None:
        msg = request.msg
        name = self._message_name(_message_id(msg.param1))
        interval_us = msg.param2
        if name is None or not math.isfinite(interval_us) or (interval_us < 0 and interval_us != -1):
            self.responder.statustext(request, mavlink.MAV_SEVERITY_WARNING,
                                      f"message {msg.param1:g} is not sent by this IMU" if name is None
                                      else f"bad interval {interval_us}")
            self._ack(request, mavlink.MAV_RESULT_DENIED)
            return
        hz = None if interval_us == 0 else 0.0 if interval_us == -1 else min(1e6 / interval_us, self.sample_rate_hz)
        self.publisher.set_rate(request.endpoint, name, hz)
        peer_log.info("message rates set", "%s: %s at %s", request.endpoint.url, name,
                      "its default rate" if hz is None else f"{hz:g} Hz")
        self._ack(request, mavlink.MAV_RESULT_ACCEPTED)

    def request_data_stream(self, request: Request) -> None:
        msg = request.msg
        names = (PUBLISHED_STREAMS if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
                 else DATA_STREAMS.get(msg.req_stream_id, ()))
        for name in names:
            if msg.start_stop == 0:
                self.publisher.set_rate(request.endpoint, name, 0.0)
            elif msg.req_message_rate > 0:
                # a stream request starts the attitude quaternion only when asked by name
                if name != "ATTITUDE_QUATERNION" or self.publisher.defaults_hz[name] > 0:
                    self.publisher.set_rate(request.endpoint, name, float(msg.req_message_rate))

    def _request_message(self, request: Request, msg_id: int | None) -> None:
        reply: mavlink.MAVLink_message | None
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            reply = self.autopilot_version()
        elif msg_id == ProtocolVersionMessage.id:
            reply = ProtocolVersionMessage()
        else:
            name = self._message_name(msg_id)
            reply = self.publisher.build(name) if name else None
        if reply is None:
            self._ack(request, mavlink.MAV_RESULT_DENIED)
            return
        self._ack(request, mavlink.MAV_RESULT_ACCEPTED)
        self.responder.reply(request, reply)

    def autopilot_version(self) -> mavlink.MAVLink_message:
        parts = [int(p) if p.isdigit() else 0 for p in __version__.split("+")[0].split(".")[:3]]
        major, minor, patch = (parts + [0, 0, 0])[:3]
        version = (major << 24) | (minor << 16) | (patch << 8) | 0xFF   # 0xFF: a release
        return self.responder.mav.autopilot_version_encode(CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8,
                                                           [0] * 8, 0, 0, 0)

    def _preflight_calibration(self, request: Request) -> None:
        msg = request.msg
        if msg.get_type() == "COMMAND_LONG":
            others = (msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        else:
            others = (msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        if msg.param1 != 1 or any(others):
            self._ack(request, mavlink.MAV_RESULT_UNSUPPORTED)
            self.responder.statustext(request, mavlink.MAV_SEVERITY_INFO,
                                      "this IMU calibrates its gyro only (param1=1)")
            return
        self.gyro.start(request, lambda result: self._ack(request, result))


class QuietProtocols:
    """Missions and time sync: the short answers that keep a ground station from waiting."""

    def __init__(self, publisher: Publisher, responder: Responder) -> None:
        self.publisher = publisher
        self.responder = responder
        self.handlers = {"MISSION_REQUEST_LIST": self.mission_request_list, "TIMESYNC": self.timesync}

    def mission_request_list(self, request: Request) -> None:
        self.responder.reply(request, self.responder.mav.mission_count_encode(
            *request.sender, 0, getattr(request.msg, "mission_type", 0)))

    def timesync(self, request: Request) -> None:
        if request.msg.tc1 == 0:
            self.responder.reply(request, self.responder.mav.timesync_encode(self.publisher.time_us * 1000,
                                                                             request.msg.ts1))
