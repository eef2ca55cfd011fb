"""Rotations: scalar-first quaternions (body FRD relative to NED) and ZYX Euler angles, rad.

Scalar functions for the control loop, and ``*_array`` versions of them on numpy arrays of
many attitudes (recorded flights).
"""

from __future__ import annotations

import math

import numpy as np


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi], rad."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles to a scalar-first unit quaternion (w, x, y, z)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_euler(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """Scalar-first quaternion to ZYX Euler angles (roll, pitch, yaw), rad.

    The quaternion need not be exactly unit length (it is normalised here).
    """
    n = _sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if n == 0.0 or not _isfinite(n):
        raise ValueError("quaternion has zero or non-finite norm")
    w, i, j, k = qw / n, qx / n, qy / n, qz / n
    s = 2.0 * (w * j - k * i)
    return (
        _atan2(2.0 * (w * i + j * k), 1.0 - 2.0 * (i * i + j * j)),
        _asin(-1.0 if s < -1.0 else 1.0 if s > 1.0 else s),
        _atan2(2.0 * (w * k + i * j), 1.0 - 2.0 * (j * j + k * k)),
    )


_sqrt, _isfinite, _atan2, _asin = math.sqrt, math.isfinite, math.atan2, math.asin


def wrap_pi_array(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles to (-pi, pi], rad: :func:`wrap_pi` of every element."""
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def quat_to_euler_array(q: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4) w, x, y, z -> roll, pitch, yaw (N, 3) ZYX, rad, wrapped.

    :func:`quat_to_euler` of every row (a zero quaternion is taken as it is, not refused).
    """
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    n = np.linalg.norm(q, axis=1, keepdims=True)
    n[n == 0.0] = 1.0
    w, x, y, z = (q / n).T
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return wrap_pi_array(np.column_stack([roll, pitch, yaw]))


def euler_to_quat_array(e: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (N, 3) ZYX, rad -> quaternions (N, 4) w, x, y, z: :func:`euler_to_quat` per row, signed so that w >= 0."""
    e = np.asarray(e, dtype=float).reshape(-1, 3)
    cr, sr = np.cos(e[:, 0] / 2), np.sin(e[:, 0] / 2)
    cp, sp = np.cos(e[:, 1] / 2), np.sin(e[:, 1] / 2)
    cy, sy = np.cos(e[:, 2] / 2), np.sin(e[:, 2] / 2)
    q = np.column_stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )
    q[q[:, 0] < 0] *= -1.0
    return q


def quat_error_angle(q_sp: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation angle between two attitudes (N, 4) each, rad in [0, pi] (sign-invariant)."""
    a = np.asarray(q_sp, dtype=float).reshape(-1, 4)
    b = np.asarray(q, dtype=float).reshape(-1, 4)
    na = np.linalg.norm(a, axis=1)
    nb = np.linalg.norm(b, axis=1)
    dot = np.abs(np.sum(a * b, axis=1)) / np.where(na * nb == 0, 1.0, na * nb)
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
