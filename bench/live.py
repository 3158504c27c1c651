"""The live gateway measured from outside: CPU, latency, sustained frame rate, beside the pipeline's cost.

    .venv/bin/python -m bench.live [--seconds 20] [--sustained-frames 200000]

A pty stands in for the serial port and the gateway runs as a user starts it
(default estimator and message rates, ``udpout`` to a socket here). Figures:

- **CPU % of one core** for the whole gateway process at 510 Hz, from
  /proc/PID/stat over the steady part of the feed: on the pty (one frame per
  write), on the pty in bursts of ten, and on the built-in simulator;
- **latency** from the write of a frame's end byte into the pty to the kernel's
  receive time of its ATTITUDE datagram (SO_TIMESTAMPNS, both CLOCK_REALTIME),
  p50/p99/max, for single-frame writes and for bursts of ten frames per write;
  a datagram is matched to its frame by the publisher's schedule (ATTITUDE on
  samples ceil(k · 510/50)), which the gateway's count of no lost or rejected
  frame confirms;
- **sustained rate**: frames written as fast as the pty takes them; frames per
  second until the last frame's ATTITUDE, and the gateway's own count of
  frames and drops at the end;
- the pipeline's own per-frame cost (bench/pipeline.py's stages), in the same run, in a tight
  loop and paced at 510 Hz in this process (a sleep per frame: the floor for one wake per frame).

Other processes on the machine move these figures: the load average is printed.
``IMU_GATEWAY_ROOT=/path/to/another/checkout`` measures that checkout's gateway
instead (before/after comparisons on the same machine).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import threading
import time

from bench.pipeline import stage_costs
from fusion.boards import load_board
from fusion.estimators import DEFAULT_ESTIMATOR
from gateway.config import load_config
from gateway.pipeline import build_pipeline
from harness.device import RATE_HZ, PtyDevice, flight_frames
from harness.listeners import Listener
from harness.process import Gateway, workdir

ATTITUDE_HZ = 50.0
_ATTITUDE_ID = 30


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q / 100 * len(ordered)))]


def attitude_samples(count: int, rate_hz: float = RATE_HZ, attitude_hz: float = ATTITUDE_HZ) -> list[int]:
    """The sample indices ATTITUDE goes out on, as the publisher schedules it (from the schedule, not now)."""
    every, at = max(1.0, rate_hz / attitude_hz), 0.0
    out: list[int] = []
    while len(out) < count:
        index = math.ceil(at)
        out.append(index)
        at = max(at + every, index + 0.5)
    return out


def start_on_pty(device: PtyDevice, listener: Listener, folder, *extra: str) -> Gateway:
    """A gateway on the pty, heartbeating (the port is open) before any frame is written."""
    gateway = Gateway(["--source", device.source, "--out", listener.url, *extra], folder)
    listener.wait_for("HEARTBEAT", 20.0)
    listener.collect(time.monotonic() + 0.2)
    listener.clear()
    return gateway


def paced_feed(device: PtyDevice, frames: list[bytes], per_write: int) -> list[int]:
    """``frames`` at 510 Hz, ``per_write`` frames per write; the CLOCK_REALTIME ns each write ended."""
    written = []
    t0 = time.monotonic()
    for start in range(0, len(frames), per_write):
        due = t0 + (start + per_write) / RATE_HZ
        while (left := due - time.monotonic()) > 0:
            time.sleep(left)
        device.write(b"".join(frames[start:start + per_write]))
        written.append(time.time_ns())
    return written


def live_run(frames: list[bytes], per_write: int, warmup_s: float = 2.0) -> dict:
    """CPU % and latencies (ms) of one paced feed on the pty."""
    folder = workdir()
    device, listener = PtyDevice(folder / "ttyIMU"), Listener()
    gateway = start_on_pty(device, listener, folder)
    done = threading.Event()
    collector = threading.Thread(target=listener.collect, args=(time.monotonic() + len(frames) / RATE_HZ + 30,
                                                                lambda rx: done.is_set()), daemon=True)
    collector.start()
    cpu: list[float] = []
    timer = threading.Timer(warmup_s, lambda: cpu.append(gateway.cpu_s()))
    timer.start()
    t_cpu0 = time.monotonic() + warmup_s
    written = paced_feed(device, frames, per_write)
    cpu_end, t_cpu1 = gateway.cpu_s(), time.monotonic()
    time.sleep(0.3)
    done.set()
    listener.wait_for("HEARTBEAT", 3.0)    # wakes the collector so it sees ``done``
    collector.join(5)
    gateway.stop()
    device.close()
    listener.close()
    attitude = listener.of("ATTITUDE")
    schedule = attitude_samples(len(attitude))
    # the schedule counts samples published: it holds while no frame is lost or rejected, which
    # the gateway's own counts at the end confirm (the time stamps do not: a stall of the machine
    # over 0.5 s is bridged by the clock as an outage)
    latencies = [(rx.t_ns - written[k // per_write]) / 1e6
                 for rx, k in zip(attitude, schedule, strict=True) if k < len(frames)]
    return {"cpu_pct": 100 * (cpu_end - cpu[0]) / (t_cpu1 - t_cpu0), "latencies_ms": latencies,
            "attitude": len(attitude), **final_counts(gateway)}


def final_counts(gateway: Gateway) -> dict[str, int]:
    """The gateway's own frame, error and drop counts from its last log line."""
    stopped = re.search(r"stopped: (\d+) frames, (\d+) decoder errors.*?, (\d+) dropped", gateway.stderr())
    frames, errors, dropped = (int(g) for g in stopped.groups()) if stopped else (-1, -1, -1)
    return {"gateway_frames": frames, "errors": errors, "dropped": dropped}


