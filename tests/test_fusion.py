"""The estimators users choose with --estimator: accuracy ordering, start-up, recovery, railing, bias, settings.

The start, knock and rail tests run on data the default's model did not make:
broadband random motion and the simulator's flights (fusion.sim), still
boards knocked by a gyro shock, a flip past the gyro's range.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest

from fusion.boards import load_board
from fusion.estimators import DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator
from fusion.estimators.helicopter import Helicopter, HelicopterSettings
from fusion.evaluation import (
    Fed,
    Run,
    errors,
    fed_from_calibration,
    first_and_last_rms_deg,
    run,
    score,
    settled_after_s,
)
from fusion.recordings import FLIGHT_WARMUP_S, ReferenceTrial, read_blackbird, read_broad, started_in_motion
from fusion.sim import SCENARIOS, FlightSimulator
from fusion.trials import (
    BROADBAND_STYLES,
    KNOCK_RATE_DPS,
    broadband_trial,
    knocked_still_trial,
    railed_flip_trial,
    scenario_trial,
    swinging_arm_trial,
)
from harness.process import ROOT
from tests.running_phone import running_phone_trial
from tools.evaluate import replay_through_gateway

RATE_HZ = 510.0
DT = 1.0 / RATE_HZ
CAL = load_board("ts2").calibration("4g")


def tilt_rms(name: str, scenario: str, seconds: float = 20.0, seeds: tuple[int, ...] = (4, 7)) -> np.ndarray:
    """Roll and pitch RMS (°) of one estimator over simulated flights, pooled over the seeds."""
    squares = []
    for seed in seeds:
        trial = scenario_trial(SCENARIOS[scenario], seconds, RATE_HZ, seed)
        result = score(run(name, trial, fed_from_calibration(trial, CAL)), trial)
        squares.append([result.roll_rms_deg ** 2, result.pitch_rms_deg ** 2])
    return np.sqrt(np.mean(squares, axis=0))


def knocked_samples(knocks: list[tuple[float, float]], seconds: float, roll_deg: float = 20.0,
                    pitch_deg: float = -10.0, bias_dps=(1.0, -1.5, 0.8), seed: int = 3) -> list:
    """Calibrated samples of fusion.trials.knocked_still_trial through the ADC."""
    trial = knocked_still_trial(knocks, seconds, RATE_HZ, roll_deg, pitch_deg, tuple(bias_dps), seed)
    return fed_from_calibration(trial, CAL).samples.tolist()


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


@pytest.mark.slow(seconds=2)
def test_report_ordering_on_the_bench_rig():
    """The bench rig's ordering (docs/conventions.md §6): gyro-only ≫ accelerometer-only > the report's
    Kalman, and the default is as good."""
    gyro, accel, kalman, default = (tilt_rms(n, "bench")[0]
                                    for n in ("gyro-only", "accel-only", "angular-kalman", DEFAULT_ESTIMATOR))
    assert gyro > 5 * accel
    assert accel > kalman
    assert kalman < 1.0
    assert default < accel


@pytest.mark.slow(seconds=2)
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
    estimator = Helicopter(HelicopterSettings(still_s=2.0))
    with caplog.at_level(logging.INFO, logger="imu-gateway"):
        for sample in CAL.apply_reference(block.counts).tolist():
            attitude = estimator.update(sample, DT)
    assert estimator.bias_from_still
    assert np.abs(np.array(estimator.gyro_bias_dps) - block.gyro_bias_dps[-1]).max() < 0.1
    assert any("gyro bias from" in r.getMessage() for r in caplog.records)
    # the published rates are the bias-corrected gyro: near zero on a still board
    assert abs(math.degrees(attitude.rollspeed_rads)) < 3.0


@pytest.mark.parametrize("scenario", ["flight", "aggressive"])
def test_bias_is_never_taken_from_a_moving_start(scenario):
    moving = dataclasses.replace(SCENARIOS[scenario], still_start_s=0.0, motion_ramp_s=0.0)
    trial = scenario_trial(moving, 20.0, RATE_HZ, seed=5)
    estimator = Helicopter()
    for sample in fed_from_calibration(trial, CAL).samples.tolist():
        estimator.update(sample, DT)
    assert not estimator.bias_from_still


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
        assert {"unit", "min", "max", "doc"} <= set(f.metadata) <= {"unit", "min", "max", "doc", "param"}, f.name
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
    # the accelerometer trusted much more
    changed.configure(dataclasses.replace(changed.settings, tilt_gain_per_s=10.0, accel_lowpass_hz=20.0))
    first_after = changed.update(samples[half], DT)
    kept.update(samples[half], DT)
    # no reset: the attitude carries on from where it was
    assert abs(first_after.roll_rad - before.roll_rad) < math.radians(0.2)
    diffs = [abs(kept.update(s, DT).roll_rad - changed.update(s, DT).roll_rad) for s in samples[half + 1:]]
    # and the accelerometer now pulls hard: the two estimates part
    assert math.degrees(max(diffs)) > 0.3


def test_bias_is_taken_again_in_a_later_still_period():
    """A bias that changed while the board moved is the mean gyro of the next still period."""
    estimator = Helicopter()
    for sample in still_samples(20.0, -15.0, seconds=3.0, bias_dps=(2.0, -3.0, 1.5)):
        estimator.update(sample, DT)
    assert estimator.gyro_bias_dps[0] == pytest.approx(2.0, abs=0.1)
    for sample in knocked_samples([(0.5, 30.0)], 1.0, 20.0, -15.0, bias_dps=(2.0, -3.0, 1.5)):
        estimator.update(sample, DT)
    for sample in still_samples(20.0, -15.0, seconds=4.0, bias_dps=(2.6, -3.6, 1.2), seed=4):
        attitude = estimator.update(sample, DT)
    assert estimator.gyro_bias_dps == pytest.approx([2.6, -3.6, 1.2], abs=0.1)
    assert math.degrees(attitude.roll_rad) == pytest.approx(20.0, abs=0.5)
    assert math.degrees(attitude.pitch_rad) == pytest.approx(-15.0, abs=0.5)


def test_a_gyro_offset_that_moves_while_the_board_lies_still_is_the_bias_of_the_recent_seconds():
    """A vibration motor starting on a still board moves the gyro's offset by 0.2–0.3 °/s (BROAD's trial 26):
    the still period goes on, and the bias follows within seconds rather than staying the old period's mean."""
    estimator = Helicopter()
    for sample in still_samples(10.0, 5.0, seconds=10.0, bias_dps=(0.7, -0.05, 0.1), seed=5):
        estimator.update(sample, DT)
    assert estimator.gyro_bias_dps == pytest.approx([0.7, -0.05, 0.1], abs=0.05)
    for sample in still_samples(10.0, 5.0, seconds=4.0, bias_dps=(0.45, 0.2, 0.35), seed=8):
        estimator.update(sample, DT)
    assert estimator.still.still_for_s > 13.5      # one still period throughout
    assert estimator.gyro_bias_dps == pytest.approx([0.45, 0.2, 0.35], abs=0.06)


