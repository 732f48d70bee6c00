"""The reference filter's step of one agent, compiled: Algorithm 1 lines 6-37 for the
D-ERG (:func:`governor_step_into`: the Lyapunov level (16), the saturation DSM (47), (53)
or (55) with the inner loop's bounds, the navigation field (25), the position DSMs (58),
(61) and (64), Delta (39), the projected and speed-capped Euler step (20)-(21) and the yaw
ERG (56)), a peer of :mod:`derg_ros.core.peers` behind the same interface
(:func:`peer_step_into`), and both over rows of agents (:func:`governor_rows`). The row
each writes is the ``OUT_*`` layout; :mod:`derg_ros.core.governor` is the public interface
over any leading axes."""

from __future__ import annotations

import numpy as np

from derg_ros.core.compiled import inline_kernel, kernel
from derg_ros.core.control import (
    PSC_OUT,
    PSC_OUT_THRUST_VECTOR,
    PSC_OUT_VOLTAGES,
    PSC_WORK,
    pre_stabilizing_control_into,
)
from derg_ros.core.governor_constants import DSM_OPT_INV, DSM_OPT_LYAP, DSM_TRAD_LYAP
from derg_ros.core.navigation import (
    TUNING_KAPPA,
    navigation_field_into,
    smoothing,
)
from derg_ros.core.peers.bvc import bvc_reference_into
from derg_ros.core.peers.cbf import cbf_si_velocity_into
from derg_ros.core.peers.cbf_di import BOX_ROWS, cbf_di_reference_into
from derg_ros.core.projection import PROJECTION_HELD, project_step_into
from derg_ros.core.safety_margin import (
    attitude_margin,
    block_quadratic,
    dsm_agent,
    dsm_position_constraints,
    dsm_saturation_invariant,
    dsm_saturation_lyapunov,
    dsm_saturation_proven,
    dsm_yaw,
    inner_loop_errors,
    inner_loop_margin,
    motor_margin,
    proven_level,
    total_dsm,
)

OUT_V, OUT_DELTA, OUT_DSM_S, OUT_DSM_W, OUT_DSM_O, OUT_DSM_A, OUT_DSM_YAW = \
    0, 4, 5, 6, 7, 8, 9
OUT_RHO, OUT_VOLTAGES, OUT_PROJECTION, OUT_SIZE = 10, 14, 18, 19
"""Layout of one agent's row written by :func:`governor_step_into` (``OUT_PROJECTION``:
the ``PROJECTION_*`` code of the step's projection, :func:`project_step_into`)."""
DSM_COLUMNS = {'delta': OUT_DELTA, 'dsm_s': OUT_DSM_S, 'dsm_w': OUT_DSM_W, 'dsm_o': OUT_DSM_O,
               'dsm_a': OUT_DSM_A, 'dsm_yaw': OUT_DSM_YAW}
"""Delta (39) and each of its terms by name, and their columns in the ``OUT_*`` row (what
the simulator records, the diagnostics publish and the summaries plot)."""


W_E, W_E_DOT, W_PSC, W_PARTS = 0, 3, 6, 6 + PSC_OUT


W_STEP, W_PSC_WORK = W_PARTS + 12, W_PARTS + 15


GOVERNOR_WORK = W_PSC_WORK + PSC_WORK
"""Layout of :func:`governor_step_into`'s ``work``: e and e_dot of (16), the PSC's output,
the navigation field's parts, the reference step and the PSC's own scratch."""


@inline_kernel
def inputs_finite(x: np.ndarray, r: np.ndarray, hold: bool) -> bool:
    """Whether a step may move v: no ``hold``, and a finite state x (12,) and goal r (4,)
    (bad input holds: Delta = 0)."""
    finite = not hold
    for k in range(12):
        finite = finite and np.isfinite(x[k])
    for k in range(4):
        finite = finite and np.isfinite(r[k])
    return finite


@inline_kernel
def saturation_dsm(dsm: int, v_level: float, v_t: float, gamma_min: float,
                   gamma_mean: float, margin: float, kappa_s: float) -> float:
    """The saturation DSM of the strategy ``dsm``: Trad Lyap (47) of the level (16), Opt
    Lyap (53) or Opt Inv (55) of the level (48) ``v_t``, from the thresholds Gamma and the
    motor margin (scalars only: no array crosses the call)."""
    if dsm == DSM_TRAD_LYAP:
        return dsm_saturation_lyapunov(v_level, gamma_min, kappa_s)             # (47)
    if dsm == DSM_OPT_LYAP:
        return dsm_saturation_lyapunov(v_t, gamma_min, kappa_s)                 # (53)
    return dsm_saturation_invariant(v_t, gamma_min, gamma_mean, margin, kappa_s)  # (55)


