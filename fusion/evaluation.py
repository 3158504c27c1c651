"""Scoring estimators side by side against a reference orientation.

A trial (:class:`fusion.recordings.ReferenceTrial`: a BROAD recording, a
reference CSV, a simulated flight, a rig recording) is fed to every estimator
as the gateway feeds it: calibrated samples, the step since the previous
sample, and the railed mask (:class:`Fed`, made by ``tools/evaluate.py``
through the gateway's decoder, calibration and rail detector). Scores are
the ones BROAD defines — the inclination error, the angle between true and
estimated gravity direction, RMS over the scored samples (BROAD: the
movement phase) — plus roll and pitch RMS, as the report scored its filters (docs/conventions.md §6).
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
from fusion.peers import PEERS, StillStart, make_peer, still_start
from fusion.recordings import ReferenceTrial, down_from_tilt, inclination_error_deg

AXES = ("roll", "pitch", "yaw")


class Updates(Protocol):
    """What scoring needs of a gateway estimator or a library peer."""

    def update(self, sample: Sequence[float], dt_s: float, railed: int = 0) -> Attitude: ...


@dataclass
class Fed:
    """What the gateway's per-frame path hands the estimator for each sample of a trial."""

    samples: np.ndarray          # N×6 calibrated, body FRD: g and °/s
    dt_s: np.ndarray             # N
    railed: np.ndarray           # N railed masks (fusion.saturation bit order)


@dataclass
class Run:
    """One estimator over one trial."""

    estimator: str
    attitude: np.ndarray         # N×6: roll pitch yaw (°), p q r (°/s)
    cost_us: float               # median time of one update() call


@dataclass
class Score:
    estimator: str
    inclination_rms_deg: float
    roll_rms_deg: float
    pitch_rms_deg: float
    cost_us: float


def fed_from_calibration(trial: ReferenceTrial, calibration: Calibration) -> Fed:
    """The trial's counts calibrated in matrix form, nothing railed: for tests of the scoring alone."""
    samples = calibration.apply_reference(trial.counts(calibration))
    dt = np.full(len(trial.t_s), 1.0 / trial.rate_hz)
    return Fed(samples, dt, np.zeros(len(trial.t_s), dtype=np.int64))


def peer_start(trial: ReferenceTrial, fed: Fed) -> StillStart:
    """What a library user would start a peer from: the means of the still start, if the trial has one."""
    if trial.still_s > 0:
        return still_start(fed.samples, trial.t_s, trial.still_s)
    # no still start: the first sample's tilt and no bias
    return StillStart(tuple(fed.samples[0, :3].tolist()), (0.0, 0.0, 0.0))


def estimator_factory(name: str, trial: ReferenceTrial, fed: Fed) -> Callable[[], Updates]:
    """A fresh gateway estimator or library peer (tuned as ``fusion.peers.TUNED``)."""
    if name in ESTIMATORS:
        return lambda: make_estimator(name)
    if name in PEERS:
        still = peer_start(trial, fed)
        return lambda: make_peer(name, still, trial.rate_hz)
    raise ValueError(f"unknown estimator {name!r}: choose from {', '.join([*ESTIMATORS, *PEERS])}")


def run(name: str, trial: ReferenceTrial, fed: Fed) -> Run:
    """The estimator over every sample, as the gateway's per-frame path calls it, each call timed."""
    estimator = estimator_factory(name, trial, fed)()
    update, clock = estimator.update, time.perf_counter_ns
    out = []
    costs_ns = []
    for sample, dt_s, railed in zip(fed.samples.tolist(), fed.dt_s.tolist(), fed.railed.tolist(), strict=True):
        start = clock()
        attitude = update(tuple(sample), dt_s, railed)
        costs_ns.append(clock() - start)
        out.append(attitude)
    return Run(name, np.degrees(np.array(out, dtype=float)), float(np.median(costs_ns)) / 1000.0)


def wrap_deg(angle_deg: np.ndarray) -> np.ndarray:
    return (angle_deg + 180.0) % 360.0 - 180.0


