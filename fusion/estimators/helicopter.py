"""The default estimator: a quaternion complementary filter with gyro-bias state, built for rotor vibration.

Why it looks like this (FUSION-NOTES, and ``bench/fusion.py``): tilt from the
accelerometer is corrupted by rotor vibration and by manoeuvre acceleration,
and the gyro bias drifts, so that in flight the gyro carries the attitude
and the accelerometer may only nudge it.

- The attitude is a quaternion (body FRD → NED) integrated from the
  bias-corrected gyro (trapezoid between samples): nothing is singular at
  ±90° pitch.
- The accelerometer is rotated into NED with the current attitude and
  low-passed *there*. Gravity is constant in NED, so the low-pass removes
  vibration without lagging the body's rotation, as a body-frame filter would.
- The tilt correction is the small rotation taking the filtered specific
  force onto straight up, applied in NED, so it never touches yaw. Its gain
  is weighted down by the vibration energy left above the low-pass (the
  recent spectrum: rotors turning), by how far the filtered magnitude is
  from 1 g (collective) and by the body rate (turns); a tilt error beyond
  ``tilt_error_limit_deg`` is taken for horizontal acceleration and
  corrected no faster than one of that size.
- The same correction, rotated into the body, integrates into the gyro
  bias (a PI loop): it tracks the two axes gravity makes observable.
- The first ``initial_average_s`` level the board from the mean
  accelerometer, with the mean gyro as a provisional bias. Whenever the board
  is still for ``bias_still_s`` the bias of all three axes becomes the mean
  gyro of the whole still period, less its last ``still_guard_s`` (where a
  motion may already have begun); the log says so once per still period.
  The first capture also re-levels from the mean accelerometer.

Scalar math throughout: per-sample numpy calls cost ~1 µs each.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Sequence

from fusion.estimators.base import Attitude, Settings, setting
from fusion.quaternions import quaternion_attitude, quaternion_yaw, tilt_quaternion

log = logging.getLogger("imu-gateway")

_RAD = math.pi / 180.0
_DEG = 180.0 / math.pi
_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class HelicopterSettings(Settings):
    accel_lowpass_hz: float = setting(
        0.8, "Hz", 0.01, 100.0, "corner of the 2nd-order low-pass on the NED specific force")
    tilt_gain_per_s: float = setting(
        2.0, "1/s", 0.0, 100.0, "tilt correction rate with full trust in the accelerometer (1/time constant)")
    bias_gain_per_s2: float = setting(
        0.01, "1/s²", 0.0, 10.0, "gyro-bias correction per radian of tilt error per second (scaled by the trust)")
    tilt_error_limit_deg: float = setting(
        0.15, "deg", 0.01, 180.0, "tilt errors beyond this are corrected at the rate of this one (manoeuvres)")
    accel_tolerance_g: float = setting(
        0.1, "g", 1e-3, 10.0, "deviation of the filtered |a| from 1 g at which the accelerometer weight halves")
    vibration_tolerance_g: float = setting(
        0.6, "g", 1e-3, 10.0, "RMS vibration above the low-pass at which the accelerometer weight halves")
    vibration_window_s: float = setting(
        1.0, "s", 0.01, 100.0, "averaging time of the vibration energy")
    rate_tolerance_dps: float = setting(
        200.0, "deg/s", 0.1, 2000.0, "body rate at which the accelerometer weight halves (turns, manoeuvres)")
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



class Helicopter:
    """Roll, pitch and yaw of a helicopter from a 6-channel IMU; rates are the bias-corrected gyro."""

    name = "helicopter"

    def __init__(self, settings: HelicopterSettings | None = None) -> None:
        self.settings = settings or HelicopterSettings()
        self.q: tuple[float, float, float, float] | None = None
        self.gyro_bias_dps = [0.0, 0.0, 0.0]
        self.bias_captured = False
        self._t_s = 0.0
        self._dt_s = 0.0
        self._accel_lp: list[float] = []  # states z1, z2 of the N, E, D low-passes
        self._vibration_g2 = 0.0
        self._rate_rads = (0.0, 0.0, 0.0)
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

    def _coefficients(self, dt_s: float) -> None:
        s = self.settings
        self._dt_s = dt_s
        self._lp = _butterworth_lowpass(s.accel_lowpass_hz, dt_s)
        self._vib_c = dt_s / (s.vibration_window_s + dt_s)
        self._still_c = 1.0 - math.exp(-2.0 * math.pi * s.still_lowpass_hz * dt_s)
        self._error_limit_rad = s.tilt_error_limit_deg * _RAD

    def _initialise(self, sample: Sequence[float], dt_s: float) -> Attitude:
        """Level from the mean accelerometer so far: one vibrating sample can be tens of degrees off.

        These samples open the first still period, so they count towards the bias capture too.
        """
        self._accumulate_still(sample, dt_s)
        sums = [a + b + c for a, b, c in zip(self._still_sums, self._pending_sums, self._block_sums)]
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
        self._rate_rads = tuple((sample[3 + i] - self.gyro_bias_dps[i]) * _RAD for i in range(3))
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
            self._still_sums = [a + b for a, b in zip(self._still_sums, self._pending_sums)]
            self._pending_sums, self._block_sums, self._block_s = block, [0.0] * 7, 0.0

    def _still(self, sample: Sequence[float], accel_mag_g: float, dt_s: float) -> None:
        """Track stillness; after ``bias_still_s`` of it the bias is the mean gyro of the whole still period."""
        s = self.settings
        c, lp, anchor, bias = self._still_c, self._gyro_lp, self._still_anchor, self.gyro_bias_dps
        still = abs(accel_mag_g - 1.0) < s.still_accel_g
        # the anchor is the mean filtered gyro of the still period so far: a steady reference
        k = 1.0 / (self._still_samples + 1.0)
        for i in range(3):
            lp[i] += c * (sample[3 + i] - lp[i])
            anchor[i] += k * (lp[i] - anchor[i])
            if abs(lp[i] - anchor[i]) > s.still_rate_dps or abs(lp[i] - bias[i]) > s.still_max_rate_dps:
                still = False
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
        if not self.bias_captured:
            # the first still window also levels the attitude, keeping yaw
            self.q = tilt_quaternion(sums[0] / n, sums[1] / n, sums[2] / n, quaternion_yaw(*self.q))
            self.bias_captured = True
        if not self._still_announced:
            log.info("gyro bias captured after %.1f s still: %.2f %.2f %.2f deg/s",
                     self._still_s, *self.gyro_bias_dps)
            self._still_announced = True

    def update(self, sample: Sequence[float], dt_s: float) -> Attitude:
        if self._t_s < self.settings.initial_average_s or self.q is None:
            return self._initialise(sample, dt_s)
        ax, ay, az, wx, wy, wz = sample
        if dt_s != self._dt_s:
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
        bias = self.gyro_bias_dps

        # accelerometer trust: 1 for a still 1 g, less with vibration, vertical manoeuvres and turns
        dev = (mag - 1.0) / s.accel_tolerance_g
        p0, q0, r0 = self._rate_rads
        rate2 = (p0 * p0 + q0 * q0 + r0 * r0) / (s.rate_tolerance_dps * s.rate_tolerance_dps * _RAD * _RAD)
        trust = 1.0 / ((1.0 + dev * dev + self._vibration_g2 / (s.vibration_tolerance_g * s.vibration_tolerance_g))
                       * (1.0 + rate2))
        fast_start = not self.bias_captured and self._t_s < s.startup_max_s
        gain = (s.startup_gain_per_s if fast_start else s.tilt_gain_per_s) * trust
        # tilt error: rotation (in NED) taking the filtered specific force onto straight up; beyond
        # tilt_error_limit it is horizontal acceleration more likely than error, so corrected no faster
        ex, ey = -ly / mag, lx / mag
        tilt_error = math.sqrt(ex * ex + ey * ey)
        if tilt_error > self._error_limit_rad and not fast_start:
            limit = self._error_limit_rad / tilt_error
            ex, ey = ex * limit, ey * limit
        if s.bias_gain_per_s2 and not fast_start:
            k = s.bias_gain_per_s2 * trust * dt_s * _DEG
            bias[0] -= k * (r00 * ex + r10 * ey)
            bias[1] -= k * (r01 * ex + r11 * ey)
            bias[2] -= k * (r02 * ex + r12 * ey)
        hx, hy = 0.5 * gain * dt_s * ex, 0.5 * gain * dt_s * ey
        w, x, y, z = w - hx * x - hy * y, x + hx * w + hy * z, y - hx * z + hy * w, z + hx * y - hy * x

        # integrate the bias-corrected body rates from the previous sample to this one (trapezoid),
        # so the attitude published is this sample's, not half a period ahead of it
        p, q, r = (wx - bias[0]) * _RAD, (wy - bias[1]) * _RAD, (wz - bias[2]) * _RAD
        self._rate_rads = (p, q, r)
        a, b, c = 0.25 * dt_s * (p + p0), 0.25 * dt_s * (q + q0), 0.25 * dt_s * (r + r0)
        w, x, y, z = w - x * a - y * b - z * c, x + w * a + y * c - z * b, y - x * c + w * b + z * a, \
            z + x * b - y * a + w * c
        norm = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * norm, x * norm, y * norm, z * norm
        self.q = (w, x, y, z)
        self._still(sample, mag, dt_s)

        return quaternion_attitude(w, x, y, z, p, q, r)
