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
from gateway.mavlink.accel_calibration import (
    ACCELCAL_VEHICLE_POS_FAILED,
    MAV_CMD_ACCELCAL_VEHICLE_POS,
    AccelCalibration,
    LevelCalibration,
)
from gateway.mavlink.component_metadata import GENERAL_PATH, ComponentMetadata, ComponentMetadataMessage, uri
from gateway.mavlink.gyro_calibration import GyroCalibration
from gateway.mavlink.publisher import Publisher
from gateway.mavlink.responder import Request, Responder
from gateway.mavlink.telemetry import MESSAGE_IDS
from gateway.peerlog import peer_log

log = logging.getLogger("imu-gateway")

# what AUTOPILOT_VERSION advertises: parameters are REAL32 holding their numbers (see param_wire.to_wire),
# which a client that casts reads right
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)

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
                 level: LevelCalibration, accel: AccelCalibration, sample_rate_hz: float,
                 metadata: ComponentMetadata) -> None:
        self.publisher = publisher
        self.metadata = metadata
        self.responder = responder
        self.gyro, self.level, self.accel = gyro, level, accel
        self.sample_rate_hz = sample_rate_hz
        self.handlers = {"COMMAND_LONG": self.command, "COMMAND_INT": self.command,
                         "REQUEST_DATA_STREAM": self.request_data_stream, "COMMAND_ACK": self.command_ack}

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
        elif cmd == MAV_CMD_ACCELCAL_VEHICLE_POS:
            # a newer ground station's answer to "Place vehicle …"; FAILED (16777216) cancels
            running = self.accel.running
            if msg.param1 == ACCELCAL_VEHICLE_POS_FAILED:
                self.accel.cancel()
            elif msg.param1 in range(1, 7):
                self.accel.answer(int(msg.param1))
            self._ack(request, mavlink.MAV_RESULT_ACCEPTED if running else mavlink.MAV_RESULT_DENIED)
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
        self._set_rates(request, {name: hz})
        self._ack(request, mavlink.MAV_RESULT_ACCEPTED)

    def request_data_stream(self, request: Request) -> None:
        msg = request.msg
        names = (PUBLISHED_STREAMS if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
                 else DATA_STREAMS.get(msg.req_stream_id, ()))
        rates: dict[str, float | None] = {}
        for name in names:
            if msg.start_stop == 0:
                rates[name] = 0.0
            elif msg.req_message_rate > 0:
                # a stream request starts the attitude quaternion only when asked by name
                if name != "ATTITUDE_QUATERNION" or self.publisher.defaults_hz[name] > 0:
                    rates[name] = float(msg.req_message_rate)
        self._set_rates(request, rates)

    def _set_rates(self, request: Request, rates: dict[str, float | None]) -> None:
        """Apply a ground station's rates to its link; one log line says what changed (nothing when a
        request repeats, as MAVProxy's every few seconds)."""
        link = self.publisher.link_for(request.endpoint)
        before = dict(link.rates_hz)
        for name, hz in rates.items():
            self.publisher.set_rate(request.endpoint, name, hz)
        changed = [f"{name} {before[name]:g} → {link.rates_hz[name]:g} Hz" for name in rates
                   if link.rates_hz[name] != before[name]]
        if changed:
            peer_log.info("message rates set", "%s: %s from %d:%d changes this link's rates: %s", request.endpoint.url,
                     request.msg.get_type() if request.msg.get_type() == "REQUEST_DATA_STREAM"
                     else "SET_MESSAGE_INTERVAL", *request.sender, ", ".join(changed))

    def _request_message(self, request: Request, msg_id: int | None) -> None:
        reply: mavlink.MAVLink_message | None
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            reply = self.autopilot_version()
        elif msg_id == ProtocolVersionMessage.id:
            reply = ProtocolVersionMessage()
        elif msg_id == ComponentMetadataMessage.id:
            reply = ComponentMetadataMessage(self.publisher.time_boot_ms, self.metadata.general_crc,
                                             uri(GENERAL_PATH))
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
        accel_kind = others[3]            # param5: 1 accelerometer, 2 level horizon
        if msg.param1 == 0 and not any(others):
            # all zero: stop what runs (QGroundControl's cancel)
            self._ack(request, mavlink.MAV_RESULT_ACCEPTED if self.accel.running else mavlink.MAV_RESULT_DENIED)
            self.accel.cancel()
            return
        if not ((msg.param1 == 1 and not any(others)) or
                (msg.param1 == 0 and accel_kind in (1, 2) and not any(others[:3] + others[4:]))):
            self._ack(request, mavlink.MAV_RESULT_UNSUPPORTED)
            self.responder.statustext(request, mavlink.MAV_SEVERITY_INFO,
                                      "supported: gyro p1=1, accel p5=1, level p5=2")
            return
        if self.gyro.running or self.level.running or self.accel.running:
            self._ack(request, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
            self.responder.statustext(request, mavlink.MAV_SEVERITY_WARNING, "a calibration is running")
            return
        self._ack(request, mavlink.MAV_RESULT_IN_PROGRESS)
        (self.gyro if msg.param1 == 1 else self.accel if accel_kind == 1 else self.level).start(request)

    def command_ack(self, request: Request) -> None:
        """MAVProxy's answer to "Place vehicle …": COMMAND_ACK with command = the position, result 1."""
        msg = request.msg
        if self.accel.running and msg.result == 1 and 1 <= msg.command <= 6:
            self.accel.answer(msg.command)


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
