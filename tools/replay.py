"""``imu-gateway replay``: a recording through the same pipeline as a live flight."""

from __future__ import annotations

import argparse
import functools
import os

from gateway.cli import add_pipeline_options, load_pipeline_config, serve
from gateway.errors import UserError
from gateway.links.file import CHUNK_BYTES, FileLink
from gateway.runner import run_replay, summary

_EPILOG = """\
examples:
  imu-gateway replay flight.bin                     real time to QGroundControl on this machine
  imu-gateway replay flight.bin --speed 0 --out tlog:flight.tlog
  imu-gateway replay flight.bin --board ts1 --accel-range 2g --speed 4

PATH holds raw serial bytes exactly as the IMU sent them (cat /dev/rfcomm0 > flight.bin).
Times come from the sample clock, so two replays of one file give the same tlog.
"""


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("replay", help="replay a recorded file of raw IMU bytes",
                            description="Replay a recording through the pipeline.", epilog=_EPILOG,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", metavar="PATH", help="file of raw serial bytes")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="1 real time (default), 4 four times faster, 0 as fast as possible")
    add_pipeline_options(parser)
    parser.set_defaults(func=replay)


def replay(args: argparse.Namespace) -> int:
    if args.speed < 0:
        raise UserError("--speed must be 0 (as fast as possible) or positive")
    cfg, calibration = load_pipeline_config(args)
    # small reads keep a paced replay smooth (~10 ms of frames at --speed 1)
    link = FileLink(args.path, chunk_bytes=CHUNK_BYTES if args.speed == 0 else max(64, int(128 * args.speed)))
    # the file's own time, not the wall clock: the same file gives the same tlog
    epoch_us = int(os.stat(args.path).st_mtime) * 1_000_000
    pipeline = serve(cfg, calibration, link, functools.partial(run_replay, speed=args.speed),
                     track_arrivals=False, epoch_us=epoch_us)
    print(f"{args.path}: {summary(pipeline.decoder.stats, pipeline.clock.t_s)}")
    return 0
