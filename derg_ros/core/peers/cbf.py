"""Single-integrator CBF-QP on the applied reference (the ``cbf_si`` filter).

The reference is a single integrator, dp^v/dt = u, and each constraint of the D-ERG's
reference-level set is a control barrier function h_j(p^v) >= 0 (Ames, Xu, Grizzle and
Tabuada 2017, "Control barrier function based quadratic programs for safety critical
systems", IEEE TAC 62(8), eqs. (9)-(11); the pairwise form of Wang, Ames and Egerstedt
2017, "Safety barrier certificates for collisions in multirobot systems", IEEE T-RO 33(3),
section III):

- walls: h_w = d_w - R_a - c_hat_w^T p^v - delta_w (linear), grad h_w = -c_hat_w;
- obstacles: h_o = ||p^v - o||^2 - D_o^2 with D_o = R_o + R_a + delta_o;
- agents: h_ik = ||p^v_i - p^v_k||^2 - D_a^2 with D_a = 2 R_a + 2 S_a + m_k + delta_a,
  m_k the stale-data margin of the shared point (the D-ERG's agent constraint (37)).

The filter solves (the CBF-QP, with the class-K function alpha(h) = gamma h)

    u* = argmin ||u - u_nom||^2   s.t.   grad h_j^T u >= -gamma h_j   for every j,

where u_nom = nominal_speed x the attraction (27) towards the goal (the navigation field's
attraction, without repulsion). A pair constraint is shared as in Wang et al.: each agent
takes half of it (grad h_ik^T u_i >= -gamma h_ik / 2), so that the two halves add up to
the pair's condition when both agents filter. Divided by 2 ||p^v - o|| > 0, the squared
constraints read n_j^T u >= -gamma h_j / (2 ||p^v - o||) with the unit normal n_j, and
every bound is <= 0 while h_j >= 0: u = 0 is feasible, and the QP is the least-distance
projection :func:`~derg_ros.core.projection.project_step_into` solves exactly. A violated
constraint (h_j < 0) gets the bound 0: the reference may not go deeper. The result is
scaled to the D-ERG's reference speed cap (scaling keeps every bound <= 0 met) and
integrated by forward Euler, p^v+ = p^v + u* dt.

What this filter does not know is what the D-ERG's DSM adds: the tracking error of the
closed loop behind the reference, and the motors' saturation.
"""

from __future__ import annotations

import numpy as np

from derg_ros.core.compiled import kernel
from derg_ros.core.navigation import TUNING_DELTA, smoothing
from derg_ros.core.projection import project_step_into
from derg_ros.core.world import unit_offset, wall_clearance_at


@kernel
def nominal_velocity_into(p_v: np.ndarray, goal: np.ndarray, speed: float, eta: float,
                          u: np.ndarray) -> None:
    """u_nom = speed x (r - p^v) / max(||r - p^v||, eta) [m/s; world], the attraction (27)
    at ``speed``, into ``u`` (3,): the peers' nominal reference velocity."""
    d_x, d_y, d_z = goal[0] - p_v[0], goal[1] - p_v[1], goal[2] - p_v[2]
    scale = speed * smoothing(np.sqrt(d_x * d_x + d_y * d_y + d_z * d_z), eta)
    u[0], u[1], u[2] = d_x * scale, d_y * scale, d_z * scale


@kernel
def squared_barrier_bound(distance: float, reach: float, gain: float) -> float:
    """gamma (d^2 - D^2) / (2 d) [m/s]: the CBF condition 2 d n^T u >= -gamma (d^2 - D^2)
    of h = d^2 - D^2 divided by 2 d, written as n^T u >= -(this); 0 where h < 0."""
    return gain * max(distance * distance - reach * reach, 0.0) / (2.0 * max(distance, 1e-12))


@kernel
def cbf_si_rows_into(p_v: np.ndarray, walls: np.ndarray, obstacles: np.ndarray,
                     neighbours: np.ndarray, c: np.ndarray, cons_h: np.ndarray,
                     cons_n: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray) -> int:
    """The CBF-QP's constraints n_j^T u >= -cons_h[j] at p^v, in the rows
    :func:`~derg_ros.core.projection.project_step_into` reads (margin 0, share 1); returns
    their count. ``c`` is :func:`~derg_ros.core.governor_constants.governor_record`."""
    gain, radius = c[0]['cbf_gain'], c[0]['radius']
    j = 0
    for w in range(walls.shape[0]):
        h = wall_clearance_at(p_v, walls[w], radius) - c[0]['walls'][TUNING_DELTA]
        cons_h[j] = gain * max(h, 0.0)
        for k in range(3):
            cons_n[j, k] = -walls[w, k]
        j += 1
    for o in range(obstacles.shape[0]):
        dist, n_x, n_y, n_z = unit_offset(p_v, obstacles[o], obstacles[o, 4] > 0.5)
        reach = obstacles[o, 3] + radius + c[0]['obstacles'][TUNING_DELTA]
        cons_h[j] = squared_barrier_bound(dist, reach, gain)
        cons_n[j, 0], cons_n[j, 1], cons_n[j, 2] = n_x, n_y, n_z
        j += 1
    cylinder = c[0]['cylinder']
    for q in range(neighbours.shape[0]):
        if not neighbours[q, 3] > 0.5:
            continue
        dist, n_x, n_y, n_z = unit_offset(p_v, neighbours[q], cylinder)
        reach = (2.0 * radius + 2.0 * c[0]['s_a'] + neighbours[q, 4]
                 + c[0]['agents'][TUNING_DELTA])
        cons_h[j] = 0.5 * squared_barrier_bound(dist, reach, gain)   # this agent's half
        cons_n[j, 0], cons_n[j, 1], cons_n[j, 2] = n_x, n_y, n_z
        j += 1
    for q in range(j):
        cons_m[q], cons_s[q] = 0.0, 1.0
    return j


@kernel
def cbf_si_velocity_into(p_v: np.ndarray, goal: np.ndarray, walls: np.ndarray,
                         obstacles: np.ndarray, neighbours: np.ndarray, c: np.ndarray,
                         u: np.ndarray, cons_h: np.ndarray, cons_n: np.ndarray,
                         cons_m: np.ndarray, cons_s: np.ndarray) -> int:
    """u* of the CBF-QP at p^v (3,) towards ``goal`` (3,), capped at the reference speed
    cap, into ``u`` (3,) [m/s; world]; returns the projection's ``PROJECTION_*`` code."""
    nominal_velocity_into(p_v, goal, c[0]['nominal_speed'], c[0]['eta'], u)
    count = cbf_si_rows_into(p_v, walls, obstacles, neighbours, c, cons_h, cons_n, cons_m,
                             cons_s)
    code = project_step_into(u, cons_h, cons_n, cons_m, cons_s, count)
    speed = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    scale = min(1.0, c[0]['speed_max'] / max(speed, 1e-300))
    for k in range(3):
        u[k] *= scale
    return code
