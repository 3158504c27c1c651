"""Replays as a user runs them: record → kill -9 → inspect → replay → export, determinism, pacing.

The live gateway is a real child process, ``imu-gateway run --source sim
--record PATH``, killed with SIGKILL. Replays run ``imu-gateway`` in process, or as a child where
their pacing is measured by a pymavlink listener on 127.0.0.1. Every wait
has a deadline.
"""

from __future__ import annotations

import io
import logging
import os
import re
import resource
import signal
import socket
import struct
import subprocess
import sys
import time
from contextlib import closing, contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
from pymavlink import mavutil

from fusion.sim import SimBlock
from gateway.files import iter_capture_chunks, open_recording
from gateway.links.sim import encode_block
from harness import warm
from harness.device import RATE_HZ, flight
from harness.process import free_port
from tests.filetools import read_tlog
from tests.support import CHUNK_FRAMES, chunks_of, write_capture

ROOT = Path(__file__).parents[1]
START_TIMEOUT_S = 15.0

@contextmanager
def child_process(*argv: str, **popen) -> Iterator[subprocess.Popen | warm.WarmProcess]:
    """``imu-gateway ARGV`` as a child, killed at the end if it is still running: started warm, or cold
    where it needs a ``preexec_fn`` (which only ``subprocess`` runs)."""
    options = dict(cwd=ROOT, stderr=subprocess.PIPE, text=True, **popen)
    cold = "preexec_fn" in popen
    child = subprocess.Popen(warm.cold_command(argv), **options) if cold else warm.popen(argv, **options)
    try:
        yield child
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        if child.stderr:
            child.stderr.close()


def wait_for(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.05)


def _recorded_s(capture: Path) -> float:
    """Arrival time of the last complete chunk so far, s."""
    if not capture.exists() or capture.stat().st_size < 100:
        return 0.0
    return max((t for t, _ in iter_capture_chunks(str(capture))), default=0.0)


@pytest.mark.slow
def test_record_kill9_inspect_replay_export_round_trip(tmp_path, imu_gateway):
    capture, live_tlog = tmp_path / "flight.imucap", tmp_path / "live.tlog"
    with child_process("run", "--source", "sim", "--record", str(capture), "--out", f"tlog:{live_tlog}", "-q") as child:
        wait_for(lambda: _recorded_s(capture) >= 1.5, START_TIMEOUT_S, "1.5 s of recorded chunks")
        os.kill(child.pid, signal.SIGKILL)
        child.wait(5)
    assert child.returncode == -signal.SIGKILL

    chunks = list(iter_capture_chunks(str(capture)))
    arrivals = [t for t, _ in chunks]
    assert arrivals == sorted(arrivals) and arrivals[-1] >= 1.4
    samples = open_recording(str(capture)).read()
    frames = len(samples.t_s)
    assert frames >= 0.9 * RATE_HZ * arrivals[-1]

    report = imu_gateway("inspect", str(capture))
    assert f"{capture}: capture" in report
    assert f"{frames} frames, 0 decoder errors" in report and "board ts2" in report

    first, second = tmp_path / "1.tlog", tmp_path / "2.tlog"
    for tlog in (first, second):
        summary = imu_gateway("replay", str(capture), "--speed", "0", "--out", f"tlog:{tlog}", "-q")
        assert f"{frames} frames" in summary
    assert first.read_bytes() == second.read_bytes() and first.stat().st_size > 0

    exported = tmp_path / "flight.csv"
    imu_gateway("export", str(capture), "--to", "csv", "--output", str(exported), "-q")
    back = open_recording(str(exported)).read()
    np.testing.assert_array_equal(back.counts, samples.counts)
    np.testing.assert_allclose(back.t_s, samples.t_s, atol=1e-9)


def _messages(tlog: Path, kind: str) -> list:
    log = mavutil.mavlink_connection(str(tlog))
    out = []
    while (message := log.recv_match(type=kind)) is not None:
        out.append(message)
    log.close()
    return out


