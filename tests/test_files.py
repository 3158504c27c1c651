"""Recordings as files: the capture format, raw, txt and CSV readers, torn tails, failing disks, tlog rotation."""

from __future__ import annotations

import itertools
import logging
import os
import struct
import threading
import time

import numpy as np
import pytest

from fusion.sim import SimBlock
from gateway.errors import EndpointError, UserError
from gateway.files import capture, detect_format, iter_capture_chunks, open_recording, read_capture_header
from gateway.files.capture import CaptureWriter, RecordingLink
from gateway.files.replay import _Pacer
from gateway.files.text import CSV_HEADER_LINE
from gateway.files.tlog import MIN_PART_BYTES, TlogWriter, open_tlog
from gateway.links.sim import encode_block
from harness.device import flight
from tests.filetools import read_tlog
from tests.support import HEADER, chunks_of, write_capture


def test_capture_chunks_and_header_read_back_exactly(tmp_path):
    chunks = chunks_of(flight(2.0))
    path = write_capture(tmp_path / "f.imucap", chunks)
    assert read_capture_header(str(path)) == HEADER
    assert list(iter_capture_chunks(str(path))) == chunks
    assert detect_format(str(path)) == "capture"


def test_capture_is_found_by_its_magic_whatever_its_name(tmp_path):
    path = write_capture(tmp_path / "flight.bin", chunks_of(flight(0.2)))
    assert detect_format(str(path)) == "capture"


@pytest.mark.parametrize("cut_bytes", [1, 5, 16, 17, 40])
def test_torn_tail_is_ignored_with_a_warning_and_complete_chunks_read_back(tmp_path, caplog, cut_bytes):
    chunks = chunks_of(flight(1.0))
    path = write_capture(tmp_path / "f.imucap", chunks)
    # a last chunk cut short, as a crash mid-write leaves it
    size = os.path.getsize(path)
    os.truncate(path, size - len(chunks[-1][1]) - 16 + cut_bytes)
    with caplog.at_level(logging.WARNING, logger="imu-gateway"):
        got = list(iter_capture_chunks(str(path)))
    assert got == chunks[:-1]
    assert "torn" in caplog.text and str(path) in caplog.text


def test_damaged_chunk_stops_reading_there_with_a_warning(tmp_path, caplog):
    chunks = chunks_of(flight(1.0))
    path = write_capture(tmp_path / "f.imucap", chunks)
    data = bytearray(path.read_bytes())
    data[-5] ^= 0x55   # a flipped byte in the last chunk's payload
    path.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="imu-gateway"):
        assert list(iter_capture_chunks(str(path))) == chunks[:-1]
    assert "damaged" in caplog.text


def test_capture_with_a_cut_header_is_a_user_error_naming_the_file(tmp_path):
    path = write_capture(tmp_path / "f.imucap", [])
    path.write_bytes(path.read_bytes()[:20])
    with pytest.raises(UserError, match="f.imucap: capture header cut short"):
        read_capture_header(str(path))


@pytest.mark.parametrize("fields", ["[1, 2]", '"ts2"', "7", "null"])
def test_a_capture_header_that_is_not_a_json_object_is_a_user_error(tmp_path, fields):
    path = tmp_path / "f.imucap"
    text = fields.encode()
    path.write_bytes(capture.MAGIC + struct.pack("<I", len(text)) + text)
    with pytest.raises(UserError, match="f.imucap: capture header is not a JSON object"):
        read_capture_header(str(path))


def _chunk_offset(chunks: list[tuple[float, bytes]], index: int) -> int:
    """Where chunk ``index`` starts in a capture written with HEADER."""
    return len(HEADER.encode()) + sum(16 + len(data) for _, data in chunks[:index])


@pytest.mark.parametrize("arrival_s", [float("nan"), float("inf"), float("-inf"), -1.0, 1e300, 1e9,
                                       "10 s back"])
