"""``imu-gateway calibrate``: a board file from bench recordings (docs/calibration.md: tumble, sensitivity, rig)."""

from __future__ import annotations

import argparse
import functools
import os
from typing import Any, Callable, NamedTuple

import numpy as np

from fusion.boards import ACCEL_RANGES, AXES, CHANNELS, Board, BoardEdit
from fusion.calibration import (
    ACCEL_SENSITIVITY_V_PER_G,
    REPORT_POTENTIOMETER,
    CalibrationError,
    PotentiometerFit,
    RigAccelProblem,
    RigGyroProblem,
    error_surface,
    fit_potentiometer,
    fit_sensitivity_bias,
    fit_six_position,
    rig_reference_deg,
)
from fusion.quality import rate_from_times
from gateway.commandline import positive_float, positive_int
from gateway.errors import UserError
from gateway.files import Recording, open_recording
from tools.bench_output import format_table, pyplot, save_figure

SUMMARY = "calibrate a sensor board from bench recordings"

# Where a new board file starts when neither --board nor an existing --board-out is given (the gateway's default).
DEFAULT_START_BOARD = "ts2"
_SURFACE_POINTS = 61

_EPILOG = """\
examples:
  imu-gateway calibrate rig pitch.bin --reference-channel wz --axis ax --range 4g --board ts1 --board-out mine.yaml
  imu-gateway calibrate rig pitch.bin --reference-channel wz --axis wy --board-out mine.yaml --surface wy.png
  imu-gateway calibrate rig marks.bin --reference-channel wz --axis az --range 4g --marks=-30,0,30,60,90 \
      --board-out mine.yaml
  imu-gateway calibrate sensitivity still_1.5g.bin still_2g.bin still_4g.bin still_6g.bin --board-out mine.yaml
  imu-gateway calibrate static pose*.bin --range 4g --board-out mine.yaml

Recordings: any file replay reads (raw bytes, .imucap captures, the report's 8-column .txt, CSV).
Each run updates --board-out (or creates it from --board): the axes and ranges it calibrated are
replaced, everything else is kept, and a calibration_log entry records the date, the recordings
and the residuals. See docs/calibration.md for a whole board, step by step.
"""


