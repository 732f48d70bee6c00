"""A second plant: the first-principles model of drone-models' identified Crazyflies.

The paper's plant (:mod:`derg_ros.core.model`) has quadratic motors that answer at once and
no drag. ``drone_models.first_principles.dynamics`` (the library of a university drone
lab, with parameters fitted to real Crazyflie 2.x configurations) adds what a real
Crazyflie has: a thrust and torque polynomial in the rotor speed, a first-order rotor
response that spins up and down at different rates, linear drag in the body frame and the
propellers' gyroscopic torque. This module writes that model, term for term, on the
project's 12-state layout (eq. (4): ZYX Euler angles instead of the library's quaternion)
with the four rotor speeds as four more states, so that it runs compiled in the closed
loop like the paper's plant. ``test/test_identified_plant.py`` checks it against the
library's own function to 1e-9.

Rotor state ``rotor`` (4,): the motors' speeds Omega [rpm], motors numbered as in (6).
The command the motors get is a speed too: the PSC's voltage U, clamped to the plant's
[U_min, U_max] (the voltages of the identified thrust limits, :func:`command_rpm_into`),
through the identified affine map Omega_cmd = a_0 + a_1 U.

The library's attitude kinematics are not taken: its ``quat_dot`` is documented as not to
be integrated. The Euler rates are the paper's (:func:`~derg_ros.core.model.euler_rates`);
position, velocity, body-rate and rotor derivatives are the library's.

The constants are one float vector (:data:`PLANT_SIZE`), made by
:func:`derg_ros.config.plant.identified_plant` from the library's parameter files.
"""

from __future__ import annotations

import numpy as np

from derg_ros.core.compiled import kernel
from derg_ros.core.model import STATE_DIM, euler_rates
from derg_ros.core.rotation import body_from_entries, rotation_entries, world_from_entries

PLANT_MASS = 0
"""m [kg]."""
PLANT_GRAVITY = 1
"""g [m/s^2] (the library's gravity vector is (0, 0, -g))."""
PLANT_INERTIA = 2
"""diag(J) [kg m^2; body], 3 entries."""
PLANT_ARM = 5
"""L [m]: the moment arm of each motor's thrust about the body x and y axes."""
PLANT_PROP_INERTIA = 6
"""I_p [kg m^2]: one propeller's inertia about its axis."""
PLANT_RPM2THRUST = 7
"""(c_0, c_1, c_2): a motor's thrust [N] = c_0 + c_1 Omega + c_2 Omega^2, Omega [rpm]."""
PLANT_RPM2TORQUE = 10
"""(d_0, d_1, d_2): a motor's drag torque [N m] = d_0 + d_1 Omega + d_2 Omega^2."""
PLANT_DRAG = 13
"""diag(D) [kg/s; body]: the drag force is R D R^T p_dot (D's entries are negative)."""
PLANT_ROTOR = 16
"""(k_1, k_2, k_3, k_4) [1/s, 1/(s rpm)]: Omega_dot = k_1 (Omega_cmd - Omega) +
k_2 (Omega_cmd^2 - Omega^2) when spinning up, k_3 and k_4 likewise when spinning down."""
PLANT_VOLT2RPM = 20
"""(a_0, a_1): Omega_cmd [rpm] = a_0 + a_1 U, U [V]."""
PLANT_U_MIN = 22
"""U_min [V]: the voltage of the identified least thrust of a motor."""
PLANT_U_MAX = 23
"""U_max [V]: the voltage of the identified largest thrust of a motor."""
PLANT_MIXING = 24
"""The library's mixing matrix (3, 4), row by row: the signs of each motor in the roll,
pitch and yaw torques."""
PLANT_SIZE = 36
"""Length of the constants vector."""

RPM_TO_RAD = 2.0 * np.pi / 60.0
"""[rad/s per rpm]."""

_entries = kernel(rotation_entries)
_world = kernel(world_from_entries)
_body = kernel(body_from_entries)


