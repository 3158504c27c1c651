"""The fault suite: a bad link, a vanishing device, a kill, hostile bytes, a long run.

    .venv/bin/python -m bench.faults            # full sizes (several minutes)

tests/test_faults.py runs the same scenarios in a bounded form (``make test``);
``make bench`` runs them at full size and prints the figures:

- 10,000 hostile datagrams from 200 ports to a udpin gateway: the amplification
  factor (bytes sent to a port before it sent a valid MAVLink packet ÷ bytes it
  sent; goal 0), the log lines they trigger (goal ≤ 20), forged lines (goal none);
- ≥ 10⁶ random and mutated bytes through every decoder and the pipeline: no
  exception, the decoder's buffer never past one capped frame;
- the time shift one damaged counter byte causes in a raw replay, and in a
  capture replayed with its arrival times (as live);
- of a stream with 1 % of its bytes replaced at random, the share of damaged
  frames that still pass as samples, and the rejections by kind; clean flights
  of every simulator scenario, none rejected;
- a pty serial device that vanishes and comes back (back within 2 s each time,
  SYS_STATUS reporting the sensors unhealthy meanwhile);
- the gateway started before its device exists (waits, heartbeats, then reads);
- ``kill -9`` while recording: how much of what was written before is lost;
- RSS over a soak at 510 Hz.
"""

from __future__ import annotations

import argparse
import os
import random
import re
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fusion.boards import load_board
from fusion.sim import SCENARIOS
from gateway.config import load_config
from gateway.files import iter_capture_chunks
from gateway.framing import (
    END,
    ESCAPE,
    START,
    Protocol1Decoder,
    Protocol2Decoder,
    encode_protocol1,
    encode_protocol2,
    make_decoder,
)
from gateway.pipeline import build_pipeline
from harness.device import RATE_HZ, PtyDevice, flight_frames
from harness.listeners import Listener
from harness.process import GATEWAY_ROOT, Gateway, free_port, workdir

SENSORS_HEALTHY = 0b11   # MAV_SYS_STATUS_SENSOR_3D_GYRO | _3D_ACCEL


def _pipeline(track_arrivals: bool = False):
    """The default pipeline with a publisher and no outputs (everything but the sockets)."""
    return build_pipeline(load_config(None, {}), load_board("ts2").calibration("4g"), [],
                          track_arrivals=track_arrivals)


# ---------------------------------------------------------------- hostile bytes

def hostile_stream(n_bytes: int, seed: int) -> bytes:
    """Half random bytes (special bytes often), half valid frames mutated: flips, cuts, repeats, inserts."""
    rng = random.Random(seed)
    _, frames = flight_frames(max(1.0, n_bytes / 2 / 12 / RATE_HZ), seed=seed)
    out = bytearray()
    specials = bytes((START, END, ESCAPE))
    k = 0
    while len(out) < n_bytes:
        if rng.random() < 0.5:
            out += bytes(rng.choice(specials) if rng.random() < 0.2 else rng.randrange(256)
                         for _ in range(rng.randrange(1, 40)))
        else:
            piece = bytearray(b"".join(frames[k % len(frames):k % len(frames) + 20]))
            k += 20
            for _ in range(rng.randrange(0, 4)):
                at = rng.randrange(len(piece))
                kind = rng.randrange(4)
                if kind == 0:
                    piece[at] ^= 1 << rng.randrange(8)
                elif kind == 1:
                    del piece[at:at + rng.randrange(1, 6)]
                elif kind == 2:
                    piece[at:at] = piece[at:at + rng.randrange(1, 13)]
                else:
                    piece[at:at] = bytes((rng.choice(specials),))
            out += piece
    return bytes(out[:n_bytes])


@dataclass
class FuzzResult:
    bytes_fed: int
    frames: int = 0
    errors: int = 0
    max_buffer_bytes: int = 0
    # most bytes any decoder held past its cap (one capped frame and its start byte): 0 or less is bounded
    max_over_cap_bytes: int = -(1 << 30)
    exceptions: list[str] = field(default_factory=list)


