"""``imu-gateway``: the one console command, with subcommands."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from typing import Any, Sequence

from fusion.boards import ACCEL_RANGES, BoardError, load_board
from fusion.estimators import ESTIMATORS, make_estimator
from gateway import __version__
from gateway.clock import SampleClock
from gateway.config import COMPONENTS, ConfigError, GatewayConfig, load_config
from gateway.framing import make_decoder
from gateway.links import SOURCE_FORMS, LinkError, open_link
from gateway.links.base import Link
from gateway.links.file import FileLink
from gateway.mavlink.endpoints import Endpoint, EndpointError, open_endpoint
from gateway.mavlink.publisher import DEFAULT_RATES_HZ, Identity, Publisher
from gateway.pipeline import Pipeline
from gateway.runner import run_live, run_replay, summary

log = logging.getLogger("imu-gateway")

_EPILOG_RUN = """\
examples:
  imu-gateway run                                   simulated IMU to QGroundControl on this machine
  imu-gateway run --source /dev/rfcomm0,115200      the IMU over Bluetooth SPP
  imu-gateway run --source tcp:192.168.4.1:2000 --board ts1 --accel-range 2g
  imu-gateway run --out udpout:127.0.0.1:14550 --out tlog:flight.tlog
  imu-gateway run --component imu --sysid 1        beside a real autopilot (component 200)

sources: """ + SOURCE_FORMS + """
  sim:SCENARIO picks a simulated flight: flight (default), still, bench, hover, aggressive.
outputs: udpout:HOST:PORT (send; replies arrive on the same socket), udpin:HOST:PORT
  (listen; send to whoever talks), tlog:PATH (MAVLink telemetry log, mavlogdump reads it).
"""

_EPILOG_REPLAY = """\
examples:
  imu-gateway replay flight.bin                     real time to QGroundControl on this machine
  imu-gateway replay flight.bin --speed 0 --out tlog:flight.tlog
  imu-gateway replay flight.bin --board ts1 --accel-range 2g --speed 4

