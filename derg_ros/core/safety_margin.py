"""Dynamic safety margins, eqs. (39), (47), (53), (55), (56), (58), (61), (64).

Each term is computed on its own so that diagnostics and plots show which constraint is
active. Quadratic forms use the rotational symmetry of P (17) and P_T (49): both are a 2x2
block B acting on every axis, V = B11 ||e||^2 + 2 B12 e^T e_dot + B22 ||e_dot||^2 with
e = p - p^v.

Every function is compiled (:mod:`derg_ros.core.compiled`) and works on one agent: scalars, or
the (3,) vectors e and e_dot, the (4,) voltages and the (12,) state.
"""

from __future__ import annotations

import numpy as np

from derg_ros.core.compiled import kernel, lead_of, rows
from derg_ros.core.model import body_z


@kernel
def block_quadratic(block: np.ndarray, e: np.ndarray, e_dot: np.ndarray) -> float:
    """[e; e_dot]^T (B kron I3) [e; e_dot], the form of (16) and (48); B (2, 2), e and
    e_dot (3,)."""
    ee, ed, dd = 0.0, 0.0, 0.0
    for k in range(3):
        ee += e[k] * e[k]
        ed += e[k] * e_dot[k]
        dd += e_dot[k] * e_dot[k]
    return block[0, 0] * ee + (2.0 * block[0, 1]) * ed + block[1, 1] * dd


@kernel
def motor_margin(voltages: np.ndarray, u_min: float, u_max: float) -> float:
    """min_j min((U_max - U_j), (U_j - U_min)) / ((U_max - U_min) / 2), as in (55)-(56);
    U (4,) [V]."""
    low = np.inf
    for j in range(voltages.shape[0]):
        low = min(low, u_max - voltages[j], voltages[j] - u_min)
    return low / (0.5 * (u_max - u_min))


@kernel
def dsm_saturation_lyapunov(v_level: float, gamma_min: float, kappa: float) -> float:
    """kappa_s (min(Gamma_Tmax, Gamma_Tmin) - V), eqs. (47) (with P) and (53) (with P_T);
    ``gamma_min`` is the smaller of the two thresholds."""
    return kappa * (gamma_min - v_level)


@kernel
def dsm_saturation_invariant(v_t: float, gamma_min: float, gamma_mean: float,
                             margin: float, kappa: float) -> float:
    """The invariant-set DSM (55).

    kappa_s min((min Gamma - V_T) / ((Gamma_Tmax + Gamma_Tmin) / 2), motor margin), with
    ``margin`` from :func:`motor_margin` of the current U_j and ``gamma_mean`` =
    (Gamma_Tmax + Gamma_Tmin) / 2.
    """
    return kappa * min((gamma_min - v_t) / gamma_mean, margin)


@kernel
def inner_loop_margin(margin: float, attitude: float, reserve: float) -> float:
    """min(motor margin - reserve, attitude margin): the inner-loop part of the saturation
    and yaw DSMs (not in the paper; docs/certificate_holes.md). ``margin`` from
    :func:`motor_margin`, ``attitude`` from :func:`attitude_margin`."""
    return min(margin - reserve, attitude)


@kernel
def dsm_yaw(margin: float, kappa: float) -> float:
    """Yaw DSM (56): kappa_{s,psi} times the motor margin (with the attitude margin, the
    smaller of the two), clipped at zero as in (39)."""
    return max(kappa * margin, 0.0)


@kernel
def attitude_margin(tilt_error: float, tilt_rate: float, yaw_error: float, yaw_rate: float,
                    bounds: np.ndarray) -> float:
    """min over the four inner-loop quantities of (bound - |q|) / bound: 1 at the ideal
    inner loop, 0 on the boundary of the certified :class:`~derg_ros.core.params.AttitudeSet`,
    negative outside. Angles [rad], rates [rad/s]; ``bounds`` (4,) = (tilt error, tilt
    rate, yaw error, yaw rate) bounds (:func:`attitude_bounds`)."""
    return min(1.0 - tilt_error / bounds[0], 1.0 - tilt_rate / bounds[1],
               1.0 - np.abs(yaw_error) / bounds[2], 1.0 - np.abs(yaw_rate) / bounds[3])


def attitude_bounds(bounds) -> np.ndarray:
    """The (4,) bounds of an :class:`~derg_ros.core.params.AttitudeSet` that
    :func:`attitude_margin` reads."""
    return np.array([bounds.tilt_error, bounds.tilt_rate, bounds.yaw_error,
                     bounds.yaw_rate], dtype=np.float64)


@kernel
def heading_error(psi: float, psi_v: float) -> float:
    """psi - psi^v wrapped to [-pi, pi) [rad]."""
    return np.mod(psi - psi_v + np.pi, 2.0 * np.pi) - np.pi