def fuzz(n_bytes: int, seed: int = 1) -> FuzzResult:
    """``n_bytes`` of hostile bytes through the pipeline (protocol 1) and every decoder, in random cuts."""
    stream = hostile_stream(n_bytes, seed)
    text = b"".join(encode_protocol2([1.0, -2.5, 0.25, 100.0, -3.0, 7.5]) + bytes([random.Random(k).randrange(256)])
                    for k in range(n_bytes // 400))
    rng = random.Random(seed)
    result = FuzzResult(len(stream) * 2 + len(text) * 2)
    pipeline = _pipeline(track_arrivals=True)
    cfg = load_config(None, {})
    twin = make_decoder(cfg.protocol, cfg.frame_variant)   # fed the same cuts, it holds what the pipeline's holds

    def through_pipeline(data: bytes, t: float) -> int:
        twin.feed(data)
        return pipeline.feed(data, t)

    def through(decoder: Protocol1Decoder | Protocol2Decoder) -> Callable[[bytes, float], int]:
        return lambda data, t: len(decoder.feed(data))

    p1, p2, p2_on_bytes = make_decoder(1, 9), make_decoder(2), make_decoder(2)
    targets = [(through_pipeline, twin, pipeline.stats, stream), (through(p1), p1, p1.stats, stream),
               (through(p2), p2, p2.stats, text), (through(p2_on_bytes), p2_on_bytes, p2_on_bytes.stats,
                                                    stream[:len(text)])]
    for feed, decoder, stats, data in targets:
        pos, t = 0, 0.0
        while pos < len(data):
            cut = rng.randrange(1, 600)
            t += cut / 12 / RATE_HZ
            try:
                result.frames += feed(data[pos:pos + cut], t)
            except Exception as exc:   # the finding the suite exists for
                result.exceptions.append(f"{type(exc).__name__}: {exc}")
            pos += cut
            held = decoder.pending_bytes
            result.max_buffer_bytes = max(result.max_buffer_bytes, held)
            result.max_over_cap_bytes = max(result.max_over_cap_bytes, held - decoder.max_pending_bytes)
        result.errors += stats.errors
    return result


# ---------------------------------------------------------------- hostile peers on udpin

_LOG_LINE = re.compile(r"^\d\d:\d\d:\d\d imu-gateway (DEBUG|INFO|WARNING|ERROR|CRITICAL): ")
_STATUS_LINE = re.compile(r" frames, \d+ decoder errors")
FORGED_NAME = b"X\n13:00 ERR FAKE"


def _hostile_packets(rng: random.Random) -> tuple[list[bytes], list[bytes]]:
    """(never valid: garbage and broken MAVLink, valid MAVLink with forged text and unknown names)."""
    mav = mavlink2.MAVLink(None, srcSystem=250, srcComponent=190)
    heartbeat = bytes(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav))
    unknown_id = bytearray(heartbeat)
    unknown_id[7] = 0xF0
    broken = [bytes([rng.randrange(256)]), bytes(rng.randrange(256) for _ in range(60)), b"\xfd\xff" + bytes(20),
              heartbeat[:-2] + bytes([heartbeat[-2] ^ 0x55, heartbeat[-1]]), heartbeat[:-1], bytes(unknown_id)]
    valid = [heartbeat] + [bytes(mav.param_set_encode(1, 1, name, 1.0, 9).pack(mav))
                           for name in (FORGED_NAME, b"\x1b[2J\x1b[31mROOT", b"NO_SUCH_PARAM",
                                        bytes(rng.randrange(1, 256) for _ in range(16)))]
    valid.append(bytes(mav.command_long_encode(1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 1e6 / 7,
                                               0, 0, 0, 0, 0).pack(mav)))
    return broken, valid


def hostile_peers(datagrams: int = 10_000, ports: int = 200, seconds: float = 2.0, settle_s: float = 12.0,
                  seed: int = 5) -> dict:
    """``datagrams`` hostile datagrams from ``ports`` UDP ports to a udpin gateway over ``seconds``.

    Half the ports send only garbage and broken MAVLink (one byte, random bytes, a lying length, a bad
    CRC, a cut packet, an unknown id); the other half send the same, then valid MAVLink: a HEARTBEAT,
    PARAM_SETs whose names hold a newline, ANSI escapes or random bytes, a SET_MESSAGE_INTERVAL.
    Measured: the amplification factor (bytes sent to the ports before they sent a valid packet ÷ bytes
    they had sent), the log lines the flood triggered (its summaries included: ``settle_s`` after it,
    the gateway's own 5 s status line not counted), and log lines that are not the gateway's own.
    """
    rng = random.Random(seed)
    broken, valid = _hostile_packets(rng)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(ports)]
    for s in socks:      # bound before the gateway's port is chosen, so that none of them is given it
        s.setblocking(False)
        s.bind(("127.0.0.1", 0))
    port = free_port()
    gateway = Gateway(["--out", f"udpin:127.0.0.1:{port}"], workdir())
    sent_before = [0] * ports          # bytes each port sent before its first valid packet
    got_before = [0] * ports           # bytes it received before it sent that packet
    got_after = [0] * ports
    admitted = [False] * ports

    def drain() -> None:
        for i, s in enumerate(socks):
            while True:
                try:
                    data, source = s.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                if source != ("127.0.0.1", port):
                    # another gateway still sending to a client whose port this socket was given again
                    # (the suite runs many at once): not this gateway's amplification
                    continue
                n = len(data)
                if admitted[i]:
                    got_after[i] += n
                else:
                    got_before[i] += n

    try:
        gateway.wait_for_log("-> udpin:")
        time.sleep(0.5)
        lines_before = len(gateway.stderr().splitlines())
        start = time.monotonic()
        for k in range(datagrams):
            i = k % ports
            mixed, turn = i % 2 == 1, k // ports
            data = (valid[turn % len(valid)] if mixed and turn >= 2 else broken[rng.randrange(len(broken))])
            if mixed and turn >= 2 and not admitted[i]:
                drain()
                admitted[i] = True
            if not admitted[i]:
                sent_before[i] += len(data)
            socks[i].sendto(data, ("127.0.0.1", port))
            if k % ports == ports - 1:
                drain()
                time.sleep(max(0.0, start + seconds * (k + 1) / datagrams - time.monotonic()))
        end = time.monotonic() + settle_s
        while time.monotonic() < end:
            drain()
            time.sleep(0.05)
        lines = gateway.stderr().splitlines()[lines_before:]
    finally:
        gateway.stop()
        for s in socks:
            s.close()
    triggered = [line for line in lines if not _STATUS_LINE.search(line)]
    never_valid = range(0, ports, 2)
    return {
        "amplification": sum(got_before) / max(1, sum(sent_before)),
        "bytes_in_before_valid": sum(sent_before), "bytes_out_before_valid": sum(got_before),
        "never_valid_ports_got": sum(got_before[i] + got_after[i] for i in never_valid),
        "bytes_out_after_valid": sum(got_after),
        "log_lines": len(triggered), "forged_lines": [line for line in lines if not _LOG_LINE.match(line)],
        "escape_bytes": sum(line.count("\x1b") for line in lines), "lines": triggered,
    }


