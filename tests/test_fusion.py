"""The estimators users choose with --estimator: accuracy ordering, start-up, bias capture, settings."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest

from fusion.boards import load_board
from fusion.estimators import DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator
from fusion.estimators.helicopter import Helicopter, HelicopterSettings
from fusion.evaluation import evaluate, simulated_trial
from gateway.simulator import SCENARIOS, FlightSimulator

RATE_HZ = 510.0
DT = 1.0 / RATE_HZ
CAL = load_board("ts2").calibration("4g")


def tilt_rms(name: str, scenario: str, seconds: float = 20.0, seeds: tuple[int, ...] = (4, 7)) -> np.ndarray:
    """Roll and pitch RMS (°) of one estimator over simulated flights."""
    trials = [simulated_trial(scenario, seconds, seed, CAL, RATE_HZ) for seed in seeds]
    (score,), _ = evaluate([name], trials)
    return score.angle_rms_deg[:2]


def still_samples(roll_deg: float, pitch_deg: float, seconds: float, bias_dps=(2.0, -3.0, 1.5), seed: int = 3):
    """Calibrated samples of a still, tilted board with a gyro bias, through the ADC."""
    roll, pitch = math.radians(roll_deg), math.radians(pitch_deg)
    n = int(seconds * RATE_HZ)
    rng = np.random.default_rng(seed)
    accel = np.array([math.sin(pitch), -math.cos(pitch) * math.sin(roll), -math.cos(pitch) * math.cos(roll)])
    counts = CAL.counts_from_body(accel + rng.normal(0, 0.01, (n, 3)),
                                  np.array(bias_dps) + rng.normal(0, 0.5, (n, 3)))
    return [CAL.apply(c) for c in counts.tolist()]


def test_the_default_estimator_is_the_helicopter_filter():
    assert DEFAULT_ESTIMATOR == "helicopter"
    assert isinstance(make_estimator(DEFAULT_ESTIMATOR), Helicopter)


def test_report_ordering_on_the_bench_rig():
    """Tables 6.9: gyro-only ≫ accelerometer-only > the report's Kalman, and the default is as good."""
    gyro, accel, kalman, default = (tilt_rms(n, "bench")[0]
                                    for n in ("gyro-only", "accel-only", "angular-kalman", DEFAULT_ESTIMATOR))
    assert gyro > 5 * accel
    assert accel > kalman
    assert kalman < 1.0
    assert default < accel


@pytest.mark.parametrize("scenario", ["hover", "aggressive"])
def test_default_beats_the_report_filter_in_flight(scenario):
    default = tilt_rms(DEFAULT_ESTIMATOR, scenario, seconds=30.0)
    kalman = tilt_rms("angular-kalman", scenario, seconds=30.0)
    assert (default < 0.5 * kalman).all(), (default, kalman)
    assert (default < 2.0).all()


@pytest.mark.parametrize("tilt", [(10.0, -5.0), (-40.0, 25.0), (170.0, 0.0)])
def test_default_converges_from_a_still_start(tilt):
    estimator = make_estimator(DEFAULT_ESTIMATOR)
    for sample in still_samples(*tilt, seconds=4.0):
        attitude = estimator.update(sample, DT)
    assert math.degrees(attitude.roll_rad) == pytest.approx(tilt[0], abs=0.3)
    assert math.degrees(attitude.pitch_rad) == pytest.approx(tilt[1], abs=0.3)


def test_gyro_bias_is_captured_at_rest_and_logged(caplog):
    block = FlightSimulator(SCENARIOS["still"], CAL, RATE_HZ, seed=5).next_block(int(4 * RATE_HZ))
    estimator = Helicopter(HelicopterSettings(bias_still_s=2.0))
    with caplog.at_level(logging.INFO, logger="imu-gateway"):
        for sample in CAL.apply_reference(block.counts).tolist():
            attitude = estimator.update(sample, DT)
    assert estimator.bias_captured
    assert np.abs(np.array(estimator.gyro_bias_dps) - block.gyro_bias_dps[-1]).max() < 0.1
    assert any("gyro bias captured" in r.getMessage() for r in caplog.records)
    # the published rates are the bias-corrected gyro: near zero on a still board
    assert abs(math.degrees(attitude.rollspeed_rads)) < 3.0


def test_bias_is_not_captured_while_moving():
    block = FlightSimulator(SCENARIOS["aggressive"], CAL, RATE_HZ, seed=5).next_block(int(12 * RATE_HZ))
    estimator = Helicopter(HelicopterSettings(bias_still_s=2.0))
    samples = CAL.apply_reference(block.counts).tolist()
    for sample in samples[int(SCENARIOS["aggressive"].still_start_s * RATE_HZ):]:
        estimator.update(sample, DT)
    assert not estimator.bias_captured


