"""Per-frame cost of each pipeline stage: decode, clock, screen, calibrate, fuse, publish (µs per frame).

    .venv/bin/python bench/pipeline.py [--seconds 60] [--estimator NAME]

Runs a simulated flight through each stage alone, on the same frames, so each
figure is that stage's own cost; "publish" sends real UDP datagrams to a
socket on 127.0.0.1 at the default message rates.
"""

from __future__ import annotations

import argparse
import socket
import time

from fusion.boards import load_board
from fusion.estimators import DEFAULT_ESTIMATOR, make_estimator
from fusion.estimators.base import Attitude
from fusion.sim import SCENARIOS, FlightSimulator
from gateway.clock import SampleClock
from gateway.framing import Protocol1Decoder
from gateway.links.sim import encode_block
from gateway.mavlink.endpoints import open_endpoint
from gateway.mavlink.packer import Identity
from gateway.mavlink.publisher import Publisher
from gateway.mavlink.schedule import DEFAULT_RATES_HZ
from gateway.screen import FrameScreen

RATE_HZ = 510.0


def per_frame_us(run, n: int, repeats: int = 3) -> float:
    """Best of ``repeats`` runs, µs per frame."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def stage_costs(seconds: float, estimator: str) -> tuple[int, dict[str, float]]:
    """(frames, µs per frame of each stage) on ``seconds`` of simulated flight."""
    cal = load_board("ts2").calibration("4g")
    block = FlightSimulator(SCENARIOS["flight"], cal, RATE_HZ, seed=1).next_block(int(seconds * RATE_HZ))
    data = encode_block(block)
    n = len(block.t_s)
    chunks = [data[i:i + 4096] for i in range(0, len(data), 4096)]

    def decode():
        decoder = Protocol1Decoder()
        return [f for chunk in chunks for f in decoder.feed(chunk)]

    frames = decode()
    assert len(frames) == n
    counts = [f.counts for f in frames]
    samples = [cal.apply(c) for c in counts]
    dt = 1.0 / RATE_HZ

    counters = [f.counter for f in frames]

    def clock():
        stamp = SampleClock(RATE_HZ).stamp
        for counter in counters:
            stamp(counter)

    def screen():
        accept = FrameScreen(cal, Protocol1Decoder().stats, RATE_HZ).accept
        for c in counts:
            accept(c)

    def calibrate():
        apply = cal.apply
        for c in counts:
            apply(c)

    attitudes: list[Attitude] = []

    def fuse():
        fusion = make_estimator(estimator)
        update = fusion.update
        attitudes[:] = [update(s, dt) for s in samples]

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    endpoint = open_endpoint(f"udpout:127.0.0.1:{sink.getsockname()[1]}")

    def publish():
        publisher = Publisher(Identity.for_component("vehicle", 1), [endpoint], RATE_HZ, DEFAULT_RATES_HZ,
                              Protocol1Decoder().stats)
        on_sample = publisher.on_sample
        for i in range(n):
            on_sample(i * dt, counts[i], samples[i], attitudes[i])
        # drain so the socket buffer never drops (and the kernel's cost is not hidden)
        sink.setblocking(False)
        try:
            while True:
                sink.recv(65536)
        except BlockingIOError:
            pass

    results = {"decode": per_frame_us(decode, n), "clock": per_frame_us(clock, n),
               "screen": per_frame_us(screen, n), "calibrate": per_frame_us(calibrate, n)}
    results["fuse"] = per_frame_us(fuse, n)
    results["publish"] = per_frame_us(publish, n)
    return n, results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--estimator", default=DEFAULT_ESTIMATOR)
    args = parser.parse_args()
    n, results = stage_costs(args.seconds, args.estimator)
    total = sum(results.values())
    print(f"{n} frames ({args.seconds:g} s at {RATE_HZ:g} Hz), estimator {args.estimator}")
    for stage, us in results.items():
        print(f"  {stage:<10} {us:6.2f} µs/frame")
    print(f"  {'total':<10} {total:6.2f} µs/frame  = {total * RATE_HZ / 1e4:.2f} % of a core at {RATE_HZ:g} Hz, "
          f"{1e6 / total / RATE_HZ:.0f}x real time")


if __name__ == "__main__":
    main()
