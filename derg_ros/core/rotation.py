"""Attitude conventions, written once: ZYX Euler angles, the rotation matrix, quaternions.

R = R_z(psi) R_y(theta) R_x(phi) takes body-frame vectors to the world frame (the paper's
section 3: roll phi, pitch theta, yaw psi [rad]). The model's compiled kernels
(:mod:`derg_ros.core.model`, which compiles :func:`rotation_entries`) and the message codecs
(:mod:`derg_msgs_py.codecs`: the quaternion of a pose, the body-frame twist of an odometry)
use these functions and no other copy of the formulas.

The angle functions use numpy's ``cos`` and ``sin``: they take scalars or arrays of one
shape alike, and numba compiles them as they are. No rclpy and no numba here, so the
codecs import them without the compiler.
"""

from __future__ import annotations

import math

import numpy as np


def rotation_entries(roll: float, pitch: float, yaw: float) -> tuple:
    """The nine entries of R (body to world), row by row: (R_00, R_01, R_02, R_10, ...,
    R_22). Scalars, or arrays of one shape (each entry then has that shape)."""
    cr, cp, cy = np.cos(roll), np.cos(pitch), np.cos(yaw)
    sr, sp, sy = np.sin(roll), np.sin(pitch), np.sin(yaw)
    return (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr)


def world_from_entries(r: tuple, u_x: float, u_y: float, u_z: float) -> tuple:
    """R u for R given by its :func:`rotation_entries` ``r``."""
    return (r[0] * u_x + r[1] * u_y + r[2] * u_z, r[3] * u_x + r[4] * u_y + r[5] * u_z,
            r[6] * u_x + r[7] * u_y + r[8] * u_z)


def body_from_entries(r: tuple, v_x: float, v_y: float, v_z: float) -> tuple:
    """R^T v for R given by its :func:`rotation_entries` ``r``."""
    return (r[0] * v_x + r[3] * v_y + r[6] * v_z, r[1] * v_x + r[4] * v_y + r[7] * v_z,
            r[2] * v_x + r[5] * v_y + r[8] * v_z)


def world_from_body(roll: float, pitch: float, yaw: float, u_x: float, u_y: float,
                    u_z: float) -> tuple:
    """R u: a body-frame vector u (a twist's linear part [m/s]) in the world frame."""
    return world_from_entries(rotation_entries(roll, pitch, yaw), u_x, u_y, u_z)


def body_from_world(roll: float, pitch: float, yaw: float, v_x: float, v_y: float,
                    v_z: float) -> tuple:
    """R^T v: a world-frame vector v (a velocity [m/s]) in the body frame."""
    return body_from_entries(rotation_entries(roll, pitch, yaw), v_x, v_y, v_z)


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple:
    """(x, y, z, w) of R; scalars or arrays of one shape."""
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` [rad] about z (a reference's attitude)."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def unit_quaternion(x: float, y: float, z: float, w: float
                    ) -> tuple[float, float, float, float]:
    """(x, y, z, w) divided by its norm; four NaNs for a zero or non-finite quaternion (one
    that holds no rotation). Scalars (numba compiles it as it is)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-9:
        return math.nan, math.nan, math.nan, math.nan
    return x / n, y / n, z / n, w / n


def euler_of_unit_quaternion(x: float, y: float, z: float, w: float
                             ) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a unit quaternion (x, y, z, w). Scalars (numba compiles
    it as it is)."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def euler_from_quaternion(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a quaternion (x, y, z, w), normalised first
    (:func:`unit_quaternion`, :func:`euler_of_unit_quaternion`).

    Raises ValueError for a zero or non-finite quaternion (a message that holds no
    rotation).
    """
    ux, uy, uz, uw = unit_quaternion(x, y, z, w)
    if math.isnan(uw):
        raise ValueError(f'quaternion {(x, y, z, w)} is not a rotation')
    return euler_of_unit_quaternion(ux, uy, uz, uw)


def euler_from_rotation(r: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) of rotation matrices R, (..., 3, 3) -> (..., 3)."""
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def tilt_of(roll: float | np.ndarray, pitch: float | np.ndarray) -> float | np.ndarray:
    """Angle between body z and world z [rad] of ZYX Euler angles: arccos(R_22), with
    R_22 = cos(roll) cos(pitch) clipped to [-1, 1] against rounding; NaN stays NaN.
    Scalars or arrays of one shape (numba compiles it as it is)."""
    return np.arccos(np.minimum(np.maximum(np.cos(roll) * np.cos(pitch), -1.0), 1.0))


def tilt_angle(euler: np.ndarray) -> np.ndarray:
    """:func:`tilt_of` of Euler angles (..., 3) -> (...) [rad]."""
    return tilt_of(euler[..., 0], euler[..., 1])
