"""The telemetry's own MAVLink 2 framing, byte for byte against pymavlink's packing (the reference)."""

from __future__ import annotations

import random

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fusion.estimators.base import Attitude
from gateway.framing import DecoderStats
from gateway.mavlink.packer import FORMATS, Identity
from gateway.mavlink.packets import PacketFormat
from gateway.mavlink.publisher import Publisher
from gateway.mavlink.schedule import PUBLISHED

# field values as the publisher gives them, in encode order; the trailing ones left out take encode's defaults
SAMPLES: dict[str, tuple] = {
    "HEARTBEAT": (mavlink.MAV_TYPE_HELICOPTER, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, mavlink.MAV_STATE_ACTIVE),
    "SYS_STATUS": (0x23, 0x23, 0x7FFFFFDC, 0, 65535, -1, -1, 37, 2, 1, 0, 3, 0),
    "SYSTEM_TIME": (1_765_000_000_123_456, 81_234),
    "ATTITUDE": (81_234, 0.12, -0.5, 3.1, 0.01, -0.2, 1.5),
    "ATTITUDE_QUATERNION": (81_234, 0.9, 0.1, -0.3, 0.2, 0.01, -0.2, 1.5),
    "RAW_IMU": (81_234_567, 2048, 100, 4095, 0, 1234, 2047, 0, 0, 0),
    "SCALED_IMU": (81_234, -1000, 12, 32767, -32768, 0, 5, 0, 0, 0),
    "HIGHRES_IMU": (81_234_567, 0.1, -9.8, 0.0, 0.01, 0.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0b111111),
    "VIBRATION": (81_234_567, 0.2, 0.0, 1.5, 0, 3, 70_000),
}


def reference(name: str, values: tuple, mav: mavlink.MAVLink) -> bytes:
    """pymavlink's packet for these values, through its own encode and pack."""
    return getattr(mav, f"{name.lower()}_encode")(*values).pack(mav)


def packers(sysid: int = 1, compid: int = 1, seq: int = 0, key: bytes | None = None) -> tuple:
    """Two packers in the same state (signing advances its timestamp on each packet)."""
    pair = []
    for _ in range(2):
        mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        mav.seq = seq
        if key is not None:
            mav.signing.secret_key, mav.signing.sign_outgoing = key, True
            mav.signing.link_id, mav.signing.timestamp = 3, 123_456_789
        pair.append(mav)
    return tuple(pair)


def test_every_published_message_has_a_sample():
    assert set(SAMPLES) == set(PUBLISHED)


@pytest.mark.parametrize("name", PUBLISHED)
@pytest.mark.parametrize("sysid, compid, seq", [(1, 1, 0), (255, 200, 255), (42, 1, 17)])
def test_packets_match_pymavlink(name, sysid, compid, seq):
    ours, ref = packers(sysid, compid, seq)
    packet = FORMATS[name].pack(SAMPLES[name], ours)
    assert packet == reference(name, SAMPLES[name], ref)
    parsed = mavlink.MAVLink(None).parse_char(packet)
    assert parsed is not None and parsed.get_type() == name and parsed.get_seq() == seq


@pytest.mark.parametrize("name", PUBLISHED)
def test_signed_packets_are_pymavlinks(name):
    ours, ref = packers(key=bytes(range(32)))
    assert FORMATS[name].pack(SAMPLES[name], ours) == reference(name, SAMPLES[name], ref)
    assert ours.signing.timestamp == ref.signing.timestamp


def test_random_values_match_pymavlink():
    """Zeros at the payload's end are dropped as MAVLink 2 says; random values land anywhere in range."""
    rng = random.Random(7)
    packet_format = PacketFormat("SCALED_IMU")
    for _ in range(300):
        values = (rng.randrange(2**32), *(rng.choice([0, rng.randrange(-32768, 32768)]) for _ in range(9)))
        ours, ref = packers(seq=rng.randrange(256))
        assert packet_format.pack(values, ours) == reference("SCALED_IMU", values, ref)


def test_a_value_out_of_its_field_range_fails_as_in_pymavlink():
    ours, ref = packers()
    values = (0, 40_000, 0, 0, 0, 0, 0, 0, 0, 0)   # int16 field
    with pytest.raises(Exception) as theirs:
        reference("SCALED_IMU", values, ref)
    with pytest.raises(type(theirs.value)):
        FORMATS["SCALED_IMU"].pack(values, ours)


def test_publisher_build_gives_the_message_it_sends():
    """A requested message (MAV_CMD_REQUEST_MESSAGE) is the telemetry's, as a pymavlink message."""
    publisher = Publisher(Identity.for_component("vehicle", 1), [], 510.0, {}, DecoderStats())
    publisher.on_sample(0.5, (2048,) * 6, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0), Attitude(0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    msg = publisher.build("ATTITUDE")
    assert msg.get_type() == "ATTITUDE" and msg.time_boot_ms == 500
    assert (msg.roll, msg.pitch, msg.yaw) == (0.1, 0.2, 0.3)
    heartbeat = publisher.build("HEARTBEAT")
    assert heartbeat.mavlink_version == 3 and heartbeat.type == mavlink.MAV_TYPE_HELICOPTER
