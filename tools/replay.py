"""``imu-gateway replay``: a recording through the same pipeline as a live flight, or a tlog re-sent."""

from __future__ import annotations

import argparse
import functools
import math
import os
import signal
import sys
import threading
from contextlib import contextmanager
from typing import Iterator

from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from gateway.commandline import (
    add_pipeline_options,
    load_pipeline_config,
    open_endpoints,
    serve,
    stop_on_signals,
    stopped_by_signal,
)
from gateway.errors import UserError
from gateway.files import RAW_CHUNK_BYTES, RecordingFile, open_recording
from gateway.files.replay import PACED_RAW_CHUNK_BYTES, Progress, ReplaySource, Window, play_pipeline, play_tlog
from gateway.pipeline import Pipeline
from gateway.web import add_web_option

SUMMARY = "replay a recording (capture, raw, txt, csv or tlog)"

_EPILOG = """\
examples:
  imu-gateway replay flight.imucap                  real time to QGroundControl on this machine
  imu-gateway replay flight.imucap --speed 0 --out tlog:flight.tlog
  imu-gateway replay flight.bin --board ts1 --accel-range 2g --speed 4
  imu-gateway replay flight.imucap --start 60 --end 120 --loop
  imu-gateway replay flight.imucap --speed 4 --web 8080   watch it at http://127.0.0.1:8080/
  imu-gateway replay flight.tlog                    re-send a MAVLink log with its own timing

PATH is a capture (imu-gateway run --record), raw serial bytes (cat /dev/rfcomm0 > flight.bin,
played at the nominal rate), the report's 8-column text (.txt) or an imu-gateway CSV export
(samples, replayed at the nominal rate), or a MAVLink tlog (re-sent to the outputs as it is).
A capture replays with the board, range, protocol and rate it was recorded with unless flags
say otherwise. Times come from the sample clock (steered by a capture's recorded arrival times,
as it was live), so two replays of one file give the same tlog.
Before --start the recording only warms the estimator up; nothing is sent.
"""

# the header fields a capture supplies when no flag is given
_CAPTURE_DEFAULTS = ("board", "accel_range", "protocol", "rate_hz")


