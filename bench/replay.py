"""Benchmark: a one-hour simulated flight replayed ``--speed 0`` to a tlog.

Makes the flight with the simulator (block by block, streamed to a capture
file with 20 ms chunks as a live link delivers them), replays it with the
default estimator and message rates in a child process, and samples the
child's RSS as the tlog grows, to compare memory after the first minute of
flight with memory at the last. Targets: ≥ 100× real time
(≤ 36 s for the hour) and RSS growth < 5 MB.

    python bench/replay.py                   # the one-hour figure
    python bench/replay.py --minutes 5 --profile   # where the time goes
    python bench/replay.py --estimator angular-kalman
"""

from __future__ import annotations

import argparse
import cProfile
import math
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import time

from fusion.boards import load_board
from fusion.estimators import DEFAULT_ESTIMATOR
from fusion.sim import SCENARIOS, FlightSimulator, SimBlock
from gateway.files.capture import CaptureHeader, CaptureWriter
from gateway.links.sim import encode_block

RATE_HZ = 510.0
CHUNK_S = 0.02            # a live read every 20 ms
BLOCK_FRAMES = 51_000     # simulated 100 s at a time
TARGET_SPEEDUP = 100.0
TARGET_RSS_GROWTH_MB = 5.0
_SAMPLE_EVERY_S = 0.05


def make_flight(path: str, minutes: float) -> int:
    """Write a simulated flight as a capture; returns its frames."""
    calibration = load_board("ts2").calibration("4g")
    simulator = FlightSimulator(SCENARIOS["flight"], calibration, RATE_HZ, seed=1)
    writer = CaptureWriter(path, CaptureHeader("ts2", "4g", 1, None, RATE_HZ, 1_800_000_000.0))
    total = int(minutes * 60 * RATE_HZ)
    written = tick = 0
    while written < total:
        block = simulator.next_block(min(BLOCK_FRAMES, total - written))
        n, start = len(block.t_s), 0
        while start < n:
            # the frames sampled before the next 20 ms read
            tick += 1
            stop = min(n, math.ceil(tick * CHUNK_S * RATE_HZ) - written)
            piece = SimBlock(*(column[start:stop] for column in block))
            writer.write(encode_block(piece), tick * CHUNK_S)
            start = stop
        written += n
    writer.close()
    return total


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def replay_command(capture: str, tlog: str, estimator: str) -> list[str]:
    return [sys.executable, "-m", "gateway.cli", "replay", capture, "--speed", "0", "--out", f"tlog:{tlog}",
            "--estimator", estimator, "-q"]


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def measure(capture: str, tlog: str, flight_s: float, estimator: str) -> None:
    """Replay in a child; RSS against tlog size, which grows with flight time."""
    samples: list[tuple[int, float]] = []
    started, cpu_before = time.perf_counter(), _children_cpu_s()
    child = subprocess.Popen(replay_command(capture, tlog, estimator), stdout=subprocess.PIPE, text=True)
    while child.poll() is None:
        try:
            samples.append((os.path.getsize(tlog) if os.path.exists(tlog) else 0, _rss_mb(child.pid)))
        except (FileNotFoundError, ProcessLookupError):
            break
        time.sleep(_SAMPLE_EVERY_S)
    elapsed = time.perf_counter() - started
    out = child.communicate()[0].strip()
    cpu_s = _children_cpu_s() - cpu_before
    if child.returncode:
        sys.exit(f"replay failed with status {child.returncode}: {out}")
    final = os.path.getsize(tlog)
    minute = final * 60.0 / flight_s
    first = [rss for size, rss in samples if size >= minute]
    last = [rss for size, rss in samples if size >= final - minute]
    rss_first = first[0] if first else float("nan")
    rss_last = max(last) if last else float("nan")
    speedup = flight_s / elapsed
    print(out)
    print(f"estimator {estimator}; {flight_s / 60:.0f} min of flight replayed in {elapsed:.1f} s: "
          f"{speedup:.0f}x real time (target >= {TARGET_SPEEDUP:.0f}x); CPU {cpu_s:.1f} s "
          f"({flight_s / cpu_s:.0f}x, {cpu_s / (flight_s * RATE_HZ) * 1e6:.1f} µs a frame)")
    print(f"RSS after the first minute {rss_first:.1f} MB, at the end {rss_last:.1f} MB: "
          f"growth {rss_last - rss_first:+.1f} MB (target < {TARGET_RSS_GROWTH_MB:.0f} MB); tlog {final / 1e6:.1f} MB")


def profile(capture: str, tlog: str, estimator: str, top: int) -> None:
    """The same replay in this process under cProfile; top entries by own time."""
    from gateway.cli import main
    profiler = cProfile.Profile()
    profiler.runcall(main, replay_command(capture, tlog, estimator)[3:])
    pstats.Stats(profiler).sort_stats("tottime").print_stats(top)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="flight length (default 60)")
    parser.add_argument("--profile", action="store_true", help="profile the replay instead of timing it")
    parser.add_argument("--top", type=int, default=20, help="profile entries to show")
    parser.add_argument("--estimator", default=DEFAULT_ESTIMATOR,
                        help=f"estimator to replay with (default: the default, {DEFAULT_ESTIMATOR})")
    parser.add_argument("--dir", help="where the flight and tlog go (default: a temporary folder)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir) as folder:
        capture, tlog = os.path.join(folder, "flight.imucap"), os.path.join(folder, "flight.tlog")
        t0 = time.perf_counter()
        frames = make_flight(capture, args.minutes)
        print(f"made {frames} frames ({os.path.getsize(capture) / 1e6:.1f} MB capture) "
              f"in {time.perf_counter() - t0:.1f} s")
        if args.profile:
            profile(capture, tlog, args.estimator, args.top)
        else:
            measure(capture, tlog, frames / RATE_HZ, args.estimator)


if __name__ == "__main__":
    main()
