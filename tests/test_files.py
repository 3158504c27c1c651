"""Recordings as files: the capture format, raw, txt and CSV readers, torn tails, failing disks, tlog rotation."""

from __future__ import annotations

import logging
import os

import numpy as np
import pytest

from gateway.errors import UserError
from gateway.files import capture, detect_format, iter_capture_chunks, read_capture_header, read_samples
from gateway.files.capture import CaptureWriter
from gateway.files.text import CSV_HEADER_LINE
from gateway.files.tlog import RotatingTlogWriter, open_tlog, read_tlog
from gateway.mavlink.endpoints import EndpointError, TlogWriter
from gateway.simulator import SimBlock, encode_block
from tests.support import HEADER, chunks_of, flight, write_capture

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


def test_read_samples_gives_the_same_counts_from_capture_raw_and_text(tmp_path):
    block = flight(1.0)
    cap = write_capture(tmp_path / "f.imucap", chunks_of(block))
    raw = tmp_path / "f.bin"
    raw.write_bytes(encode_block(block))
    txt = tmp_path / "f.txt"
    volts = block.counts * 3.3 / 4096
    np.savetxt(txt, np.column_stack([volts, block.t_s, np.zeros(len(block.t_s))]))

    for path, fmt in ((cap, "capture"), (raw, "raw"), (txt, "txt")):
        recording = read_samples(str(path))
        assert recording.format == fmt
        np.testing.assert_allclose(recording.counts, block.counts, atol=1e-6)
        np.testing.assert_allclose(recording.volts, volts, atol=1e-9)
        np.testing.assert_allclose(recording.t_s, block.t_s, atol=1e-6)
    assert read_samples(str(cap)).header["board"] == "ts2"
    assert read_samples(str(raw)).header == {}


def test_read_samples_leaves_gaps_where_frames_were_lost(tmp_path):
    block = flight(0.5)
    keep = np.ones(len(block.t_s), bool)
    keep[100:110] = False
    raw = tmp_path / "gappy.bin"
    raw.write_bytes(encode_block(SimBlock(*(column[keep] for column in block))))
    recording = read_samples(str(raw))
    np.testing.assert_allclose(recording.t_s, block.t_s[keep], atol=1e-9)


def test_read_samples_of_the_report_text_without_a_txt_extension(tmp_path):
    path = tmp_path / "ensayo1"
    path.write_text("1.65 1.65 1.2 1.35 1.35 1.35 0.000 0\n1.66 1.64 1.2 1.35 1.36 1.35 0.002 0\n")
    recording = read_samples(str(path))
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
        read_samples(str(path))


def test_text_with_the_wrong_columns_names_the_file_and_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("1 2 3 4 5 6 7 8\n1 2 3\n")
    with pytest.raises(UserError, match="bad.txt: lines 1-2"):
        read_samples(str(path))


def test_a_csv_that_is_not_an_export_is_refused(tmp_path):
    path = tmp_path / "other.csv"
    path.write_text("time,ax\n0,1\n")
    with pytest.raises(UserError, match="other.csv: not an imu-gateway CSV export"):
        read_samples(str(path))
    assert CSV_HEADER_LINE.startswith("t_s,ax_counts")


def test_missing_file_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="nope.imucap: cannot read"):
        read_samples(str(tmp_path / "nope.imucap"))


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
    packets = _packets(100)
    _write(RotatingTlogWriter("tlog:x", str(tmp_path / "f.tlog"), max_bytes=500), packets)
    parts = sorted(tmp_path.glob("f-*.tlog"))
    assert len(parts) == 5 and all(p.stat().st_size <= 500 for p in parts)
    got = [pkt for part in parts for pkt in read_tlog(str(part))]
    assert got == packets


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