def test_a_chunk_with_an_impossible_arrival_time_is_damage(tmp_path, caplog, arrival_s):
    chunks = chunks_of(flight(1.0))
    path = write_capture(tmp_path / "f.imucap", chunks)
    damaged = 30
    if arrival_s == "10 s back":
        # a capture whose chunks were at 20 s, then one at 10 s: the monotonic clock never does that
        chunks = [(t + 20.0, data) for t, data in chunks]
        path = write_capture(tmp_path / "f.imucap", chunks)
        arrival_s = chunks[damaged - 1][0] - 10.0
    offset = _chunk_offset(chunks, damaged)
    with open(path, "r+b") as file:
        file.seek(offset)
        file.write(struct.pack("<d", arrival_s))
    with caplog.at_level(logging.WARNING, logger="imu-gateway"):
        assert list(iter_capture_chunks(str(path))) == chunks[:damaged]
    assert caplog.text.count("torn or damaged chunk") == 1 and f"at byte {offset}" in caplog.text


def test_arrival_times_a_little_back_or_far_ahead_within_a_day_are_kept(tmp_path):
    # recording started 5 s before the link gave bytes
    chunks = [(t + 5.0, data) for t, data in chunks_of(flight(0.5))]
    # a step back of a second, then a link quiet for an hour
    chunks[10] = (chunks[10][0] - 1.0, chunks[10][1])
    chunks[20:] = [(t + 3600.0, data) for t, data in chunks[20:]]
    path = write_capture(tmp_path / "f.imucap", chunks)
    assert list(iter_capture_chunks(str(path))) == chunks


def test_the_pacer_waits_a_huge_gap_in_short_steps_and_stops_when_told(tmp_path):
    stop = threading.Event()
    pacer = _Pacer(1.0, stop)
    pacer.wait(0.0)
    failed: list[Exception] = []

    def wait_far() -> None:
        try:
            pacer.wait(1e12)      # longer than any lock timeout: must not overflow
        except Exception as exc:
            failed.append(exc)
    waiter = threading.Thread(target=wait_far)
    waiter.start()
    time.sleep(0.2)
    assert waiter.is_alive() and not failed
    started = time.monotonic()
    stop.set()
    waiter.join(5)
    assert not waiter.is_alive() and not failed
    assert time.monotonic() - started < 1.5


def test_read_samples_gives_the_same_counts_from_capture_raw_and_text(tmp_path):
    block = flight(1.0)
    cap = write_capture(tmp_path / "f.imucap", chunks_of(block))
    raw = tmp_path / "f.bin"
    raw.write_bytes(encode_block(block))
    txt = tmp_path / "f.txt"
    volts = block.counts * 3.3 / 4096
    np.savetxt(txt, np.column_stack([volts, block.t_s, np.zeros(len(block.t_s))]))

    for path, fmt in ((cap, "capture"), (raw, "raw"), (txt, "txt")):
        recording = open_recording(str(path)).read()
        assert recording.format == fmt
        np.testing.assert_allclose(recording.counts, block.counts, atol=1e-6)
        np.testing.assert_allclose(recording.volts, volts, atol=1e-9)
        np.testing.assert_allclose(recording.t_s, block.t_s, atol=1e-6)
    assert open_recording(str(cap)).read().header["board"] == "ts2"
    assert open_recording(str(raw)).read().header == {}


def test_read_samples_leaves_gaps_where_frames_were_lost(tmp_path):
    block = flight(0.5)
    keep = np.ones(len(block.t_s), bool)
    keep[100:110] = False
    raw = tmp_path / "gappy.bin"
    raw.write_bytes(encode_block(SimBlock(*(column[keep] for column in block))))
    recording = open_recording(str(raw)).read()
    np.testing.assert_allclose(recording.t_s, block.t_s[keep], atol=1e-9)


def test_read_samples_of_the_report_text_without_a_txt_extension(tmp_path):
    path = tmp_path / "ensayo1"
    path.write_text("1.65 1.65 1.2 1.35 1.35 1.35 0.000 0\n1.66 1.64 1.2 1.35 1.36 1.35 0.002 0\n")
    recording = open_recording(str(path)).read()
    assert recording.format == "txt"
    np.testing.assert_allclose(recording.volts[1], [1.66, 1.64, 1.2, 1.35, 1.36, 1.35])
    np.testing.assert_allclose(recording.t_s, [0.0, 0.002])


@pytest.mark.parametrize("content, message", [
    (b"", "empty"),
    (b"\x00\x01\x02 not a recording", "not a recording this gateway knows"),
])
def test_unknown_files_are_user_errors_naming_the_file(tmp_path, content, message):
    path = tmp_path / "mystery"
    path.write_bytes(content)
    with pytest.raises(UserError, match=f"mystery.*{message}"):
        open_recording(str(path)).read()


