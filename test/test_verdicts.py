"""The verdicts (derg_ros.core.verdicts): one rule each for collision and deadlock, used by the
campaign and by the figure summaries alike."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import SCENARIOS

from derg_ros.core.verdicts import (
    AT_REST_SPEED,
    COLLISION_TOLERANCE,
    CRITERIA,
    DEADLOCK_ERROR,
    collided,
    deadlocked,
    stuck,
    wall_violated,
)

pytestmark = pytest.mark.unit
R_A = 0.08


def test_collision_and_deadlock_by_hand():
    pair = np.array([0.17, 0.16, 0.16 - 2 * COLLISION_TOLERANCE, 1.0, 1.0])
    clearance = np.array([1.0, 1.0, 1.0, 0.0, -0.001])
    wall = np.array([np.inf, 0.0, 1.0, -2 * COLLISION_TOLERANCE, 1.0])
    assert collided(pair=pair, obstacle=clearance, wall=np.inf, radius=R_A).tolist() == [
        False, False, True, False, True]
    assert collided(pair=pair, obstacle=clearance, wall=wall, radius=R_A).tolist() == [
        False, False, True, True, True]
    assert wall_violated(wall).tolist() == [False, False, False, True, False]
    error = np.array([DEADLOCK_ERROR, DEADLOCK_ERROR + 1e-6, 5.0, 5.0])
    unstable = np.array([False, False, True, False])
    late = np.array([0.0, 0.5 * AT_REST_SPEED, 0.0, AT_REST_SPEED])
    assert stuck(error, unstable).tolist() == [False, True, False, True]
    assert deadlocked(error, unstable, late).tolist() == [False, True, False, False]
    assert '60 deg' in CRITERIA['instability'] and '10 m/s' in CRITERIA['instability']
    assert f'{DEADLOCK_ERROR:g} m' in CRITERIA['deadlock']


def test_a_figure_summary_counts_an_agent_inside_an_obstacle_or_past_a_wall():
    """summary.json's ``collisions`` counted agent pairs only: an agent flying through an
    obstacle, far from every other agent, was no collision there but was one in Table 2;
    an agent past a wall was one in neither (issue 15)."""
    from derg_ros.config.scenario import load_scenario
    from derg_ros.core.model import hover_state
    from derg_ros.core.world import World
    from derg_ros.sim.metrics import swarm_summary
    from derg_ros.sim.simulator import SimResult
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    world = World(scenario.world.wall_normals, scenario.world.wall_offsets,
                  np.array([[0.0, 0.0, 1.0]]), np.array([0.2]), np.array([True]))
    scenario = replace(scenario, world=world)
    t = np.arange(3) * 0.002
    x = np.stack([hover_state(np.array([[3.0, 0.0, 1.0], [-3.0, 0.0, 1.0], [0.0, 1.0, 1.0]]))
                  for _ in t])
    x[1, 0, :3] = [0.1, 0.0, 1.0]                     # step 1: agent 1 inside the cylinder
    x[2, 1, :3] = [-4.78, 0.0, 1.0]                   # step 2: agent 2 past the wall x >= -4.8
    n = scenario.n_agents
    result = SimResult(t=t, x=x, v=np.zeros((3, n, 4)), r=np.zeros((3, n, 4)),
                       voltages=np.zeros((3, n, 4)), thrust=np.zeros((3, n)), delta={},
                       unstable=np.zeros(n, bool), crashed=np.zeros(n, bool),
                       pair_distance=np.full(3, 3.0), held=np.zeros((3, n), bool))
    agents = [{'id': i + 1, 'final_error': 0.0, 'unstable': False, 'settling_time': 0.0,
               'late_speed': 0.0} for i in range(n)]
    assert swarm_summary(result, scenario, agents)['collisions'] == 2
