"""Body FRD → NED unit quaternions (w, x, y, z): from ZYX Euler angles or a still accelerometer, and back."""

from __future__ import annotations

import math

from fusion.frames import Attitude


def tilt_quaternion(ax: float, ay: float, az: float, yaw_rad: float = 0.0) -> tuple[float, float, float, float]:
    """The attitude a still accelerometer reads (specific force, any unit), with the given yaw."""
    roll = math.atan2(-ay, -az)
    pitch = math.atan2(ax, math.sqrt(ay * ay + az * az))
    return quaternion_from_euler(roll, pitch, yaw_rad)


def quaternion_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the ZYX rotation body FRD → NED (as MAVLink's ATTITUDE_QUATERNION carries it)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def north_east_rows(w: float, x: float, y: float, z: float) -> tuple[float, float, float, float, float, float]:
    """The north and east rows of the body → NED rotation matrix, R₀₀ R₀₁ R₀₂ R₁₀ R₁₁ R₁₂."""
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x))


def quaternion_yaw(w: float, x: float, y: float, z: float) -> float:
    """ZYX yaw (rad) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_attitude(w: float, x: float, y: float, z: float, p: float, q: float, r: float) -> Attitude:
    """ZYX Euler angles of a unit quaternion (pitch clamped at ±90°, never NaN), with body rates (rad/s)."""
    sin_pitch = 2.0 * (w * y - z * x)
    sin_pitch = 1.0 if sin_pitch > 1.0 else -1.0 if sin_pitch < -1.0 else sin_pitch
    return Attitude(math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)), math.asin(sin_pitch),
                    quaternion_yaw(w, x, y, z), p, q, r)