def test_text_with_the_wrong_columns_names_the_file_and_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("1 2 3 4 5 6 7 8\n1 2 3\n")
    with pytest.raises(UserError, match="bad.txt: lines 1-2"):
        open_recording(str(path)).read()


def test_a_csv_that_is_not_an_export_is_refused(tmp_path):
    path = tmp_path / "other.csv"
    path.write_text("time,ax\n0,1\n")
    with pytest.raises(UserError, match="other.csv: not an imu-gateway CSV export"):
        open_recording(str(path)).read()
    assert CSV_HEADER_LINE.startswith("t_s,ax_counts")


def test_missing_file_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="nope.imucap: cannot read"):
        open_recording(str(tmp_path / "nope.imucap")).read()


def test_a_removed_capture_stops_recording_with_an_error_and_writes_go_on(tmp_path, caplog, monkeypatch):
    monkeypatch.setattr(capture, "_LINK_CHECK_S", 0.0)
    folder = tmp_path / "usb"
    folder.mkdir()
    writer = CaptureWriter(str(folder / "f.imucap"), HEADER)
    writer.write(b"\xff" * 10, 0.0)
    (folder / "f.imucap").unlink()
    folder.rmdir()
    with caplog.at_level(logging.ERROR, logger="imu-gateway"):
        writer.write(b"\xff" * 10, 0.02)
        writer.write(b"\xff" * 10, 0.04)    # after the stop: silently nothing
    assert writer.failed
    assert caplog.text.count("recording to") == 1 and "removed" in caplog.text
    writer.close()


def test_recording_into_a_missing_folder_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="cannot record"):
        CaptureWriter(str(tmp_path / "gone" / "f.imucap"), HEADER)


class _FrameLink:
    """A link that gives one 12-byte frame per read, every ``period_s``, as a live serial port does."""

    name = "frames"
    at_end = False
    realtime = True
    reconnects = 0

    def __init__(self, frames: int, period_s: float) -> None:
        self.frames, self.period_s = frames, period_s
        self.given: list[bytes] = []

    def read(self, timeout_s: float) -> bytes:
        time.sleep(self.period_s)
        if len(self.given) == self.frames:
            return b""
        frame = bytes([0xFF, len(self.given) & 0x7F]) + bytes(9) + b"\xfc"
        self.given.append(frame)
        return frame

    def close(self) -> None:
        pass


def test_recording_gathers_reads_into_chunks_of_50_ms_stamped_at_their_newest_read(tmp_path):
    link = _FrameLink(200, 0.002)
    path = tmp_path / "f.imucap"
    recording = RecordingLink(link, CaptureWriter(str(path), HEADER))
    started = time.monotonic()
    read_at = []
    while len(link.given) < link.frames:
        recording.read(0.02)
        read_at.append(time.monotonic() - started)
    elapsed_s = time.monotonic() - started
    recording.close()

    chunks = list(iter_capture_chunks(str(path)))
    assert b"".join(data for _, data in chunks) == b"".join(link.given)
    assert 2 <= len(chunks) <= elapsed_s / capture.COALESCE_S + 2
    arrivals = [t for t, _ in chunks]
    assert all(a < b for a, b in itertools.pairwise(arrivals))
    # a chunk is stamped when its newest frame arrived, as the live pipeline takes a read
    assert abs(arrivals[-1] - read_at[-1]) <= 0.005
    assert arrivals[0] - read_at[0] >= capture.COALESCE_S - 0.01
    raw_bytes = sum(map(len, link.given))
    assert path.stat().st_size - len(HEADER.encode()) < 1.2 * raw_bytes


def test_a_quiet_link_still_gets_its_last_bytes_written_within_100_ms(tmp_path):
    link = _FrameLink(3, 0.005)
    path = tmp_path / "f.imucap"
    recording = RecordingLink(link, CaptureWriter(str(path), HEADER))
    while len(link.given) < link.frames:
        recording.read(0.02)
    deadline = time.monotonic() + 0.1
    while True:                    # the link is quiet now: reads return nothing
        recording.read(0.02)
        if time.monotonic() >= deadline:    # a read ended 100 ms after the last frame (however busy the machine)
            break
    # not closed yet: what a SIGKILL now would leave
    assert b"".join(data for _, data in iter_capture_chunks(str(path))) == b"".join(link.given)
    recording.close()