def register(sub: argparse._SubParsersAction, summary: str) -> None:
    parser = sub.add_parser("calibrate", help=summary,
                            description="Calibrate a sensor board from recordings and write its board file.",
                            epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    # the logging level main() sets: these commands print their results, logging stays at its default
    parser.set_defaults(verbose=False, quiet=False)
    methods = parser.add_subparsers(dest="method", metavar="METHOD", required=True)

    rig = methods.add_parser(
        "rig", help="the report's method: one axis against a potentiometer on a 1-DOF rig",
        description="Fit (bias, k) of one axis by minimising the RMS error between its angle and the rig's "
                    "potentiometer (docs/calibration.md §3). The rig angle is pitch for ax/wy, roll for ay/wx, yaw "
                    "for wz and tilt from level for az, positive in the sense of docs/conventions.md §3 "
                    "(--reverse otherwise).")
    rig.add_argument("recording", metavar="REC", help="recording with the potentiometer on one channel")
    rig.add_argument("--reference-channel", required=True, choices=CHANNELS,
                     help="the channel that carries the potentiometer")
    rig.add_argument("--axis", required=True, choices=CHANNELS, help="the sensor axis to calibrate")
    rig.add_argument("--range", choices=ACCEL_RANGES, help="g-select range of the recording (accelerometer "
                     "axes; default: the recording's own header)")
    rig.add_argument("--marks", type=_numbers, metavar="DEG,DEG,...",
                     help="fit the potentiometer: the marked angles the rig was held at, in order")
    rig.add_argument("--marks-recording", metavar="REC",
                     help="the recording for --marks, if not REC itself (same reference channel)")
    rig.add_argument("--pot-fit", type=_numbers, metavar="DEG_PER_V,OFFSET_DEG",
                     help="a potentiometer fit from before (default: the report's rig, 69.5,-54.3)")
    rig.add_argument("--reverse", action="store_true",
                     help="the rig angle rises opposite to the axis's positive sense")
    rig.add_argument("--windows", type=positive_int, default=10, metavar="N", help="gyro: windows to fit (default 10)")
    rig.add_argument("--window", type=positive_float, default=3.0, dest="window_s", metavar="S",
                     help="gyro: window length, s (default 3)")
    rig.add_argument("--surface", metavar="PNG", help="draw the RMS error surface over (bias, k)")
    _add_common(rig)
    rig.set_defaults(func=_refusals_are_user_errors(calibrate_rig))

    sensitivity = methods.add_parser(
        "sensitivity", help="accelerometer bias by g-select sensitivity variation (docs/calibration.md §2)",
        description="Bias of each accelerometer axis as the intercept of its still output against the "
                    "range's sensitivity (docs/calibration.md §2); k is the datasheet's. Do not move the board "
                    "between recordings.")
    sensitivity.add_argument("recordings", nargs="+", metavar="REC",
                             help="still recordings, one per range: 1.5g 2g 4g 6g in that order unless --ranges")
    sensitivity.add_argument("--ranges", type=_ranges, metavar="R,R,...",
                             help="the range of each recording, in order (default: their headers, else 1.5g,2g,4g,6g)")
    _add_common(sensitivity)
    sensitivity.set_defaults(func=_refusals_are_user_errors(calibrate_sensitivity))

    static = methods.add_parser(
        "static", help="six-position tumble: accelerometer bias and scale, gyro bias",
        description="Bias and scale of each accelerometer axis so that |a| = 1 g in every still pose, "
                    "the gyro bias from the same data (as ArduPilot and PX4 do). One recording per pose, "
                    "each axis up once and down once, in any order; with tilted poses as well, cross-axis "
                    "terms are fitted and logged.")
    static.add_argument("recordings", nargs="+", metavar="REC", help="still recordings, one per pose")
    static.add_argument("--range", choices=ACCEL_RANGES, help="g-select range of the recordings "
                        "(default: their own headers)")
    _add_common(static)
    static.set_defaults(func=_refusals_are_user_errors(calibrate_static))


def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--board-out", required=True, metavar="PATH", help="the board file to write or update")
    parser.add_argument("--board", metavar="ts1|ts2|PATH",
                        help="the board file to start from (default: --board-out if it exists, "
                             f"else {DEFAULT_START_BOARD})")
    parser.add_argument("--rate", type=positive_float, default=510.0, dest="rate_hz", metavar="HZ",
                        help="sample rate of raw byte recordings (default 510)")
    parser.add_argument("--frame-variant", type=int, choices=(9, 10),
                        help="protocol-1 payload of raw recordings (default: detect)")


def _numbers(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {text!r}") from None


def _ranges(text: str) -> list[str]:
    ranges = text.split(",")
    bad = [r for r in ranges if r not in ACCEL_RANGES]
    if bad:
        raise argparse.ArgumentTypeError(f"{', '.join(bad)}: not one of {', '.join(ACCEL_RANGES)}")
    return ranges


class _Session:
    """One calibration run: the board it starts from, the recordings it reads, the file it writes."""

    def __init__(self, args: argparse.Namespace, paths: list[str]) -> None:
        self.args = args
        self.paths = paths
        start = args.board or (args.board_out if os.path.isfile(args.board_out) else DEFAULT_START_BOARD)
        self.board = BoardEdit(start)
        self.start = self.board.start
        print(f"starting from board {self.start.name} ({self.board.start_path})")
        self.recordings = [self.read(p) for p in paths]

    def read(self, path: str) -> Recording:
        return open_recording(path, self.start.vref_v).read(rate_hz=self.args.rate_hz,
                                                            frame_variant=self.args.frame_variant)

    def accel_range(self, given: str | None) -> str:
        """--range, else the range every recording's header names."""
        if given:
            return given
        named = {str(r.header.get("accel_range")) for r in self.recordings}
        if len(named) == 1 and named <= set(ACCEL_RANGES):
            return named.pop()
        raise UserError("which g-select range were the recordings made at? pass --range "
                        f"({', '.join(ACCEL_RANGES)}); raw and text recordings do not say")

    def write(self, method: str, results: dict[str, Any]) -> Board:
        """Log the run in the board file and write it; a result that would not load is refused."""
        board = self.board.write(self.args.board_out, method, self.paths, results)
        print(f"wrote {self.args.board_out}: board {board.name}, accelerometer ranges {', '.join(board.accel)}")
        return board


def _refusals_are_user_errors(command: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """A calibrator's refusal (recordings that cannot give the calibration) is the user's to fix: exit status 2."""
    @functools.wraps(command)
    def run(args: argparse.Namespace) -> int:
        try:
            return command(args)
        except CalibrationError as exc:
            raise UserError(str(exc)) from None
    return run


# --- rig -------------------------------------------------------------------------------------


def _potentiometer(session: _Session, recording: Recording, reference: int) -> PotentiometerFit:
    args = session.args
    if args.marks:
        source = session.read(args.marks_recording) if args.marks_recording else recording
        pot = fit_potentiometer(source.volts[:, reference], rate_from_times(source.t_s), args.marks)
        print(f"potentiometer: angle = {pot.deg_per_v:.2f} V {pot.offset_deg:+.2f} deg, fitted at "
              f"{len(args.marks)} marks, RMS error {pot.rms_error_deg:.2f} deg")
        return pot
    if args.pot_fit:
        if len(args.pot_fit) != 2:
            raise UserError("--pot-fit takes two numbers: DEG_PER_V,OFFSET_DEG (e.g. 69.5,-54.3)")
        pot = PotentiometerFit(*args.pot_fit)
    else:
        pot = REPORT_POTENTIOMETER
        print("potentiometer: the report's rig fit (--marks fits yours)")
    print(f"potentiometer: angle = {pot.deg_per_v:.2f} V {pot.offset_deg:+.2f} deg")
    return pot


def calibrate_rig(args: argparse.Namespace) -> int:
    if args.axis == args.reference_channel:
        raise UserError(f"--axis {args.axis} is the reference channel: the potentiometer replaces that sensor")
    session = _Session(args, [args.recording])
    recording = session.recordings[0]
    reference = CHANNELS.index(args.reference_channel)
    pot = _potentiometer(session, recording, reference)
    reference_deg = rig_reference_deg(recording.volts[:, reference], pot, args.reverse)
    volts = recording.volts[:, CHANNELS.index(args.axis)]
    results: dict[str, Any] = {"axis": args.axis, "reference_channel": args.reference_channel,
                               "potentiometer": {"deg_per_v": pot.deg_per_v, "offset_deg": pot.offset_deg},
                               "reversed": args.reverse}
    if args.axis.startswith("a"):
        surface = _rig_accelerometer(session, volts, reference_deg, results)
    else:
        surface = _rig_gyro(session, volts, recording.t_s, reference_deg, results)
    session.write("rig", results)
    if args.surface:
        _draw_surface(args.surface, surface)
    return 0


class _Surface(NamedTuple):
    """What --surface draws: the cost, the optimum it found, and how far to look around it."""

    cost: Callable[[float, float], float]
    bias_v: float
    k: float
    bias_span_v: float
    title: str


def _rig_accelerometer(session: _Session, volts: np.ndarray, reference_deg: np.ndarray,
                       results: dict[str, Any]) -> _Surface:
    args = session.args
    accel_range = session.accel_range(args.range)
    problem = RigAccelProblem(volts, reference_deg, args.axis)
    fit = problem.fit()
    session.board.set_axis("accel", args.axis[1], {"bias_v": fit.bias_v, "k_g_per_v": fit.k,
                                                   "rms_error_g": fit.rms_error_g, "rms_error_deg": fit.rms_error_deg},
                           accel_range)
    print(format_table(
        ("axis", "range", "bias (V)", "k (g/V)", "1/k (V/g)", "RMS error (g)", "RMS error (deg)"),
        [(args.axis, accel_range, f"{fit.bias_v:.4f}", f"{fit.k:.4f}", f"{1 / fit.k:.4f}",
          f"{fit.rms_error_g:.4f}", f"{fit.rms_error_deg:.3f}")]))
    results.update(range=accel_range, bias_v=fit.bias_v, k_g_per_v=fit.k, rms_error_g=fit.rms_error_g,
                   rms_error_deg=fit.rms_error_deg)
    return _Surface(problem.rms_deg, fit.bias_v, fit.k, 0.2, f"{args.axis} at {accel_range}")


def _rig_gyro(session: _Session, volts: np.ndarray, t_s: np.ndarray, reference_deg: np.ndarray,
              results: dict[str, Any]) -> _Surface:
    args = session.args
    problem = RigGyroProblem(volts, t_s, reference_deg, args.axis, args.windows, args.window_s)
    fit = problem.fit()
    session.board.set_axis("gyro", args.axis[1], {"bias_v": fit.bias_v, "k_dps_per_v": fit.k,
                                                  "k_sd_dps_per_v": fit.k_sd, "bias_sd_v": fit.bias_sd_v,
                                                  "rms_error_deg": fit.rms_error_deg})
    print(format_table(
        ("axis", "k (deg/s/V)", "bias (V)", "sigma k (deg/s/V)", "sigma bias (V)", "windows", "RMS error (deg)"),
        [(args.axis, f"{fit.k:.2f}", f"{fit.bias_v:.4f}", f"{fit.k_sd:.2f}", f"{fit.bias_sd_v:.4f}",
          f"{len(fit.windows)}/{args.windows}", f"{fit.rms_error_deg:.3f}")]))
    results.update(bias_v=fit.bias_v, k_dps_per_v=fit.k, k_sd_dps_per_v=fit.k_sd, bias_sd_v=fit.bias_sd_v,
                   rms_error_deg=fit.rms_error_deg, window_s=args.window_s,
                   windows={"k_dps_per_v": [w.k for w in fit.windows], "bias_v": [w.bias_v for w in fit.windows]})
    first = fit.windows[0]
    return _Surface(problem.rms_deg, first.bias_v, first.k, 0.02, f"{args.axis}, first window")


def _draw_surface(path: str, surface: _Surface) -> None:
    """The RMS error over (bias, k) around the optimum, as Figures 6.43a and 6.46."""
    cost, bias_v, k = surface.cost, surface.bias_v, surface.k
    biases = np.linspace(bias_v - surface.bias_span_v, bias_v + surface.bias_span_v, _SURFACE_POINTS)
    ks = np.linspace(0.5 * k, 1.5 * k, _SURFACE_POINTS)
    errors = error_surface(cost, biases, ks)
    plt = pyplot()
    figure = plt.figure(figsize=(7, 5))
    ax = figure.add_subplot(projection="3d")
    k_grid, bias_grid = np.meshgrid(ks, biases)
    ax.plot_surface(bias_grid, k_grid, errors, cmap="viridis", linewidth=0)
    ax.scatter([bias_v], [k], [cost(bias_v, k)], color="red", s=30)
    ax.set_xlabel("bias (V)")
    ax.set_ylabel("k")
    ax.set_zlabel("RMS error (deg)")
    ax.set_title(f"RMS error surface, {surface.title}: minimum at bias {bias_v:.4f} V, k {k:.4g}")
    save_figure(figure, path)


# --- sensitivity variation -------------------------------------------------------------------


def calibrate_sensitivity(args: argparse.Namespace) -> int:
    session = _Session(args, args.recordings)
    ranges = args.ranges or [r.header.get("accel_range") for r in session.recordings]
    if None in ranges:
        if len(args.recordings) != len(ACCEL_RANGES):
            raise UserError(f"{len(args.recordings)} recordings: name their ranges with --ranges "
                            "(the default order 1.5g,2g,4g,6g needs four)")
        ranges = list(ACCEL_RANGES)
    if len(ranges) != len(args.recordings) or len(set(ranges)) != len(ranges):
        raise UserError(f"--ranges names {len(ranges)} ranges for {len(args.recordings)} recordings; "
                        "give one distinct range per recording")
    means = {r: rec.volts[:, :3].mean(axis=0) for r, rec in zip(ranges, session.recordings, strict=False)}
    fit = fit_sensitivity_bias(means)
    print(format_table(("range", "sensitivity (V/g)", "ax (V)", "ay (V)", "az (V)"),
                       [(r, f"{ACCEL_SENSITIVITY_V_PER_G[r]:.3f}", *(f"{v:.4f}" for v in means[r]))
                        for r in fit.ranges]))
    print(format_table(("axis", "bias (V)", "g along axis", "line RMS error (V)"),
                       [(f"a{a}", f"{fit.bias_v[i]:.4f}", f"{fit.gravity_g[i]:+.3f}", f"{fit.rms_error_v[i]:.4f}")
                        for i, a in enumerate(AXES)]))
    for r in fit.ranges:
        for i, a in enumerate(AXES):
            k = 1.0 / ACCEL_SENSITIVITY_V_PER_G[r]
            session.board.set_axis("accel", a, {"bias_v": fit.bias_v[i], "k_g_per_v": k}, r)
    ks = ", ".join(f"{r} {1 / ACCEL_SENSITIVITY_V_PER_G[r]:.4g} g/V" for r in fit.ranges)
    print(f"k of each range: the datasheet's ({ks})")
    session.write("sensitivity", {"ranges": list(fit.ranges), "bias_v": fit.bias_v, "gravity_g": fit.gravity_g,
                                  "line_rms_error_v": fit.rms_error_v, "k": "datasheet"})
    return 0


# --- six-position tumble ---------------------------------------------------------------------


def calibrate_static(args: argparse.Namespace) -> int:
    session = _Session(args, args.recordings)
    accel_range = session.accel_range(args.range)
    fit = fit_six_position([r.volts for r in session.recordings])
    print(format_table(("recording", "pose"),
                       [(p, str(pose)) for p, pose in zip(args.recordings, fit.poses, strict=True)]))
    print(format_table(("axis", "range", "bias (V)", "k (g/V)", "1/k (V/g)", "RMS error (g)"),
                       [(f"a{a}", accel_range, f"{fit.bias_v[i]:.4f}", f"{fit.k[i]:.4f}", f"{1 / fit.k[i]:.4f}",
                         f"{fit.rms_error_g[i]:.4f}") for i, a in enumerate(AXES)]))
    print(format_table(("axis", "bias (V)", "sigma over poses (V)", "k (deg/s/V, kept)"),
                       [(f"w{a}", f"{fit.gyro_bias_v[i]:.4f}", f"{fit.gyro_bias_sd_v[i]:.4f}",
                         f"{session.start.gyro[i].k:.2f}") for i, a in enumerate(AXES)]))
    for i, a in enumerate(AXES):
        session.board.set_axis("accel", a, {"bias_v": fit.bias_v[i], "k_g_per_v": fit.k[i],
                                      "rms_error_g": fit.rms_error_g[i]}, accel_range)
        session.board.set_axis("gyro", a, {"bias_v": fit.gyro_bias_v[i], "bias_sd_v": fit.gyro_bias_sd_v[i]})
    results: dict[str, Any] = {"range": accel_range, "poses": [str(p) for p in fit.poses],
                               "bias_v": fit.bias_v, "k_g_per_v": fit.k, "rms_error_g": fit.rms_error_g,
                               "gyro_bias_v": fit.gyro_bias_v, "gyro_bias_sd_v": fit.gyro_bias_sd_v}
    if fit.cross_axis_g_per_v is not None:
        print("cross-axis terms (g/V, logged; the gateway applies bias and k only):")
        print(format_table(("", "x", "y", "z"), [(a, *(f"{v:+.4f}" for v in row))
                                                 for a, row in zip(AXES, fit.cross_axis_g_per_v, strict=False)]))
        results["cross_axis_g_per_v"] = fit.cross_axis_g_per_v
    session.write("static", results)
    return 0