def register(sub: argparse._SubParsersAction, summary: str) -> None:
    parser = sub.add_parser("replay", help=summary,
                            description="Replay a recording through the pipeline.", epilog=_EPILOG,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", metavar="PATH", help="recording to replay")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="1 real time (default), 4 four times faster, 0 as fast as possible")
    parser.add_argument("--start", type=float, default=0.0, metavar="S", dest="start_s",
                        help="seconds of flight to start at (default 0)")
    parser.add_argument("--end", type=float, default=math.inf, metavar="S", dest="end_s",
                        help="seconds of flight to end at (default: the end)")
    parser.add_argument("--loop", action="store_true", help="start again at the end, until interrupted")
    add_pipeline_options(parser)
    add_web_option(parser)
    parser.set_defaults(func=replay)


def _window(args: argparse.Namespace) -> Window:
    if args.speed < 0 or not math.isfinite(args.speed):
        raise UserError("--speed must be 0 (as fast as possible) or positive")
    if args.start_s < 0 or args.end_s <= args.start_s:
        raise UserError("--start must be 0 or more and --end after it")
    return Window(args.speed, args.start_s, args.end_s)


def apply_capture_header(args: argparse.Namespace, recording: RecordingFile) -> int:
    """Flags left unset take the capture's recorded settings; returns the capture's start in µs."""
    header = recording.capture_header
    assert header is not None, "only captures have a header"
    for key in _CAPTURE_DEFAULTS:
        if getattr(args, key) is None:
            setattr(args, key, getattr(header, key))
    if args.frame_variant is None:
        args.frame_variant = "auto" if header.frame_variant is None else str(header.frame_variant)
    return int(round(header.start_unix_s * 1e6))


@contextmanager
def _progress(source: ReplaySource, window: Window) -> Iterator[Progress | None]:
    """A bar over the seconds of flight played, when someone watches stderr and the replay is not real time.

    Its total is ``--end`` when given (a file's length in flight seconds is only known at its end).
    Log lines go above the bar instead of tearing it.
    """
    if not sys.stderr.isatty() or window.speed == 1:
        yield None
        return
    total = window.end_s if math.isfinite(window.end_s) else None
    shape = "{desc}: {n:.1f} s of flight " + ("{bar} " if total else "") + "[{elapsed}, {rate_fmt}]"
    with logging_redirect_tqdm(), tqdm(total=total, unit="s", leave=False, desc=os.path.basename(source.path),
                                       bar_format=shape) as bar:
        def update(flight_s: float) -> None:
            bar.update(flight_s - bar.n)
        yield update
        bar.refresh()   # the last state, even when it came within tqdm's redraw interval


def replay(args: argparse.Namespace) -> int:
    window = _window(args)
    recording = open_recording(args.path)
    fmt = recording.format
    if fmt == "tlog":
        return _replay_tlog(args, recording, window)
    if fmt == "capture":
        epoch_us = apply_capture_header(args, recording)
    else:
        # the file's own time, not the wall clock: the same file gives the same tlog
        epoch_us = int(os.stat(args.path).st_mtime) * 1_000_000
    cfg, calibration = load_pipeline_config(args)
    # raw bytes are paced and cut on the clock: small reads keep that fine and the counts exact
    fine = args.speed > 0 or args.start_s > 0 or math.isfinite(args.end_s)
    recording.vref_v = calibration.board.vref_v
    source = ReplaySource(recording, PACED_RAW_CHUNK_BYTES if fine else RAW_CHUNK_BYTES)
    with _progress(source, window) as progress:
        loop = functools.partial(play_pipeline, window=window, loop=args.loop, progress=progress)
        # a capture's arrival times steer the clock as they did live (outages keep their length)
        pipeline = serve(cfg, calibration, source, loop, track_arrivals=fmt == "capture", epoch_us=epoch_us,
                         config_path=args.config, web=args.web)
    print(f"{args.path}: {pipeline.summary()}")
    return _replay_status(args.path, pipeline, args.loop)


def _interrupted(path: str, looping: bool = False) -> bool:
    """Ctrl-C ended the replay before its end: say so (the exit status is 130, as a shell gives).

    A ``--loop`` plays until interrupted: Ctrl-C is how it ends, not an interruption.
    """
    if stopped_by_signal() != signal.SIGINT or looping:
        return False
    print(f"{path}: interrupted (Ctrl-C) before the end", file=sys.stderr)
    return True


def _replay_status(path: str, pipeline: Pipeline, looping: bool) -> int:
    """130 after Ctrl-C, 1 for a file that decoded nothing or mostly garbage (with the likely cause), else 0."""
    if _interrupted(path, looping):
        return 130
    why = pipeline.not_frames()
    if why is not None:
        print(f"imu-gateway: error: {path}: {why}", file=sys.stderr)
        return 1
    return 0


def _replay_tlog(args: argparse.Namespace, recording: RecordingFile, window: Window) -> int:
    if args.web:
        raise UserError("--web shows a recording of IMU samples; a tlog is re-sent as it is (watch it in the "
                        "ground station)")
    cfg, _ = load_pipeline_config(args)
    source = ReplaySource(recording)
    endpoints = open_endpoints(cfg.outputs)
    stop: threading.Event = stop_on_signals()
    try:
        with _progress(source, window) as progress:
            sent = play_tlog(source, endpoints, stop, window, args.loop, progress)
    finally:
        source.close()
        for endpoint in endpoints:
            endpoint.close()
    print(f"{args.path}: {sent} MAVLink packets re-sent to {', '.join(cfg.outputs) or 'no outputs'}")
    return 130 if _interrupted(args.path, args.loop) else 0
