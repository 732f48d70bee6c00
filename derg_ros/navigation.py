"""Navigation field rho(v_N, r), eqs. (25)-(36), and the projection of Algorithm 1 l. 20-21.

All functions work on positions only (the yaw attraction is the scalar case of (26)) and
broadcast over leading axes (agents, worlds).

Constraint bookkeeping: every constraint j near the reference is described by its clearance
h_j [m] (wall: d - R_a - c_hat^T p^v; obstacle: C_j of (30); agent: C_ik of (35)) and its
unit normal n_j pointing to the admissible side, so that to first order
h_j(p^v + s) >= h_j(p^v) + n_j^T s (exact for walls, conservative for the convex obstacles).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from derg_ros.config import ConstraintTuning
from derg_ros.world import World, obstacle_offset

CIRCULATION_AXIS = np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)
"""w of (33): spheres circulate about w x (p^v - o)."""


class NeighbourSet(NamedTuple):
    """What agent i knows of its neighbours, shape (..., K, 3) with a validity mask."""

    points: np.ndarray
    """p^v_k (distributed) or worst-case p^{v,WC}_k (decentralized) [m; world], (..., K, 3)."""
    valid: np.ndarray
    """True where slot k holds a neighbour in range, (..., K)."""
    margin: np.ndarray | float = 0.0
    """Extra clearance [m] per neighbour for stale data (added to 2 R_a + 2 S_a), (..., K)."""


class Constraints(NamedTuple):
    """Clearances and admissible-side normals of all constraints, stacked along J."""

    clearance: np.ndarray
    """h_j [m], (..., J)."""
    normal: np.ndarray
    """n_j [unit; world], (..., J, 3)."""
    margin: np.ndarray
    """delta_j [m], (..., J) or (J,)."""
    share: np.ndarray
    """Fraction of the slack h_j - delta_j this agent may use in one step, (J,)."""


def norm(x: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis (cheaper than np.linalg.norm for small arrays)."""
    return np.sqrt(np.einsum('...k,...k->...', x, x))


def agent_distance(gap: np.ndarray, *, cylinder: bool) -> np.ndarray:
    """The agents' own metric over the last axis: ||gap||_(xy) for vertical cylinders,
    ||gap|| for spheres (the distance of (35) and (37)). The radio ranges in it too: a
    cylinder agent must hear every agent whose column it could meet, whatever the heights."""
    if cylinder:
        gap = gap[..., :2]
    return norm(gap)


def smoothed_direction(x: np.ndarray, eta: float) -> np.ndarray:
    """l(x, eta) = x / max(||x||, eta), eq. (27), over the last axis."""
    return x / np.maximum(norm(x), eta)[..., None]


def repulsion_magnitude(clearance: np.ndarray, tuning: ConstraintTuning) -> np.ndarray:
    """max((zeta - h) / (zeta - delta), 0), the linear repulsion of (29), (30), (35)."""
    return np.maximum((tuning.zeta - clearance) / (tuning.zeta - tuning.delta), 0.0)


