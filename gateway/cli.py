"""``imu-gateway``: the one console command, with subcommands."""

from __future__ import annotations

import argparse
import importlib
import logging
import math
import os
import signal
import sys
import threading
import time
from typing import Any, Callable, Sequence

from fusion.boards import ACCEL_RANGES, BoardError, Calibration, load_board
from fusion.estimators import ESTIMATORS
from gateway import __version__
from gateway.config import COMPONENTS, GatewayConfig, load_config
from gateway.errors import UserError
from gateway.files.capture import record_link
from gateway.links import SOURCE_FORMS, Link, open_link
from gateway.mavlink.endpoints import Endpoint, EndpointError, open_endpoint
from gateway.mavlink.parameters import default_params_path
from gateway.mavlink.service import build_service, load_signing_key
from gateway.pipeline import Pipeline, build_pipeline
from gateway.runner import Service, run_live, summary
from gateway.web import add_web_option

log = logging.getLogger("imu-gateway")

# Offline commands: name → (module, one-line summary). Each module has
# ``register(subparsers, summary)`` that adds its parser and sets ``func(args) -> exit status``.
# Only the command being run is imported, so `run` does not wait for scipy.
TOOL_COMMANDS: dict[str, tuple[str, str]] = {
    "replay": ("tools.replay", "replay a recording (capture, raw, txt, csv or tlog)"),
    "export": ("tools.export", "write a recording's samples as CSV or the report's text"),
    "inspect": ("tools.inspect", "show what a recording holds: span, rate, losses, channels"),
    "calibrate": ("tools.calibrate", "calibrate a sensor board from bench recordings"),
    "thdn": ("tools.thdn", "THD+N of one channel from recordings of a sine test signal"),
    "evaluate": ("tools.evaluate", "score estimators side by side against simulated truth or a rig's reference"),
    "params": ("tools.params", "list the MAVLink parameters (calibration, mounting, tuning, rates)"),
}

_EPILOG_RUN = """\
examples:
  imu-gateway run                                   simulated IMU to QGroundControl on this machine
  imu-gateway run --source /dev/rfcomm0,115200      the IMU over Bluetooth SPP
  imu-gateway run --source tcp:192.168.4.1:2000 --board ts1 --accel-range 2g
  imu-gateway run --out udpout:127.0.0.1:14550 --out tlog:flight.tlog
  imu-gateway run --component imu --sysid 1        beside a real autopilot (component 200)
  imu-gateway run --source /dev/rfcomm0,115200 --record flight.imucap
  imu-gateway run --web 8080                        the web view at http://127.0.0.1:8080/

sources: """ + SOURCE_FORMS + """
  sim:SCENARIO picks a simulated flight: flight (default), still, bench, hover, aggressive.
outputs: udpout:HOST:PORT (send; replies arrive on the same socket), udpin:[HOST:]PORT
  (listen; send to whoever talks), tcpin:[HOST:]PORT (serve TCP clients), tlog:PATH (MAVLink
  telemetry log, mavlogdump reads it; tlog:PATH?size=100M&time=1h rotates it).
  A bare PORT listens on 127.0.0.1 only.
"""


def positive_float(text: str) -> float:
    """argparse type: a finite number above 0 (argparse turns the error into exit status 2)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a number above 0")
    return value


def positive_int(text: str) -> int:
    """argparse type: a whole number from 1."""
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be a whole number from 1")
    return int(text)


def add_pipeline_options(parser: argparse.ArgumentParser, outputs: bool = True, params_file: bool = True) -> None:
    """The options that shape the pipeline; ``outputs`` adds the MAVLink ones (--out, ids, signing).

    A command that publishes nothing does not list options it would ignore.
    """
    parser.add_argument("--config", metavar="FILE", help="YAML config file; flags override it")
    parser.add_argument("--board", metavar="ts1|ts2|PATH", help="sensor board calibration file (default ts2)")
    parser.add_argument("--accel-range", choices=ACCEL_RANGES,
                        help="accelerometer g-select range set on the board (default 4g)")
    parser.add_argument("--rate", type=positive_float, metavar="HZ", dest="rate_hz",
                        help="IMU sample rate per channel (default 510)")
    parser.add_argument("--protocol", type=int, choices=(1, 2),
                        help="wire protocol: 1 raw ADC counts (default), 2 ASCII floats")
    parser.add_argument("--frame-variant", choices=("auto", "9", "10"),
                        help="protocol-1 payload: 9 bytes, 10 with a frame counter, or auto (default)")
    parser.add_argument("--estimator", choices=list(ESTIMATORS),
                        help="attitude estimator (default helicopter, a Kalman filter that models manoeuvres "
                             "and gyro-bias walk; angular-kalman is the report's filter)")
    if outputs:
        parser.add_argument("--out", action="append", metavar="URL", dest="outputs",
                            help="MAVLink output, repeatable (default udpout:127.0.0.1:14550)")
        parser.add_argument("--sysid", type=int, metavar="N", help="MAVLink system id (default 1)")
        parser.add_argument("--component", choices=COMPONENTS,
                            help="vehicle: component 1, a helicopter (default); imu: component 200 beside an "
                                 "autopilot")
    if params_file:
        parser.add_argument("--params-file", metavar="FILE",
                            help="parameter overrides: read at start, PARAM_SET persists here (run's default: "
                                 "next to --config, or ~/.config/imu-gateway/params.yaml; replay's: none)")
    if outputs:
        parser.add_argument("--signing-key", metavar="FILE",
                            help="MAVLink 2 signing secret (32 bytes raw or 64 hex digits): sign what goes out, "
                                 "refuse unsigned writes")
        parser.add_argument("--signing-unsigned-listeners", action="store_true", default=None,
                            help="with --signing-key, send telemetry to udpin/tcpin clients that never signed")
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    parser.add_argument("-q", "--quiet", action="store_true", help="log only warnings and errors")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The full parser for ``command``; the other tool commands are listed by their summaries only."""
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
    run.add_argument("--record", metavar="PATH",
                     help="record the raw bytes with their arrival times to a capture file "
                          "(replay, inspect and export read it)")
    add_pipeline_options(run)
    add_web_option(run)
    run.set_defaults(func=_run)

    for name, (module, one_line) in TOOL_COMMANDS.items():
        if name == command:
            importlib.import_module(module).register(sub, one_line)
        else:
            sub.add_parser(name, help=one_line, add_help=False)
    return parser


