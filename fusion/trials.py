"""Simulated trials for the evaluation and the benchmark: flights with their truth, as :class:`ReferenceTrial`.

Each is built from :mod:`fusion.sim`'s sensor model without any estimator's model: broadband
flights, the simulator's scenarios, a flip past the gyro's range, vibration that clips the
accelerometer, knocks on a still board and a board swung at the end of an arm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fusion.boards import load_board
from fusion.frames import RAD_PER_DEG as _RAD
from fusion.frames import axis_rotations, body_rates, dcm_body_to_ned, specific_force_body
from fusion.recordings import ReferenceTrial, down_from_tilt
from fusion.sim import G_MS2, FlightSimulator, Scenario, Sines, fade_in

# Broadband flights for the benchmark, built without any estimator's model: the motion is a sum of
# many sines at log-uniform random frequencies across MOTION_BAND_HZ (so the spectrum is broad, not
# a few narrow lines), the linear acceleration likewise, independent of the attitude.

MOTION_BAND_HZ = (0.05, 5.0)
# simulated trials are scored from here on: the first second is every estimator's start-up
SCORED_AFTER_S = 1.0
_TONES = 40


@dataclass(frozen=True)
class BroadbandStyle:
    """How a broadband flight moves and what disturbs its sensors; amplitudes with units."""

    name: str
    tilt_rms_deg: float            # RMS of roll and of pitch
    yaw_rate_rms_dps: float
    linear_accel_rms_g: float      # per NED axis, independent of the attitude, flat over the band (flight)
    position_rms_m: float          # per NED axis: a hand moves to and fro, so its acceleration is this's 2nd derivative
    thrust_coupling: float         # share of the thrust's horizontal part that accelerates (0: none)
    rotor_hz: float                # main rotor vibration (0: none); the tail rotor turns 4.6 times faster
    vibration_g: float             # per axis, main rotor; the tail rotor adds half of it
    vibration_gyro_dps: float
    gyro_bias_dps: float           # each axis uniform in ± this
    still_start_s: float           # still before the motion (0: moving from the first sample)
    pivot_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the sensor from the point the board turns about (body FRD)


BROADBAND_STYLES: dict[str, BroadbandStyle] = {
    s.name: s for s in (
        # a board waved by hand: tilts of tens of degrees, brisk, no vibration
        BroadbandStyle("handheld", tilt_rms_deg=30.0, yaw_rate_rms_dps=100.0, linear_accel_rms_g=0.0,
                       position_rms_m=0.25, thrust_coupling=0.0, rotor_hz=0.0, vibration_g=0.0, vibration_gyro_dps=0.0,
                       gyro_bias_dps=3.0, still_start_s=5.0),
        # a scale helicopter: smaller tilts, accelerating by tilting, rotors vibrating, in the air at start
        # held by a grip 11 cm from the sensor and turned about it (wrist and forearm): the sensor reads the
        # turning's centripetal and tangential acceleration, 0.1–0.3 g
        BroadbandStyle("gripped", tilt_rms_deg=20.0, yaw_rate_rms_dps=150.0, linear_accel_rms_g=0.0,
                       position_rms_m=0.0, thrust_coupling=0.0, rotor_hz=0.0, vibration_g=0.0, vibration_gyro_dps=0.0,
                       gyro_bias_dps=1.0, still_start_s=0.0, pivot_m=(0.1, 0.05, 0.0)),
        BroadbandStyle("helicopter", tilt_rms_deg=10.0, yaw_rate_rms_dps=25.0, linear_accel_rms_g=0.05,
                       position_rms_m=0.0, thrust_coupling=0.6, rotor_hz=27.0, vibration_g=0.4, vibration_gyro_dps=2.0,
                       gyro_bias_dps=3.0, still_start_s=0.0),
    )
}


def _tones(rng: np.random.Generator, rms: float, n: int = _TONES, slope: float = 1.0) -> Sines:
    """Sines at log-uniform frequencies over MOTION_BAND_HZ, amplitude ∝ f^−slope, RMS ``rms``.

    Angles use slope 1 (their rates have a flat spectrum); accelerations slope 0 (a body that
    moves to and fro does not accelerate one way for long).
    """
    low, high = MOTION_BAND_HZ
    f = np.exp(rng.uniform(math.log(low), math.log(high), n))
    a = f ** -slope
    a *= rms * math.sqrt(2.0) / math.sqrt((a * a).sum())
    return Sines(a, f, rng.uniform(0, 2 * np.pi, n))


def _anti_alias(freq_hz: float, rate_hz: float) -> float:
    """Gain of the board's 4th-order anti-aliasing filter, its corner at 0.31 of the sample rate (160 Hz at 510)."""
    return 1.0 / math.sqrt(1.0 + (freq_hz / (0.31 * rate_hz)) ** 8)


