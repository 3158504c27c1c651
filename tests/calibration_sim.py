"""Simulated calibration sessions with known constants, written as the files a user would record.

A 1-DOF rig with a potentiometer on one channel, still boards at each
g-select range, and a six-position tumble, all through the inverse of a
board calibration (12-bit counts) with the report's noise: an accelerometer
angle variance of 2.682 deg² on the rig (docs/conventions.md §6), about 0.03 g per
sample, which gives the report's 0.017–0.066 g RMS fit errors (docs/conventions.md §4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fusion.boards import AXES, CHANNELS, Board, Calibration, board_from_dict, read_board_data
from fusion.calibration import ACCEL_SENSITIVITY_V_PER_G, REPORT_POTENTIOMETER, PotentiometerFit
from fusion.frames import body_rates, specific_force_body

RATE_HZ = 510.0
ACCEL_NOISE_G = 0.03
GYRO_NOISE_DPS = 1.0
GYRO_BIAS_WALK_DPS_PER_SQRT_S = 0.02
POT_NOISE_V = 0.002
# The report's instrument calibration visited these marks (docs/calibration.md §3's example).
REPORT_MARKS_DEG = (-30.0, 0.0, 30.0, 60.0, 90.0, 120.0, 90.0, 60.0, 30.0)


@dataclass(frozen=True)
class SimRecording:
    t_s: np.ndarray      # N, s
    counts: np.ndarray   # N×6 ADC counts, board channel order
    angle_deg: np.ndarray  # N, the rig's true angle (zeros for still recordings)


def rig_motion(marks_deg: tuple[float, ...], rate_hz: float = RATE_HZ, dwell_s: float = 1.5,
               move_s: float = 1.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s, angle_deg, rate_dps): held at each mark, raised-cosine moves between them."""
    t_s = np.arange(int(len(marks_deg) * (dwell_s + move_s) * rate_hz)) / rate_hz
    angle = np.full(len(t_s), float(marks_deg[0]))
    rate = np.zeros(len(t_s))
    for i, (a, b) in enumerate(zip(marks_deg, marks_deg[1:], strict=False)):
        start = i * (dwell_s + move_s) + dwell_s
        moving = (t_s >= start) & (t_s < start + move_s)
        phase = (t_s[moving] - start) / move_s * math.pi
        angle[moving] = a + (b - a) * (1 - np.cos(phase)) / 2
        rate[moving] = (b - a) * math.pi / (2 * move_s) * np.sin(phase)
        angle[t_s >= start + move_s] = b
    return t_s, angle, rate


def rig_recording(calibration: Calibration, rotation_axis: str, reference_channel: str,
                  marks_deg: tuple[float, ...] = REPORT_MARKS_DEG,
                  pot: PotentiometerFit = REPORT_POTENTIOMETER, seed: int = 0) -> SimRecording:
    """The board on the rig turning about body ``x``, ``y`` or ``z``, the potentiometer on one channel.

    The rig angle is roll, pitch or yaw (docs/conventions.md §3 signs); the gyro bias walks.
    """
    rng = np.random.default_rng(seed)
    t_s, angle, rate = rig_motion(marks_deg)
    theta, theta_rate, zero = np.radians(angle), np.radians(rate), np.zeros(len(t_s))
    euler = {"x": (theta, zero, zero), "y": (zero, theta, zero), "z": (zero, zero, theta)}[rotation_axis]
    euler_rate = {"x": (theta_rate, zero, zero), "y": (zero, theta_rate, zero),
                  "z": (zero, zero, theta_rate)}[rotation_axis]
    accel_g = specific_force_body(*euler, np.zeros((len(t_s), 3)))
    rate_dps = np.degrees(body_rates(euler[0], euler[1], *euler_rate))
    counts = _sensor_counts(calibration, accel_g, rate_dps, rng)
    pot_volts = (angle - pot.offset_deg) / pot.deg_per_v + rng.normal(0.0, POT_NOISE_V, len(t_s))
    counts[:, CHANNELS.index(reference_channel)] = _to_counts(calibration, pot_volts)
    return SimRecording(t_s, counts, angle)


def still_recording(calibration: Calibration, accel_g: tuple[float, float, float], seconds: float = 4.0,
                    seed: int = 0) -> SimRecording:
    """The board held still with specific force ``accel_g`` (body g), gyro at its bias plus noise."""
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE_HZ)
    counts = _sensor_counts(calibration, np.tile(accel_g, (n, 1)), np.zeros((n, 3)), rng)
    return SimRecording(np.arange(n) / RATE_HZ, counts, np.zeros(n))


def six_pose_recordings(calibration: Calibration, seed: int = 0) -> list[SimRecording]:
    """One still recording per pose, each axis up and down, in a shuffled order."""
    poses = [tuple(float(sign * (axis == i)) for i in range(3)) for axis in range(3) for sign in (1, -1)]
    order = np.random.default_rng(seed).permutation(len(poses))
    return [still_recording(calibration, poses[i], seed=seed + 1 + int(i)) for i in order]


def common_bias_board(bias_v: tuple[float, float, float], sensitivity_scale: tuple[float, float, float],
                      template: str = "ts1") -> Board:
    """A board whose accelerometer has one bias per axis at every range, the sensitivity variation
    method's premise, and sensitivities ``scale`` times the datasheet's; the rest from ``template``."""
    data, path = read_board_data(template)
    data["accel"] = {
        rng: {a: {"bias_v": bias, "k_g_per_v": 1.0 / (v_per_g * scale)}
              for a, bias, scale in zip(AXES, bias_v, sensitivity_scale, strict=False)}
        for rng, v_per_g in ACCEL_SENSITIVITY_V_PER_G.items()
    }
    return board_from_dict(data, path)


def _sensor_counts(calibration: Calibration, accel_g: np.ndarray, rate_dps: np.ndarray,
                   rng: np.random.Generator) -> np.ndarray:
    n = len(accel_g)
    walk = np.cumsum(rng.normal(0.0, GYRO_BIAS_WALK_DPS_PER_SQRT_S / math.sqrt(RATE_HZ), (n, 3)), axis=0)
    return calibration.counts_from_body(accel_g + rng.normal(0.0, ACCEL_NOISE_G, (n, 3)),
                                        rate_dps + walk + rng.normal(0.0, GYRO_NOISE_DPS, (n, 3)))


def _to_counts(calibration: Calibration, volts: np.ndarray) -> np.ndarray:
    full_scale = (1 << calibration.board.adc_bits) - 1
    return np.clip(np.rint(volts / calibration.volts_per_count), 0, full_scale).astype(np.int64)