def default_and_vqf_deg(trial, fed) -> tuple[float, float]:
    """The default's and VQF's inclination RMS (°) on one trial."""
    default, vqf = (score(run(name, trial, fed), trial).inclination_rms_deg for name in (DEFAULT_ESTIMATOR, "vqf"))
    return default, vqf


def tilt_errors(name: str, trial, fed) -> np.ndarray:
    """N×2 roll and pitch errors (°)."""
    return errors(run(name, trial, fed), trial)[:, 1:]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_moving_start_levels_within_5_s(seed):
    """Broadband hand-held rotation from the first sample, gyro bias up to ±3 °/s: within 2° after 5 s.

    No linear acceleration: the accelerometer tells the truth, so what is tested is the start-up itself.
    """
    moving = dataclasses.replace(BROADBAND_STYLES["handheld"], still_start_s=0.0, position_rms_m=0.0,
                                 tilt_rms_deg=20.0, yaw_rate_rms_dps=40.0)
    trial = broadband_trial(moving, 20.0, RATE_HZ, seed)
    err = tilt_errors(DEFAULT_ESTIMATOR, trial, fed_from_calibration(trial, CAL))
    after = trial.t_s >= 5.0
    assert np.abs(err[after]).max() <= 2.0


def test_flight_joined_in_the_air_levels_within_5_s():
    """The issue's case: the simulator's flight, rolling and yawing when the gateway starts."""
    moving = dataclasses.replace(SCENARIOS["flight"], still_start_s=0.0, motion_ramp_s=0.0,
                                 roll_amp_deg=28.0, yaw_rate_amp_dps=45.0, manoeuvre_amp_g=0.0, vibration_g=())
    trial = scenario_trial(moving, 30.0, RATE_HZ, seed=3)
    err = tilt_errors(DEFAULT_ESTIMATOR, trial, fed_from_calibration(trial, CAL))
    assert np.abs(err[trial.t_s >= 5.0]).max() <= 2.0


