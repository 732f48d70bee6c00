"""Offline ERG design, Algorithm 1 lines 1-4: Lyapunov matrices and threshold values.

- P of (17) and the traditional thresholds (46), (57), (63), all instances of Lemma 2 (42);
- the optimally aligned Lyapunov matrix P_T of (49)-(52), solved as the convex problem in
  Q = P_T^-1 (DESIGN.md): maximize log det Q s.t. A_i Q + Q A_i^T <= 0 for
  alpha in {0, Delta alpha} and c_T^T Q c_T <= 1;
- the optimally aligned invariant-set threshold (54), a small nonlinear program.

The design is done offline, as in the paper, and shipped: ``derg_design CONFIG --write``
stores it in ``config/design/<name>.yaml`` with the parameters it was derived from and
their hash, and :func:`~derg_ros.design.store.offline_design` (what every node and
simulator uses) loads the shipped design whose hash matches. Only a parameter set with no
shipped design is solved at start, and that needs cvxpy. ``derg_design CONFIG --json``
prints the result.
"""

from __future__ import annotations

import numpy as np

from derg_ros.core.checks import ConfigError
from derg_ros.core.params import ControlGains, ErgDesign, ErgParams, VehicleParams

PAPER_P_T = np.array([[0.8810, 0.3202], [0.3202, 0.1511]])
"""The P_T printed in section 8.3.1 (a feasible point of (50), not its optimum)."""
PAPER_GAMMA_T_OPT_LYAP = 0.266
"""Gamma_T printed in section 8.3.1; used to fix the free scale of our optimal P_T."""


def lyapunov_matrix(k_p: float, k_d: float, epsilon: float) -> np.ndarray:
    """P = 1/2 [[K_P + eps K_D^2, eps K_D], [eps K_D, I]] of eq. (17), shape (6, 6).

    Acts on [p - p^v; p_dot], eq. (16).
    """
    if not 0.0 < epsilon < 1.0:
        raise ValueError(f'epsilon must be in (0, 1), got {epsilon}')
    return np.kron(0.5 * np.array([[k_p + epsilon * k_d ** 2, epsilon * k_d],
                                   [epsilon * k_d, 1.0]]), np.eye(3))


def lemma2_threshold(c: np.ndarray, slack: np.ndarray | float, p: np.ndarray) -> np.ndarray:
    """Gamma = (d(v) - c^T x_bar)^2 / (c^T P^-1 c), Lemma 2 eq. (42).

    Parameters
    ----------
    c : (n,) constraint direction of c^T x <= d(v).
    slack : d(v) - c^T x_bar_v, the constraint's value at the equilibrium.
    p : (n, n) Lyapunov matrix.
    """
    return np.asarray(slack) ** 2 / float(c @ np.linalg.solve(p, c))


def gamma_trad_lyap(thrust_limit: float, mass: float, gravity: float, k_p: float, k_d: float,
                    epsilon: float) -> float:
    """Gamma_{T_max} (or Gamma_{T_min} with T_min) of the traditional strategy, eq. (46)."""
    acc = (thrust_limit - mass * gravity) / mass
    return 0.5 * acc ** 2 * (k_p + epsilon * (1 - epsilon) * k_d ** 2) / (
        k_p ** 2 + k_d ** 2 * (k_p + epsilon * k_d ** 2 - 2 * epsilon * k_p))


def position_threshold_gain(k_p: float, k_d: float, epsilon: float) -> float:
    """1/2 (k_P + eps (1 - eps) k_D^2): Gamma per squared metre of a position constraint.

    Lemma 2 with c = [c_hat; 0] and the P of (17); the factor of (57), (60) and (63).
    """
    return 0.5 * (k_p + epsilon * (1.0 - epsilon) * k_d ** 2)


def gamma_agent(s_a: float, k_p: float, k_d: float, epsilon: float) -> float:
    """Gamma_a = 1/2 (k_P + eps (1 - eps) k_D^2) S_a^2, eq. (63)."""
    return position_threshold_gain(k_p, k_d, epsilon) * s_a ** 2


def tilted_outer_loop(k_p: float, k_d: float, alpha: float) -> np.ndarray:
    """A(alpha) = [[0, 1], [-k_P cos alpha, -k_D cos alpha]], eq. (51)."""
    return np.array([[0.0, 1.0], [-k_p * np.cos(alpha), -k_d * np.cos(alpha)]])


