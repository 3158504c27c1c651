"""The report's estimator (docs/conventions.md §6): three independent angle/rate Kalman filters.

Each axis has state ``[angle °, rate °/s]``, ``Φ = [[1, Δt], [0, 1]]``,
``H = I`` (yaw: rate only) and measurements ``[accelerometer angle,
gyro Euler rate]``. The report's listing propagated ``P⁻ = Φ P Φ⁻¹ + Q``;
this is the Kalman filter, ``P⁻ = Φ P Φᵀ + Q`` (docs/conventions.md §6, the report's errata).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from fusion.estimators.base import Attitude, Settings, setting
from fusion.frames import DEG_PER_RAD as _DEG
from fusion.frames import RAD_PER_DEG as _RAD
from fusion.frames import accel_tilt_rad, euler_rates, wrap_180


@dataclass(frozen=True)
class AngularKalmanSettings(Settings):
    """The report's tuning, degree units (docs/conventions.md §6)."""

    q_angle_deg2: float = setting(1.02e-5, "deg²", 0.0, 1e4, "EST_Q_ANG",
                                  "process noise of the angle state, per sample")
    q_rate_dps2: float = setting(20.0, "(deg/s)²", 0.0, 1e6, "EST_Q_RATE",
                                 "process noise of the rate state, per sample")
    r_angle_deg2: float = setting(0.030827, "deg²", 1e-9, 1e6, "EST_R_ANG",
                                  "accelerometer angle variance: raise it to trust the accelerometer less")
    r_rate_dps2: float = setting(2.2624, "(deg/s)²", 1e-9, 1e6, "EST_R_RATE", "gyro Euler-rate variance")
    p0: float = setting(0.5, "deg², (deg/s)²", 0.0, 1e6, "EST_P0",
                        "initial variance of both states (applies at the first sample only)")


class AngleRateKalman:
    """One axis, in closed form.

    filterpy's KalmanFilter does the same predict+update in ~60 µs through
    2×2 numpy arrays; at 510 Hz × 3 axes that is 9 % of a core before anything
    else runs. These scalar equations take ~2 µs and agree with filterpy to
    1e-9 (tests/test_estimators.py keeps filterpy as the reference).
    """

    __slots__ = ("angle", "rate", "p00", "p01", "p11", "q0", "q1", "r0", "r1", "wrap")

    def __init__(self, angle0: float, rate0: float, settings: AngularKalmanSettings,
                 wrap: bool = False) -> None:
        self.angle, self.rate = angle0, rate0
        self.p00, self.p01, self.p11 = settings.p0, 0.0, settings.p0
        self.configure(settings)
        self.wrap = wrap

    def configure(self, settings: AngularKalmanSettings) -> None:
        """New noise variances; state and covariance carry on."""
        self.q0, self.q1 = settings.q_angle_deg2, settings.q_rate_dps2
        self.r0, self.r1 = settings.r_angle_deg2, settings.r_rate_dps2

    def _predict(self, dt: float) -> None:
        p01, p11 = self.p01, self.p11
        self.angle += dt * self.rate
        self.p00 += dt * (2.0 * p01 + dt * p11) + self.q0
        self.p01 = p01 + dt * p11
        self.p11 = p11 + self.q1

    def step(self, angle_meas: float, rate_meas: float, dt: float) -> None:
        """Predict over ``dt`` s, then update with an angle (°) and a rate (°/s)."""
        self._predict(dt)
        p00, p01, p11, r0, r1 = self.p00, self.p01, self.p11, self.r0, self.r1
        s00, s11 = p00 + r0, p11 + r1
        det = s00 * s11 - p01 * p01
        k00 = (p00 * s11 - p01 * p01) / det
        k01 = p01 * r0 / det
        k10 = p01 * r1 / det
        k11 = (p11 * s00 - p01 * p01) / det
        y0 = angle_meas - self.angle
        if self.wrap:
            y0 = wrap_180(y0)
        y1 = rate_meas - self.rate
        self.angle += k00 * y0 + k01 * y1
        self.rate += k10 * y0 + k11 * y1
        if self.wrap:
            self.angle = wrap_180(self.angle)
        self.p00 = p00 - (k00 * p00 + k01 * p01)
        self.p01 = p01 - (k00 * p01 + k01 * p11)
        self.p11 = p11 - (k10 * p01 + k11 * p11)

    def step_rate_only(self, rate_meas: float, dt: float) -> None:
        """Predict, then update with a rate (°/s) alone: ``H = [0, 1]`` (yaw)."""
        self._predict(dt)
        p01, p11 = self.p01, self.p11
        s = p11 + self.r1
        k0, k1 = p01 / s, p11 / s
        y = rate_meas - self.rate
        self.angle += k0 * y
        self.rate += k1 * y
        if self.wrap:
            self.angle = wrap_180(self.angle)
        self.p00 -= k0 * p01
        self.p01 = p01 - k0 * p11
        self.p11 = p11 - k1 * p11


class AngularKalman:
    """Roll and pitch from accelerometer angle + gyro; yaw from the gyro alone (it drifts).

    The Euler rates fed to the filters come from the body rates through the
    equations of docs/conventions.md §3 at the current estimate; the published body rates are the
    calibrated gyro's (less noisy than the filters' rate states).
    """

    name = "angular-kalman"

    def __init__(self, settings: AngularKalmanSettings | None = None) -> None:
        self.settings = settings or AngularKalmanSettings()
        self._axes: tuple[AngleRateKalman, AngleRateKalman, AngleRateKalman] | None = None

    def configure(self, settings: AngularKalmanSettings) -> None:
        """New tuning from the next sample on, without restarting the filters."""
        self.settings = settings
        for axis in self._axes or ():
            axis.configure(settings)

    def update(self, sample: Sequence[float], dt_s: float, railed: int = 0) -> Attitude:
        ax, ay, az, wx, wy, wz = sample
        roll_acc, pitch_acc = accel_tilt_rad(ax, ay, az)
        roll_acc *= _DEG
        pitch_acc *= _DEG
        if self._axes is None:
            droll, dpitch, dyaw = euler_rates(roll_acc * _RAD, pitch_acc * _RAD, wx, wy, wz)
            s = self.settings
            self._axes = (AngleRateKalman(roll_acc, droll, s, wrap=True),
                          AngleRateKalman(pitch_acc, dpitch, s),
                          AngleRateKalman(0.0, dyaw, s, wrap=True))
        else:
            roll_f, pitch_f, yaw_f = self._axes
            droll, dpitch, dyaw = euler_rates(roll_f.angle * _RAD, pitch_f.angle * _RAD, wx, wy, wz)
            roll_f.step(roll_acc, droll, dt_s)
            pitch_f.step(pitch_acc, dpitch, dt_s)
            yaw_f.step_rate_only(dyaw, dt_s)
        roll_f, pitch_f, yaw_f = self._axes
        return Attitude(roll_f.angle * _RAD, pitch_f.angle * _RAD, yaw_f.angle * _RAD,
                        wx * _RAD, wy * _RAD, wz * _RAD)