def test_csv_and_txt_exports_replay_to_the_same_attitudes_as_the_capture(tmp_path, imu_gateway):
    capture = write_capture(tmp_path / "f.imucap", chunks_of(flight(3.0)))
    imu_gateway("replay", str(capture), "--speed", "0", "--out", f"tlog:{tmp_path / 'cap.tlog'}", "-q")
    from_capture = _messages(tmp_path / "cap.tlog", "ATTITUDE")
    for to in ("csv", "txt"):
        exported = tmp_path / f"f.{to}"
        imu_gateway("export", str(capture), "--to", to, "--output", str(exported), "-q")
        imu_gateway("replay", str(exported), "--speed", "0", "--out", f"tlog:{tmp_path / to}.tlog", "-q")
        from_text = _messages(tmp_path / f"{to}.tlog", "ATTITUDE")
        # the capture's clock follows its arrival times, which trail the samples by up to a chunk
        # (20 ms); the export's is nominal: the same attitudes, sent at samples a few apart
        assert len(from_text) == len(from_capture)
        np.testing.assert_allclose([m.time_boot_ms for m in from_text], [m.time_boot_ms for m in from_capture],
                                   atol=20)
        np.testing.assert_allclose([(m.roll, m.pitch, m.yaw) for m in from_text],
                                   [(m.roll, m.pitch, m.yaw) for m in from_capture], atol=0.01)


def test_start_and_end_cut_the_output_and_stay_deterministic(tmp_path, imu_gateway):
    capture = write_capture(tmp_path / "f.imucap", chunks_of(flight(4.0)))
    whole, part, again = (tmp_path / f"{n}.tlog" for n in ("whole", "part", "again"))
    imu_gateway("replay", str(capture), "--speed", "0", "--out", f"tlog:{whole}", "-q")
    for tlog in (part, again):
        imu_gateway("replay", str(capture), "--speed", "0", "--start", "1", "--end", "3", "--out", f"tlog:{tlog}",
                    "-q")
    assert part.read_bytes() == again.read_bytes()
    whole_times = [t for t, _ in read_tlog(str(whole))]
    part_times = [t for t, _ in read_tlog(str(part))]
    span_s = (part_times[-1] - part_times[0]) / 1e6
    assert 1.9 <= span_s <= 2.1
    # the estimator was warmed up on the first second: the cut starts where the whole replay was
    whole_attitude = {m.time_boot_ms: (m.roll, m.pitch) for m in _messages(whole, "ATTITUDE")}
    for message in _messages(part, "ATTITUDE")[:5]:
        nearest = min(whole_attitude, key=lambda ms: abs(ms - message.time_boot_ms))
        assert abs(nearest - message.time_boot_ms) <= 2
        np.testing.assert_allclose((message.roll, message.pitch), whole_attitude[nearest], atol=0.01)
    assert part_times[0] - whole_times[0] >= 0.95e6


def test_loop_plays_the_recording_again(tmp_path, imu_gateway, monkeypatch):
    capture = write_capture(tmp_path / "f.imucap", chunks_of(flight(1.0)))
    from gateway.files import replay as replay_module
    passes = []
    original = replay_module.ReplaySource.items

    def counting_items(self):
        passes.append(1)
        if len(passes) == 3:
            os.kill(os.getpid(), signal.SIGINT)   # the user stops a loop with Ctrl-C
        yield from original(self)
    monkeypatch.setattr(replay_module.ReplaySource, "items", counting_items)
    out = imu_gateway("replay", str(capture), "--speed", "0", "--loop", "--out", f"tlog:{tmp_path / 'l.tlog'}", "-q")
    assert len(passes) == 3
    assert f"{2 * 510} frames" in out


def _listen() -> tuple[mavutil.mavfile, int]:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255), port


def replay_to_listener(*args: str) -> list[float]:
    """Arrival times (s, monotonic) of what ``imu-gateway replay ARGS`` run as a child sends to a UDP listener."""
    listener, port = _listen()
    got, deadline = [], time.monotonic() + START_TIMEOUT_S + 10
    with closing(listener), child_process("replay", *args, "-q", "--out",
                                          f"udpout:127.0.0.1:{port}", stdout=subprocess.DEVNULL) as child:
        while time.monotonic() < deadline:
            if listener.recv_match(blocking=True, timeout=0.2) is not None:
                got.append(time.monotonic())
            elif child.poll() is not None:
                break
        _, stderr = child.communicate(timeout=5)
    assert child.returncode == 0, stderr
    return got


@pytest.mark.slow
def test_a_tlog_replays_to_a_listener_with_its_original_pacing(tmp_path, imu_gateway):
    capture = write_capture(tmp_path / "f.imucap", chunks_of(flight(3.0)))
    tlog = tmp_path / "f.tlog"
    imu_gateway("replay", str(capture), "--speed", "0", "--out", f"tlog:{tlog}", "-q")
    stamps = [t for t, _ in read_tlog(str(tlog))]

    got = replay_to_listener(str(tlog), "--speed", "1")
    assert len(got) == len(stamps)
    tlog_span_s = (stamps[-1] - stamps[0]) / 1e6
    assert got[-1] - got[0] == pytest.approx(tlog_span_s, rel=0.05)
    lateness = np.abs([(a - got[0]) - (s - stamps[0]) / 1e6 for a, s in zip(got, stamps, strict=False)])
    # paced all along; the 95th percentile, so a moment in which this two-core machine ran the whole
    # suite's other processes first does not decide it (a replay sent as fast as it can is off by
    # seconds; one a tenth off pace by 0.3 s)
    assert np.percentile(lateness, 95) < 0.05 * tlog_span_s, np.percentile(lateness, 95)
    assert lateness.max() < 0.2 * tlog_span_s, lateness.max()


