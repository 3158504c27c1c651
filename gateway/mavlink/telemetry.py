"""The published messages' field values, from the latest sample, and the warning when channels rail.

Time fields are the sample clock's, so a replay's output is the same every time. Each builder gives
its message's values in the order its pymavlink ``*_encode`` takes them (``packets.PacketFormat``
frames them), or None where there is nothing to say.
"""

from __future__ import annotations

from typing import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from fusion.boards import STANDARD_GRAVITY_MS2
from fusion.estimators.base import Attitude
from fusion.frames import RAD_PER_DEG as _RAD
from fusion.quaternions import quaternion_from_euler
from fusion.saturation import ACCEL_MASK, GYRO_MASK, RailDetector
from fusion.vibration import VibrationMeter
from gateway.framing import DecoderStats
from gateway.mavlink.packer import Identity
from gateway.mavlink.schedule import PUBLISHED

MESSAGE_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in PUBLISHED}

_GYRO, _ACCEL = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
_SENSORS = _GYRO | _ACCEL
# health of what is not here reads "no error", as ArduPilot reports it: a ground station that watches a
# subsystem's health bit (MAVProxy's fence module says "fence breach" when GEOFENCE's clears) must not
# take an absent subsystem for a failing one. Bit 31 is not a sensor: it says the extended fields are used.
_ALL_SUBSYSTEMS = sum(bit for bit in mavlink.enums["MAV_SYS_STATUS_SENSOR"]
                      if bit < mavlink.MAV_SYS_STATUS_EXTENSION_USED)
_UNKNOWN_VOLTAGE_MV = 65535   # UINT16_MAX: "voltage not sent" (common.xml); current and remaining take -1
_HIGHRES_ACCEL_GYRO_FIELDS = 0b111111  # xacc..zgyro updated
_NEVER = float("inf")


def _int16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


