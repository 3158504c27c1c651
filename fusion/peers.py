"""The open AHRS libraries, behind the estimator interface, for side-by-side evaluation.

x-io Fusion (``imufusion``) and ``ahrs`` (Madgwick, Mahony, EKF) are optional
extras (``pip install .[evaluate]``), never dependencies of the gateway.

How each is given a fair chance:
- Its sample rate is set (imufusion defaults to 100 Hz, ``ahrs`` to 100 Hz).
- The gyro bias is removed first: the mean gyro over the flight's still start
  is subtracted from every sample (none of these has a bias state that works
  without a magnetometer; Mahony's integral term stays, as the library has it).
- Each starts from the tilt of the mean accelerometer over that still start,
  as the default estimator does: with rotor vibration one sample's tilt is
  tens of degrees off, and a low gain would take minutes to recover.
- The accelerometer goes in as the gravity direction (minus the specific
  force) in body FRD, which is what each library's NED (or frame-agnostic
  [0, 0, 1]) reference expects, so every quaternion is body FRD → NED.
- Gains are one set for the whole benchmark, chosen by
  ``bench/peer_tuning.py``: a grid on the benchmark's own trials (BROAD and simulated),
  which favours them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, NamedTuple, Sequence

import numpy as np

from fusion.boards import STANDARD_GRAVITY_MS2
from fusion.estimators.base import Attitude, Settings, setting
from fusion.frames import RAD_PER_DEG as _RAD
from fusion.quaternions import quaternion_attitude, tilt_quaternion

_G_MS2 = STANDARD_GRAVITY_MS2


@dataclass(frozen=True)
class PeerSettings(Settings):
    gain: float = setting(0.1, "library units", 0.0, 1e6, "EST_GAIN",
                          "the library's accelerometer gain (Fusion, Madgwick β, Mahony k_P; EKF: acc variance)")
    integral_gain: float = setting(0.0, "1/s²", 0.0, 10.0, "EST_INT_GAIN",
                                   "Mahony's k_I (bias integral); others ignore it")


class StillStart(NamedTuple):
    """Means over the flight's still start: what a user of these libraries would calibrate from."""

    accel_g: tuple[float, float, float]
    gyro_dps: tuple[float, float, float]


class _Peer(ABC):
    """Bias removed, units converted, quaternion turned into the gateway's Attitude."""

    name = ""

    def __init__(self, still: StillStart, rate_hz: float, settings: PeerSettings) -> None:
        self.gyro_bias_dps = tuple(still.gyro_dps)
        self.rate_hz = rate_hz
        self.settings = settings
        self._q = np.array(tilt_quaternion(*still.accel_g))
        self._setup()

    @abstractmethod
    def _setup(self) -> None:
        """Build the library object for the current settings."""

    @abstractmethod
    def _step(self, gyro_rads: np.ndarray, gravity_g: np.ndarray, dt_s: float) -> tuple[float, ...]:
        """One library update; the body FRD → NED quaternion (w, x, y, z)."""

    def update(self, sample: Sequence[float], dt_s: float, railed: int = 0) -> Attitude:
        bx, by, bz = self.gyro_bias_dps
        p, q, r = (sample[3] - bx) * _RAD, (sample[4] - by) * _RAD, (sample[5] - bz) * _RAD
        gravity_g = np.array([-sample[0], -sample[1], -sample[2]])
        w, x, y, z = self._step(np.array([p, q, r]), gravity_g, dt_s)
        return quaternion_attitude(w, x, y, z, p, q, r)