@pytest.mark.parametrize("knock_deg", [120.0, 179.0])
def test_knocked_off_on_a_still_board_back_within_1_degree_in_5_s(knock_deg):
    samples = knocked_samples([(4.0, knock_deg)], 14.0)
    estimator = make_estimator(DEFAULT_ESTIMATOR)
    out = np.degrees([estimator.update(s, DT)[:2] for s in samples])
    t = np.arange(len(samples)) * DT
    err = (out - [20.0, -10.0] + 180.0) % 360.0 - 180.0
    knock_end_s = 4.0 + knock_deg / KNOCK_RATE_DPS
    assert np.abs(err[(t > knock_end_s) & (t < knock_end_s + 0.1)]).max() > 45.0   # it was knocked off
    assert settled_after_s(np.abs(err).max(axis=1), t, knock_end_s, 1.0) <= 5.0


def test_relevels_in_every_still_period():
    knocks = [(3.0, 90.0), (10.0, 150.0), (17.0, 60.0)]
    samples = knocked_samples(knocks, 24.0)
    estimator = make_estimator(DEFAULT_ESTIMATOR)
    out = np.degrees([estimator.update(s, DT)[:2] for s in samples])
    t = np.arange(len(samples)) * DT
    err = np.abs((out - [20.0, -10.0] + 180.0) % 360.0 - 180.0).max(axis=1)
    for start_s, angle_deg in knocks:
        end_s = start_s + angle_deg / KNOCK_RATE_DPS
        window = (t > end_s + 5.0) & (t < start_s + 7.0)
        assert err[window].max() < 1.0, start_s


@pytest.mark.slow(seconds=2)
def test_railed_flip_is_detected_and_back_within_1_degree_5_s_after():
    """A 900 °/s flip on a ±500 °/s gyro, through the gateway's decoder and rail detector."""
    trial = railed_flip_trial(RATE_HZ, seed=0)
    replay = replay_through_gateway(trial, CAL)
    assert replay.rail_episodes >= 1 and replay.clip_counts[3] > 0
    err = tilt_errors(DEFAULT_ESTIMATOR, trial, replay.fed)
    flip_end_s = 8.8
    assert np.abs(err[(trial.t_s > flip_end_s) & (trial.t_s < flip_end_s + 0.5)]).max() > 20.0
    assert settled_after_s(np.abs(err).max(axis=1), trial.t_s, flip_end_s, 1.0) <= 5.0


@pytest.mark.parametrize("rate_hz", [RATE_HZ, 286.0])
def test_after_a_long_railed_gyro_the_low_pass_does_not_hold_the_re_levelling_back(rate_hz):
    """0.37 s railed: what the NED low-pass held was measured in a frame that is gone. Kept, its mean of the
    turned force shrank and set the motion weight to nothing: still 56° off 1.5 s after the flip."""
    trial = railed_flip_trial(rate_hz, seed=0)
    err = np.abs(tilt_errors(DEFAULT_ESTIMATOR, trial, replay_through_gateway(trial, CAL).fed)).max(axis=1)
    flip_end_s = 8.8
    assert err[(trial.t_s > flip_end_s + 1.5) & (trial.t_s < flip_end_s + 2.0)].max() < 20.0


def test_railed_accelerometer_samples_stay_out_of_the_tilt():
    """A level still board whose accelerometer then reads 30° of roll: railed, it is ignored; not railed, followed."""
    level = still_samples(0.0, 0.0, seconds=3.0)
    wrong = still_samples(30.0, 0.0, seconds=3.0, seed=4)
    final = {}
    for railed in (0b000111, 0):
        estimator = make_estimator(DEFAULT_ESTIMATOR)
        for sample in level:
            estimator.update(sample, DT)
        for sample in wrong:
            attitude = estimator.update(sample, DT, railed)
        final[railed] = math.degrees(attitude.roll_rad)
    assert abs(final[0b000111]) < 0.5
    assert final[0] == pytest.approx(30.0, abs=1.0)


