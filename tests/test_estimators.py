"""Filter cores against their library references: the report's Kalman against filterpy, the low-pass against scipy.

The references are imported inside the tests that use them: filterpy pulls in scipy.stats, about
1.5 s of CPU, which every test worker would pay at collection if they were imported at the top.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.boards import load_board
from fusion.estimators import make_estimator
from fusion.estimators.angular_kalman import AngleRateKalman, AngularKalmanSettings
from tests.support import SCIENCE_GROUP

pytestmark = SCIENCE_GROUP

RATE_HZ = 510.0
DT = 1.0 / RATE_HZ


def filterpy_reference(settings: AngularKalmanSettings, x0, dim_z: int):
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=2, dim_z=dim_z)
    kf.x = np.array([[x0[0]], [x0[1]]])
    kf.F = np.array([[1.0, DT], [0.0, 1.0]])
    kf.H = np.eye(2) if dim_z == 2 else np.array([[0.0, 1.0]])
    kf.P = np.eye(2) * settings.p0
    kf.Q = np.diag([settings.q_angle_deg2, settings.q_rate_dps2])
    kf.R = np.diag([settings.r_angle_deg2, settings.r_rate_dps2])[-dim_z:, -dim_z:]
    return kf


def measurements(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    angle = 30 * np.sin(2 * np.pi * 0.3 * t)
    rate = 30 * 2 * np.pi * 0.3 * np.cos(2 * np.pi * 0.3 * t)
    return np.stack([angle + rng.normal(0, 1.5, n), rate + rng.normal(0, 8, n)], axis=1)


@pytest.mark.parametrize("seed", [0, 1])
def test_angle_rate_filter_matches_filterpy(seed):
    settings = AngularKalmanSettings()
    z = measurements(3000, seed)
    ours = AngleRateKalman(z[0, 0], z[0, 1], settings)
    ref = filterpy_reference(settings, z[0], dim_z=2)
    worst = 0.0
    for angle, rate in z[1:]:
        ours.step(angle, rate, DT)
        ref.predict()
        ref.update(np.array([[angle], [rate]]))
        worst = max(worst, abs(ours.angle - ref.x[0, 0]), abs(ours.rate - ref.x[1, 0]),
                    abs(ours.p00 - ref.P[0, 0]), abs(ours.p01 - ref.P[0, 1]), abs(ours.p11 - ref.P[1, 1]))
    assert worst < 1e-9


def test_rate_only_yaw_filter_matches_filterpy():
    settings = AngularKalmanSettings()
    z = measurements(3000, 7)
    ours = AngleRateKalman(0.0, z[0, 1], settings)
    ref = filterpy_reference(settings, (0.0, z[0, 1]), dim_z=1)
    for rate in z[1:, 1]:
        ours.step_rate_only(rate, DT)
        ref.predict()
        ref.update(np.array([[rate]]))
        assert abs(ours.angle - ref.x[0, 0]) < 1e-9 and abs(ours.rate - ref.x[1, 0]) < 1e-9


def test_covariance_is_propagated_with_the_transpose_not_the_inverse():
    # the report's listing used Φ P Φ⁻¹; with P = I both give different p00 after one step
    settings = AngularKalmanSettings(q_angle_deg2=0.0, q_rate_dps2=0.0, p0=1.0)
    f = AngleRateKalman(0.0, 0.0, settings)
    f._predict(0.5)
    assert f.p00 == pytest.approx(1.0 + 0.25)   # Φ Φᵀ: 1 + dt²;  Φ Φ⁻¹ would give 1
    assert f.p01 == pytest.approx(0.5)


@pytest.mark.parametrize("tilt", [(10.0, -5.0), (-40.0, 25.0)])
def test_still_board_converges_to_true_tilt(tilt):
    cal = load_board("ts2").calibration("4g")
    roll, pitch = np.radians(tilt)
    accel = np.array([[math.sin(pitch), -math.cos(pitch) * math.sin(roll), -math.cos(pitch) * math.cos(roll)]])
    rng = np.random.default_rng(3)
    n = 2 * int(RATE_HZ)
    counts = cal.counts_from_body(accel + rng.normal(0, 0.01, (n, 3)), rng.normal(0, 0.5, (n, 3)))
    est = make_estimator("angular-kalman")
    for c in counts.tolist():
        att = est.update(cal.apply(c), DT)
    assert math.degrees(att.roll_rad) == pytest.approx(tilt[0], abs=0.5)
    assert math.degrees(att.pitch_rad) == pytest.approx(tilt[1], abs=0.5)


def test_lost_frames_advance_the_filter_by_the_real_time_step():
    # a filter told the true Δt across a 50-frame gap stays on a 20 °/s ramp
    settings = AngularKalmanSettings()
    f = AngleRateKalman(0.0, 20.0, settings)
    t = 0.0
    for k in range(1, 600):
        dt = DT * (50 if k == 300 else 1)
        t += dt
        f.step(20.0 * t, 20.0, dt)
    assert f.angle == pytest.approx(20.0 * t, abs=0.05)


def test_unknown_estimator_names_the_choices():
    with pytest.raises(ValueError, match="angular-kalman"):
        make_estimator("madgwick-ish")


@pytest.mark.slow(seconds=1)
@pytest.mark.parametrize("weight", [1.0, 0.3])
def test_the_default_estimators_bias_variance_matches_filterpy(weight):
    """The scalar Kalman variance of the gyro bias (fusion.estimators.helicopter.bias_variance_step)
    against filterpy's KalmanFilter for a random constant observed at noise N / (w Δt): 20 s at 510 Hz."""
    from filterpy.kalman import KalmanFilter

    from fusion.estimators import helicopter

    dt = 1.0 / 510.0
    kf = KalmanFilter(dim_x=1, dim_z=1)
    kf.x = np.zeros((1, 1))
    kf.P = np.array([[helicopter.BIAS_SIGMA0_DPS ** 2]])
    kf.F = np.eye(1)
    kf.H = np.eye(1)
    kf.Q = np.array([[helicopter.BIAS_WALK_DPS2_PER_S * dt]])
    kf.R = np.array([[helicopter.BIAS_NOISE_DPS2_S / (weight * dt)]])
    var = helicopter.BIAS_SIGMA0_DPS ** 2
    for k in range(int(20 * 510)):
        kf.predict()
        kf.update(np.zeros((1, 1)))
        var = helicopter.bias_variance_step(var, weight, dt)
        if k % 1000 == 0:
            assert var == pytest.approx(float(kf.P[0, 0]), rel=2e-3)
    assert var == pytest.approx(float(kf.P[0, 0]), rel=2e-3)
    assert var < 0.75 * helicopter.BIAS_SIGMA0_DPS ** 2    # it did fall: the bias was observed


