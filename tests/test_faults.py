"""The fault suite, bounded (a few seconds each): bench/faults.py runs the same at full size.

A bad link, a vanishing device, a gateway started before its device, a kill
while recording, hostile bytes, wrong input that must not look like success.
Real pty, real sockets, the gateway as a subprocess; every wait has a deadline.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from bench import faults
from gateway.framing import NO_FRAMES_HINT, encode_protocol1
from harness import warm
from harness.device import RATE_HZ, PtyDevice, flight_frames
from harness.listeners import Listener
from harness.process import Gateway

ROOT = Path(__file__).parents[1]


def _env(tmp_path: Path) -> dict[str, str]:
    return dict(os.environ, HOME=str(tmp_path), XDG_CONFIG_HOME=str(tmp_path / ".config"))


def _cli(tmp_path: Path, *args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
    return warm.run(args, cwd=ROOT, env=_env(tmp_path), stdin=subprocess.DEVNULL, capture_output=True, text=True,
                    timeout=timeout_s)


# ---------------------------------------------------------------- hostile bytes, damaged frames

def test_hostile_bytes_never_raise_and_the_decoder_buffer_stays_one_frame():
    result = faults.fuzz(200_000, seed=3)
    assert result.exceptions == []
    assert result.max_over_cap_bytes <= 0     # never more than one capped frame body and its start byte
    assert result.frames > 1000 and result.errors > 1000


def test_one_damaged_counter_byte_costs_one_sample_not_half_a_second():
    shift = faults.damaged_counter_shift(seconds=6.0, at_frame=1000)
    for name in ("raw", "capture"):
        assert abs(shift[name]["shift_s"]) < 0.5 / RATE_HZ, (name, shift[name])
        assert shift[name]["bad_counter"] == 1 and shift[name]["dropped"] == 1


@pytest.mark.slow(seconds=1)
def test_clean_flights_of_every_scenario_lose_no_frame_to_the_checks():
    assert set(faults.clean_rejections(seconds=8.0).values()) == {0}


def test_a_corrupted_stream_keeps_its_time_and_most_damage_is_caught():
    """1 % of bytes replaced at random: IMU time stays right, and damage is caught where the protocol allows.

    Without a checksum a damaged low byte looks like real motion: the screen only rejects what no
    signal through the board's 160 Hz anti-aliasing filter can do (clipped rotor vibration and a gyro
    leaving its rail must pass), so a good share of damaged frames still passes.
    """
    result = faults.corrupted_stream(seconds=20.0, seed=8)
    print(f"\n1 % corrupted: {result['passed_damaged']} of {result['damaged']} damaged frames passed "
          f"({100 * result['share_passed']:.1f} %), {result['kinds']}")
    assert abs(result["end_error_s"]) < 0.1
    assert result["share_passed"] < 0.7           # 74 % before the counter rule and the screen
    assert result["share_of_samples"] < 0.08      # 8.6 % before
    for kind in ("bad_counter", "out_of_range", "implausible_jump"):
        assert result["kinds"].get(kind, 0) > 0, kind


def test_a_real_outage_keeps_its_length_in_time_live():
    """3 s without frames (the counter wraps six times), then frames again: time follows the arrivals."""
    from fusion.boards import load_board
    from gateway.config import load_config
    from gateway.pipeline import build_pipeline
    pipeline = build_pipeline(load_config(None, {}), load_board("ts2").calibration("4g"), None, track_arrivals=True)
    _, frames = flight_frames(8.0)
    resume = 1000 + int(3 * RATE_HZ)
    for k in list(range(0, 1000, 10)) + list(range(resume, len(frames) - 10, 10)):
        pipeline.feed(b"".join(frames[k:k + 10]), (k + 10) / RATE_HZ)
    last = len(frames) - 11
    assert abs(pipeline.t_s - last / RATE_HZ) < 0.05
    assert pipeline.stats.bad_counter == 0


def test_a_backlog_read_after_the_gateway_stalled_is_neither_an_outage_nor_a_time_shift():
    """The gateway is descheduled for 0.8 s (longer than a counter wrap) while frames queue in the
    kernel, then reads the backlog in one chunk: no sample is inserted and the stamps stay on time."""
    from fusion.boards import load_board
    from gateway.config import load_config
    from gateway.pipeline import build_pipeline
    pipeline = build_pipeline(load_config(None, {}), load_board("ts2").calibration("4g"), None, track_arrivals=True)
    _, frames = flight_frames(6.0)
    stall_from, stall_to = 1000, 1000 + int(0.8 * RATE_HZ)
    reads = [(k, k + 1) for k in range(stall_from)] + [(stall_from, stall_to)]
    reads += [(k, k + 1) for k in range(stall_to, len(frames))]
    stamps = []
    for first, end in reads:
        pipeline.feed(b"".join(frames[first:end]), end / RATE_HZ)   # the newest frame arrives when it is sent
        stamps.append((end - 1, pipeline.t_s))
    assert pipeline.sample_index == len(frames) - 1          # the 408 queued frames were not taken for lost ones
    assert all(abs(t_s - k / RATE_HZ) < 0.005 for k, t_s in stamps[-1000:])


def test_a_spike_in_one_sample_is_rejected_and_the_next_sample_accepted():
    from fusion.boards import load_board
    from gateway.config import load_config
    from gateway.pipeline import build_pipeline
    pipeline = build_pipeline(load_config(None, {}), load_board("ts2").calibration("4g"), None)
    level = (2270, 2308, 1950, 1938, 1919, 1953)
    # gyro x moves 1,250 °/s in 2 ms, and back: faster than a full-range sine at the 160 Hz anti-aliasing cut-off
    spiked = (2270, 2308, 1950, 1938 + 1200, 1919, 1953)
    stream = b"".join(encode_protocol1(c, k) for k, c in enumerate([level] * 5 + [spiked] + [level] * 5))
    assert pipeline.feed(stream) == 11
    assert pipeline.stats.implausible_jump == 1
    assert pipeline.stats.frames == 10
    assert pipeline.sample_index == 10       # the dropped sample keeps its slot in time


# ---------------------------------------------------------------- the device comes and goes

@pytest.mark.slow(seconds=7)
def test_a_serial_device_that_vanishes_comes_back_within_2_s_and_sys_status_shows_the_outage():
    result = faults.vanish_and_return(cycles=2, up_s=1.0, down_s=1.0)
    assert all(s <= 2.0 for s in result["back_s"]), result["back_s"]
    assert all(result["unhealthy_during_outage"]), result["log"]
    assert result["log"].count(" lost: ") == 2, result["log"]
    # a hang-up is no silence yet: the silence is told when frames come back
    assert " for 0.0 s" not in result["log"] and " s without" in result["log"], result["log"]


@pytest.mark.slow
def test_the_gateway_started_before_its_device_waits_heartbeating_then_reads_it():
    result = faults.start_before_device(absent_s=2.2)
    assert result["wait_s"] <= 2.0, result
    assert result["heartbeats_while_absent"] >= 1 and result["unhealthy_while_absent"], result
    log = result["log"]
    assert log.count("waiting for it") == 1, log            # said once, then retried quietly
    assert "Traceback" not in log


def test_no_wait_keeps_exit_2_for_a_missing_device(tmp_path):
    done = _cli(tmp_path, "run", "--no-wait", "--source", f"{tmp_path / 'ttyNone'},115200", "--out",
                "udpout:127.0.0.1:9", "--params-file", str(tmp_path / "p.yaml"), timeout_s=15)
    assert done.returncode == 2, done.stderr
    assert done.stderr.splitlines()[-1].startswith("imu-gateway: error: serial port ")


@pytest.mark.slow(seconds=8)
def test_a_tcp_bridge_not_up_yet_is_waited_for(tmp_path):
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    port = server.getsockname()[1]          # reserved, not listening yet: connections are refused
    listener = Listener()
    gateway = Gateway(["--source", f"tcp:127.0.0.1:{port}", "--out", listener.url], tmp_path)
    try:
        gateway.wait_for_log("waiting for it")
        listener.wait_for("HEARTBEAT", 5.0)
        waiting = listener.wait_for("SYS_STATUS", 5.0).msg
        assert waiting.onboard_control_sensors_health & faults.SENSORS_HEALTHY == 0, "healthy with no bridge"
        server.listen(1)
        server.settimeout(5.0)
        conn, _ = server.accept()
        _, frames = flight_frames(3.0)
        sender = threading.Thread(target=lambda: [conn.sendall(f) or time.sleep(1 / RATE_HZ) for f in frames],
                                  daemon=True)
        sender.start()
        listener.wait_for("ATTITUDE", 5.0)
        healthy = listener.wait_for("SYS_STATUS", 5.0,
                                    lambda m: m.onboard_control_sensors_health & faults.SENSORS_HEALTHY).msg
        assert healthy.onboard_control_sensors_health & faults.SENSORS_HEALTHY == faults.SENSORS_HEALTHY
        sender.join(10)
    finally:
        gateway.stop()
        listener.close()
        server.close()


@pytest.mark.slow
def test_kill_9_while_recording_loses_at_most_0_2_s(tmp_path):
    result = faults.kill9_while_recording(seconds=2.0)
    print(f"\nkill -9: {result}")
    assert result["recorded"] > 0.5 * RATE_HZ
    assert result["lost_s"] <= 0.2, result


@pytest.mark.slow(seconds=11)
def test_rss_stays_flat_over_a_short_soak():
    result = faults.rss_soak(seconds=6.0, warmup_s=3.0)
    print(f"\nRSS: {result}")
    assert result["growth_mb"] < 5.0, result


@pytest.mark.slow
def test_tcp_ground_stations_one_after_another_are_answered_from_the_same_wait(tmp_path):
    """A TCP client that leaves frees its descriptor number for the next one; that one is served too."""
    from pymavlink import mavutil

    from harness.process import free_port
    port = free_port()
    gateway = Gateway(["--out", f"tcpin:127.0.0.1:{port}"], tmp_path)
    try:
        for _ in range(2):
            deadline = time.monotonic() + 20
            while True:
                try:
                    conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, autoreconnect=False)
                    break
                except OSError:
                    assert time.monotonic() < deadline and gateway.proc.poll() is None, gateway.stderr()
                    time.sleep(0.2)
            try:
                assert conn.wait_heartbeat(timeout=10)
                conn.mav.param_request_read_send(1, 1, b"SR_ATTITUDE", -1)
                reply = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
                assert reply is not None and reply.param_id == "SR_ATTITUDE", gateway.stderr()
            finally:
                conn.close()
    finally:
        gateway.stop()


# ---------------------------------------------------------------- wrong input says so

@pytest.mark.slow
def test_live_bytes_with_no_frames_warn_of_baud_rate_protocol_or_device(tmp_path):
    device, listener = PtyDevice(tmp_path / "ttyIMU"), Listener()
    gateway = Gateway(["--source", device.source, "--out", listener.url], tmp_path)
    try:
        listener.wait_for("HEARTBEAT", 20.0)
        text = b"AT+BAUD=9600 OK\r\n" * 300          # what a wrong device, or a wrong baud rate, gives
        device.write(text)
        gateway.wait_for_log(NO_FRAMES_HINT, 5.0)
        assert gateway.proc.poll() is None
    finally:
        gateway.stop()
        device.close()
        listener.close()


def test_a_file_source_that_decodes_nothing_exits_non_zero_with_the_hint(tmp_path):
    text = tmp_path / "notes.bin"
    text.write_bytes(b"this is not an IMU recording\n" * 200)
    done = _cli(tmp_path, "run", "--source", f"file:{text}", "--out", f"tlog:{tmp_path / 'x.tlog'}",
                "--params-file", str(tmp_path / "p.yaml"))
    assert done.returncode == 1, done.stderr
    assert NO_FRAMES_HINT in done.stderr.splitlines()[-1]


def test_a_replay_that_decodes_nothing_exits_non_zero_with_the_hint(tmp_path):
    raw = tmp_path / "noise.bin"
    raw.write_bytes(bytes(range(0, 0xF0)) * 50 + b"\xff\xfc")
    done = _cli(tmp_path, "replay", str(raw), "--speed", "0", "--out", f"tlog:{tmp_path / 'x.tlog'}")
    assert done.returncode == 1, done.stderr
    assert NO_FRAMES_HINT in done.stderr


def test_a_replay_interrupted_by_ctrl_c_says_so_and_exits_130(tmp_path):
    raw = tmp_path / "flight.bin"
    raw.write_bytes(b"".join(flight_frames(30.0)[1]))
    proc = warm.popen(["replay", str(raw), "--out", f"tlog:{tmp_path / 'x.tlog'}"], cwd=ROOT, env=_env(tmp_path),
                      stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while not (tmp_path / "x.tlog").exists() or (tmp_path / "x.tlog").stat().st_size == 0:
            assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err