def broadband_trial(style: str | BroadbandStyle, seconds: float, rate_hz: float, seed: int,
                    start_s: float = 0.0) -> ReferenceTrial:
    """A broadband flight (a style or its name) as a :class:`fusion.recordings.ReferenceTrial`.

    ``start_s`` drops the first seconds: the same flight, joined mid-way.
    """
    s = BROADBAND_STYLES[style] if isinstance(style, str) else style
    style_name = s.name
    rng = np.random.default_rng(seed)
    n = int(round((seconds + start_s) * rate_hz))
    t = np.arange(n) / rate_hz
    env, env_rate = fade_in(t, s.still_start_s, 2.0 if s.still_start_s else 0.0)
    roll_t, pitch_t = _tones(rng, s.tilt_rms_deg * _RAD), _tones(rng, s.tilt_rms_deg * _RAD)
    yaw_rate_t = _tones(rng, s.yaw_rate_rms_dps * _RAD)
    roll, pitch = env * roll_t.value(t), env * pitch_t.value(t)
    droll = env_rate * roll_t.value(t) + env * roll_t.rate(t)
    dpitch = env_rate * pitch_t.value(t) + env * pitch_t.rate(t)
    dyaw = env * yaw_rate_t.value(t)
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (dyaw[1:] + dyaw[:-1]) / rate_hz)])
    rates_dps = body_rates(roll, pitch, droll, dpitch, dyaw) / _RAD
    accel_ned = env[:, None] * np.stack([_tones(rng, s.linear_accel_rms_g, slope=0.0).value(t) for _ in range(3)],
                                        axis=1)
    if s.position_rms_m:
        for axis in range(3):
            accel_ned[:, axis] += env * _tones(rng, s.position_rms_m, slope=1.0).second_derivative(t) / G_MS2
    if s.thrust_coupling:
        thrust_dir = -dcm_body_to_ned(roll, pitch, yaw)[:, :, 2]
        accel_ned[:, :2] += s.thrust_coupling * thrust_dir[:, :2] / np.maximum(-thrust_dir[:, 2:], 0.1)
    accel_g = specific_force_body(roll, pitch, yaw, accel_ned)
    if any(s.pivot_m):
        # turned about a point fixed in space: the sensor, r from it, accelerates by ω̇ × r + ω × (ω × r)
        rates_rads, pivot = rates_dps * _RAD, np.array(s.pivot_m)
        turning = np.gradient(rates_rads, 1.0 / rate_hz, axis=0)
        accel_g += (np.cross(turning, pivot) + np.cross(rates_rads, np.cross(rates_rads, pivot))) / G_MS2
    if s.rotor_hz:
        for freq, share in ((s.rotor_hz * rng.uniform(0.95, 1.05), 1.0), (4.6 * s.rotor_hz, 0.5)):
            gain = _anti_alias(freq, rate_hz) * share
            phases = rng.uniform(0, 2 * np.pi, (2, 3))
            accel_g += gain * s.vibration_g * np.sin(2 * np.pi * freq * t[:, None] + phases[0])
            rates_dps += gain * s.vibration_gyro_dps * np.sin(2 * np.pi * freq * t[:, None] + phases[1])
    accel_g += rng.normal(0.0, 0.01, (n, 3))
    bias = rng.uniform(-1, 1, 3) * s.gyro_bias_dps + np.cumsum(rng.normal(0.0, 0.02 / math.sqrt(rate_hz), (n, 3)),
                                                              axis=0)
    gyro_dps = rates_dps + bias + rng.normal(0.0, 0.5, (n, 3))
    keep = t >= start_s
    down = down_from_tilt(roll, pitch)
    name = f"{style_name} {rate_hz:g} Hz seed {seed}" + (f" from {start_s:g} s" if start_s else "")
    still_s = max(0.0, s.still_start_s - start_s)
    t_trial = t[keep] - start_s
    return ReferenceTrial(name, rate_hz, t_trial, accel_g[keep], gyro_dps[keep], down[keep],
                          np.degrees(yaw[keep]), t_trial >= SCORED_AFTER_S, still_s)


