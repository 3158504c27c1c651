"""The default estimator's flight mode: told from the data (the force stays fixed in the body as it turns).

A rotorcraft's accelerometer reads thrust and rotor drag, not gravity: in body axes the horizontal specific
force is about −μ·v. The rotorcraft flight here is built from that rigid-body physics alone (thrust along
body −z holding height, drag −μ·v, the attitude a sum of sines), not from the estimator's model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.boards import load_board
from fusion.estimators import DEFAULT_ESTIMATOR, make_estimator
from fusion.estimators.helicopter import Helicopter
from fusion.evaluation import fed_from_calibration, run, score
from fusion.frames import body_rates, dcm_body_to_ned
from fusion.recordings import FLIGHT_WARMUP_S, down_from_tilt, inclination_error_deg, read_blackbird
from fusion.trials import BROADBAND_STYLES, broadband_trial, knocked_still_trial, swinging_arm_trial
from harness.process import ROOT
from tools.evaluate import replay_through_gateway

CAL = load_board("ts2").calibration("4g")
FLIGHT = ROOT.parent / "shared" / "datasets" / "blackbird" / "clover_5mps_last91s.csv"
DRAG_PER_S = 0.3            # rotor drag μ (1/s)


def rotorcraft_flight(rate_hz: float, seconds: float, seed: int, bias_dps: tuple[float, float, float] = (0, 0, 0)
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(N×6 samples in g and °/s, N×3 true down in body axes) of a rotorcraft flying at constant height.

    Roll and pitch are sums of three sines each (up to ~25°), yaw turns at 20–40 °/s; the velocity is
    integrated from thrust (along body −z, its size holding height), drag (−μ·v in the body's horizontal
    plane) and gravity. Gyro noise 0.3 °/s, accelerometer noise 0.01 g.
    """
    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz)
    t = np.arange(n) / rate_hz
    freqs = rng.uniform(0.1, 0.5, (2, 3))
    amps = np.radians(rng.uniform(7.0, 12.0, (2, 3)))
    phases = rng.uniform(0, 2 * np.pi, (2, 3))
    arg = 2 * np.pi * freqs[:, None, :] * t[None, :, None] + phases[:, None, :]
    roll, pitch = (amps[:, None, :] * np.sin(arg)).sum(axis=2)
    droll, dpitch = (amps[:, None, :] * 2 * np.pi * freqs[:, None, :] * np.cos(arg)).sum(axis=2)
    dyaw = np.full(n, math.radians(rng.uniform(20.0, 40.0)))
    yaw = dyaw * t
    r = dcm_body_to_ned(roll, pitch, yaw)
    accel = np.empty((n, 3))
    v_ned = np.zeros(3)
    for i in range(n):
        v_body = r[i].T @ v_ned
        fx, fy = -DRAG_PER_S * v_body[0] / 9.80665, -DRAG_PER_S * v_body[1] / 9.80665
        # thrust along body −z of the size that holds height: (R f)_down = −1 g
        fz = (-1.0 - r[i, 2, 0] * fx - r[i, 2, 1] * fy) / r[i, 2, 2]
        f = np.array([fx, fy, fz])
        accel[i] = f
        v_ned = v_ned + (r[i] @ f + np.array([0.0, 0.0, 1.0])) * 9.80665 / rate_hz
    gyro = np.degrees(body_rates(roll, pitch, droll, dpitch, dyaw)) + np.array(bias_dps)
    samples = np.column_stack([accel + rng.normal(0, 0.01, (n, 3)), gyro + rng.normal(0, 0.3, (n, 3))])
    return samples, r[:, 2, :]


def _run(name: str, samples: np.ndarray, rate_hz: float) -> tuple[np.ndarray, list[float]]:
    estimator = make_estimator(name)
    out, weights = [], []
    for sample in samples.tolist():
        out.append(estimator.update(tuple(sample), 1.0 / rate_hz))
        if isinstance(estimator, Helicopter):
            weights.append(estimator.flight.weight)
    return np.array(out), weights


@pytest.mark.slow(seconds=1)
@pytest.mark.parametrize(("rate_hz", "seed"), [(100.0, 1), (510.0, 2)])
def test_a_rotorcraft_flight_is_told_from_its_data_and_levelled_within_vqf(rate_hz, seed):
    """Thrust and rotor drag are all the accelerometer reads (its direction 10–25° from true down)."""
    samples, down = rotorcraft_flight(rate_hz, 60.0, seed)
    t = np.arange(len(samples)) / rate_hz
    after = t > FLIGHT_WARMUP_S
    rms = {}
    for name in (DEFAULT_ESTIMATOR, "vqf"):
        attitude, weights = _run(name, samples, rate_hz)
        err = inclination_error_deg(down, down_from_tilt(attitude[:, 0], attitude[:, 1]))
        rms[name] = float(np.sqrt(np.mean(err[after] ** 2)))
        if weights:
            assert np.mean(np.array(weights)[after] > 0.5) > 0.9      # in flight, and it knows
    print(f"\nrotorcraft flight {rate_hz:g} Hz: inclination RMS {rms[DEFAULT_ESTIMATOR]:.2f}° (vqf {rms['vqf']:.2f}°)")
    assert rms[DEFAULT_ESTIMATOR] <= rms["vqf"]


