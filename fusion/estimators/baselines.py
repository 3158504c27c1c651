"""The report's two single-sensor references (docs/conventions.md §6): what fusion must beat."""

from __future__ import annotations

from typing import Sequence

from fusion.estimators.base import Attitude, NoSettings
from fusion.frames import RAD_PER_DEG as _RAD
from fusion.frames import accel_tilt_rad, euler_rates, wrap_pi


class _Untuned:
    """Nothing to tune: ``configure`` only records the (empty) settings."""

    settings: NoSettings

    def configure(self, settings: NoSettings) -> None:
        self.settings = settings


class AccelOnly(_Untuned):
    """Roll and pitch straight from the accelerometer; yaw integrated from the gyro."""

    name = "accel-only"

    def __init__(self, settings: NoSettings | None = None) -> None:
        self.settings = settings or NoSettings()
        self._yaw_rad = 0.0

    def update(self, sample: Sequence[float], dt_s: float, railed: int = 0) -> Attitude:
        ax, ay, az, wx, wy, wz = sample
        roll, pitch = accel_tilt_rad(ax, ay, az)
        self._yaw_rad = wrap_pi(self._yaw_rad + dt_s * euler_rates(roll, pitch, wx, wy, wz)[2] * _RAD)
        return Attitude(roll, pitch, self._yaw_rad, wx * _RAD, wy * _RAD, wz * _RAD)


class GyroOnly(_Untuned):
    """Euler rates integrated from the first sample's accelerometer tilt: drifts with gyro bias."""

    name = "gyro-only"

    def __init__(self, settings: NoSettings | None = None) -> None:
        self.settings = settings or NoSettings()
        self._euler_rad: list[float] | None = None

    def update(self, sample: Sequence[float], dt_s: float, railed: int = 0) -> Attitude:
        ax, ay, az, wx, wy, wz = sample
        if self._euler_rad is None:
            self._euler_rad = [*accel_tilt_rad(ax, ay, az), 0.0]
        else:
            e = self._euler_rad
            rates = euler_rates(e[0], e[1], wx * _RAD, wy * _RAD, wz * _RAD)
            e[0] = wrap_pi(e[0] + dt_s * rates[0])
            e[1] = e[1] + dt_s * rates[1]
            e[2] = wrap_pi(e[2] + dt_s * rates[2])
        roll, pitch, yaw = self._euler_rad
        return Attitude(roll, pitch, yaw, wx * _RAD, wy * _RAD, wz * _RAD)