def scenario_trial(scenario: Scenario, seconds: float, rate_hz: float, seed: int,
                   start_s: float = 0.0) -> ReferenceTrial:
    """A :class:`FlightSimulator` flight (through TS2 at 4 g) as a trial, joined at ``start_s``."""
    calibration = load_board("ts2").calibration("4g")
    sim = FlightSimulator(scenario, calibration, rate_hz, seed)
    block = sim.next_block(int(round((seconds + start_s) * rate_hz)))
    keep = block.t_s >= start_s
    values = calibration.apply_reference(block.counts[keep])
    e = block.euler_rad[keep]
    name = f"{scenario.name} {rate_hz:g} Hz seed {seed}" + (f" from {start_s:g} s" if start_s else "")
    t = block.t_s[keep] - start_s
    return ReferenceTrial(name, rate_hz, t, values[:, :3], values[:, 3:], down_from_tilt(e[:, 0], e[:, 1]),
                          np.degrees(e[:, 2]), t >= SCORED_AFTER_S, max(0.0, scenario.still_start_s - start_s))


def railed_flip_trial(rate_hz: float, seed: int, gyro_range_dps: float = 500.0) -> ReferenceTrial:
    """Still 8 s, a 360° roll flip peaking at 900 °/s (the gyro clips at ``gyro_range_dps``), still 22 s.

    The clipped rate loses about a third of the flip: the estimate comes out
    of it far off and must re-level on the still board.
    """
    rng = np.random.default_rng(seed)
    n = int(30.0 * rate_hz)
    t = np.arange(n) / rate_hz
    flip_s, length_s = 8.0, 0.8
    phase = np.clip((t - flip_s) / length_s, 0.0, 1.0)
    inside = (t >= flip_s) & (t <= flip_s + length_s)
    droll = np.where(inside, 900.0 * _RAD * np.sin(np.pi * phase) ** 2, 0.0)   # ∫ = 360°
    roll = 2 * np.pi * (phase - np.sin(2 * np.pi * phase) / (2 * np.pi)) + 4.0 * _RAD
    roll = (roll + np.pi) % (2 * np.pi) - np.pi
    pitch = np.full(n, -6.0 * _RAD)
    zero = np.zeros(n)
    rates_dps = body_rates(roll, pitch, droll, zero, zero) / _RAD
    accel_g = specific_force_body(roll, pitch, zero, np.zeros((n, 3))) + rng.normal(0.0, 0.01, (n, 3))
    bias = rng.uniform(-1, 1, 3) * 2.0
    gyro_dps = np.clip(rates_dps + bias + rng.normal(0.0, 0.5, (n, 3)), -gyro_range_dps, gyro_range_dps)
    return ReferenceTrial(f"railed flip {rate_hz:g} Hz seed {seed}", rate_hz, t, accel_g, gyro_dps,
                          down_from_tilt(roll, pitch), zero.copy(), t >= SCORED_AFTER_S, flip_s)