# ---------------------------------------------------------------- garbage is not a recording

BROAD_DIR = GATEWAY_ROOT.parent / "shared" / "datasets" / "broad"
BROAD_EXCERPT = GATEWAY_ROOT / "tests" / "data" / "broad_06_excerpt.mat"


def _replay_exit(path: Path) -> tuple[int, str]:
    done = subprocess.run([sys.executable, "-m", "gateway.cli", "replay", str(path), "--speed", "0", "--out",
                           f"tlog:{path.with_suffix('.tlog')}", "-q"], cwd=GATEWAY_ROOT, capture_output=True,
                          text=True, timeout=600, env=dict(os.environ, HOME=str(path.parent)))
    return done.returncode, (done.stderr.strip().splitlines() or [""])[-1]


def random_replays(files: int = 20, smallest: int = 1_000, largest: int = 10_000_000, seed: int = 9) -> dict:
    """``replay`` of ``files`` files of random bytes, sizes spaced evenly in log from ``smallest`` to ``largest``."""
    rng = random.Random(seed)
    folder = workdir()
    results = []
    for k in range(files):
        size = int(round(smallest * (largest / smallest) ** (k / max(1, files - 1))))
        path = folder / f"random-{k}.bin"
        path.write_bytes(rng.randbytes(size))
        code, last = _replay_exit(path)
        results.append((size, code, last))
        path.unlink()
    return {"exit_1": sum(code == 1 for _, code, _ in results), "files": files, "results": results}


