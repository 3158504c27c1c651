"""Axis conventions: body FRD, world NED, ZYX Euler angles (as MAVLink uses).

The accelerometer reads specific force, so a level board at rest reads
``az = -1 g`` and ``ax = g sinθ, ay = -g cosθ sinφ, az = -g cosθ cosφ``
(docs/conventions.md §3).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

# Keeps tanθ and 1/cosθ finite near ±90° pitch, where ZYX Euler rates are singular.
_MIN_COS_PITCH = 1e-6
# the one degree ↔ radian factor of the project
RAD_PER_DEG = math.pi / 180.0
DEG_PER_RAD = 180.0 / math.pi


class Attitude(NamedTuple):
    """ZYX Euler angles of body FRD in NED (rad) and body rates (rad/s), as MAVLink ATTITUDE."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rollspeed_rads: float
    pitchspeed_rads: float
    yawspeed_rads: float


def accel_tilt_rad(ax: float, ay: float, az: float) -> tuple[float, float]:
    """(roll, pitch) in rad from specific force (any unit), board still.

    ``pitch = atan2(ax, √(ay² + az²))`` equals the report's ``asin(ax/g)`` at
    1 g but stays defined when vibration takes |a| past 1 g.
    """
    return math.atan2(-ay, -az), math.atan2(ax, math.sqrt(ay * ay + az * az))


def euler_rates(roll: float, pitch: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """Body rates (p, q, r) → Euler rates (φ', θ', ψ') as docs/conventions.md §3 writes them; any angle-rate unit."""
    sr, cr = math.sin(roll), math.cos(roll)
    cp = math.cos(pitch)
    if abs(cp) < _MIN_COS_PITCH:
        cp = math.copysign(_MIN_COS_PITCH, cp)
    tp = math.sin(pitch) / cp
    return p + (sr * q + cr * r) * tp, cr * q - sr * r, (sr * q + cr * r) / cp


def body_rates(roll: np.ndarray, pitch: np.ndarray, droll: np.ndarray, dpitch: np.ndarray,
               dyaw: np.ndarray) -> np.ndarray:
    """Euler rates → body rates (N×3), the inverse of :func:`euler_rates`."""
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    p = droll - sp * dyaw
    q = cr * dpitch + sr * cp * dyaw
    r = -sr * dpitch + cr * cp * dyaw
    return np.stack([p, q, r], axis=-1)


def specific_force_body(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray,
                        accel_ned_g: np.ndarray) -> np.ndarray:
    """Specific force in body axes (N×3, g) for a body accelerating at ``accel_ned_g`` (N×3, g)."""
    f_ned = np.asarray(accel_ned_g, dtype=float) - np.array([0.0, 0.0, 1.0])
    r = dcm_body_to_ned(roll, pitch, yaw)
    return np.einsum("nji,nj->ni", r, f_ned)


def dcm_body_to_ned(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """N×3×3 rotation matrices R with v_ned = R @ v_body, ZYX order."""
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    sy, cy = np.sin(yaw), np.cos(yaw)
    return np.stack([
        np.stack([cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy], axis=-1),
        np.stack([cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy], axis=-1),
        np.stack([-sp, sr * cp, cr * cp], axis=-1),
    ], axis=-2)


def axis_rotations(axis: int, angle_rad: np.ndarray) -> np.ndarray:
    """N×3×3 rotations by ``angle_rad`` about coordinate ``axis`` (0 x, 1 y, 2 z)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    out = np.zeros((len(angle_rad), 3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    out[:, axis, axis] = 1.0
    out[:, i, i], out[:, j, j] = c, c
    out[:, i, j], out[:, j, i] = -s, s
    return out


def wrap_pi(angle_rad: float) -> float:
    """Angle into [-π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def wrap_180(angle_deg: float) -> float:
    """Angle into [-180°, 180°)."""
    return (angle_deg + 180.0) % 360.0 - 180.0