@pytest.mark.slow(seconds=2)
def test_clipping_under_vibration_is_detected_and_the_tilt_holds():
    from fusion.trials import clipped_vibration_trial
    trial = clipped_vibration_trial(RATE_HZ, seed=0)
    replay = replay_through_gateway(trial, CAL)
    assert replay.clip_counts[2] > 100 and replay.rail_episodes > 10
    assert score(run(DEFAULT_ESTIMATOR, trial, replay.fed), trial).inclination_rms_deg < 1.0


@pytest.mark.slow(seconds=2)
@pytest.mark.parametrize("rate_hz", [100.0, 286.0, 1000.0])
def test_default_runs_from_100_to_1000_hz(rate_hz):
    trial = broadband_trial("handheld", 20.0, rate_hz, seed=4)
    result = score(run(DEFAULT_ESTIMATOR, trial, fed_from_calibration(trial, CAL)), trial)
    assert result.inclination_rms_deg < 3.0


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
    """A bias b leaves a tilt error of about b · τ: the trade of the complementary filter the report
    names as future work (docs/conventions.md §6)."""
    errors = []
    for tau in (0.2, 1.0):
        estimator = make_estimator("complementary")
        estimator.configure(dataclasses.replace(estimator.settings, time_constant_s=tau))
        for sample in still_samples(0.0, 0.0, seconds=6.0, bias_dps=(5.0, 0.0, 0.0)):
            attitude = estimator.update(sample, DT)
        errors.append(math.degrees(attitude.roll_rad))
    assert errors[0] == pytest.approx(5.0 * 0.2, abs=0.3)
    assert errors[1] == pytest.approx(5.0 * 1.0, abs=0.5)


FLIGHT = ROOT.parent / "shared" / "datasets" / "blackbird" / "clover_5mps_last91s.csv"


@pytest.mark.skipif(not FLIGHT.exists(), reason=f"{FLIGHT} not found: the shared development flight "
                                                "(a real quadrotor, never still) is not on this machine")
@pytest.mark.slow(seconds=2)
def test_in_real_flight_with_no_still_moment_the_error_does_not_grow():
    """Blackbird (A. Antonini et al., IJRR 2020, MIT): airborne from the first sample, thrust and drag in the
    accelerometer. The default must neither learn them as bias nor drift: the last 30 s no worse than the first."""
    trial = read_blackbird(FLIGHT)
    fed = replay_through_gateway(trial, CAL).fed
    result = run(DEFAULT_ESTIMATOR, trial, fed)
    first, last = first_and_last_rms_deg(result, trial, FLIGHT_WARMUP_S, 30.0)
    print(f"\ndevelopment flight: inclination RMS {first:.2f}° in the first 30 s after the warm-up, {last:.2f}° "
          f"in the last 30 s, {score(result, trial).inclination_rms_deg:.2f}° overall")
    assert last <= first
    assert score(result, trial).inclination_rms_deg < 8.0


BROAD_MAGNET = ROOT.parent / "shared" / "datasets" / "broad" / "33_disturbed_attached_magnet_2cm.mat"


@pytest.mark.skipif(not BROAD_MAGNET.exists(), reason=f"{BROAD_MAGNET} not found: the shared BROAD trials are "
                                                      "not on this machine")