def real_recordings(limit: int | None = None) -> list[tuple[str, np.ndarray]]:
    """Real IMU recordings as the board's counts: the BROAD trials (their excerpt in tests/data without them)."""
    from fusion.recordings import read_broad
    paths = sorted(BROAD_DIR.glob("*.mat")) or [BROAD_EXCERPT]
    calibration = load_board("ts2").calibration("4g")
    return [(p.stem, read_broad(p).counts(calibration)) for p in paths[:limit]]


def corrupted_real_replays(share: float = 0.01, seed: int = 3, limit: int | None = None) -> dict:
    """Real recordings written as raw serial bytes with ``share`` of their bytes replaced: ``replay``'s exit
    status, and the share of their frames that came out as samples."""
    folder = workdir()
    rows = []
    for name, counts in real_recordings(limit):
        frames = [encode_protocol1(c, i % 256) for i, c in enumerate(counts.astype(int).tolist())]
        stream, _ = corrupt(frames, share, seed)
        path = folder / f"{name}.bin"
        path.write_bytes(stream)
        code, last = _replay_exit(path)
        # no publisher (no railing reports); its decoder's ``frames`` are the samples that went on
        pipeline = build_pipeline(load_config(None, {}), load_board("ts2").calibration("4g"), None)
        for start in range(0, len(stream), 4096):
            pipeline.feed(stream[start:start + 4096])
        pipeline.flush()
        rows.append({"name": name, "frames": len(frames), "kept": pipeline.stats.frames / len(frames),
                     "exit": code,
                     "frame_share": pipeline.frame_share, "last": last})
        path.unlink()
    return {"source": "BROAD" if BROAD_DIR.is_dir() else "tests/data excerpt", "rows": rows}


def garbage_on_a_live_link(seconds: float = 10.0, share: float | None = None, seed: int = 13) -> dict:
    """A pty serial device carrying random bytes (``share`` None) or frames with ``share`` of their bytes
    replaced: the ATTITUDE a ground station gets, and when the first came."""
    rng = random.Random(seed)
    device = PtyDevice(workdir() / "ttyHOSTILE")
    listener = Listener()
    gateway = Gateway(["--source", device.source, "--out", listener.url], workdir())
    _, frames = flight_frames(seconds + 1.0, seed=seed)
    stream = rng.randbytes(len(frames) * 12) if share is None else corrupt(frames, share, seed)[0]
    try:
        gateway.wait_for_log("-> udpout:")
        start, start_wall_s = time.monotonic(), time.time()
        per_read = 12 * 10
        for k in range(0, len(stream), per_read):       # ten frames' worth each 1/51 s, as a 115200 baud link
            device.write(stream[k:k + per_read])
            listener.collect(start + (k + per_read) / 12 / RATE_HZ)
            if time.monotonic() - start > seconds:
                break
        listener.collect(time.monotonic() + 0.5)
        attitudes = listener.of("ATTITUDE")
        first_s = attitudes[0].t_ns / 1e9 - start_wall_s if attitudes else None
    finally:
        gateway.stop()
        device.close()
        listener.close()
    return {"attitude": len(attitudes), "seconds": seconds, "first_attitude_s": first_s,
            "heartbeats": len(listener.of("HEARTBEAT")), "log": gateway.stderr()}