@inline_kernel
def yaw_reference(v_psi: float, goal_psi: float, inner: float, finite: bool, on: bool,
                  kappa_yaw: float, eta_psi: float, h: float) -> tuple[float, float, float]:
    """The yaw reference's step: with the yaw ERG, (psi^v + DSM_yaw rho_psi h, rho_psi,
    DSM_yaw (56)) with the smoothed field (27); without it the goal's yaw as it is, rho_psi
    0 and DSM_yaw +inf. Bad input holds (DSM_yaw 0)."""
    if not on:
        return goal_psi, 0.0, np.inf
    yaw_term = dsm_yaw(inner, kappa_yaw) if finite else 0.0                      # (56)
    d = goal_psi - v_psi
    rho = d * smoothing(np.abs(d), eta_psi) if finite else 0.0
    return v_psi + yaw_term * rho * h, rho, yaw_term


PROVEN_BISECTIONS = 40
"""Halvings of :func:`proven_step_into`'s search for the step's fraction."""


@kernel
def proven_step_into(x: np.ndarray, v: np.ndarray, new: np.ndarray, p: np.ndarray
                     ) -> float:
    """The discrete-time half of the proven set's ERG argument: the state x (12,) must lie
    in the set {V <= 1} of the reference it flies to next (between two steps V only
    decays, design/proven_set.py). When the step v (4,) -> ``new`` (4,) would break that,
    ``new`` is moved back along the step to a fraction of it with V(x, new) <= 1, found by
    bisection (v itself when V(x, v) > 1 already: hold). Returns the fraction kept."""
    if proven_level(x, new, p) <= 1.0:
        return 1.0
    d0, d1, d2, d3 = new[0] - v[0], new[1] - v[1], new[2] - v[2], new[3] - v[3]
    low, high = 0.0, 1.0
    if proven_level(x, v, p) <= 1.0:
        for _ in range(PROVEN_BISECTIONS):
            mid = 0.5 * (low + high)
            new[0], new[1], new[2], new[3] = (v[0] + mid * d0, v[1] + mid * d1,
                                              v[2] + mid * d2, v[3] + mid * d3)
            if proven_level(x, new, p) <= 1.0:
                low = mid
            else:
                high = mid
    new[0], new[1], new[2], new[3] = (v[0] + low * d0, v[1] + low * d1, v[2] + low * d2,
                                      v[3] + low * d3)
    return low


