"""An invariant ellipsoid of the whole 12-state closed loop, linearised about hover for a
held reference: the first step towards a motor certificate that is a proof, not a sample.

The loop that is flown is the PSC (12)-(15) on the rigid body (3)-(4) with the motor map
(6). For a held reference v = [p^v, psi^v], hover at p^v is an equilibrium, and the error
e = x - x_hover obeys e_dot = A e + r(e) with A the Jacobian of the closed loop there
(:func:`closed_loop_jacobian`) and r the remainder (second order in e). The commanded
voltages are U = U_hover + K e + q(e).

:func:`invariant_ellipsoid` solves, in Q = P^-1 (cvxpy with Clarabel, as the design's LMI
(50)): maximise log det Q subject to A Q + Q A^T + 2 lambda Q <= 0 and k_j^T Q k_j <=
m_j^2 for each motor j, with m_j the smaller of U_max - U_hover_j and U_hover_j - U_min.
Then V(e) = e^T P e decays at least at rate 2 lambda along the *linear* loop, and every
point of {V <= 1} commands voltages within [U_min, U_max] to first order
(:func:`voltage_extremes`).

What this does not yet prove: the remainder r and q. The set is invariant for the
linearisation; the nonlinear loop needs a bound on r over the set (a sector or Lipschitz
bound with the S-procedure) before the claim holds for the flown loop.
"""

from __future__ import annotations

import numpy as np

from derg_ros.core.control import Controller, pre_stabilizing_control
from derg_ros.core.model import hover_state, state_derivative
from derg_ros.core.params import ControlGains, VehicleParams

JACOBIAN_STEP = 1e-6
"""Central-difference step [state units] of :func:`closed_loop_jacobian`."""


def closed_loop(vehicle: VehicleParams, gains: ControlGains, v: np.ndarray
                ) -> tuple[callable, callable]:
    """(f, u): the closed loop's right-hand side x -> dx/dt (12,) and its commanded
    voltages x -> U (4,) [V] for the held reference ``v`` (4,), from the core's own PSC and
    model."""
    ctrl = Controller(vehicle, gains)

    def voltages(x: np.ndarray) -> np.ndarray:
        return np.asarray(pre_stabilizing_control(x, v, ctrl).voltages, dtype=float)

    def rhs(x: np.ndarray) -> np.ndarray:
        return np.asarray(state_derivative(x, voltages(x), vehicle, ctrl.mixer), dtype=float)
    return rhs, voltages


def closed_loop_jacobian(vehicle: VehicleParams, gains: ControlGains, *,
                         yaw: float = 0.0, step: float = JACOBIAN_STEP
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A (12, 12), K (4, 12), U_hover (4,)): the Jacobians of the closed loop's right-hand
    side and of its commanded voltages in the state error about hover at the held
    reference (position 0, ``yaw`` [rad]), by central differences of step ``step``, and
    the hover voltages [V]."""
    v = np.array([0.0, 0.0, 0.0, yaw])
    x0 = hover_state(v[:3], yaw)
    rhs, voltages = closed_loop(vehicle, gains, v)
    a, k = np.empty((12, 12)), np.empty((4, 12))
    for j in range(12):
        dx = np.zeros(12)
        dx[j] = step
        a[:, j] = (rhs(x0 + dx) - rhs(x0 - dx)) / (2.0 * step)
        k[:, j] = (voltages(x0 + dx) - voltages(x0 - dx)) / (2.0 * step)
    return a, k, voltages(x0)


def motor_margins(vehicle: VehicleParams, u_hover: np.ndarray) -> np.ndarray:
    """m_j = min(U_max - U_hover_j, U_hover_j - U_min) [V], (4,)."""
    return np.minimum(vehicle.motor_voltage_max - u_hover, u_hover - vehicle.motor_voltage_min)


def bound_rows(k: np.ndarray, margins: np.ndarray, *, tilt_max: float | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """The rows h_i and bounds b_i of every |h_i^T e| <= b_i the set must respect: each
    motor's first-order voltage (K, the margins [V]) and, with ``tilt_max`` [rad], roll and
    pitch (the linearisation is only believed at bounded attitude)."""
    rows, bounds = [k], [margins]
    if tilt_max is not None:
        rows.append(np.eye(12)[3:5])
        bounds.append(np.full(2, tilt_max))
    return np.vstack(rows), np.concatenate(bounds)


def invariant_ellipsoid(a: np.ndarray, k: np.ndarray, margins: np.ndarray, *,
                        decay: float) -> np.ndarray:
    """P (12, 12) of the largest ellipsoid {e^T P e <= 1} (in volume) that is invariant for
    e_dot = A e with V = e^T P e decaying at rate 2 ``decay`` [1/s] and inside |k_j^T e| <=
    m_j for every row j (:func:`bound_rows`): the LMI in Q = P^-1 of the module docstring,
    solved by Clarabel through cvxpy. RuntimeError when it has no solution."""
    import cvxpy as cp

    n = a.shape[0]
    q = cp.Variable((n, n), symmetric=True)
    lyap = a @ q + q @ a.T + 2.0 * decay * q
    constraints = [q >> 1e-9 * np.eye(n), 0.5 * (lyap + lyap.T) << 0]
    constraints += [k[j] @ q @ k[j] <= margins[j] ** 2 for j in range(k.shape[0])]
    problem = cp.Problem(cp.Maximize(cp.log_det(q)), constraints)
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.SolverError as exc:       # Clarabel gives up on an infeasible LMI
        raise RuntimeError(f'the invariant-set LMI has no solution: {exc}') from None
    if problem.status not in ('optimal', 'optimal_inaccurate'):
        raise RuntimeError(f'the invariant-set LMI has no solution: {problem.status}')
    q_opt = 0.5 * (np.array(q.value) + np.array(q.value).T)
    return np.linalg.inv(q_opt)


def lmi_residual(a: np.ndarray, p: np.ndarray, *, decay: float) -> float:
    """The largest eigenvalue of A Q + Q A^T + 2 decay Q with Q = P^-1 (<= 0 when V decays
    at rate 2 decay along the linear loop)."""
    q = np.linalg.inv(p)
    lyap = a @ q + q @ a.T + 2.0 * decay * q
    return float(np.linalg.eigvalsh(0.5 * (lyap + lyap.T)).max())


def reach(rows: np.ndarray, p: np.ndarray) -> np.ndarray:
    """max |h_i^T e| over {e^T P e <= 1} for each row h_i: sqrt(h_i^T Q h_i), attained at the
    vertex e = Q h_i / sqrt(h_i^T Q h_i) (:func:`vertex`)."""
    q = np.linalg.inv(p)
    return np.sqrt(np.einsum('ji,ik,jk->j', rows, q, rows))


def vertex(row: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The point of {e^T P e <= 1} where h^T e is largest, (12,)."""
    q_h = np.linalg.solve(p, row)
    return q_h / np.sqrt(row @ q_h)


def voltage_extremes(k: np.ndarray, p: np.ndarray, u_hover: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The smallest and largest first-order voltage U_hover + K e of each motor over
    {e^T P e <= 1}, (4,) each [V]."""
    r = reach(k, p)
    return u_hover - r, u_hover + r