# ---------------------------------------------------------------- counters and damaged values

def damaged_counter_shift(seconds: float = 20.0, at_frame: int = 2000) -> dict:
    """IMU time at the end of a raw replay and a capture replay, with one counter byte changed vs clean."""
    _, frames = flight_frames(seconds, seed=4)
    damaged = list(frames)
    body = bytearray(damaged[at_frame])
    counter, new = body[1], (body[1] + 100) & 0xFF     # it jumps, and the next frame comes straight back
    assert counter < ESCAPE and new < ESCAPE, "pick a frame whose counter and its damage are plain bytes"
    body[1] = new
    damaged[at_frame] = bytes(body)
    out = {}
    for name, track in (("raw", False), ("capture", True)):
        ends = []
        for stream in (frames, damaged):
            pipeline = _pipeline(track_arrivals=track)
            for start in range(0, len(stream), 10):   # reads of ~10 frames, arriving on time
                pipeline.feed(b"".join(stream[start:start + 10]), (start + 10) / RATE_HZ if track else None)
            ends.append((pipeline.t_s, pipeline.stats))
        out[name] = {"shift_s": ends[1][0] - ends[0][0], "dropped": ends[1][1].dropped,
                     "bad_counter": ends[1][1].bad_counter}
    return out


def corrupt(frames: list[bytes], share: float, seed: int) -> tuple[bytes, list[bool]]:
    """Replace ``share`` of the bytes at random; which frames had a byte replaced."""
    rng = random.Random(seed)
    out, damaged = bytearray(), []
    for frame in frames:
        piece = bytearray(frame)
        hit = False
        for i in range(len(piece)):
            if rng.random() < share:
                new = rng.randrange(256)
                hit = hit or new != piece[i]
                piece[i] = new
        out += piece
        damaged.append(hit)
    return bytes(out), damaged


def corrupted_stream(seconds: float = 120.0, share: float = 0.01, seed: int = 7) -> dict:
    """Of the frames with a byte replaced, how many come out as samples with wrong values or counter."""
    block, frames = flight_frames(seconds, seed=seed)
    stream, damaged = corrupt(frames, share, seed)
    pipeline = _pipeline()
    cal = load_board("ts2").calibration("4g")     # the one _pipeline() calibrates with
    passed: list[tuple[int, ...]] = []
    pipeline.add_tap(lambda t, counts, sample, attitude: passed.append(counts))
    original = [Protocol1Decoder().feed(f)[0] for f in frames]
    for start in range(0, len(stream), 120):
        pipeline.feed(stream[start:start + 120])
    pipeline.flush()
    end_error_s = pipeline.t_s - (len(frames) - 1) / RATE_HZ
    # walk the output against the input: a sample equal to an input frame near where it should be
    # is that frame; anything else is a damaged frame that passed
    wrong, j = 0, 0
    worst = [0.0] * 6   # largest error a passed damaged sample carried, per channel (g, °/s)
    for counts in passed:
        for ahead in range(8):
            if j + ahead < len(original) and original[j + ahead].counts == counts:
                j += ahead + 1
                break
        else:
            wrong += 1
            if j < len(original):
                true = cal.apply(original[j].counts)
                worst = [max(w, abs(a - b)) for w, a, b in zip(worst, cal.apply(counts), true, strict=True)]
    stats = pipeline.stats
    n_damaged = sum(damaged)
    return {"frames": len(frames), "damaged": n_damaged, "passed_damaged": wrong, "end_error_s": end_error_s,
            "worst_accel_g": max(worst[:3]), "worst_rate_dps": max(worst[3:]),
            "share_passed": wrong / n_damaged if n_damaged else 0.0,
            "share_of_samples": wrong / len(passed) if passed else 0.0,
            "kinds": {k: v for k, v in stats.as_dict().items() if v and k not in ("frames", "garbage_bytes")}}


