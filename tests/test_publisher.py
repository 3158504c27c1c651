"""The publisher on its own: what each message carries, and rates kept on the sample clock."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fusion.estimators.base import Attitude
from gateway.framing import DecoderStats
from gateway.mavlink.packer import Identity
from gateway.mavlink.publisher import Publisher
from gateway.mavlink.schedule import DEFAULT_RATES_HZ


class Collect:
    """An endpoint that keeps what it is sent, parsed by pymavlink."""

    url = "test:"
    send_errors = 0
    signed_listeners_only = False

    def __init__(self) -> None:
        self.parser = mavlink2.MAVLink(None)
        self.messages: list = []

    def send(self, packet: bytes, time_us: int) -> None:
        self.messages += self.parser.parse_buffer(packet) or []

    def send_to(self, packet: bytes, time_us: int, client) -> None:
        self.send(packet, time_us)

    def poll(self) -> list:
        return []

    def trust(self, client) -> None:
        pass

    def close(self) -> None:
        pass

    def of(self, name: str) -> list:
        return [m for m in self.messages if m.get_type() == name]


def run(seconds: float, rates: dict[str, float], links: int = 1):
    ends = [Collect() for _ in range(links)]
    pub = Publisher(Identity.for_component("vehicle", 1), ends, 510.0, {**DEFAULT_RATES_HZ, **rates}, DecoderStats())
    att = Attitude(math.radians(20), math.radians(-35), math.radians(120), 0.1, 0.2, 0.3)
    for i in range(int(seconds * 510)):
        pub.on_sample(i / 510, (100, 200, 300, 400, 500, 600), (0.1, -0.2, -0.97, 10.0, -20.0, 30.0), att)
    return pub, ends, att


def test_rates_are_exact_on_average_from_510_hz():
    _, (end,), _ = run(10.0, {})
    assert len(end.of("ATTITUDE")) == 500
    assert len(end.of("RAW_IMU")) == len(end.of("SCALED_IMU")) == len(end.of("HIGHRES_IMU")) == 100
    assert len(end.of("HEARTBEAT")) == len(end.of("SYS_STATUS")) == len(end.of("SYSTEM_TIME")) == 10
    assert end.of("ATTITUDE_QUATERNION") == []          # off unless asked: QGC would stop reading ATTITUDE


def test_attitude_quaternion_when_asked_is_the_same_attitude():
    _, (end,), att = run(1.0, {"ATTITUDE_QUATERNION": 10})
    q = end.of("ATTITUDE_QUATERNION")[0]
    w, x, y, z = q.q1, q.q2, q.q3, q.q4
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(2 * (w * y - z * x))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert (roll, pitch, yaw) == pytest.approx((att.roll_rad, att.pitch_rad, att.yaw_rad), abs=1e-6)


def test_imu_messages_carry_counts_and_calibrated_units():
    _, (end,), _ = run(0.5, {})
    raw, scaled, highres = end.of("RAW_IMU")[0], end.of("SCALED_IMU")[0], end.of("HIGHRES_IMU")[0]
    assert (raw.xacc, raw.zgyro, raw.xmag, raw.id) == (100, 600, 0, 0)
    assert (scaled.xacc, scaled.zacc) == (100, -970)                          # mG
    assert scaled.ygyro == round(math.radians(-20.0) * 1000)                  # mrad/s
    assert highres.zacc == pytest.approx(-0.97 * 9.80665, rel=1e-6)          # m/s²
    assert highres.fields_updated == 0b111111


def test_a_link_rate_changes_only_that_link():
    pub, (slow, fast), _ = run(0.0, {}, links=2)
    pub.set_rate(slow, "ATTITUDE", 10.0)
    for i in range(5100):
        pub.on_sample(i / 510, None, (0, 0, -1, 0, 0, 0), Attitude(0, 0, 0, 0, 0, 0))
    assert len(slow.of("ATTITUDE")) == 100 and len(fast.of("ATTITUDE")) == 500
    assert slow.of("RAW_IMU") == []      # protocol 2: no counts, no RAW_IMU


IMU_BITS = mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL


def test_idle_heartbeat_reports_the_sensors_unhealthy():
    pub, (end,), _ = run(1.0, {})
    assert end.of("SYS_STATUS")[-1].onboard_control_sensors_health & IMU_BITS == IMU_BITS
    pub.on_idle(2.0)
    assert end.of("SYS_STATUS")[-1].onboard_control_sensors_health & IMU_BITS == 0
    assert end.of("HEARTBEAT")[-1].system_status == mavlink2.MAV_STATE_CRITICAL


def test_sys_status_has_no_fence_to_breach_and_no_battery():
    """MAVProxy's fence module says "fence breach" when GEOFENCE's health bit is clear; the battery is unknown."""
    _, (end,), _ = run(1.0, {})
    status = end.of("SYS_STATUS")[-1]
    fence = mavlink2.MAV_SYS_STATUS_GEOFENCE
    assert status.onboard_control_sensors_present == IMU_BITS
    assert status.onboard_control_sensors_health & fence == fence
    assert status.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_EXTENSION_USED == 0
    assert (status.voltage_battery, status.current_battery, status.battery_remaining) == (65535, -1, -1)
    heartbeat = end.of("HEARTBEAT")[-1]
    assert heartbeat.base_mode == 0 and heartbeat.custom_mode == 0   # no modes to list, nothing to arm


def test_every_link_counts_its_own_sequence_without_gaps():
    """A link at 10 Hz beside one at 50 Hz still sees 0, 1, 2 …: ground stations read a gap as a lost packet."""
    pub, (slow, fast), _ = run(0.0, {}, links=2)
    pub.set_rate(slow, "ATTITUDE", 10.0)
    for i in range(3 * 510):
        pub.on_sample(i / 510, None, (0, 0, -1, 0, 0, 0), Attitude(0, 0, 0, 0, 0, 0))
    pub.packers.send_to(pub.packers.mav.statustext_encode(6, b"a reply"), slow, None)   # the responder's way
    for end in (slow, fast):
        seqs = [m.get_seq() for m in end.messages]
        assert len(seqs) > 100
        assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False)), seqs[:20]


def test_vibration_is_the_high_passed_accelerometer_rms_at_its_rate():
    """A 40 Hz, 0.1 g shake on x gives 0.1 g / √2 in m/s² on x, nothing on y; flight-slow tilt on z is not vibration."""
    ends = [Collect()]
    pub = Publisher(Identity.for_component("vehicle", 1), ends, 510.0, DEFAULT_RATES_HZ, DecoderStats())
    for i in range(5 * 510):
        t = i / 510
        pub.on_sample(t, None, (0.1 * math.sin(2 * math.pi * 40 * t), 0.0, -1 + 0.02 * math.sin(2 * math.pi * 0.5 * t),
                                0, 0, 0), Attitude(0, 0, 0, 0, 0, 0))
    vib = ends[0].of("VIBRATION")
    assert len(vib) == 10                                   # 2 Hz by default
    last = vib[-1]
    assert last.vibration_x == pytest.approx(0.1 * 9.80665 / math.sqrt(2), rel=0.02)
    assert last.vibration_y == 0 and last.vibration_z < 0.01
    assert (last.clipping_0, last.clipping_1, last.clipping_2) == (0, 0, 0)


def test_railed_accelerometer_shows_in_vibration_sys_status_and_one_statustext_per_episode():
    from fusion.boards import load_board
    from gateway.config import load_config
    from gateway.framing import RawFrame
    from gateway.pipeline import build_pipeline

    end = Collect()
    pipeline = build_pipeline(load_config(None, {}), load_board("ts2").calibration("4g"), [end])
    level = (2048, 2048, 2048 - 400, 2048, 2048, 2048)
    railed = (4095,) + level[1:]                    # accelerometer x at the ADC's end
    frames = [RawFrame(level, i % 256) for i in range(600)]
    frames += [RawFrame(railed, i % 256) for i in range(600, 610)]           # one episode, 10 samples
    frames += [RawFrame(level, i % 256) for i in range(610, 4 * 510)]
    for start in range(0, len(frames), 10):
        pipeline.feed_frames(frames[start:start + 10])
    vib = end.of("VIBRATION")[-1]
    assert (vib.clipping_0, vib.clipping_1, vib.clipping_2) == (10, 0, 0)
    statuses = end.of("SYS_STATUS")
    accel = mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    assert [s.onboard_control_sensors_health & accel == 0 for s in statuses] == [False, False, True, False]
    texts = [m.text for m in end.of("STATUSTEXT")]
    assert len(texts) == 1 and "railed" in texts[0] and "1 episodes" in texts[0]