def config_overrides(args: argparse.Namespace) -> dict[str, Any]:
    keys = ("source", "board", "accel_range", "rate_hz", "protocol", "frame_variant", "estimator",
            "outputs", "sysid", "component", "params_file", "signing_key", "signing_unsigned_listeners")
    return {key: getattr(args, key, None) for key in keys}


def open_endpoints(urls: Sequence[str]) -> list[Endpoint]:
    """All outputs, or none: one that cannot open closes the ones before it."""
    opened: list[Endpoint] = []
    try:
        for url in urls:
            opened.append(open_endpoint(url))
    except EndpointError:
        for endpoint in opened:
            endpoint.close()
        raise
    return opened


def stop_on_signals() -> threading.Event:
    """SIGINT and SIGTERM set the event, so the loop ends between frames and files close whole."""
    stop = threading.Event()

    def handler(signum: int, _frame: Any) -> None:
        log.info("%s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


Loop = Callable[[Link, Pipeline, Sequence[Service], threading.Event], None]


def serve(cfg: GatewayConfig, calibration: Calibration, link: Link, loop: Loop,
          track_arrivals: bool, epoch_us: int, config_path: str | None = None,
          overrides_by_default: bool = False, web: tuple[str, int] | None = None) -> Pipeline:
    """Open the outputs, build the pipeline and its MAVLink service, run ``loop`` until it ends or a
    signal; close everything.

    Parameter overrides come from ``--params-file``; the live gateway also reads and writes the
    default overrides file (``overrides_by_default``), a replay does not, so that a replay gives
    the same output on every machine and a ground station watching it changes nothing for later.
    ``web`` (host, port) serves the web view while the loop runs.
    """
    try:
        key = load_signing_key(cfg.signing_key) if cfg.signing_key else None
        endpoints = open_endpoints(cfg.outputs)
    except UserError:
        link.close()
        raise
    pipeline = build_pipeline(cfg, calibration, endpoints, track_arrivals=track_arrivals, epoch_us=epoch_us)
    try:
        params_path = cfg.params_file or (default_params_path(config_path) if overrides_by_default else None)
        service = build_service(pipeline, endpoints, params_path, key, cfg.signing_unsigned_listeners)
        if web is not None:
            from gateway.web.view import WebView  # imports scipy: only when asked for
            view = WebView(web, pipeline, cfg, link)
    except UserError:
        link.close()
        for endpoint in endpoints:
            endpoint.close()
        raise
    log.info("%d MAVLink parameters (overrides: %s)%s", len(service.params),
             service.params.path or "none, changes last until the end", ", signing on" if key else "")
    log.info("board %s at %s (%s), %s, %s -> %s", calibration.board.name, cfg.accel_range,
             calibration.board.path, cfg.estimator, link.name, ", ".join(cfg.outputs) or "no outputs")
    try:
        # the service polls the endpoints and answers what arrives
        loop(link, pipeline, [service], stop_on_signals())
        log.info("%s", service.describe())
    finally:
        if web is not None:
            view.close()
        link.close()
        for endpoint in endpoints:
            endpoint.close()
    return pipeline


def load_pipeline_config(args: argparse.Namespace) -> tuple[GatewayConfig, Calibration]:
    """The merged config and the calibration it selects, from a command's flags."""
    cfg = load_config(args.config, config_overrides(args))
    return cfg, load_board(cfg.board).calibration(cfg.accel_range)


def _run(args: argparse.Namespace) -> int:
    cfg, calibration = load_pipeline_config(args)
    if cfg.source is None:
        log.info("no source configured: running on the built-in simulated IMU (sim)")
    link = open_link(cfg.source or "sim", calibration, cfg.rate_hz)
    if args.record:
        link = record_link(link, args.record, cfg)
    pipeline = serve(cfg, calibration, link, run_live, track_arrivals=link.realtime, epoch_us=int(time.time() * 1e6),
                     config_path=args.config, overrides_by_default=True, web=args.web)
    log.info("stopped: %s", summary(pipeline.decoder.stats, pipeline.clock.t_s))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((word for word in argv if not word.startswith("-")), None)
    args = build_parser(command).parse_args(argv)
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
    level = logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO
    logging.basicConfig(level=level, format="%(asctime)s imu-gateway %(levelname)s: %(message)s",
                        datefmt="%H:%M:%S")
    try:
        return args.func(args)
    except (UserError, BoardError) as exc:
        print(f"imu-gateway: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader of stdout went away (`| head`): nothing more to say, and nothing wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
