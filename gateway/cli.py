"""``imu-gateway``: the one console command, with subcommands.

``run`` lives here; the offline commands (replay, export, inspect, …) live in
``tools/`` and register themselves as entry points of the group
``imu_gateway.commands`` (pyproject.toml), so the gateway package never
imports the tools layer. Only the command being run is imported: ``run``
does not load the offline tools, nor scipy (its estimators and the
vibration filter need numpy only).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import time
from typing import TYPE_CHECKING, Sequence

from fusion.validation import InputError
from gateway import __version__
from gateway.commandline import add_pipeline_options, load_pipeline_config, serve, stopped_by_signal
from gateway.files.capture import record_link
from gateway.links import SOURCE_FORMS, open_link
from gateway.runner import run_live
from gateway.web import add_web_option

if TYPE_CHECKING:
    from importlib import metadata

log = logging.getLogger("imu-gateway")

COMMAND_GROUP = "imu_gateway.commands"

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
  (listen; send to whoever sent a valid MAVLink packet), tcpin:[HOST:]PORT (serve TCP
  clients), tlog:PATH (MAVLink telemetry log, mavlogdump reads it; tlog:PATH?size=100M&time=1h
  rotates it).
  A bare PORT listens on 127.0.0.1 only.
"""


def tool_commands() -> dict[str, metadata.EntryPoint]:
    """The offline commands installed with the package: name → entry point of its ``register``."""
    from importlib import metadata  # scans every installed package: not on the way to ``run``
    return {ep.name: ep for ep in metadata.entry_points(group=COMMAND_GROUP)}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The full parser for ``command``; the other tool commands are listed by their summaries only
    (``run`` needs no list: its parser is all a start builds)."""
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
    run.add_argument("--no-wait", action="store_true",
                     help="exit (status 2) when the serial device or TCP bridge is not there at start, "
                          "instead of waiting for it")
    run.add_argument("--record", metavar="PATH",
                     help="record the raw bytes with their arrival times to a capture file "
                          "(replay, inspect and export read it)")
    add_pipeline_options(run)
    add_web_option(run)
    run.set_defaults(func=_run)
    if command == "run":
        return parser

    for name, entry_point in tool_commands().items():
        if name == command or command is None:
            # a command's module says its one-line summary (SUMMARY) beside its register(sub, summary)
            module = importlib.import_module(entry_point.module)
            if name == command:
                entry_point.load()(sub, module.SUMMARY)
            else:
                sub.add_parser(name, help=module.SUMMARY, add_help=False)
        else:
            sub.add_parser(name, add_help=False)
    return parser


def _run(args: argparse.Namespace) -> int:
    cfg, calibration = load_pipeline_config(args)
    if cfg.source is None:
        log.info("no source configured: running on the built-in simulated IMU (sim)")
    link = open_link(cfg.source or "sim", calibration, cfg.rate_hz, wait=not args.no_wait)
    finite = not link.realtime   # a file: it ends, and must have held frames
    if args.record:
        link = record_link(link, args.record, cfg)
    pipeline = serve(cfg, calibration, link, run_live, track_arrivals=link.realtime, epoch_us=int(time.time() * 1e6),
                     config_path=args.config, overrides_by_default=True, web=args.web)
    log.info("stopped: %s", pipeline.summary())
    why = pipeline.not_frames() if finite and stopped_by_signal() is None else None
    if why is not None:
        print(f"imu-gateway: error: {link.name}: {why}", file=sys.stderr)
        return 1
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
    except InputError as exc:
        print(f"imu-gateway: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader of stdout went away (`| head`): nothing more to say, and nothing wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
