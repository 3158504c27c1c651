"""``imu-gateway evaluate``: estimators side by side against a reference orientation.

Each trial (a BROAD ``.mat``, a reference CSV, a folder of them, a rig
recording, or a simulated flight) becomes a board's 12-bit counts and goes
the way live data goes: protocol-1 bytes → the gateway's decoder → sample
clock → calibration → rail detector → estimator (``build_pipeline`` with no
endpoints and a tap). Every estimator then gets the same decoded samples.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import math
from typing import Sequence

import numpy as np

from fusion.boards import ACCEL_RANGES, CHANNELS, Calibration, load_board
from fusion.estimators import ESTIMATORS
from fusion.estimators.base import Attitude
from fusion.evaluation import AXES, Fed, Run, Score, format_table, potentiometer_trial, run, score
from fusion.peers import PEER_MODULES, PEERS
from fusion.recordings import BROAD_CITATION, RecordingError, ReferenceTrial, read_trials
from fusion.sim import SCENARIOS
from fusion.trials import scenario_trial
from gateway.commandline import positive_float
from gateway.config import load_config
from gateway.errors import UserError
from gateway.files import open_recording
from gateway.framing import encode_protocol1
from gateway.pipeline import Pipeline, build_pipeline

SUMMARY = "score estimators against a reference: BROAD and CSV recordings, simulated flights, a rig"

_EPILOG = f"""\
examples:
  imu-gateway evaluate ../shared/datasets/broad/            # every BROAD trial in the folder, board TS2 at 4 g
  imu-gateway evaluate clover_5mps_last91s.csv --estimators helicopter,vqf   # a Blackbird flight CSV
  imu-gateway evaluate 06_undisturbed_fast_rotation_A.mat --board ts1 --plot figures/
  imu-gateway evaluate my_bench.csv --estimators helicopter,fusion-ahrs
  imu-gateway evaluate --scenario aggressive --seconds 60 --seeds 3
  imu-gateway evaluate rig.bin --reference-channel ax --reference-axis roll --board ts1 --accel-range 2g