@kernel
def motor_polynomial(coefficients: np.ndarray, speed: float) -> float:
    """c_0 + c_1 Omega + c_2 Omega^2 of a motor's speed Omega [rpm] (the thrust [N] or the
    drag torque [N m], by the coefficients given)."""
    return coefficients[0] + coefficients[1] * speed + coefficients[2] * speed ** 2


@kernel
def rotor_acceleration(plant: np.ndarray, command: float, speed: float) -> float:
    """Omega_dot [rpm/s] of one motor at speed Omega [rpm] commanded to Omega_cmd [rpm]:
    the library's spin-up rule when Omega_cmd > Omega, its spin-down rule otherwise."""
    k = plant[PLANT_ROTOR:PLANT_ROTOR + 4]
    if command > speed:
        return k[0] * (command - speed) + k[1] * (command ** 2 - speed ** 2)
    return k[2] * (command - speed) + k[3] * (command ** 2 - speed ** 2)


@kernel
def command_rpm_into(voltages: np.ndarray, plant: np.ndarray, out: np.ndarray) -> None:
    """The motors' speed commands Omega_cmd (4,) [rpm] of the PSC's voltages U (4,) [V],
    each clamped to the plant's [U_min, U_max] first."""
    for j in range(4):
        u = min(max(voltages[j], plant[PLANT_U_MIN]), plant[PLANT_U_MAX])
        out[j] = plant[PLANT_VOLT2RPM] + plant[PLANT_VOLT2RPM + 1] * u


@kernel
def identified_derivative_into(x: np.ndarray, rotor: np.ndarray, command: np.ndarray,
                               force: np.ndarray, plant: np.ndarray, rotor_lag: bool,
                               out: np.ndarray, rotor_out: np.ndarray) -> None:
    """dx/dt (12,) into ``out`` and dOmega/dt (4,) [rpm/s] into ``rotor_out`` of the
    library's first-principles model at state x (12,), rotor speeds ``rotor`` (4,) [rpm],
    speed commands ``command`` (4,) [rpm] and an external force (3,) [N; world].
    ``rotor_lag`` False: the rotors follow their commands at once (the library's call
    without ``rotor_vel``), and ``rotor_out`` is zero."""
    mixing = plant[PLANT_MIXING:PLANT_MIXING + 12].reshape(3, 4)
    thrust, tau_x, tau_y, tau_z, spin, spin_rate = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for j in range(4):
        speed = rotor[j] if rotor_lag else command[j]
        rotor_out[j] = rotor_acceleration(plant, command[j], speed) if rotor_lag else 0.0
        f = motor_polynomial(plant[PLANT_RPM2THRUST:PLANT_RPM2THRUST + 3], speed)
        q = motor_polynomial(plant[PLANT_RPM2TORQUE:PLANT_RPM2TORQUE + 3], speed)
        thrust += f
        tau_x += mixing[0, j] * f
        tau_y += mixing[1, j] * f
        tau_z += mixing[2, j] * q
        spin += mixing[2, j] * (speed * RPM_TO_RAD)
        spin_rate += mixing[2, j] * (rotor_out[j] * RPM_TO_RAD)
    arm, mass = plant[PLANT_ARM], plant[PLANT_MASS]
    r = _entries(x[3], x[4], x[5])
    # m p_ddot = R (0, 0, T) + m g + R D R^T p_dot + F_ext
    bx, by, bz = _body(r, x[6], x[7], x[8])
    dx, dy, dz = _world(r, plant[PLANT_DRAG] * bx, plant[PLANT_DRAG + 1] * by,
                        plant[PLANT_DRAG + 2] * bz)
    out[0], out[1], out[2] = x[6], x[7], x[8]
    out[6] = (r[2] * thrust + dx + force[0]) / mass
    out[7] = (r[5] * thrust + dy + force[1]) / mass
    out[8] = (r[8] * thrust - mass * plant[PLANT_GRAVITY] + dz + force[2]) / mass
    cr, sr, cp, sp = np.cos(x[3]), np.sin(x[3]), np.cos(x[4]), np.sin(x[4])
    wx, wy, wz = x[9], x[10], x[11]
    out[3], out[4], out[5] = euler_rates(cr, sr, cp, sp, wx, wy, wz)
    # J omega_dot = tau_thrust + tau_drag + tau_gyro - omega x J omega (the library's signs)
    ip = plant[PLANT_PROP_INERTIA]
    jx, jy, jz = plant[PLANT_INERTIA], plant[PLANT_INERTIA + 1], plant[PLANT_INERTIA + 2]
    mx = arm * tau_x + ip * (-wy * spin)
    my = arm * tau_y + ip * (-wx * spin)
    mz = tau_z + ip * spin_rate
    out[9] = (mx - (wy * (jz * wz) - wz * (jy * wy))) / jx
    out[10] = (my - (wz * (jx * wx) - wx * (jz * wz))) / jy
    out[11] = (mz - (wx * (jy * wy) - wy * (jx * wx))) / jz


