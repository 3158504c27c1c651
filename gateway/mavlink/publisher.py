"""MAVLink 2 telemetry from samples, with message rates of their own on every link.

Messages go out on the sample clock (every N-th sample), and their time
fields are the sample clock's, so a replay's output is the same every
time. A message is built once per sample it is due on, whatever the
number of links due, and only when some link is due.

Sequence numbers: each link has its own pymavlink packer, so each link's
packets count 0, 1, 2 … with no gap, whatever the other links get (MAVLink
2 only asks that a component's sequence grows per packet; one sequence
shared by all links would show a link at 10 Hz a gap at every packet a
50 Hz link got in between, and ground stations read gaps as radio loss).
The price is one pack per due link instead of one per message. A reply to
one client of a udpin/tcpin link takes that link's next number, so another
client of the same link sees a gap there (one sequence per client would
mean one pack per client for every telemetry packet).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Hashable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from fusion.boards import STANDARD_GRAVITY_MS2
from fusion.estimators.base import Attitude
from fusion.frames import RAD_PER_DEG as _RAD
from fusion.quaternions import quaternion_from_euler
from fusion.saturation import ACCEL_MASK, GYRO_MASK, RailDetector
from fusion.vibration import VibrationMeter
from gateway.framing import DecoderStats
from gateway.mavlink.endpoints import Endpoint
from gateway.mavlink.packets import PacketFormat

DEFAULT_RATES_HZ = {"HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "SYSTEM_TIME": 1.0, "ATTITUDE": 50.0,
                    "ATTITUDE_QUATERNION": 0.0, "RAW_IMU": 10.0, "SCALED_IMU": 10.0, "HIGHRES_IMU": 10.0,
                    "VIBRATION": 2.0}
PUBLISHED = tuple(DEFAULT_RATES_HZ)
MESSAGE_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in PUBLISHED}
FORMATS = {name: PacketFormat(name) for name in PUBLISHED}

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


class LinkRates:
    """One endpoint's message rates: defaults, then what its ground station asked for."""

    def __init__(self, endpoint: Endpoint, defaults_hz: dict[str, float], sample_rate_hz: float,
                 packer: mavlink.MAVLink) -> None:
        self.endpoint = endpoint
        self.mav = packer        # this link's sequence (and signing stream)
        self.defaults_hz = defaults_hz
        self.sample_rate_hz = sample_rate_hz
        self.rates_hz = dict(defaults_hz)
        # samples between two sends; fractional, so 50 Hz from 510 Hz is 50 Hz, not 51
        self.every: dict[str, float] = {}
        self.next_index: dict[str, float] = {}
        for name in defaults_hz:
            self.set(name, None, 0)

    def set(self, name: str, hz: float | None, now_index: int) -> None:
        """``hz`` None restores the default; 0 stops the message."""
        hz = self.defaults_hz[name] if hz is None else hz
        self.rates_hz[name] = hz
        if hz > 0:
            self.every[name] = max(1.0, self.sample_rate_hz / hz)
            self.next_index[name] = now_index
        else:
            self.every[name] = 0.0
            self.next_index[name] = _NEVER