@pytest.mark.slow(seconds=3)
def test_in_hand_held_motion_the_bias_of_a_still_period_is_not_walked_away():
    """BROAD 33 (D. Laidig et al., Data 2021, CC BY 4.0): rest, two minutes in the hand, rest; the rest phases agree
    on the gyro bias within 0.02 °/s. What the hand's motion leaves in the tilt error (it walked the bias 1.2 °/s
    off, 1.7 × VQF) must not be learnt as bias."""
    trial = read_broad(BROAD_MAGNET)
    fed = replay_through_gateway(trial, CAL).fed
    estimator = Helicopter()
    biases, out = [], []
    for sample, dt_s, railed in zip(fed.samples.tolist(), fed.dt_s.tolist(), fed.railed.tolist(), strict=True):
        out.append(estimator.update(tuple(sample), dt_s, railed))
        biases.append(tuple(estimator.gyro_bias_dps))
    at_rest = np.array(biases[int(np.searchsorted(trial.t_s, trial.still_s))])
    walked = np.abs(np.array(biases)[trial.scored] - at_rest).max()
    default = score(Run(DEFAULT_ESTIMATOR, np.degrees(np.array(out)), 0.0), trial).inclination_rms_deg
    vqf = score(run("vqf", trial, fed), trial).inclination_rms_deg
    print(f"\nBROAD 33: bias at most {walked:.2f} °/s from the still period's, inclination RMS {default:.2f}° "
          f"(vqf {vqf:.2f}°)")
    assert walked < 0.5
    assert default <= vqf


BROAD = BROAD_MAGNET.parent


def _broad_started_in_motion(name: str) -> tuple[ReferenceTrial, Fed]:
    """BROAD trial ``name`` from the end of its still start, through the gateway; skipped where it is absent."""
    path = BROAD / f"{name}.mat"
    if not path.exists():
        pytest.skip(f"{path} not found: the shared BROAD trials are not on this machine")
    trial = started_in_motion(read_broad(path))
    return trial, replay_through_gateway(trial, CAL).fed


@pytest.mark.slow(seconds=2)
@pytest.mark.parametrize(("name", "limit_dps"), [("29_disturbed_stationary_magnet_B", 2.5),
                                                 ("33_disturbed_attached_magnet_2cm", 2.0)])
def test_started_in_motion_neither_a_railed_gyro_nor_the_hand_is_learnt_as_bias(name, limit_dps):
    """BROAD 29 and 33 from the end of their still start (``started_in_motion``); their still periods say
    0.2–0.3 °/s of bias.
    - 29: fast hand-held motion that rails the gyro again and again. The tilt the rail lost, corrected
      afterwards, is no bias: the integral took it for 6.6 °/s; what the hand's motion between the rails
      leaves is 1.6 °/s at most.
    - 33: the hand moves the board to and fro for 90 s. The integral on the raw force's share learnt 2.6 °/s
      (6.0 × VQF); with the residual's translation share from the low-pass, 1.6 °/s."""
    trial, fed = _broad_started_in_motion(name)
    estimator, largest_dps = Helicopter(), 0.0
    for sample, dt_s, railed in zip(fed.samples.tolist(), fed.dt_s.tolist(), fed.railed.tolist(), strict=True):
        estimator.update(tuple(sample), dt_s, railed)
        if estimator.bias_from_still:
            break
        largest_dps = max(largest_dps, *map(abs, estimator.gyro_bias_dps))
    assert estimator.bias_from_still
    print(f"\n{trial.name}: largest bias before the first still period {largest_dps:.2f} °/s")
    assert largest_dps < limit_dps


@pytest.mark.slow(seconds=3)
@pytest.mark.parametrize("name", ["10_undisturbed_slow_translation_A", "25_disturbed_tapping_B"])
def test_started_in_motion_a_hand_moving_the_board_to_and_fro_is_not_followed(name):
    """BROAD 10 and 25 from the end of their still start: the hand translates the board at 0.3–2 Hz before the
    first still period, where the correction an unknown bias needs ran on the raw force: 6.0 and 4.1 × VQF.
    The low-pass is the measurement there now; still short of VQF, whose bias starts small."""
    trial, fed = _broad_started_in_motion(name)
    default, vqf = default_and_vqf_deg(trial, fed)
    print(f"\n{trial.name}: inclination RMS {default:.2f}° (vqf {vqf:.2f}°)")
    assert default <= 2.0 * vqf


@pytest.mark.slow(seconds=3)
@pytest.mark.parametrize("name", ["06_undisturbed_fast_rotation_A", "33_disturbed_attached_magnet_2cm"])
def test_started_in_motion_a_hand_turning_the_board_fast_about_its_grip_is_not_followed(name):
    """BROAD 06 and 33 from the end of their still start: the hand turns the board at 100–400 °/s about a
    point 6–17 cm from the sensor, whose centripetal pull the raw force carries (2.4 and 3.8 × VQF). The
    low-pass is the measurement there now, and the lever's acceleration comes out of the force."""
    trial, fed = _broad_started_in_motion(name)
    default, vqf = default_and_vqf_deg(trial, fed)
    print(f"\n{trial.name}: inclination RMS {default:.2f}° (vqf {vqf:.2f}°)")
    assert default <= 1.5 * vqf


