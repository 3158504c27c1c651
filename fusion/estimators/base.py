"""The estimator interface every attitude filter implements."""

from __future__ import annotations

from typing import NamedTuple, Protocol, Sequence


class Attitude(NamedTuple):
    """ZYX Euler angles of body FRD in NED (rad) and body rates (rad/s), as MAVLink ATTITUDE."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rollspeed_rads: float
    pitchspeed_rads: float
    yawspeed_rads: float


class Estimator(Protocol):
    """One calibrated sample in, attitude out.

    ``sample`` is ``(ax, ay, az, wx, wy, wz)``: specific force in g and body
    rates in °/s, body FRD; ``dt_s`` is the time since the previous sample on
    the IMU's clock (larger where frames were lost).
    """

    name: str

    def update(self, sample: Sequence[float], dt_s: float) -> Attitude: ...
