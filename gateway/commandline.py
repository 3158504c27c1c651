"""What every command shares: the pipeline's options, and serving a source through it until it ends.

``gateway.cli`` (``run``) and the offline commands in ``tools/`` both build on
these, so neither imports the other.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
from typing import Any, Callable, Sequence, TypeVar

from fusion.boards import ACCEL_RANGES, Calibration, load_board
from fusion.estimators import DEFAULT_ESTIMATOR, ESTIMATORS
from fusion.estimators import summary as estimator_summary
from gateway.config import COMPONENTS, GatewayConfig, load_config
from gateway.errors import UserError
from gateway.links.base import Source
from gateway.mavlink.endpoints import Endpoint, open_endpoint
from gateway.mavlink.param_file import default_params_path
from gateway.mavlink.service import build_service, load_signing_key
from gateway.pipeline import Pipeline, build_pipeline
from gateway.runner import Service

log = logging.getLogger("imu-gateway")


S = TypeVar("S", bound=Source)
# runs until its source ends or the event is set: ``run_live`` for links, ``play_pipeline`` for recordings
Loop = Callable[[S, Pipeline, Sequence[Service], threading.Event], None]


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
    parser.add_argument("--estimator", choices=list(ESTIMATORS), help=estimator_help())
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


def estimator_help() -> str:
    """``--estimator``'s help, each estimator described by its own class (so the default's is always right)."""
    return "attitude estimator. " + " ".join(
        f"{name}{' (default)' if name == DEFAULT_ESTIMATOR else ''}: {estimator_summary(name)}." for name in ESTIMATORS)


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
    except UserError:
        for endpoint in opened:
            endpoint.close()
        raise
    return opened


_stop_signal: list[int] = []   # the signal that set the last stop event, for the exit status


def stopped_by_signal() -> int | None:
    """The signal (SIGINT, SIGTERM) that stopped the last loop, or None if it ended by itself."""
    return _stop_signal[-1] if _stop_signal else None


def stop_on_signals() -> threading.Event:
    """SIGINT and SIGTERM set the event, so the loop ends between frames and files close whole."""
    stop = threading.Event()
    _stop_signal.clear()

    def handler(signum: int, _frame: Any) -> None:
        log.info("%s: stopping", signal.Signals(signum).name)
        _stop_signal.append(signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def serve(cfg: GatewayConfig, calibration: Calibration, link: S, loop: Loop[S],
          track_arrivals: bool, epoch_us: int, config_path: str | None = None,
          overrides_by_default: bool = False, web: tuple[str, int] | None = None) -> Pipeline:
    """Open the outputs, build the pipeline and its MAVLink service, run ``loop`` until it ends or a
    signal; close everything.

    Parameter overrides come from ``--params-file``; the live gateway also reads and writes the
    default overrides file (``overrides_by_default``), a replay does not, so that a replay gives
    the same output on every machine and a ground station watching it changes nothing for later.
    ``web`` (host, port) serves the web view while the loop runs, and after a recording's end
    until Ctrl-C, so the page of a short replay can still be read.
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
            # only when asked for: http.server and ssl add ~35 ms to a 0.3 s start (gateway/web/__init__.py)
            from gateway.web.view import WebView
            view = WebView(web, pipeline, cfg, calibration.board, link)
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
        stop = stop_on_signals()
        loop(link, pipeline, [service], stop)
        log.info("%s", service.describe())
        if web is not None and not stop.is_set():
            print(f"imu-gateway: {link.name} has ended; the web view stays at {view.url} until Ctrl-C",
                  file=sys.stderr, flush=True)
            stop.wait()
            _stop_signal.clear()     # the Ctrl-C ended the wait, not the recording
    finally:
        if web is not None:
            view.close()
        service.close()      # pending parameter changes saved
        link.close()
        for endpoint in endpoints:
            endpoint.close()
    return pipeline


def load_pipeline_config(args: argparse.Namespace) -> tuple[GatewayConfig, Calibration]:
    """The merged config and the calibration it selects, from a command's flags."""
    cfg = load_config(args.config, config_overrides(args))
    return cfg, load_board(cfg.board).calibration(cfg.accel_range)