@pytest.mark.slow(seconds=6)
@pytest.mark.parametrize(("still_s", "limit"), [(0.0, 1.0), (5.0, 0.9)])
def test_a_board_turned_about_a_grip_is_within_vqf(still_s, limit):
    """``fusion.trials``' gripped style (rigid-body kinematics: the sensor 11 cm from the point it is turned
    about, seeds the benchmark does not use, 100 and 286 Hz), moving from the first sample and after a still
    start. With the raw force's centripetal pull taken for tilt, 2.7 and 1.1 × VQF."""
    style = dataclasses.replace(BROADBAND_STYLES["gripped"], still_start_s=still_s)
    defaults, vqfs = [], []
    for rate_hz in (100.0, 286.0):
        for seed in (2, 3, 4, 5):
            trial = broadband_trial(style, 60.0, rate_hz, seed)
            default, vqf = default_and_vqf_deg(trial, fed_from_calibration(trial, CAL))
            defaults.append(default)
            vqfs.append(vqf)
    default, vqf = math.sqrt(np.mean(np.square(defaults))), math.sqrt(np.mean(np.square(vqfs)))
    print(f"\nturned about a grip, still for {still_s:g} s: inclination RMS {default:.2f}° (vqf {vqf:.2f}°)")
    assert default <= limit * vqf


@pytest.mark.slow(seconds=2)
def test_a_hand_translating_the_board_from_the_first_sample_is_not_followed():
    """``fusion.trials``' hand-held style moving from the first sample, 0.25 m RMS to and fro, a 0.5 °/s bias:
    the raw force's translation went into the tilt (2.0 × VQF); the low-pass takes it out (1.5 ×),
    and the bias integral's residual from it as well (1.2 ×)."""
    style = dataclasses.replace(BROADBAND_STYLES["handheld"], still_start_s=0.0, gyro_bias_dps=0.5)
    trial = broadband_trial(style, 60.0, 286.0, seed=6)
    fed = fed_from_calibration(trial, CAL)
    default, vqf = default_and_vqf_deg(trial, fed)
    print(f"\nhand-held, translating from the first sample: inclination RMS {default:.2f}° (vqf {vqf:.2f}°)")
    assert default <= 1.6 * vqf


@pytest.mark.slow(seconds=5)
@pytest.mark.parametrize("rate_hz", [100.0, RATE_HZ])
def test_in_a_helicopters_thrust_coupled_flight_better_than_vqf(rate_hz):
    """Airborne from the first sample: thrust tilts the force with the body, so the accelerometer shows 40 % of
    each tilt (``fusion.trials``' helicopter style, seeds the benchmark does not use). The fast correction an
    unknown bias needs learnt the manoeuvre as bias there: 1.03 × VQF before the thrust coupling was regressed,
    0.96–0.97 × before it was taken out of the force (0.85–0.86 × since)."""
    defaults, vqfs = [], []
    for seed in (2, 3, 4, 5):
        trial = broadband_trial("helicopter", 40.0, rate_hz, seed)
        fed = fed_from_calibration(trial, CAL)
        defaults.append(score(run(DEFAULT_ESTIMATOR, trial, fed), trial).inclination_rms_deg)
        vqfs.append(score(run("vqf", trial, fed), trial).inclination_rms_deg)
    default, vqf = math.sqrt(np.mean(np.square(defaults))), math.sqrt(np.mean(np.square(vqfs)))
    print(f"\nhelicopter broadband at {rate_hz:g} Hz, moving start: inclination RMS {default:.2f}° (vqf {vqf:.2f}°)")
    assert default <= 0.92 * vqf


def _biased_moving_start(position_rms_m: float, bias_dps: tuple[float, float, float], seconds: float = 60.0):
    style = dataclasses.replace(BROADBAND_STYLES["handheld"], still_start_s=0.0, gyro_bias_dps=0.0,
                                position_rms_m=position_rms_m)
    trial = broadband_trial(style, seconds, RATE_HZ, seed=5)
    trial.gyro_dps = trial.gyro_dps + np.array(bias_dps)
    return trial


