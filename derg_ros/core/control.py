"""Pre-stabilizing inner-outer loop controller (PSC), eqs. (12)-(15).

One compiled function, :func:`pre_stabilizing_control_into`, serves the simulator
(sim_world, the batched simulator) and the governor, which needs the motor voltages U_j for
(55) and (56); :func:`pre_stabilizing_control` runs it over leading axes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from derg_ros.core.compiled import kernel, lead_of, rows
from derg_ros.core.model import mixer_matrix, rotation_into, voltages_from_wrench_into
from derg_ros.core.params import ControlGains, VehicleParams


class ControlOutput(NamedTuple):
    """What the PSC commands, all with leading shape (...)."""

    thrust: np.ndarray
    """T = ||T^d|| [N], eq. (13), shape (...)."""
    torque: np.ndarray
    """tau [N m; body frame], eq. (15), shape (..., 3)."""
    voltages: np.ndarray
    """Signed motor voltages U_j [V] from the inverse of (6), shape (..., 4), not clamped."""
    thrust_vector: np.ndarray
    """T^d [N; world], eq. (12), shape (..., 3)."""


@dataclass(frozen=True)
class Controller:
    """The PSC's constants: gains, vehicle and the inverse motor map."""

    vehicle: VehicleParams
    gains: ControlGains

    def __post_init__(self) -> None:
        mixer = mixer_matrix(self.vehicle)
        object.__setattr__(self, 'mixer', mixer)
        object.__setattr__(self, 'mixer_inverse', np.linalg.inv(mixer))
        object.__setattr__(self, 'constants', controller_vector(self.vehicle, self.gains))


def controller_vector(vehicle: VehicleParams, gains: ControlGains) -> np.ndarray:
    """The constants the compiled PSC reads, in the order of the ``PSC_*`` indices:
    m [kg], g [m/s^2], k_p [1/s^2], k_d [1/s], diag(K_R) [N m/rad], diag(K_omega)
    [N m s/rad]."""
    return np.array([vehicle.mass, vehicle.gravity, gains.k_p, gains.k_d, *gains.k_r,
                     *gains.k_omega], dtype=np.float64)


PSC_MASS, PSC_GRAVITY, PSC_KP, PSC_KD, PSC_KR, PSC_KOMEGA = 0, 1, 2, 3, 4, 7
"""Indices into :func:`controller_vector` (K_R takes 4-6, K_omega 7-9)."""


@kernel
def desired_thrust_vector_into(p: np.ndarray, p_dot: np.ndarray, p_v: np.ndarray,
                               constants: np.ndarray, out: np.ndarray) -> None:
    """T^d = m (K_P (p^v - p) - K_D p_dot + g e3) [N; world frame], eq. (12), into
    ``out`` (3,). ``constants`` from :func:`controller_vector`."""
    k_p, k_d, mass = constants[PSC_KP], constants[PSC_KD], constants[PSC_MASS]
    for k in range(3):
        out[k] = k_p * (p_v[k] - p[k]) - k_d * p_dot[k]
    out[2] += constants[PSC_GRAVITY]
    for k in range(3):
        out[k] = mass * out[k]


@kernel
def desired_attitude_into(thrust_vector: np.ndarray, yaw: float, thrust: float,
                          out: np.ndarray) -> None:
    """R^d = R_psi R_alpha, section 6.1, of one T^d (3,) [N; world] with ||T^d|| =
    ``thrust`` and heading psi^v = ``yaw`` [rad], into ``out`` (3, 3).

    R_alpha is the minimum rotation (Rodrigues) taking e3 to R_psi^T z^d_B, so that
    R^d e3 = z^d_B = T^d / ||T^d||: the thrust points where (12) asks, and the heading is
    psi^v. (Taken literally, R_psi R_alpha with R_alpha aligning e3 to z^d_B would turn the
    thrust vector by psi about z.) T^d = 0 is taken as pointing up; T^d pointing straight
    down, where Rodrigues is singular, as the half turn about x.
    """
    if thrust > 1e-12:
        z0, z1, c = thrust_vector[0] / thrust, thrust_vector[1] / thrust, \
            thrust_vector[2] / thrust
    else:
        z0, z1, c = 0.0, 0.0, 1.0
    cy, sy = np.cos(yaw), np.sin(yaw)
    wx = cy * z0 + sy * z1
    wy = -sy * z0 + cy * z1
    if (1.0 + c) < 1e-9:                # R_alpha, as scalars a_rc (no array per call)
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = \
            1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0
    else:
        k = 1.0 / max(1.0 + c, 1e-9)
        a00, a01, a02 = 1.0 - wx * wx * k, -wx * wy * k, wx
        a10, a11, a12 = -wx * wy * k, 1.0 - wy * wy * k, wy
        a20, a21, a22 = -wx, -wy, c
    out[0, 0], out[1, 0], out[2, 0] = cy * a00 - sy * a10, sy * a00 + cy * a10, a20
    out[0, 1], out[1, 1], out[2, 1] = cy * a01 - sy * a11, sy * a01 + cy * a11, a21
    out[0, 2], out[1, 2], out[2, 2] = cy * a02 - sy * a12, sy * a02 + cy * a12, a22


@kernel
def attitude_error(r: np.ndarray, r_d: np.ndarray) -> tuple[float, float, float]:
    """e_R = 1/2 (R^dT R - R^T R^d)^vee, eq. (14), of one attitude R (3, 3) against R^d.

    With M = R^dT R, M - M^T is skew and e_R = 1/2 (M_21 - M_12, M_02 - M_20, M_10 - M_01);
    only those six entries of M are formed."""
    def entry(i: int, j: int) -> float:                       # M_ij = sum_k R^d_ki R_kj
        acc = 0.0
        for k in range(3):
            acc += r_d[k, i] * r[k, j]
        return acc

    return (0.5 * (entry(2, 1) - entry(1, 2)), 0.5 * (entry(0, 2) - entry(2, 0)),
            0.5 * (entry(1, 0) - entry(0, 1)))