def clean_rejections(seconds: float = 30.0) -> dict[str, int]:
    """Frames of clean simulated flights the screen or the counter check rejected, per scenario."""
    out = {}
    for name in SCENARIOS:
        _, frames = flight_frames(seconds, seed=9, scenario=name)
        pipeline = _pipeline()
        pipeline.feed(b"".join(frames))
        out[name] = pipeline.stats.errors + pipeline.stats.dropped
    return out


# ---------------------------------------------------------------- the device, live

class Feeder(threading.Thread):
    """Frames at 510 Hz into the pty whenever the device is there (a real IMU does not wait)."""

    def __init__(self, device: PtyDevice, frames: list[bytes]) -> None:
        super().__init__(daemon=True)
        self.device, self.frames = device, frames
        self.lock = threading.Lock()
        self.halt = threading.Event()
        self.sent = 0
        self.sent_at: list[float] = []   # monotonic time of each frame written

    def run(self) -> None:
        t0 = time.monotonic()
        k = 0
        while not self.halt.is_set() and k < len(self.frames):
            due = t0 + (k + 1) / RATE_HZ
            if (left := due - time.monotonic()) > 0:
                self.halt.wait(left)
            with self.lock:
                master = self.device.master
                if master is not None:
                    try:
                        os.write(master, self.frames[k])
                        self.sent += 1
                    except OSError:   # full (nobody reading) or going away: the frame is lost, as on air
                        pass
            self.sent_at.append(time.monotonic())
            k += 1

    def stop(self) -> None:
        self.halt.set()
        self.join(5)


def vanish_and_return(cycles: int, up_s: float = 1.5, down_s: float = 1.0) -> dict:
    """The device vanishes and comes back ``cycles`` times; seconds from its return to the next ATTITUDE."""
    folder = workdir()
    device, listener = PtyDevice(folder / "ttyIMU"), Listener()
    _, frames = flight_frames(cycles * (up_s + down_s) + 10)
    gateway = Gateway(["--source", device.source, "--out", listener.url], folder)
    feeder = Feeder(device, frames)
    try:
        listener.wait_for("HEARTBEAT", 20.0)
        feeder.start()
        listener.wait_for("ATTITUDE", 5.0)
        back_s, unhealthy_seen = [], []
        for _ in range(cycles):
            listener.collect(time.monotonic() + up_s)
            with feeder.lock:
                device.vanish()
            listener.clear()
            listener.collect(time.monotonic() + down_s)
            unhealthy_seen.append(any(rx.msg.onboard_control_sensors_health & SENSORS_HEALTHY == 0
                                      for rx in listener.of("SYS_STATUS")))
            with feeder.lock:
                device.appear()
            t_back = time.monotonic()
            listener.wait_for("ATTITUDE", 5.0)
            back_s.append(time.monotonic() - t_back)
        return {"back_s": back_s, "unhealthy_during_outage": unhealthy_seen, "log": gateway.stderr()}
    finally:
        feeder.stop()
        gateway.stop()
        device.close()
        listener.close()


def start_before_device(absent_s: float = 2.5) -> dict:
    """The gateway starts with no device; seconds from the device appearing to the first ATTITUDE."""
    folder = workdir()
    device, listener = PtyDevice(folder / "ttyIMU", present=False), Listener()
    _, frames = flight_frames(absent_s + 10)
    gateway = Gateway(["--source", device.source, "--out", listener.url], folder)
    feeder = Feeder(device, frames)
    try:
        gateway.wait_for_log("waiting for it")
        listener.collect(time.monotonic() + absent_s)
        waiting: list[Any] = [rx.msg for rx in listener.received]
        with feeder.lock:
            device.appear()
        t_appear = time.monotonic()
        feeder.start()
        listener.wait_for("ATTITUDE", 5.0)
        return {"wait_s": time.monotonic() - t_appear,
                "heartbeats_while_absent": sum(m.get_type() == "HEARTBEAT" for m in waiting),
                "unhealthy_while_absent": all(m.onboard_control_sensors_health & SENSORS_HEALTHY == 0
                                              for m in waiting if m.get_type() == "SYS_STATUS"),
                "log": gateway.stderr()}
    finally:
        feeder.stop()
        gateway.stop()
        device.close()
        listener.close()


