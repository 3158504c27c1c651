"""VQF (``vqf`` package, MIT, C++ core) behind the estimator interface, with its published defaults.

D. Laidig, T. Seel, "VQF: Highly Accurate IMU Orientation Estimation with
Bias Estimation and Magnetic Disturbance Rejection", Information Fusion 91,
2023. The 6-axis filter: gyro strapdown, the accelerometer's inclination
correction in an almost-inertial frame through a 2nd-order low-pass (3 s),
a small Kalman filter for the gyro bias at rest and in motion (clipped at
±2 °/s), a rest detector. docs/estimator.md sets it beside the default.

Units and frames: VQF takes rad/s and m/s² (specific force) and returns the
sensor → earth quaternion of a z-up earth frame with an arbitrary heading;
turned 180° about that frame's x axis it is body FRD → NED. The library runs
at one fixed sample period (the first sample's); where frames were lost
(a longer ``dt_s``) the gyro is integrated over the missing periods too.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from fusion.boards import STANDARD_GRAVITY_MS2
from fusion.estimators.base import Attitude, NoSettings
from fusion.frames import RAD_PER_DEG as _RAD
from fusion.quaternions import quaternion_attitude


class Vqf:
    """Roll, pitch and yaw from VQF's 6-axis quaternion; rates are the gyro less VQF's bias estimate."""

    name = "vqf"
    summary = "VQF 2 (Laidig and Seel, the vqf package) with its published defaults, the benchmark's yardstick"

    def __init__(self, settings: NoSettings | None = None) -> None:
        self.settings = settings or NoSettings()
        self._vqf: Any = None
        self._ts = 0.0

    def configure(self, settings: NoSettings) -> None:
        """Nothing to tune: VQF runs with the defaults its authors published."""
        self.settings = settings

    @property
    def gyro_bias_dps(self) -> tuple[float, float, float]:
        """VQF's gyro-bias estimate (°/s), body FRD; zeros before the first sample."""
        if self._vqf is None:
            return 0.0, 0.0, 0.0
        bias = self._vqf.getBiasEstimate()[0] / _RAD
        return float(bias[0]), float(bias[1]), float(bias[2])

    def update(self, sample: Sequence[float], dt_s: float, railed: int = 0) -> Attitude:
        gyr = np.array((sample[3] * _RAD, sample[4] * _RAD, sample[5] * _RAD))
        acc = np.array((sample[0] * STANDARD_GRAVITY_MS2, sample[1] * STANDARD_GRAVITY_MS2,
                        sample[2] * STANDARD_GRAVITY_MS2))
        f = self._vqf
        if f is None:
            from vqf import VQF
            self._ts = dt_s
            f = self._vqf = VQF(dt_s)
        else:
            # lost frames: the gyro turned the body during the missing periods as well
            for _ in range(round(dt_s / self._ts) - 1):
                f.updateGyr(gyr)
        f.update(gyr, acc)
        w, x, y, z = f.getQuat6D()
        bias = f.getBiasEstimate()[0]
        # 180° about the earth frame's x: z up → NED (heading stays arbitrary, as VQF's is)
        return quaternion_attitude(-x, w, -z, y, gyr[0] - bias[0], gyr[1] - bias[1], gyr[2] - bias[2])
