"""``imu-gateway inspect``: what a recording holds, without replaying it."""

from __future__ import annotations

import argparse
import collections
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gateway.commandline import add_pipeline_options, load_pipeline_config
from gateway.files import RecordingFile, open_recording, text
from gateway.framing import DecoderStats, Protocol1Decoder, RawFrame, make_decoder
from tools.replay import apply_capture_header

SUMMARY = "show what a recording holds: span, rate, losses, channels"

_EPILOG = """\
examples:
  imu-gateway inspect flight.imucap
  imu-gateway inspect flight.bin --frame-variant 10

The sample rate is measured from arrival times (captures) or the time column
(text files); with frame counters it also counts the frames lost on the way.
"""


def register(sub: argparse._SubParsersAction, summary: str) -> None:
    parser = sub.add_parser("inspect", help=summary,
                            description="Describe a recording.", epilog=_EPILOG,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", metavar="PATH", help="recording (capture, raw, txt, csv or tlog)")
    add_pipeline_options(parser, outputs=False, params_file=False)
    parser.set_defaults(func=inspect)


@dataclass
class ChannelStats:
    """Running min/mean/max of the six channels in counts, without holding the samples."""

    n: int = 0
    low: np.ndarray = field(default_factory=lambda: np.full(6, np.inf))
    high: np.ndarray = field(default_factory=lambda: np.full(6, -np.inf))
    total: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def add(self, counts: np.ndarray) -> None:
        if len(counts):
            self.n += len(counts)
            self.low = np.minimum(self.low, counts.min(axis=0))
            self.high = np.maximum(self.high, counts.max(axis=0))
            self.total += counts.sum(axis=0)

    def lines(self, volts_per_count: float) -> list[str]:
        if not self.n:
            return []
        out = [f"  {'channel':<8}{'min':>9}{'mean':>9}{'max':>9} counts{'min':>9}{'mean':>9}{'max':>9} V"]
        mean = self.total / self.n
        for i, name in enumerate(text.CHANNELS):
            c = (self.low[i], mean[i], self.high[i])
            v = [x * volts_per_count for x in c]
            out.append(f"  {name:<8}{c[0]:>9.0f}{c[1]:>9.1f}{c[2]:>9.0f}       {v[0]:>9.4f}{v[1]:>9.4f}{v[2]:>9.4f}")
        return out


def _rate_line(intervals: int, span_s: float | None, dropped: int | None, what: str) -> str:
    """Sample intervals over the time they took; with counters, the lost frames count as samples too."""
    if not span_s:
        return "sample rate: not measured (no times in the file)"
    line = f"sample rate: {intervals / span_s:.2f} Hz from {what}"
    if dropped is None:
        return line
    return line + f", {(intervals + dropped) / span_s:.2f} Hz counting the {dropped} frames lost (counters)"


def _inspect_bytes(recording: RecordingFile, protocol: int, variant: int | None, rate_hz: float,
                   volts_per_count: float) -> list[str]:
    decoder = make_decoder(protocol, variant)
    stats: DecoderStats = decoder.stats
    channels = ChannelStats()
    first_s: float | None = None
    last_s = 0.0
    frames_by_first = 0
    for arrival_s, data in recording.chunks():
        frames = decoder.feed(data)
        counts = [f.counts for f in frames if isinstance(f, RawFrame)]
        if counts:
            channels.add(np.array(counts, dtype=float))
        if arrival_s is not None:
            if first_s is None:
                first_s, frames_by_first = arrival_s, stats.frames
            last_s = arrival_s
    if first_s is None:
        span_s, rate = (stats.frames + stats.dropped) / rate_hz, _rate_line(0, None, None, "")
        span = f"span {span_s:.2f} s at the nominal {rate_hz:g} Hz"
    else:
        span_s = last_s - first_s
        # the variant the decoder found (--frame-variant auto), not the one asked for
        counters = isinstance(decoder, Protocol1Decoder) and decoder.variant == 10
        # the frames after the first chunk's are the ones that arrived within the span
        rate = _rate_line(stats.frames - frames_by_first, span_s, stats.dropped if counters else None,
                          "arrival times")
        if span_s and not counters:
            rate += "; the stream has no frame counter, so frames lost on the way are not counted"
        span = f"span {span_s:.2f} s of arrival times"
    return [stats.summary(span_s), span, rate, *channels.lines(volts_per_count)]


def _inspect_samples(recording: RecordingFile) -> list[str]:
    channels = ChannelStats()
    first_s = last_s = None
    for block in recording.blocks():
        channels.add(block.counts)
        first_s = block.t_s[0] if first_s is None else first_s
        last_s = block.t_s[-1]
    if first_s is None:
        return ["samples: 0"]
    span_s = last_s - first_s
    return [f"samples: {channels.n}", f"span {span_s:.3f} s (time column)",
            _rate_line(channels.n - 1, span_s, None, "the time column"), *channels.lines(recording.vref_v / 4096)]


def _message_rate(n: int, first_us: int, last_us: int) -> str:
    """n messages make n - 1 intervals between the first and the last."""
    return f"{(n - 1) * 1e6 / (last_us - first_us):.2f} Hz" if last_us > first_us else "-"


def _inspect_tlog(recording: RecordingFile) -> list[str]:
    by_name: collections.Counter[str] = collections.Counter()
    first_by_name: dict[str, int] = {}
    last_by_name: dict[str, int] = {}
    first_us: int | None = None
    last_us = 0
    for time_us, packet in recording.packets():
        msgid = packet[5] if packet[0] == 0xFE else int.from_bytes(packet[7:10], "little")
        message = mavlink.mavlink_map.get(msgid)
        name = message.msgname if message else f"id {msgid}"
        by_name[name] += 1
        first_by_name.setdefault(name, time_us)
        last_by_name[name] = time_us
        first_us = time_us if first_us is None else first_us
        last_us = time_us
    span = (last_us - first_us) / 1e6 if first_us is not None else 0.0
    lines = [f"packets: {sum(by_name.values())}, span {span:.2f} s"]
    lines += [f"  {name:<20}{n:>9}  {_message_rate(n, first_by_name[name], last_by_name[name])}"
              for name, n in sorted(by_name.items())]
    return lines


def describe(args: argparse.Namespace) -> list[str]:
    """The lines ``inspect`` prints for ``args.path``."""
    recording = open_recording(args.path)
    fmt = recording.format
    lines = [f"{args.path}: {fmt}, {recording.size_bytes} bytes"]
    try:
        if fmt == "tlog":
            return lines + _inspect_tlog(recording)
        if fmt == "capture":
            apply_capture_header(args, recording)
            lines.append("recorded: " + ", ".join(f"{k} {v}" for k, v in recording.header.items()))
        cfg, calibration = load_pipeline_config(args)
        recording.vref_v = calibration.board.vref_v
        if fmt in ("txt", "csv"):
            return lines + _inspect_samples(recording)
        return lines + _inspect_bytes(recording, cfg.protocol, cfg.frame_variant, cfg.rate_hz,
                                      calibration.volts_per_count)
    finally:
        recording.close()


def inspect(args: argparse.Namespace) -> int:
    print("\n".join(describe(args)))
    return 0
