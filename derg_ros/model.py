"""Quadrotor model: the 12-state rigid body of eqs. (3)-(4) and the motor map (6).

State layout, eq. (4), shape ``(..., 12)``:

=========  ======  ==========================================  =============
slice      symbol  meaning                                     unit, frame
=========  ======  ==========================================  =============
``0:3``    p       position                                    m, world
``3:6``    Theta   roll, pitch, yaw (phi, theta, psi), ZYX      rad
``6:9``    p_dot   velocity                                    m/s, world
``9:12``   omega   angular velocity                            rad/s, body
=========  ======  ==========================================  =============

The attitude is R = R_z(psi) R_y(theta) R_x(phi) (body to world). Motors are numbered as
in (6). Motor voltages are clamped to [U_min, U_max] inside :func:`state_derivative`, so
saturation really changes what the vehicle does.
"""

from __future__ import annotations

import numpy as np

from derg_ros.config import VehicleParams

POS = slice(0, 3)
ATT = slice(3, 6)
VEL = slice(6, 9)
OMEGA = slice(9, 12)
STATE_DIM = 12


def rotation_matrix(euler: np.ndarray) -> np.ndarray:
    """R = R_z(psi) R_y(theta) R_x(phi), body to world.

    Parameters
    ----------
    euler : (..., 3) roll, pitch, yaw [rad].

    Returns
    -------
    (..., 3, 3) rotation matrices.
    """
    cr, cp, cy = np.cos(euler[..., 0]), np.cos(euler[..., 1]), np.cos(euler[..., 2])
    sr, sp, sy = np.sin(euler[..., 0]), np.sin(euler[..., 1]), np.sin(euler[..., 2])
    r = np.empty(euler.shape[:-1] + (3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def euler_from_rotation(r: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotation_matrix` (ZYX), shape (..., 3, 3) -> (..., 3)."""
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def tilt_angle(euler: np.ndarray) -> np.ndarray:
    """Angle between body z and world z [rad], shape (..., 3) -> (...)."""
    return np.arccos(np.clip(np.cos(euler[..., 0]) * np.cos(euler[..., 1]), -1.0, 1.0))


def mixer_matrix(vehicle: VehicleParams) -> np.ndarray:
    """The 4x4 matrix M of eq. (6): u = [T, tau] = M U^2.

    The yaw row uses the torque constant K_tau (the printed matrix repeats K_T there, which
    contradicts the text below (6)).
    """
    kt, kq = vehicle.thrust_constant, vehicle.torque_constant
    a = kt * vehicle.arm_length / np.sqrt(2.0)
    return np.array([
        [kt, kt, kt, kt],
        [-a, -a, a, a],
        [-a, a, a, -a],
        [-kq, kq, -kq, kq],
    ])


def wrench_from_voltages(voltages: np.ndarray, mixer: np.ndarray) -> np.ndarray:
    """Eq. (6): motor voltages U (..., 4) [V] to u = [T, tau_x, tau_y, tau_z] (..., 4)."""
    return (voltages * voltages) @ mixer.T


def voltages_from_wrench(wrench: np.ndarray, mixer_inverse: np.ndarray) -> np.ndarray:
    """Inverse of (6): u (..., 4) to the signed voltages sign(U^2) sqrt(|U^2|) [V].

    A negative entry means the wrench needs a negative squared voltage, which no motor can
    give; keeping the sign lets the DSMs (55)-(56) see how far outside [U_min, U_max] it is.
    """
    sq = wrench @ mixer_inverse.T
    return np.sign(sq) * np.sqrt(np.abs(sq))


def state_derivative(x: np.ndarray, voltages: np.ndarray, vehicle: VehicleParams,
                     mixer: np.ndarray) -> np.ndarray:
    """Right-hand side of eq. (3) with the motor voltages clamped to [U_min, U_max].

    Parameters
    ----------
    x : (..., 12) state, eq. (4).
    voltages : (..., 4) commanded motor voltages [V] (clamped here).
    vehicle : physical parameters.
    mixer : the matrix of (6), from :func:`mixer_matrix`.

    Returns
    -------
    (..., 12) dx/dt.
    """
    return derivative_under_wrench(x, applied_wrench(voltages, vehicle, mixer), vehicle)


def applied_wrench(voltages: np.ndarray, vehicle: VehicleParams,
                   mixer: np.ndarray) -> np.ndarray:
    """Eq. (6) of the voltages clamped to [U_min, U_max]: what the motors give, (..., 4)."""
    return wrench_from_voltages(
        np.clip(voltages, vehicle.motor_voltage_min, vehicle.motor_voltage_max), mixer)


def derivative_under_wrench(x: np.ndarray, u: np.ndarray,
                            vehicle: VehicleParams) -> np.ndarray:
    """Right-hand side of eq. (3) for the applied wrench u = [T, tau] (..., 4)."""
    euler, vel, omega = x[..., ATT], x[..., VEL], x[..., OMEGA]
    phi, theta = euler[..., 0], euler[..., 1]
    cr, sr, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    cy, sy = np.cos(euler[..., 2]), np.sin(euler[..., 2])
    thrust_acc = u[..., 0] / vehicle.mass
    dx = np.empty_like(x)
    dx[..., POS] = vel
    # m p_ddot = T R e3 - m g e3: third column of R (see rotation_matrix).
    dx[..., 6] = thrust_acc * (cy * sp * cr + sy * sr)
    dx[..., 7] = thrust_acc * (sy * sp * cr - cy * sr)
    dx[..., 8] = thrust_acc * (cp * cr) - vehicle.gravity
    # ZYX Euler kinematics from body rates.
    wx, wy, wz = omega[..., 0], omega[..., 1], omega[..., 2]
    tp = sp / cp
    dx[..., 3] = wx + (sr * wy + cr * wz) * tp
    dx[..., 4] = cr * wy - sr * wz
    dx[..., 5] = (sr * wy + cr * wz) / cp
    # J omega_dot = -omega x J omega + tau.
    j = vehicle.inertia
    jw = omega * j
    dx[..., OMEGA] = (u[..., 1:] - cross(omega, jw)) / j
    return dx


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (..., 3); numpy's np.cross costs ~10x more on small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def rk4_step(x: np.ndarray, voltages: np.ndarray, dt: float, vehicle: VehicleParams,
             mixer: np.ndarray) -> np.ndarray:
    """One classical Runge-Kutta step of eq. (3), voltages held over the step.

    The voltages are a zero-order hold, as on the flight controller that updates them once
    per control period; RK4's local error is O(dt^5) while the fastest closed-loop mode of
    the Crazyflie (about 52 rad/s) gives dt * lambda = 0.1 at dt = 2 ms.
    """
    u = applied_wrench(voltages, vehicle, mixer)          # the same at all four stages
    k1 = derivative_under_wrench(x, u, vehicle)
    k2 = derivative_under_wrench(x + 0.5 * dt * k1, u, vehicle)
    k3 = derivative_under_wrench(x + 0.5 * dt * k2, u, vehicle)
    k4 = derivative_under_wrench(x + dt * k3, u, vehicle)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def hover_state(position: np.ndarray, yaw: np.ndarray | float = 0.0) -> np.ndarray:
    """State at rest at ``position`` (..., 3) with heading ``yaw`` [rad]."""
    position = np.asarray(position, dtype=float)
    x = np.zeros(position.shape[:-1] + (STATE_DIM,))
    x[..., POS] = position
    x[..., 5] = yaw
    return x
