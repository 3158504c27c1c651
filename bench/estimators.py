"""The fusion benchmark of issue 3: the default estimator against the open AHRS libraries.

Three simulated scenarios (bench, hover, aggressive) of ``--seconds`` at
510 Hz through board TS2 at 4 g, ``--seeds`` flights each, every estimator
and library peer on the same samples. Prints the tables (RMS error per axis,
cost per sample) and checks what the issue asks: the default's roll and
pitch RMS ≤ 0.8 × the best peer's on every scenario, and the report's
ordering on the bench (gyro-only ≫ accel-only > angular Kalman). Exit
status 1 when a check fails.

``--tune-peers`` instead sweeps each library's gain on seeds the benchmark
never scores and prints the set with the lowest mean roll/pitch RMS over the
three scenarios: how ``fusion.peers.TUNED`` was chosen.

    .venv/bin/python bench/estimators.py                 # needs: pip install -e '.[evaluate]'
    .venv/bin/python bench/estimators.py --tune-peers
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from fusion.boards import load_board
from fusion.estimators import DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator
from fusion.evaluation import Run, Score, Trial, format_table, run, score, simulated_trial
from fusion.peers import PEERS, PeerSettings, make_peer, still_start
from gateway.clock import SampleClock
from gateway.framing import make_decoder
from gateway.links.file import CHUNK_BYTES
from gateway.pipeline import Pipeline
from gateway.simulator import SCENARIOS as SIM_SCENARIOS
from gateway.simulator import FlightSimulator, encode_block

SCENARIOS = ("bench", "hover", "aggressive")
RATE_HZ = 510.0
MARGIN = 0.8
MAX_COST_US = 25.0
# seeds for tuning the peers: never the benchmark's (0, 1, 2, ...)
TUNING_SEEDS = (1000, 1001)
PEER_GRIDS: dict[str, list[PeerSettings]] = {
    "fusion-ahrs": [PeerSettings(gain=g) for g in (0.0003, 0.001, 0.003, 0.01, 0.03, 0.1, 0.5)],
    "madgwick": [PeerSettings(gain=g) for g in (0.0003, 0.001, 0.003, 0.01, 0.033, 0.1)],
    # the library refuses k_I = 0: 1e-6 is its integral term off
    "mahony": [PeerSettings(gain=kp, integral_gain=ki) for kp, ki in
               itertools.product((0.001, 0.003, 0.01, 0.03, 0.1, 0.3), (1e-6, 0.001))],
    "ekf": [PeerSettings(gain=v) for v in (10.0, 100.0, 1e3, 1e4, 1e5, 1e6)],
}


def _trial(scenario: str, seconds: float, seed: int) -> Trial:
    return simulated_trial(scenario, seconds, seed, load_board("ts2").calibration("4g"), RATE_HZ)


def _run_task(task: tuple[str, float, int, str]) -> tuple[str, int, str, Run]:
    scenario, seconds, seed, name = task
    return scenario, seed, name, run(name, _trial(scenario, seconds, seed))


def benchmark(seconds: float, seeds: int, jobs: int) -> int:
    names = [*ESTIMATORS, *PEERS]
    tasks = [(sc, seconds, seed, name) for sc in SCENARIOS for seed in range(seeds) for name in names]
    with ProcessPoolExecutor(jobs) as pool:
        results = list(pool.map(_run_task, tasks))
    failures = []
    for sc in SCENARIOS:
        trials = [_trial(sc, seconds, seed) for seed in range(seeds)]
        scores = {name: score([r for s, _, n, r in results if s == sc and n == name], trials) for name in names}
        print(format_table(f"\n{sc}: {seeds} × {seconds:g} s at {RATE_HZ:g} Hz, TS2 4 g (RMS after 1 s)",
                           list(scores.values())))
        failures += _check(sc, scores)
    update_us = float(np.median([r.cost_us for _, _, n, r in results if n == DEFAULT_ESTIMATOR]))
    verdict = "ok  " if update_us <= MAX_COST_US else "FAIL"
    print(f"{verdict} {DEFAULT_ESTIMATOR} update(): median {update_us:.1f} µs per sample (≤ {MAX_COST_US:g})")
    if verdict == "FAIL":
        failures.append(f"FAIL: {DEFAULT_ESTIMATOR} costs {update_us:.1f} µs per sample")
    default_us, reference_us = pipeline_cost_us(DEFAULT_ESTIMATOR), pipeline_cost_us("gyro-only")
    print(f"per-frame path (decode, clock, calibrate, estimate; median of 5 × 20 s of hover bytes): "
          f"{DEFAULT_ESTIMATOR} {default_us:.1f} µs/frame, gyro-only {reference_us:.1f} µs/frame")
    print()
    for line in failures or ["all checks pass"]:
        print(line)
    return 1 if failures else 0


def pipeline_cost_us(estimator: str, seconds: float = 20.0, repeats: int = 5) -> float:
    """Median µs per frame of the gateway's whole per-frame path (decode, clock, calibrate, estimate)."""
    calibration = load_board("ts2").calibration("4g")
    sim = FlightSimulator(SIM_SCENARIOS["hover"], calibration, RATE_HZ, seed=0)
    data = encode_block(sim.next_block(int(seconds * RATE_HZ)))
    chunks = [data[i:i + CHUNK_BYTES] for i in range(0, len(data), CHUNK_BYTES)]
    per_frame = []
    for _ in range(repeats):
        pipeline = Pipeline(make_decoder(1), SampleClock(RATE_HZ), calibration, make_estimator(estimator), None)
        start = time.perf_counter()
        frames = sum(pipeline.feed(chunk) for chunk in chunks)
        per_frame.append((time.perf_counter() - start) / frames * 1e6)
    return float(np.median(per_frame))