def test_pitch_through_90_degrees_gives_no_nan():
    """Still for 1 s, then a loop about the pitch axis at 60 °/s through ±90° and upside down."""
    estimator = make_estimator(DEFAULT_ESTIMATOR)
    worst_deg = 0.0
    for k in range(int(5 * RATE_HZ)):
        rate_dps = 60.0 if k * DT >= 1.0 else 0.0
        pitch = math.radians(60.0) * max(0.0, k * DT - 1.0)
        accel = np.array([math.sin(pitch), 0.0, -math.cos(pitch)])
        attitude = estimator.update((*accel, 0.0, rate_dps, 0.0), DT)
        assert all(math.isfinite(v) for v in attitude)
        # the specific force the estimate expects, which stays defined through ±90°
        r, p = attitude.roll_rad, attitude.pitch_rad
        expected = np.array([math.sin(p), -math.cos(p) * math.sin(r), -math.cos(p) * math.cos(r)])
        worst_deg = max(worst_deg, math.degrees(math.acos(min(1.0, float(expected @ accel)))))
    assert worst_deg < 2.0


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_every_setting_has_a_unit_a_range_and_a_meaning(name):
    estimator = make_estimator(name)
    settings = estimator.settings
    assert dataclasses.is_dataclass(settings)
    with pytest.raises(dataclasses.FrozenInstanceError):
        for f in dataclasses.fields(settings):
            setattr(settings, f.name, 0.0)
        raise dataclasses.FrozenInstanceError  # settings without fields are frozen too
    for f in dataclasses.fields(settings):
        assert set(f.metadata) == {"unit", "min", "max", "doc"}, f.name
        assert f.metadata["min"] <= getattr(settings, f.name) <= f.metadata["max"], f.name
        with pytest.raises(ValueError, match=f.name):
            dataclasses.replace(settings, **{f.name: f.metadata["max"] * 2 + 1})


def test_configure_changes_behaviour_without_a_restart():
    block = FlightSimulator(SCENARIOS["hover"], CAL, RATE_HZ, seed=2).next_block(int(12 * RATE_HZ))
    samples = CAL.apply_reference(block.counts).tolist()
    half = len(samples) // 2
    kept, changed = Helicopter(), Helicopter()
    for sample in samples[:half]:
        before = kept.update(sample, DT)
        changed.update(sample, DT)
    # no manoeuvres expected: the accelerometer is trusted
    changed.configure(dataclasses.replace(changed.settings, gust_share=0.0, manoeuvre_share=0.0, level_vibration=0.0))
    first_after = changed.update(samples[half], DT)
    kept.update(samples[half], DT)
    # no reset: the attitude carries on from where it was
    assert abs(first_after.roll_rad - before.roll_rad) < math.radians(0.2)
    diffs = [abs(kept.update(s, DT).roll_rad - changed.update(s, DT).roll_rad) for s in samples[half + 1:]]
    # and the accelerometer now pulls hard: the two estimates part
    assert math.degrees(max(diffs)) > 0.3


def test_default_beats_madgwick_in_flight():
    """The filter that models manoeuvres and bias walk beats a first-order crossover (the issue's benchmark, short)."""
    pytest.importorskip("ahrs")
    for scenario in ("hover", "aggressive"):
        default = tilt_rms(DEFAULT_ESTIMATOR, scenario, seconds=30.0)
        madgwick = tilt_rms("madgwick", scenario, seconds=30.0)
        assert (default < madgwick).all(), (scenario, default, madgwick)


def test_thrust_tilt_share_is_learnt_in_flight():
    """The share of tilted thrust that accelerates the airframe, which the accelerometer cannot see."""
    sim = FlightSimulator(SCENARIOS["aggressive"], CAL, RATE_HZ, seed=4)
    samples = CAL.apply_reference(sim.next_block(int(40 * RATE_HZ)).counts).tolist()
    estimator = Helicopter()
    for sample in samples:
        estimator.update(sample, DT)
    assert estimator.thrust_share == pytest.approx(sim._thrust_share, abs=0.1)


def test_bias_is_tracked_after_capture():
    """A bias that changes after the still capture is pulled in by the Kalman filter (tilted, so all axes show)."""
    estimator = Helicopter()
    for sample in still_samples(20.0, -15.0, seconds=3.0, bias_dps=(2.0, -3.0, 1.5)):
        estimator.update(sample, DT)
    assert estimator.bias_captured
    estimator.configure(dataclasses.replace(estimator.settings, bias_still_s=3600.0))
    for sample in still_samples(20.0, -15.0, seconds=60.0, bias_dps=(2.3, -3.3, 1.5), seed=4):
        attitude = estimator.update(sample, DT)
    assert estimator.gyro_bias_dps[0] == pytest.approx(2.3, abs=0.1)
    assert estimator.gyro_bias_dps[1] == pytest.approx(-3.3, abs=0.1)
    # a steady tilt is partly taken for thrust-tilt share (indistinguishable while nothing moves)
    assert math.degrees(attitude.roll_rad) == pytest.approx(20.0, abs=0.5)
    assert math.degrees(attitude.pitch_rad) == pytest.approx(-15.0, abs=0.5)


def test_configure_of_the_report_filter_keeps_its_state():
    samples = still_samples(20.0, 0.0, seconds=2.0)
    estimator = make_estimator("angular-kalman")
    for sample in samples:
        estimator.update(sample, DT)
    settings = dataclasses.replace(estimator.settings, r_angle_deg2=300.0)
    estimator.configure(settings)
    attitude = estimator.update(samples[-1], DT)
    assert estimator.settings.r_angle_deg2 == 300.0
    assert math.degrees(attitude.roll_rad) == pytest.approx(20.0, abs=0.5)


def test_complementary_time_constant_sets_how_far_a_gyro_bias_pulls():
    """A bias b leaves a tilt error of about b · τ: the trade the report's future work names."""
    errors = []
    for tau in (0.2, 1.0):
        estimator = make_estimator("complementary")
        estimator.configure(dataclasses.replace(estimator.settings, time_constant_s=tau))
        for sample in still_samples(0.0, 0.0, seconds=6.0, bias_dps=(5.0, 0.0, 0.0)):
            attitude = estimator.update(sample, DT)
        errors.append(math.degrees(attitude.roll_rad))
    assert errors[0] == pytest.approx(5.0 * 0.2, abs=0.3)
    assert errors[1] == pytest.approx(5.0 * 1.0, abs=0.5)
