"""``imu-gateway export``: a recording as text, one row per sample, for spreadsheets and MATLAB."""

from __future__ import annotations

import argparse
import sys
import threading
from typing import Sequence, TextIO

from fusion.boards import STANDARD_GRAVITY_MS2
from fusion.estimators.base import Attitude
from fusion.frames import RAD_PER_DEG as _RAD
from gateway.commandline import add_pipeline_options, load_pipeline_config
from gateway.errors import UserError
from gateway.files import open_recording
from gateway.files.replay import ReplaySource, Window, play_pipeline
from gateway.files.text import CsvWriter, TxtWriter
from gateway.pipeline import build_pipeline
from tools.replay import apply_capture_header

SUMMARY = "write a recording's samples as CSV or the report's text"

WRITERS: dict[str, type[CsvWriter] | type[TxtWriter]] = {"csv": CsvWriter, "txt": TxtWriter}

_EPILOG = """\
examples:
  imu-gateway export flight.imucap --to csv --output flight.csv
  imu-gateway export flight.bin --to txt > flight.txt      the report's MATLAB scripts read it
  imu-gateway export flight.imucap --to csv --estimator accel-only

csv: t_s, raw counts (board channel order), volts, calibrated body-frame accelerations (m/s²)
and rates (rad/s), and the estimator's attitude (rad, rad/s), with a header line.
txt: the report's 8 columns: the six channels in volts, time s, 0 (docs/recordings.md).
"""


def register(sub: argparse._SubParsersAction, summary: str) -> None:
    parser = sub.add_parser("export", help=summary,
                            description="Export a recording, one row per sample.", epilog=_EPILOG,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", metavar="PATH", help="recording (capture, raw, txt or csv)")
    parser.add_argument("--to", choices=list(WRITERS), required=True, help="output format")
    parser.add_argument("--output", metavar="FILE", help="where to write (default: standard output)")
    add_pipeline_options(parser, outputs=False, params_file=False)
    parser.set_defaults(func=export)


def export_rows(args: argparse.Namespace, out: TextIO) -> int:
    """Every sample of ``args.path`` through the pipeline (no outputs) into ``out``; returns the rows."""
    recording = open_recording(args.path)
    if recording.format == "tlog":
        raise UserError(f"{args.path}: a tlog holds MAVLink messages, not samples: replay it instead")
    if recording.format == "capture":
        apply_capture_header(args, recording)
    cfg, calibration = load_pipeline_config(args)
    if cfg.protocol != 1:
        raise UserError(f"{args.path}: protocol 2 carries no ADC counts to export")
    writer: CsvWriter | TxtWriter = WRITERS[args.to](out)
    volts_per_count = calibration.volts_per_count
    g = STANDARD_GRAVITY_MS2

    def row(t_s: float, counts: Sequence[int] | None, sample: Sequence[float], attitude: Attitude) -> None:
        assert counts is not None, "protocol 1 frames carry their counts"
        ax, ay, az, wx, wy, wz = sample
        writer.write(t_s, counts, [c * volts_per_count for c in counts],
                     (ax * g, ay * g, az * g, wx * _RAD, wy * _RAD, wz * _RAD), attitude)

    pipeline = build_pipeline(cfg, calibration, None, tap=row)
    recording.vref_v = calibration.board.vref_v
    source = ReplaySource(recording)
    try:
        play_pipeline(source, pipeline, [], threading.Event(), Window())
    finally:
        source.close()
    return pipeline.stats.frames


def export(args: argparse.Namespace) -> int:
    if args.output is None:
        export_rows(args, sys.stdout)
        return 0
    try:
        out = open(args.output, "w", encoding="ascii", newline="")
    except OSError as exc:
        raise UserError(f"{args.output}: cannot write ({exc.strerror})") from None
    with out:
        rows = export_rows(args, out)
    print(f"{args.path}: {rows} samples to {args.output}", file=sys.stderr)
    return 0
