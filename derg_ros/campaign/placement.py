"""Random placement of a Table 2 world: the 16 m cube, obstacles and agents at spacings such
that no influence margin overlaps at the start or at the goal."""

from __future__ import annotations

import numpy as np

from derg_ros.campaign.paper import CampaignParams
from derg_ros.core.world import World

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


DRAW_BATCH = (16, 1024)
"""Candidates drawn at once by :func:`rejection_sample`: the first batch of a point, and
the most after doubling on every batch without a fit (never more than the attempts left)."""


def rejection_sample(rng: np.random.Generator, count: int, box: float, gap: float,
                     others: np.ndarray, other_gap: float, attempts: int
                     ) -> np.ndarray | None:
    """``count`` points uniform in the cube [-box, box]^3 [m], each at least ``gap`` from
    the points before it and ``other_gap`` from every row of ``others`` (K, 3): for each
    point, up to ``attempts`` draws of ``rng.uniform(-box, box, size=3)``, the first that
    fits is kept; None when one point finds none.

    The draws are made in growing batches (:data:`DRAW_BATCH`) and tested at once. After a batch
    with a fit at j, the generator is set back to its state before the batch and advanced
    by exactly j + 1 draws. So the stream, and every layout, is the one-draw-at-a-time
    loop's bit for bit (``uniform`` fills an array from the stream in order), at a fraction
    of its Python cost (``test_campaign.py`` checks it against that loop)."""
    points = np.empty((count, 3))
    first, most = DRAW_BATCH
    for n in range(count):
        left, batch = attempts, first
        while left > 0:
            k = min(batch, left)
            batch = min(2 * batch, most)
            state = rng.bit_generator.state
            q = rng.uniform(-box, box, size=(k, 3))
            fits = np.ones(k, dtype=bool)
            if n:
                fits &= np.min(np.linalg.norm(q[:, None, :] - points[None, :n], axis=-1),
                               axis=1) >= gap
            if len(others):
                fits &= np.min(np.linalg.norm(q[:, None, :] - others[None], axis=-1),
                               axis=1) >= other_gap
            hit = np.flatnonzero(fits)
            if len(hit):
                rng.bit_generator.state = state
                rng.uniform(-box, box, size=(hit[0] + 1, 3))     # the draws the loop made
                points[n] = q[hit[0]]
                break
            left -= k
        else:
            return None
    return points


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

    for _ in range(params.restarts):
        obstacles = rejection_sample(rng, n_obstacles, obstacle_box, 2 * obstacle_reach,
                                     np.zeros((0, 3)), 0.0, params.attempts)
        if obstacles is None:
            continue
        starts = rejection_sample(rng, n_agents, agent_box, agent_gap, obstacles,
                                  obstacle_reach, params.attempts)
        goals = None if starts is None else rejection_sample(
            rng, n_agents, agent_box, agent_gap, obstacles, obstacle_reach, params.attempts)
        if goals is not None:
            return obstacles, starts, goals
    raise PlacementError(
        f'cannot place {n_obstacles} obstacles and {n_agents} agents in the '
        f'{2 * HALF_SIDE:g} m cube without overlapping influence margins '
        f'({params.restarts} restarts of {params.attempts} draws per point): too dense')
