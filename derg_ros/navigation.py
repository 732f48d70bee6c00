"""Navigation field rho(v_N, r), eqs. (25)-(36), and the projection of Algorithm 1 l. 20-21.

The field and its constraints are compiled functions on one agent
(:mod:`derg_ros.compiled`) that :func:`derg_ros.governor.governor_step` runs over every
agent; they work on positions only (the yaw attraction is the scalar case of (26)). The
goal's admissible point (section 7.2, once per goal) is :mod:`derg_ros.admissible`'s.

Constraint bookkeeping: every constraint j near the reference is described by its clearance
h_j [m] (wall: d - R_a - c_hat^T p^v; obstacle: C_j of (30); agent: C_ik of (35)) and its
unit normal n_j pointing to the admissible side, so that to first order
h_j(p^v + s) >= h_j(p^v) + n_j^T s (exact for walls, conservative for the convex obstacles).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from derg_ros.compiled import kernel, rows
from derg_ros.config import ConstraintTuning
from derg_ros.world import (
    World,
    pack_obstacles,
    pack_walls,
    unit_offset,
    wall_clearance_at,
)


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


NEIGHBOUR_COLUMNS = 5
"""Packed rows of neighbour slots: point (3) [m], 1.0 where valid, stale-data margin [m]
(walls and obstacles: :data:`derg_ros.world.WALL_COLUMNS`, ``OBSTACLE_COLUMNS``)."""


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

    Tuples in and out (registers, not arrays: see :func:`derg_ros.world.unit_offset`)."""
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
    use the other half), hence ``share`` = 1/2. ``neighbours`` (K, 5) of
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


@kernel
def half_space_gap(s_x: float, s_y: float, s_z: float, h: float, n_x: float, n_y: float,
                   n_z: float, margin: float, share: float) -> float:
    """b_j - n_j^T s with b_j = -share_j max(h_j - delta_j, 0): how far step s violates
    constraint j's half-space of :func:`project_step_into` (> 0: violated); -inf for a row
    that holds no constraint (h_j = +inf)."""
    if not np.isfinite(h):
        return -np.inf
    b = -share * max(h - margin, 0.0)
    return b - (n_x * s_x + n_y * s_y + n_z * s_z)


@kernel
def largest_gap(s_x: float, s_y: float, s_z: float, cons_h: np.ndarray,
                cons_n: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray,
                count: int) -> float:
    """max(0, max_j :func:`half_space_gap`) of step s over the first ``count`` rows."""
    worst = 0.0
    for j in range(count):
        worst = max(worst, half_space_gap(s_x, s_y, s_z, cons_h[j], cons_n[j, 0],
                                          cons_n[j, 1], cons_n[j, 2], cons_m[j], cons_s[j]))
    return worst


PROJECTION_FREE, PROJECTION_EXACT, PROJECTION_HELD = 0, 1, 2
"""What :func:`project_step_into` did: the step met every half-space (unchanged); it was
replaced by its exact projection; no projection was found within the tolerance (numerically
degenerate normals) and the step was set to zero, the hold (never seen in a campaign)."""
FEASIBLE_GAP = 1e-12
"""A step whose largest half-space gap is at most this [m] is feasible."""


@kernel
def _dot(a_x: float, a_y: float, a_z: float, b_x: float, b_y: float, b_z: float) -> float:
    return a_x * b_x + a_y * b_y + a_z * b_z


@kernel
def _bound(cons_h: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray, j: int) -> float:
    """b_j = -share_j max(h_j - delta_j, 0) of :func:`project_step_into` (<= 0)."""
    return -cons_s[j] * max(cons_h[j] - cons_m[j], 0.0)


