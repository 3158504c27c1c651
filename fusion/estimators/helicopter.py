"""The default estimator: a quaternion filter whose tilt correction is a Kalman filter built for helicopter flight.

Why it looks like this: in flight the accelerometer's
tilt is corrupted by manoeuvre acceleration at 0.05–0.3 Hz, and the gyro bias
walks. A first-order crossover (Madgwick, Mahony, a PI complementary filter)
cannot separate the two; a filter that models both can.

- The attitude is a quaternion (body FRD → NED) integrated from the
  bias-corrected gyro (trapezoid between samples): nothing is singular at
  ±90° pitch.
- The accelerometer is rotated into NED with the current attitude and
  low-passed *there* (below the rotor vibration): gravity is constant in
  NED, so the low-pass does not lag the body's rotation.
- A helicopter accelerates by tilting its thrust, so the accelerometer sees
  only part of its tilt. One Kalman filter (numpy, ``kalman_rate_hz`` times
  a second; the per-sample path stays scalar) models all of it. States: the
  tilt error about NED x and y, the body gyro-bias error (random walk
  ``bias_walk_dps2_per_s``; gyro white noise ``gyro_noise_dps``), the share of
  the estimate's thrust tilt (tan) that accelerates the airframe (a slow
  random walk), and per NED horizontal axis the rest of the manoeuvre
  acceleration: a first-order Gauss-Markov gust (``gust_time_s``) plus eight
  lightly damped resonators spread over the manoeuvre band
  (``manoeuvre_low_hz`` – ``manoeuvre_high_hz``). The manoeuvres are
  narrowband with no DC and the bias error is slow, so the filter trusts the
  accelerometer only below and between them — not a first-order crossover.
  The measurement is the low-passed horizontal NED specific force.
- The disturbance's process noise scales with its measured level squared:
  the RMS of what the share does not explain (rising within
  ``level_attack_s``, falling over ``level_window_s``), and at least
  ``level_vibration`` × the RMS rotor vibration: turning rotors mean flight,
  whose manoeuvres begin before the level can be measured. On a still or
  gently moved bench the accelerometer is trusted, in hard manoeuvres much
  less.
- Tilt corrections are small rotations in NED, so yaw is never touched; the
  bias error is a body-axis state, so it is learnt through yaw turns and tilts
  (all three axes, once the body has tilted and turned).
- The first ``initial_average_s`` level the board from the mean
  accelerometer, with the mean gyro as a provisional bias; until the first
  bias capture a fast proportional correction levels it. Whenever the board
  is still for ``bias_still_s`` the bias of all three axes becomes the mean
  gyro of the whole still period, less its last ``still_guard_s`` (where a
  motion may already have begun); the log says so once per still period.
  The first capture also re-levels from the mean accelerometer.

Scalar math per sample (per-sample numpy calls cost ~1 µs each); numpy only
in the Kalman step, scipy only when the model is built (configure).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.linalg import expm

from fusion.estimators.base import Attitude, Settings, setting
from fusion.frames import DEG_PER_RAD as _DEG
from fusion.frames import RAD_PER_DEG as _RAD
from fusion.quaternions import quaternion_attitude, quaternion_yaw, tilt_quaternion

log = logging.getLogger("imu-gateway")

_SQRT2 = math.sqrt(2.0)
_RESONATORS = 8


@dataclass(frozen=True)
class HelicopterSettings(Settings):
    accel_lowpass_hz: float = setting(
        3.0, "Hz", 0.1, 100.0, "corner of the 2nd-order low-pass on the NED specific force (below the rotors)")
    kalman_rate_hz: float = setting(
        30.0, "Hz", 1.0, 200.0, "how often the tilt Kalman filter predicts and corrects")
    gyro_noise_dps: float = setting(
        0.6, "deg/s", 1e-3, 100.0, "white gyro noise per sample, quantisation included")
    bias_walk_dps2_per_s: float = setting(
        4e-4, "(deg/s)²/s", 1e-9, 1.0, "growth of the gyro-bias variance (random walk)")
    bias_initial_dps: float = setting(
        0.02, "deg/s", 1e-4, 100.0, "uncertainty of each gyro bias when the Kalman filter starts")
    tilt_initial_deg: float = setting(
        0.2, "deg", 1e-3, 90.0, "uncertainty of the tilt when the Kalman filter starts")
    accel_noise_g: float = setting(
        0.003, "g", 1e-5, 1.0, "noise left on the low-passed horizontal specific force")
    gust_time_s: float = setting(
        0.25, "s", 0.01, 100.0, "correlation time of the broadband part of the disturbance")
    gust_share: float = setting(
        0.25, "1", 0.0, 10.0, "RMS of the broadband part per g of measured disturbance level")
    manoeuvre_low_hz: float = setting(
        0.06, "Hz", 0.001, 10.0, "lowest of the eight resonators that model manoeuvres")
    manoeuvre_high_hz: float = setting(
        0.25, "Hz", 0.001, 10.0, "highest of the eight resonators (geometric spacing between)")
    manoeuvre_damping: float = setting(
        0.03, "1", 0.001, 2.0, "damping ratio of each resonator (smaller: narrower band)")
    manoeuvre_share: float = setting(
        0.2, "1", 0.0, 10.0, "RMS of each resonator per g of measured disturbance level")
    level_window_s: float = setting(
        10.0, "s", 0.1, 1000.0, "averaging time of the disturbance level while it falls")
    level_attack_s: float = setting(
        0.3, "s", 0.01, 1000.0, "averaging time of the disturbance level while it rises (manoeuvres begin at once)")
    level_vibration: float = setting(
        0.09, "1", 0.0, 10.0, "least disturbance level per g of RMS vibration (rotors turning: expect manoeuvres)")
    vibration_window_s: float = setting(
        1.0, "s", 0.01, 100.0, "averaging time of the vibration energy above the low-pass")
    share_var_per_s: float = setting(
        1e-6, "1/s", 0.0, 1.0, "growth of the thrust-tilt share's variance (random walk)")
    share_max: float = setting(
        0.9, "1", 0.0, 0.95, "largest thrust-tilt share (the accelerometer still sees 1 − this of a tilt)")
    initial_average_s: float = setting(
        0.5, "s", 0.0, 60.0, "the first attitude is the tilt of the mean accelerometer over this long (board still)")
    startup_gain_per_s: float = setting(
        5.0, "1/s", 0.0, 100.0, "tilt correction rate until the first gyro-bias capture (fast levelling)")
    startup_max_s: float = setting(
        10.0, "s", 0.0, 3600.0, "the fast start ends after this long even without a still period")
    bias_still_s: float = setting(
        2.0, "s", 0.1, 3600.0, "how long the board must be still for the gyro bias to be captured")
    still_rate_dps: float = setting(
        0.3, "deg/s", 0.01, 100.0, "largest departure of the filtered gyro from its mean that still counts as still")
    still_max_rate_dps: float = setting(
        10.0, "deg/s", 0.1, 500.0, "largest bias-corrected filtered rate that still counts as still")
    still_accel_g: float = setting(
        0.05, "g", 1e-3, 1.0, "largest deviation of the filtered |a| from 1 g that still counts as still")
    still_guard_s: float = setting(
        0.5, "s", 0.0, 60.0, "samples join the bias mean only after the board stayed still this much longer")
    still_lowpass_hz: float = setting(
        1.0, "Hz", 0.01, 100.0, "corner of the 1st-order low-pass on the gyro for still detection")


def _butterworth_lowpass(corner_hz: float, dt_s: float) -> tuple[float, float, float]:
    """(b0, a1, a2) of a 2nd-order Butterworth low-pass by the bilinear transform (b1 = 2 b0, b2 = b0)."""
    k = math.tan(math.pi * min(corner_hz * dt_s, 0.45))
    norm = 1.0 / (1.0 + _SQRT2 * k + k * k)
    return k * k * norm, 2.0 * (k * k - 1.0) * norm, (1.0 - _SQRT2 * k + k * k) * norm


class TiltKalman:
    """The error-state Kalman filter that corrects tilt and bias, ``kalman_rate_hz`` times a second (numpy).

    States: tilt error about NED x and y (rad), body gyro-bias error (rad/s),
    then per NED horizontal axis the disturbance (gust, then position and rate
    of each resonator, g), and the thrust-tilt share. The measurement is the
    low-passed horizontal NED specific force (g): disturbance + share × thrust
    tilt + what the accelerometer sees of the tilt error. The disturbance's
    process noise scales with the measured level squared.
    """

    def __init__(self, s: HelicopterSettings, sample_dt_s: float) -> None:
        self.period_s = 1.0 / s.kalman_rate_hz
        m = 1 + 2 * _RESONATORS
        ratio = (s.manoeuvre_high_hz / s.manoeuvre_low_hz) ** (1.0 / (_RESONATORS - 1))
        cont_f = np.zeros((m, m))
        cont_q = np.zeros((m, m))  # at a level of 1 g
        cont_f[0, 0] = -1.0 / s.gust_time_s
        cont_q[0, 0] = 2.0 * s.gust_share ** 2 / s.gust_time_s
        for i in range(_RESONATORS):
            w0, j = 2.0 * math.pi * s.manoeuvre_low_hz * ratio ** i, 1 + 2 * i
            cont_f[j, j + 1] = 1.0
            cont_f[j + 1, j] = -w0 * w0
            cont_f[j + 1, j + 1] = -2.0 * s.manoeuvre_damping * w0
            # position variance manoeuvre_share² at a level of 1 g
            cont_q[j + 1, j + 1] = 4.0 * s.manoeuvre_damping * w0 ** 3 * s.manoeuvre_share ** 2
        phi_d, q_d = _discretise(cont_f, cont_q, self.period_s)
        self.n = n = 5 + 2 * m + 1
        self.phi = np.eye(n)
        self.phi[5:5 + m, 5:5 + m] = phi_d
        self.phi[5 + m:5 + 2 * m, 5 + m:5 + 2 * m] = phi_d
        self.q_unit = np.zeros((n, n))
        self.q_unit[5:5 + m, 5:5 + m] = q_d
        self.q_unit[5 + m:5 + 2 * m, 5 + m:5 + 2 * m] = q_d
        t = self.period_s
        q_angle = (s.gyro_noise_dps * _RAD) ** 2 * sample_dt_s
        self.q_bias = s.bias_walk_dps2_per_s * _RAD * _RAD
        self.q_fixed = np.zeros((n, n))
        self.q_fixed[0, 0] = self.q_fixed[1, 1] = q_angle * t + self.q_bias * t ** 3 / 3.0
        self.q_fixed[2:5, 2:5] = np.eye(3) * self.q_bias * t
        self.q_fixed[-1, -1] = s.share_var_per_s * t
        self.c = np.zeros(m)
        self.c[0] = 1.0
        self.c[1::2] = 1.0
        self.r = s.accel_noise_g ** 2
        self.m = m

    def initial_covariance(self, s: HelicopterSettings) -> np.ndarray:
        p = np.zeros((self.n, self.n))
        p[0, 0] = p[1, 1] = (s.tilt_initial_deg * _RAD) ** 2
        p[2:5, 2:5] = np.eye(3) * (s.bias_initial_dps * _RAD) ** 2
        p[-1, -1] = s.share_max ** 2
        return p


def _discretise(cont_f: np.ndarray, cont_q: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Van Loan: the transition matrix and process covariance over one period."""
    n = len(cont_f)
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = -cont_f
    block[:n, n:] = cont_q
    block[n:, n:] = cont_f.T
    e = expm(block * period_s)
    phi = e[n:, n:].T
    return phi, phi @ e[:n, n:]


