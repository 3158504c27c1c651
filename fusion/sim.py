"""A simulated IMU on a helicopter: truth, sensor errors, and the ADC counts the board would read.

A flight starts still (on the pad, rotors turning) and fades its motion in.
Motion is a sum of sines per Euler angle (so rates are exact derivatives)
and yaw turns. Manoeuvre acceleration is what a helicopter does: thrust
along body −z, so horizontal acceleration comes from tilting the thrust and
the accelerometer sees only part of the tilt; collective adds vertical
acceleration. Then rotor and tail vibration, gyro bias with a random walk,
white noise, the inverse of a board calibration and 12-bit quantisation.
The bytes the board would send are :func:`gateway.links.sim.encode_block`'s job.
Generated in blocks so a one-hour flight streams; the same seed always
gives the same flight. The evaluation's trials built on it are :mod:`fusion.trials`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from fusion.boards import STANDARD_GRAVITY_MS2, Calibration
from fusion.frames import RAD_PER_DEG as _RAD
from fusion.frames import body_rates, dcm_body_to_ned, specific_force_body

G_MS2 = STANDARD_GRAVITY_MS2


@dataclass(frozen=True)
class Scenario:
    """What the simulated flight does; every amplitude with its unit."""

    name: str
    roll_amp_deg: float = 10.0
    pitch_amp_deg: float = 8.0
    motion_freqs_hz: tuple[float, ...] = (0.05, 0.13, 0.31)
    yaw_rate_amp_dps: float = 20.0
    yaw_freq_hz: float = 0.02
    # peak manoeuvre acceleration, g, on each NED axis: vertical from collective; horizontal
    # partly from tilted thrust (the accelerometer cannot see it), partly from drag, gusts and
    # rotor flapping with no tilt (the accelerometer takes it for tilt)
    manoeuvre_amp_g: float = 0.05
    manoeuvre_freqs_hz: tuple[float, ...] = (0.07, 0.21)
    # share of the horizontal manoeuvre acceleration that comes from tilting the thrust
    coordinated_share: float = 0.5
    # (frequency Hz, amplitude g) of sinusoidal vibration on each accelerometer axis
    vibration_g: tuple[tuple[float, float], ...] = ((40.0, 0.2), (200.0, 0.1))
    vibration_gyro_dps: float = 1.0
    gyro_bias_dps: float = 3.0
    gyro_bias_walk_dps_per_sqrt_s: float = 0.02
    accel_noise_g: float = 0.01
    gyro_noise_dps: float = 0.5
    # on the pad before the motion starts (vibration and sensor errors already on), s
    still_start_s: float = 3.0
    # the motion fades in over this long after the still start, s
    motion_ramp_s: float = 2.0


# rotor ~40 Hz and tail rotor ~200 Hz, at the amplitudes a scale helicopter's airframe sees
_ROTOR_VIBRATION_G = ((40.0, 0.5), (200.0, 0.3))

SCENARIOS: dict[str, Scenario] = {
    s.name: s for s in (
        Scenario("flight"),
        Scenario("still", roll_amp_deg=0.0, pitch_amp_deg=0.0, yaw_rate_amp_dps=0.0,
                 manoeuvre_amp_g=0.0, vibration_g=(), vibration_gyro_dps=0.0),
        # the report's 1-DOF rig (docs/calibration.md §3): a swinging arm, light vibration, gravity only
        Scenario("bench", roll_amp_deg=25.0, pitch_amp_deg=2.0, motion_freqs_hz=(0.1, 0.23, 0.41),
                 yaw_rate_amp_dps=0.0, manoeuvre_amp_g=0.0, vibration_g=((40.0, 0.02),),
                 vibration_gyro_dps=0.2),
        Scenario("hover", roll_amp_deg=5.0, pitch_amp_deg=5.0, manoeuvre_amp_g=0.1,
                 vibration_g=_ROTOR_VIBRATION_G),
        Scenario("aggressive", roll_amp_deg=30.0, pitch_amp_deg=20.0, motion_freqs_hz=(0.1, 0.3, 0.7),
                 yaw_rate_amp_dps=60.0, yaw_freq_hz=0.05, manoeuvre_amp_g=0.3,
                 vibration_g=_ROTOR_VIBRATION_G),
    )
}


class SimBlock(NamedTuple):
    """Consecutive samples of a simulated flight (N rows)."""

    t_s: np.ndarray            # N, IMU clock
    euler_rad: np.ndarray      # N×3 true roll, pitch, yaw
    body_rate_rads: np.ndarray  # N×3 true body rates
    gyro_bias_dps: np.ndarray  # N×3 true gyro bias (body axes)
    counts: np.ndarray         # N×6 what the ADCs read
    counters: np.ndarray       # N frame counters (mod 256)


@dataclass
class Sines:
    """Σ aᵢ sin(2π fᵢ t + φᵢ) with its derivative."""

    amps: np.ndarray
    freqs: np.ndarray
    phases: np.ndarray

    def value(self, t: np.ndarray) -> np.ndarray:
        return (self.amps * np.sin(2 * np.pi * self.freqs * t[:, None] + self.phases)).sum(axis=1)

    def rate(self, t: np.ndarray) -> np.ndarray:
        w = 2 * np.pi * self.freqs
        return (self.amps * w * np.cos(w * t[:, None] + self.phases)).sum(axis=1)

    def second_derivative(self, t: np.ndarray) -> np.ndarray:
        w = 2 * np.pi * self.freqs
        return -(self.amps * w * w * np.sin(w * t[:, None] + self.phases)).sum(axis=1)


def _sines(rng: np.random.Generator, amp: float, freqs: tuple[float, ...]) -> Sines:
    f = np.array(freqs, dtype=float) * rng.uniform(0.8, 1.25, len(freqs))
    # split the amplitude so the peak stays near ``amp``
    a = np.full(len(freqs), amp / max(len(freqs), 1))
    return Sines(a, f, rng.uniform(0, 2 * np.pi, len(freqs)))


def fade_in(t_s: np.ndarray, start_s: float, ramp_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Smooth-step envelope 0 → 1 from ``start_s`` over ``ramp_s``, and its time derivative (1/s)."""
    if ramp_s <= 0:
        return (t_s >= start_s).astype(float), np.zeros(len(t_s))
    x = np.clip((t_s - start_s) / ramp_s, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x) / ramp_s