@pytest.mark.slow
def test_a_capture_at_speed_1_keeps_its_gaps(tmp_path):
    block = flight(2.0)
    chunks = chunks_of(block)
    half = len(chunks) // 2
    # the link went quiet for a second after the first second
    gapped = chunks[:half] + [(t + 1.0, data) for t, data in chunks[half:]]
    capture = write_capture(tmp_path / "gap.imucap", gapped)

    times = np.array(replay_to_listener(str(capture), "--speed", "1"))
    gaps = np.diff(times)
    assert gaps.max() == pytest.approx(1.0 + 1 / 51, abs=0.05)
    assert times[-1] - times[0] == pytest.approx(3.0, rel=0.05)


def _small_disk() -> None:
    """In the child: files stop growing at 8 kB, as on a full disk (EFBIG instead of ENOSPC)."""
    resource.setrlimit(resource.RLIMIT_FSIZE, (8192, 8192))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


@pytest.mark.slow
def test_a_full_disk_stops_the_recording_and_the_live_gateway_keeps_publishing(tmp_path, caplog):
    capture = tmp_path / "full.imucap"
    listener, port = _listen()
    with closing(listener), child_process("run", "--source", "sim", "--record", str(capture),
                                          "--out", f"udpout:127.0.0.1:{port}", "-q", preexec_fn=_small_disk) as child:
        first = listener.recv_match(type="ATTITUDE", blocking=True, timeout=START_TIMEOUT_S)
        assert first is not None, "the live gateway never published"
        # 8 kB of capture is under a second of flight: listen well past it
        time.sleep(2.0)
        listener.port.setblocking(False)
        while listener.recv_match(blocking=False) is not None:
            pass
        late = [m for m in (listener.recv_match(type="ATTITUDE", blocking=True, timeout=1.0) for _ in range(20)) if m]
        child.send_signal(signal.SIGTERM)
        _, stderr = child.communicate(timeout=10)
    assert child.returncode == 0, stderr
    assert len(late) == 20
    assert stderr.count(f"recording to {capture} stopped") == 1
    assert capture.stat().st_size <= 8192
    with caplog.at_level("WARNING", logger="imu-gateway"):
        assert len(list(iter_capture_chunks(str(capture)))) > 10


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_progress_bar_counts_flight_seconds_on_a_terminal_and_log_lines_do_not_tear_it(
        tmp_path, imu_gateway, monkeypatch, caplog):
    capture = write_capture(tmp_path / "f.imucap", chunks_of(flight(3.0)))
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    # the log on the terminal, as logging.basicConfig sets it up outside pytest
    handler = logging.StreamHandler(terminal)
    handler.setFormatter(logging.Formatter("LOG %(message)s"))
    logging.getLogger().addHandler(handler)
    caplog.set_level(logging.INFO)
    try:
        imu_gateway("replay", str(capture), "--speed", "0", "--end", "2", "--out", f"tlog:{tmp_path / 'f.tlog'}")
    finally:
        logging.getLogger().removeHandler(handler)
    shown = terminal.getvalue()
    seconds = [float(s) for s in re.findall(r"f\.imucap: ([0-9.]+) s of flight", shown)]
    assert seconds and max(seconds) == pytest.approx(2.0, abs=0.05)   # seconds of flight, up to --end
    # each log line starts on a cleared line and ends its own, the bar is drawn again below it
    logged = [piece for piece in shown.split("\r") if "LOG " in piece]
    assert logged and all(piece.startswith("LOG ") and piece.endswith("\n") for piece in logged), logged


def test_no_progress_bar_when_stderr_is_not_a_terminal(tmp_path, imu_gateway, monkeypatch):
    capture = write_capture(tmp_path / "f.imucap", chunks_of(flight(1.0)))
    log = io.StringIO()
    monkeypatch.setattr(sys, "stderr", log)
    imu_gateway("replay", str(capture), "--speed", "0", "--out", f"tlog:{tmp_path / 'f.tlog'}", "-q")
    assert log.getvalue() == ""