def clipped_vibration_trial(rate_hz: float, seed: int, accel_range_g: float = 4.0) -> ReferenceTrial:
    """A slow hover wander under rotor vibration whose bursts clip the accelerometer at ± ``accel_range_g``.

    Clipping cuts one side of the vibration: the mean of what is left is a
    false tilt of several degrees unless railed samples are kept out.
    """
    rng = np.random.default_rng(seed)
    n = int(40.0 * rate_hz)
    t = np.arange(n) / rate_hz
    env, env_rate = fade_in(t, 3.0, 2.0)
    roll_t, pitch_t, yaw_t = _tones(rng, 5 * _RAD, 12), _tones(rng, 5 * _RAD, 12), _tones(rng, 15 * _RAD, 12)
    # hovering banked and nosed down (a steady wind), wandering about that
    roll, pitch = 12.0 * _RAD + env * roll_t.value(t), -8.0 * _RAD + env * pitch_t.value(t)
    droll = env_rate * roll_t.value(t) + env * roll_t.rate(t)
    dpitch = env_rate * pitch_t.value(t) + env * pitch_t.rate(t)
    dyaw = env * yaw_t.value(t)
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (dyaw[1:] + dyaw[:-1]) / rate_hz)])
    rates_dps = body_rates(roll, pitch, droll, dpitch, dyaw) / _RAD
    accel_g = specific_force_body(roll, pitch, yaw, np.zeros((n, 3)))
    # vibration bursts: 1.2 g always, up to 4.5 g in bursts of a few seconds (rotor loading)
    burst = np.clip(np.sin(2 * np.pi * 0.11 * t + rng.uniform(0, 2 * np.pi)), 0.0, 1.0) ** 2
    freq = 33.0 * rng.uniform(0.95, 1.05)
    amp = (1.2 + 3.3 * burst)[:, None] * np.array([1.0, 0.9, 1.0]) * _anti_alias(freq, rate_hz)
    accel_g += amp * np.sin(2 * np.pi * freq * t[:, None] + rng.uniform(0, 2 * np.pi, 3))
    accel_g = np.clip(accel_g + rng.normal(0.0, 0.01, (n, 3)), -accel_range_g, accel_range_g)
    bias = rng.uniform(-1, 1, 3) * 2.0
    gyro_dps = rates_dps + bias + rng.normal(0.0, 0.5, (n, 3))
    gyro_dps += 2.0 * np.sin(2 * np.pi * freq * t[:, None] + rng.uniform(0, 2 * np.pi, 3))
    return ReferenceTrial(f"clipped vibration {rate_hz:g} Hz seed {seed}", rate_hz, t, accel_g, gyro_dps,
                          down_from_tilt(roll, pitch), np.degrees(yaw), t >= SCORED_AFTER_S, 3.0)


def knocked_still_trial(knocks: list[tuple[float, float]], seconds: float, rate_hz: float = 510.0,
                        roll_deg: float = 20.0, pitch_deg: float = -10.0,
                        bias_dps: tuple[float, float, float] = (1.0, -1.5, 0.8), seed: int = 3) -> ReferenceTrial:
    """A still, tilted board whose gyro is hit by shocks: (start s, angle °) each a 400 °/s burst about (0.8, 0, 0.6).

    The board never moves, so each burst knocks the estimate that far off (within the gyro's
    range: nothing rails); only the accelerometer can bring it back.
    """
    n = int(seconds * rate_hz)
    t = np.arange(n) / rate_hz
    rng = np.random.default_rng(seed)
    roll, pitch = np.full(n, roll_deg * _RAD), np.full(n, pitch_deg * _RAD)
    zero = np.zeros(n)
    accel = specific_force_body(roll, pitch, zero, np.zeros((n, 3))) + rng.normal(0, 0.01, (n, 3))
    gyro = np.array(bias_dps) + rng.normal(0, 0.5, (n, 3))
    for start_s, angle_deg in knocks:
        burst = (t >= start_s) & (t < start_s + angle_deg / KNOCK_RATE_DPS)
        gyro[burst] += KNOCK_RATE_DPS * np.array([0.8, 0.0, 0.6])
    return ReferenceTrial(f"knocked {', '.join(f'{a:g}°' for _, a in knocks)}", rate_hz, t, accel, gyro,
                          down_from_tilt(roll, pitch), zero, t >= SCORED_AFTER_S, knocks[0][0] if knocks else seconds)


KNOCK_RATE_DPS = 400.0


