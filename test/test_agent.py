"""derg_ros.runtime.agent: the nodes' batched governor step equals a loop of single-agent steps."""

import numpy as np
import pytest
from conftest import SCENARIOS

from derg_ros.config.scenario import load_scenario
from derg_ros.core.model import hover_state
from derg_ros.design.store import designed_governor
from derg_ros.runtime.agent import HOLD_NEIGHBOURS, HOLD_RADIO_QUIET, AgentRuntime, AgentSettings
from derg_ros.runtime.agent_step import step_agents

pytestmark = pytest.mark.unit


def _runtimes(scenario, gov):
    out = []
    for a in scenario.agents:
        rt = AgentRuntime(AgentSettings(a.id, scenario.world, scenario.radio), gov)
        rt.on_odometry(hover_state(a.start), 1.0, 1.0)
        rt.set_goal(np.array([*a.goals[0].position, 0.0]))
        out.append(rt)
    return out


def test_batched_step_equals_single_steps():
    scenario = load_scenario(SCENARIOS / 'fig12.yaml')
    gov = designed_governor(scenario.vehicle, scenario.gains, scenario.erg, agent_constraints=True)
    batch, single = _runtimes(scenario, gov), _runtimes(scenario, gov)
    starts = np.array([a.start for a in scenario.agents])
    for group in (batch, single):
        for i, rt in enumerate(group):     # every agent hears every other at t = 1 s
            others = [k for k in range(len(starts)) if k != i]
            rt.on_neighbours(np.array([scenario.agents[k].id for k in others]),
                             np.full(len(others), 1.0), starts[others], 1.0)
    for t in (1.002, 1.004, 1.006):
        step_agents(batch, t)
        for rt in single:
            step_agents([rt], t)
    for a, b in zip(batch, single):
        np.testing.assert_allclose(a.v, b.v, rtol=0, atol=1e-12)
        assert a.hold_reason == b.hold_reason


def test_agents_without_odometry_are_skipped_and_silent_neighbours_hold():
    scenario = load_scenario(SCENARIOS / 'fig12.yaml')
    gov = designed_governor(scenario.vehicle, scenario.gains, scenario.erg, agent_constraints=True)
    a, b = (AgentRuntime(AgentSettings(s.id, scenario.world, scenario.radio), gov)
            for s in scenario.agents[:2])
    a.on_odometry(hover_state(np.array([0.0, 0.0, 1.0])), 1.0, 1.0)
    a.on_neighbours(np.array([2]), np.array([1.0]), np.array([[1.0, 0.0, 1.0]]), 1.0)
    out = step_agents([a, b], 1.002)
    assert out[1] is None and out[0] is not None
    a.on_odometry(hover_state(np.array([0.0, 0.0, 1.0])), 1.3, 1.3)
    step_agents([a, b], 1.3)                 # the whole radio silent for 0.3 s
    assert a.hold_reason == HOLD_RADIO_QUIET
    a.on_neighbours(np.array([], dtype=int), np.zeros(0), np.zeros((0, 3)), 1.29)
    step_agents([a, b], 1.3)                 # radio heard, neighbour 2 silent, 1 m away
    assert a.hold_reason == HOLD_NEIGHBOURS


def rows_stepped(a, now, padding):
    """The packed neighbour rows (1, K, 8) the governor step of agent ``a`` at ``now`` used
    (its batch's kernel rows; ``a`` leads its batch of one)."""
    step_agents([a], now, padding=padding)
    return a.kernel_for(1, a.neighbours.stamp.size).neighbours


def test_a_new_packet_reaches_the_next_step():
    """The padded neighbour arrays are reused between packets (500 Hz ticks, 100 Hz
    packets) and rebuilt after one: a neighbour that moves closer is seen at once."""
    from derg_ros.runtime.agent_step import PaddedTables

    scenario = load_scenario(SCENARIOS / 'fig12.yaml')
    gov = designed_governor(scenario.vehicle, scenario.gains, scenario.erg, agent_constraints=True)
    a = AgentRuntime(AgentSettings(1, scenario.world, scenario.radio), gov)
    a.on_odometry(hover_state(np.array([0.0, 0.0, 1.0])), 1.0, 1.0)
    a.on_neighbours(np.array([2]), np.array([1.0]), np.array([[3.0, 0.0, 1.0]]), 1.0)
    padding = PaddedTables()                                # the group's, kept by its owner
    first = padding.arrays_of([a.neighbours])
    assert padding.arrays_of([a.neighbours]) is first       # reused, no packet between
    assert PaddedTables().arrays_of([a.neighbours]) is not first    # no cache in the module
    np.testing.assert_array_equal(rows_stepped(a, 1.002, padding)[0, 0, :3],
                                  [3.0, 0.0, 1.0])
    a.on_neighbours(np.array([2]), np.array([1.004]), np.array([[2.99, 0.0, 1.0]]), 1.004)
    moved = rows_stepped(a, 1.006, padding)
    np.testing.assert_array_equal(moved[0, 0, :3], [2.99, 0.0, 1.0])
    a.on_neighbours(np.array([2]), np.array([1.0]), np.array([[9.0, 0.0, 1.0]]),
                    1.006)                                             # older: dropped
    np.testing.assert_array_equal(rows_stepped(a, 1.008, padding)[0, 0, :3],
                                  [2.99, 0.0, 1.0])


def test_a_cbf_di_agent_keeps_the_shared_velocities_and_refuses_bad_ones():
    """With the second-order CBF the table keeps (p, dp/dt) of each neighbour and the rows
    the governor reads carry the velocity; rows without velocities, or faster than the
    vehicle's unstable speed, are refused by cause. The agent ranges from its position."""
    from derg_ros.core.navigation import NEIGHBOUR_VELOCITY
    from derg_ros.core.params import FilterParams
    from derg_ros.runtime.agent_step import PaddedTables

    scenario = load_scenario(SCENARIOS / 'fig12.yaml', reference_filter='cbf_di')
    assert scenario.radio.policy == 'decentralized'
    gov = designed_governor(scenario.vehicle, scenario.gains, scenario.erg, agent_constraints=True,
                            reference_filter=FilterParams('cbf_di'))
    a = AgentRuntime(AgentSettings(1, scenario.world, scenario.radio), gov)
    a.on_odometry(hover_state(np.array([0.0, 0.0, 1.0])), 1.0, 1.0)
    assert not a.on_neighbours(np.array([2]), np.array([1.0]),
                               np.array([[1.5, 0.0, 1.0, -0.7, 0.1, 0.0]]), 1.0)
    rows = rows_stepped(a, 1.002, PaddedTables())
    np.testing.assert_array_equal(rows[0, 0, :3], [1.5, 0.0, 1.0])
    np.testing.assert_array_equal(rows[0, 0, NEIGHBOUR_VELOCITY:], [-0.7, 0.1, 0.0])
    assert rows[0, 0, 4] == pytest.approx(0.002 * gov.erg.speed_bound)     # stale margin
    problems = a.on_neighbours(np.array([2]), np.array([1.004]),
                               np.array([[1.5, 0.0, 1.0]]), 1.004)
    assert [cause for cause, _ in problems] == ['layout']
    problems = a.on_neighbours(np.array([2]), np.array([1.006]),
                               np.array([[1.5, 0.0, 1.0, 99.0, 0.0, 0.0]]), 1.006)
    assert [cause for cause, _ in problems] == ['implausible velocity']
    assert step_agents([a], 1.008)[0] is not None
