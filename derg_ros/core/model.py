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

The attitude is R = R_z(psi) R_y(theta) R_x(phi) (body to world, :mod:`derg_ros.core.rotation`).
Motors are numbered as in (6). Motor voltages are clamped to [U_min, U_max] inside
:func:`applied_wrench_into`, so saturation really changes what the vehicle does. Each
equation is one compiled function on one agent (:mod:`derg_ros.core.compiled`); the public ones
take any leading axes.
"""

from __future__ import annotations

import numpy as np

from derg_ros.core.compiled import inline_kernel, kernel, lead_of, rows
from derg_ros.core.params import VehicleParams
from derg_ros.core.rotation import rotation_entries

POS = slice(0, 3)
ATT = slice(3, 6)
VEL = slice(6, 9)
OMEGA = slice(9, 12)
STATE_DIM = 12


_rotation_entries = kernel(rotation_entries)
"""R of ZYX angles (:func:`derg_ros.core.rotation.rotation_entries`), compiled."""


@kernel
def body_z(euler: np.ndarray) -> tuple[float, float, float]:
    """R e3, the third column of :func:`rotation_into` (the thrust direction in the world)."""
    r = _rotation_entries(euler[0], euler[1], euler[2])
    return r[2], r[5], r[8]


@kernel
def rotation_into(euler: np.ndarray, out: np.ndarray) -> None:
    """R = R_z(psi) R_y(theta) R_x(phi), body to world, of one attitude (3,) into
    ``out`` (3, 3)."""
    r = _rotation_entries(euler[0], euler[1], euler[2])
    out[0, 0], out[0, 1], out[0, 2] = r[0], r[1], r[2]
    out[1, 0], out[1, 1], out[1, 2] = r[3], r[4], r[5]
    out[2, 0], out[2, 1], out[2, 2] = r[6], r[7], r[8]


@kernel
def _rotation_rows(euler: np.ndarray, out: np.ndarray) -> None:
    for i in range(euler.shape[0]):
        rotation_into(euler[i], out[i])


def rotation_matrix(euler: np.ndarray) -> np.ndarray:
    """R = R_z(psi) R_y(theta) R_x(phi), body to world (:func:`rotation_into`).

    Parameters
    ----------
    euler : (..., 3) roll, pitch, yaw [rad].

    Returns
    -------
    (..., 3, 3) rotation matrices.
    """
    flat = rows(euler, np.shape(euler)[:-1], 3)
    out = np.empty((flat.shape[0], 3, 3))
    _rotation_rows(flat, out)
    return out.reshape(np.shape(euler)[:-1] + (3, 3))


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


@kernel
def wrench_from_voltages_into(voltages: np.ndarray, mixer: np.ndarray,
                              out: np.ndarray) -> None:
    """Eq. (6): motor voltages U (4,) [V] to u = [T, tau_x, tau_y, tau_z] (4,) in ``out``."""
    for a in range(4):
        acc = 0.0
        for j in range(4):
            acc += mixer[a, j] * (voltages[j] * voltages[j])
        out[a] = acc


@kernel
def voltages_from_wrench_into(wrench: np.ndarray, mixer_inverse: np.ndarray,
                              out: np.ndarray) -> None:
    """Inverse of (6): u (4,) to the signed voltages sign(U^2) sqrt(|U^2|) [V] in ``out``.

    A negative entry means the wrench needs a negative squared voltage, which no motor can
    give; keeping the sign lets the DSMs (55)-(56) see how far outside [U_min, U_max] it is.
    """
    for j in range(4):
        sq = 0.0
        for a in range(4):
            sq += mixer_inverse[j, a] * wrench[a]
        out[j] = np.sign(sq) * np.sqrt(np.abs(sq))


@kernel
def _wrench_rows(voltages: np.ndarray, mixer: np.ndarray, out: np.ndarray) -> None:
    for i in range(voltages.shape[0]):
        wrench_from_voltages_into(voltages[i], mixer, out[i])


@kernel
def _voltage_rows(wrench: np.ndarray, mixer_inverse: np.ndarray, out: np.ndarray) -> None:
    for i in range(wrench.shape[0]):
        voltages_from_wrench_into(wrench[i], mixer_inverse, out[i])


def wrench_from_voltages(voltages: np.ndarray, mixer: np.ndarray) -> np.ndarray:
    """Eq. (6) over leading axes: U (..., 4) [V] to u (..., 4)."""
    flat = rows(voltages, np.shape(voltages)[:-1], 4)
    out = np.empty_like(flat)
    _wrench_rows(flat, rows(mixer, (4,), 4), out)
    return out.reshape(np.shape(voltages))


def voltages_from_wrench(wrench: np.ndarray, mixer_inverse: np.ndarray) -> np.ndarray:
    """Inverse of (6) over leading axes: u (..., 4) to signed U (..., 4) [V]."""
    flat = rows(wrench, np.shape(wrench)[:-1], 4)
    out = np.empty_like(flat)
    _voltage_rows(flat, rows(mixer_inverse, (4,), 4), out)
    return out.reshape(np.shape(wrench))


def vehicle_vector(vehicle: VehicleParams) -> np.ndarray:
    """The constants the compiled model reads, in the order of the ``VEHICLE_*`` indices:
    m [kg], g [m/s^2], diag(J) [kg m^2], U_min, U_max [V]."""
    return np.array([vehicle.mass, vehicle.gravity, *vehicle.inertia,
                     vehicle.motor_voltage_min, vehicle.motor_voltage_max], dtype=np.float64)


VEHICLE_MASS, VEHICLE_GRAVITY, VEHICLE_INERTIA, VEHICLE_U_MIN, VEHICLE_U_MAX = 0, 1, 2, 5, 6
"""Indices into :func:`vehicle_vector` (the inertia takes 2, 3, 4)."""
VEHICLE_SIZE = 7
"""Length of :func:`vehicle_vector`."""


@kernel
def applied_wrench_into(voltages: np.ndarray, vehicle: np.ndarray, mixer: np.ndarray,
                        out: np.ndarray) -> None:
    """Eq. (6) of the voltages clamped to [U_min, U_max]: what the motors give, (4,)."""
    for a in range(4):
        out[a] = 0.0
    for j in range(4):
        u = min(max(voltages[j], vehicle[VEHICLE_U_MIN]), vehicle[VEHICLE_U_MAX])
        for a in range(4):
            out[a] += mixer[a, j] * (u * u)


@inline_kernel
def euler_rates(cr: float, sr: float, cp: float, sp: float, wx: float, wy: float,
                wz: float) -> tuple[float, float, float]:
    """ZYX Euler kinematics, eq. (3): (phi_dot, theta_dot, psi_dot) [rad/s] of the body
    rates omega = (wx, wy, wz) [rad/s; body], with cr, sr = cos, sin of roll and cp, sp =
    cos, sin of pitch."""
    tp = sp / cp
    return wx + (sr * wy + cr * wz) * tp, cr * wy - sr * wz, (sr * wy + cr * wz) / cp


@kernel
def derivative_under_wrench_into(x: np.ndarray, u: np.ndarray, force: np.ndarray,
                                 vehicle: np.ndarray, out: np.ndarray) -> None:
    """Right-hand side of eq. (3) for state x (12,), applied wrench u = [T, tau] (4,) and
    an external force ``force`` (3,) [N, world] on the centre of mass (wind; zeros in the
    paper's model), into ``out`` (12,). ``vehicle`` from :func:`vehicle_vector`."""
    phi, theta = x[3], x[4]
    cr, sr, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    zx, zy, zz = body_z(x[3:6])
    thrust_acc = u[0] / vehicle[VEHICLE_MASS]
    out[0], out[1], out[2] = x[6], x[7], x[8]
    # m p_ddot = T R e3 - m g e3 + F_ext
    mass = vehicle[VEHICLE_MASS]
    out[6] = thrust_acc * zx + force[0] / mass
    out[7] = thrust_acc * zy + force[1] / mass
    out[8] = thrust_acc * zz - vehicle[VEHICLE_GRAVITY] + force[2] / mass
    out[3], out[4], out[5] = euler_rates(cr, sr, cp, sp, x[9], x[10], x[11])
    wx, wy, wz = x[9], x[10], x[11]
    # J omega_dot = -omega x J omega + tau.
    jx, jy, jz = (vehicle[VEHICLE_INERTIA], vehicle[VEHICLE_INERTIA + 1],
                  vehicle[VEHICLE_INERTIA + 2])
    out[9] = (u[1] - (wy * (jz * wz) - wz * (jy * wy))) / jx
    out[10] = (u[2] - (wz * (jx * wx) - wx * (jz * wz))) / jy
    out[11] = (u[3] - (wx * (jy * wy) - wy * (jx * wx))) / jz


@kernel
def rk4_into(x: np.ndarray, voltages: np.ndarray, force: np.ndarray, dt: float,
             vehicle: np.ndarray, mixer: np.ndarray, out: np.ndarray,
             scratch: np.ndarray) -> None:
    """One classical Runge-Kutta step of eq. (3) for one agent, voltages and the external
    force (3,) [N, world] held over the step (:func:`rk4_step`); ``scratch`` (6, 12) is
    work space."""
    u = scratch[5, :4]
    applied_wrench_into(voltages, vehicle, mixer, u)      # the same at all four stages
    k1, k2, k3, k4, stage = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]
    derivative_under_wrench_into(x, u, force, vehicle, k1)
    for j in range(12):
        stage[j] = x[j] + 0.5 * dt * k1[j]
    derivative_under_wrench_into(stage, u, force, vehicle, k2)
    for j in range(12):
        stage[j] = x[j] + 0.5 * dt * k2[j]
    derivative_under_wrench_into(stage, u, force, vehicle, k3)
    for j in range(12):
        stage[j] = x[j] + dt * k3[j]
    derivative_under_wrench_into(stage, u, force, vehicle, k4)
    for j in range(12):
        out[j] = x[j] + (dt / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@kernel
def _derivative_rows(x: np.ndarray, voltages: np.ndarray, vehicle: np.ndarray,
                     mixer: np.ndarray, out: np.ndarray) -> None:
    u, calm = np.empty(4), np.zeros(3)
    for i in range(x.shape[0]):
        applied_wrench_into(voltages[i], vehicle, mixer, u)
        derivative_under_wrench_into(x[i], u, calm, vehicle, out[i])


@kernel
def _rk4_rows(x: np.ndarray, voltages: np.ndarray, dt: float, vehicle: np.ndarray,
              mixer: np.ndarray, out: np.ndarray) -> None:
    scratch, calm = np.empty((6, STATE_DIM)), np.zeros(3)
    for i in range(x.shape[0]):
        rk4_into(x[i], voltages[i], calm, dt, vehicle, mixer, out[i], scratch)


def _state_and_voltages(x: np.ndarray, voltages: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    lead = lead_of(x, voltages, widths=(STATE_DIM, 4))
    return rows(x, lead, STATE_DIM), rows(voltages, lead, 4), lead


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
    flat_x, flat_u, lead = _state_and_voltages(x, voltages)
    out = np.empty_like(flat_x)
    _derivative_rows(flat_x, flat_u, vehicle_vector(vehicle),
                     rows(mixer, (4,), 4), out)
    return out.reshape(lead + (STATE_DIM,))


def rk4_step(x: np.ndarray, voltages: np.ndarray, dt: float, vehicle: VehicleParams,
             mixer: np.ndarray) -> np.ndarray:
    """One classical Runge-Kutta step of eq. (3), voltages held over the step.

    The voltages are a zero-order hold, as on the flight controller that updates them once
    per control period; RK4's local error is O(dt^5) while the fastest closed-loop mode of
    the Crazyflie (about 52 rad/s) gives dt * lambda = 0.1 at dt = 2 ms. Shapes (..., 12)
    and (..., 4); the agents are stepped in compiled code (:func:`rk4_into`).
    """
    flat_x, flat_u, lead = _state_and_voltages(x, voltages)
    out = np.empty_like(flat_x)
    _rk4_rows(flat_x, flat_u, float(dt), vehicle_vector(vehicle),
              rows(mixer, (4,), 4), out)
    return out.reshape(lead + (STATE_DIM,))


def hover_state(position: np.ndarray, yaw: np.ndarray | float = 0.0) -> np.ndarray:
    """State at rest at ``position`` (..., 3) with heading ``yaw`` [rad]."""
    position = np.asarray(position, dtype=float)
    x = np.zeros(position.shape[:-1] + (STATE_DIM,))
    x[..., POS] = position
    x[..., 5] = yaw
    return x
