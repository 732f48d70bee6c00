"""Dynamic safety margins, eqs. (39), (47), (53), (55), (56), (58), (61), (64).

Each term is returned on its own so that diagnostics and plots show which constraint is
active. Quadratic forms use the rotational symmetry of P (17) and P_T (49): both are a 2x2
block B acting on every axis, V = B11 ||e||^2 + 2 B12 e^T e_dot + B22 ||e_dot||^2 with
e = p - p^v.
"""

from __future__ import annotations

import numpy as np

from derg_ros.model import ATT, rotation_matrix


def block_quadratic(block: np.ndarray, e: np.ndarray, e_dot: np.ndarray) -> np.ndarray:
    """[e; e_dot]^T (B kron I3) [e; e_dot], the form of (16) and (48). (..., 3) -> (...)."""
    w = block[0, 0] * e + (2.0 * block[0, 1]) * e_dot
    return np.einsum('...k,...k->...', w, e) + block[1, 1] * np.einsum('...k,...k->...',
                                                                        e_dot, e_dot)


def motor_margin(voltages: np.ndarray, u_min: float, u_max: float) -> np.ndarray:
    """min_j min((U_max - U_j), (U_j - U_min)) / ((U_max - U_min) / 2), as in (55)-(56)."""
    half = 0.5 * (u_max - u_min)
    return np.minimum(np.min(u_max - voltages, axis=-1),
                      np.min(voltages - u_min, axis=-1)) / half


def dsm_saturation_lyapunov(v_level: np.ndarray, gamma: tuple[float, float],
                            kappa: float) -> np.ndarray:
    """kappa_s (min(Gamma_Tmax, Gamma_Tmin) - V), eqs. (47) (with P) and (53) (with P_T)."""
    return kappa * (min(gamma) - v_level)


def inner_loop_margin(margin: np.ndarray, attitude: np.ndarray, reserve: float
                      ) -> np.ndarray:
    """min(motor margin - reserve, attitude margin): the inner-loop part of the saturation
    and yaw DSMs (not in the paper; docs/certificate_holes.md). ``margin`` from
    :func:`motor_margin`, ``attitude`` from :func:`attitude_margin`."""
    return np.minimum(margin - reserve, attitude)


def dsm_saturation_invariant(v_t: np.ndarray, gamma: tuple[float, float],
                             margin: np.ndarray, kappa: float) -> np.ndarray:
    """The invariant-set DSM (55).

    kappa_s min((min Gamma - V_T) / ((Gamma_Tmax + Gamma_Tmin) / 2), motor margin), with
    ``margin`` from :func:`motor_margin` of the current U_j.
    """
    level = (min(gamma) - v_t) / (0.5 * (gamma[0] + gamma[1]))
    return kappa * np.minimum(level, margin)


def dsm_yaw(margin: np.ndarray, kappa: float) -> np.ndarray:
    """Yaw DSM (56): kappa_{s,psi} times the motor margin (with the attitude margin, the
    smaller of the two), clipped at zero as in (39)."""
    return np.maximum(kappa * margin, 0.0)


def attitude_margin(*, tilt_error: np.ndarray, tilt_rate: np.ndarray, yaw_error: np.ndarray,
                    yaw_rate: np.ndarray, bounds) -> np.ndarray:
    """min over the four inner-loop quantities of (bound - |q|) / bound: 1 at the ideal
    inner loop, 0 on the boundary of the certified :class:`~derg_ros.config.AttitudeSet`,
    negative outside. Angles [rad], rates [rad/s]; shapes (...)."""
    return np.minimum.reduce([
        1.0 - tilt_error / bounds.tilt_error,
        1.0 - tilt_rate / bounds.tilt_rate,
        1.0 - np.abs(yaw_error) / bounds.yaw_error,
        1.0 - np.abs(yaw_rate) / bounds.yaw_rate,
    ])


def inner_loop_errors(x: np.ndarray, v: np.ndarray, thrust_vector: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(tilt error, tilt rate, yaw error, yaw rate) of state x (..., 12) against the applied
    reference v (..., 4) and the PSC's T^d (..., 3) [N; world]: the angle between body z
    (R e3) and z_B^d = T^d / ||T^d|| [rad], ||(omega_x, omega_y)|| [rad/s], psi - psi^v
    wrapped to [-pi, pi] [rad] and omega_z [rad/s]."""
    body_z = rotation_matrix(x[..., ATT])[..., :, 2]
    norm = np.sqrt(np.einsum('...k,...k->...', thrust_vector, thrust_vector))
    cos_tilt = np.einsum('...k,...k->...', body_z, thrust_vector) / np.maximum(norm, 1e-12)
    tilt = np.arccos(np.clip(cos_tilt, -1.0, 1.0))
    tilt_rate = np.hypot(x[..., 9], x[..., 10])
    yaw_error = np.mod(x[..., 5] - v[..., 3] + np.pi, 2.0 * np.pi) - np.pi
    return tilt, tilt_rate, yaw_error, x[..., 11]


def signed_square_threshold(clearance: np.ndarray, gain: float) -> np.ndarray:
    """Gamma = gain sign(h) h^2: (57) for walls, corrected (60) for obstacles, (63) form.

    The printed thresholds square the clearance, which would make a reference beyond the
    constraint look safe; keeping the sign makes its DSM negative.
    """
    return gain * np.sign(clearance) * clearance * clearance


def dsm_position_constraints(clearance: np.ndarray, v_level: np.ndarray, gain: float,
                             kappa: float) -> np.ndarray:
    """kappa (min_j Gamma_j - V), eqs. (58) for walls and (61) for obstacles.

    ``clearance`` is (..., J); with J = 0 the term is +inf (no constraint).
    """
    if clearance.shape[-1] == 0:
        return np.full(v_level.shape, np.inf)
    return kappa * (np.min(signed_square_threshold(clearance, gain), axis=-1) - v_level)


def dsm_agent(gamma_a: float, v_level: np.ndarray, kappa: float) -> np.ndarray:
    """kappa_a (Gamma_a - V), eq. (64), enforcing ||p^v - p|| <= S_a of (38)."""
    return kappa * (gamma_a - v_level)


def total_dsm(*terms: np.ndarray) -> np.ndarray:
    """Delta = max(min(Delta^s, Delta^w, Delta^o, Delta^a), 0), eq. (39)."""
    return np.maximum(np.minimum.reduce(np.broadcast_arrays(*terms)), 0.0)
