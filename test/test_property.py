"""Property test: random piecewise-constant references never break the constraints."""

import numpy as np
import pytest
from conftest import SCENARIOS  # noqa: I001
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from derg_ros.config.scenario import AgentSpec, Goal, Scenario, load_scenario
from derg_ros.core.world import World, wall_clearance
from derg_ros.design.store import designed_governor
from derg_ros.sim.simulator import simulate

pytestmark = [pytest.mark.integration, pytest.mark.slow]
ROOM = World(np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0],
                       [0, 0, -1.0]]), np.array([4.8, 3.0, 1.5, 2.0, 2.5, 0.0]),
             np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool))
BASE = load_scenario(SCENARIOS / 'fig10.yaml')
GOV = designed_governor(BASE.vehicle, BASE.gains, BASE.erg)

point = st.tuples(st.floats(-6.0, 7.0), st.floats(-4.0, 3.5), st.floats(-1.0, 4.0))


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(point, st.floats(-3.0, 3.0), st.floats(0.3, 1.5)),
                min_size=1, max_size=4))
def test_random_references_inside_and_outside_the_walls(segments):
    goals, t = [], 0.05
    for (pos, yaw, hold) in segments:
        goals.append(Goal(t, np.array(pos), yaw, admissible=False))
        t += hold
    agent = AgentSpec(1, np.array([1.0, 0.0, 1.0]), 0.0, tuple(goals))
    sc = Scenario('property', BASE.vehicle, BASE.gains, BASE.erg, ROOM, (agent,), t + 0.5)
    res = simulate(sc, GOV)
    radius = sc.vehicle.radius
    assert wall_clearance(res.x[:, 0, :3], ROOM, radius).min() >= 0.0
    assert wall_clearance(res.v[:, 0, :3], ROOM, radius).min() >= sc.erg.walls.delta - 1e-9
    assert res.voltages.min() >= sc.vehicle.motor_voltage_min
    assert res.voltages.max() <= sc.vehicle.motor_voltage_max
    assert not res.unstable.any()
    assert np.all(res.delta['delta'] >= 0.0)
