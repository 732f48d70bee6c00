"""The steady-state admissible goal of section 7.2: where the navigation field attracts to.

A desired reference outside the walls' margins or inside an obstacle is replaced, once per
goal change, by the nearest admissible point (:func:`admissible_goal`); the governor's
navigation field (:mod:`derg_ros.core.navigation`) then attracts to that point. Positions in
metres, world frame, any leading axes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from derg_ros.core.params import ConstraintTuning
from derg_ros.core.world import World, norm, obstacle_offset

if TYPE_CHECKING:
    from derg_ros.core.governor_constants import Governor


def _unit(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    length = norm(x)
    return x / np.maximum(length, 1e-12)[..., None], length


def project_into_walls(goal: np.ndarray, world: World, radius: float, margin: float,
                       iterations: int = 50) -> np.ndarray:
    """Nearest point to ``goal`` with c_hat_j^T p <= d_j - R_a - margin for every wall.

    Dykstra's alternating projections onto the half-spaces (exact in the limit for this
    convex polytope; ``iterations`` sweeps are exact for walls at right angles, as a room's
    are, but not always for walls at acute angles: up to 0.15 m off on random ones).
    Goals already inside are returned unchanged at the cost of one test. A sweep that
    changes neither the point nor a correction is a fixed point of the iteration, so the
    sweeps stop there: the result is the same to the bit as after all ``iterations``
    (with one wall active that is the second sweep).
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
        before, corrected = x, corrections.copy()
        for j in range(world.n_walls):
            y = x + corrections[..., j, :]
            excess = np.maximum(np.einsum('...k,...k->...', normals[..., j, :], y)
                                - limit[..., j], 0.0)
            x_new = y - excess[..., None] * normals[..., j, :]
            corrections[..., j, :] = y - x_new
            x = x_new
        if np.array_equal(x, before) and np.array_equal(corrections, corrected):
            break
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


def admissible_reference(r: np.ndarray, world: World, gov: Governor) -> np.ndarray:
    """r with its position replaced by :func:`admissible_goal` (the steady-state admissible
    point the NF attracts to, section 7.2); the yaw is kept. (..., 4)."""
    erg = gov.erg
    out = np.array(r, dtype=float, copy=True)
    out[..., :3] = admissible_goal(out[..., :3], world, gov.vehicle.radius, erg.walls,
                                   erg.obstacles)
    return out