def _check(scenario: str, scores: dict[str, Score]) -> list[str]:
    out = []
    default = scores[DEFAULT_ESTIMATOR].angle_rms_deg
    for axis, axis_name in enumerate(("roll", "pitch")):
        best_name = min(PEERS, key=lambda n: scores[n].angle_rms_deg[axis])
        best = scores[best_name].angle_rms_deg[axis]
        verdict = "ok  " if default[axis] <= MARGIN * best else "FAIL"
        print(f"{verdict} {scenario} {axis_name}: {DEFAULT_ESTIMATOR} {default[axis]:.3f}° vs best peer "
              f"{best_name} {best:.3f}° (ratio {default[axis] / best:.2f}, must be ≤ {MARGIN})")
        if verdict == "FAIL":
            out.append(f"FAIL: {scenario} {axis_name}")
    if scenario == "bench":
        gyro, accel, kalman = (scores[n].angle_rms_deg[0] for n in ("gyro-only", "accel-only", "angular-kalman"))
        ordered = gyro > 5 * accel and accel > kalman
        print(f"{'ok  ' if ordered else 'FAIL'} bench roll ordering: gyro-only {gyro:.2f}° ≫ accel-only "
              f"{accel:.2f}° > angular-kalman {kalman:.2f}°")
        if not ordered:
            out.append("FAIL: bench ordering")
    return out


def _tune_task(task: tuple[str, int, float]) -> tuple[str, int, float]:
    name, index, seconds = task
    settings = PEER_GRIDS[name][index]
    rms = []
    for sc in SCENARIOS:
        for seed in TUNING_SEEDS:
            trial = _trial(sc, seconds, seed)
            peer = make_peer(name, still_start(trial.samples, trial.t_s, trial.still_s), RATE_HZ, settings)
            out = np.degrees([peer.update(tuple(s), dt)[:2] for s, dt in
                              zip(trial.samples.tolist(), trial.dt_s.tolist(), strict=False)])
            err = (out - trial.reference_deg[:, :2] + 180.0) % 360.0 - 180.0
            rms.append(np.sqrt((err[trial.t_s >= 1.0] ** 2).mean(axis=0)).mean())
    return name, index, float(np.mean(rms))


def tune_peers(seconds: float, jobs: int) -> int:
    tasks = [(name, i, seconds) for name, grid in PEER_GRIDS.items() for i in range(len(grid))]
    with ProcessPoolExecutor(jobs) as pool:
        results = list(pool.map(_tune_task, tasks))
    for name in PEER_GRIDS:
        rows = [(rms, i) for n, i, rms in results if n == name]
        for rms, i in rows:
            print(f"{name:12} {PEER_GRIDS[name][i]}  mean roll/pitch RMS {rms:.3f}°")
        best_rms, best = min(rows)
        print(f"best {name}: {PEER_GRIDS[name][best]} ({best_rms:.3f}°)\n")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each flight (default 60)")
    parser.add_argument("--seeds", type=int, default=3, help="flights per scenario (default 3)")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--tune-peers", action="store_true", help="sweep the peers' gains instead")
    args = parser.parse_args()
    if args.tune_peers:
        return tune_peers(args.seconds, args.jobs)
    return benchmark(args.seconds, args.seeds, args.jobs)


if __name__ == "__main__":
    sys.exit(main())