def kill9_while_recording(seconds: float = 3.0) -> dict:
    """SIGKILL a recording gateway; seconds of what was written before the kill missing from the capture."""
    folder = workdir()
    device, listener = PtyDevice(folder / "ttyIMU"), Listener()
    capture = folder / "flight.imucap"
    _, frames = flight_frames(seconds + 10)
    gateway = Gateway(["--source", device.source, "--out", listener.url, "--record", str(capture)], folder)
    feeder = Feeder(device, frames)
    try:
        listener.wait_for("HEARTBEAT", 20.0)
        listener.collect(time.monotonic() + 0.2)   # the port is open: from here every byte is read
        feeder.start()
        listener.collect(time.monotonic() + seconds)
        with feeder.lock:
            sent = feeder.sent
            gateway.kill()
            unread = _drain(device.slave)   # still in the pty: never read, so never the gateway's to keep
    finally:
        feeder.stop()
        gateway.stop()
        device.close()
        listener.close()
    decoder = Protocol1Decoder()
    recorded = sum(len(decoder.feed(data)) for _, data in iter_capture_chunks(str(capture)))
    not_read = unread.count(END)
    return {"sent": sent, "recorded": recorded, "not_read": not_read,
            "lost_s": (sent - not_read - recorded) / RATE_HZ}


def _drain(fd: int | None) -> bytes:
    """What is waiting to be read on ``fd``."""
    if fd is None:
        return b""
    os.set_blocking(fd, False)
    chunks = []
    while True:
        try:
            chunk = os.read(fd, 65536)
        except (BlockingIOError, OSError):
            break
        if not chunk:
            break
        chunks.append(chunk)
    return b"".join(chunks)