# ------------------------------------------------------------------ tlog rotation

def _packets(n: int) -> list[tuple[int, bytes]]:
    """Fake MAVLink 2 packets: magic, payload length 3, 7 more header bytes, payload, CRC."""
    return [(1_000_000 + i * 20_000, bytes([0xFD, 3, 0, 0, i & 0xFF, 1, 1, 30, 0, 0, 1, 2, 3, 9, 9]))
            for i in range(n)]


def _write(endpoint, packets) -> None:
    for time_us, packet in packets:
        endpoint.send(packet, time_us)
    endpoint.close()


def test_rotation_by_size_cuts_at_packets_and_loses_none(tmp_path):
    packets = _packets(10_000)      # 23 bytes each: 230 kB
    _write(open_tlog("tlog:x", f"{tmp_path / 'f.tlog'}?size=64k"), packets)
    parts = sorted(tmp_path.glob("f-*.tlog"))
    assert len(parts) == 4 and all(0 < p.stat().st_size <= 64_000 for p in parts)
    got = [pkt for part in parts for pkt in read_tlog(str(part))]
    assert got == packets


@pytest.mark.parametrize("size", ["10", "500", "63.9k"])
def test_a_rotation_size_below_the_smallest_part_is_refused(tmp_path, size):
    with pytest.raises(EndpointError, match="size must be at least 64k"):
        open_tlog("tlog:x", f"{tmp_path / 'f.tlog'}?size={size}")
    assert not list(tmp_path.iterdir())
    assert MIN_PART_BYTES == 64_000


def test_a_failed_rotation_is_logged_once_and_the_part_keeps_every_packet(tmp_path, caplog):
    (tmp_path / "f-0002.tlog").mkdir()          # the next part cannot be opened
    packets = _packets(100)                      # 2 s at 20 ms
    with caplog.at_level(logging.ERROR, logger="imu-gateway"):
        _write(open_tlog("tlog:x", f"{tmp_path / 'f.tlog'}?time=0.5s"), packets)
    assert caplog.text.count("rotation stops") == 1
    assert list(read_tlog(str(tmp_path / "f-0001.tlog"))) == packets


def test_time_rotation_leaves_no_part_empty(tmp_path):
    # packets an hour apart with parts of a second: one packet per part, never an empty one
    packets = [(i * 3_600_000_000, packet) for i, (_, packet) in enumerate(_packets(3))]
    _write(open_tlog("tlog:x", f"{tmp_path / 'f.tlog'}?time=1s"), packets)
    parts = sorted(tmp_path.glob("f-*.tlog"))
    assert [list(read_tlog(str(p))) for p in parts] == [[p] for p in packets]


def test_rotation_by_time_uses_the_packets_timestamps(tmp_path):
    packets = _packets(100)       # 2 s at 20 ms
    _write(open_tlog("tlog:x", f"{tmp_path / 'f.tlog'}?time=0.5s"), packets)
    parts = sorted(tmp_path.glob("f-*.tlog"))
    assert [len(list(read_tlog(str(p)))) for p in parts] == [25, 25, 25, 25]


def test_plain_tlog_url_stays_one_file(tmp_path):
    writer = open_tlog("tlog:x", str(tmp_path / "f.tlog"))
    assert isinstance(writer, TlogWriter)
    writer.close()


@pytest.mark.parametrize("spec", ["f.tlog?size=", "f.tlog?size=big", "f.tlog?every=1h", "f.tlog?time=5parsecs"])
def test_bad_rotation_options_are_endpoint_errors(tmp_path, spec):
    with pytest.raises(EndpointError, match="tlog:"):
        open_tlog("tlog:" + spec, str(tmp_path / spec))


def test_a_cut_tlog_reads_its_whole_packets_and_warns(tmp_path, caplog):
    path = tmp_path / "f.tlog"
    _write(TlogWriter("tlog:x", str(path)), _packets(10))
    os.truncate(path, path.stat().st_size - 4)
    with caplog.at_level(logging.WARNING, logger="imu-gateway"):
        assert len(list(read_tlog(str(path)))) == 9
    assert "ignored" in caplog.text