PSC_OUT_THRUST, PSC_OUT_TORQUE, PSC_OUT_VOLTAGES, PSC_OUT_THRUST_VECTOR = 0, 1, 4, 8
PSC_OUT = 11
PSC_WORK = 18
"""Layout of :func:`pre_stabilizing_control_into`'s output (11,): T, tau (3), U (4),
T^d (3)."""


@kernel
def pre_stabilizing_control_into(x: np.ndarray, v: np.ndarray, constants: np.ndarray,
                                 mixer_inverse: np.ndarray, out: np.ndarray,
                                 work: np.ndarray) -> None:
    """The PSC (12)-(15) of one agent: state x (12,) and applied reference v (4,) to
    ``out`` (11,) = [T (13) [N], tau (15) [N m; body], U_j from the inverse of (6) [V],
    T^d (12) [N; world]] (the ``PSC_OUT_*`` offsets). ``work`` (:data:`PSC_WORK`,) is
    scratch (R^d and R), so that no call allocates."""
    td = out[PSC_OUT_THRUST_VECTOR:PSC_OUT_THRUST_VECTOR + 3]
    desired_thrust_vector_into(x[0:3], x[6:9], v[0:3], constants, td)
    thrust = np.sqrt(td[0] * td[0] + td[1] * td[1] + td[2] * td[2])
    r_d, r = work[0:9].reshape(3, 3), work[9:18].reshape(3, 3)
    desired_attitude_into(td, v[3], thrust, r_d)
    rotation_into(x[3:6], r)
    e_r = attitude_error(r, r_d)
    wrench = out[PSC_OUT_THRUST:PSC_OUT_THRUST + 4]         # [T, tau]: the wrench of (6)
    wrench[0] = thrust
    for k in range(3):
        wrench[1 + k] = (-constants[PSC_KR + k] * e_r[k]
                         - constants[PSC_KOMEGA + k] * x[9 + k])
    voltages_from_wrench_into(wrench, mixer_inverse,
                              out[PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4])


@kernel
def _psc_rows(x: np.ndarray, v: np.ndarray, constants: np.ndarray,
              mixer_inverse: np.ndarray, out: np.ndarray) -> None:
    work = np.empty(PSC_WORK)
    for i in range(x.shape[0]):
        pre_stabilizing_control_into(x[i], v[i], constants, mixer_inverse, out[i], work)


@kernel
def _thrust_vector_rows(p: np.ndarray, p_dot: np.ndarray, p_v: np.ndarray,
                        constants: np.ndarray, out: np.ndarray) -> None:
    for i in range(p.shape[0]):
        desired_thrust_vector_into(p[i], p_dot[i], p_v[i], constants, out[i])


@kernel
def _attitude_rows(thrust_vector: np.ndarray, yaw: np.ndarray, out: np.ndarray) -> None:
    for i in range(thrust_vector.shape[0]):
        t = thrust_vector[i]
        desired_attitude_into(t, yaw[i], np.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]),
                              out[i])


def desired_thrust_vector(p: np.ndarray, p_dot: np.ndarray, p_v: np.ndarray,
                          vehicle: VehicleParams, gains: ControlGains) -> np.ndarray:
    """T^d of (12) over leading axes (:func:`desired_thrust_vector_into`), (..., 3)."""
    lead = lead_of(p, p_dot, p_v, widths=(3, 3, 3))
    flat = [rows(a, lead, 3) for a in (p, p_dot, p_v)]
    out = np.empty_like(flat[0])
    _thrust_vector_rows(*flat, controller_vector(vehicle, gains), out)
    return out.reshape(lead + (3,))


def desired_attitude(thrust_vector: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """R^d of section 6.1 over leading axes (:func:`desired_attitude_into`).

    Parameters
    ----------
    thrust_vector : (..., 3) T^d [N; world].
    yaw : (...) psi^v [rad].

    Returns
    -------
    (..., 3, 3) R^d.
    """
    lead = lead_of(thrust_vector, yaw, widths=(3, 0))
    flat_t = rows(thrust_vector, lead, 3)
    out = np.empty((flat_t.shape[0], 3, 3))
    _attitude_rows(flat_t, rows(yaw, lead).reshape(-1), out)
    return out.reshape(lead + (3, 3))


def pre_stabilizing_control(x: np.ndarray, v: np.ndarray, ctrl: Controller) -> ControlOutput:
    """The PSC over leading axes: state and applied reference to thrust, torques and motor
    voltages (:func:`pre_stabilizing_control_into` on every agent).

    Parameters
    ----------
    x : (..., 12) state, eq. (4).
    v : (..., 4) applied reference [p^v (m, world), psi^v (rad)].
    ctrl : controller constants.

    Returns
    -------
    ControlOutput with T (13), tau (15), U from the inverse of (6) and T^d (12).
    """
    lead = lead_of(x, v, widths=(12, 4))
    flat_x = rows(x, lead, 12)
    out = np.empty((flat_x.shape[0], PSC_OUT))
    _psc_rows(flat_x, rows(v, lead, 4), ctrl.constants,
              ctrl.mixer_inverse, out)
    out = out.reshape(lead + (PSC_OUT,))
    return ControlOutput(out[..., PSC_OUT_THRUST],
                         out[..., PSC_OUT_TORQUE:PSC_OUT_TORQUE + 3],
                         out[..., PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4],
                         out[..., PSC_OUT_THRUST_VECTOR:PSC_OUT_THRUST_VECTOR + 3])