PATH holds raw serial bytes exactly as the IMU sent them (cat /dev/rfcomm0 > flight.bin).
Times come from the sample clock, so two replays of one file give the same tlog.
"""


def _pipeline_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="YAML config file; flags override it")
    parser.add_argument("--board", metavar="ts1|ts2|PATH", help="sensor board calibration file (default ts2)")
    parser.add_argument("--accel-range", choices=ACCEL_RANGES,
                        help="accelerometer g-select range set on the board (default 4g)")
    parser.add_argument("--rate", type=float, metavar="HZ", dest="rate_hz",
                        help="IMU sample rate per channel (default 510)")
    parser.add_argument("--protocol", type=int, choices=(1, 2),
                        help="wire protocol: 1 raw ADC counts (default), 2 ASCII floats")
    parser.add_argument("--frame-variant", choices=("auto", "9", "10"),
                        help="protocol-1 payload: 9 bytes, 10 with a frame counter, or auto (default)")
    parser.add_argument("--estimator", choices=list(ESTIMATORS),
                        help="attitude estimator (default angular-kalman, the report's filter)")
    parser.add_argument("--out", action="append", metavar="URL", dest="outputs",
                        help="MAVLink output, repeatable (default udpout:127.0.0.1:14550)")
    parser.add_argument("--sysid", type=int, metavar="N", help="MAVLink system id (default 1)")
    parser.add_argument("--component", choices=COMPONENTS,
                        help="vehicle: component 1, a helicopter (default); imu: component 200 beside an autopilot")
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    parser.add_argument("-q", "--quiet", action="store_true", help="log only warnings and errors")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="imu-gateway",
        description="MAVLink telemetry gateway for the 6-channel IMU: decodes its serial frames, "
                    "calibrates them, estimates attitude and publishes MAVLink 2 to ground stations.",
    )
    parser.add_argument("--version", action="version", version=f"imu-gateway {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    run = sub.add_parser("run", help="run the gateway live (default: the simulated IMU)",
                         description="Run the gateway on a live source.", epilog=_EPILOG_RUN,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("--source", metavar="SRC", help="byte source (default: sim, the simulated IMU)")
    _pipeline_options(run)

    replay = sub.add_parser("replay", help="replay a recorded file of raw IMU bytes",
                            description="Replay a recording through the pipeline.", epilog=_EPILOG_REPLAY,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    replay.add_argument("path", metavar="PATH", help="file of raw serial bytes")
    replay.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="1 real time (default), 4 four times faster, 0 as fast as possible")
    _pipeline_options(replay)
    return parser


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    keys = ("source", "board", "accel_range", "rate_hz", "protocol", "frame_variant", "estimator",
            "outputs", "sysid", "component")
    return {key: getattr(args, key, None) for key in keys}


def _build(cfg: GatewayConfig, link: Link, endpoints: list[Endpoint], calibration, track_arrivals: bool,
           epoch_us: int) -> Pipeline:
    decoder = make_decoder(cfg.protocol, cfg.frame_variant)
    rates = {**DEFAULT_RATES_HZ, **cfg.message_rates_hz}
    publisher = Publisher(Identity.for_component(cfg.component, cfg.sysid), endpoints, cfg.rate_hz,
                          rates, decoder.stats, epoch_us)
    return Pipeline(decoder, SampleClock(cfg.rate_hz, track_arrivals), calibration,
                    make_estimator(cfg.estimator), publisher)


def _open_endpoints(urls: Sequence[str]) -> list[Endpoint]:
    opened: list[Endpoint] = []
    try:
        for url in urls:
            opened.append(open_endpoint(url))
    except EndpointError:
        for endpoint in opened:
            endpoint.close()
        raise
    return opened


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()

    def handler(signum: int, _frame: Any) -> None:
        log.info("%s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def _command(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, _overrides(args))
    board = load_board(cfg.board)
    calibration = board.calibration(cfg.accel_range)
    if args.command == "run":
        source = cfg.source or "sim"
        if cfg.source is None:
            log.info("no source configured: running on the built-in simulated IMU (sim)")
        link = open_link(source, calibration, cfg.rate_hz)
        epoch_us = int(time.time() * 1e6)
    else:
        link = FileLink(args.path, chunk_bytes=65536 if args.speed <= 0 else max(64, int(128 * args.speed)))
        # the file's own time, not the wall clock: the same file gives the same tlog
        epoch_us = int(os.stat(args.path).st_mtime) * 1_000_000
    try:
        endpoints = _open_endpoints(cfg.outputs)
    except EndpointError:
        link.close()
        raise
    pipeline = _build(cfg, link, endpoints, calibration, track_arrivals=args.command == "run",
                      epoch_us=epoch_us)
    log.info("board %s at %s (%s), %s, %s -> %s", board.name, cfg.accel_range, board.path,
             cfg.estimator, link.name, ", ".join(cfg.outputs) or "no outputs")
    stop = _stop_on_signals()
    try:
        if args.command == "run":
            run_live(link, pipeline, endpoints, stop)
        else:
            run_replay(link, pipeline, endpoints, stop, args.speed)
    finally:
        link.close()
        for endpoint in endpoints:
            endpoint.close()
    line = summary(pipeline.decoder.stats, pipeline.clock.t_s)
    if args.command == "replay":
        print(f"{args.path}: {line}")
    else:
        log.info("stopped: %s", line)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    logging.basicConfig(level=level, format="%(asctime)s imu-gateway %(levelname)s: %(message)s",
                        datefmt="%H:%M:%S")
    if args.command == "replay" and args.speed < 0:
        print("imu-gateway: error: --speed must be 0 (as fast as possible) or positive", file=sys.stderr)
        return 2
    try:
        return _command(args)
    except (ConfigError, BoardError, LinkError, EndpointError) as exc:
        print(f"imu-gateway: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
