"""End to end: the gateway as a user runs it, on real sockets, a real pty and real pymavlink.

Every test starts ``python -m gateway.cli`` as a subprocess and looks only at
what leaves it: UDP datagrams parsed by pymavlink, tlog files, its exit status
and its stderr. The "serial port" is a pseudo-terminal fed at the IMU's 510 Hz
with protocol-1 bytes from ``fusion.sim``, whose truth (Euler angles,
ADC counts) the tests keep. Listeners bind 127.0.0.1 port 0, so no test touches
a ground station on 14550 and parallel runs do not collide. Every wait has a
deadline and every subprocess and thread is stopped in fixture teardown.
"""

from __future__ import annotations

import os
import re
import select
import struct
import subprocess
import threading
import time
import tty
from pathlib import Path

import numpy as np
import pytest
import yaml
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from fusion.boards import load_board
from fusion.sim import SCENARIOS, FlightSimulator, SimBlock
from gateway.links.sim import encode_block
from harness import warm
from harness.listeners import Listener
from harness.process import ROOT, START_TIMEOUT_S, Gateway

# real time: gateway subprocesses and their sockets
pytestmark = pytest.mark.slow

RATE_HZ = 510
SEED = 20100
SENSORS = mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
LOG_LINE = re.compile(r"^\d\d:\d\d:\d\d imu-gateway [A-Z]+: ")


# ---------------------------------------------------------------- simulated flights

def bench_flight(seconds: float, seed: int = SEED) -> SimBlock:
    """A bench flight on board TS2 at 4 g, as the gateway's defaults expect it."""
    sim = FlightSimulator(SCENARIOS["bench"], load_board("ts2").calibration("4g"), RATE_HZ, seed)
    return sim.next_block(int(round(seconds * RATE_HZ)))


def frames_of(block: SimBlock) -> list[bytes]:
    """The block's protocol-1 bytes (with frame counter), one entry per frame."""
    return [encode_block(SimBlock(*(column[i:i + 1] for column in block))) for i in range(len(block.t_s))]


def attitude_rms_deg(attitudes: list, block: SimBlock, offsets: range, skip_s: float = 1.0
                     ) -> tuple[int, float, float]:
    """(best offset in samples, roll RMS °, pitch RMS °) of ATTITUDE against the truth.

    The gateway's ATTITUDE.time_boot_ms is IMU time since the first frame it
    decoded, truncated to the millisecond: sample ``k`` after that frame has
    ``time_boot_ms = floor(1000 k / 510)``, so ``round((ms + 0.5) * 0.51)``
    gives ``k`` back. That frame is truth sample ``offset``; the offset giving
    the smallest RMS is taken. Messages from the filter's first ``skip_s`` are
    left out (it starts from the first accelerometer angle and settles).
    """
    ms = np.array([a.time_boot_ms for a in attitudes], dtype=float)
    est = np.degrees(np.array([(a.roll, a.pitch) for a in attitudes]))
    keep = ms >= skip_s * 1000
    assert keep.sum() >= 20, f"only {keep.sum()} ATTITUDE messages after the first {skip_s} s"
    base = np.rint((ms[keep] + 0.5) * RATE_HZ / 1000).astype(int)
    truth = np.degrees(block.euler_rad[:, :2])
    moved = np.ptp(truth[base[(base >= 0) & (base < len(truth))], 0])
    assert moved >= 5.0, f"the simulated flight barely moves ({moved:.1f}° of roll): nothing to score"
    best = None
    for offset in offsets:
        idx = base + offset
        valid = (idx >= 0) & (idx < len(truth))
        if valid.mean() < 0.9:
            continue
        err = est[keep][valid] - truth[idx[valid]]
        roll, pitch = np.sqrt(np.mean(err ** 2, axis=0))
        if best is None or roll + pitch < best[1] + best[2]:
            best = (offset, float(roll), float(pitch))
    assert best is not None, "no offset lines the ATTITUDE messages up with the flight"
    return best


