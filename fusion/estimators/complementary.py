"""The report's named future work (docs/conventions.md §6): a complementary filter with one time constant.

Per axis, ``angle = α (angle + Δt · gyro Euler rate) + (1 − α) · accelerometer
angle`` with ``α = τ / (τ + Δt)``: the integrated gyro high-passed and the
accelerometer angle low-passed at the same corner, ``1 / (2π τ)``. Yaw is
the integrated gyro alone. No gyro-bias state: a bias ``b`` leaves a tilt
error of ``b · τ``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from fusion.estimators.base import Attitude, Settings, setting
from fusion.frames import RAD_PER_DEG as _RAD
from fusion.frames import accel_tilt_rad, euler_rates, wrap_pi


@dataclass(frozen=True)
class ComplementarySettings(Settings):
    time_constant_s: float = setting(1.0, "s", 1e-3, 1e3, "EST_TIME_CONST",
                                     "crossover between accelerometer (slower) and gyro (faster)")


class Complementary:
    """Roll and pitch blended from the accelerometer and the gyro; yaw from the gyro."""

    name = "complementary"

    def __init__(self, settings: ComplementarySettings | None = None) -> None:
        self.settings = settings or ComplementarySettings()
        self._euler_rad: list[float] | None = None

    def configure(self, settings: ComplementarySettings) -> None:
        """A new time constant from the next sample on; the angles carry on."""
        self.settings = settings

    def update(self, sample: Sequence[float], dt_s: float, railed: int = 0) -> Attitude:
        ax, ay, az, wx, wy, wz = sample
        roll_acc, pitch_acc = accel_tilt_rad(ax, ay, az)
        if self._euler_rad is None:
            self._euler_rad = [roll_acc, pitch_acc, 0.0]
        else:
            e = self._euler_rad
            droll, dpitch, dyaw = euler_rates(e[0], e[1], wx * _RAD, wy * _RAD, wz * _RAD)
            tau = self.settings.time_constant_s
            alpha = tau / (tau + dt_s)
            roll_gyro = e[0] + dt_s * droll
            # blend the roll on the short way round ±180°
            e[0] = wrap_pi(roll_gyro + (1.0 - alpha) * wrap_pi(roll_acc - roll_gyro))
            e[1] = alpha * (e[1] + dt_s * dpitch) + (1.0 - alpha) * pitch_acc
            e[2] = wrap_pi(e[2] + dt_s * dyaw)
        roll, pitch, yaw = self._euler_rad
        return Attitude(roll, pitch, yaw, wx * _RAD, wy * _RAD, wz * _RAD)