@dataclass
class FlightSimulator:
    """Generates a flight block by block; keeps its truth."""

    scenario: Scenario
    calibration: Calibration
    rate_hz: float = 510.0
    seed: int = 0
    _index: int = field(default=0, init=False)
    _yaw_rad: float = field(default=0.0, init=False)
    _yaw_rate_rads: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        s, rng = self.scenario, np.random.default_rng(self.seed)
        self._rng = rng
        self._roll = _sines(rng, s.roll_amp_deg * _RAD, s.motion_freqs_hz)
        self._pitch = _sines(rng, s.pitch_amp_deg * _RAD, s.motion_freqs_hz)
        self._yaw_rate = Sines(np.array([s.yaw_rate_amp_dps * _RAD]), np.array([s.yaw_freq_hz]),
                                rng.uniform(0, 2 * np.pi, 1))
        uncoordinated_g = (1.0 - s.coordinated_share) * s.manoeuvre_amp_g
        self._accel = [_sines(rng, amp, s.manoeuvre_freqs_hz) for amp in
                       (uncoordinated_g, uncoordinated_g, s.manoeuvre_amp_g)]
        # the part of the thrust's horizontal component that accelerates the airframe (the rest
        # is balanced by drag and wind), so its peak is the coordinated share of manoeuvre_amp_g
        peak_tilt_rad = max(s.roll_amp_deg, s.pitch_amp_deg) * _RAD
        coordinated_g = s.coordinated_share * s.manoeuvre_amp_g
        self._thrust_share = min(1.0, coordinated_g / math.tan(peak_tilt_rad)) if peak_tilt_rad else 0.0
        n_vib = max(len(s.vibration_g), 1)
        self._vib_phase = rng.uniform(0, 2 * np.pi, (3, n_vib))
        self._vib_freq_scale = rng.uniform(0.95, 1.05, n_vib)
        self._bias_dps = rng.uniform(-1, 1, 3) * s.gyro_bias_dps

    def _yaw(self, yaw_rate_rads: np.ndarray) -> np.ndarray:
        """Yaw (rad) integrated from its rate by the trapezoid rule, carried across blocks."""
        steps = np.concatenate([[self._yaw_rate_rads], yaw_rate_rads])
        yaw = self._yaw_rad + np.cumsum(0.5 * (steps[1:] + steps[:-1]) / self.rate_hz)
        if self._index == 0:
            yaw -= yaw[0]
        self._yaw_rad, self._yaw_rate_rads = float(yaw[-1]), float(yaw_rate_rads[-1])
        return yaw

    def _manoeuvre_ned_g(self, roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray,
                         envelope: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Acceleration in NED (N×3, g) of a helicopter whose thrust points along body −z."""
        thrust_dir = -dcm_body_to_ned(roll, pitch, yaw)[:, :, 2]
        accel = envelope[:, None] * np.stack([a.value(t) for a in self._accel], axis=1)
        # thrust that holds height has magnitude 1/(cosφ cosθ) g
        accel[:, :2] += self._thrust_share * thrust_dir[:, :2] / np.maximum(-thrust_dir[:, 2:], 0.1)
        return accel

    def next_block(self, n: int) -> SimBlock:
        s, rng = self.scenario, self._rng
        idx = np.arange(self._index, self._index + n)
        t = idx / self.rate_hz
        env, env_rate = fade_in(t, s.still_start_s, s.motion_ramp_s)
        roll_s, pitch_s = self._roll.value(t), self._pitch.value(t)
        roll, pitch = env * roll_s, env * pitch_s
        droll = env_rate * roll_s + env * self._roll.rate(t)
        dpitch = env_rate * pitch_s + env * self._pitch.rate(t)
        dyaw = env * self._yaw_rate.value(t)
        yaw = self._yaw(dyaw)
        self._index += n
        rates = body_rates(roll, pitch, droll, dpitch, dyaw)
        accel_g = specific_force_body(roll, pitch, yaw, self._manoeuvre_ned_g(roll, pitch, yaw, env, t))
        vib_freqs = [freq * k for (freq, _), k in zip(s.vibration_g, self._vib_freq_scale, strict=False)]
        for j, ((_, amp), freq) in enumerate(zip(s.vibration_g, vib_freqs, strict=True)):
            accel_g += amp * np.sin(2 * np.pi * freq * t[:, None] + self._vib_phase[:, j])
        accel_g += rng.normal(0.0, s.accel_noise_g, (n, 3)) if s.accel_noise_g else 0.0

        walk = rng.normal(0.0, s.gyro_bias_walk_dps_per_sqrt_s / math.sqrt(self.rate_hz), (n, 3))
        bias = self._bias_dps + np.cumsum(walk, axis=0)
        self._bias_dps = bias[-1].copy()
        gyro_dps = rates / _RAD + bias
        if s.vibration_gyro_dps and s.vibration_g:
            gyro_dps += s.vibration_gyro_dps * np.sin(2 * np.pi * vib_freqs[0] * t[:, None]
                                                      + self._vib_phase[:, 0])
        gyro_dps += rng.normal(0.0, s.gyro_noise_dps, (n, 3)) if s.gyro_noise_dps else 0.0
        counts = self.calibration.counts_from_body(accel_g, gyro_dps)
        return SimBlock(t, np.stack([roll, pitch, yaw], axis=1), rates, bias, counts, idx % 256)
