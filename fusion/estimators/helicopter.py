"""The default estimator: a quaternion complementary filter whose corrections hold at any error size.

What failed before and what this does instead (the equations are in
docs/estimator.md):

- Attitude: a unit quaternion (body FRD → NED) integrated from the
  bias-corrected gyro, each sample's rate over the step that ends at it
  (a real gyro's sample is its filtered rate over the step before; as VQF,
  Fusion, Madgwick and Mahony integrate).
- Tilt correction: the specific force is rotated into NED with the current
  attitude and low-passed there (``accel_lowpass_hz``; gravity is constant in
  NED, so the low-pass filters motion and vibration, not the body's
  rotation). The correction is a rotation about the horizontal NED axis
  that takes the measured gravity direction onto the vertical, at a rate
  proportional to the *angle* between them (not its sine): upside down is
  corrected as firmly as 10° off, and nothing uses the estimate's own sign.
  Yaw is never touched.
- The low-pass follows the motion: the measurement is a blend of the raw and
  the low-passed NED force, raw while |f| stays near 1 g sample by sample
  (rotation without translation: no lag), low-passed as translation and
  vibration grow (the RMS of |f| − 1 g over :data:`ACTIVITY_WINDOW_S`
  against :data:`BLEND_ACTIVITY_G`).
- The correction rate adapts to motion: ``tilt_gain_per_s`` while the
  low-passed |f| is 1 g and the rates are small, falling as
  1 / (1 + (Δ|f| / motion_g)² + (|ω| / MOTION_RATE_DPS)²).
- Once a still period has given the bias: the NED low-passes' states turn
  with every correction (they run as in the gyro's own frame, so the loop
  does not ring through their lag; before, only as far as the translation
  share counts); where the motion is strong
  (:data:`STRONG_MOTION_G`) a second low-pass at VQF's 3 s is the
  measurement; the blend counts translation from the force's direction as
  well as its size (:data:`HORIZONTAL_ACTIVITY_SHARE`); and the tilt gain
  grows with the body rate (:data:`ROTATION_GAIN_DPS`: a gyro's scale and
  axis errors tilt the estimate in proportion to it).
- Gyro bias: the mean gyro of every still period (gyro and accelerometer
  steady for ``still_s``, less the last :data:`STILL_GUARD_S`, where a motion
  may already have begun), and in motion an integral of the tilt
  correction (Mahony's, in body axes; it only moves the components
  perpendicular to gravity). Never a start-up mean taken without checking
  stillness. The bias keeps its own uncertainty (:func:`bias_variance_step`,
  a scalar Kalman variance): it sets the tilt gain an unknown bias needs and
  the integral's gain, critically damped at every motion weight; until a
  still period has come, the integral learns only where the low-passed |f|
  is within :data:`BIAS_MOTION_G` of 1 g (a climb's thrust, a turn's
  centripetal pull are not bias).
- Thrust coupling, before a still period: a rotorcraft accelerates by tilting its thrust, so the horizontal
  force follows the tilt and shows a tilt error at only part of its size. Its share is regressed on the
  estimate's own tilt (:meth:`Helicopter._regress_coupling`); the gain an unknown bias needs shrinks by it.
  Regressed again in the gyro's own frame over 0.2–2 Hz, it is taken out of the force as far as that pays
  against the noise it amplifies (:class:`fusion.estimators.coupling.CouplingCompensation`).
- Every still period re-levels at ``still_gain_per_s``. The first
  :data:`INITIAL_S` level fast on the unfiltered specific force; until a
  still period has given the bias, the correction stays on the unfiltered
  force (a moving start converges within seconds) unless the board is swung or run with
  (g's of centripetal and impact acceleration at 1–3 Hz, which no gain averages out:
  :data:`MOVING_ACTIVITY_G`) or the hand moves it to and fro (a large departure from the low-pass above
  :data:`TRANSLATION_HIGHPASS_HZ`: :data:`TRANSLATION_G`) or turns it fast about a point away from the
  sensor (:data:`LEVER_RATE_DPS`, :data:`LEVER_G`); for :data:`RAIL_RECOVERY_S` after the gyro
  railed (the integrated angle is lost there) the tilt correction is at least
  :data:`RAIL_RECOVERY_GAIN_PER_S` and, before a still period, no bias is learnt; once it has
  railed for :data:`RAIL_LOST_S` without a break, its own NED low-passes (not the flight
  detector's) start again on the force as it reads (what they held was measured in a frame that
  is gone).
- Flight, told from the data (:class:`FlightDetector`): a rotor's thrust stays
  fixed in the body as it turns, gravity stays fixed in NED. In flight the raw
  force is no tilt measurement (thrust and rotor drag: on a real quadrotor a
  median 29° from true up); the correction goes onto the NED force averaged
  over VQF's 3 s instead, a low-pass turned with every correction so that it
  runs as in the gyro's own frame; once the start is levelled (:data:`FLIGHT_START_S`) at ``tilt_gain_per_s``,
  the bias integral critically damped with it and fed the 3 s mean through the attitude's rows low-passed alike
  (VQF's motion bias: the mean shows the tilt as the body was over those seconds).
- Railed accelerometer samples (the pipeline's mask) never reach the tilt:
  the correction pauses until :data:`RAIL_HOLD_S` after the last one. The
  low-pass still takes them: leaving clipped samples out biases its mean the
  other way (the missing part is the clipped peaks), on BROAD's fast
  translation 4× worse than feeding them.

Scalar math per sample: at 510 Hz, per-sample numpy calls (~1 µs each) cost
more than the whole filter.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from math import atan2, sqrt
from typing import Sequence

from fusion.estimators.base import Attitude, Settings, setting
from fusion.estimators.coupling import CouplingCompensation
from fusion.estimators.detectors import (
    FLIGHT_LOWPASS_HZ,
    FLIGHT_STEP_S,
    STILL_LOWPASS_HZ,
    THRUST_TAU_S,
    FlightDetector,
    StillDetector,
)
from fusion.estimators.lever import LEVER_RATE_DPS, LEVER_STEP_S, LeverArm
from fusion.filters import NedLowpass
from fusion.frames import DEG_PER_RAD as _DEG
from fusion.frames import RAD_PER_DEG as _RAD
from fusion.quaternions import north_east_rows, quaternion_attitude, tilt_quaternion
from fusion.saturation import ACCEL_MASK, GYRO_MASK

log = logging.getLogger("imu-gateway")

# Documented constants (docs/estimator.md says when one would change them).
INITIAL_S = 0.25                # the first samples level fast on the unfiltered specific force …
INITIAL_GAIN_PER_S = 10.0       # … at this rate (≈ a 0.1 s mean: a vibrating first sample is far off)
BIAS_SIGMA0_DPS = 6.0           # the bias's uncertainty at start: a consumer gyro's 5–6 °/s must be learnt in motion
BIAS_TILT_RAD = 0.1             # while the bias is uncertain the tilt gain is ≥ σ_b / this (the tilt σ_b would cost)
BIAS_NOISE_DPS2_S = 540.0       # σ_b² falls as a Kalman variance observed at this noise density (times the weight):
                                # the smallest that keeps a simulated moving start within 2° after 5 s
BIAS_WALK_DPS2_PER_S = 4e-4     # the variance's growth: a gyro bias's random walk (0.02 °/s/√s)
STILL_BIAS_SIGMA_DPS = 0.1      # the bias's uncertainty after a still period's mean
BIAS_MOTION_G = 0.03            # before a still period the bias integral's weight halves where the low-passed |f|
                                # is this far from 1 g: thrust in a climb or a turn's centripetal pull is not bias
RAIL_RECOVERY_GAIN_PER_S = 1.0  # … and for RAIL_RECOVERY_S after a railed gyro sample (no bias learnt then before
                                # a still period, slowly after one)
MOTION_RATE_DPS = 250.0         # body rate at which the tilt correction halves (centripetal and lever-arm acceleration)
STILL_CONFIRM_S = 0.3           # still this long before the still re-levelling starts
BLEND_ACTIVITY_G = 0.05         # RMS of |f| − 1 g at which raw and low-passed force count half each (once a
                                # still period gave the bias, the low-pass's lag costs little; 0.05 g is 3°)
ACTIVITY_WINDOW_S = 0.5         # averaging time of that RMS
HORIZONTAL_ACTIVITY_SHARE = 0.3 # … which also counts this share of the mean square of the raw NED force's horizontal
                                # departure from the low-pass: translation turns the force, |f| hardly changes
STRONG_MOTION_G = 0.4           # once a still period gave the bias: the RMS of |f| − 1 g at which the low-pass at
                                # FLIGHT_LOWPASS_HZ (VQF's 3 s) counts half against accel_lowpass_hz's (a 4th-power
                                # knee: hand-held rotation and translation, 0.05–0.3 g, keep the quicker one; fast
                                # turning's centripetal pull and swinging, 0.5 g and more, go slow)
ROTATION_GAIN_DPS = 40.0        # once a still period gave the bias, the tilt gain grows by its own value per this
                                # body rate: a gyro's scale and axis errors tilt the estimate in proportion to the
                                # rate (not where the motion is strong: there the slow low-pass is the measurement)
MOVING_ACTIVITY_G = 0.45        # before a still period: the RMS of the low-passed |f| − 1 g at which raw and
                                # low-passed force count half each (a 4th-power knee: flight's manoeuvres
                                # 0.15–0.4 g stay raw, a swung or run-with board's 0.5–2.5 g go low-passed)
MOVING_LOWPASS_HZ = 3.0         # … |f| through two 1st-order low-passes at this corner: rotor vibration
                                # (27–40 Hz and up) out, a swing's and a footfall's 1–3 Hz in
MOVING_RATE_DPS = 60.0          # … and in full only where the RMS body rate over ACTIVITY_WINDOW_S is this or
                                # more (a swing turns the board; a board that barely turns and vibrates or
                                # clips keeps the raw force)
RAIL_HOLD_S = 0.25              # no tilt correction this long after a railed accelerometer sample
RAIL_SLOW_S = 6.0               # … nor on the 3 s low-pass this long (clipped peaks bias its mean; its memory is e⁻²
                                # after 6 s)
RAIL_RECOVERY_S = 5.0           # how long the faster correction lasts after a railed gyro sample
BIAS_MAX_DPS = 20.0             # the bias integral stays within this (a larger offset is a calibration fault)
BIAS_GATE_SIGMA = 2.0           # after a still period the integral stays within this many of the bias's own σ of
                                # that period's mean: it tracks the bias's drift, not the motion's leftovers
COUPLING_S = 10.0               # before a still period: the thrust coupling's regression averages over this long …
COUPLING_TILT_DEG = 5.0         # … shrunk towards 0 where the tilt varies by less than this RMS (nothing to regress on)
COUPLING_FLOOR = 0.05           # … less this: where the accelerometer tells the truth (hand-held rotation), the
                                # estimate's own error, correlated with its tilt, gives up to 0.05
COMPENSATED_R22 = 0.8           # … and the coupling taken out of the force only within 37° of level (tan grows
                                # steeply beyond; fusion.estimators.coupling)
TRANSLATION_HIGHPASS_HZ = 0.4   # before a still period: the raw NED force's departure from the low-pass counts as
                                # translation only above this (1st-order; what is slower, the low-pass cannot reject),
                                # through the two MOVING_LOWPASS_HZ stages (vibration out) …
TRANSLATION_G = 0.12            # … and the RMS of that over ACTIVITY_WINDOW_S at which raw and low-passed force count
                                # half each (a 4th-power knee: a hand's to-and-fro, 0.15–0.3 g at 0.3–2 Hz, goes
                                # low-passed; the simulated flights' manoeuvres, 0.05–0.08 g there, stay raw; rotor
                                # vibration aliased to 1–3 Hz, as at 100 and 200 Hz unfiltered, reads as the hand's)
LEVER_G = 0.05                  # … or, where the RMS body rate over ACTIVITY_WINDOW_S reaches LEVER_RATE_DPS, the
                                # MOVING_LOWPASS_HZ |f|'s RMS departure from 1 g at which the low-pass's share for
                                # rotation is half (both 4th-power knees): a hand turns the board about a point away
                                # from the sensor, whose centripetal and tangential acceleration (0.03 g at 100 °/s
                                # and 10 cm, 0.12 g at 200 °/s) the raw force carries as far as the lever's model
                                # (fusion.estimators.lever) misses it; a flight's manoeuvres, 55–75 °/s, and a
                                # rotation about the sensor (|f| stays 1 g) keep the raw force
UNLEARNT_BIAS_DPS = 1.5         # … and halves where the corrections' mean rate in body axes over UNLEARNT_S (the bias
UNLEARNT_S = 5.0                # the integral has not learnt yet) is this: the low-pass's lag costs it times ~1 s
                                # (a 6 °/s bias learnt while the hand moves the board: 2.8 → 6.2° RMS without it)
TRANSLATION_RAMP_S = 3.0        # … in full only from this long after the start: the low-pass, started again at
                                # INITIAL_S on 1 g straight up, holds the start's tilt error for its first seconds
RAIL_LOST_S = 0.15              # a gyro railed this long has lost tens of degrees (BROAD's fastest trials rail it
                                # for up to 60 ms at a time, the simulated 900 °/s flip for 370 ms)
FLIGHT_TOLD_S = 1.0 / STILL_LOWPASS_HZ + THRUST_TAU_S  # the detector's start transient and one average: told
FLIGHT_START_S = FLIGHT_TOLD_S + 5.0  # in flight before a still period, the gain an unknown bias needs holds this long:
                                # the start's tilt error levelled (five of its ~1 s time constants once told); then
                                # EST_TILT_GAIN, the bias integral critically damped with it


@dataclass(frozen=True)
class HelicopterSettings(Settings):
    """The ground station's EST_ parameters: each a physical quantity with its unit."""

    accel_lowpass_hz: float = setting(
        0.2, "Hz", 0.05, 50.0, "EST_ACC_LPF",
        "corner of the 2nd-order low-pass on the NED specific force: lower rejects more motion, lags more")
    tilt_gain_per_s: float = setting(
        0.3, "1/s", 0.0, 20.0, "EST_TILT_GAIN",
        "tilt correction rate in gentle motion: the inverse of the time to forget a tilt error")
    motion_g: float = setting(
        0.1, "g", 0.001, 10.0, "EST_MOTION_G",
        "deviation of the low-passed |specific force| from 1 g at which the tilt correction halves")
    bias_gain_per_s2: float = setting(
        0.02, "1/s²", 0.0, 10.0, "EST_BIAS_GAIN",
        "integral gain of the gyro-bias tracking in motion once a still period gave the bias (0: none)")
    still_gain_per_s: float = setting(
        3.0, "1/s", 0.0, 50.0, "EST_STILL_GAIN", "re-levelling rate while the board is still")
    still_s: float = setting(
        1.5, "s", 0.2, 600.0, "EST_STILL_S", "how long the board must be still before its mean gyro is the bias")
    still_rate_dps: float = setting(
        0.5, "deg/s", 0.01, 50.0, "EST_STILL_RATE",
        "largest change of the low-passed gyro within a still period")