@kernel
def inner_loop_errors(x: np.ndarray, v: np.ndarray, thrust_vector: np.ndarray
                      ) -> tuple[float, float, float, float]:
    """(tilt error, tilt rate, yaw error, yaw rate) of state x (12,) against the applied
    reference v (4,) and the PSC's T^d (3,) [N; world]: the angle between body z (R e3)
    and z_B^d = T^d / ||T^d|| [rad], ||(omega_x, omega_y)|| [rad/s], psi - psi^v wrapped
    to [-pi, pi) [rad] and omega_z [rad/s]."""
    z_x, z_y, z_z = body_z(x[3:6])                                       # R e3
    t = thrust_vector
    norm = np.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
    cos_tilt = (z_x * t[0] + z_y * t[1] + z_z * t[2]) / max(norm, 1e-12)
    tilt = np.arccos(min(max(cos_tilt, -1.0), 1.0))
    tilt_rate = np.hypot(x[9], x[10])
    yaw_error = heading_error(x[5], v[3])
    return tilt, tilt_rate, yaw_error, x[11]


@kernel
def proven_level(x: np.ndarray, v: np.ndarray, p: np.ndarray) -> float:
    """V = e^T P e of the proven invariant set (design/proven_set.py): e (12,) is the state
    x (12,) less hover at the applied reference v (4,), in the frame of psi^v (the loop is
    the same about any heading): R_z(-psi^v) (p - p^v), roll, pitch, psi - psi^v wrapped to
    [-pi, pi), R_z(-psi^v) p_dot and omega. P (12, 12) from the design; V <= 1 is the set."""
    c, s = np.cos(v[3]), np.sin(v[3])
    dx, dy = x[0] - v[0], x[1] - v[1]
    e = (c * dx + s * dy, -s * dx + c * dy, x[2] - v[2], x[3], x[4],
         heading_error(x[5], v[3]),
         c * x[6] + s * x[7], -s * x[6] + c * x[7], x[8], x[9], x[10], x[11])
    level = 0.0
    for i in range(12):
        row = 0.0
        for j in range(12):
            row += p[i, j] * e[j]
        level += e[i] * row
    return level


@kernel
def dsm_saturation_proven(room: float, margin: float, invariant: bool,
                          kappa: float) -> float:
    """The saturation DSM on the proven set, from ``room`` = 1 - V of
    :func:`proven_level`: kappa_s (1 - V) for Trad Lyap and Opt Lyap, and with Opt Inv the
    smaller of that and the motor margin (55), as (55) does (both are >= 0 on the whole
    set, where the voltages are proven within limits)."""
    if invariant:
        return kappa * min(room, margin)
    return kappa * room


@kernel
def signed_square_threshold(clearance: float, gain: float) -> float:
    """Gamma = gain sign(h) h^2: (57) for walls, corrected (60) for obstacles, (63) form.

    The printed thresholds square the clearance, which would make a reference beyond the
    constraint look safe; keeping the sign makes its DSM negative.
    """
    return gain * np.sign(clearance) * clearance * clearance


@kernel
def dsm_position_constraints(clearances: np.ndarray, v_level: float, gain: float,
                             kappa: float) -> float:
    """kappa (min_j Gamma_j - V), eqs. (58) for walls and (61) for obstacles.

    ``clearances`` is (J,); with J = 0 the term is +inf (no constraint).
    """
    if clearances.shape[0] == 0:
        return np.inf
    least = np.inf
    for j in range(clearances.shape[0]):
        least = min(least, signed_square_threshold(clearances[j], gain))
    return kappa * (least - v_level)


@kernel
def dsm_agent(gamma_a: float, v_level: float, kappa: float) -> float:
    """kappa_a (Gamma_a - V), eq. (64), enforcing ||p^v - p|| <= S_a of (38)."""
    return kappa * (gamma_a - v_level)


@kernel
def total_dsm(dsm_s: float, dsm_w: float, dsm_o: float, dsm_a: float) -> float:
    """Delta = max(min(Delta^s, Delta^w, Delta^o, Delta^a), 0), eq. (39)."""
    return max(min(dsm_s, dsm_w, dsm_o, dsm_a), 0.0)


@kernel
def _quadratic_rows(block: np.ndarray, e: np.ndarray, e_dot: np.ndarray,
                    out: np.ndarray) -> None:
    for i in range(e.shape[0]):
        out[i] = block_quadratic(block, e[i], e_dot[i])


@kernel
def _margin_rows(voltages: np.ndarray, u_min: float, u_max: float, out: np.ndarray) -> None:
    for i in range(voltages.shape[0]):
        out[i] = motor_margin(voltages[i], u_min, u_max)


def block_quadratic_rows(block: np.ndarray, e: np.ndarray, e_dot: np.ndarray) -> np.ndarray:
    """:func:`block_quadratic` over leading axes: (..., 3) -> (...)."""
    lead = lead_of(e, e_dot, widths=(3, 3))
    flat_e = rows(e, lead, 3)
    out = np.empty(flat_e.shape[0])
    _quadratic_rows(rows(block, (2,), 2), flat_e, rows(e_dot, lead, 3), out)
    return out.reshape(lead)


def motor_margin_rows(voltages: np.ndarray, u_min: float, u_max: float) -> np.ndarray:
    """:func:`motor_margin` over leading axes: (..., 4) -> (...)."""
    flat = rows(voltages, np.shape(voltages)[:-1], 4)
    out = np.empty(flat.shape[0])
    _margin_rows(flat, float(u_min), float(u_max), out)
    return out.reshape(np.shape(voltages)[:-1])