@pytest.mark.slow(seconds=1)
def test_flight_is_never_taken_from_a_hand_or_a_knock_or_a_swing():
    """Where the force follows gravity (hand-held, a knock's gyro burst) or swings out (centripetal force), no
    flight: the hand-held and bench behaviour stays as it was."""
    handheld = broadband_trial(BROADBAND_STYLES["handheld"], 20.0, 510.0, 0)
    knocked = knocked_still_trial([(4.0, 179.0)], 14.0)
    swung = swinging_arm_trial(200.0, 0, 20.0)
    for trial in (handheld, knocked, swung):
        estimator = Helicopter()
        samples = fed_from_calibration(trial, CAL).samples.tolist()
        weights = []
        for sample in samples:
            estimator.update(tuple(sample), 1.0 / trial.rate_hz)
            weights.append(estimator.flight.weight)
        assert max(weights) == 0.0, trial.name


@pytest.mark.slow(seconds=1)
@pytest.mark.skipif(not FLIGHT.exists(), reason=f"{FLIGHT} not found: the shared development flight "
                                                "(a real quadrotor, never still) is not on this machine")
def test_the_shared_flight_is_told_from_its_data_and_levelled_within_vqf():
    """Blackbird (A. Antonini et al., IJRR 2020, MIT): airborne throughout, at 100 Hz through the gateway."""
    trial = read_blackbird(FLIGHT)
    fed = replay_through_gateway(trial, CAL).fed
    estimator = Helicopter()
    weights = []
    for sample, dt_s, railed in zip(fed.samples.tolist(), fed.dt_s.tolist(), fed.railed.tolist(), strict=True):
        estimator.update(tuple(sample), dt_s, railed)
        weights.append(estimator.flight.weight)
    assert np.mean(np.array(weights)[trial.t_s > FLIGHT_WARMUP_S] > 0.5) > 0.95
    default = score(run(DEFAULT_ESTIMATOR, trial, fed), trial).inclination_rms_deg
    vqf = score(run("vqf", trial, fed), trial).inclination_rms_deg
    print(f"\ndevelopment flight: inclination RMS {default:.2f}° (vqf {vqf:.2f}°)")
    assert default <= vqf


@pytest.mark.slow(seconds=2)
@pytest.mark.parametrize(("rate_hz", "seed"), [(100.0, 1), (510.0, 2)])
def test_a_gyro_bias_in_a_yawing_flight_is_learnt_towards_the_truth_and_the_error_does_not_grow(rate_hz, seed):
    """A rotorcraft yawing at 20–40 °/s with a (2, −2, 1) °/s gyro bias and no still period: in flight the bias comes
    from the 3 s mean, which shows the tilt as it was over those seconds, so the integral maps it into body axes as
    the body was then. Mapped as the body is now, the yaw turned it past 90°: the bias was learnt the wrong way
    (−0.9, −0.4, 0.0 °/s at 100 Hz) and the error grew, 9.0° over the first 20 s and 10.2° over the last."""
    bias_dps = np.array([2.0, -2.0, 1.0])
    samples, down = rotorcraft_flight(rate_hz, 60.0, seed, tuple(bias_dps))
    estimator = Helicopter()
    out = [estimator.update(tuple(sample), 1.0 / rate_hz) for sample in samples.tolist()]
    attitude = np.array(out)
    err = inclination_error_deg(down, down_from_tilt(attitude[:, 0], attitude[:, 1]))
    t = np.arange(len(samples)) / rate_hz
    first = float(np.sqrt(np.mean(err[(t > FLIGHT_WARMUP_S) & (t <= FLIGHT_WARMUP_S + 20.0)] ** 2)))
    last = float(np.sqrt(np.mean(err[t > 40.0] ** 2)))
    learnt = np.array(estimator.gyro_bias_dps)
    cos = float(learnt[:2] @ bias_dps[:2] / (np.linalg.norm(learnt[:2]) * np.linalg.norm(bias_dps[:2])))
    print(f"\nbiased rotorcraft flight {rate_hz:g} Hz: first/last 20 s {first:.2f}/{last:.2f}°, "
          f"bias learnt {np.round(learnt, 2)} °/s (cos {cos:.2f} to the truth)")
    assert last <= first
    assert cos > 0.5
    assert np.linalg.norm(learnt[:2]) > 1.0
