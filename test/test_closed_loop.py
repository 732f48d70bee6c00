"""The compiled closed-loop step is the core's functions in the simulator's order, bit for bit."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from derg_ros.config.scenario import load_scenario
from derg_ros.core.control import pre_stabilizing_control
from derg_ros.core.governor import governor_step
from derg_ros.core.instability import tilted_time_after, unstable_now
from derg_ros.core.model import ATT, POS, VEL, hover_state, rk4_step
from derg_ros.core.rotation import tilt_angle
from derg_ros.core.verdicts import CRASH_TILT
from derg_ros.core.world import World, clearances, norm, pack_world
from derg_ros.design.store import designed_governor
from derg_ros.radio.channel import RadioState
from derg_ros.radio.link import RadioParams
from derg_ros.sim.batch import pair_distances
from derg_ros.sim.closed_loop import ClosedLoop, running_min
from derg_ros.sim.stats import BatchStats

pytestmark = pytest.mark.unit

M, N = 3, 4


@pytest.fixture(scope='module')
def swarm_governor():
    sc = load_scenario('config/scenarios/fig13.yaml')
    return designed_governor(sc.vehicle, sc.gains, sc.erg, agent_constraints=True,
                             agents_are_cylinders=True)


def _world(rng):
    walls = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]])
    centres = np.c_[rng.uniform(-3, 3, (M, 1, 3, 2)), np.ones((M, 1, 3, 1))]
    return World(walls, np.full(4, 4.0), centres, np.full((M, 1, 3), 0.3),
                 np.ones((M, 1, 3), dtype=bool))


def _stats():
    return BatchStats.start(M, N)


def _reference_step(t, x, v, goal, stats, state, packed, gov):
    """One step as simulate_batch wrote it before the compiled step: the public functions."""
    erg = gov.erg
    neighbours, hold = state.neighbour_rows(t, v[..., :3], erg.s_a, erg.speed_bound)
    out = governor_step(x, v, goal, packed, gov, neighbours=neighbours, hold=hold,
                        goal_admissible=True)
    v = np.where(stats.crashed[..., None], v, out.v)
    ctrl = pre_stabilizing_control(x, v, gov.controller)
    p = x[..., POS]
    stats.min_pair_distance = np.minimum(stats.min_pair_distance, pair_distances(p, True))
    wc, oc = clearances(p, packed, gov.vehicle.radius)
    stats.min_obstacle_clearance = np.minimum(stats.min_obstacle_clearance,
                                              oc.min(axis=(-1, -2)))
    stats.min_wall_clearance = np.minimum(stats.min_wall_clearance, wc.min(axis=(-1, -2)))
    stats.u_min = np.minimum(stats.u_min, ctrl.voltages.min(axis=(-1, -2)))
    stats.u_max = np.maximum(stats.u_max, ctrl.voltages.max(axis=(-1, -2)))
    vehicle = gov.vehicle
    clipped = ((ctrl.voltages < vehicle.motor_voltage_min)
               | (ctrl.voltages > vehicle.motor_voltage_max)).any(axis=-1)
    flying = ~stats.crashed
    stats.saturated_steps += (clipped & flying).sum(axis=-1)
    stats.agent_steps += flying.sum(axis=-1)
    x_next = rk4_step(x, ctrl.voltages, erg.dt, gov.vehicle, gov.controller.mixer)
    tilt = tilt_angle(x_next[..., ATT])
    finite = np.isfinite(x_next).all(axis=-1)
    stats.crashed |= ~finite | (tilt > CRASH_TILT)
    stats.tilted_time = tilted_time_after(stats.tilted_time, tilt, erg.dt)
    stats.unstable |= unstable_now(stats.tilted_time, norm(x_next[..., VEL]), finite,
                                   stats.crashed)
    return np.where(stats.crashed[..., None], x, x_next), v, out, hold


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), crash=st.booleans())
def test_a_compiled_step_equals_the_public_functions_in_order(swarm_governor, seed, crash):
    gov = swarm_governor
    rng = np.random.default_rng(seed)
    world = _world(rng)
    packed = pack_world(world)
    v = np.c_[rng.uniform(-2.5, 2.5, (M, N, 2)), rng.uniform(0.5, 2, (M, N, 1)),
              rng.uniform(-1, 1, (M, N, 1))]
    x = hover_state(v[..., :3] + rng.normal(scale=0.02, size=(M, N, 3)), v[..., 3])
    x[..., 3:12] += rng.normal(scale=0.05, size=(M, N, 9))   # near v: most have Delta > 0
    goal = np.ascontiguousarray(v + rng.uniform(-1, 1, (M, N, 4)))
    radio = RadioParams(policy='distributed', delay=0.0)
    state = RadioState(radio, v[..., :3], gov.erg.dt, 3.0, cylinder=True)
    state.update(0.01, v[..., :3], x[..., POS], gov.erg.s_a)
    expected, mine = _stats(), _stats()
    if crash:                     # a frozen agent and one already tilted near the limit
        expected.crashed[0, 1] = mine.crashed[0, 1] = True
        expected.tilted_time[1, 2] = mine.tilted_time[1, 2] = 0.999
        x[1, 2, 3] = 1.2
    x_ref, v_ref, out, hold = _reference_step(0.01, x.copy(), v.copy(), goal, expected,
                                              state, packed, gov)
    loop = ClosedLoop(gov, packed, M, N, governor_on=True, radio=radio)
    x_new, v_new = x.copy(), v.copy()
    loop.step(0.01, x_new, v_new, goal, goal, mine, state)
    assert np.count_nonzero(out.delta > 0) >= M * N // 2      # the governor moves v
    np.testing.assert_array_equal(x_new, x_ref)
    np.testing.assert_array_equal(v_new, v_ref)
    np.testing.assert_array_equal(loop.governed[..., 4], out.delta)
    np.testing.assert_array_equal(loop.flags[..., 0], hold)
    for field in ('min_pair_distance', 'min_obstacle_clearance', 'min_wall_clearance',
                  'u_min', 'u_max', 'crashed', 'unstable', 'tilted_time', 'projection_holds',
                  'saturated_steps', 'agent_steps'):
        np.testing.assert_array_equal(getattr(mine, field), getattr(expected, field),
                                      err_msg=field)


def test_running_min_is_numpys_minimum():
    values = [np.inf, -np.inf, 0.0, 1.5, -2.0, np.nan]
    for a in values:
        for b in values:
            assert np.array_equal(running_min(a, b), np.minimum(a, b), equal_nan=True)


def test_the_step_hands_agents_and_running_in_their_records_field_order():
    """ClosedLoop.step builds the Agents and Running tuples by position (a named tuple
    costs numba's dispatcher more): their field order is the one it writes."""
    import inspect

    from derg_ros.sim.closed_loop import ClosedLoop
    from derg_ros.sim.step_records import Agents, Running
    assert Agents._fields == ('x', 'v', 'goal', 'r', 'sensed', 'governing', 'forces',
                              'crashed', 'tilted', 'unstable')
    assert Running._fields == ('min_pair', 'min_obstacle', 'min_wall', 'u_min', 'u_max',
                               'projection_holds', 'saturated', 'agent_steps')
    source = ' '.join(inspect.getsource(ClosedLoop.step).split())
    assert ('(x, v, goal, r, x if sensed is None else sensed, self.governing, self.forces, '
            'stats.crashed, stats.tilted_time, stats.unstable)') in source
    assert ('(stats.min_pair_distance, stats.min_obstacle_clearance, '
            'stats.min_wall_clearance, stats.u_min, stats.u_max, stats.projection_holds, '
            'stats.saturated_steps, stats.agent_steps)') in source