class Publisher:
    """Turns samples into MAVLink packets, each link at its own rates."""

    def __init__(self, identity: Identity, endpoints: Sequence[Endpoint], sample_rate_hz: float,
                 rates_hz: dict[str, float], decoder_stats: DecoderStats, epoch_us: int = 0) -> None:
        self.identity = identity
        self.stats = decoder_stats
        self.epoch_us = epoch_us
        self.sample_rate_hz = sample_rate_hz
        self.defaults_hz = {**DEFAULT_RATES_HZ, **rates_hz}
        # builds the other messages (STATUSTEXT, replies); packing is per link, in each LinkRates' packer
        self.mav = self._packer()
        self.links = [LinkRates(e, self.defaults_hz, sample_rate_hz, self._packer()) for e in endpoints]
        self._link_of = {id(link.endpoint): link for link in self.links}
        self.vibration = VibrationMeter(sample_rate_hz)
        self.rails: RailDetector | None = None
        self._rail_base = [0] * 6          # clip counts of the detectors a new calibration replaced
        self._episodes_base = 0
        self._status_clips = [0] * 6       # clip counts at the last SYS_STATUS
        self._announced_episodes = 0
        self._announced_t_s = -_NEVER
        self.packets_sent = 0
        self.healthy = False
        self._index = -1
        self._next_due = 0.0
        self._t_s = 0.0
        self._counts: Sequence[int] | None = None
        self._sample: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._attitude = Attitude(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._last_frames = 0
        self._last_dropped = 0
        # each message's field values from the latest sample, in its *_encode order (None: nothing to say)
        self._fields: dict[str, Callable[[], tuple | None]] = {
            "HEARTBEAT": self._heartbeat, "SYS_STATUS": self._sys_status, "SYSTEM_TIME": self._system_time,
            "ATTITUDE": self._attitude_fields, "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "RAW_IMU": self._raw_imu, "SCALED_IMU": self._scaled_imu, "HIGHRES_IMU": self._highres_imu,
            "VIBRATION": self._vibration,
        }

    def _packer(self) -> mavlink.MAVLink:
        return mavlink.MAVLink(None, srcSystem=self.identity.sysid, srcComponent=self.identity.compid)

    def sign(self, key: bytes, timestamp: int) -> None:
        """Sign every packet from now on; each link is its own signing stream (its link id)."""
        for link_id, packer in enumerate([self.mav] + [link.mav for link in self.links]):
            packer.signing.secret_key = key
            packer.signing.sign_outgoing = True
            packer.signing.link_id = link_id & 0xFF
            packer.signing.timestamp = timestamp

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

    @property
    def time_us(self) -> int:
        """The sample clock as a Unix time (µs), for tlog stamps and SYSTEM_TIME."""
        return self.epoch_us + int(round(self._t_s * 1e6))

    @property
    def time_boot_ms(self) -> int:
        return int(self._t_s * 1000)

    def link_for(self, endpoint: Endpoint) -> LinkRates:
        return next(link for link in self.links if link.endpoint is endpoint)

    def set_rate(self, endpoint: Endpoint, name: str, hz: float | None) -> None:
        self.link_for(endpoint).set(name, hz, self._index + 1)
        self._next_due = min(self._next_due, self._index + 1)

    def set_default_rate(self, name: str, hz: float) -> None:
        """A new rate for ``name`` on every link, replacing what links asked for."""
        self.defaults_hz[name] = hz
        for link in self.links:
            link.set(name, None, self._index + 1)
        self._next_due = min(self._next_due, self._index + 1)

    def _packer_of(self, endpoint: Endpoint) -> mavlink.MAVLink:
        link = self._link_of.get(id(endpoint))
        return link.mav if link is not None else self.mav

    def _pack(self, msg: mavlink.MAVLink_message, endpoint: Endpoint) -> bytes:
        packer = self._packer_of(endpoint)
        packet = msg.pack(packer)
        packer.seq = (packer.seq + 1) & 0xFF     # MAVLink.send() would; pack() alone does not
        return packet

    def send(self, msg: mavlink.MAVLink_message, endpoints: Sequence[Endpoint] | None = None) -> None:
        """Send to ``endpoints`` (all when None), packed with each link's sequence."""
        time_us = self.time_us
        for endpoint in endpoints if endpoints is not None else [link.endpoint for link in self.links]:
            endpoint.send(self._pack(msg, endpoint), time_us)
        self.packets_sent += 1

    def _send_fields(self, name: str, values: tuple, endpoints: Sequence[Endpoint]) -> None:
        """A published message from its field values (the telemetry path: gateway/mavlink/packets.py)."""
        packet_format, time_us = FORMATS[name], self.time_us
        for endpoint in endpoints:
            packer = self._packer_of(endpoint)
            endpoint.send(packet_format.pack(values, packer), time_us)
            packer.seq = (packer.seq + 1) & 0xFF
        self.packets_sent += 1

    def send_to(self, msg: mavlink.MAVLink_message, endpoint: Endpoint, client: Hashable) -> None:
        """A reply for the one client of ``endpoint`` that asked (on udpin/tcpin; the target elsewhere)."""
        endpoint.send_to(self._pack(msg, endpoint), self.time_us, client)
        self.packets_sent += 1

    def build(self, name: str) -> mavlink.MAVLink_message | None:
        """The message ``name`` from the latest sample (None where there is nothing to say)."""
        values = self._fields[name]()
        return FORMATS[name].message(values) if values is not None else None

    def on_sample(self, t_s: float, counts: Sequence[int] | None, sample: Sequence[float],
                  attitude: Attitude) -> None:
        """One calibrated sample (body g, °/s) at IMU time ``t_s``; ``counts`` None for protocol 2."""
        self._index += 1
        self._t_s, self._counts, self._sample, self._attitude = t_s, counts, sample, attitude
        self.vibration.add(sample)
        self.healthy = True
        if self._index < self._next_due:
            return
        self._send_due(self._index)

    def _send_due(self, index: int) -> None:
        next_due = _NEVER
        for name in PUBLISHED:
            due = []
            for link in self.links:
                at = link.next_index[name]
                if at <= index:
                    due.append(link.endpoint)
                    # from the schedule, not from now, so the mean rate is exact
                    at = link.next_index[name] = max(at + link.every[name], index + 0.5)
                next_due = min(next_due, at)
            if due:
                values = self._fields[name]()
                if values is not None:
                    self._send_fields(name, values, due)
        self._next_due = next_due
        if self.rails is not None and self.rail_episodes() != self._announced_episodes:
            self._announce_rails()

    def _announce_rails(self) -> None:
        """A STATUSTEXT when channels rail: once per episode, at most one a second (a rotor that rails the
        accelerometer a hundred times a second gets one line a second, with the count)."""
        if self._t_s - self._announced_t_s < 1.0:
            return
        episodes = self.rail_episodes()
        new = episodes - self._announced_episodes
        self._announced_episodes, self._announced_t_s = episodes, self._t_s
        mask = self.rails.mask if self.rails is not None else 0
        names = [f"{'accel' if axis < 3 else 'gyro'} {'xyz'[axis % 3]}" for axis in range(6) if mask >> axis & 1]
        text = f"IMU railed{': ' + ', '.join(names) if names else ''} ({new} new, {episodes} episodes)"
        self.send(self.mav.statustext_encode(mavlink.MAV_SEVERITY_WARNING, text.encode()[:50]))

    def samples_until_due(self) -> float:
        """Samples until the next one a message goes out on (inf: none): the live loop need not wake before."""
        return self._next_due - self._index

    def on_idle(self, t_s: float) -> None:
        """No frames lately: heartbeat and status go on, reporting the sensors unhealthy."""
        self._t_s = t_s
        self.healthy = False
        for name in ("HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME"):
            due = [link.endpoint for link in self.links if link.every[name]]
            if due:
                values = self._fields[name]()
                if values is not None:
                    self._send_fields(name, values, due)

    def _heartbeat(self) -> tuple:
        ident = self.identity
        state = mavlink.MAV_STATE_ACTIVE if self.healthy else mavlink.MAV_STATE_CRITICAL
        # base_mode 0: no custom mode, nothing armable; a ground station shows "Mode(0x00000000)"
        return ident.mav_type, ident.autopilot, 0, 0, state

    def railed_since_status(self) -> int:
        """The SYS_STATUS sensor bits railed at some frame since the last SYS_STATUS."""
        clips = self.clip_counts()
        railed = 0
        for axis, (now, before) in enumerate(zip(clips, self._status_clips, strict=True)):
            if now != before or (self.rails is not None and self.rails.mask >> axis & 1):
                railed |= _ACCEL if 1 << axis & ACCEL_MASK else _GYRO if 1 << axis & GYRO_MASK else 0
        self._status_clips = clips
        return railed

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
        return int(self._t_s * 1e6), ax, ay, az, wx, wy, wz, 0, 0, 0

    def _scaled_imu(self) -> tuple:
        ax, ay, az, wx, wy, wz = self._sample
        mrad = 1000.0 * _RAD
        return (self.time_boot_ms, _int16(ax * 1000), _int16(ay * 1000), _int16(az * 1000),
                _int16(wx * mrad), _int16(wy * mrad), _int16(wz * mrad), 0, 0, 0)

    def _highres_imu(self) -> tuple:
        ax, ay, az, wx, wy, wz = self._sample
        g = STANDARD_GRAVITY_MS2
        return (int(self._t_s * 1e6), ax * g, ay * g, az * g, wx * _RAD, wy * _RAD, wz * _RAD,
                0, 0, 0, 0, 0, 0, 0, _HIGHRES_ACCEL_GYRO_FIELDS)

    def _vibration(self) -> tuple:
        x, y, z = self.vibration.levels_ms2()
        clips = self.clip_counts()
        return (int(self._t_s * 1e6), x, y, z, *clips[:3])