def roll_gain(attitudes: list, block: SimBlock, skip_s: float = 1.0) -> float:
    """Least-squares slope of ATTITUDE roll against true roll (offset 0, as in a replay): 1 is right.

    An RMS limit alone lets a few per cent of scale error through on a flight
    of ±15°; this does not.
    """
    ms = np.array([a.time_boot_ms for a in attitudes], dtype=float)
    keep = ms >= skip_s * 1000
    idx = np.rint((ms[keep] + 0.5) * RATE_HZ / 1000).astype(int)
    truth = block.euler_rad[idx, 0] - block.euler_rad[idx, 0].mean()
    est = np.array([a.roll for a in attitudes])[keep]
    return float(truth @ (est - est.mean()) / (truth @ truth))


def rate_from_stamps(stamps_s: list[float]) -> float:
    """Messages per second from their time stamps (IMU time or arrival)."""
    assert len(stamps_s) >= 3, f"too few messages to measure a rate: {len(stamps_s)}"
    return (len(stamps_s) - 1) / (stamps_s[-1] - stamps_s[0])


# ---------------------------------------------------------------- the listener

@pytest.fixture
def listener():
    ear = Listener()
    yield ear
    ear.close()


# ---------------------------------------------------------------- the gateway subprocess

@pytest.fixture
def gateway(tmp_path):
    """Factory: ``gateway(*args)`` starts one; all are killed at teardown."""
    started: list[Gateway] = []

    def start(*args: str, cold: bool = False) -> Gateway:
        gw = Gateway(list(args), tmp_path, len(started), cold=cold)
        started.append(gw)
        return gw

    yield start
    for gw in started:
        gw.kill()