@kernel
def identified_rk4_into(x: np.ndarray, rotor: np.ndarray, voltages: np.ndarray,
                        force: np.ndarray, dt: float, plant: np.ndarray, rotor_lag: bool,
                        x_out: np.ndarray, rotor_next: np.ndarray,
                        scratch: np.ndarray) -> None:
    """One classical Runge-Kutta step over ``dt`` [s] of :func:`identified_derivative_into`
    for the 16 states (x, Omega), the voltages (their speed commands,
    :func:`command_rpm_into`) and the force held over the step; ``scratch`` (6, 16) is
    work space. Writes x (12,) into ``x_out`` and Omega (4,) into ``rotor_next``."""
    command = scratch[5, :4]
    command_rpm_into(voltages, plant, command)
    k = scratch[:4]
    stage = scratch[4]
    for j in range(STATE_DIM):
        stage[j] = x[j]
    for j in range(4):
        stage[STATE_DIM + j] = rotor[j]
    for s in range(4):
        identified_derivative_into(stage[:STATE_DIM], stage[STATE_DIM:], command, force,
                                   plant, rotor_lag, k[s, :STATE_DIM], k[s, STATE_DIM:])
        if s < 3:
            h = dt if s == 2 else 0.5 * dt
            for j in range(STATE_DIM):
                stage[j] = x[j] + h * k[s, j]
            for j in range(4):
                stage[STATE_DIM + j] = rotor[j] + h * k[s, STATE_DIM + j]
    for j in range(STATE_DIM + 4):
        step = (dt / 6.0) * (k[0, j] + 2.0 * k[1, j] + 2.0 * k[2, j] + k[3, j])
        if j < STATE_DIM:
            x_out[j] = x[j] + step
        else:
            rotor_next[j - STATE_DIM] = rotor[j - STATE_DIM] + step


@kernel
def _identified_rk4_rows(x: np.ndarray, rotors: np.ndarray, voltages: np.ndarray, dt: float,
                         constants: np.ndarray, rotor_lag: bool, out: np.ndarray) -> None:
    x_next, rotor_next, work, calm = np.empty(STATE_DIM), np.empty(4), np.empty((6, 16)), \
        np.zeros(3)
    for i in range(x.shape[0]):
        identified_rk4_into(x[i], rotors[i], voltages[i], calm, dt, constants, rotor_lag,
                            x_next, rotor_next, work)
        out[i], rotors[i] = x_next, rotor_next


def identified_rk4_step(x: np.ndarray, rotors: np.ndarray, voltages: np.ndarray, dt: float,
                        constants: np.ndarray, *, rotor_lag: bool = True) -> np.ndarray:
    """One :func:`identified_rk4_into` step of N vehicles: states x (N, 12), voltages
    (N, 4) [V] held over ``dt`` [s], no external force; returns the new states and
    updates the rotor speeds ``rotors`` (N, 4) [rpm] in place."""
    out = np.empty_like(x)
    _identified_rk4_rows(np.ascontiguousarray(x, dtype=np.float64), rotors,
                         np.ascontiguousarray(voltages, dtype=np.float64), float(dt),
                         constants, bool(rotor_lag), out)
    return out