A trial passes through the board's inverse calibration into 12-bit counts (clipped at the
ADC's ends: TS1's gyro rails on fast rotation), then through the gateway's decoder,
calibration, rail detector and estimator. Scores: the inclination error (angle between true
and estimated gravity direction; BROAD's heading-free measure) and roll/pitch, RMS over the
scored samples (BROAD: its movement phase).
Reference CSV: a header with t_s,ax_g,ay_g,az_g,wx_dps,wy_dps,wz_dps (body FRD), then
qw,qx,qy,qz (body to NED) or roll_deg,pitch_deg, optionally scored (1 where errors count).
Blackbird flight CSV (t_s,acc_x_mps2..gyr_z_rps in the FRD IMU frame, q_w..q_z IMU to z-up world):
read as it is, scored after a 5 s warm-up (airborne throughout: no still start).
BROAD recordings: {BROAD_CITATION}.
Peers (fusion-ahrs, madgwick, mahony, ekf) need the optional extras: pip install 'imu-gateway[evaluate]';
their gyro bias is the mean over the trial's still start, their gains fusion.peers.TUNED.
"""

# always run for the figures
_PLOT_REFERENCES = ("accel-only",)


def _available_peers() -> list[str]:
    return [name for name in PEERS if importlib.util.find_spec(PEER_MODULES[name]) is not None]


def register(sub: argparse._SubParsersAction, summary: str) -> None:
    parser = sub.add_parser("evaluate", help=summary,
                            description="Run estimators side by side and print their RMS errors and cost.",
                            epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="*", metavar="RECORDING",
                        help="BROAD .mat, reference .csv, folders of them, or one rig recording "
                             "with --reference-channel (any format gateway.files reads)")
    parser.add_argument("--scenario", choices=list(SCENARIOS), default="bench",
                        help="simulated flight when no RECORDING is given (default bench)")
    parser.add_argument("--seconds", type=positive_float, default=60.0, metavar="S",
                        help="simulated length (default 60)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="first simulation seed (default 0)")
    parser.add_argument("--seeds", type=int, default=1, metavar="K", help="flights, seeds N..N+K-1 (default 1)")
    parser.add_argument("--estimators", metavar="A,B,...",
                        help=f"which to run (default: all of {', '.join([*ESTIMATORS, *PEERS])} that are installed)")
    parser.add_argument("--reference-channel", choices=CHANNELS,
                        help="rig recording: channel carrying the potentiometer")
    parser.add_argument("--reference-axis", choices=AXES[:2], default="roll",
                        help="rig recording: its degree of freedom (default roll)")
    parser.add_argument("--still-s", type=float, default=2.0, metavar="S",
                        help="rig recording: length of the still start, for the peers' gyro bias (default 2)")
    parser.add_argument("--board", default="ts2", metavar="ts1|ts2|PATH", help="sensor board (default ts2)")
    parser.add_argument("--accel-range", choices=ACCEL_RANGES, default="4g", help="g-select range (default 4g)")
    parser.add_argument("--rate", type=positive_float, default=510.0, metavar="HZ", dest="rate_hz",
                        help="simulation and rig recording: sample rate per channel (default 510)")
    parser.add_argument("--frame-variant", choices=("auto", "9", "10"), default="auto",
                        help="protocol-1 payload of a raw rig recording (default auto)")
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


def _trials(args: argparse.Namespace, calibration: Calibration) -> list[ReferenceTrial]:
    if not args.paths:
        if args.seeds < 1:
            raise UserError("--seeds must be at least 1")
        return [scenario_trial(SCENARIOS[args.scenario], args.seconds, args.rate_hz, seed)
                for seed in range(args.seed, args.seed + args.seeds)]
    if args.reference_channel is not None:
        if len(args.paths) != 1:
            raise UserError("--reference-channel scores one rig recording at a time")
        variant = None if args.frame_variant == "auto" else int(args.frame_variant)
        recording = open_recording(args.paths[0]).read(rate_hz=args.rate_hz, frame_variant=variant)
        return [potentiometer_trial(args.paths[0], recording.t_s, recording.counts, calibration,
                                    args.reference_channel, args.reference_axis, args.still_s, args.rate_hz)]
    try:
        return read_trials(args.paths)
    except RecordingError as exc:
        raise UserError(f"{exc} (a rig recording needs --reference-channel)") from None


@dataclasses.dataclass
class GatewayReplay:
    """A trial as the gateway saw it: what its estimator was fed, and the rails."""

    fed: Fed
    rail_episodes: int
    clip_counts: list[int]


def replay_through_gateway(trial: ReferenceTrial, calibration: Calibration, board: str = "ts2") -> GatewayReplay:
    """The trial's counts as protocol-1 bytes (with frame counters), through ``build_pipeline``'s path.

    The pipeline runs an estimator, which changes nothing of what the stages before it feed it: the
    cheapest one runs (gyro-only, 2 µs a sample), and the callers run theirs on ``fed``."""
    counts = trial.counts(calibration)
    data = b"".join(encode_protocol1(c, i & 0xFF) for i, c in enumerate(counts.tolist()))
    cfg = load_config(None, {"source": None, "protocol": 1, "frame_variant": 10, "board": board,
                             "accel_range": calibration.accel_range, "rate_hz": trial.rate_hz,
                             "estimator": "gyro-only"})
    samples: list[Sequence[float]] = []
    railed: list[int] = []
    stamps: list[float] = []
    pipeline: Pipeline

    def tap(t_s: float, frame_counts: Sequence[int] | None, sample: Sequence[float], attitude: Attitude) -> None:
        samples.append(sample)
        railed.append(pipeline.railed_mask)
        stamps.append(t_s)

    pipeline = build_pipeline(cfg, calibration, None, tap=tap)
    chunk = 4096
    for i in range(0, len(data), chunk):
        pipeline.feed(data[i:i + chunk])
    if len(samples) != len(counts):
        raise RuntimeError(f"{trial.name}: {len(counts)} frames sent, {len(samples)} decoded")
    t = np.array(stamps)
    dt = np.diff(t, prepend=t[0] - 1.0 / trial.rate_hz)
    fed = Fed(np.array(samples, dtype=float), dt, np.array(railed, dtype=np.int64))
    return GatewayReplay(fed, pipeline.rail_episodes, list(pipeline.clip_counts))


def _summary(trials: Sequence[ReferenceTrial], scores: dict[str, list[Score]]) -> str:
    names = list(scores)
    width = max(12, *(len(n) + 2 for n in names))
    head = f"{'trial':<34}" + "".join(f"{n:>{width}}" for n in names)
    lines = ["inclination RMS (°) per trial", head, "-" * len(head)]
    for i, trial in enumerate(trials):
        cells = "".join(f"{scores[n][i].inclination_rms_deg:{width}.2f}" for n in names)
        lines.append(f"{trial.name[:33]:<34}{cells}")
    gm = [math.exp(float(np.mean(np.log([max(s.inclination_rms_deg, 1e-9) for s in scores[n]])))) for n in names]
    lines.append(f"{'geometric mean':<34}" + "".join(f"{v:{width}.2f}" for v in gm))
    return "\n".join(lines)


def evaluate(args: argparse.Namespace) -> int:
    names = _names(args.estimators)
    calibration = load_board(args.board).calibration(args.accel_range)
    trials = _trials(args, calibration)
    if args.plot and importlib.util.find_spec("matplotlib") is None:
        raise UserError("--plot needs matplotlib: pip install 'imu-gateway[plot]'")
    scores: dict[str, list[Score]] = {name: [] for name in names}
    for trial in trials:
        replay = replay_through_gateway(trial, calibration, args.board)
        runs = {name: run(name, trial, replay.fed) for name in names}
        for name in names:
            scores[name].append(score(runs[name], trial))
        rails = (f"; railed: {replay.rail_episodes} episodes, samples per channel "
                 f"{' '.join(map(str, replay.clip_counts))}" if replay.rail_episodes else "")
        print(format_table(f"\n{trial.name} ({len(trial.t_s)} samples at {trial.rate_hz:.6g} Hz, "
                           f"board {args.board} {args.accel_range}{rails})",
                           [scores[name][-1] for name in names]))
        if trial.source:
            print(f"data: {trial.source}")
        if args.plot:
            from fusion.plots import plot_trial
            drawn: dict[str, Run] = dict(runs)
            for name in _PLOT_REFERENCES:
                drawn.setdefault(name, run(name, trial, replay.fed))
            for path in plot_trial(trial, drawn, args.plot):
                print(f"wrote {path}")
    if len(trials) > 1:
        print("\n" + _summary(trials, scores))
    return 0