def paced_pipeline_us(frames: list[bytes]) -> float:
    """CPU µs per frame of the pipeline alone, in this process, one frame per 1/510 s sleep.

    The floor for any loop that wakes once per frame: caches go cold between frames (other
    processes run), so a frame costs several times its cost in a tight loop.
    """
    pipeline = build_pipeline(load_config(None, {}), load_board("ts2").calibration("4g"), [], track_arrivals=True)
    c0, t0 = time.process_time(), time.monotonic()
    for k, frame in enumerate(frames):
        while (left := t0 + (k + 1) / RATE_HZ - time.monotonic()) > 0:
            time.sleep(left)
        pipeline.feed(frame, time.monotonic() - t0)
    return (time.process_time() - c0) / len(frames) * 1e6


def sim_cpu(seconds: float) -> float:
    """CPU % of the gateway on its built-in simulator (``run``'s default source)."""
    folder = workdir()
    listener = Listener()
    gateway = Gateway(["--out", listener.url], folder)
    listener.wait_for("ATTITUDE", 20.0)
    listener.collect(time.monotonic() + 1.0)
    cpu0, t0 = gateway.cpu_s(), time.monotonic()
    listener.collect(t0 + seconds)
    pct = 100 * (gateway.cpu_s() - cpu0) / (time.monotonic() - t0)
    gateway.stop()
    listener.close()
    return pct


def sustained(n_frames: int) -> dict:
    """Frames written as fast as the pty takes them: the rate the gateway keeps up with, and its counts."""
    _, frames = flight_frames(n_frames / RATE_HZ, seed=3)
    folder = workdir()
    device, listener = PtyDevice(folder / "ttyIMU"), Listener()
    gateway = start_on_pty(device, listener, folder)
    expected = sum(1 for k in attitude_samples(n_frames // 5) if k < n_frames)
    seen = [0, 0]   # ATTITUDE datagrams, monotonic ns of the last

    def count() -> None:
        deadline = time.monotonic() + 120
        sock = listener.sock
        sock.settimeout(0.5)
        while seen[0] < expected and time.monotonic() < deadline:
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue
            # one MAVLink 2 packet per datagram; message id in bytes 7-9
            if len(data) > 9 and data[0] == 0xFD and int.from_bytes(data[7:10], "little") == _ATTITUDE_ID:
                seen[0] += 1
                seen[1] = time.monotonic_ns()

    counter = threading.Thread(target=count, daemon=True)
    counter.start()
    data = b"".join(frames)
    t0 = time.monotonic_ns()
    for start in range(0, len(data), 4096):
        device.write(data[start:start + 4096], timeout_s=30)
    t_written = time.monotonic_ns()
    counter.join(130)
    gateway.stop()
    device.close()
    listener.close()
    return {"frames": n_frames, "rate_fps": n_frames / ((seen[1] - t0) / 1e9) if seen[0] == expected else 0.0,
            "write_fps": n_frames / ((t_written - t0) / 1e9), "attitude": seen[0], "expected": expected,
            **final_counts(gateway)}


def report_latency(name: str, run: dict) -> None:
    lat = run["latencies_ms"]
    print(f"  {name:<22} CPU {run['cpu_pct']:5.2f} % of a core; ATTITUDE latency p50 {percentile(lat, 50):.3f} ms, "
          f"p99 {percentile(lat, 99):.3f} ms, max {max(lat):.3f} ms ({len(lat)} datagrams; gateway counted "
          f"{run['gateway_frames']} frames, {run['errors']} errors, {run['dropped']} dropped)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each paced feed")
    parser.add_argument("--sustained-frames", type=int, default=200_000)
    args = parser.parse_args()

    print(f"live gateway, estimator {DEFAULT_ESTIMATOR}, default rates; load average before: "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
    n, stages = stage_costs(10.0, DEFAULT_ESTIMATOR)
    total_us = sum(stages.values())
    print(f"  pipeline alone         {total_us:.2f} µs/frame ({', '.join(f'{k} {v:.2f}' for k, v in stages.items())})"
          f" = {total_us * RATE_HZ / 1e4:.2f} % of a core at {RATE_HZ:g} Hz")
    _, frames = flight_frames(args.seconds)
    paced_us = paced_pipeline_us(frames[:int(5 * RATE_HZ)])
    print(f"  pipeline alone, paced  {paced_us:.1f} µs/frame with a sleep per frame = "
          f"{paced_us * RATE_HZ / 1e4:.2f} % of a core (the floor for one wake per frame)")
    report_latency("pty, 1 frame/write", live_run(frames, 1))
    report_latency("pty, 10 frames/write", live_run(frames, 10))
    print(f"  sim (run's default)    CPU {sim_cpu(args.seconds):5.2f} % of a core")
    s = sustained(args.sustained_frames)
    print(f"  sustained on the pty   {s['rate_fps']:,.0f} frames/s to the last ATTITUDE "
          f"({s['attitude']}/{s['expected']}"
          f" ATTITUDE; written at {s['write_fps']:,.0f} frames/s); gateway counted {s['gateway_frames']} of "
          f"{s['frames']} frames, {s['errors']} errors, {s['dropped']} dropped")
    print(f"  load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