def rss_soak(seconds: float, warmup_s: float = 5.0) -> dict:
    """RSS of a gateway at 510 Hz on the pty after ``warmup_s`` and after ``seconds`` more."""
    folder = workdir()
    device, listener = PtyDevice(folder / "ttyIMU"), Listener()
    _, frames = flight_frames(warmup_s + seconds + 5)
    gateway = Gateway(["--source", device.source, "--out", listener.url], folder)
    feeder = Feeder(device, frames)
    try:
        listener.wait_for("HEARTBEAT", 20.0)
        feeder.start()
        listener.collect(time.monotonic() + warmup_s)
        listener.clear()
        first = gateway.rss_kb()
        samples = [first]
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            listener.collect(min(end, time.monotonic() + 5.0))
            listener.clear()
            samples.append(gateway.rss_kb())
        return {"first_kb": first, "last_kb": samples[-1], "max_kb": max(samples),
                "growth_mb": (samples[-1] - first) / 1024}
    finally:
        feeder.stop()
        gateway.stop()
        device.close()
        listener.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bytes", type=int, default=1_000_000)
    parser.add_argument("--cycles", type=int, default=10)
    parser.add_argument("--soak-s", type=float, default=120.0)
    args = parser.parse_args()

    print(f"fault suite; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    h = hostile_peers()
    print(f"  hostile peers on udpin, 10,000 datagrams from 200 ports: amplification "
          f"{h['amplification']:.3f} ({h['bytes_out_before_valid']} bytes sent to ports before their first valid "
          f"packet, for {h['bytes_in_before_valid']} received; the 100 ports that never sent one got "
          f"{h['never_valid_ports_got']} bytes); {h['log_lines']} log lines triggered (goal <= 20), "
          f"{len(h['forged_lines'])} forged, {h['escape_bytes']} ESC bytes in the log")
    r = random_replays()
    print(f"  random-file replays, 1 kB to 10 MB: exit 1 for {r['exit_1']} of {r['files']} (goal {r['files']}); "
          + ", ".join(f"{size / 1e3:g} kB: {code}" for size, code, _ in r["results"] if code != 1))
    c1 = corrupted_real_replays()
    kept = [row["kept"] for row in c1["rows"]]
    print(f"  {c1['source']} recordings as raw bytes, 1 % of bytes replaced: replay exit 0 for "
          f"{sum(row['exit'] == 0 for row in c1['rows'])} of {len(kept)}; frames kept as samples "
          f"{100 * min(kept):.1f}-{100 * max(kept):.1f} % (mean {100 * sum(kept) / len(kept):.1f} %); bytes in frames "
          f"{100 * min(row['frame_share'] for row in c1['rows']):.1f} % at least (the rule: 50 %)")
    for label, share in (("random bytes", None), ("frames with 1 % of bytes replaced", 0.01)):
        g = garbage_on_a_live_link(share=share)
        first = "never" if g["first_attitude_s"] is None else f"{g['first_attitude_s']:.2f} s after the first byte"
        print(f"  live pty, {g['seconds']:g} s of {label}: {g['attitude']} ATTITUDE (first {first}), "
              f"{g['heartbeats']} HEARTBEAT")
    f = fuzz(args.bytes)
    print(f"  hostile bytes     {f.bytes_fed:,} bytes: {f.frames:,} samples, {f.errors:,} rejected attempts, "
          f"{len(f.exceptions)} exceptions, decoder buffer at most {f.max_buffer_bytes} bytes "
          f"({'within' if f.max_over_cap_bytes <= 0 else 'PAST'} its one-frame cap)")
    shift = damaged_counter_shift()
    for name, s in shift.items():
        print(f"  1 damaged counter ({name} replay): time shift {1000 * s['shift_s']:+.1f} ms, "
              f"{s['dropped']} dropped, {s['bad_counter']} bad counter")
    c = corrupted_stream()
    print(f"  1 % of bytes replaced: {c['damaged']} of {c['frames']} frames damaged, {c['passed_damaged']} passed "
          f"as samples = {100 * c['share_passed']:.2f} % of the damaged frames, "
          f"{100 * c['share_of_samples']:.2f} % of the samples; counted: "
          + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in c["kinds"].items())
          + f"; IMU time at the end off by {1000 * c['end_error_s']:+.1f} ms; the worst damage that passed: "
          f"{c['worst_accel_g']:.2f} g, {c['worst_rate_dps']:.1f} °/s on one sample")
    clean = clean_rejections()
    print("  clean flights, frames rejected: " + ", ".join(f"{k} {v}" for k, v in clean.items()))
    v = vanish_and_return(args.cycles)
    print(f"  device vanishes and returns ×{args.cycles}: back after "
          + " ".join(f"{s:.2f}" for s in v["back_s"]) + f" s (max {max(v['back_s']):.2f} s); SYS_STATUS unhealthy "
          f"during {sum(v['unhealthy_during_outage'])}/{args.cycles} outages")
    w = start_before_device()
    print(f"  started before its device: {w['heartbeats_while_absent']} HEARTBEAT while absent (sensors unhealthy: "
          f"{w['unhealthy_while_absent']}); first ATTITUDE {w['wait_s']:.2f} s after the device appeared")
    k = kill9_while_recording()
    print(f"  kill -9 while recording: {k['sent']} frames written, {k['not_read']} still unread in the pty, "
          f"{k['recorded']} in the capture: {1000 * k['lost_s']:.0f} ms of what the gateway read lost")
    r = rss_soak(args.soak_s)
    print(f"  RSS over {args.soak_s:g} s at 510 Hz: {r['first_kb'] / 1024:.1f} → {r['last_kb'] / 1024:.1f} MB "
          f"(max {r['max_kb'] / 1024:.1f}), growth {r['growth_mb']:+.2f} MB")


if __name__ == "__main__":
    main()
