"""Pre-stabilizing inner-outer loop controller (PSC), eqs. (12)-(15).

One function, :func:`pre_stabilizing_control`, serves the simulator (sim_world, the batched
simulator) and the governor, which needs the motor voltages U_j for (55) and (56).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from derg_ros.config import ControlGains, VehicleParams
from derg_ros.model import (
    ATT,
    OMEGA,
    POS,
    VEL,
    mixer_matrix,
    rotation_matrix,
    voltages_from_wrench,
)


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


def desired_thrust_vector(p: np.ndarray, p_dot: np.ndarray, p_v: np.ndarray,
                          vehicle: VehicleParams, gains: ControlGains) -> np.ndarray:
    """T^d = m (K_P (p^v - p) - K_D p_dot + g e3) [N; world frame], eq. (12). Shape (..., 3)."""
    td = gains.k_p * (p_v - p) - gains.k_d * p_dot
    td[..., 2] += vehicle.gravity
    return vehicle.mass * td


def desired_attitude(thrust_vector: np.ndarray, yaw: np.ndarray,
                     thrust: np.ndarray | None = None) -> np.ndarray:
    """R^d = R_psi R_alpha, section 6.1.

    R_alpha is the minimum rotation (Rodrigues) taking e3 to R_psi^T z^d_B, so that
    R^d e3 = z^d_B = T^d / ||T^d||: the thrust points where (12) asks, and the heading is
    psi^v. (Taken literally, R_psi R_alpha with R_alpha aligning e3 to z^d_B would turn the
    thrust vector by psi about z.)

    Parameters
    ----------
    thrust_vector : (..., 3) T^d [N; world].
    yaw : (...) psi^v [rad].
    thrust : (...) ||T^d|| when the caller has it already (the PSC does).

    Returns
    -------
    (..., 3, 3) R^d.
    """
    norm = np.linalg.norm(thrust_vector, axis=-1) if thrust is None else thrust
    safe = np.where(norm > 1e-12, norm, 1.0)
    z = thrust_vector / safe[..., None]
    z = np.where((norm > 1e-12)[..., None], z, np.array([0.0, 0.0, 1.0]))
    cy, sy = np.cos(yaw), np.sin(yaw)
    wx = cy * z[..., 0] + sy * z[..., 1]
    wy = -sy * z[..., 0] + cy * z[..., 1]
    c = z[..., 2]
    k = 1.0 / np.maximum(1.0 + c, 1e-9)
    r_alpha = np.empty(z.shape[:-1] + (3, 3))
    r_alpha[..., 0, 0] = 1.0 - wx * wx * k
    r_alpha[..., 0, 1] = -wx * wy * k
    r_alpha[..., 0, 2] = wx
    r_alpha[..., 1, 0] = -wx * wy * k
    r_alpha[..., 1, 1] = 1.0 - wy * wy * k
    r_alpha[..., 1, 2] = wy
    r_alpha[..., 2, 0] = -wx
    r_alpha[..., 2, 1] = -wy
    r_alpha[..., 2, 2] = c
    r_psi = np.zeros_like(r_alpha)
    r_psi[..., 0, 0] = cy
    r_psi[..., 0, 1] = -sy
    r_psi[..., 1, 0] = sy
    r_psi[..., 1, 1] = cy
    r_psi[..., 2, 2] = 1.0
    # T^d pointing straight down: Rodrigues is singular; take the half turn about x.
    flipped = (1.0 + c) < 1e-9
    r_alpha = np.where(flipped[..., None, None], np.diag([1.0, -1.0, -1.0]), r_alpha)
    return r_psi @ r_alpha


def attitude_error(r: np.ndarray, r_d: np.ndarray) -> np.ndarray:
    """e_R = 1/2 (R^dT R - R^T R^d)^vee, eq. (14). Shapes (..., 3, 3) -> (..., 3)."""
    m = np.swapaxes(r_d, -1, -2) @ r
    s = 0.5 * (m - np.swapaxes(m, -1, -2))
    out = np.empty(m.shape[:-1])
    out[..., 0], out[..., 1], out[..., 2] = s[..., 2, 1], s[..., 0, 2], s[..., 1, 0]
    return out


def pre_stabilizing_control(x: np.ndarray, v: np.ndarray, ctrl: Controller) -> ControlOutput:
    """The PSC: state and applied reference to thrust, torques and motor voltages.

    Parameters
    ----------
    x : (..., 12) state, eq. (4).
    v : (..., 4) applied reference [p^v (m, world), psi^v (rad)].
    ctrl : controller constants.

    Returns
    -------
    ControlOutput with T (13), tau (15) and U from the inverse of (6).
    """
    vehicle, gains = ctrl.vehicle, ctrl.gains
    td = desired_thrust_vector(x[..., POS], x[..., VEL], v[..., :3], vehicle, gains)
    thrust = np.linalg.norm(td, axis=-1)
    r_d = desired_attitude(td, v[..., 3], thrust)
    e_r = attitude_error(rotation_matrix(x[..., ATT]), r_d)
    torque = -gains.k_r * e_r - gains.k_omega * x[..., OMEGA]
    wrench = np.concatenate([thrust[..., None], torque], axis=-1)
    voltages = voltages_from_wrench(wrench, ctrl.mixer_inverse)
    return ControlOutput(thrust, torque, voltages, td)
