"""Scoring estimators side by side against a reference: the simulator's truth or a rig's potentiometer.

The report's Tables 6.9–6.10 give RMS angle and rate errors of each
estimator against the potentiometer of its 1-DOF rig; this does the same for
any set of estimators, on simulated flights (truth known on all three axes)
or on recordings where one ADC channel carries the potentiometer.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np

from fusion.boards import CHANNELS, Calibration
from fusion.calibration import REPORT_POTENTIOMETER, smooth
from fusion.estimators import ESTIMATORS, Attitude, make_estimator
from fusion.peers import PEERS, make_peer, still_start

AXES = ("roll", "pitch", "yaw")
RATE_AXES = ("p", "q", "r")


class Updates(Protocol):
    """What scoring needs of a gateway estimator or a library peer."""

    def update(self, sample: Sequence[float], dt_s: float, railed: int = 0) -> Attitude: ...


@dataclass
class Trial:
    """Calibrated samples and what they are scored against (NaN where there is no reference)."""

    name: str
    t_s: np.ndarray              # N
    samples: np.ndarray          # N×6 body FRD: g and °/s
    reference_deg: np.ndarray    # N×3 roll, pitch, yaw
    reference_dps: np.ndarray    # N×3 body rates p, q, r
    still_s: float               # the still start, where the peers' gyro bias is taken
    rate_hz: float

    @property
    def dt_s(self) -> np.ndarray:
        """Time since the previous sample; the first sample gets one nominal period."""
        return np.diff(self.t_s, prepend=self.t_s[0] - 1.0 / self.rate_hz)


@dataclass
class Run:
    """One estimator over one trial."""

    estimator: str
    attitude: np.ndarray         # N×6: roll pitch yaw (°), p q r (°/s)
    cost_us: float               # median time of one update() call


@dataclass
class Score:
    estimator: str
    angle_rms_deg: np.ndarray    # 3, NaN without reference
    rate_rms_dps: np.ndarray     # 3
    cost_us: float


def simulated_trial(scenario: str, seconds: float, seed: int, calibration: Calibration,
                    rate_hz: float = 510.0) -> Trial:
    """A flight from the simulator, through the board's ADC counts and back through its calibration."""
    from gateway.simulator import SCENARIOS, FlightSimulator
    sim = FlightSimulator(SCENARIOS[scenario], calibration, rate_hz, seed)
    block = sim.next_block(int(round(seconds * rate_hz)))
    samples = calibration.apply_reference(block.counts)
    return Trial(f"{scenario} seed {seed}", block.t_s, samples, np.degrees(block.euler_rad),
                 np.degrees(block.body_rate_rads), SCENARIOS[scenario].still_start_s, rate_hz)


def potentiometer_trial(name: str, t_s: np.ndarray, counts: np.ndarray, calibration: Calibration,
                        reference_channel: str, reference_axis: str, still_s: float,
                        rate_hz: float = 510.0) -> Trial:
    """A rig recording: one channel carries the potentiometer, its axis the rig's one degree of freedom.

    The potentiometer's channel no longer measures its sensor axis; on a
    1-DOF rig that axis stays level (or still), so it is fed as zero.
    """
    ch = CHANNELS.index(reference_channel)
    axis = AXES.index(reference_axis)
    volts = counts[:, ch] * calibration.volts_per_count
    # the report's potentiometer and its 21-sample smoothing, as the rig calibration reads them
    angle_deg = smooth(REPORT_POTENTIOMETER.angle_deg(volts))
    sensor_counts = counts.copy()
    # the count that calibrates to zero on the potentiometer's channel
    sensor_counts[:, ch] = calibration.bias_v[ch] / calibration.volts_per_count
    samples = calibration.apply_reference(sensor_counts)
    reference_deg = np.full((len(t_s), 3), np.nan)
    reference_dps = np.full((len(t_s), 3), np.nan)
    reference_deg[:, axis] = angle_deg
    reference_dps[:, axis] = np.gradient(angle_deg, t_s)
    return Trial(name, t_s, samples, reference_deg, reference_dps, still_s, rate_hz)


def estimator_factory(name: str, trial: Trial) -> Callable[[], Updates]:
    """A fresh gateway estimator or library peer; peers get the means of the trial's still start."""
    if name in ESTIMATORS:
        return lambda: make_estimator(name)
    if name in PEERS:
        still = still_start(trial.samples, trial.t_s, trial.still_s)
        return lambda: make_peer(name, still, trial.rate_hz)
    raise ValueError(f"unknown estimator {name!r}: choose from {', '.join([*ESTIMATORS, *PEERS])}")


def run(name: str, trial: Trial) -> Run:
    """The estimator over every sample, as the gateway's per-frame path calls it, each call timed."""
    estimator = estimator_factory(name, trial)()
    update, clock = estimator.update, time.perf_counter_ns
    out = []
    costs_ns = []
    for sample, dt_s in zip(trial.samples.tolist(), trial.dt_s.tolist(), strict=False):
        start = clock()
        attitude = update(tuple(sample), dt_s)
        costs_ns.append(clock() - start)
        out.append(attitude)
    return Run(name, np.degrees(np.array(out, dtype=float)), float(np.median(costs_ns)) / 1000.0)


def wrap_deg(angle_deg: np.ndarray) -> np.ndarray:
    return (angle_deg + 180.0) % 360.0 - 180.0


def errors(result: Run, trial: Trial) -> tuple[np.ndarray, np.ndarray]:
    """Angle (°, wrapped) and rate (°/s) errors against the reference, N×3 each."""
    return wrap_deg(result.attitude[:, :3] - trial.reference_deg), result.attitude[:, 3:] - trial.reference_dps


def score(results: Sequence[Run], trials: Sequence[Trial], skip_s: float = 1.0) -> Score:
    """RMS over all trials of one estimator (pooled: the root of the mean square over every sample)."""
    angle_sq, rate_sq = [], []
    for result, trial in zip(results, trials, strict=False):
        keep = trial.t_s - trial.t_s[0] >= skip_s
        angle_err, rate_err = errors(result, trial)
        angle_sq.append(angle_err[keep] ** 2)
        rate_sq.append(rate_err[keep] ** 2)
    angle = np.sqrt(np.concatenate(angle_sq).mean(axis=0))
    rate = np.sqrt(np.concatenate(rate_sq).mean(axis=0))
    return Score(results[0].estimator, angle, rate, float(np.median([r.cost_us for r in results])))


def evaluate(names: Sequence[str], trials: Sequence[Trial], skip_s: float = 1.0
             ) -> tuple[list[Score], dict[str, list[Run]]]:
    """Every estimator over every trial: their scores and the runs (for plots)."""
    runs = {name: [run(name, trial) for trial in trials] for name in names}
    return [score(runs[name], trials, skip_s) for name in names], runs


def format_table(title: str, scores: Sequence[Score]) -> str:
    """Tables 6.9–6.10 side by side: RMS angle (°) and rate (°/s) error per axis, and cost per sample."""
    def cell(value: float) -> str:
        return f"{value:8.3f}" if math.isfinite(value) else f"{'-':>8}"

    head = (f"{'estimator':<16}" + "".join(f"{a + ' °':>8}" for a in AXES)
            + "".join(f"{a + ' °/s':>8}" for a in RATE_AXES) + f"{'µs/sample':>11}")
    lines = [title, head, "-" * len(head)]
    for s in scores:
        lines.append(f"{s.estimator:<16}" + "".join(cell(v) for v in s.angle_rms_deg)
                     + "".join(cell(v) for v in s.rate_rms_dps) + f"{s.cost_us:11.1f}")
    return "\n".join(lines)
