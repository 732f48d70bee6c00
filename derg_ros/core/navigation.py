"""Navigation field rho(v_N, r), eqs. (25)-(36), and the constraints it projects on.

The field and its constraints are compiled functions on one agent
(:mod:`derg_ros.core.compiled`) that :func:`derg_ros.core.governor.governor_step` runs over every
agent; they work on positions only (the yaw attraction is the scalar case of (26)). The
goal's admissible point (section 7.2, once per goal) is :mod:`derg_ros.core.admissible`'s, and
the projection of the step onto the constraints (Algorithm 1 lines 20-21)
:mod:`derg_ros.core.projection`'s.

Constraint bookkeeping: every constraint j near the reference is described by its clearance
h_j [m] (wall: d - R_a - c_hat^T p^v; obstacle: C_j of (30); agent: C_ik of (35)) and its
unit normal n_j pointing to the admissible side, so that to first order
h_j(p^v + s) >= h_j(p^v) + n_j^T s (exact for walls, conservative for the convex obstacles).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from derg_ros.core.compiled import kernel, rows
from derg_ros.core.params import ConstraintTuning
from derg_ros.core.world import World, pack_obstacles, pack_walls, unit_offset, wall_clearance_at


class NeighbourSet(NamedTuple):
    """What agent i knows of its neighbours, shape (..., K, 3) with a validity mask."""

    points: np.ndarray
    """p^v_k (distributed) or worst-case p^{v,WC}_k (decentralized) [m; world], (..., K, 3)."""
    valid: np.ndarray
    """True where slot k holds a neighbour in range, (..., K)."""
    margin: np.ndarray | float = 0.0
    """Extra clearance [m] per neighbour for stale data (added to 2 R_a + 2 S_a), (..., K)."""


TUNING_KAPPA, TUNING_ZETA, TUNING_DELTA, TUNING_ALPHA = 0, 1, 2, 3
"""Indices into :func:`tuning_vector`."""


def tuning_vector(tuning: ConstraintTuning) -> np.ndarray:
    """(kappa, zeta [m], delta [m], alpha) of one constraint class, as the kernels read it."""
    return np.array([tuning.kappa, tuning.zeta, tuning.delta, tuning.alpha], dtype=np.float64)


NEIGHBOUR_COLUMNS = 8
"""Packed rows of neighbour slots: point (3) [m], 1.0 where valid, stale-data margin [m],
the sender's velocity (3) [m/s; world] where the filter shares it
(:attr:`~derg_ros.core.params.FilterParams.shares_velocities`; 0 otherwise) (walls and
obstacles: :data:`derg_ros.core.world.WALL_COLUMNS`, ``OBSTACLE_COLUMNS``)."""
NEIGHBOUR_VELOCITY = 5
"""First of the three velocity columns of a packed neighbour row."""


class Constraints(NamedTuple):
    """Scratch of one agent's constraints near its reference, filled by the
    ``*_constraints_into`` kernels (rows 0..J-1 in use)."""

    clearance: np.ndarray
    """h_j [m], (J_max,); +inf for a slot that holds no constraint."""
    normal: np.ndarray
    """n_j [unit; world], (J_max, 3)."""
    margin: np.ndarray
    """delta_j [m], (J_max,)."""
    share: np.ndarray
    """Fraction of the slack h_j - delta_j this agent may use in one step, (J_max,)."""


def constraint_scratch(size: int) -> Constraints:
    """Empty :class:`Constraints` for up to ``size`` constraints."""
    return Constraints(np.empty(size), np.empty((size, 3)), np.empty(size), np.empty(size))


@kernel
def smoothing(length: float, eta: float) -> float:
    """1 / max(||x||, eta): l(x, eta) = x / max(||x||, eta) of eq. (27) is x times this."""
    return 1.0 / max(length, eta)


@kernel
def repulsion_magnitude(clearance: float, zeta: float, delta: float) -> float:
    """max((zeta - h) / (zeta - delta), 0), the linear repulsion of (29), (30), (35)."""
    return max((zeta - clearance) / (zeta - delta), 0.0)


@kernel
def circulation(n_x: float, n_y: float, n_z: float, cylinder: bool
                ) -> tuple[float, float, float]:
    """Unit vector perpendicular to the radial normal n, eqs. (32), (33), (36).

    Cylinders circulate in the xy-plane, (-n_y, n_x, 0); spheres about w x n with
    w = (1, 1, 1) / sqrt(3), written out (the scale goes in the normalisation). Zero where
    w is parallel to n.
    """
    if cylinder:
        return -n_y, n_x, 0.0
    a = n_z - n_y
    b = n_x - n_z
    c = n_y - n_x
    length = max(np.sqrt(a * a + b * b + c * c), 1e-12)
    return a / length, b / length, c / length


@kernel
def add_radial_field(rho: tuple[float, float, float], n: tuple[float, float, float],
                     clearance: float, tuning: np.ndarray, cylinder: bool
                     ) -> tuple[float, float, float]:
    """``rho`` plus the linear repulsion along the normal ``n`` of (30)/(35) and, within
    zeta and with alpha > 0, the circulation (32)/(33)/(36).

    Tuples in and out (registers, not arrays: see :func:`derg_ros.core.world.unit_offset`)."""
    zeta, alpha = tuning[TUNING_ZETA], tuning[TUNING_ALPHA]
    mag = repulsion_magnitude(clearance, zeta, tuning[TUNING_DELTA])
    r_x, r_y, r_z = rho[0] + mag * n[0], rho[1] + mag * n[1], rho[2] + mag * n[2]
    if alpha > 0.0 and clearance <= zeta:
        c_x, c_y, c_z = circulation(n[0], n[1], n[2], cylinder)
        r_x, r_y, r_z = r_x + alpha * c_x, r_y + alpha * c_y, r_z + alpha * c_z
    return r_x, r_y, r_z


@kernel
def wall_constraints_into(p_v: np.ndarray, walls: np.ndarray, radius: float,
                          tuning: np.ndarray, rho: np.ndarray, cons_h: np.ndarray,
                          cons_n: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray,
                          j: int) -> int:
    """Wall repulsion (29), added to ``rho`` (3,), and the wall constraints (8) seen from
    p^v, written to the constraint rows from ``j`` on; returns the next free row.

    h_w = d_w - R_a - c_hat_w^T p^v with normal -c_hat_w (exact: walls are planes).
    """
    zeta, delta = tuning[TUNING_ZETA], tuning[TUNING_DELTA]
    for w in range(walls.shape[0]):
        h = wall_clearance_at(p_v, walls[w], radius)
        mag = repulsion_magnitude(h, zeta, delta)
        for k in range(3):
            rho[k] -= mag * walls[w, k]
            cons_n[j, k] = -walls[w, k]
        cons_h[j], cons_m[j], cons_s[j] = h, delta, 1.0
        j += 1
    return j


@kernel
def obstacle_constraints_into(p_v: np.ndarray, obstacles: np.ndarray, radius: float,
                              tuning: np.ndarray, rho: np.ndarray, cons_h: np.ndarray,
                              cons_n: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray,
                              j: int) -> int:
    """Obstacle repulsion (30) plus circulation (32)/(33), added to ``rho``, and the
    constraints (9), C_j = ||p^v - o_j||_(xy for cylinders) - R_o - R_a with the radial
    unit normal, written from row ``j`` on; returns the next free row."""
    field = (rho[0], rho[1], rho[2])
    for o in range(obstacles.shape[0]):
        cylinder = obstacles[o, 4] > 0.5
        dist, n_x, n_y, n_z = unit_offset(p_v, obstacles[o], cylinder)
        h = dist - obstacles[o, 3] - radius
        field = add_radial_field(field, (n_x, n_y, n_z), h, tuning, cylinder)
        cons_h[j], cons_m[j], cons_s[j] = h, tuning[TUNING_DELTA], 1.0
        cons_n[j, 0], cons_n[j, 1], cons_n[j, 2] = n_x, n_y, n_z
        j += 1
    rho[0], rho[1], rho[2] = field
    return j


@kernel
def agent_constraints_into(p_v: np.ndarray, neighbours: np.ndarray, radius: float,
                           s_a: float, tuning: np.ndarray, cylinder: bool, rho: np.ndarray,
                           cons_h: np.ndarray, cons_n: np.ndarray, cons_m: np.ndarray,
                           cons_s: np.ndarray, j: int) -> int:
    """Agent repulsion (35) plus circulation (36), added to ``rho``, and the auxiliary
    constraint (37), written from row ``j`` on; returns the next free row.

    C_ik = ||p^v_k - p^v_i||_(xy) - 2 R_a - 2 S_a - margin_k, with the unit normal pointing
    away from neighbour k; a slot that holds no neighbour gets C_ik = +inf (no repulsion,
    never projected). Each agent may use half of the slack per step (the other agent may
    use the other half), hence ``share`` = 1/2. ``neighbours`` (K, 8) of
    :data:`NEIGHBOUR_COLUMNS`.
    """
    field = (rho[0], rho[1], rho[2])
    for q in range(neighbours.shape[0]):
        cons_m[j], cons_s[j] = tuning[TUNING_DELTA], 0.5
        if not neighbours[q, 3] > 0.5:
            cons_h[j] = np.inf
            cons_n[j, 0], cons_n[j, 1], cons_n[j, 2] = 0.0, 0.0, 0.0
            j += 1
            continue
        dist, n_x, n_y, n_z = unit_offset(p_v, neighbours[q], cylinder)  # -p_ik: away from k
        h = dist - 2.0 * radius - 2.0 * s_a - neighbours[q, 4]
        field = add_radial_field(field, (n_x, n_y, n_z), h, tuning, cylinder)
        cons_h[j] = h
        cons_n[j, 0], cons_n[j, 1], cons_n[j, 2] = n_x, n_y, n_z
        j += 1
    rho[0], rho[1], rho[2] = field
    return j


NAV_ATTRACTION, NAV_WALLS, NAV_OBSTACLES, NAV_AGENTS = 0, 1, 2, 3
"""Rows of the navigation-field parts written by :func:`navigation_field_into`."""


@kernel
def navigation_field_into(p_v: np.ndarray, goal: np.ndarray, walls: np.ndarray,
                          obstacles: np.ndarray, neighbours: np.ndarray, radius: float,
                          eta: float, wall_tuning: np.ndarray, obstacle_tuning: np.ndarray,
                          agent_tuning: np.ndarray, s_a: float, cylinder: bool,
                          parts: np.ndarray, cons_h: np.ndarray, cons_n: np.ndarray,
                          cons_m: np.ndarray, cons_s: np.ndarray) -> int:
    """The navigation field rho(v_N, r) of (25) at p^v (3,) towards ``goal`` (3,), in its
    parts: ``parts`` (4, 3) gets the attraction (26)-(27), the wall repulsion (29), the
    obstacle terms (30)-(33) and the agent terms (34)-(36) (rows ``NAV_*``); their sum is
    rho. The constraints (walls, then obstacles, then agents) fill the constraint rows;
    returns their count."""
    d_x, d_y, d_z = goal[0] - p_v[0], goal[1] - p_v[1], goal[2] - p_v[2]
    scale = smoothing(np.sqrt(d_x * d_x + d_y * d_y + d_z * d_z), eta)
    parts[NAV_ATTRACTION, 0] = d_x * scale
    parts[NAV_ATTRACTION, 1] = d_y * scale
    parts[NAV_ATTRACTION, 2] = d_z * scale
    parts[1:, :] = 0.0
    j = wall_constraints_into(p_v, walls, radius, wall_tuning, parts[NAV_WALLS], cons_h,
                              cons_n, cons_m, cons_s, 0)
    j = obstacle_constraints_into(p_v, obstacles, radius, obstacle_tuning,
                                  parts[NAV_OBSTACLES], cons_h, cons_n, cons_m, cons_s, j)
    return agent_constraints_into(p_v, neighbours, radius, s_a, agent_tuning, cylinder,
                                  parts[NAV_AGENTS], cons_h, cons_n, cons_m, cons_s, j)


def pack_neighbours(neighbours: NeighbourSet | np.ndarray | None, lead: tuple[int, ...]
                    ) -> np.ndarray:
    """``neighbours`` as (rows, K, 8) :data:`NEIGHBOUR_COLUMNS` rows for agents of leading
    shape ``lead`` (K = 0 without neighbours); rows already packed (..., K, 8), as
    :func:`derg_ros.radio.receiver.neighbour_rows` gives them, are only reshaped."""
    if neighbours is None:
        return np.zeros((math.prod(lead), 0, NEIGHBOUR_COLUMNS))
    if isinstance(neighbours, np.ndarray):
        k = neighbours.shape[-2]
        return rows(neighbours, lead, (k, NEIGHBOUR_COLUMNS))
    k = neighbours.points.shape[-2]
    packed = np.zeros(lead + (k, NEIGHBOUR_COLUMNS))     # the velocity columns stay 0
    packed[..., :3] = neighbours.points
    packed[..., 3] = neighbours.valid
    packed[..., 4] = neighbours.margin
    return packed.reshape(-1, k, NEIGHBOUR_COLUMNS)


class NavigationTerms(NamedTuple):
    """The parts of rho (25) at one reference and the clearances of its constraints."""

    attraction: np.ndarray
    """(26)-(27), (3,)."""
    walls: np.ndarray
    """(29), (3,)."""
    obstacles: np.ndarray
    """(30)-(33), (3,)."""
    agents: np.ndarray
    """(34)-(36), (3,)."""
    wall_clearance: np.ndarray
    """h_w [m], (W,)."""
    obstacle_clearance: np.ndarray
    """C_j [m], (O,)."""
    agent_clearance: np.ndarray
    """C_ik [m], (K,); +inf where no neighbour."""

    @property
    def total(self) -> np.ndarray:
        """rho = the sum of the parts, (3,)."""
        return self.attraction + self.walls + self.obstacles + self.agents


def navigation_terms(p_v: np.ndarray, goal: np.ndarray, world: World,
                     neighbours: NeighbourSet | None, *, radius: float, eta: float,
                     walls: ConstraintTuning, obstacles: ConstraintTuning,
                     agents: ConstraintTuning, s_a: float,
                     cylinder: bool) -> NavigationTerms:
    """:func:`navigation_field_into` of one agent at p^v (3,) (for diagnostics; the
    governor calls the kernel itself). ``world`` holds one world (no leading axes)."""
    wall_rows, obstacle_rows = pack_walls(world), pack_obstacles(world)
    nb = pack_neighbours(neighbours, ())[0]
    w, o = wall_rows.shape[0], obstacle_rows.shape[0]
    cons = constraint_scratch(w + o + nb.shape[0])
    parts = np.empty((4, 3))
    navigation_field_into(np.asarray(p_v, dtype=float), np.asarray(goal, dtype=float),
                          wall_rows, obstacle_rows, nb, radius, eta, tuning_vector(walls),
                          tuning_vector(obstacles), tuning_vector(agents), s_a, cylinder,
                          parts, *cons)
    h = cons.clearance
    return NavigationTerms(*parts, h[:w].copy(), h[w:w + o].copy(), h[w + o:].copy())