def run_cli(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
    """A command that ends by itself, started warm; killed on timeout."""
    return warm.run(args, cwd=ROOT, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout_s)


# ---------------------------------------------------------------- the pty serial port

class PtyFeeder(threading.Thread):
    """Writes frames into the pty master at the IMU's rate, paced on the monotonic clock."""

    def __init__(self, fd: int, frames: list[bytes], rate_hz: float = RATE_HZ) -> None:
        super().__init__(daemon=True)
        self.fd, self.frames, self.rate_hz = fd, frames, rate_hz
        self.sent = 0
        self.t_start: float | None = None
        self.t_end: float | None = None
        self.error: BaseException | None = None
        # the longest a frame waited past its time to be written: how long this thread, the simulated
        # IMU, was kept from running (a pause the gateway cannot tell from a slow or stalled IMU)
        self.max_late_s = 0.0
        self._halt = threading.Event()

    def run(self) -> None:
        try:
            n = len(self.frames)
            self.t_start = time.monotonic()
            deadline = self.t_start + n / self.rate_hz + 5.0
            pending = b""
            while (self.sent < n or pending) and not self._halt.is_set():
                now = time.monotonic()
                if now > deadline:
                    raise TimeoutError(
                        f"pty writes stalled: {self.sent} of {n} frames after {now - self.t_start:.1f} s")
                due = min(n, int((now - self.t_start) * self.rate_hz) + 1)
                if due > self.sent:
                    self.max_late_s = max(self.max_late_s, now - self.t_start - self.sent / self.rate_hz)
                    pending += b"".join(self.frames[self.sent:due])
                    self.sent = due
                if pending:
                    _, writable, _ = select.select([], [self.fd], [], 0.05)
                    if writable:
                        try:
                            pending = pending[os.write(self.fd, pending):]
                        except BlockingIOError:
                            pass
                if not pending:
                    self._halt.wait(max(0.0, self.t_start + self.sent / self.rate_hz - time.monotonic()))
            self.t_end = time.monotonic()
        except BaseException as exc:  # reported by finish()
            self.error = exc

    def finish(self, timeout_s: float) -> None:
        """Wait for the last frame to be written; fail on a writer error."""
        self.join(timeout_s)
        assert not self.is_alive(), f"feeder not done after {timeout_s} s ({self.sent} of {len(self.frames)} frames)"
        assert self.error is None, f"feeder failed: {self.error!r}"

    def halt(self) -> None:
        self._halt.set()
        self.join(2.0)


class PtySerial:
    """A pseudo-terminal standing in for /dev/rfcomm0: the gateway opens the slave, tests write the master."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)              # no echo, no line discipline: bytes pass as the UART sends them
        os.set_blocking(self.master, False)
        self.name = os.ttyname(self.slave)
        self.source = f"{self.name},115200"
        self.feeders: list[PtyFeeder] = []

    def feed(self, frames: list[bytes]) -> PtyFeeder:
        feeder = PtyFeeder(self.master, frames)
        self.feeders.append(feeder)
        feeder.start()
        return feeder

    def close(self) -> None:
        for feeder in self.feeders:     # before the fd goes, so no thread writes to a reused number
            feeder.halt()
        os.close(self.master)
        os.close(self.slave)


@pytest.fixture
def pty_serial():
    port = PtySerial()
    yield port
    port.close()


def start_on_pty(gateway, pty_serial: PtySerial, listener: Listener, *args: str) -> Gateway:
    """A gateway on the pty, up and heartbeating before any frame is written.

    With the IMU silent the gateway heartbeats once a second (sensors
    unhealthy), so the first HEARTBEAT says the port is open: pyserial
    flushed the pty's input when it opened it, and every byte fed from now on
    is read. The idle SYS_STATUS sent with that HEARTBEAT is drained too, so
    no message sent before feeding is stamped as arriving after it.
    """
    gw = gateway("run", "--source", pty_serial.source, "--out", listener.url, *args)
    listener.wait_for("HEARTBEAT", START_TIMEOUT_S)
    listener.collect(time.monotonic() + 0.1)
    return gw


def collect_while_feeding(listener: Listener, feeder: PtyFeeder, slack_s: float = 3.0) -> None:
    """Receive until the first message after the feeder's last write (or the feed's length + slack)."""
    listener.collect(time.monotonic() + len(feeder.frames) / feeder.rate_hz + slack_s,
                     lambda rx: feeder.t_end is not None)
    feeder.finish(2.0)


# ---------------------------------------------------------------- tlog

def tlog_records(data: bytes) -> list[tuple[int, bytes]]:
    """Split a tlog into (µs timestamp, MAVLink 2 packet), failing on anything torn or foreign.

    A record is an 8-byte big-endian timestamp then a packet of
    ``12 + payload length`` bytes (+13 when the signed flag is set).
    """
    records, pos = [], 0
    while pos < len(data):
        assert len(data) - pos >= 8 + 12, f"torn record at byte {pos} of {len(data)}"
        (stamp,) = struct.unpack_from(">Q", data, pos)
        magic, length, incompat = data[pos + 8], data[pos + 9], data[pos + 10]
        assert magic == 0xFD, f"byte {pos + 8}: {magic:#04x} is not a MAVLink 2 start"
        end = pos + 8 + 12 + length + (13 if incompat & 0x01 else 0)
        assert end <= len(data), f"torn packet at byte {pos}: needs {end - len(data)} more bytes"
        records.append((stamp, data[pos + 8:end]))
        pos = end
    assert pos == len(data)
    return records


def read_tlog(path: Path) -> list:
    """Every message pymavlink reads from a tlog, in order."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    try:
        msgs = []
        while (msg := log.recv_match()) is not None:
            msgs.append(msg)
        return msgs
    finally:
        log.close()


# ================================================================ 1. pty serial end to end