def _unit(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    length = norm(x)
    return x / np.maximum(length, 1e-12)[..., None], length


def circulation_direction(normal: np.ndarray, cylinder: np.ndarray | bool) -> np.ndarray:
    """Unit vector perpendicular to the radial ``normal``, eqs. (32), (33), (36).

    Cylinders circulate in the xy-plane, (-n_y, n_x, 0); spheres about w x n with
    w = (1, 1, 1) / sqrt(3). Zero where w is parallel to n.
    """
    cylinder = np.asarray(cylinder)
    planar = np.empty_like(normal)
    planar[..., 0] = -normal[..., 1]
    planar[..., 1] = normal[..., 0]
    planar[..., 2] = 0.0
    if cylinder.all():                      # every one a cylinder (or none at all)
        return planar
    # w x n with w = (1, 1, 1) / sqrt(3), written out (the scale goes in the normalisation)
    w_cross_n = np.empty_like(normal)
    w_cross_n[..., 0] = normal[..., 2] - normal[..., 1]
    w_cross_n[..., 1] = normal[..., 0] - normal[..., 2]
    w_cross_n[..., 2] = normal[..., 1] - normal[..., 0]
    spatial, _ = _unit(w_cross_n)
    if not cylinder.any():
        return spatial
    return np.where(cylinder[..., None], planar, spatial)


def wall_constraints(p_v: np.ndarray, world: World, radius: float,
                     tuning: ConstraintTuning) -> tuple[np.ndarray, Constraints]:
    """Wall repulsion (29) and the wall constraints (8) seen from p^v."""
    clearance = world.wall_offsets - radius - np.einsum('...wk,...k->...w',
                                                        world.wall_normals, p_v)
    mag = repulsion_magnitude(clearance, tuning)
    rho = -np.einsum('...w,...wk->...k', mag, world.wall_normals)
    normal = np.broadcast_to(-world.wall_normals, clearance.shape + (3,))
    return rho, Constraints(clearance, normal, np.full(clearance.shape[-1], tuning.delta),
                            np.ones(clearance.shape[-1]))


def obstacle_constraints(p_v: np.ndarray, world: World, radius: float,
                         tuning: ConstraintTuning) -> tuple[np.ndarray, Constraints]:
    """Obstacle repulsion (30) plus circulation (32)/(33), and the constraints (9)."""
    normal, dist = _unit(obstacle_offset(p_v, world))
    clearance = dist - world.obstacle_radii - radius
    mag = repulsion_magnitude(clearance, tuning)
    rho = np.einsum('...o,...ok->...k', mag, normal)
    if tuning.alpha > 0.0:
        active = (clearance <= tuning.zeta)[..., None]
        circ = circulation_direction(normal, world.obstacle_is_cylinder)
        rho = rho + tuning.alpha * np.sum(np.where(active, circ, 0.0), axis=-2)
    return rho, Constraints(clearance, normal, np.full(clearance.shape[-1], tuning.delta),
                            np.ones(clearance.shape[-1]))


def agent_constraints(p_v: np.ndarray, neighbours: NeighbourSet, radius: float, s_a: float,
                      tuning: ConstraintTuning, *,
                      cylinder: bool) -> tuple[np.ndarray, Constraints]:
    """Agent repulsion (35) plus circulation (36), and the auxiliary constraint (37).

    C_ik = ||p^v_k - p^v_i||_(xy) - 2 R_a - 2 S_a - margin_k. Each agent may use half of
    the slack per step (the other agent may use the other half), hence ``share`` = 1/2.
    """
    diff = p_v[..., None, :] - neighbours.points  # -p_ik: points away from neighbour k
    if cylinder:
        diff = diff * np.array([1.0, 1.0, 0.0])
    normal, dist = _unit(diff)
    clearance = dist - 2.0 * radius - 2.0 * s_a - neighbours.margin
    clearance = np.where(neighbours.valid, clearance, np.inf)
    mag = repulsion_magnitude(clearance, tuning)
    rho = np.einsum('...k,...kj->...j', mag, normal)
    if tuning.alpha > 0.0:
        active = (neighbours.valid & (clearance <= tuning.zeta))[..., None]
        circ = circulation_direction(normal, cylinder)
        rho = rho + tuning.alpha * np.sum(np.where(active, circ, 0.0), axis=-2)
    k = clearance.shape[-1]
    return rho, Constraints(clearance, normal, np.full(k, tuning.delta), np.full(k, 0.5))


def stack_constraints(parts: list[Constraints]) -> Constraints:
    """Concatenate constraint sets along J."""
    shares = np.concatenate([c.share for c in parts])
    leads = {c.clearance.shape[:-1] for c in parts} | {c.normal.shape[:-2] for c in parts}
    if len(leads) == 1:
        return Constraints(np.concatenate([c.clearance for c in parts], -1),
                           np.concatenate([c.normal for c in parts], -2),
                           np.concatenate([c.margin for c in parts], -1), shares)
    lead = np.broadcast_shapes(*leads)
    return Constraints(
        np.concatenate([np.broadcast_to(c.clearance, lead + c.clearance.shape[-1:])
                        for c in parts], -1),
        np.concatenate([np.broadcast_to(c.normal, lead + c.normal.shape[-2:])
                        for c in parts], -2),
        np.concatenate([np.broadcast_to(c.margin, lead + c.margin.shape[-1:])
                        for c in parts], -1),
        shares,
    )


def project_step(step: np.ndarray, cons: Constraints, sweeps: int = 4) -> np.ndarray:
    """Project a reference step s so that no static margin delta is crossed.

    Algorithm 1 lines 20-21 in discrete time (DESIGN.md, "Projection"). For every
    constraint we require h_j + n_j^T s >= min(h_j, delta_j) scaled by ``share``:

        n_j^T s >= -share_j max(h_j - delta_j, 0),

    so a reference at or inside its margin loses the inward normal component of its step,
    and one outside the margin may not jump past it. Several active constraints are handled
    by cyclic projection onto the half-spaces; if a step still violates one after
    ``sweeps`` sweeps, it is replaced by zero (hold, the safe action). Hence
    {h_j >= delta_j} is forward invariant for every j at once.

    Parameters
    ----------
    step : (..., 3) proposed p^v increment [m].
    cons : stacked constraints.

    Returns
    -------
    (..., 3) admissible increment.
    """
    bound = -cons.share * np.maximum(cons.clearance - cons.margin, 0.0)
    bound = np.where(np.isfinite(cons.clearance), bound, -np.inf)
    normal = cons.normal

    def violation(s: np.ndarray) -> np.ndarray:
        return bound - np.einsum('...jk,...k->...j', normal, s)

    if not (violation(step) > 1e-15).any():
        return step
    bound, normal = _constraints_within_reach(bound, normal, step)
    s = step.copy()
    for _ in range(sweeps):
        for j in range(bound.shape[-1]):
            gap = bound[..., j] - np.einsum('...k,...k->...', normal[..., j, :], s)
            s = s + np.maximum(gap, 0.0)[..., None] * normal[..., j, :]
        if not (violation(s) > 1e-12).any():
            return s
    bad = (violation(s) > 1e-12).any(axis=-1)
    return np.where(bad[..., None], 0.0, s)


def _constraints_within_reach(bound: np.ndarray, normal: np.ndarray, step: np.ndarray
                              ) -> tuple[np.ndarray, np.ndarray]:
    """The constraints of :func:`project_step` that a step of this length can touch, in
    their order, padded with ones that cannot (bound -inf, zero normal): (..., J').

    Each projection onto a half-space n^T s >= b with b <= 0 shortens s, so every iterate is
    at most ||step|| long and n_j^T s >= -||n_j|| ||step||. A constraint with
    b_j <= -||n_j|| ||step|| (a 1% and 1e-12 m allowance for rounding) then never has a
    positive gap: it would add exactly zero each time, and leaving it out changes nothing.
    Far constraints (walls across the room, agents and obstacles metres away) are most of J.
    """
    reach = 1.01 * norm(normal) * norm(step)[..., None] + 1e-12
    near = bound > -reach
    j = bound.shape[-1]
    kept = max(1, int(near.sum(axis=-1).max(initial=0)))
    if kept >= j:
        return bound, normal
    order = np.argsort(~near, axis=-1, kind='stable')[..., :kept]     # near ones first
    near = take_slots(near, order)
    bound = np.where(near, take_slots(bound, order), -np.inf)
    normal = take_slots(np.broadcast_to(normal, near.shape[:-1] + normal.shape[-2:]), order)
    return bound, np.where(near[..., None], normal, 0.0)


def take_slots(a: np.ndarray, order: np.ndarray) -> np.ndarray:
    """``a`` (..., K, *tail) at the slots ``order`` (..., K') of each row: (..., K', *tail).

    ``np.take_along_axis`` along the slot axis, as one flat gather (several times faster
    for the small rows of a swarm)."""
    lead = order.shape[:-1]
    k = a.shape[len(lead)]
    tail = a.shape[len(lead) + 1:]
    rows = int(np.prod(lead, dtype=np.int64))
    flat = (order.reshape(rows, -1) + (np.arange(rows) * k)[:, None]).ravel()
    return a.reshape((rows * k,) + tail)[flat].reshape(lead + order.shape[-1:] + tail)


def project_into_walls(goal: np.ndarray, world: World, radius: float, margin: float,
                       iterations: int = 50) -> np.ndarray:
    """Nearest point to ``goal`` with c_hat_j^T p <= d_j - R_a - margin for every wall.

    Dykstra's alternating projections onto the half-spaces (exact in the limit for this
    convex polytope; ``iterations`` sweeps are plenty for the handful of walls of a room).
    Goals already inside are returned unchanged at the cost of one test.
    """
    if world.n_walls == 0:
        return goal
    normals = world.wall_normals
    limit = world.wall_offsets - radius - margin
    if not (np.einsum('...wk,...k->...w', normals, goal) > limit + 1e-12).any():
        return goal
    x = goal.copy()
    corrections = np.zeros(x.shape[:-1] + (world.n_walls, 3))
    for _ in range(iterations):
        for j in range(world.n_walls):
            y = x + corrections[..., j, :]
            excess = np.maximum(np.einsum('...k,...k->...', normals[..., j, :], y)
                                - limit[..., j], 0.0)
            x_new = y - excess[..., None] * normals[..., j, :]
            corrections[..., j, :] = y - x_new
            x = x_new
    return x


def admissible_goal(goal: np.ndarray, world: World, radius: float, walls: ConstraintTuning,
                    obstacles: ConstraintTuning) -> np.ndarray:
    """Replace a steady-state inadmissible goal by the nearest admissible point.

    Outside the walls, the NF's fixed point would sit where each wall's repulsion equals the
    attraction's normal component; for a goal beyond a corner that is well inside the room,
    not at the nearest admissible point. Inside an obstacle, the attraction (26) pulls p^v
    in while the repulsion (30) and the circulation (32) push it around, and it would orbit.
    So the goal is first projected into the walls' margin polytope, then moved radially out
    of any obstacle to clearance delta_o. p^v then comes to rest within the smoothing radius
    eta of that point.
    """
    goal = project_into_walls(goal, world, radius, walls.delta)
    if world.n_obstacles == 0:
        return goal
    tuning = obstacles
    out = goal
    for _ in range(2):
        normal, dist = _unit(obstacle_offset(out, world))
        clearance = dist - world.obstacle_radii - radius
        inside = clearance < tuning.delta
        if not np.any(inside):
            break
        push = np.where(inside, tuning.delta - clearance, 0.0)
        out = out + np.einsum('...o,...ok->...k', push, normal)
    return out
