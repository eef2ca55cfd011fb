"""Rotations: scalar-first quaternions (body FRD relative to NED) and ZYX Euler angles, rad.

Scalar functions for the control loop (:func:`quat_to_euler` and :func:`wrap_pi` compiled, in
:mod:`sitl_bridge.core._kernels`), and ``*_array`` versions of them on numpy arrays of
many attitudes (recorded flights).
"""

from __future__ import annotations

import math

import numpy as np

# Compiled (Cython): the estimator's update calls them once per IMU sample; one implementation.
from sitl_bridge.core.compiled import load_kernels

_k = load_kernels("sitl_bridge.core._kernels")
quat_to_euler, wrap_pi = _k.quat_to_euler, _k.wrap_pi

__all__ = [
    "euler_to_quat", "euler_to_quat_array", "quat_error_angle", "quat_to_euler", "quat_to_euler_array", "wrap_pi",
    "wrap_pi_array",
]  # fmt: skip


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