@kernel
def project_step_into(step: np.ndarray, cons_h: np.ndarray, cons_n: np.ndarray,
                      cons_m: np.ndarray, cons_s: np.ndarray, count: int) -> int:
    """Replace a reference step s (3,) by its Euclidean projection onto the polyhedron of
    the static margins, so that no margin delta is crossed; returns a ``PROJECTION_*`` code.

    Algorithm 1 lines 20-21 in discrete time (DESIGN.md, "Projection"). For every
    constraint j < ``count`` we require h_j + n_j^T s >= min(h_j, delta_j) scaled by
    ``share``:

        P = {s : n_j^T s >= b_j for all j},   b_j = -share_j max(h_j - delta_j, 0) <= 0,

    so a reference at or inside its margin loses the inward normal component of its step,
    and one outside the margin may not jump past it. Hence {h_j >= delta_j} is forward
    invariant for every j at once. Rows with h_j = +inf, or with a zero normal (coincident
    points: 0 >= b_j always holds), constrain nothing.

    The projection s* = argmin {||x - s|| : x in P} is computed exactly, in finitely many
    operations, with no sweep count:

    1. Candidates. Every b_j <= 0, so 0 is in P; hence ||s* - s|| <= ||s|| and
       ||s*|| <= 2 ||s||. A constraint active at s* has |b_j| = |n_j^T s*| <=
       2 ||n_j|| ||s||, so only the rows with -b_j <= 2 ||n_j|| ||s|| can be active: those
       within a step of their margin (all others cost one test).
    2. Faces. By the KKT conditions s* - s = sum_j lambda_j n_j (lambda >= 0) over the
       active rows, and by Caratheodory's theorem for cones the sum can be taken over a
       linearly independent subset A, |A| <= 3. s* is then the projection of s onto the
       affine set {x : n_j^T x = b_j, j in A}.
    3. So s* is, among the projections of s onto the faces of one, two or three candidates
       with independent normals, the feasible one nearest to s (it is feasible and no
       feasible point is nearer). Feasible means every gap b_j - n_j^T x is at most
       :data:`FEASIBLE_GAP`.

    With k candidates this is k + k(k-1)/2 + k(k-1)(k-2)/6 faces, each checked against the
    ``count`` rows; k is rarely above 3. A step that already lies in P is returned as it is.
    Tested against an independent QP solution (Lawson and Hanson's least-distance program
    through NNLS) on random polyhedra (test_navigation.py).
    """
    s_x, s_y, s_z = step[0], step[1], step[2]
    if not largest_gap(s_x, s_y, s_z, cons_h, cons_n, cons_m, cons_s, count) > FEASIBLE_GAP:
        return PROJECTION_FREE
    length = np.sqrt(_dot(s_x, s_y, s_z, s_x, s_y, s_z))
    picked = np.empty(count, dtype=np.int64)
    k = 0
    for j in range(count):
        if not np.isfinite(cons_h[j]):
            continue
        nn = _dot(cons_n[j, 0], cons_n[j, 1], cons_n[j, 2],
                  cons_n[j, 0], cons_n[j, 1], cons_n[j, 2])
        if nn > 1e-24 and -_bound(cons_h, cons_m, cons_s, j) <= 2.0 * length * np.sqrt(nn):
            picked[k] = j
            k += 1
    best, found = np.inf, False
    b_x, b_y, b_z = 0.0, 0.0, 0.0
    for a in range(k):
        for c in range(a, k):
            for e in range(c, k):
                if (c == a) != (e == a):          # faces of sizes 1 (a = c = e), 2 (c = e)
                    continue                      # and 3 (a < c < e) only
                ja, jc, je = picked[a], picked[c], picked[e]
                size = 1 if a == e else (2 if c == e else 3)
                ok, x_x, x_y, x_z = face_projection(s_x, s_y, s_z, cons_h, cons_n, cons_m,
                                                    cons_s, ja, jc, je, size)
                if not ok:
                    continue
                d = _dot(x_x - s_x, x_y - s_y, x_z - s_z, x_x - s_x, x_y - s_y, x_z - s_z)
                if d < best and not largest_gap(x_x, x_y, x_z, cons_h, cons_n, cons_m,
                                                cons_s, count) > FEASIBLE_GAP:
                    best, found = d, True
                    b_x, b_y, b_z = x_x, x_y, x_z
    if found:
        step[0], step[1], step[2] = b_x, b_y, b_z
        return PROJECTION_EXACT
    step[:] = 0.0
    return PROJECTION_HELD


