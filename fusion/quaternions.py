"""Body FRD → NED unit quaternions (w, x, y, z): from a still accelerometer, and to ZYX Euler angles."""

from __future__ import annotations

import math

from fusion.estimators.base import Attitude


def tilt_quaternion(ax: float, ay: float, az: float, yaw_rad: float = 0.0) -> tuple[float, float, float, float]:
    """The attitude a still accelerometer reads (specific force, any unit), with the given yaw."""
    roll = math.atan2(-ay, -az)
    pitch = math.atan2(ax, math.sqrt(ay * ay + az * az))
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def quaternion_yaw(w: float, x: float, y: float, z: float) -> float:
    """ZYX yaw (rad) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_attitude(w: float, x: float, y: float, z: float, p: float, q: float, r: float) -> Attitude:
    """ZYX Euler angles of a unit quaternion (pitch clamped at ±90°, never NaN), with body rates (rad/s)."""
    sin_pitch = 2.0 * (w * y - z * x)
    sin_pitch = 1.0 if sin_pitch > 1.0 else -1.0 if sin_pitch < -1.0 else sin_pitch
    return Attitude(math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)), math.asin(sin_pitch),
                    quaternion_yaw(w, x, y, z), p, q, r)