@pytest.mark.slow(seconds=9)
def test_pty_serial_end_to_end_publishes_heartbeat_attitude_and_imu_at_their_rates(gateway, pty_serial, listener):
    block = bench_flight(6.0)
    gw = start_on_pty(gateway, pty_serial, listener)
    feeder = pty_serial.feed(frames_of(block))
    collect_while_feeding(listener, feeder)

    assert "BAD_DATA" not in listener.types()
    assert {(rx.msg.get_srcSystem(), rx.msg.get_srcComponent()) for rx in listener.received} == {(1, 1)}
    hb = listener.messages("HEARTBEAT")
    assert hb, f"no HEARTBEAT; got {listener.types()}\n{gw.stderr()}"
    assert all(m.type == mavlink2.MAV_TYPE_HELICOPTER and m.autopilot == mavlink2.MAV_AUTOPILOT_GENERIC
               for m in hb)

    # rates over the steady part: from 1 s after the first frame to the last one
    t0, t1 = feeder.t_start + 1.0, feeder.t_end
    assert t1 - t0 >= 4.0
    att = listener.messages("ATTITUDE", t0, t1)
    att_imu_hz = rate_from_stamps([m.time_boot_ms / 1e3 for m in att])
    assert 45 <= att_imu_hz <= 55, att_imu_hz
    # live, not batched: each ATTITUDE arrives soon after its frame was written (the median, so a
    # moment in which this two-core machine runs another process first does not decide it)
    lag_s = np.median([rx.t - feeder.t_start - rx.msg.time_boot_ms / 1e3 for rx in listener.received
                       if rx.msg.get_type() == "ATTITUDE" and t0 <= rx.t < t1])
    assert lag_s < 0.05, lag_s
    for mtype, stamp in (("RAW_IMU", lambda m: m.time_usec / 1e6),
                         ("SCALED_IMU", lambda m: m.time_boot_ms / 1e3),
                         ("HIGHRES_IMU", lambda m: m.time_usec / 1e6)):
        hz = rate_from_stamps([stamp(m) for m in listener.messages(mtype, t0, t1)])
        assert 9 <= hz <= 11, (mtype, hz)
    for mtype in ("SYS_STATUS", "HEARTBEAT"):
        hz = rate_from_stamps(listener.arrivals(mtype, feeder.t_start, t1 + 0.1))
        assert 0.8 <= hz <= 1.25, (mtype, hz)

    # Attitude follows the flight. Feeding starts once the gateway has opened
    # the port (see start_on_pty), so the first frame it decodes is truth
    # sample 0 and time_boot_ms should line up at offset ~0;
    # the live clock is steered by arrival times, so the best offset is
    # searched within -0.2..+1 s and then required to be within 0.1 s.
    offset, roll, pitch = attitude_rms_deg(listener.messages("ATTITUDE"), block, range(-102, RATE_HZ + 1))
    print(f"\npty live: ATTITUDE {att_imu_hz:.2f} Hz (IMU time), median lag {1e3 * lag_s:.1f} ms; "
          f"vs truth after 1 s: roll {roll:.2f}°, pitch {pitch:.2f}° RMS at offset {offset} samples")
    assert roll < 3.0 and pitch < 3.0
    # within 0.1 s, plus however long the simulated IMU itself was held up: a pause of over 0.5 s
    # arrives as an outage would, and the clock bridges it from the arrival times
    assert abs(offset) <= (0.1 + feeder.max_late_s) * RATE_HZ, (
        f"time_boot_ms is {offset / RATE_HZ:.2f} s off the first frame (the feeder ran up to "
        f"{feeder.max_late_s:.2f} s late)")


@pytest.mark.slow(seconds=8)
def test_estimator_vqf_end_to_end_publishes_attitude_that_follows_the_flight(gateway, pty_serial, listener):
    """``--estimator vqf``: the VQF library on the live per-frame path, its ATTITUDE parsed by pymavlink.

    A flight whose gyro bias is within ±1.2 °/s: VQF's defaults clip its bias estimate at 2 °/s.
    """
    block = bench_flight(5.0, seed=20113)
    gw = start_on_pty(gateway, pty_serial, listener, "--estimator", "vqf")
    feeder = pty_serial.feed(frames_of(block))
    collect_while_feeding(listener, feeder)
    assert "BAD_DATA" not in listener.types()
    att = listener.messages("ATTITUDE")
    assert len(att) >= 0.9 * 50 * 5.0, f"{len(att)} ATTITUDE in 5 s; got {listener.types()}\n{gw.stderr()}"
    offset, roll, pitch = attitude_rms_deg(att, block, range(-102, RATE_HZ + 1))
    print(f"\npty live, --estimator vqf: vs truth after 1 s: roll {roll:.2f}°, pitch {pitch:.2f}° RMS")
    assert roll < 3.0 and pitch < 3.0
    assert gw.terminate() == 0