def errors(result: Run, trial: ReferenceTrial) -> np.ndarray:
    """N×3 errors (°): inclination, roll and pitch (wrapped) against the reference; NaN where it has none."""
    est = np.radians(result.attitude[:, :2])
    inclination = inclination_error_deg(trial.down_body, down_from_tilt(est[:, 0], est[:, 1]))
    tilt = wrap_deg(result.attitude[:, :2] - trial.reference_tilt_deg)
    return np.column_stack([inclination, tilt])


def score(result: Run, trial: ReferenceTrial) -> Score:
    """RMS of the errors over the trial's scored samples."""
    err = errors(result, trial)[trial.scored]
    rms = np.sqrt(np.mean(err ** 2, axis=0)) if len(err) else np.full(3, math.nan)
    return Score(result.estimator, float(rms[0]), float(rms[1]), float(rms[2]), result.cost_us)


def first_and_last_rms_deg(result: Run, trial: ReferenceTrial, warmup_s: float, window_s: float
                           ) -> tuple[float, float]:
    """Inclination RMS (°) over the ``window_s`` after ``warmup_s`` and over the last ``window_s``: does it grow?"""
    err = errors(result, trial)[:, 0]
    t = trial.t_s
    first = (t >= warmup_s) & (t < warmup_s + window_s)
    last = t > t[-1] - window_s
    return float(np.sqrt(np.mean(err[first] ** 2))), float(np.sqrt(np.mean(err[last] ** 2)))


def settled_after_s(error_deg: np.ndarray, t_s: np.ndarray, event_s: float, limit_deg: float) -> float:
    """Seconds from ``event_s`` until ``error_deg`` stays within ``limit_deg`` to the end (inf: never)."""
    after = t_s >= event_s
    outside = np.flatnonzero(after & (np.abs(error_deg) > limit_deg))
    if not len(outside):
        return 0.0
    last = outside[-1]
    return math.inf if last == len(t_s) - 1 else float(t_s[last + 1] - event_s)


def potentiometer_trial(name: str, t_s: np.ndarray, counts: np.ndarray, calibration: Calibration,
                        reference_channel: str, reference_axis: str, still_s: float,
                        rate_hz: float = 510.0) -> ReferenceTrial:
    """A 1-DOF rig recording: one channel carries the potentiometer, its axis the rig's degree of freedom.

    The potentiometer's channel no longer measures its sensor axis; on a
    1-DOF rig that axis stays level (or still), so it is fed as zero, and the
    other tilt axis is taken as level.
    """
    ch = CHANNELS.index(reference_channel)
    volts = counts[:, ch] * calibration.volts_per_count
    # the report's potentiometer and its 21-sample smoothing, as the rig calibration reads them (docs/conventions.md §4)
    angle_rad = np.radians(smooth(REPORT_POTENTIOMETER.angle_deg(volts)))
    sensor_counts = counts.copy()
    # the count that calibrates to zero on the potentiometer's channel
    sensor_counts[:, ch] = np.rint(calibration.bias_v[ch] / calibration.volts_per_count)
    samples = calibration.apply_reference(sensor_counts)
    zero = np.zeros(len(t_s))
    down = down_from_tilt(angle_rad, zero) if reference_axis == "roll" else down_from_tilt(zero, angle_rad)
    t = np.asarray(t_s, dtype=float) - t_s[0]
    return ReferenceTrial(name, rate_hz, t, samples[:, :3], samples[:, 3:], down, np.full(len(t), np.nan),
                          t >= still_s, still_s)


def format_table(title: str, scores: Sequence[Score]) -> str:
    """RMS inclination, roll and pitch error (°) and median cost per update (µs), one row per estimator."""
    def cell(value: float) -> str:
        return f"{value:10.3f}" if math.isfinite(value) else f"{'-':>10}"

    head = f"{'estimator':<16}{'incl °':>10}{'roll °':>10}{'pitch °':>10}{'µs/sample':>11}"
    lines = [title, head, "-" * len(head)]
    for s in scores:
        lines.append(f"{s.estimator:<16}{cell(s.inclination_rms_deg)}{cell(s.roll_rms_deg)}"
                     f"{cell(s.pitch_rms_deg)}{s.cost_us:11.1f}")
    return "\n".join(lines)
