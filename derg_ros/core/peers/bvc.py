"""Buffered Voronoi Cells (the ``bvc`` filter), as the Crazyflie firmware applies them.

Zhou, Wang, Bandyopadhyay and Schwager 2017, "Fast, on-line collision avoidance for
dynamic vehicles using buffered Voronoi cells", IEEE RA-L 2(2): agent i's buffered cell
among neighbours at positions p_k is (their eq. (3))

    V_i = {x : (x - (p_i + p_k) / 2)^T n_ik >= r_s  for every k},
    n_ik = (p_i - p_k) / ||p_i - p_k||,

a Voronoi cell shrunk by the safety radius r_s = R_a plus the shared point's stale-data
margin. The firmware's ``collision_avoidance.c`` keeps the position setpoint in this cell
by projecting it onto the cell; we add its bounding box as the walls (shrunk by R_a) and,
for each obstacle, the tangent plane at the closest point of the obstacle grown by R_a
(the separating half-space of a sphere or cylinder, which contains the agent).

The setpoint projected is the one a planner streams towards the goal: the applied
reference advanced by u_nom dt (:func:`~derg_ros.core.peers.cbf.nominal_velocity_into`). In
coordinates s = x - p_i every half-space reads n^T s >= -c with c >= 0 the clearance of
p_i, so s = 0 (the agent's own position) is in the cell and
:func:`~derg_ros.core.projection.project_step_into` gives the exact projection. The agents share
their positions, not their references (the firmware's peer-to-peer positions).
"""

from __future__ import annotations

import numpy as np

from derg_ros.core.compiled import kernel
from derg_ros.core.peers.cbf import nominal_velocity_into
from derg_ros.core.projection import project_step_into
from derg_ros.core.world import unit_offset, wall_clearance_at


@kernel
def buffered_cell_rows_into(p: np.ndarray, walls: np.ndarray, obstacles: np.ndarray,
                            neighbours: np.ndarray, c: np.ndarray, cons_h: np.ndarray,
                            cons_n: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray) -> int:
    """The buffered cell of the agent at ``p`` (3,) as rows n_j^T s >= -cons_h[j] in
    s = x - p (margin 0, share 1 for :func:`~derg_ros.core.projection.project_step_into`);
    ``neighbours`` hold the neighbours' shared positions. Returns the row count."""
    radius = c[0]['radius']
    j = 0
    for w in range(walls.shape[0]):
        cons_h[j] = max(wall_clearance_at(p, walls[w], radius), 0.0)
        for k in range(3):
            cons_n[j, k] = -walls[w, k]
        j += 1
    for o in range(obstacles.shape[0]):
        dist, n_x, n_y, n_z = unit_offset(p, obstacles[o], obstacles[o, 4] > 0.5)
        cons_h[j] = max(dist - obstacles[o, 3] - radius, 0.0)
        cons_n[j, 0], cons_n[j, 1], cons_n[j, 2] = n_x, n_y, n_z
        j += 1
    cylinder = c[0]['cylinder']
    for q in range(neighbours.shape[0]):
        if not neighbours[q, 3] > 0.5:
            continue
        dist, n_x, n_y, n_z = unit_offset(p, neighbours[q], cylinder)
        cons_h[j] = max(0.5 * dist - radius - neighbours[q, 4], 0.0)
        cons_n[j, 0], cons_n[j, 1], cons_n[j, 2] = n_x, n_y, n_z
        j += 1
    for q in range(j):
        cons_m[q], cons_s[q] = 0.0, 1.0
    return j


@kernel
def bvc_reference_into(p: np.ndarray, p_v: np.ndarray, goal: np.ndarray, walls: np.ndarray,
                       obstacles: np.ndarray, neighbours: np.ndarray, c: np.ndarray,
                       h: float, out: np.ndarray, cons_h: np.ndarray, cons_n: np.ndarray,
                       cons_m: np.ndarray, cons_s: np.ndarray) -> int:
    """The next applied position reference, the streamed setpoint p^v + u_nom h projected
    onto the buffered cell of the agent at p, into ``out`` (3,) [m; world]; returns the
    projection's ``PROJECTION_*`` code (``PROJECTION_HELD``: the agent's own position)."""
    nominal_velocity_into(p_v, goal, c[0]['nominal_speed'], c[0]['eta'], out)
    for k in range(3):
        out[k] = p_v[k] + out[k] * h - p[k]              # s = setpoint - p
    count = buffered_cell_rows_into(p, walls, obstacles, neighbours, c, cons_h, cons_n,
                                    cons_m, cons_s)
    code = project_step_into(out, cons_h, cons_n, cons_m, cons_s, count)
    for k in range(3):
        out[k] += p[k]
    return code