class FusionAhrs(_Peer):
    """x-io Fusion: NED convention, its start-up ramp, acceleration rejection left off (notes: no help).

    Its gyroscope range (which triggers its angular-rate recovery) is the TS2 ADC's span, ±2000 °/s:
    at the IDG-500's rated 500 °/s it would reset itself on every fast BROAD rotation.
    """

    name = "fusion-ahrs"

    def _setup(self) -> None:
        import imufusion
        self._ahrs = imufusion.Ahrs()
        self._ahrs.set_settings(imufusion.AhrsSettings(sample_rate=self.rate_hz, convention=imufusion.CONVENTION_NED,
                                                       gain=self.settings.gain, gyroscope_range=2000.0))
        self._ahrs.set_sample_period(1.0 / self.rate_hz)
        # its start-up ramp would re-level from vibrating samples at gain 10: start levelled instead
        self._ahrs.set_quaternion(self._q)
        self._ahrs.skip_startup()

    def _step(self, gyro_rads: np.ndarray, gravity_g: np.ndarray, dt_s: float) -> tuple[float, ...]:
        if dt_s != 1.0 / self.rate_hz:
            self._ahrs.set_sample_period(dt_s)
        self._ahrs.update_no_magnetometer(gyro_rads / _RAD, gravity_g)
        return tuple(self._ahrs.get_quaternion())


class _AhrsImuPeer(_Peer):
    """An ``ahrs`` filter stepped with ``updateIMU(q, rad/s, m/s², dt)``."""

    _filter: Any

    def _step(self, gyro_rads: np.ndarray, gravity_g: np.ndarray, dt_s: float) -> tuple[float, ...]:
        self._q = self._filter.updateIMU(self._q, gyro_rads, gravity_g * _G_MS2, dt_s)
        return tuple(self._q)


class Madgwick(_AhrsImuPeer):
    name = "madgwick"

    def _setup(self) -> None:
        from ahrs.filters import Madgwick as Library
        self._filter = Library(frequency=self.rate_hz, gain=self.settings.gain)


class Mahony(_AhrsImuPeer):
    name = "mahony"

    def _setup(self) -> None:
        from ahrs.filters import Mahony as Library
        self._filter = Library(frequency=self.rate_hz, k_P=self.settings.gain, k_I=self.settings.integral_gain)


class Ekf(_Peer):
    """``ahrs`` EKF in its NED frame; ``gain`` is its accelerometer noise variance (larger: less trust)."""

    name = "ekf"

    def _setup(self) -> None:
        from ahrs.filters import EKF as Library
        self._filter = Library(frequency=self.rate_hz, frame="NED",
                               noises=[0.3 ** 2, self.settings.gain, 0.8 ** 2])

    def _step(self, gyro_rads: np.ndarray, gravity_g: np.ndarray, dt_s: float) -> tuple[float, ...]:
        self._q = self._filter.update(self._q, gyro_rads, gravity_g * _G_MS2, dt=dt_s)
        return tuple(self._q)


# one gain set for the whole benchmark, from ``bench/peer_tuning.py`` (the lowest geometric
# mean error over one seed of each simulated scenario and the first minute of three BROAD recordings)
TUNED: dict[str, PeerSettings] = {
    FusionAhrs.name: PeerSettings(gain=0.5),
    Madgwick.name: PeerSettings(gain=0.03),
    Mahony.name: PeerSettings(gain=0.3, integral_gain=1e-6),
    Ekf.name: PeerSettings(gain=1.0),
}
PEERS: dict[str, type[_Peer]] = {cls.name: cls for cls in (FusionAhrs, Madgwick, Mahony, Ekf)}
PEER_MODULES = {FusionAhrs.name: "imufusion", Madgwick.name: "ahrs", Mahony.name: "ahrs", Ekf.name: "ahrs"}


def still_start(samples: np.ndarray, t_s: np.ndarray, still_s: float) -> StillStart:
    """Mean accelerometer and gyro over the first ``still_s`` seconds (at least one sample)."""
    still = samples[t_s - t_s[0] <= still_s]
    accel, gyro = still[:, :3].mean(axis=0), still[:, 3:].mean(axis=0)
    return StillStart(tuple(accel.tolist()), tuple(gyro.tolist()))


def make_peer(name: str, still: StillStart, rate_hz: float, settings: PeerSettings | None = None) -> _Peer:
    """A library's filter by its name, tuned; ImportError names the missing extra."""
    try:
        return PEERS[name](still, rate_hz, settings or TUNED[name])
    except ModuleNotFoundError as exc:
        raise ImportError(f"{name} needs the {exc.name} package: pip install 'imu-gateway[evaluate]'") from None