# ================================================================ 2. replay to tlog

REPLAYED_GROUP = pytest.mark.xdist_group("replayed")   # one worker replays the flight, once


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    """A 20 s bench flight written to a .bin, replayed twice at --speed 0 into two tlogs."""
    folder = tmp_path_factory.mktemp("replay")
    block = bench_flight(20.0)
    recording = folder / "bench.bin"
    recording.write_bytes(b"".join(frames_of(block)))
    runs = []
    for name in ("first.tlog", "second.tlog"):
        done = run_cli("replay", str(recording), "--speed", "0", "--out", f"tlog:{folder / name}")
        runs.append((done, folder / name))
    return block, recording, runs


@REPLAYED_GROUP
def test_replay_exits_0_with_a_one_line_summary(replayed):
    _, recording, runs = replayed
    for done, _ in runs:
        assert done.returncode == 0, done.stderr
        assert "Traceback" not in done.stderr
        lines = done.stdout.splitlines()
        assert len(lines) == 1, done.stdout
        assert lines[0].startswith(f"{recording}: ")
        assert re.search(r"\b10200 frames\b", lines[0]), lines[0]
        assert re.search(r"\b0 decoder errors\b", lines[0]), lines[0]


@REPLAYED_GROUP
def test_replay_tlog_attitude_follows_the_flight_within_1_degree(replayed):
    block, _, runs = replayed
    msgs = read_tlog(runs[0][1])
    att = [m for m in msgs if m.get_type() == "ATTITUDE"]
    # replay time is sample index / 510 exactly, so no search: offset 0 only
    _, roll, pitch = attitude_rms_deg(att, block, range(0, 1))
    print(f"\nreplay 20 s bench flight: ATTITUDE vs truth after 1 s: roll {roll:.3f}°, pitch {pitch:.3f}° RMS")
    assert roll < 1.0 and pitch < 1.0
    gain = roll_gain(att, block)
    assert 0.98 <= gain <= 1.02, f"ATTITUDE roll is {gain:.3f} × the true roll"

    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert len(hb) == 20
    assert all((m.get_srcSystem(), m.get_srcComponent(), m.type) == (1, 1, mavlink2.MAV_TYPE_HELICOPTER) for m in hb)
    # RAW_IMU carries the ADC counts of the sample at its time stamp, exactly
    raw = [m for m in msgs if m.get_type() == "RAW_IMU"]
    assert 198 <= len(raw) <= 202
    for m in raw:
        k = round(m.time_usec * RATE_HZ / 1e6)
        assert (m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro) == tuple(block.counts[k]), k


@REPLAYED_GROUP
def test_replay_publishes_attitude_at_the_configured_50_hz(replayed):
    """config/gateway.yaml: ATTITUDE: 50 messages per second, so 1000 in 20 s, 20 ms apart."""
    _, _, runs = replayed
    ms = np.array([m.time_boot_ms for m in read_tlog(runs[0][1]) if m.get_type() == "ATTITUDE"])
    spacing = np.diff(ms)
    print(f"\nreplay: {len(ms)} ATTITUDE in 20 s, time_boot_ms spacing {sorted(set(spacing.tolist()))} ms, "
          f"mean {spacing.mean():.3f} ms")
    assert 998 <= len(ms) <= 1002, f"{len(ms)} ATTITUDE messages in 20 s: {len(ms) / 20:g} Hz, not 50 Hz"
    assert abs(spacing.mean() - 20.0) <= 0.05
    assert spacing.min() >= 19 and spacing.max() <= 22