def bias_variance_step(var_dps2: float, weight: float, dt_s: float) -> float:
    """One sample of the bias's Kalman variance: a random constant (plus a random walk) observed through the tilt.

    ``Ṗ = Q − w P² / N``: a scalar Kalman filter's predict (``+ Q Δt``) and update (measurement variance
    ``N / (w Δt)``) to first order in Δt. Written out because filterpy's KalmanFilter costs ~60 µs per
    predict and update on the per-frame path, this ~0.2 µs; tests/test_estimators.py keeps filterpy as the
    reference.
    """
    return var_dps2 + (BIAS_WALK_DPS2_PER_S - weight * var_dps2 * var_dps2 * (1.0 / BIAS_NOISE_DPS2_S)) * dt_s


class Helicopter:
    """Roll, pitch and yaw from a 6-channel IMU; rates are the bias-corrected gyro."""

    name = "helicopter"
    summary = ("a quaternion complementary filter: the gyro, pulled towards gravity from the accelerometer "
               "low-passed in NED at a rate that falls with motion; gyro bias from still periods and, "
               "where |f| is near 1 g, in motion; in flight, told from the data, onto the NED force's 3 s mean "
               "(docs/estimator.md)")

    def __init__(self, settings: HelicopterSettings | None = None) -> None:
        self.settings = settings or HelicopterSettings()
        self.q: tuple[float, float, float, float] | None = None
        self.gyro_bias_dps = [0.0, 0.0, 0.0]
        self.bias_from_still = False
        self.bias_var_dps2 = BIAS_SIGMA0_DPS * BIAS_SIGMA0_DPS
        self._still_bias_dps = (0.0, 0.0, 0.0)  # the last still period's mean gyro
        self.still = StillDetector()
        self._lowpass = NedLowpass()        # at accel_lowpass_hz
        self._slow = NedLowpass()           # at FLIGHT_LOWPASS_HZ, once a still period gave the bias
        self._dt_s = 0.0
        self._t_s = 0.0
        self._accel_hold_s = 0.0
        self._accel_railed_s = -math.inf
        self._recover_until_s = 0.0
        self._gyro_railed_s = 0.0           # how long the gyro has railed without a break
        self._activity_g2 = 0.0
        self._horizontal_g2 = 0.0           # mean square horizontal departure of the raw NED force from the low-pass
        self.translation_share = 0.0        # before a still period: the low-pass's share for translation
        self._departure_g = (0.0,) * 6      # … from the departure through a 1st-order low-pass at
                                            # TRANSLATION_HIGHPASS_HZ (N, E: what is left is the high-pass), then
                                            # two MOVING_LOWPASS_HZ stages N, E (g), at the flight detector's steps
        self._translation_g2 = 0.0          # … and the mean square of what comes out
        self._unlearnt_rads = (0.0, 0.0, 0.0)  # … and the corrections' mean rate in body axes x, y, z (rad/s)
        self._magnitude_lp1 = 0.0           # |f| − 1 g through the two MOVING_LOWPASS_HZ stages
        self._magnitude_lp2 = 0.0
        self._moving_g2 = 0.0               # the mean square of that over ACTIVITY_WINDOW_S
        self._moving_rate_dps2 = 0.0        # the mean square body rate over ACTIVITY_WINDOW_S
        self._logged_bias_dps = (math.inf, math.inf, math.inf)  # the bias last logged
        self.flight = FlightDetector()
        self._rows_n = NedLowpass()         # R₀₀ R₀₁ R₀₂ and R₁₀ R₁₁ R₁₂ at FLIGHT_LOWPASS_HZ, at the flight steps
        self._rows_e = NedLowpass()
        self._rows_lp = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
        self.lever = LeverArm()
        self.compensation = CouplingCompensation()
        self.thrust_coupling = 0.0          # share of the NED horizontal force that follows the tilt (pre-still)
        self._tilt_mean = [0.0, 0.0]        # the regression's means over COUPLING_S: tan-tilt N, E (–) …
        self._force_mean_g = [0.0, 0.0]     # … and the NED force N, E
        self._coupling_cov_g = 0.0          # their covariance, and the tan-tilt's variance (–)
        self._coupling_var = 0.0

    def configure(self, settings: HelicopterSettings) -> None:
        """New tuning from the next sample on; attitude, bias and filter states carry on."""
        self.settings = settings
        self._dt_s = 0.0

    def _rate(self, dt_s: float) -> None:
        """The coefficients for samples ``dt_s`` apart (and the constants' reciprocals the update multiplies by)."""
        self._dt_s = dt_s
        self._lowpass.design(self.settings.accel_lowpass_hz, dt_s)
        self._slow.design(FLIGHT_LOWPASS_HZ, dt_s)
        self._inv_strong_g2 = 1.0 / (STRONG_MOTION_G * STRONG_MOTION_G)
        self._inv_rotation_gain_dps = 1.0 / ROTATION_GAIN_DPS
        self._flight_every = max(1, round(FLIGHT_STEP_S / dt_s))   # samples per step of the flight detector
        self._rows_n.design(FLIGHT_LOWPASS_HZ, self._flight_every * dt_s)
        self._rows_e.design(FLIGHT_LOWPASS_HZ, self._flight_every * dt_s)
        self._lever_every = max(1, round(LEVER_STEP_S / dt_s))     # … and of the lever arm's blocks
        self._activity_c = dt_s / (ACTIVITY_WINDOW_S + dt_s)
        self._coupling_c = dt_s / (COUPLING_S + dt_s)
        self._coupling_eps_rad2 = (COUPLING_TILT_DEG * _RAD) ** 2
        self._moving_c = 1.0 - math.exp(-2.0 * math.pi * MOVING_LOWPASS_HZ * dt_s)
        step_s = self._flight_every * dt_s
        self._translation_c = 1.0 - math.exp(-2.0 * math.pi * TRANSLATION_HIGHPASS_HZ * step_s)
        self._translation_smooth_c = 1.0 - math.exp(-2.0 * math.pi * MOVING_LOWPASS_HZ * step_s)
        self._translation_window_c = step_s / (ACTIVITY_WINDOW_S + step_s)
        self._inv_translation_g2 = 1.0 / (TRANSLATION_G * TRANSLATION_G)
        self._inv_lever_rate_dps2 = 1.0 / (LEVER_RATE_DPS * LEVER_RATE_DPS)
        self._inv_lever_g2 = 1.0 / (LEVER_G * LEVER_G)
        self._inv_unlearnt_rads2 = 1.0 / (UNLEARNT_BIAS_DPS * _RAD) ** 2
        self._half_dt_s = 0.5 * dt_s
        self._initial_end_s = INITIAL_S + dt_s
        self._inv_motion_rate2 = 1.0 / (MOTION_RATE_DPS * MOTION_RATE_DPS)
        self._inv_blend_g2 = 1.0 / (BLEND_ACTIVITY_G * BLEND_ACTIVITY_G) if BLEND_ACTIVITY_G else 0.0
        self._inv_moving_g2 = 1.0 / (MOVING_ACTIVITY_G * MOVING_ACTIVITY_G)
        self._inv_moving_rate2 = 1.0 / (MOVING_RATE_DPS * MOVING_RATE_DPS)
        self._bias_rate_per_sigma = _RAD / BIAS_TILT_RAD
        # in flight, the bias integral critically damped (k²/4) with EST_TILT_GAIN
        self._flight_bias_gain = 0.25 * self.settings.tilt_gain_per_s * self.settings.tilt_gain_per_s

    def _regress_coupling(self, fn: float, fe: float, tn: float, te: float) -> None:
        """The thrust coupling: the regression of the NED horizontal force (g) on the estimate's tan-tilt vector.

        A thrust along body −z that holds height accelerates the airframe by tan(tilt) g towards where
        it leans; a rotorcraft turns part of that into acceleration. Both series less their means over
        :data:`COUPLING_S`; shrunk towards 0 where the tilt hardly varies, within [0, 1].
        """
        c = self._coupling_c
        tilt, force = self._tilt_mean, self._force_mean_g
        tilt[0] += c * (tn - tilt[0])
        tilt[1] += c * (te - tilt[1])
        force[0] += c * (fn - force[0])
        force[1] += c * (fe - force[1])
        dn, de = tn - tilt[0], te - tilt[1]
        self._coupling_cov_g += c * ((fn - force[0]) * dn + (fe - force[1]) * de - self._coupling_cov_g)
        self._coupling_var += c * (dn * dn + de * de - self._coupling_var)
        coupling = self._coupling_cov_g / (self._coupling_var + self._coupling_eps_rad2) - COUPLING_FLOOR
        self.thrust_coupling = 0.0 if coupling < 0.0 else 1.0 if coupling > 1.0 else coupling

    def _step_translation(self, sums: list[float], turn: list[float], rows: tuple[float, ...], t_s: float,
                          recovered: bool) -> None:
        """Before a still period, at each flight-detector step: how much the hand moves the board to and fro.

        The mean force since the last step (``sums``, not yet reset) departs from what the low-pass makes of
        it; only the part above :data:`TRANSLATION_HIGHPASS_HZ`, without the vibration, counts, its RMS against
        :data:`TRANSLATION_G` (a 4th-power knee). Or the hand turns the board about a point away from the
        sensor: fast (:data:`LEVER_RATE_DPS`) with |f| off 1 g (:data:`LEVER_G`). The low-pass's lag costs
        the bias the integral has not learnt yet times ~1 s, so the share also falls with the corrections'
        mean rate in body axes (``turn`` over the step, through ``rows``, the attitude's R₀₀ … R₁₂) against
        :data:`UNLEARNT_BIAS_DPS`. The low-pass turns with the corrections since (``turn``) as far as it
        counts, so that its lag closes no loop.
        """
        share = self.translation_share
        lowpass = self._lowpass
        if share:
            lowpass.turn(turn[0] * share, turn[1] * share)
        inv = 1.0 / sums[4]
        mean_n, mean_e = sums[0] * inv, sums[1] * inv
        ln, le = lowpass.output(mean_n, mean_e)
        dn, de = mean_n - ln, mean_e - le
        hn, he, an, ae, bn, be = self._departure_g
        hc, mc = self._translation_c, self._translation_smooth_c
        hn += hc * (dn - hn)
        he += hc * (de - he)
        an += mc * (dn - hn - an)
        ae += mc * (de - he - ae)
        bn += mc * (an - bn)
        be += mc * (ae - be)
        self._departure_g = (hn, he, an, ae, bn, be)
        # (not after a railed gyro sample: the attitude is lost there, and the departure is its tilt error)
        h2 = bn * bn + be * be if recovered else 0.0
        mean_g2 = self._translation_g2 = self._translation_g2 + self._translation_window_c * (h2 - self._translation_g2)
        knee = mean_g2 * self._inv_translation_g2
        knee *= knee
        # the corrections since the last step, per second, in body axes (Rᵀ of the NED rotation vector)
        r00, r01, r02, r10, r11, r12 = rows
        step_s = sums[3]
        tn, te = turn[0] / step_s, turn[1] / step_s
        c = step_s / (UNLEARNT_S + step_s)
        ux, uy, uz = self._unlearnt_rads
        ux += c * (r00 * tn + r10 * te - ux)
        uy += c * (r01 * tn + r11 * te - uy)
        uz += c * (r02 * tn + r12 * te - uz)
        self._unlearnt_rads = (ux, uy, uz)
        share = knee / (1.0 + knee)
        # or rotation about a point away from the sensor: fast, and |f| departs from 1 g
        turning = self._moving_rate_dps2 * self._inv_lever_rate_dps2
        turning *= turning
        pull = self._moving_g2 * self._inv_lever_g2
        pull *= pull
        turning = turning / (1.0 + turning) * pull / (1.0 + pull)
        if turning > share:
            share = turning
        share /= 1.0 + (ux * ux + uy * uy + uz * uz) * self._inv_unlearnt_rads2
        self.translation_share = share * t_s * (1.0 / TRANSLATION_RAMP_S) if t_s < TRANSLATION_RAMP_S else share

    def _start(self, sample: Sequence[float], dt_s: float) -> Attitude:
        ax, ay, az = sample[0], sample[1], sample[2]
        self.q = tilt_quaternion(ax, ay, az)
        self._rate(dt_s)
        # the low-passes start in their steady state for 1 g straight up in NED (this sample may be vibrating)
        self._lowpass.settle()
        self._slow.settle()
        rows = north_east_rows(*self.q)
        self._rows_n.settle(*rows[:3])
        self._rows_e.settle(*rows[3:])
        self._rows_lp = rows
        self.flight.start(sample, self._flight_every * dt_s)
        self.still.start(sample)
        self._t_s = dt_s
        return quaternion_attitude(*self.q, sample[3] * _RAD, sample[4] * _RAD, sample[5] * _RAD)

    def update(self, sample: Sequence[float], dt_s: float, railed: int = 0) -> Attitude:
        # The per-frame path: state in locals, helpers inlined (but the coupling regression before a still
        # period), constants per rate (_rate); every expression keeps its order of operations, which rounding
        # depends on (a faster rewrite must stay bit-identical)
        if self.q is None:
            return self._start(sample, dt_s)
        s = self.settings
        if dt_s != self._dt_s:
            self._rate(dt_s)
        ax, ay, az, gx, gy, gz = sample
        t_s = self._t_s = self._t_s + dt_s
        if railed:
            if railed & GYRO_MASK:
                self._recover_until_s = t_s + RAIL_RECOVERY_S
            if railed & ACCEL_MASK:
                self._accel_hold_s = RAIL_HOLD_S + dt_s
                self._accel_railed_s = t_s
        bias = self.gyro_bias_dps

        # stillness: its mean gyro is the bias, and it re-levels
        detector = self.still
        still = detector.update(sample, dt_s, s.still_rate_dps)
        still_for = detector.still_for_s
        if still and still_for >= s.still_s:
            mean = detector.mean_gyro_dps()
            if mean is not None:
                bias[0], bias[1], bias[2] = mean
                self._still_bias_dps = mean
                self.bias_from_still = True
                self.bias_var_dps2 = STILL_BIAS_SIGMA_DPS * STILL_BIAS_SIGMA_DPS
                logged = self._logged_bias_dps
                if max(abs(bias[0] - logged[0]), abs(bias[1] - logged[1]), abs(bias[2] - logged[2])) > 0.1:
                    log.info("gyro bias from %.1f s still: %.2f %.2f %.2f deg/s", still_for, *bias)
                    self._logged_bias_dps = (bias[0], bias[1], bias[2])
        from_still = self.bias_from_still
        bias_x, bias_y, bias_z = bias

        w, x, y, z = self.q
        # body → NED rotation of the current estimate, the rows that rotate the specific force
        xx, yy, zz = x * x, y * y, z * z
        xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
        r00, r01, r02 = 1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)
        r10, r11, r12 = 2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)
        r20, r21, r22 = 2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)

        p = (gx - bias_x) * _RAD
        q = (gy - bias_y) * _RAD
        r = (gz - bias_z) * _RAD
        # the lever's acceleration out of the force (the raw force into its regression, and into how much
        # the board moves: that is what the gates below weigh)
        lever = self.lever
        sums = lever.sums
        sums[0] += p
        sums[1] += q
        sums[2] += r
        sums[3] += ax + r20
        sums[4] += ay + r21
        sums[5] += az + r22
        sums[6] += 1
        if railed:
            sums[7] += 1
        if sums[6] >= self._lever_every:
            # not until the flight detector has had its say, nor in flight: thrust and drag follow the rotation
            lever.step(self._lever_every * dt_s, 0.0 if t_s < FLIGHT_TOLD_S else 1.0 - self.flight.weight)
        # how much the board translates (or vibrates): every sample counts, a railed one too (it read at least this)
        raw = sqrt(ax * ax + ay * ay + az * az) - 1.0
        # the tilt measurement from here on is the force less the lever's acceleration
        la = lever.accel_g
        ax, ay, az = ax - la[0], ay - la[1], az - la[2]
        rate2_dps2 = gx * gx + gy * gy + gz * gz
        activity_c = self._activity_c
        self._activity_g2 += activity_c * (raw * raw - self._activity_g2)
        if not from_still:
            # the same without the vibration: how hard the board is swung or shaken (centripetal, impacts)
            mc = self._moving_c
            m1 = self._magnitude_lp1 = self._magnitude_lp1 + mc * (raw - self._magnitude_lp1)
            m2 = self._magnitude_lp2 = self._magnitude_lp2 + mc * (m1 - self._magnitude_lp2)
            self._moving_g2 += activity_c * (m2 * m2 - self._moving_g2)
            self._moving_rate_dps2 += activity_c * (rate2_dps2 - self._moving_rate_dps2)
        # railed: the low-pass still takes the clipped sample (leaving it out would bias the mean the other
        # way: the clipped peaks are the ones missing), but no correction until RAIL_HOLD_S after the last one
        holding = self._accel_hold_s > 0.0
        if holding:
            self._accel_hold_s -= dt_s
        fn = r00 * ax + r01 * ay + r02 * az
        fe = r10 * ax + r11 * ay + r12 * az
        fd = r20 * ax + r21 * ay + r22 * az
        # the flight detector and its low-pass step at ~1 / FLIGHT_STEP_S on the mean of the samples between
        flight_mode = self.flight
        acc = flight_mode.sums
        acc[0] += fn
        acc[1] += fe
        acc[2] += fd
        acc[3] += dt_s
        acc[4] += 1
        settled = still and still_for >= STILL_CONFIRM_S
        recovered = t_s >= self._recover_until_s
        if acc[4] >= self._flight_every:
            if not from_still:
                self._step_translation(acc, flight_mode.turn, (r00, r01, r02, r10, r11, r12), t_s, recovered)
                if r22 > 0.3:
                    inv = 1.0 / acc[4]
                    ex, ey = flight_mode.turn
                    self.compensation.step(self._flight_every * dt_s, (acc[0] * inv, acc[1] * inv), (r02, r12, r22),
                                           (ex, ey), recovered and not holding, t_s)
            flight_mode.step(detector.lp, settled, t_s)
            # the attitude's rows R₀₀ … R₁₂ through the flight low-pass's filter, for the bias integral in flight
            self._rows_lp = self._rows_n.step(r00, r01, r02) + self._rows_e.step(r10, r11, r12)
        lowpass = self._lowpass
        if INITIAL_S <= t_s < self._initial_end_s:
            # the first samples' fast levelling is done: what the low-pass holds from before it was measured
            # with the start's tilt error; it starts again, steady for 1 g straight up
            lowpass.settle()
        if railed & GYRO_MASK:
            self._gyro_railed_s += dt_s
            if self._gyro_railed_s >= RAIL_LOST_S:
                # the gyro has railed long enough to lose tens of degrees: what the low-passes hold was
                # measured in a frame that is gone, and would hold the correction back once it rests
                lowpass.settle(fn, fe, fd)
                if from_still:      # (before, the 3 s low-pass is not run)
                    self._slow.settle(fn, fe, fd)
        else:
            self._gyro_railed_s = 0.0
        ln, le, ld = lowpass.step(fn, fe, fd)
        lpn, lpe, lpd = ln, le, ld          # (before a still period, the bias integral's measurement in translation)
        # the motion weight's |f| always from the low-pass: one vibrating sample says nothing
        magnitude = sqrt(ln * ln + le * le + ld * ld)
        slow_share = strong_share = thrust_share = compensated = 0.0
        if from_still:
            # translation: how far the raw force's direction departs from the low-pass's (its size hardly changes)
            dn, de = fn - ln, fe - le
            # (not after a railed gyro sample: the attitude is lost there, and the departure is its tilt error)
            h2 = dn * dn + de * de if recovered else 0.0
            self._horizontal_g2 += activity_c * (h2 - self._horizontal_g2)
            # the low-pass at VQF's 3 s, the measurement where the motion is strong
            sn, se, sd = self._slow.step(fn, fe, fd)
            strong = self._activity_g2 * self._inv_strong_g2
            strong *= strong
            strong_share = strong / (1.0 + strong)
            slow_share = strong_share if t_s - self._accel_railed_s > RAIL_SLOW_S else 0.0
            ln += slow_share * (sn - ln)
            le += slow_share * (se - le)
            ld += slow_share * (sd - ld)
        if settled:
            # still: the still detector's body-axis low-pass, rotated now, lags nothing and closes no loop
            sx, sy, sz = detector.lp[0], detector.lp[1], detector.lp[2]
            ln = r00 * sx + r01 * sy + r02 * sz
            le = r10 * sx + r11 * sy + r12 * sz
            ld = r20 * sx + r21 * sy + r22 * sz
        horizontal = sqrt(ln * ln + le * le)
        # the angle per unit of horizontal specific force (1/|f| for small angles)
        k = atan2(horizontal, -ld) / horizontal if horizontal > 1e-12 else 1.0
        if settled:
            gain, bias_gain = s.still_gain_per_s, 0.0
        elif t_s < INITIAL_S:
            # the first sample's tilt is off by the vibration it caught: average it out at once.
            # The raw force enters linearly (its scale k stays the low-pass's): vibration averages out
            ln, le, ld = fn, fe, fd
            horizontal = sqrt(ln * ln + le * le)
            gain, bias_gain = INITIAL_GAIN_PER_S, 0.0
        else:
            if BLEND_ACTIVITY_G or not from_still:
                if not from_still:
                    # until the bias is known the correction must be quick, which the low-pass's lag would not
                    # allow: the raw force, unless the board is swung or run with (g's of centripetal and impact
                    # acceleration that no gain averages out), where the low-pass is the measurement
                    turning = self._moving_rate_dps2 * self._inv_moving_rate2
                    ratio = self._moving_g2 * self._inv_moving_g2 * (turning if turning < 1.0 else 1.0)
                    share = 1.0 / (1.0 + ratio * ratio)
                    thrust_share = share
                    # and the low-pass where the hand moves the board to and fro (_step_translation)
                    share *= 1.0 - self.translation_share
                    # tan(tilt) grows without bound towards 90°: a steep attitude (past 73°) would swamp the
                    # regression; nor after a railed gyro sample (the re-levelling of a lost attitude follows the
                    # force, which reads as coupling) or a railed accelerometer one (its force is clipped)
                    if r22 > 0.3 and recovered and not holding:
                        self._regress_coupling(fn, fe, -r02 / r22, -r12 / r22)
                    compensation = self.compensation
                    if compensation.share and r22 > COMPENSATED_R22:
                        compensated = compensation.share
                        # what is not taken out still tilts the force with the body
                        thrust_share *= self.thrust_coupling * (1.0 - compensation.taken) / (1.0 - compensated)
                    else:
                        thrust_share *= self.thrust_coupling
                else:
                    # the low-pass follows the motion: with little translation (|f| near 1 g sample by sample)
                    # the raw force is as good and has no lag; the more translation, the more low-pass
                    share = 1.0 / (1.0 + (self._activity_g2 + HORIZONTAL_ACTIVITY_SHARE * self._horizontal_g2)
                                   * self._inv_blend_g2)
                ln += share * (fn - ln)
                le += share * (fe - le)
                ld += share * (fd - ld)
                if compensated:
                    # the force that follows the estimate's tilt (κ tan(tilt) |f|) out, the rest scaled back
                    # to the tilt error's full size (fusion.estimators.coupling)
                    lift = -compensated * ld / r22
                    scale = 1.0 / (1.0 - compensated)
                    ln = (ln + lift * r02) * scale
                    le = (le + lift * r12) * scale
                horizontal = sqrt(ln * ln + le * le)
            excess_g = magnitude - 1.0
            dev = excess_g / s.motion_g
            rate_sq = rate2_dps2 * self._inv_motion_rate2
            weight = 1.0 / (1.0 + dev * dev + rate_sq)
            # the bias's own uncertainty (a Kalman variance: it grows by the bias's random walk and falls as
            # the tilt observes the bias, at a rate set by the motion weight) sets how fast the tilt must be
            # corrected (an unknown bias b costs a tilt of b / gain) and how fast the bias integral learns:
            # k_I = k² / 4 at every weight, critically damped (with k_I ∝ w the loop rings where the weight
            # is low, and takes thrust and centripetal acceleration for bias there)
            # until the flight detector has seen THRUST_TAU_S, no bias is learnt in motion (the force may be thrust)
            # nor after a railed gyro sample before a still period: the re-levelling of the angle the rail lost
            # is no bias (BROAD's fast trials started in motion learnt 5 °/s in 20 s from it; after a still period
            # the integral stays near that period's mean). The variance falls only where the integral learns
            told = from_still or t_s > FLIGHT_TOLD_S
            learns = told and (recovered or from_still)
            var = self.bias_var_dps2 = bias_variance_step(self.bias_var_dps2, weight if learns else 0.0, dt_s)
            bias_rate = sqrt(var) * self._bias_rate_per_sigma
            if thrust_share:
                # where thrust tilts the force with the body, a tilt error shows in the accelerometer at only
                # (1 − coupling) of its size and the manoeuvre's tilt as an error of coupling × it: the gain an
                # unknown bias needs costs more than it gains. Not where the board is swung or run with (the
                # low-pass is the measurement there) nor in flight (the 3 s NED mean is)
                bias_rate *= 1.0 - thrust_share * (1.0 - flight_mode.weight)
            tilt_gain = s.tilt_gain_per_s
            if from_still:
                tilt_gain *= 1.0 + sqrt(rate2_dps2) * (1.0 - strong_share) * self._inv_rotation_gain_dps
            if bias_rate > tilt_gain:
                tilt_gain = bias_rate
            gain = tilt_gain * weight
            bias_dev = excess_g / BIAS_MOTION_G
            bias_weight = 1.0 / (1.0 + bias_dev * bias_dev + rate_sq)
            bias_gain = 0.25 * bias_rate * bias_rate * bias_weight * bias_weight if learns else 0.0
            if from_still:
                # a still period's bias is good to ~0.1 °/s: the integral in motion only tracks its drift
                floor = s.bias_gain_per_s2 * weight
                if floor > bias_gain:
                    bias_gain = floor
            if not recovered:
                floor = RAIL_RECOVERY_GAIN_PER_S * weight
                if floor > gain:
                    gain = floor
            flight = flight_mode.weight
            if flight:
                # in flight the low-pass is the whole measurement: it averages the motion out, so the
                # correction needs no motion weight; and, once the start is levelled, no gain for the bias's
                # uncertainty either (the 3 s mean passes the thrust and drag it lets through, and the bias
                # integral, critically damped with EST_TILT_GAIN, learns the bias)
                flight_gain = tilt_gain if from_still or t_s < FLIGHT_START_S else s.tilt_gain_per_s
                gain += flight * (flight_gain - gain)
                bias_gain += flight * (self._flight_bias_gain - bias_gain)
                # in flight the force is thrust: only its long NED mean is gravity's (VQF's correction)
                gn, ge, gd = flight_mode.force_ned
                ln += flight * (gn - ln)
                le += flight * (ge - le)
                ld += flight * (gd - ld)
                horizontal = sqrt(ln * ln + le * le)
                if not from_still:
                    lpn += flight * (gn - lpn)
                    lpe += flight * (ge - lpe)
                    lpd += flight * (gd - lpd)
                k = atan2(horizontal, -ld) / horizontal if horizontal > 1e-12 else 1.0
        if holding:
            gain = bias_gain = 0.0
        if horizontal > 1e-12 or ld > 0.0:
            if horizontal > 1e-12:
                # measured down (−f / |f|) against NED down: the angle between, about the horizontal axis
                # (−le, ln) / horizontal that turns the estimate onto it
                ex, ey = -le * k, ln * k
                step = gain * dt_s
                turn_n, turn_e = step * ex, step * ey
                turn = flight_mode.turn
                turn[0] += turn_n
                turn[1] += turn_e
                if bias_gain:
                    # Mahony's integral in body axes: b −= k_I Rᵀ e Δt, so only the axes the tilt observes move
                    c = -bias_gain * dt_s * _DEG
                    if from_still:
                        # a still period's mean is a measurement of the bias: the integral moves it no further
                        # from there than the bias's own uncertainty allows (its σ grows by the random walk)
                        centre, limit = self._still_bias_dps, BIAS_GATE_SIGMA * sqrt(self.bias_var_dps2)
                    else:
                        centre, limit = _NO_BIAS, BIAS_MAX_DPS
                        tau = self.translation_share
                        if tau:
                            # where the hand moves the board to and fro, τ of the residual comes from the low-pass
                            # alone: the raw force's share carries the hand's acceleration, which the integral, in
                            # body axes, does not average out (BROAD 33 started in motion learnt 2.6 °/s of a
                            # 0.2 °/s bias). Not all of it: the low-pass's lag slows the learning of a real bias
                            lh = sqrt(lpn * lpn + lpe * lpe)
                            lk = atan2(lh, -lpd) / lh if lh > 1e-12 else 1.0
                            ex += tau * (-lpe * lk - ex)
                            ey += tau * (lpn * lk - ey)
                    b00, b01, b02, b10, b11, b12 = r00, r01, r02, r10, r11, r12
                    flight = flight_mode.weight
                    if flight:
                        # in flight the measurement is the 3 s mean, as the body was over those seconds: into
                        # body axes through the rows low-passed alike (VQF's motion bias). Through the rows of
                        # now a yawing vehicle's bias is learnt turned by the low-pass's lag, past 90° the wrong way
                        l00, l01, l02, l10, l11, l12 = self._rows_lp
                        b00 += flight * (l00 - b00)
                        b01 += flight * (l01 - b01)
                        b02 += flight * (l02 - b02)
                        b10 += flight * (l10 - b10)
                        b11 += flight * (l11 - b11)
                        b12 += flight * (l12 - b12)
                    # each axis clamped to ± limit about the centre
                    value = bias_x - centre[0] + c * (b00 * ex + b10 * ey)
                    bias[0] = centre[0] + (limit if value > limit else -limit if value < -limit else value)
                    value = bias_y - centre[1] + c * (b01 * ex + b11 * ey)
                    bias[1] = centre[1] + (limit if value > limit else -limit if value < -limit else value)
                    value = bias_z - centre[2] + c * (b02 * ex + b12 * ey)
                    bias[2] = centre[2] + (limit if value > limit else -limit if value < -limit else value)
            else:
                # exactly upside down: any horizontal axis will do
                turn_n, turn_e = gain * dt_s * math.pi, 0.0
                flight_mode.turn[0] += turn_n
            # the attitude turned by the NED rotation vector (turn_n, turn_e, 0) rad: yaw is never touched
            hx, hy = 0.5 * turn_n, 0.5 * turn_e
            w, x, y, z = w - hx * x - hy * y, x + hx * w + hy * z, y - hx * z + hy * w, z + hx * y - hy * x
            if from_still:
                # the low-passes' memory turns with it: as if they ran in the gyro's own frame (VQF's
                # almost-inertial one), so a correction is not fed back through their lag (that loop rings at a
                # low corner and high gain). Before a still period only as far as the translation's share counts
                # (_step_translation): turned in full there, the phones run with from the first sample are lost
                # (tests/running_phone.py: 1.14 → 1.29 × VQF)
                lowpass.turn(turn_n, turn_e)
                self._slow.turn(turn_n, turn_e)

        # integrate the bias-corrected body rates over the step that ends at this sample: a real gyro's sample
        # is its (filtered) rate over the step before, not the rate at its instant; the trapezoid between
        # samples lags that by half a step (BROAD's fast rotation: 1.54° → 1.21°, docs/estimator.md)
        half_dt_s = self._half_dt_s
        a, b, c = half_dt_s * p, half_dt_s * q, half_dt_s * r
        w, x, y, z = (w - x * a - y * b - z * c, x + w * a + y * c - z * b, y - x * c + w * b + z * a,
                      z + x * b - y * a + w * c)
        norm = 1.0 / sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * norm, x * norm, y * norm, z * norm
        self.q = (w, x, y, z)
        return quaternion_attitude(w, x, y, z, p, q, r)


_NO_BIAS = (0.0, 0.0, 0.0)