@kernel
def governor_step_into(x: np.ndarray, v: np.ndarray, r: np.ndarray, hold: bool,
                       walls: np.ndarray, obstacles: np.ndarray, neighbours: np.ndarray,
                       c: np.ndarray, h: float, out: np.ndarray, cons_h: np.ndarray,
                       cons_n: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray,
                       work: np.ndarray) -> None:
    """One D-ERG step of one agent, Algorithm 1 lines 6-37
    (:func:`~derg_ros.core.governor.governor_step`): x (12,) state, v (4,) applied and r
    (4,) admissible desired reference, packed walls, obstacles and neighbours
    (:mod:`derg_ros.core.navigation`), ``c`` of
    :func:`~derg_ros.core.governor_constants.governor_record`, h the Euler step [s]. Writes
    the ``OUT_*`` row ``out``; the constraint arrays (at least W + O + K rows) and ``work``
    (:data:`GOVERNOR_WORK`,) are scratch (no call allocates)."""
    finite = inputs_finite(x, r, hold)
    goal = r if finite else v                       # bad input: hold (Delta = 0 below)
    e, e_dot = work[W_E:W_E + 3], work[W_E_DOT:W_E_DOT + 3]
    for k in range(3):
        e[k] = x[k] - v[k]
        e_dot[k] = x[6 + k]
    v_level = block_quadratic(c[0]['p_block'], e, e_dot)                    # (16)
    # Dynamic safety margin, lines 23-32.
    psc, voltages = work[W_PSC:W_PSC + PSC_OUT], out[OUT_VOLTAGES:OUT_VOLTAGES + 4]
    margin, voltages[:] = np.nan, np.nan
    if c[0]['need_u']:
        pre_stabilizing_control_into(x, v, c[0]['psc'], c[0]['mixer_inverse'], psc,
                                     work[W_PSC_WORK:W_PSC_WORK + PSC_WORK])
        voltages[:] = psc[PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4]
        margin = motor_margin(voltages, c[0]['u_min'], c[0]['u_max'])
    dsm, kappa_s = c[0]['dsm'], c[0]['kappa_s']
    v_t = v_level if dsm == DSM_TRAD_LYAP else block_quadratic(c[0]['p_t'], e, e_dot)  # (48)
    dsm_s = saturation_dsm(dsm, v_level, v_t, c[0]['gamma_min'], c[0]['gamma_mean'],
                           margin, kappa_s)
    inner = margin
    if c[0]['proven_on']:     # every strategy on the proven 12-state set instead
        inner = 1.0 - proven_level(x, v, c[0]['proven_p'])
        dsm_s = dsm_saturation_proven(inner, margin, dsm == DSM_OPT_INV, kappa_s)
    elif c[0]['bounds_on']:   # the inner loop's bounds and motor reserve, every strategy
        tilt, tilt_rate, yaw_error, yaw_rate = inner_loop_errors(
            x, v, psc[PSC_OUT_THRUST_VECTOR:PSC_OUT_THRUST_VECTOR + 3])
        inner = inner_loop_margin(margin, attitude_margin(
            tilt, tilt_rate, yaw_error, yaw_rate, c[0]['bounds']), c[0]['reserve'])
        dsm_s = min(dsm_s, kappa_s * inner)
    # Navigation field, lines 10-19, and the position DSMs (58), (61), (64).
    parts = work[W_PARTS:W_PARTS + 12].reshape(4, 3)
    agents_on = c[0]['agent_constraints']
    count = navigation_field_into(
        v[0:3], goal[0:3], walls, obstacles, neighbours if agents_on else neighbours[:0],
        c[0]['radius'], c[0]['eta'], c[0]['walls'], c[0]['obstacles'], c[0]['agents'],
        c[0]['s_a'], c[0]['cylinder'], parts, cons_h, cons_n, cons_m, cons_s)
    n_walls, n_obstacles, gain = walls.shape[0], obstacles.shape[0], c[0]['position_gain']
    dsm_w = dsm_position_constraints(cons_h[:n_walls], v_level, gain,
                                     c[0]['walls'][TUNING_KAPPA])
    dsm_o = dsm_position_constraints(cons_h[n_walls:n_walls + n_obstacles], v_level, gain,
                                     c[0]['obstacles'][TUNING_KAPPA])
    dsm_a = (dsm_agent(c[0]['gamma_agent'], v_level, c[0]['agents'][TUNING_KAPPA])
             if agents_on else np.inf)
    delta = total_dsm(dsm_s, dsm_w, dsm_o, dsm_a)                           # (39)
    if c[0]['constant_delta_on']:                   # NF-only baseline, section 8.5
        delta = c[0]['constant_delta']
    rho = out[OUT_RHO:OUT_RHO + 4]
    for k in range(3):
        rho[k] = parts[0, k] + parts[1, k] + parts[2, k] + parts[3, k]
    if not finite:                                  # bad input holds
        delta, rho[:3] = 0.0, 0.0
    # Lines 20-21 (projection at the static margins) and 34-36 (scale and integrate).
    step = work[W_STEP:W_STEP + 3]
    for k in range(3):
        step[k] = delta * rho[k] * h
    out[OUT_PROJECTION] = project_step_into(step, cons_h, cons_n, cons_m, cons_s, count)
    # Scaling a step down keeps every projected half-space n^T s >= -b (b >= 0) satisfied.
    length = np.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
    scale = min(1.0, c[0]['speed_max'] * h / max(length, 1e-300))
    for k in range(3):
        out[OUT_V + k] = v[k] + step[k] * scale
    out[OUT_V + 3], rho[3], yaw_term = yaw_reference(
        v[3], goal[3], inner, finite, c[0]['yaw_erg'], c[0]['kappa_yaw'], c[0]['eta_psi'], h)
    if c[0]['proven_on']:           # a step may not take v where x is outside its set
        delta *= proven_step_into(x, v, out[OUT_V:OUT_V + 4], c[0]['proven_p'])
    out[OUT_DELTA], out[OUT_DSM_S], out[OUT_DSM_W] = delta, dsm_s, dsm_w
    out[OUT_DSM_O], out[OUT_DSM_A], out[OUT_DSM_YAW] = dsm_o, dsm_a, yaw_term


FILTER_DERG, FILTER_NF, FILTER_CBF_SI, FILTER_BVC, FILTER_CBF_DI, FILTER_ORCA = range(6)
"""The kernel's codes of :data:`~derg_ros.core.params.FILTERS` (``FILTER_CODES``). ORCA's
references are computed in Python (:mod:`derg_ros.core.peers.orca`); in the kernel its code
holds v."""


PEER_ROWS = BOX_ROWS
"""Constraint rows a peer writes beyond one per wall, obstacle and neighbour slot (the
second-order CBF's acceleration box): the scratch of a step has this many more."""