class Helicopter:
    """Roll, pitch and yaw of a helicopter from a 6-channel IMU; rates are the bias-corrected gyro."""

    name = "helicopter"

    def __init__(self, settings: HelicopterSettings | None = None) -> None:
        self.settings = settings or HelicopterSettings()
        self.q: tuple[float, float, float, float] | None = None
        self.gyro_bias_dps = [0.0, 0.0, 0.0]
        self.bias_captured = False
        self.thrust_share = 0.0
        self.level_g = 0.0
        self._filter: TiltKalman | None = None
        self._p: np.ndarray | None = None
        self._t_s = 0.0
        self._dt_s = 0.0
        self._accel_lp: list[float] = []  # states z1, z2 of the N, E, D low-passes
        self._rate_rads = (0.0, 0.0, 0.0)
        self._vibration_g2 = 0.0
        self._x = np.zeros(5 + 2 * (1 + 2 * _RESONATORS) + 1)
        self._since_kalman_s = 0.0
        self._gyro_lp = [0.0, 0.0, 0.0]
        self._still_anchor = [0.0, 0.0, 0.0]
        # accel x y z (g), gyro x y z (°/s), samples: of the still period, less its last
        # still_guard_s (pending, then the block filling now), so the start of a motion is never in it
        self._still_sums = [0.0] * 7
        self._pending_sums = [0.0] * 7
        self._block_sums = [0.0] * 7
        self._block_s = 0.0
        self._still_s = 0.0
        self._still_samples = 0
        self._still_announced = False

    def configure(self, settings: HelicopterSettings) -> None:
        """New tuning from the next sample on; attitude, bias and filter states carry on."""
        self.settings = settings
        self._dt_s = 0.0
        self._filter = None

    def _coefficients(self, dt_s: float) -> None:
        s = self.settings
        self._dt_s = dt_s
        self._lp = _butterworth_lowpass(s.accel_lowpass_hz, dt_s)
        self._vib_c = dt_s / (s.vibration_window_s + dt_s)
        self._still_c = 1.0 - math.exp(-2.0 * math.pi * s.still_lowpass_hz * dt_s)
        if self._filter is None:
            # built once per configuration, for the nominal sample period (a lost frame does not rebuild it)
            self._filter = TiltKalman(s, dt_s)
        period = 1.0 / s.kalman_rate_hz
        self._level_c = period / (s.level_window_s + period)
        self._level_attack_c = period / (s.level_attack_s + period)

    def _initialise(self, sample: Sequence[float], dt_s: float) -> Attitude:
        """Level from the mean accelerometer so far: one vibrating sample can be tens of degrees off.

        These samples open the first still period, so they count towards the bias capture too.
        """
        self._accumulate_still(sample, dt_s)
        sums = [a + b + c for a, b, c in zip(self._still_sums, self._pending_sums, self._block_sums, strict=False)]
        n = sums[6]
        ax, ay, az = sums[0] / n, sums[1] / n, sums[2] / n
        self.q = tilt_quaternion(ax, ay, az)
        self._coefficients(dt_s)
        # the low-pass starts in its steady state for this specific force (straight up in NED)
        b0, _, a2 = self._lp
        f = -math.sqrt(ax * ax + ay * ay + az * az)
        self._accel_lp = [0.0, 0.0, 0.0, 0.0, (1.0 - b0) * f, (b0 - a2) * f]
        # the mean gyro is the provisional bias until a full still period captures it
        self.gyro_bias_dps = [sums[3] / n, sums[4] / n, sums[5] / n]
        self._gyro_lp = self.gyro_bias_dps[:]
        self._still_anchor = self.gyro_bias_dps[:]
        bias = self.gyro_bias_dps
        self._rate_rads = ((sample[3] - bias[0]) * _RAD, (sample[4] - bias[1]) * _RAD, (sample[5] - bias[2]) * _RAD)
        self._t_s += dt_s
        return quaternion_attitude(*self.q, *self._rate_rads)

    def _accumulate_still(self, sample: Sequence[float], dt_s: float) -> None:
        block = self._block_sums
        for i in range(6):
            block[i] += sample[i]
        block[6] += 1.0
        self._block_s += dt_s
        self._still_s += dt_s
        if self._block_s >= self.settings.still_guard_s:
            self._still_sums = [a + b for a, b in zip(self._still_sums, self._pending_sums, strict=False)]
            self._pending_sums, self._block_sums, self._block_s = block, [0.0] * 7, 0.0

    def _still(self, sample: Sequence[float], accel_mag_g: float, dt_s: float) -> None:
        """Track stillness; after ``bias_still_s`` of it the bias is the mean gyro of the whole still period."""
        s = self.settings
        c, lp, anchor, bias = self._still_c, self._gyro_lp, self._still_anchor, self.gyro_bias_dps
        # the anchor is the mean filtered gyro of the still period so far: a steady reference
        k = 1.0 / (self._still_samples + 1.0)
        lp0 = lp[0] + c * (sample[3] - lp[0])
        lp1 = lp[1] + c * (sample[4] - lp[1])
        lp2 = lp[2] + c * (sample[5] - lp[2])
        lp[0], lp[1], lp[2] = lp0, lp1, lp2
        a0 = anchor[0] + k * (lp0 - anchor[0])
        a1 = anchor[1] + k * (lp1 - anchor[1])
        a2 = anchor[2] + k * (lp2 - anchor[2])
        anchor[0], anchor[1], anchor[2] = a0, a1, a2
        drift, rate = s.still_rate_dps, s.still_max_rate_dps
        still = (abs(accel_mag_g - 1.0) < s.still_accel_g
                 and -drift < lp0 - a0 < drift and -drift < lp1 - a1 < drift and -drift < lp2 - a2 < drift
                 and -rate < lp0 - bias[0] < rate and -rate < lp1 - bias[1] < rate and -rate < lp2 - bias[2] < rate)
        if not still:
            self._still_anchor = lp[:]
            self._still_samples = 0
            self._still_sums = [0.0] * 7
            self._pending_sums = [0.0] * 7
            self._block_sums = [0.0] * 7
            self._block_s = 0.0
            self._still_s = 0.0
            self._still_announced = False
            return
        self._still_samples += 1
        self._accumulate_still(sample, dt_s)
        sums = self._still_sums
        n = sums[6]
        if self._still_s < s.bias_still_s or not n:
            return
        self.gyro_bias_dps = [sums[3] / n, sums[4] / n, sums[5] / n]
        if self._p is not None:
            # the captured bias is as good as at the start: so is its uncertainty
            self._p[2:5, :] = 0.0
            self._p[:, 2:5] = 0.0
            self._p[2:5, 2:5] = np.eye(3) * (s.bias_initial_dps * _RAD) ** 2
        if not self.bias_captured and self.q is not None:
            # the first still window also levels the attitude, keeping yaw
            self.q = tilt_quaternion(sums[0] / n, sums[1] / n, sums[2] / n, quaternion_yaw(*self.q))
            self.bias_captured = True
        if not self._still_announced:
            log.info("gyro bias captured after %.1f s still: %.2f %.2f %.2f deg/s",
                     self._still_s, *self.gyro_bias_dps)
            self._still_announced = True

    def _kalman(self, lx: float, ly: float, lz: float, rows: tuple[float, ...]) -> None:
        """One predict and correct from the low-passed NED specific force (g); tilt and bias errors reset."""
        s, kf = self.settings, self._filter
        assert kf is not None, "_coefficients builds the filter before the first update"
        m = kf.m
        r00, r01, r02, r10, r11, r12, r22 = rows
        if self._p is None:
            self._p = kf.initial_covariance(s)
        # thrust tilt of the estimate (tan, per NED axis)
        c = max(0.1, r22)
        tn, te = -r02 / c, -r12 / c
        share = self.thrust_share
        # the disturbance level: RMS of what the share does not explain, rising fast, falling slowly
        rn, re = lx - share * tn, ly - share * te
        y_sq = 0.5 * (rn * rn + re * re)
        level_sq = self.level_g * self.level_g
        level_sq += (self._level_attack_c if y_sq > level_sq else self._level_c) * (y_sq - level_sq)
        self.level_g = math.sqrt(level_sq)
        floor_sq = s.level_vibration * s.level_vibration * self._vibration_g2
        level_sq = max(level_sq, floor_sq)

        phi = kf.phi.copy()
        t = kf.period_s
        body_rows = np.array([[r00, r01, r02], [r10, r11, r12]])
        phi[0:2, 2:5] = -t * body_rows
        q = kf.q_fixed + kf.q_unit * level_sq
        q[0:2, 2:5] = -0.5 * t * t * kf.q_bias * body_rows
        q[2:5, 0:2] = q[0:2, 2:5].T
        x = self._x
        x[5:] = phi[5:, 5:] @ x[5:]
        p = phi @ self._p @ phi.T + q

        h = np.zeros((2, kf.n))
        seen = lz + share
        h[0, 1], h[1, 0] = -seen, seen
        h[0, 5:5 + m] = kf.c
        h[1, 5 + m:5 + 2 * m] = kf.c
        h[0, -1], h[1, -1] = tn, te
        predicted = h[:, 5:] @ x[5:]
        innovation = np.array([lx, ly]) - predicted
        ph = p @ h.T
        k = ph @ np.linalg.inv(h @ ph + kf.r * np.eye(2))
        x += k @ innovation
        p -= k @ ph.T
        self._p = 0.5 * (p + p.T)

        ex, ey, bx, by, bz = x[:5].tolist()
        x[:5] = 0.0
        share = float(x[-1])
        share = min(max(share, 0.0), s.share_max)
        x[-1] = self.thrust_share = share
        bias = self.gyro_bias_dps
        bias[0] += bx * _DEG
        bias[1] += by * _DEG
        bias[2] += bz * _DEG
        self._correct(0.5 * ex, 0.5 * ey)

    def _correct(self, hx: float, hy: float) -> None:
        """Rotate the attitude by the small NED rotation (2 hx, 2 hy, 0): yaw is never touched."""
        assert self.q is not None, "corrections follow the initial levelling"
        w, x, y, z = self.q
        self.q = (w - hx * x - hy * y, x + hx * w + hy * z, y - hx * z + hy * w, z + hx * y - hy * x)

    def update(self, sample: Sequence[float], dt_s: float, railed: int = 0) -> Attitude:
        if self._t_s < self.settings.initial_average_s or self.q is None:
            return self._initialise(sample, dt_s)
        ax, ay, az, wx, wy, wz = sample
        if abs(dt_s - self._dt_s) > 0.01 * self._dt_s:
            # a lost frame, or a new configuration; the live clock's slow rate tracking is not
            self._coefficients(dt_s)
        s = self.settings
        w, x, y, z = self.q
        # body → NED rotation matrix of the current estimate
        xx, yy, zz = x * x, y * y, z * z
        xy, xz, yz, wx_, wy_, wz_ = x * y, x * z, y * z, w * x, w * y, w * z
        r00, r01, r02 = 1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz_), 2.0 * (xz + wy_)
        r10, r11, r12 = 2.0 * (xy + wz_), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx_)
        r20, r21, r22 = 2.0 * (xz - wy_), 2.0 * (yz + wx_), 1.0 - 2.0 * (xx + yy)
        fn_x = r00 * ax + r01 * ay + r02 * az
        fn_y = r10 * ax + r11 * ay + r12 * az
        fn_z = r20 * ax + r21 * ay + r22 * az

        # 2nd-order low-pass in NED (transposed direct form II)
        b0, a1, a2 = self._lp
        lp = self._accel_lp
        lx = b0 * fn_x + lp[0]
        lp[0] = 2.0 * b0 * fn_x - a1 * lx + lp[1]
        lp[1] = b0 * fn_x - a2 * lx
        ly = b0 * fn_y + lp[2]
        lp[2] = 2.0 * b0 * fn_y - a1 * ly + lp[3]
        lp[3] = b0 * fn_y - a2 * ly
        lz = b0 * fn_z + lp[4]
        lp[4] = 2.0 * b0 * fn_z - a1 * lz + lp[5]
        lp[5] = b0 * fn_z - a2 * lz
        mag = math.sqrt(lx * lx + ly * ly + lz * lz)
        hx, hy, hz = fn_x - lx, fn_y - ly, fn_z - lz
        self._vibration_g2 += self._vib_c * (hx * hx + hy * hy + hz * hz - self._vibration_g2)

        self._t_s += dt_s
        if not self.bias_captured and self._t_s < s.startup_max_s:
            # fast start: straight onto the low-passed specific force, bias left to the still capture
            k = 0.5 * s.startup_gain_per_s * dt_s / mag
            self._correct(-k * ly, k * lx)
        else:
            self._since_kalman_s += dt_s
            if self._since_kalman_s * s.kalman_rate_hz >= 1.0:
                self._since_kalman_s -= 1.0 / s.kalman_rate_hz
                self._kalman(lx, ly, lz, (r00, r01, r02, r10, r11, r12, r22))
        bias = self.gyro_bias_dps

        # integrate the bias-corrected body rates from the previous sample to this one (trapezoid),
        # so the attitude published is this sample's, not half a period ahead of it
        p0, q0, r0 = self._rate_rads
        p, q, r = (wx - bias[0]) * _RAD, (wy - bias[1]) * _RAD, (wz - bias[2]) * _RAD
        self._rate_rads = (p, q, r)
        a, b, c = 0.25 * dt_s * (p + p0), 0.25 * dt_s * (q + q0), 0.25 * dt_s * (r + r0)
        w, x, y, z = self.q
        w, x, y, z = w - x * a - y * b - z * c, x + w * a + y * c - z * b, y - x * c + w * b + z * a, \
            z + x * b - y * a + w * c
        norm = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * norm, x * norm, y * norm, z * norm
        self.q = (w, x, y, z)
        self._still(sample, mag, dt_s)

        return quaternion_attitude(w, x, y, z, p, q, r)
