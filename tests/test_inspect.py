"""``imu-gateway inspect``: what a recording holds, as a user reads it before a replay."""

from __future__ import annotations

import re

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from fusion.sim import SimBlock
from gateway.files.tlog import TlogWriter
from gateway.links.sim import encode_block
from harness.device import RATE_HZ, flight
from tests.support import CHUNK_FRAMES, chunks_of, write_capture


def _number_after(text: str, pattern: str) -> float:
    match = re.search(pattern, text)
    assert match, f"{pattern!r} not in:\n{text}"
    return float(match.group(1))


def test_a_lossy_capture_shows_drops_errors_by_kind_rate_and_channels(tmp_path, imu_gateway):
    block = flight(4.0)
    keep = np.ones(len(block.t_s), bool)
    keep[1000:1051] = False                # 51 frames lost on the air: counters jump
    # arrival times are the kept frames' own: the link lost frames, it did not stall
    corrupted = chunks_of(SimBlock(*(column[keep] for column in block)))
    t, data = corrupted[20]
    corrupted[20] = (t, data[:2] + b"\xf0\x11" + data[2:])          # an escape no encoder makes
    t, data = corrupted[40]
    end = data.index(b"\xfc")
    corrupted[40] = (t, data[:end] + data[end + 1:])                 # a frame whose end byte was lost
    path = write_capture(tmp_path / "lossy.imucap", corrupted)

    report = imu_gateway("inspect", str(path))
    assert f"{path}: capture" in report
    assert "board ts2, accel_range 4g, protocol 1" in report
    assert re.search(r"\d+ decoder errors \(truncated 1, bad escape 1\)", report), report
    dropped = _number_after(report, r"(\d+) dropped")
    assert dropped >= 51
    received_hz = _number_after(report, r"sample rate: ([\d.]+) Hz from arrival times")
    with_lost_hz = _number_after(report, r"([\d.]+) Hz counting the")
    assert received_hz < with_lost_hz
    assert abs(with_lost_hz - RATE_HZ) / RATE_HZ < 0.02
    ax = re.search(r"^\s+ax\s+(\d+)\s+([\d.]+)\s+(\d+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)", report, re.M)
    assert ax, report
    assert float(ax.group(1)) <= block.counts[keep, 0].mean() <= float(ax.group(3))
    assert float(ax.group(4)) == round(float(ax.group(1)) * 3.3 / 4096, 4)


def test_a_raw_file_has_no_arrival_times_to_measure_a_rate_from(tmp_path, imu_gateway):
    block = flight(1.0)
    path = tmp_path / "f.bin"
    path.write_bytes(encode_block(block))
    report = imu_gateway("inspect", str(path))
    assert f"{path}: raw" in report
    assert f"{len(block.t_s)} frames, 0 decoder errors, 0 dropped" in report
    assert "span 1.00 s at the nominal 510 Hz" in report
    assert "sample rate: not measured" in report


def test_a_text_recording_rate_comes_from_its_time_column(tmp_path, imu_gateway):
    path = tmp_path / "ensayo.txt"
    t = np.arange(200) / 100.0
    np.savetxt(path, np.column_stack([np.full((200, 6), 1.65), t, np.zeros(200)]))
    report = imu_gateway("inspect", str(path))
    assert "samples: 200" in report
    assert "sample rate: 100.00 Hz from the time column" in report
    assert re.search(r"^\s+az\s+2048\s+2048\.0\s+2048\s+1\.6500", report, re.M), report


def test_a_tlog_shows_its_messages_and_their_rates(tmp_path, imu_gateway):
    capture = write_capture(tmp_path / "f.imucap", chunks_of(flight(3.0)))
    tlog = tmp_path / "f.tlog"
    imu_gateway("replay", str(capture), "--speed", "0", "--out", f"tlog:{tlog}", "-q")
    report = imu_gateway("inspect", str(tlog))
    assert f"{tlog}: tlog" in report
    attitude_hz = _number_after(report, r"ATTITUDE\s+\d+\s+([\d.]+) Hz")
    assert abs(attitude_hz - 50) < 2
    assert "HEARTBEAT" in report


def test_a_tlog_message_rate_counts_intervals_not_messages(tmp_path, imu_gateway):
    # 51 ATTITUDE messages 20 ms apart: one second at exactly 50 Hz
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    tlog = tmp_path / "f.tlog"
    writer = TlogWriter("tlog:x", str(tlog))
    for i in range(51):
        writer.send(mav.attitude_encode(i * 20, 0, 0, 0, 0, 0, 0).pack(mav), 1_000_000 + i * 20_000)
    writer.close()
    report = imu_gateway("inspect", str(tlog))
    assert re.search(r"ATTITUDE\s+51\s+50\.00 Hz", report), report


def _pieces(block: SimBlock) -> list[SimBlock]:
    """The block in the pieces chunks_of cuts it into."""
    return [SimBlock(*(column[i:i + CHUNK_FRAMES] for column in block)) for i in range(0, len(block.t_s), CHUNK_FRAMES)]


def test_a_stream_without_counters_says_so_instead_of_counting_no_lost_frames(tmp_path, imu_gateway):
    block = flight(2.0)
    chunks = [(t, encode_block(piece, with_counter=False))
              for (t, _), piece in zip(chunks_of(block), _pieces(block), strict=False)]
    path = write_capture(tmp_path / "nine.imucap", chunks)     # recorded with --frame-variant auto
    report = imu_gateway("inspect", str(path))
    assert f"{len(block.t_s)} frames, 0 decoder errors" in report
    assert "counting the" not in report
    assert "the stream has no frame counter" in report
    assert abs(_number_after(report, r"sample rate: ([\d.]+) Hz from arrival times") - RATE_HZ) < 0.02 * RATE_HZ
