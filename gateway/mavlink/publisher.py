"""MAVLink 2 telemetry from samples: HEARTBEAT, SYS_STATUS, ATTITUDE, RAW_IMU, SCALED_IMU, HIGHRES_IMU.

Messages go out on the sample clock (every N-th sample), and their time
fields are the sample clock's, so a replay's output is the same every
time. Only messages that are due are encoded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from pymavlink.dialects.v20 import common as mavlink

from fusion.boards import STANDARD_GRAVITY_MS2
from fusion.estimators.base import Attitude
from gateway.framing import DecoderStats
from gateway.mavlink.endpoints import Endpoint

PUBLISHED = ("HEARTBEAT", "SYS_STATUS", "ATTITUDE", "RAW_IMU", "SCALED_IMU", "HIGHRES_IMU")
DEFAULT_RATES_HZ = {"HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "ATTITUDE": 50.0,
                    "RAW_IMU": 10.0, "SCALED_IMU": 10.0, "HIGHRES_IMU": 10.0}

_RAD = math.pi / 180.0
_SENSORS = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
_HIGHRES_ACCEL_GYRO_FIELDS = 0b111111  # xacc..zgyro updated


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


def _int16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


class Publisher:
    """Turns samples into MAVLink packets for every endpoint."""

    def __init__(self, identity: Identity, endpoints: Sequence[Endpoint], sample_rate_hz: float,
                 rates_hz: dict[str, float], decoder_stats: DecoderStats, epoch_us: int = 0) -> None:
        self.identity = identity
        self.endpoints = list(endpoints)
        self.stats = decoder_stats
        self.epoch_us = epoch_us
        self.mav = mavlink.MAVLink(None, srcSystem=identity.sysid, srcComponent=identity.compid)
        self.packets_sent = 0
        # samples between two sends of each message; 0 = off
        self.every = {name: (max(1, round(sample_rate_hz / hz)) if hz > 0 else 0)
                      for name, hz in rates_hz.items()}
        self._countdown = {name: 1 for name in self.every}
        self._last_frames = 0
        self._last_dropped = 0
        self._t_s = 0.0

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        packet = msg.pack(self.mav)
        time_us = self.epoch_us + int(round(self._t_s * 1e6))
        for endpoint in self.endpoints:
            endpoint.send(packet, time_us)
        self.packets_sent += 1

    def _due(self, name: str) -> bool:
        every = self.every.get(name, 0)
        if not every:
            return False
        left = self._countdown[name] - 1
        if left:
            self._countdown[name] = left
            return False
        self._countdown[name] = every
        return True

    def on_sample(self, t_s: float, counts: Sequence[int] | None, sample: Sequence[float],
                  attitude: Attitude) -> None:
        """One calibrated sample (body g, °/s) at IMU time ``t_s``; ``counts`` None for protocol 2."""
        self._t_s = t_s
        if self._due("HEARTBEAT"):
            self._heartbeat(healthy=True)
        if self._due("SYS_STATUS"):
            self._sys_status(healthy=True)
        if self._due("ATTITUDE"):
            self._send(self.mav.attitude_encode(int(t_s * 1000), *attitude))
        if self._due("RAW_IMU") and counts is not None:
            ax, ay, az, wx, wy, wz = counts
            self._send(self.mav.raw_imu_encode(int(t_s * 1e6), ax, ay, az, wx, wy, wz, 0, 0, 0))
        if self._due("SCALED_IMU"):
            ax, ay, az, wx, wy, wz = sample
            mrad = 1000.0 * _RAD
            self._send(self.mav.scaled_imu_encode(
                int(t_s * 1000), _int16(ax * 1000), _int16(ay * 1000), _int16(az * 1000),
                _int16(wx * mrad), _int16(wy * mrad), _int16(wz * mrad), 0, 0, 0))
        if self._due("HIGHRES_IMU"):
            ax, ay, az, wx, wy, wz = sample
            g = STANDARD_GRAVITY_MS2
            self._send(self.mav.highres_imu_encode(
                int(t_s * 1e6), ax * g, ay * g, az * g, wx * _RAD, wy * _RAD, wz * _RAD,
                0, 0, 0, 0, 0, 0, 0, _HIGHRES_ACCEL_GYRO_FIELDS))

    def on_idle(self, t_s: float) -> None:
        """No frames lately: heartbeat and status go on, reporting the sensors unhealthy."""
        self._t_s = t_s
        self._heartbeat(healthy=False)
        self._sys_status(healthy=False)

    def _heartbeat(self, healthy: bool) -> None:
        ident = self.identity
        state = mavlink.MAV_STATE_ACTIVE if healthy else mavlink.MAV_STATE_CRITICAL
        self._send(self.mav.heartbeat_encode(ident.mav_type, ident.autopilot, 0, 0, state))

    def _sys_status(self, healthy: bool) -> None:
        s = self.stats
        frames, dropped = s.frames - self._last_frames, s.dropped - self._last_dropped
        self._last_frames, self._last_dropped = s.frames, s.dropped
        drop_rate_cpct = int(10000 * dropped / (frames + dropped)) if frames + dropped else 0
        self._send(self.mav.sys_status_encode(
            _SENSORS, _SENSORS, _SENSORS if healthy else 0,
            0, 65535, -1, -1,                      # load, battery unknown
            drop_rate_cpct, min(s.errors, 65535),
            min(s.truncated, 65535), min(s.bad_escape, 65535),
            min(s.bad_length, 65535), min(s.variant_mismatch + s.bad_text, 65535)))