@pytest.mark.slow(seconds=2)
@pytest.mark.parametrize("bias_dps", [(6.0, -6.0, 5.0), (-6.0, 4.0, -6.0)])
def test_a_6_dps_gyro_bias_is_learnt_in_motion(bias_dps):
    """A consumer gyro's 5–6 °/s, moving from the first sample (never still): VQF's defaults clip theirs at 2 °/s."""
    trial = _biased_moving_start(0.0, bias_dps)
    estimator = Helicopter()
    out = [estimator.update(tuple(s), dt) for s, dt in zip(fed_from_calibration(trial, CAL).samples.tolist(),
                                                           [DT] * len(trial.t_s), strict=True)]
    assert not estimator.bias_from_still
    miss = np.abs(np.array(estimator.gyro_bias_dps) - bias_dps)
    # the body z (yaw) bias shows in the tilt only as far as the board leans: less of it is learnt
    assert miss[0] < 0.5 and miss[1] < 0.5 and miss[2] < 1.0, estimator.gyro_bias_dps
    err = errors(Run(DEFAULT_ESTIMATOR, np.degrees(np.array(out)), 0.0), trial)[:, 0]
    assert np.sqrt(np.mean(err[trial.t_s > 40.0] ** 2)) < 1.0


@pytest.mark.slow(seconds=2)
@pytest.mark.parametrize("bias_dps", [(6.0, -6.0, 5.0), (-6.0, 4.0, -6.0)])
def test_a_6_dps_bias_is_learnt_while_the_hand_also_moves_the_board_to_and_fro(bias_dps):
    """The to-and-fro sends the correction to the low-pass, whose lag costs the bias not yet learnt times ~1 s:
    only once it is learnt (3.8° after 40 s for the second bias while the lag did not count)."""
    trial = _biased_moving_start(BROADBAND_STYLES["handheld"].position_rms_m, bias_dps)
    estimator = Helicopter()
    out = [estimator.update(tuple(s), DT) for s in fed_from_calibration(trial, CAL).samples.tolist()]
    learnt = np.array(estimator.gyro_bias_dps) / np.array(bias_dps)
    assert (learnt > 0.7).all(), estimator.gyro_bias_dps
    err = errors(Run(DEFAULT_ESTIMATOR, np.degrees(np.array(out)), 0.0), trial)[:, 0]
    assert np.sqrt(np.mean(err[trial.t_s > 40.0] ** 2)) < 3.5


@pytest.mark.slow(seconds=2)
@pytest.mark.parametrize(("rate_hz", "seed"), [(200.0, 0), (510.0, 11)])
def test_swung_at_the_end_of_an_arm_within_vqf_and_never_taking_the_swing_for_bias(rate_hz, seed):
    """fusion.trials.swinging_arm_trial: 2–4 g of centripetal and footfall acceleration for 25 s."""
    trial = swinging_arm_trial(rate_hz, seed)
    fed = replay_through_gateway(trial, CAL).fed
    default, vqf = default_and_vqf_deg(trial, fed)
    print(f"\nswinging arm {rate_hz:g} Hz: inclination RMS {default:.2f}° (vqf {vqf:.2f}°)")
    assert default <= 1.5 * vqf
    assert default < 1.5


@pytest.mark.slow(seconds=2)
@pytest.mark.parametrize(("style", "rate_hz", "seed"), [("running", 100.0, 20), ("swinging", 200.0, 23)])
def test_run_with_or_swung_from_the_first_sample_within_vqf(style, rate_hz, seed):
    """tests/running_phone.py: a phone in a runner's or walker's hand, never still, 2–6 g of impact and
    centripetal acceleration turning about every axis. Until a still period the tilt must not follow the
    raw force there (the default was 4.9× and 6.2× VQF on these two)."""
    trial = running_phone_trial(rate_hz, seed, style=style)
    fed = replay_through_gateway(trial, CAL).fed
    default, vqf = default_and_vqf_deg(trial, fed)
    print(f"\n{style} phone {rate_hz:g} Hz: inclination RMS {default:.2f}° (vqf {vqf:.2f}°)")
    assert default <= 1.5 * vqf