def thrust_direction(mass: float, k_p: float, k_d: float) -> np.ndarray:
    """c_T = -m [k_P, k_D]^T, so that T - m g = c_T^T [p - p^v; p_dot] along e3 (50)."""
    return -mass * np.array([k_p, k_d])


def optimal_aligned_lyapunov(mass: float, k_p: float, k_d: float,
                             delta_alpha: float) -> np.ndarray:
    """The optimally aligned 2x2 block P_T of (49)-(50), normalised so c_T^T P_T^-1 c_T = 1.

    Solves the convex equivalent of (50) in Q = P_T^-1 with CLARABEL through cvxpy:
    maximize log det Q subject to A(a) Q + Q A(a)^T <= 0 for a in {0, delta_alpha} and
    c_T^T Q c_T <= 1. The ellipse {x^T Q^-1 x <= 1} is then the largest one that is
    invariant for both vertices of the attitude error and lies inside |c_T^T x| <= 1.
    """
    import cvxpy as cp

    c = thrust_direction(mass, k_p, k_d)
    q = cp.Variable((2, 2), symmetric=True)
    constraints = [q >> 0, c @ q @ c <= 1.0]
    for alpha in sorted({0.0, float(delta_alpha)}):
        a = tilted_outer_loop(k_p, k_d, alpha)
        lyap = a @ q + q @ a.T
        constraints.append(0.5 * (lyap + lyap.T) << 0)
    problem = cp.Problem(cp.Maximize(cp.log_det(q)), constraints)
    problem.solve(solver=cp.CLARABEL)
    if problem.status not in ('optimal', 'optimal_inaccurate'):
        raise RuntimeError(f'the LMI (50) has no solution: {problem.status}')
    q_opt = np.array(q.value)
    q_opt = 0.5 * (q_opt + q_opt.T)
    q_opt /= float(c @ q_opt @ c)
    return np.linalg.inv(q_opt)


def thrust_thresholds(p_t: np.ndarray, *, thrust_max: float, thrust_min: float, mass: float,
                      gravity: float, k_p: float, k_d: float) -> tuple[float, float]:
    """(Gamma_{T_max}, Gamma_{T_min}) = ((T - m g)^2 / (c_T^T P_T^-1 c_T)), eq. (52): the
    upper limit first, as every threshold pair of :class:`ErgDesign` is."""
    c = thrust_direction(mass, k_p, k_d)
    return (float(lemma2_threshold(c, thrust_max - mass * gravity, p_t)),
            float(lemma2_threshold(c, thrust_min - mass * gravity, p_t)))


def _outer_loop_terms(z: np.ndarray, k_p: float, k_d: float, gravity: float):
    e, e_dot = z[:3], z[3:]
    s = -k_p * e - k_d * e_dot + np.array([0.0, 0.0, gravity])  # T^d / m
    s_dot = k_p * k_d * e + (k_d ** 2 - k_p) * e_dot              # d/dt (T^d / m), ideal loop
    return s, s_dot