@kernel
def face_projection(s_x: float, s_y: float, s_z: float, cons_h: np.ndarray,
                    cons_n: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray, ja: int,
                    jc: int, je: int, size: int) -> tuple[bool, float, float, float]:
    """(independent, x): the projection x of s onto {x : n_j^T x = b_j} for the first
    ``size`` of rows (ja, jc, je) (:func:`project_step_into`); False where their normals
    are (numerically) dependent."""
    n1 = (cons_n[ja, 0], cons_n[ja, 1], cons_n[ja, 2])
    n2 = (cons_n[jc, 0], cons_n[jc, 1], cons_n[jc, 2])
    n3 = (cons_n[je, 0], cons_n[je, 1], cons_n[je, 2])
    r1 = _bound(cons_h, cons_m, cons_s, ja) - _dot(*n1, s_x, s_y, s_z)
    if size == 1:                                  # x = s + r1 n1 / ||n1||^2
        scale = r1 / _dot(*n1, *n1)
        return True, s_x + scale * n1[0], s_y + scale * n1[1], s_z + scale * n1[2]
    r2 = _bound(cons_h, cons_m, cons_s, jc) - _dot(*n2, s_x, s_y, s_z)
    g11, g12, g22 = _dot(*n1, *n1), _dot(*n1, *n2), _dot(*n2, *n2)
    if size == 2:                                  # x = s + N^T lambda, (N N^T) lambda = r
        det = g11 * g22 - g12 * g12
        if not det > 1e-12 * g11 * g22:
            return False, 0.0, 0.0, 0.0
        l1, l2 = (g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det
        return (True, s_x + l1 * n1[0] + l2 * n2[0], s_y + l1 * n1[1] + l2 * n2[1],
                s_z + l1 * n1[2] + l2 * n2[2])
    # Three independent normals: the face is the single point N x = b, x = s + N^-1 r.
    c23 = (n2[1] * n3[2] - n2[2] * n3[1], n2[2] * n3[0] - n2[0] * n3[2],
           n2[0] * n3[1] - n2[1] * n3[0])
    c31 = (n3[1] * n1[2] - n3[2] * n1[1], n3[2] * n1[0] - n3[0] * n1[2],
           n3[0] * n1[1] - n3[1] * n1[0])
    c12 = (n1[1] * n2[2] - n1[2] * n2[1], n1[2] * n2[0] - n1[0] * n2[2],
           n1[0] * n2[1] - n1[1] * n2[0])
    det = _dot(*n1, *c23)
    if not abs(det) > 1e-6 * np.sqrt(g11 * g22 * _dot(*n3, *n3)):
        return False, 0.0, 0.0, 0.0
    r3 = _bound(cons_h, cons_m, cons_s, je) - _dot(*n3, s_x, s_y, s_z)
    return (True, s_x + (r1 * c23[0] + r2 * c31[0] + r3 * c12[0]) / det,
            s_y + (r1 * c23[1] + r2 * c31[1] + r3 * c12[1]) / det,
            s_z + (r1 * c23[2] + r2 * c31[2] + r3 * c12[2]) / det)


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
    """``neighbours`` as (rows, K, 5) :data:`NEIGHBOUR_COLUMNS` rows for agents of leading
    shape ``lead`` (K = 0 without neighbours); rows already packed (..., K, 5), as
    :func:`derg_ros.receiver.neighbour_rows` gives them, are only reshaped."""
    if neighbours is None:
        return np.zeros((int(np.prod(lead, dtype=np.int64)), 0, NEIGHBOUR_COLUMNS))
    if isinstance(neighbours, np.ndarray):
        k = neighbours.shape[-2]
        return rows(neighbours, lead, (k, NEIGHBOUR_COLUMNS))
    k = neighbours.points.shape[-2]
    packed = np.empty(lead + (k, NEIGHBOUR_COLUMNS))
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
