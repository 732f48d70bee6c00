"""A proven invariant set of the whole 12-state closed loop for a held reference: the
ellipsoid {e^T P e <= 1} of state errors about hover on which V = e^T P e decays along the
*nonlinear* loop that is flown, with every motor voltage within [U_min, U_max].

The argument (docs/certificate_holes.md, "A proof"):

1. On the box B = {|e_j| <= beta_j}, :func:`~derg_ros.design.remainder.closed_loop_intervals`
   proves the Jacobian of the loop within [J](B) and the voltages within [U](B); so
   e_dot = f(0) + A e + Delta(e) e with |Delta_ij| <= C_ij
   (:func:`~derg_ros.design.remainder.remainder_bound`).
2. :func:`proven_ellipsoid` finds P with the ellipsoid inside B and the S-procedure LMI
   :func:`robust_lmi_matrix` <= 0, which gives V_dot <= -2 lambda V for every such Delta.
3. :func:`check_proven_set` re-checks, independently of the solver, the LMI's largest
   eigenvalue, the ellipsoid inside B, [U](B) inside the motor limits and the rounding
   f(0) (2 |e^T P f(0)| < 2 lambda on V = 1). Then V_dot < 0 on the boundary V = 1, so no
   trajectory leaves the set, and U stays in limits on it.

:func:`largest_proven_set` scales the box of the linearised set
(:func:`~derg_ros.design.invariant.invariant_ellipsoid`) down until all of it holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from derg_ros.core.params import ControlGains, VehicleParams
from derg_ros.design.invariant import (
    bound_rows,
    closed_loop_jacobian,
    invariant_ellipsoid,
    motor_margins,
    reach,
)
from derg_ros.design.remainder import (
    SPLIT,
    LoopIntervals,
    closed_loop_intervals,
    remainder_bound,
)

LMI_MARGIN = 1e-9
"""The largest eigenvalue the check accepts of the LMI's matrix, relative to its norm
(double-precision eigenvalues; the solver's own tolerance is about 1e-8)."""
SCALES = tuple(float(s) for s in np.geomspace(0.002, 0.2, 12))
"""Box scales tried by :func:`largest_proven_set`, as fractions of the linearised set's
reach."""


@dataclass(frozen=True)
class ProvenSet:
    """A proven invariant ellipsoid and what proves it (units of the state, model.py)."""

    p: np.ndarray
    """(12, 12) P of {e^T P e <= 1}, e = x - hover(v)."""
    sigma: np.ndarray
    """The S-procedure multipliers of the LMI, one per uncertain row."""
    half_widths: np.ndarray
    """(12,) beta: the box B the intervals cover."""
    decay: float
    """lambda [1/s]: V decays at least at 2 lambda."""
    a: np.ndarray
    """(12, 12) the matrix A of the remainder's split."""
    c: np.ndarray
    """(12, 12) the remainder's bound C on B."""
    intervals: LoopIntervals
    """[J](B), [U](B) and f(0)."""


def robust_lmi_blocks(a: np.ndarray, c: np.ndarray, half_widths: np.ndarray
                      ) -> tuple[np.ndarray, list[tuple[int, np.ndarray]]]:
    """A~ = S^-1 A S with S = diag(``half_widths``), and for each nonzero row i of
    C~ = S^-1 C S the matrix F_i (a row sqrt(sum_k C~_ik C~_ij) e_j^T per nonzero entry j),
    so that the row's remainder w_i = (Delta~ z)_i obeys
    w_i^2 <= (sum_j C~_ij |z_j|)^2 <= |F_i z|^2 (Cauchy-Schwarz with weights C~_ij)."""
    s, s_inv = np.diag(half_widths), np.diag(1.0 / half_widths)
    a_s, c_s = s_inv @ a @ s, s_inv @ c @ s
    rows = []
    for i in range(a.shape[0]):
        total = c_s[i].sum()
        if total <= 0.0:
            continue
        cols = np.flatnonzero(c_s[i] > 0.0)
        f = np.zeros((cols.size, a.shape[0]))
        f[np.arange(cols.size), cols] = np.sqrt(total * c_s[i, cols])
        rows.append((i, f))
    return a_s, rows


def robust_lmi_matrix(a_s: np.ndarray, rows: list[tuple[int, np.ndarray]], q, sigma, *,
                      decay: float, stack):
    """M(Q, sigma) = [[A~Q + QA~^T + 2 decay Q + sum_i sigma_i e_i e_i^T, Q F_1^T, ...],
    [F_1 Q, -sigma_1 I, 0, ...], ...]; M <= 0 with Q = P~^-1 is the S-procedure's
    condition that V_dot <= -2 decay V for every remainder the rows allow. ``stack`` is
    cvxpy's bmat (the program) or numpy's block (the check)."""
    eye = np.eye(a_s.shape[0])
    m11 = a_s @ q + q @ a_s.T + 2.0 * decay * q
    for k, (i, _) in enumerate(rows):
        m11 = m11 + sigma[k] * np.outer(eye[i], eye[i])
    sizes = [f.shape[0] for _, f in rows]
    blocks = [[m11] + [q @ f.T for _, f in rows]]
    for k, (_, f) in enumerate(rows):
        blocks.append([f @ q] + [(-sigma[k] * np.eye(sizes[k])) if j == k
                                 else np.zeros((sizes[k], sizes[j]))
                                 for j in range(len(rows))])
    return stack(blocks)


def proven_ellipsoid(a: np.ndarray, c: np.ndarray, half_widths: np.ndarray, *,
                     decay: float) -> tuple[np.ndarray, np.ndarray]:
    """(P (12, 12), sigma) of the largest ellipsoid {e^T P e <= 1} in the box |e_j| <=
    beta_j on which V decays at 2 ``decay`` for every e_dot = A e + Delta e with
    |Delta_ij| <= C_ij: in z = S^-1 e and Q = P~^-1, maximise log det Q subject to
    Q_jj <= 1 and :func:`robust_lmi_matrix` <= 0 (Clarabel through cvxpy). RuntimeError
    when it has no solution."""
    import cvxpy as cp

    a_s, rows = robust_lmi_blocks(a, c, half_widths)
    n = a.shape[0]
    q = cp.Variable((n, n), symmetric=True)
    sigma = cp.Variable(len(rows), nonneg=True)
    m = robust_lmi_matrix(a_s, rows, q, sigma, decay=decay, stack=cp.bmat)
    constraints = [q >> 1e-9 * np.eye(n), 0.5 * (m + m.T) << 0, cp.diag(q) <= 1.0]
    problem = cp.Problem(cp.Maximize(cp.log_det(q)), constraints)
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.SolverError as exc:
        raise RuntimeError(f'the robust invariant-set LMI has no solution: {exc}') from None
    if problem.status not in ('optimal', 'optimal_inaccurate'):
        raise RuntimeError(f'the robust invariant-set LMI has no solution: {problem.status}')
    s = np.diag(half_widths)
    q_e = s @ (0.5 * (q.value + q.value.T)) @ s
    return np.linalg.inv(q_e), np.maximum(np.asarray(sigma.value, dtype=float), 0.0)


def lmi_margin(found: ProvenSet) -> float:
    """The largest eigenvalue of the LMI's matrix at the found P and sigma, relative to
    the matrix's norm (<= :data:`LMI_MARGIN` to pass)."""
    s_inv = np.diag(1.0 / found.half_widths)
    q_s = s_inv @ np.linalg.inv(found.p) @ s_inv
    a_s, rows = robust_lmi_blocks(found.a, found.c, found.half_widths)
    m = robust_lmi_matrix(a_s, rows, q_s, found.sigma, decay=found.decay, stack=np.block)
    m = 0.5 * (m + m.T)
    eig = np.linalg.eigvalsh(m)
    return float(eig.max() / max(np.abs(eig).max(), 1e-300))


def check_proven_set(found: ProvenSet, *, u_min: float, u_max: float) -> list[str]:
    """Every step of the argument (module docstring) re-checked without the solver; the
    failures, named (empty: the set is proven)."""
    failures = []
    margin = lmi_margin(found)
    if margin > LMI_MARGIN:
        failures.append(f'the LMI is not negative: largest eigenvalue {margin:.3g} of its norm')
    inside = reach(np.eye(12), found.p) / found.half_widths
    if inside.max() > 1.0 + 1e-9:
        failures.append(f'the ellipsoid leaves the box (reach {inside.max():.6f} of it)')
    iv = found.intervals
    if iv.voltage_low.min() < u_min or iv.voltage_high.max() > u_max:
        failures.append(f'the box asks for voltages {iv.voltage_low.min():.4f}-'
                        f'{iv.voltage_high.max():.4f} V outside [{u_min}, {u_max}]')
    # sup of sqrt(f0^T P f0) over every f0 with |f0_i| <= rest_i
    drift = float(np.linalg.norm(iv.rest) * np.sqrt(np.linalg.eigvalsh(found.p).max()))
    if drift >= found.decay:
        failures.append(f'the rounding at hover ({drift:.3g}) beats the decay')
    return failures


def proven_set_at(vehicle: VehicleParams, gains: ControlGains, shape: np.ndarray,
                  scale: float, *, decay: float, a: np.ndarray,
                  split: tuple[int, ...] = SPLIT) -> ProvenSet | str:
    """The proven set in the box ``scale`` x ``shape``, or why there is none."""
    half = scale * shape
    intervals = closed_loop_intervals(vehicle, gains, half, split=split)
    if isinstance(intervals, str):
        return f'scale {scale:.4g}: {intervals}'
    c = remainder_bound(intervals, a)
    try:
        p, sigma = proven_ellipsoid(a, c, half, decay=decay)
    except RuntimeError as exc:
        return f'scale {scale:.4g}: {exc}'
    return ProvenSet(p, sigma, half, decay, a, c, intervals)


def linearised_shape(vehicle: VehicleParams, gains: ControlGains, *, tilt_max: float = 0.3,
                     decay: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """(A (12, 12), the reach (12,) of the linearised set in every coordinate): the loop's
    Jacobian at hover and the shape of the boxes :func:`largest_proven_set` tries
    (:func:`~derg_ros.design.invariant.invariant_ellipsoid` with ``decay`` [1/s] inside the
    motor bounds and |roll|, |pitch| <= ``tilt_max`` [rad])."""
    a, k, u_hover = closed_loop_jacobian(vehicle, gains)
    rows, bounds = bound_rows(k, motor_margins(vehicle, u_hover), tilt_max=tilt_max)
    return a, reach(np.eye(12), invariant_ellipsoid(a, rows, bounds, decay=decay))


def largest_proven_set(vehicle: VehicleParams, gains: ControlGains, *,
                       decay: float = 0.05, tilt_max: float = 0.3,
                       linear_decay: float = 0.2, scales: tuple[float, ...] = SCALES,
                       split: tuple[int, ...] = SPLIT) -> tuple[ProvenSet | None, list[str]]:
    """The proven set of the largest box scale in ``scales`` (the box's shape is the reach
    of the linearised set of :func:`~derg_ros.design.invariant.invariant_ellipsoid` with
    ``linear_decay`` and ``tilt_max``) that passes :func:`check_proven_set`, with the log
    of every scale tried (``split``: the coordinates whose halves the intervals take on
    their own). None when even the smallest fails."""
    a, shape = linearised_shape(vehicle, gains, tilt_max=tilt_max, decay=linear_decay)
    best, log = None, []
    for scale in scales:
        found = proven_set_at(vehicle, gains, shape, scale, decay=decay, a=a, split=split)
        if isinstance(found, str):
            log.append(found)
            break
        failures = check_proven_set(found, u_min=vehicle.motor_voltage_min,
                                    u_max=vehicle.motor_voltage_max)
        log.append(f'scale {scale:.4g}: ' + ('; '.join(failures) or 'proven'))
        if failures:
            break
        best = found
    return best, log