def invariant_threshold(p_t: np.ndarray, thrust_limit: float, mass: float, gravity: float,
                        k_p: float, k_d: float, *, upper: bool = True,
                        rising_only: bool = True, starts: int = 24,
                        seed: int = 0) -> float:
    """The optimally aligned invariant-set threshold of eq. (54).

    Gamma = min V_T(e, e_dot) over the 6-D outer-loop error z = [p - p^v; p_dot] subject to
    ||T^d(z)|| = T_limit and f(z)^T grad T(z) >= 0 (upper limit) or <= 0 (lower limit),
    with f the ideal outer loop e_ddot = -K_P e - K_D e_dot. Solved by SLSQP from several
    seeded starts. With ``rising_only=False`` the flow condition is dropped and the result
    equals Lemma 2 (52), which the tests use as a check of the solver.

    For a zero lower limit the set T <= 0 is the single point T^d = 0, where the flow
    condition is void; the minimum is then the Lemma 2 value, returned in closed form.
    """
    from scipy.optimize import minimize  # offline only: not imported by the nodes

    p6 = np.kron(p_t, np.eye(3))
    if thrust_limit <= 0.0:
        c = thrust_direction(mass, k_p, k_d)
        return float(lemma2_threshold(c, thrust_limit - mass * gravity, p_t))
    radius = thrust_limit / mass
    sign = 1.0 if upper else -1.0

    def objective(z: np.ndarray) -> float:
        return float(z @ p6 @ z)

    def gradient(z: np.ndarray) -> np.ndarray:
        return 2.0 * p6 @ z

    cons = [{'type': 'eq',
             'fun': lambda z: float(np.dot(s := _outer_loop_terms(z, k_p, k_d, gravity)[0], s)
                                    - radius ** 2)}]
    if rising_only:
        cons.append({'type': 'ineq',
                     'fun': lambda z: sign * float(np.dot(*_outer_loop_terms(z, k_p, k_d,
                                                                              gravity)))})
    rng = np.random.default_rng(seed)
    best = np.inf
    scale = abs(radius - gravity) / k_p + 1e-3
    for _ in range(starts):
        z0 = rng.normal(scale=scale, size=6)
        res = minimize(objective, z0, jac=gradient, constraints=cons, method='SLSQP',
                       options={'maxiter': 500, 'ftol': 1e-12})
        if not res.success:
            continue
        s, s_dot = _outer_loop_terms(res.x, k_p, k_d, gravity)
        if abs(np.linalg.norm(s) - radius) > 1e-6 * radius:
            continue
        if rising_only and sign * float(s @ s_dot) < -1e-8:
            continue
        best = min(best, res.fun)
    if not np.isfinite(best):
        raise RuntimeError('the invariant-set program (54) found no feasible point')
    return float(best)


def design_erg(vehicle: VehicleParams, gains: ControlGains, erg: ErgParams, *,
               thrust_limits: tuple[float, float] | None = None) -> ErgDesign:
    """Run Algorithm 1 lines 1-4 for one vehicle, gains and ERG tuning.

    ``thrust_limits`` defaults to (4 K_T U_min^2, 4 K_T U_max^2), which is what the motors
    can give (0.588 N for the Crazyflie, where the paper rounds to 0.59 N).

    The design runs on one BLAS thread: SLSQP's result for (54) differs in its last bits
    with the number of BLAS threads, and so would every campaign run flown with it (a
    Dask worker, a pool of another size or another machine's core count).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return _design_erg(vehicle, gains, erg, thrust_limits)


def _design_erg(vehicle: VehicleParams, gains: ControlGains, erg: ErgParams,
                thrust_limits: tuple[float, float] | None) -> ErgDesign:
    t_min, t_max = thrust_limits or (vehicle.thrust_min, vehicle.thrust_max)
    m, g, k_p, k_d, eps = vehicle.mass, vehicle.gravity, gains.k_p, gains.k_d, erg.epsilon
    if not t_min < m * g < t_max:
        raise ConfigError(f'thrust limits [{t_min}, {t_max}] N do not contain the hover '
                          f'thrust {m * g:.4f} N')
    p_t = optimal_aligned_lyapunov(m, k_p, k_d, erg.delta_alpha)
    lyap = thrust_thresholds(p_t, thrust_max=t_max, thrust_min=t_min, mass=m,
                             gravity=g, k_p=k_p, k_d=k_d)
    p_t = p_t * PAPER_GAMMA_T_OPT_LYAP / min(lyap)
    lyap = thrust_thresholds(p_t, thrust_max=t_max, thrust_min=t_min, mass=m,
                             gravity=g, k_p=k_p, k_d=k_d)
    inv = (invariant_threshold(p_t, t_max, m, g, k_p, k_d, upper=True),
           invariant_threshold(p_t, t_min, m, g, k_p, k_d, upper=False))
    return ErgDesign(
        p=lyapunov_matrix(k_p, k_d, eps),
        p_t=p_t,
        gamma_trad=(gamma_trad_lyap(t_max, m, g, k_p, k_d, eps),
                    gamma_trad_lyap(t_min, m, g, k_p, k_d, eps)),
        gamma_opt_lyap=lyap,
        gamma_opt_inv=inv,
        gamma_agent=gamma_agent(erg.s_a, k_p, k_d, eps),
        position_gain=position_threshold_gain(k_p, k_d, eps),
        thrust_limits=(t_min, t_max),
    )