@REPLAYED_GROUP
def test_two_replays_of_one_file_give_byte_identical_tlogs(replayed):
    _, _, runs = replayed
    first, second = (path.read_bytes() for _, path in runs)
    assert len(first) > 0
    assert first == second
    tlog_records(first)   # and it is whole


# ================================================================ 3. the default run

def test_default_run_is_the_simulated_imu_and_sigterm_exits_0(gateway, listener):
    gw = gateway("run", "--out", listener.url, cold=True)     # the interpreter's own start and imports too
    hb = listener.wait_for("HEARTBEAT", START_TIMEOUT_S)
    assert hb.msg.type == mavlink2.MAV_TYPE_HELICOPTER
    listener.wait_for("ATTITUDE", 2.0)
    assert any(LOG_LINE.match(line) and "sim" in line for line in gw.stderr().splitlines()), gw.stderr()
    started = time.monotonic()
    assert gw.terminate(timeout_s=5.0) == 0, gw.stderr()
    assert time.monotonic() - started < 5.0
    assert "Traceback" not in gw.stderr()


def test_tlog_left_by_sigterm_is_whole(gateway, listener, tmp_path):
    tlog = tmp_path / "live.tlog"
    wall_start = time.time()
    gw = gateway("run", "--out", listener.url, "--out", f"tlog:{tlog}")
    listener.wait_for("HEARTBEAT", START_TIMEOUT_S)
    listener.collect(time.monotonic() + 1.5)
    assert gw.terminate() == 0, gw.stderr()
    wall_end = time.time()

    data = tlog.read_bytes()
    records = tlog_records(data)                     # every byte accounted for, no torn tail
    parser = mavlink2.MAVLink(None)                  # strict: a bad CRC raises
    for _, packet in records:
        assert len(parser.parse_buffer(packet) or []) == 1
    assert len(read_tlog(tlog)) == len(records)      # and pymavlink's tlog reader agrees
    stamps = [s / 1e6 for s, _ in records]
    assert stamps == sorted(stamps)
    assert wall_start - 1 <= stamps[0] and stamps[-1] <= wall_end + 1
    # the log holds what the ground station was sent
    logged = {packet for _, packet in records}
    assert all(rx.raw in logged for rx in listener.received)


# ================================================================ 4. bad input

def _board_with_only_4g(tmp_path: Path) -> str:
    board = yaml.safe_load((ROOT / "config" / "ts2.yaml").read_text())
    board["accel"] = {"4g": board["accel"]["4g"]}
    path = tmp_path / "only4g.yaml"
    path.write_text(yaml.safe_dump(board))
    return str(path)


def _config(tmp_path: Path, text: str) -> str:
    path = tmp_path / "gateway.yaml"
    path.write_text(text)
    return str(path)


