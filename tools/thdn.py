"""``imu-gateway thdn``: THD+N of the acquisition channel from recordings of a sine (docs/calibration.md §5)."""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from fusion.boards import CHANNELS
from fusion.plots import fitted_range
from fusion.quality import ThdnResult, rate_from_times, thdn
from gateway.commandline import positive_float
from gateway.errors import UserError
from gateway.files import open_recording
from tools.bench_output import format_table, pyplot, save_figure

SUMMARY = "THD+N of one channel from recordings of a sine test signal"

_EPILOG = """\
examples:
  imu-gateway thdn 100Hz.txt --channel az                    THD+N of a 100 Hz sine on az
  imu-gateway thdn 100Hz.bin --channel az --plot 100Hz.png   and its spectrum
  imu-gateway thdn sweep/ --channel az --sweep --plot thdn.png
                                                             every recording in sweep/ (docs/calibration.md §5)

Feed the channel a sine from a function generator (within the ADC's 0-3.3 V) and record a few
seconds per frequency. THD+N = (total power - power at the test frequency) / power at the test
frequency (docs/conventions.md §5), from the spectrum; it is printed as a fraction (the report's unit) and in dB.
"""


def register(sub: argparse._SubParsersAction, summary: str) -> None:
    parser = sub.add_parser("thdn", help=summary,
                            description="THD+N of one channel of a recording of a sine test signal.",
                            epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", metavar="PATH", help="a recording, or with --sweep a folder of them")
    parser.add_argument("--channel", required=True, choices=CHANNELS, help="the channel carrying the sine")
    parser.add_argument("--plot", metavar="PNG", help="draw the spectrum (with --sweep: THD+N against frequency)")
    parser.add_argument("--sweep", action="store_true", help="PATH is a folder: one recording per test frequency")
    parser.add_argument("--rate", type=positive_float, default=510.0, dest="rate_hz", metavar="HZ",
                        help="sample rate of raw byte recordings (default 510)")
    parser.set_defaults(func=run_thdn, verbose=False, quiet=False)


def measure(path: str, channel: str, rate_hz: float) -> ThdnResult:
    """THD+N of ``channel`` in the recording at ``path``, at the rate its time stamps give."""
    recording = open_recording(path).read(rate_hz=rate_hz)
    try:
        return thdn(recording.volts[:, CHANNELS.index(channel)], rate_from_times(recording.t_s))
    except ValueError as exc:
        raise UserError(f"{path}: {exc}") from None


def run_thdn(args: argparse.Namespace) -> int:
    if args.sweep:
        return _sweep(args)
    if os.path.isdir(args.path):
        raise UserError(f"{args.path} is a folder: pass --sweep to measure every recording in it")
    result = measure(args.path, args.channel, args.rate_hz)
    print(f"{args.path} {args.channel}: test frequency {result.test_freq_hz:.2f} Hz, "
          f"THD+N {result.thdn:.4f} ({result.thdn_db:.1f} dB)")
    if args.plot:
        _plot_spectrum(args.plot, result, f"{os.path.basename(args.path)}, {args.channel}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    if not os.path.isdir(args.path):
        raise UserError(f"--sweep: {args.path} is not a folder")
    names = sorted(n for n in os.listdir(args.path)
                   if not n.startswith(".") and os.path.isfile(os.path.join(args.path, n)))
    measured: list[tuple[str, ThdnResult]] = []
    for name in names:
        try:
            measured.append((name, measure(os.path.join(args.path, name), args.channel, args.rate_hz)))
        except UserError as exc:
            print(f"skipped {exc}", file=sys.stderr)
    if not measured:
        raise UserError(f"{args.path}: no recording in it could be read")
    measured.sort(key=lambda item: item[1].test_freq_hz)
    print(format_table(("Frequency (Hz)", "THD+N", "THD+N (dB)", "recording"),
                       [(f"{r.test_freq_hz:.2f}", f"{r.thdn:.4f}", f"{r.thdn_db:.1f}", name) for name, r in measured]))
    if args.plot:
        plt = pyplot()
        figure, ax = plt.subplots(figsize=(7, 4))
        thdn = [r.thdn for _, r in measured]
        ax.plot([r.test_freq_hz for _, r in measured], thdn, "o-")
        # from zero, and at least 0.05 tall: a flat sweep stays a flat line, not a peak
        ax.set_ylim(0.0, max(fitted_range([np.array(thdn)], 0.0, 100.0, min_span=0.05)[1], 0.05))
        ax.set_xlabel("test frequency (Hz)")
        ax.set_ylabel("THD+N")
        ax.set_title(f"THD+N of the acquisition channel, {args.channel}")
        ax.grid(True)
        save_figure(figure, args.plot)
    return 0


def _plot_spectrum(path: str, result: ThdnResult, title: str) -> None:
    """The power spectrum in dB with the band counted as the fundamental shaded, as Figure 6.33."""
    plt = pyplot()
    figure, ax = plt.subplots(figsize=(7, 4))
    floor = np.max(result.power_v2) * 1e-12
    ax.plot(result.freqs_hz, 10 * np.log10(result.power_v2 + floor), linewidth=0.8)
    ax.axvspan(result.test_freq_hz - result.half_band_hz, result.test_freq_hz + result.half_band_hz,
               color="orange", alpha=0.3, label=f"fundamental, {result.test_freq_hz:.2f} Hz")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("power (dB V²)")
    ax.set_title(f"{title}: THD+N {result.thdn:.4f} ({result.thdn_db:.1f} dB)")
    ax.legend()
    ax.grid(True)
    save_figure(figure, path)
