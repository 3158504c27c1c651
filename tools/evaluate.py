"""``imu-gateway evaluate``: estimators side by side against a reference, as the report's Tables 6.9–6.10."""

from __future__ import annotations

import argparse
import importlib.util

from fusion.boards import ACCEL_RANGES, CHANNELS, load_board
from fusion.estimators import ESTIMATORS
from fusion.evaluation import AXES, Run, Trial, format_table, potentiometer_trial, run, simulated_trial
from fusion.evaluation import evaluate as evaluate_trials
from fusion.peers import PEER_MODULES, PEERS
from gateway.commandline import positive_float
from gateway.errors import UserError
from gateway.simulator import SCENARIOS

SUMMARY = "score estimators side by side against simulated truth or a rig's reference"

_EPILOG = """\
examples:
  imu-gateway evaluate --scenario hover --seconds 60 --seeds 3
  imu-gateway evaluate --scenario aggressive --estimators helicopter,fusion-ahrs,madgwick --plot figures/
  imu-gateway evaluate rig.bin --reference-channel ax --reference-axis roll --board ts1 --accel-range 2g

On a recording, one ADC channel carries the rig's potentiometer (angle = 69.5 V - 54.3,
smoothed over 21 samples, as the report's rig); that channel is fed to the estimators as zero.
Peers (fusion-ahrs, madgwick, mahony, ekf) need the optional extras: pip install 'imu-gateway[evaluate]'.
Their gyro bias is the mean over the still start (--still-s), their gains fusion.peers.TUNED.
"""

# always run for the figures, which draw them as the report's Figures 6.62-6.66 do
_PLOT_REFERENCES = ("accel-only", "gyro-only")


def _available_peers() -> list[str]:
    return [name for name in PEERS if importlib.util.find_spec(PEER_MODULES[name]) is not None]


def register(sub: argparse._SubParsersAction, summary: str) -> None:
    parser = sub.add_parser("evaluate", help=summary,
                            description="Run estimators side by side and print their RMS errors and cost.",
                            epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", nargs="?", metavar="RECORDING",
                        help="recording with a reference channel (any format gateway.files reads)")
    parser.add_argument("--scenario", choices=list(SCENARIOS), default="bench",
                        help="simulated flight when no RECORDING is given (default bench)")
    parser.add_argument("--seconds", type=positive_float, default=60.0, metavar="S",
                        help="simulated length (default 60)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="first simulation seed (default 0)")
    parser.add_argument("--seeds", type=int, default=1, metavar="K", help="flights, seeds N..N+K-1 (default 1)")
    parser.add_argument("--estimators", metavar="A,B,...",
                        help=f"which to run (default: all of {', '.join([*ESTIMATORS, *PEERS])} that are installed)")
    parser.add_argument("--reference-channel", choices=CHANNELS, help="channel carrying the potentiometer")
    parser.add_argument("--reference-axis", choices=AXES[:2], default="roll",
                        help="the rig's degree of freedom (default roll)")
    parser.add_argument("--still-s", type=float, default=2.0, metavar="S",
                        help="recording: length of the still start, for the peers' gyro bias (default 2)")
    parser.add_argument("--skip-s", type=float, default=1.0, metavar="S",
                        help="not scored at the start (default 1)")
    parser.add_argument("--board", default="ts2", metavar="ts1|ts2|PATH", help="sensor board (default ts2)")
    parser.add_argument("--accel-range", choices=ACCEL_RANGES, default="4g", help="g-select range (default 4g)")
    parser.add_argument("--rate", type=positive_float, default=510.0, metavar="HZ", dest="rate_hz",
                        help="sample rate per channel (default 510)")
    parser.add_argument("--frame-variant", choices=("auto", "9", "10"), default="auto",
                        help="protocol-1 payload of a raw recording (default auto)")
    parser.add_argument("--plot", metavar="DIR", help="write PNG figures here (needs matplotlib)")
    parser.set_defaults(func=evaluate)


def _names(text: str | None) -> list[str]:
    if text is None:
        return [*ESTIMATORS, *_available_peers()]
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in ESTIMATORS and n not in PEERS]
    if unknown or not names:
        raise UserError(f"--estimators: unknown {', '.join(unknown) or '(none given)'}; "
                        f"choose from {', '.join([*ESTIMATORS, *PEERS])}")
    missing = [n for n in names if n in PEERS and n not in _available_peers()]
    if missing:
        raise UserError(f"--estimators: {', '.join(missing)} need the optional extras: "
                        "pip install 'imu-gateway[evaluate]'")
    return names


def _trials(args: argparse.Namespace) -> list[Trial]:
    calibration = load_board(args.board).calibration(args.accel_range)
    if args.path is None:
        if args.seconds <= 0 or args.seeds < 1:
            raise UserError("--seconds must be positive and --seeds at least 1")
        return [simulated_trial(args.scenario, args.seconds, seed, calibration, args.rate_hz)
                for seed in range(args.seed, args.seed + args.seeds)]
    if args.reference_channel is None:
        raise UserError("a recording needs --reference-channel: the ADC channel carrying the potentiometer")
    from gateway.files import open_recording
    variant = None if args.frame_variant == "auto" else int(args.frame_variant)
    recording = open_recording(args.path).read(rate_hz=args.rate_hz, frame_variant=variant)
    return [potentiometer_trial(args.path, recording.t_s, recording.counts, calibration, args.reference_channel,
                                args.reference_axis, args.still_s, args.rate_hz)]


def evaluate(args: argparse.Namespace) -> int:
    names = _names(args.estimators)
    trials = _trials(args)
    scores, runs = evaluate_trials(names, trials, args.skip_s)
    title = args.path or f"{args.scenario}: {len(trials)} × {args.seconds:g} s from seed {args.seed}"
    print(format_table(f"{title} (RMS after {args.skip_s:g} s; median cost per update)", scores))
    if args.plot:
        if importlib.util.find_spec("matplotlib") is None:
            raise UserError("--plot needs matplotlib: pip install 'imu-gateway[plot]'")
        from fusion.plots import plot_trial
        for i, trial in enumerate(trials):
            drawn: dict[str, Run] = {name: runs[name][i] for name in names}
            for name in _PLOT_REFERENCES:
                drawn.setdefault(name, run(name, trial))
            for path in plot_trial(trial, drawn, args.plot):
                print(f"wrote {path}")
    return 0