@pytest.mark.parametrize("seed", range(5))
def test_the_lever_arms_ridge_solve_matches_numpy(seed):
    """fusion.estimators.lever.solve_ridge (Cramer's rule, for the per-frame path) against numpy.linalg.solve."""
    from fusion.estimators.lever import solve_ridge

    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3, 3))
    m = a @ a.T
    b = rng.normal(size=3)
    upper = [m[0, 0], m[1, 1], m[2, 2], m[0, 1], m[0, 2], m[1, 2]]
    expected = np.linalg.solve(m + 0.5 * np.eye(3), b)
    assert solve_ridge(upper, list(b), 0.5, 1e9) == pytest.approx(expected, rel=1e-9, abs=1e-12)
    clamped = solve_ridge(upper, list(b), 0.5, 0.1 * float(np.linalg.norm(expected)))
    assert clamped == pytest.approx(0.1 * expected, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("pivot_m", [(0.1, 0.05, 0.0), (0.0, -0.12, 0.04), (0.0, 0.0, 0.0)])
def test_the_lever_arm_is_found_from_the_rotation_and_the_force(pivot_m):
    """A board turned about a point fixed in space (fusion.trials' gripped style, its gravity known): the
    regression finds the sensor's offset from it in 30 s, within the fifth its ridge pulls it towards none plus
    5 mm, and none where there is none."""
    import dataclasses

    from fusion.estimators.lever import LEVER_STEP_S, LeverArm
    from fusion.frames import RAD_PER_DEG
    from fusion.trials import BROADBAND_STYLES, broadband_trial

    style = dataclasses.replace(BROADBAND_STYLES["gripped"], gyro_bias_dps=0.0, pivot_m=pivot_m)
    trial = broadband_trial(style, 30.0, 500.0, 7)
    every = round(LEVER_STEP_S * 500.0)
    lever = LeverArm()
    for i, (accel, gyro, down) in enumerate(zip(trial.accel_g, trial.gyro_dps * RAD_PER_DEG, trial.down_body,
                                                strict=True)):
        sums = lever.sums
        for axis in range(3):
            sums[axis] += gyro[axis]
            sums[3 + axis] += accel[axis] + down[axis]     # the force less gravity (down is gravity's direction)
        sums[6] += 1
        if (i + 1) % every == 0:
            lever.step(every / 500.0, 1.0)
    assert np.linalg.norm(np.array(lever.r_m) - pivot_m) < 0.2 * np.linalg.norm(pivot_m) + 0.005, lever.r_m


@pytest.mark.slow(seconds=3)
@pytest.mark.parametrize("rate_hz", [100.0, 286.0, 510.0])
def test_the_thrust_coupling_is_found_in_the_gyros_frame_and_only_where_there_is_one(rate_hz):
    """``fusion.trials``' helicopter accelerates by 0.6 of its thrust's tilt: the default finds that share in 40 s,
    within 0.1 (the accelerometer alone cannot: the estimate's own error follows the tilt as well). A board
    waved or turned about a grip by hand has none, and at most 5 % of its tilt is taken out of its force."""
    import dataclasses

    from fusion.estimators.helicopter import Helicopter
    from fusion.evaluation import fed_from_calibration
    from fusion.trials import BROADBAND_STYLES, broadband_trial

    calibration = load_board("ts2").calibration("4g")
    handheld = dataclasses.replace(BROADBAND_STYLES["handheld"], still_start_s=0.0)
    for style, seed in (("helicopter", 2), (handheld, 3), ("gripped", 3)):
        trial = broadband_trial(style, 40.0, rate_hz, seed)
        estimator, shares = Helicopter(), []
        for sample in fed_from_calibration(trial, calibration).samples.tolist():
            estimator.update(tuple(sample), 1.0 / rate_hz)
            shares.append(estimator.compensation.share)
        coupling = estimator.compensation.coupling
        if style == "helicopter":
            assert abs(coupling - 0.6) < 0.1, coupling
            assert estimator.compensation.share > 0.3
        else:
            assert max(shares) < 0.05, (trial.name, coupling, max(shares))