BAD_INPUTS = {
    # id: (arguments from tmp_path, text the error line must name)
    "missing-serial-device": (lambda tmp: ["--no-wait", "--source", "/dev/does-not-exist,115200"],
                              "/dev/does-not-exist"),
    "bad-baud-rate": (lambda tmp: ["--source", "/dev/ttyS0,abc"], "abc"),
    "unknown-board": (lambda tmp: ["--board", "ts9"], "ts9"),
    "range-not-in-board-file": (lambda tmp: ["--board", _board_with_only_4g(tmp), "--accel-range", "2g"], "2g"),
    "malformed-yaml-config": (lambda tmp: ["--config", _config(tmp, "rate_hz: [1,\n")], "YAML"),
    "unparsable-output-url": (lambda tmp: ["--out", "udp:nowhere"], "udp:nowhere"),
    "unknown-config-key": (lambda tmp: ["--config", _config(tmp, "rate_hz: 510\nbogus_key: 1\n")], "bogus_key"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_one_error_line_and_exit_2(case, tmp_path, listener):
    make_args, named = BAD_INPUTS[case]
    # a good output first, so a gateway that wrongly starts talks to us, not to 14550
    done = run_cli("run", "--out", listener.url, "--params-file", str(tmp_path / "params.yaml"),
                   *make_args(tmp_path), timeout_s=10.0)
    assert done.returncode == 2, (done.returncode, done.stderr)
    assert "Traceback" not in done.stderr, done.stderr
    lines = done.stderr.splitlines()
    errors = [line for line in lines if line.startswith("imu-gateway: error:")]
    assert len(errors) == 1 and lines[-1] == errors[0], done.stderr
    assert named in errors[0], errors[0]
    assert all(LOG_LINE.match(line) for line in lines[:-1]), done.stderr


# ================================================================ 5. corrupt bytes

def corrupted(frames: list[bytes]) -> tuple[list[bytes], int]:
    """Good frames with garbage, truncated frames and bad escapes before some of them.

    Garbage has no special byte (< 0xF0), so it is skipped as noise, never an
    error; a truncated copy of the next frame and ``FF F0 01 ... FC`` (an
    invalid escape) are one decoder error each. Every good frame still arrives
    whole. Returns the stream, frame by frame, and the number of errors put in.
    """
    rng = np.random.default_rng(SEED)
    out, errors = [], 0
    for i, frame in enumerate(frames):
        extra = b""
        if i % 7 == 3:
            extra += bytes(rng.integers(0, 0xF0, int(rng.integers(1, 30))).tolist())
        if i % 11 == 5:
            extra += frame[:len(frame) // 2]
            errors += 1
        if i % 13 == 8:
            extra += b"\xff\xf0\x01" + bytes(8) + b"\xfc"
            errors += 1
        out.append(extra + frame)
    return out, errors


@pytest.mark.slow(seconds=7)
def test_corrupt_bytes_on_the_pty_are_counted_and_attitude_goes_on(gateway, pty_serial, listener):
    block = bench_flight(4.0)
    stream, injected = corrupted(frames_of(block))
    start_on_pty(gateway, pty_serial, listener)
    feeder = pty_serial.feed(stream)
    collect_while_feeding(listener, feeder)
    # the gateway goes idle 1 s after the last frame; its idle SYS_STATUS has the final counts
    idle = listener.wait_for("SYS_STATUS", 3.0, lambda m: m.onboard_control_sensors_health & SENSORS == 0)

    # no ATTITUDE lost to the damage: counted on IMU time, from 1 s to the flight's end (arrival times
    # would count how promptly this busy machine ran the gateway, not what the corruption cost)
    flight_ms = 1000 * len(block.t_s) / RATE_HZ
    att_ms = [m.time_boot_ms for m in listener.messages("ATTITUDE") if 1000 <= m.time_boot_ms < flight_ms]
    att_hz = len(att_ms) / (flight_ms / 1000 - 1.0)
    assert att_hz >= 48, att_hz
    _, roll, pitch = attitude_rms_deg(listener.messages("ATTITUDE"), block, range(-102, RATE_HZ + 1))
    assert roll < 3.0 and pitch < 3.0, (roll, pitch)

    live = listener.messages("SYS_STATUS", after=feeder.t_start, before=feeder.t_end + 0.5)
    counts = [m.errors_comm for m in live]
    print(f"\ncorrupt pty: {injected} errors injected; SYS_STATUS.errors_comm {counts} then {idle.msg.errors_comm} "
          f"(truncated {idle.msg.errors_count1}, bad escape {idle.msg.errors_count2}); ATTITUDE {att_hz:.1f} Hz")
    assert counts == sorted(counts) and counts[-1] > 0 and counts[-1] > counts[0], counts
    assert all(m.onboard_control_sensors_health & SENSORS == SENSORS for m in live)
    assert all(m.drop_rate_comm == 0 for m in live), "garbage was taken for lost frames"
    assert idle.msg.errors_comm == injected
    assert idle.msg.errors_count1 + idle.msg.errors_count2 == injected


# ================================================================ 6. frames stop

@pytest.mark.slow(seconds=8)
def test_when_frames_stop_heartbeat_goes_on_and_sensors_turn_unhealthy(gateway, pty_serial, listener):
    gw = start_on_pty(gateway, pty_serial, listener)
    feeder = pty_serial.feed(frames_of(bench_flight(2.0)))
    collect_while_feeding(listener, feeder)
    stopped = feeder.t_end                            # the pty stays open, nothing more is written
    listener.collect(stopped + 4.2)

    before = listener.messages("SYS_STATUS", after=feeder.t_start, before=stopped)
    assert before and all(m.onboard_control_sensors_health & SENSORS == SENSORS for m in before), gw.stderr()
    unhealthy = [rx for rx in listener.received if rx.msg.get_type() == "SYS_STATUS" and rx.t > stopped
                 and rx.msg.onboard_control_sensors_health & SENSORS == 0]
    assert unhealthy, f"sensors never reported unhealthy; got {listener.types()}"
    assert unhealthy[0].t - stopped <= 3.0, unhealthy[0].t - stopped
    assert unhealthy[0].msg.onboard_control_sensors_present == SENSORS

    beats = listener.arrivals("HEARTBEAT")
    after = listener.arrivals("HEARTBEAT", after=stopped)
    assert len(after) >= 3, after
    gaps = np.diff(beats)
    assert gaps.max() < 2.2, gaps                     # QGroundControl gives up after ~3.5 s
    idle_gaps = np.diff(listener.arrivals("HEARTBEAT", after=stopped + 1.5))
    assert all(0.75 <= g <= 1.3 for g in idle_gaps), idle_gaps
    idle = listener.messages("HEARTBEAT", after=stopped + 1.5)
    assert all(m.system_status == mavlink2.MAV_STATE_CRITICAL for m in idle)
    assert not listener.messages("ATTITUDE", after=stopped + 0.5), "ATTITUDE published with no frames"
    assert gw.proc.poll() is None, "the gateway quit when frames stopped"


def test_run_from_a_file_source_plays_it_in_real_time(tmp_path):
    """``run --source file:`` paces the bytes on the sample clock: 3 s of flight take 3 s and stay 3 s."""
    path = tmp_path / "three.bin"
    path.write_bytes(encode_block(bench_flight(3.0)))
    tlog = tmp_path / "three.tlog"
    t0 = time.monotonic()
    result = run_cli("run", "--source", f"file:{path}", "--out", f"tlog:{tlog}", "--params-file",
                     str(tmp_path / "p.yaml"), timeout_s=30)
    took_s = time.monotonic() - t0
    assert result.returncode == 0, result.stderr
    assert "span 3.00 s" in result.stderr
    attitude = [m for m in read_tlog(tlog) if m.get_type() == "ATTITUDE"]
    assert len(attitude) == 150
    assert 2.9 < took_s < 8.0


def test_a_warm_start_is_the_cold_start_seen_from_outside(tmp_path):
    """The suite starts most gateways warm (harness.warm); what a user sees of a start is the same."""
    cases = [["--version"], ["run", "--help"], ["replay", str(tmp_path / "missing.bin")],
             ["run", "--source", "nowhere", "--params-file", str(tmp_path / "p.yaml")]]
    env = dict(os.environ, HOME=str(tmp_path), XDG_CONFIG_HOME=str(tmp_path / ".config"), COLUMNS="100")
    for args in cases:
        cold = subprocess.run(warm.cold_command(args), cwd=ROOT, env=env, stdin=subprocess.DEVNULL,
                              capture_output=True, text=True, timeout=30)
        hot = warm.run(args, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=30)
        assert (hot.returncode, hot.stdout, _without_clock(hot.stderr)) == \
            (cold.returncode, cold.stdout, _without_clock(cold.stderr)), args


def _without_clock(log: str) -> str:
    return re.sub(r"^\d\d:\d\d:\d\d ", "", log, flags=re.M)