class Telemetry:
    """The latest sample and the gateway's health, as the fields of each published message."""

    def __init__(self, identity: Identity, decoder_stats: DecoderStats, sample_rate_hz: float,
                 epoch_us: int = 0) -> None:
        self.identity = identity
        self.stats = decoder_stats
        self.epoch_us = epoch_us
        self.vibration = VibrationMeter(sample_rate_hz)
        self.rails: RailDetector | None = None
        self._rail_base = [0] * 6          # clip counts of the detectors a new calibration replaced
        self._episodes_base = 0
        self._status_clips = [0] * 6       # clip counts at the last SYS_STATUS
        self._announced_episodes = 0
        self._announced_t_s = -_NEVER
        self.healthy = False
        self.t_s = 0.0
        self._counts: Sequence[int] | None = None
        self._sample: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._attitude = Attitude(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._last_frames = 0
        self._last_dropped = 0
        self.fields: dict[str, Callable[[], tuple | None]] = {
            "HEARTBEAT": self._heartbeat, "SYS_STATUS": self._sys_status, "SYSTEM_TIME": self._system_time,
            "ATTITUDE": self._attitude_fields, "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "RAW_IMU": self._raw_imu, "SCALED_IMU": self._scaled_imu, "HIGHRES_IMU": self._highres_imu,
            "VIBRATION": self._vibration,
        }

    def on_sample(self, t_s: float, counts: Sequence[int] | None, sample: Sequence[float],
                  attitude: Attitude) -> None:
        self.t_s, self._counts, self._sample, self._attitude = t_s, counts, sample, attitude
        self.vibration.add(sample)
        self.healthy = True

    def on_idle(self, t_s: float) -> None:
        self.t_s = t_s
        self.healthy = False

    @property
    def time_us(self) -> int:
        """The sample clock as a Unix time (µs), for tlog stamps and SYSTEM_TIME."""
        return self.epoch_us + int(round(self.t_s * 1e6))

    @property
    def time_boot_ms(self) -> int:
        return int(self.t_s * 1000)

    # -- rails --------------------------------------------------------------------------------------

    def set_rails(self, rails: RailDetector) -> None:
        """The railed-channel detector the pipeline feeds (a new one with each calibration): counters
        go on from where the previous one stopped."""
        if self.rails is not None and self.rails is not rails:
            self._rail_base = self.clip_counts()
            self._episodes_base = self.rail_episodes()
        self.rails = rails

    def clip_counts(self) -> list[int]:
        """Railed samples per body channel since start (accel x, y, z, gyro x, y, z)."""
        counts = self.rails.clip_counts if self.rails is not None else [0] * 6
        return [base + c for base, c in zip(self._rail_base, counts, strict=True)]

    def rail_episodes(self) -> int:
        return self._episodes_base + (self.rails.episodes if self.rails is not None else 0)

    def rail_warning(self) -> str | None:
        """A STATUSTEXT's text when channels railed: once per episode, at most one a second (a rotor that
        rails the accelerometer a hundred times a second gets one line a second, with the count)."""
        if self.rails is None or self.rail_episodes() == self._announced_episodes \
                or self.t_s - self._announced_t_s < 1.0:
            return None
        episodes = self.rail_episodes()
        new = episodes - self._announced_episodes
        self._announced_episodes, self._announced_t_s = episodes, self.t_s
        mask = self.rails.mask
        names = [f"{'accel' if axis < 3 else 'gyro'} {'xyz'[axis % 3]}" for axis in range(6) if mask >> axis & 1]
        return f"IMU railed{': ' + ', '.join(names) if names else ''} ({new} new, {episodes} episodes)"

    def railed_since_status(self) -> int:
        """The SYS_STATUS sensor bits railed at some frame since the last SYS_STATUS."""
        clips = self.clip_counts()
        railed = 0
        for axis, (now, before) in enumerate(zip(clips, self._status_clips, strict=True)):
            if now != before or (self.rails is not None and self.rails.mask >> axis & 1):
                railed |= _ACCEL if 1 << axis & ACCEL_MASK else _GYRO if 1 << axis & GYRO_MASK else 0
        self._status_clips = clips
        return railed

    # -- the nine messages --------------------------------------------------------------------------

    def _heartbeat(self) -> tuple:
        ident = self.identity
        state = mavlink.MAV_STATE_ACTIVE if self.healthy else mavlink.MAV_STATE_CRITICAL
        # base_mode 0: no custom mode, nothing armable; a ground station shows "Mode(0x00000000)"
        return ident.mav_type, ident.autopilot, 0, 0, state

    def _sys_status(self) -> tuple:
        s = self.stats
        frames, dropped = s.frames - self._last_frames, s.dropped - self._last_dropped
        self._last_frames, self._last_dropped = s.frames, s.dropped
        drop_rate_cpct = int(10000 * dropped / (frames + dropped)) if frames + dropped else 0
        railed = self.railed_since_status()
        failing = railed if self.healthy else _SENSORS
        return (_SENSORS, _SENSORS, _ALL_SUBSYSTEMS & ~failing,
                0, _UNKNOWN_VOLTAGE_MV, -1, -1,        # load, battery unknown
                drop_rate_cpct, min(s.errors, 65535),
                min(s.truncated, 65535), min(s.bad_escape, 65535),
                min(s.bad_length, 65535), min(s.variant_mismatch + s.bad_text, 65535))

    def _system_time(self) -> tuple:
        return self.time_us, self.time_boot_ms

    def _attitude_fields(self) -> tuple:
        return (self.time_boot_ms, *self._attitude)

    def _attitude_quaternion(self) -> tuple:
        a = self._attitude
        w, x, y, z = quaternion_from_euler(a.roll_rad, a.pitch_rad, a.yaw_rad)
        return self.time_boot_ms, w, x, y, z, a.rollspeed_rads, a.pitchspeed_rads, a.yawspeed_rads

    def _raw_imu(self) -> tuple | None:
        if self._counts is None:
            return None
        ax, ay, az, wx, wy, wz = self._counts
        return int(self.t_s * 1e6), ax, ay, az, wx, wy, wz, 0, 0, 0

    def _scaled_imu(self) -> tuple:
        ax, ay, az, wx, wy, wz = self._sample
        mrad = 1000.0 * _RAD
        return (self.time_boot_ms, _int16(ax * 1000), _int16(ay * 1000), _int16(az * 1000),
                _int16(wx * mrad), _int16(wy * mrad), _int16(wz * mrad), 0, 0, 0)

    def _highres_imu(self) -> tuple:
        ax, ay, az, wx, wy, wz = self._sample
        g = STANDARD_GRAVITY_MS2
        return (int(self.t_s * 1e6), ax * g, ay * g, az * g, wx * _RAD, wy * _RAD, wz * _RAD,
                0, 0, 0, 0, 0, 0, 0, _HIGHRES_ACCEL_GYRO_FIELDS)

    def _vibration(self) -> tuple:
        x, y, z = self.vibration.levels_ms2()
        clips = self.clip_counts()
        return (int(self.t_s * 1e6), x, y, z, *clips[:3])
