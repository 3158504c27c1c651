"""What the web view costs: the tap's time per sample, the gateway's CPU at 510 Hz without and with
the view (no page, one headless Chromium page), the page's update rate measured in the browser, and
the live loop's ATTITUDE rate while a page is stuck.

    .venv/bin/python bench/web.py [--seconds 20]

CPU is the gateway process's user+system time over the window (/proc/PID/stat), so other
processes on the machine change it less than wall-clock figures; the load average is printed.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

from harness.listeners import AttitudeListener
from harness.process import free_port, wait_for
from harness.web import WebGateway, browser_missing, close_browser, number, open_browser, read_page


def tap_cost_us(samples: int = 51_000) -> float:
    """WebTap.on_sample per sample, in this process, on the simulator's samples."""
    from fusion.boards import load_board
    from fusion.estimators import make_estimator
    from fusion.sim import SCENARIOS, FlightSimulator
    from gateway.config import load_config
    from gateway.pipeline import build_pipeline
    from gateway.web.tap import WebTap

    cfg = load_config(None, {})
    calibration = load_board(cfg.board).calibration(cfg.accel_range)
    pipeline = build_pipeline(cfg, calibration, None)
    block = FlightSimulator(SCENARIOS["hover"], calibration, cfg.rate_hz, 0).next_block(samples)
    rows = [(i / cfg.rate_hz, tuple(int(c) for c in counts), calibration.apply(counts))
            for i, counts in enumerate(block.counts.tolist())]
    attitude = make_estimator(cfg.estimator).update(rows[0][2], 1 / cfg.rate_hz)
    tap = WebTap(pipeline, cfg.rate_hz, cfg.estimator)
    start = time.perf_counter()
    for t_s, counts, sample in rows:
        tap.on_sample(t_s, counts, sample, attitude)
    return (time.perf_counter() - start) / samples * 1e6


def gateway_cpu(home: Path, seconds: float, web: bool, page: bool, stuck: bool = False) -> dict[str, float]:
    """CPU share of one core of a gateway on sim:flight over ``seconds``, and what else was measured."""
    web_port, out_port = free_port(socket.SOCK_STREAM), free_port()
    result: dict[str, float] = {}
    with AttitudeListener(out_port) as mav, WebGateway(home, web_port, out_port, "flight", web=web) as gateway:
        browser = open_browser() if page else None
        sockets = []
        try:
            if browser is not None:
                browser.get(gateway.url)
                wait_for(lambda: (number(read_page(browser)["link-rate"]) or 0) > 400, 30, "the page's data")
            if stuck:
                sock = socket.socket()
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
                sock.connect(("127.0.0.1", web_port))
                sock.sendall(b"GET /events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                sockets.append(sock)
            time.sleep(4)
            start_wall, start_cpu = time.monotonic(), gateway.cpu_s()
            rates = []
            while time.monotonic() - start_wall < seconds:
                time.sleep(1)
                if browser is not None:
                    rates.append(float(read_page(browser)["update-rate"]))
            end_wall = time.monotonic()
            result["cpu_pct"] = 100 * (gateway.cpu_s() - start_cpu) / (end_wall - start_wall)
            result["attitude_hz"] = mav.rate_hz(start_wall, end_wall)
            if rates:
                result["page_updates_hz"] = sum(rates[5:]) / max(len(rates[5:]), 1)
        finally:
            for sock in sockets:
                sock.close()
            if browser is not None:
                close_browser(browser)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each measurement window")
    args = parser.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"web tap: {tap_cost_us():.1f} µs per sample (accel-only reference, vibration, decimation)")
    reason = browser_missing()
    home = Path(tempfile.mkdtemp(prefix="imu-gateway-bench-web-"))
    runs = [("no --web", False, False, False), ("--web, no page", True, False, False)]
    if reason is None:
        runs.append(("--web, one Chromium page", True, True, False))
    else:
        print(f"no browser runs: {reason}")
    runs.append(("--web, one stuck page", True, False, True))
    print(f"{'gateway at 510 Hz (sim:flight)':32} {'CPU % of a core':>16} {'ATTITUDE/s':>11} {'page updates/s':>15}")
    for label, web, page, stuck in runs:
        r = gateway_cpu(home / label.replace(" ", "_").replace(",", ""), args.seconds, web, page, stuck)
        updates = f"{r['page_updates_hz']:.1f}" if "page_updates_hz" in r else "-"
        print(f"{label:32} {r['cpu_pct']:16.1f} {r['attitude_hz']:11.1f} {updates:>15}", flush=True)
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