SWING_ARM_M = 0.65              # shoulder to hand


def swinging_arm_trial(rate_hz: float, seed: int, seconds: float = 30.0) -> ReferenceTrial:
    """A board in a hand swung at the end of an arm by a runner: centripetal and impact acceleration of g's.

    Rigid-body kinematics, nothing from any estimator: the arm (:data:`SWING_ARM_M`) swings
    about the shoulder in a vertical plane, ±40–60° at 0.8–1.3 Hz, the plane turning slowly with
    the runner's heading; the board sits in the hand at a random mounting; footfalls at twice the
    swing rate jolt the shoulder up and down (zero-mean pulses, ~1.5 g peaks). Hanging still for
    3 s, the motion fading in over 2 s. Gyro bias within ±2 °/s, noise as the other simulations.
    """
    rng = np.random.default_rng(seed)
    n = int(round(seconds * rate_hz))
    t = np.arange(n) / rate_hz
    env, env_rate = fade_in(t, 3.0, 2.0)
    amp, freq = rng.uniform(40.0, 60.0) * _RAD, rng.uniform(0.8, 1.3)
    w, phase = 2 * np.pi * freq, rng.uniform(0, 2 * np.pi)
    # θ = env · A sin(w t + φ) and its exact rate
    s, c = amp * np.sin(w * t + phase), amp * w * np.cos(w * t + phase)
    theta = env * s
    dtheta = env_rate * s + env * c
    heading_rate = env * _tones(rng, 20.0 * _RAD, 8).value(t)
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (heading_rate[1:] + heading_rate[:-1]) / rate_hz)])
    mount = dcm_body_to_ned(*(np.full(1, a) for a in rng.uniform(-np.pi, np.pi, 3) * (1.0, 0.5, 1.0)))[0]
    arm = axis_rotations(1, theta)
    yaw_r = axis_rotations(2, heading)
    body_to_ned = yaw_r @ arm @ mount
    # the hand relative to the shoulder: (L sin θ, 0, L cos θ) in the swing plane, turned with the heading,
    # differentiated twice (centripetal, tangential, and the turn's Coriolis parts)
    L = SWING_ARM_M
    hand_ned = np.einsum("nij,nj->ni", yaw_r, np.stack([L * np.sin(theta), np.zeros(n), L * np.cos(theta)], axis=1))
    accel_ms2 = np.gradient(np.gradient(hand_ned, 1.0 / rate_hz, axis=0), 1.0 / rate_hz, axis=0)
    # footfalls: Gaussian pulses at twice the swing rate, their mean removed (the runner does not take off)
    step = np.exp(-0.5 * (((t * 2 * freq + rng.uniform()) % 1.0 - 0.5) / 0.04) ** 2)
    accel_ms2[:, 2] += env * 1.5 * G_MS2 * (step - step.mean()) / step.max()
    f_ned = accel_ms2 / G_MS2 - np.array([0.0, 0.0, 1.0])
    accel_g = np.einsum("nji,nj->ni", body_to_ned, f_ned) + rng.normal(0.0, 0.01, (n, 3))
    # body rates: the heading's turn seen through the arm and mount, plus the swing about the plane's y
    yaw_axis = np.einsum("nji,j->ni", arm @ mount, np.array([0.0, 0.0, 1.0])) * heading_rate[:, None]
    swing_axis = np.einsum("ji,j->i", mount, np.array([0.0, 1.0, 0.0]))[None, :] * dtheta[:, None]
    rates_dps = (yaw_axis + swing_axis) / _RAD
    gyro_dps = rates_dps + rng.uniform(-2.0, 2.0, 3) + rng.normal(0.0, 0.5, (n, 3))
    down = body_to_ned[:, 2, :]
    yaw = np.degrees(np.arctan2(body_to_ned[:, 1, 0], body_to_ned[:, 0, 0]))
    return ReferenceTrial(f"swinging arm {rate_hz:g} Hz seed {seed}", rate_hz, t, accel_g, gyro_dps, down, yaw,
                          t >= SCORED_AFTER_S, 3.0)