@kernel
def peer_step_into(x: np.ndarray, v: np.ndarray, r: np.ndarray, hold: bool,
                   walls: np.ndarray, obstacles: np.ndarray, neighbours: np.ndarray,
                   c: np.ndarray, h: float, out: np.ndarray, cons_h: np.ndarray,
                   cons_n: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray) -> None:
    """One step of a peer filter of :mod:`derg_ros.core.peers` with the governor's interface
    and ``OUT_*`` row: ``OUT_V`` the next applied reference, ``OUT_RHO`` its velocity
    [m/s], ``OUT_PROJECTION`` the QP's code, the DSM columns NaN (a peer has none) and
    ``OUT_DELTA`` 1 (0 where it held). Bad input (non-finite state or goal) or ``hold``
    (stale neighbour data) holds v, as the D-ERG does. The yaw reference is the goal's.
    An unknown code holds v and reports ``PROJECTION_HELD``."""
    code = c[0]['filter']
    out[:] = np.nan
    finite = inputs_finite(x, r, hold)
    for k in range(4):
        out[OUT_V + k] = v[k]
    out[OUT_RHO:OUT_RHO + 4] = 0.0
    out[OUT_DELTA] = 0.0
    out[OUT_PROJECTION] = 0.0
    if not finite:
        return
    velocity = out[OUT_RHO:OUT_RHO + 3]
    if code == FILTER_CBF_SI:
        out[OUT_PROJECTION] = cbf_si_velocity_into(v[0:3], r[0:3], walls, obstacles,
                                                   neighbours, c, velocity, cons_h,
                                                   cons_n, cons_m, cons_s)
        for k in range(3):
            out[OUT_V + k] = v[k] + velocity[k] * h
    elif code == FILTER_BVC:
        nxt = out[OUT_V:OUT_V + 3]
        out[OUT_PROJECTION] = bvc_reference_into(x[0:3], v[0:3], r[0:3], walls, obstacles,
                                                 neighbours, c, h, nxt, cons_h, cons_n,
                                                 cons_m, cons_s)
        for k in range(3):
            velocity[k] = (nxt[k] - v[k]) / h
    elif code == FILTER_CBF_DI:
        nxt = out[OUT_V:OUT_V + 3]
        out[OUT_PROJECTION] = cbf_di_reference_into(x[0:3], x[6:9], r[0:3], walls,
                                                    obstacles, neighbours, c, nxt, cons_h,
                                                    cons_n)
        for k in range(3):
            velocity[k] = (nxt[k] - v[k]) / h
    else:
        out[OUT_PROJECTION] = PROJECTION_HELD
        return
    out[OUT_DELTA] = 1.0
    out[OUT_V + 3] = r[3]


@kernel
def reference_filter_step_into(x: np.ndarray, v: np.ndarray, r: np.ndarray, hold: bool,
                               walls: np.ndarray, obstacles: np.ndarray,
                               neighbours: np.ndarray, c: np.ndarray, h: float,
                               out: np.ndarray, cons_h: np.ndarray, cons_n: np.ndarray,
                               cons_m: np.ndarray, cons_s: np.ndarray, work: np.ndarray
                               ) -> None:
    """One step of the agent's reference filter: the D-ERG or NF-only
    (:func:`governor_step_into`), or a peer (:func:`peer_step_into`), as ``c[0]['filter']``
    says; same arguments and ``OUT_*`` row."""
    if c[0]['filter'] <= FILTER_NF:
        governor_step_into(x, v, r, hold, walls, obstacles, neighbours, c, h, out, cons_h,
                           cons_n, cons_m, cons_s, work)
    else:
        peer_step_into(x, v, r, hold, walls, obstacles, neighbours, c, h, out, cons_h,
                       cons_n, cons_m, cons_s)


@kernel
def governor_rows(x: np.ndarray, v: np.ndarray, r: np.ndarray, hold: np.ndarray,
                   world_index: np.ndarray, walls: np.ndarray, obstacles: np.ndarray,
                   neighbours: np.ndarray, c: np.ndarray, h: float, out: np.ndarray) -> None:
    """:func:`reference_filter_step_into` of every row: states ``x`` (N, 12), references
    ``v`` and goals ``r`` (N, 4), ``hold`` (N,), each row's packed world ``world_index``
    (N,) into ``walls`` and ``obstacles``, packed neighbours (N, K, 8), constants ``c``,
    step ``h`` [s], ``OUT_*`` rows into ``out`` (N, OUT_SIZE)."""
    size = walls.shape[1] + obstacles.shape[1] + neighbours.shape[1] + PEER_ROWS
    cons_h, cons_n = np.empty(size), np.empty((size, 3))
    cons_m, cons_s = np.empty(size), np.empty(size)
    work = np.empty(GOVERNOR_WORK)
    for i in range(x.shape[0]):
        w = world_index[i]
        reference_filter_step_into(x[i], v[i], r[i], hold[i], walls[w], obstacles[w],
                                   neighbours[i], c, h, out[i], cons_h, cons_n, cons_m,
                                   cons_s, work)
