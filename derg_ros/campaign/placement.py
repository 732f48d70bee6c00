"""Random placement of a Table 2 world: the 16 m cube, obstacles and agents at spacings such
that no influence margin overlaps at the start or at the goal."""

from __future__ import annotations

import numpy as np

from derg_ros.campaign.paper import CampaignParams
from derg_ros.world import World

HALF_SIDE = 8.0
"""Half the side of the cube [m]."""


SPACINGS = {
    'margins': 'agents at least 2 R_a + 2 S_a + zeta_a apart (C_ik >= zeta_a: no repulsion '
               'active at the start or the goal)',
    'spheres': "agents at least 2 (R_a + S_a + zeta_a) apart (each agent's ball of radius "
               "R_a + S_a + zeta_a disjoint from every other's)"}
"""Readings of section 8.5's "none of the influence margins are overlapping" for the
agent-agent spacing at the start and the goal (``--spacing``). The obstacle spacings are
the same in both."""


class PlacementError(RuntimeError):
    """The random placement cannot satisfy the spacing rules (too dense)."""


def cube_world() -> World:
    normals = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0],
                        [0, 0, -1.0]])
    return World(normals, np.full(6, HALF_SIDE), np.zeros((0, 3)), np.zeros(0),
                 np.zeros(0, dtype=bool))


def place_cell(rng: np.random.Generator, n_obstacles: int, n_agents: int,
               params: CampaignParams, radius: float) -> tuple[np.ndarray, np.ndarray,
                                                               np.ndarray]:
    """Random obstacles, starts and goals with no influence margins overlapping.

    Spacing rules (all steady-state, so the swarm's start and goal are admissible):
    agent-agent ||p_i - p_k|| >= 2 R_a + 2 S_a + zeta_a (C_ik >= zeta_a; with
    ``params.spacing == 'spheres'``, 2 (R_a + S_a + zeta_a)), agent-obstacle
    ||p - o|| >= R_o + R_a + zeta_o, obstacle-obstacle ||o_1 - o_2|| >= 2 (R_o + R_a +
    zeta_o), and every start and goal at least zeta_w inside the walls. Raises
    :class:`PlacementError` after a bounded number of draws.
    """
    if params.spacing not in SPACINGS:
        raise ValueError(f'spacing {params.spacing!r}: expected one of {", ".join(SPACINGS)}')
    agent_gap = 2 * radius + 2 * params.s_a + params.agents.zeta * (
        2 if params.spacing == 'spheres' else 1)
    obstacle_reach = params.obstacle_radius + radius + params.obstacles.zeta
    agent_box = HALF_SIDE - radius - params.walls.zeta
    obstacle_box = HALF_SIDE - obstacle_reach

    def draw(count, box, existing, gap, others, other_gap):
        points = []
        for _ in range(count):
            for _ in range(params.attempts):
                q = rng.uniform(-box, box, size=3)
                if points and np.min(np.linalg.norm(np.array(points) - q, axis=1)) < gap:
                    continue
                if len(others) and np.min(np.linalg.norm(others - q, axis=1)) < other_gap:
                    continue
                points.append(q)
                break
            else:
                return None
        return np.array(points).reshape(-1, 3)

    for _ in range(params.restarts):
        obstacles = draw(n_obstacles, obstacle_box, None, 2 * obstacle_reach, np.zeros((0, 3)),
                         0.0)
        if obstacles is None:
            continue
        starts = draw(n_agents, agent_box, None, agent_gap, obstacles, obstacle_reach)
        goals = None if starts is None else draw(n_agents, agent_box, None, agent_gap,
                                                 obstacles, obstacle_reach)
        if goals is not None:
            return obstacles, starts, goals
    raise PlacementError(
        f'cannot place {n_obstacles} obstacles and {n_agents} agents in the '
        f'{2 * HALF_SIDE:g} m cube without overlapping influence margins '
        f'({params.restarts} restarts of {params.attempts} draws per point): too dense')