def _span_s(summary_line: str) -> float:
    return float(summary_line.rsplit("span ", 1)[1].split(" s")[0])


def test_an_outage_longer_than_a_counter_wrap_keeps_its_length_in_a_replay(tmp_path, imu_gateway):
    block = flight(14.0)
    keep = np.ones(len(block.t_s), bool)
    keep[1020:1020 + 5100] = False           # 10 s lost after the first 2 s: 5100 frames, 19.9 counter wraps
    kept = SimBlock(*(column[keep] for column in block))
    capture = write_capture(tmp_path / "outage.imucap", chunks_of(kept))
    true_span_s = float(kept.t_s[-1] - kept.t_s[0])

    first, second = tmp_path / "1.tlog", tmp_path / "2.tlog"
    for tlog in (first, second):
        out = imu_gateway("replay", str(capture), "--speed", "0", "--out", f"tlog:{tlog}", "-q")
        assert _span_s(out) == pytest.approx(true_span_s, abs=0.05)
    assert first.read_bytes() == second.read_bytes()
    times_ms = np.array([m.time_boot_ms for m in _messages(first, "ATTITUDE")])
    assert np.diff(times_ms).max() == pytest.approx(10_000, abs=50)


@pytest.mark.slow
def test_a_tlog_replays_to_a_udpin_output_once_a_client_has_spoken(tmp_path, imu_gateway):
    capture = write_capture(tmp_path / "f.imucap", chunks_of(flight(3.0)))
    tlog = tmp_path / "f.tlog"
    imu_gateway("replay", str(capture), "--speed", "0", "--out", f"tlog:{tlog}", "-q")
    port = free_port()
    client = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
    got = 0
    with closing(client), child_process("replay", str(tlog), "--speed", "1", "-q", "--out",
                                        f"udpin:127.0.0.1:{port}", stdout=subprocess.DEVNULL) as child:
        deadline = time.monotonic() + START_TIMEOUT_S + 10
        next_heartbeat = 0.0
        while time.monotonic() < deadline and child.poll() is None:
            if time.monotonic() >= next_heartbeat:   # a ground station's heartbeat, once a second
                client.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                          0, 0, 0)
                next_heartbeat = time.monotonic() + 1.0
            if client.recv_match(blocking=True, timeout=0.1) is not None:
                got += 1
        _, stderr = child.communicate(timeout=5)
    assert child.returncode == 0, stderr
    assert got > 0.5 * len(list(read_tlog(str(tlog))))


@pytest.mark.slow
@pytest.mark.parametrize("arrival_s", [1e300, 1e9, float("nan"), -5.0])
def test_a_capture_with_a_damaged_arrival_time_replays_in_real_time_up_to_the_damage(tmp_path, arrival_s):
    chunks = chunks_of(flight(1.0))
    capture = write_capture(tmp_path / "f.imucap", chunks)
    damaged = 25                                 # half a second in
    offset = len(capture.read_bytes()) - sum(16 + len(data) for _, data in chunks[damaged:])
    with open(capture, "r+b") as file:
        file.seek(offset)
        file.write(struct.pack("<d", arrival_s))
    with child_process("replay", str(capture), "--speed", "1", "-q", "--out", "tlog:" + str(tmp_path / "f.tlog"),
                       stdout=subprocess.PIPE) as child:
        out, stderr = child.communicate(timeout=START_TIMEOUT_S + 10)
    assert child.returncode == 0, stderr
    assert stderr.count(f"torn or damaged chunk at byte {offset}") == 1
    assert f"{damaged * CHUNK_FRAMES} frames" in out


@pytest.mark.parametrize("fmt", ["raw", "txt", "capture"])
def test_end_cuts_at_the_same_time_whatever_the_speed(tmp_path, imu_gateway, fmt):
    block = flight(6.0)
    capture = write_capture(tmp_path / "f.imucap", chunks_of(block))
    if fmt == "raw":
        path = tmp_path / "f.bin"
        path.write_bytes(encode_block(block))
    elif fmt == "txt":
        path = tmp_path / "f.txt"
        imu_gateway("export", str(capture), "--to", "txt", "--output", str(path), "-q")
    else:
        path = capture
    tlog = tmp_path / "cut.tlog"
    imu_gateway("replay", str(path), "--speed", "0", "--end", "2", "--out", f"tlog:{tlog}", "-q")
    times_ms = [m.time_boot_ms for m in _messages(tlog, "ATTITUDE")]
    assert 1960 <= times_ms[-1] - times_ms[0] <= 2000 + 1000 / RATE_HZ
