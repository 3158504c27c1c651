"""The open AHRS libraries' tuning for the estimator benchmark (bench/estimators.py): one gain set per library.

One gain per library for the whole benchmark, the lowest geometric mean of the error (BROAD
inclination and simulated roll/pitch together) over one seed of every simulated scenario and the
first minute of three BROAD recordings (the ahrs filters cost 130-350 µs a sample): a grid on the
benchmark itself, which favours them. It prints each grid point and the best; the chosen gains are
copied by hand into ``fusion.peers.TUNED``.

    .venv/bin/python bench/peer_tuning.py [--jobs 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from bench.estimators import TrialSpec, make_trial, trial_specs
from fusion.boards import load_board
from fusion.evaluation import Run, errors, fed_from_calibration, peer_start
from fusion.peers import TUNED, PeerSettings, make_peer
from fusion.recordings import ReferenceTrial

PEER_GRIDS: dict[str, list[PeerSettings]] = {
    "fusion-ahrs": [PeerSettings(gain=g) for g in (0.1, 0.2, 0.3, 0.5, 1.0)],
    "madgwick": [PeerSettings(gain=g) for g in (0.01, 0.03, 0.1)],
    # the library refuses k_I = 0: 1e-6 is its integral term off
    "mahony": [PeerSettings(gain=0.3, integral_gain=1e-6), PeerSettings(gain=1.0, integral_gain=1e-6),
               PeerSettings(gain=0.3, integral_gain=0.01)],
    "ekf": [PeerSettings(gain=v) for v in (1.0, 10.0, 100.0)],
}


TUNE_BROAD = ("01", "06", "15")     # slow rotation, fast rotation, fast translation
TUNE_MOVEMENT_S = 60.0              # of each, the still start and this much of the movement


def _tune_trials() -> list[tuple[TrialSpec, ReferenceTrial]]:
    specs, skipped = trial_specs(quick=True)
    if skipped:
        print(skipped)
    out = []
    for spec in specs:
        if spec.kind == "broad-moving":
            continue        # shown in the benchmark, not tuned on (the peers' tuning stays what it was)
        if spec.kind == "broad" and spec.arg and Path(spec.arg).name[:2] not in TUNE_BROAD:
            continue
        trial = make_trial(spec)
        if spec.kind == "broad":
            n = int((trial.still_s + TUNE_MOVEMENT_S) * trial.rate_hz)
            trial = dataclasses.replace(trial, t_s=trial.t_s[:n], accel_g=trial.accel_g[:n],
                                        gyro_dps=trial.gyro_dps[:n], down_body=trial.down_body[:n],
                                        yaw_deg=trial.yaw_deg[:n], scored=trial.scored[:n])
        out.append((spec, trial))
    return out


def _tune_task(task: tuple[TrialSpec, ReferenceTrial, str]) -> list[tuple[str, int, float]]:
    """One trial, one library, its whole grid: the error measure of each grid point.

    The peers ignore the railed mask, so the matrix calibration feeds them what the gateway would.
    """
    spec, trial, name = task
    fed = fed_from_calibration(trial, load_board("ts2").calibration("4g"))
    out = []
    for index, settings in enumerate(PEER_GRIDS[name]):
        peer = make_peer(name, peer_start(trial, fed), trial.rate_hz, settings)
        attitude = np.degrees(np.array([peer.update(tuple(s), dt) for s, dt in
                                        zip(fed.samples.tolist(), fed.dt_s.tolist(), strict=True)]))
        err = errors(Run(name, attitude, 0.0), trial)[trial.scored]
        rms = np.sqrt(np.mean(err ** 2, axis=0))
        out.append((name, index, float(rms[0] if spec.kind == "broad" else 0.5 * (rms[1] + rms[2]))))
    return out


def tune_peers(jobs: int) -> int:
    trials = _tune_trials()
    tasks = [(spec, trial, name) for name in PEER_GRIDS for spec, trial in trials]
    with ProcessPoolExecutor(jobs) as pool:
        results = [row for rows in pool.map(_tune_task, tasks) for row in rows]
    for name, grid in PEER_GRIDS.items():
        rows = []
        for i, settings in enumerate(grid):
            values = [v for n, j, v in results if n == name and j == i]
            gm = math.exp(float(np.mean(np.log(values))))
            rows.append((gm, i))
            print(f"{name:12} {settings}  geometric mean error {gm:.3f}°")
        best_gm, best = min(rows)
        print(f"best {name}: {grid[best]} ({best_gm:.3f}°; now {TUNED[name]})\n", flush=True)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    return tune_peers(parser.parse_args().jobs)


if __name__ == "__main__":
    sys.exit(main())
