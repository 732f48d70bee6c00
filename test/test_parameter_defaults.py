"""The nodes' scenario-level parameters default to the scenario's values (no '', 0 or -1
sentinels): `ros2 param get` shows what a node flies with, and setting one overrides the
file."""

from __future__ import annotations

import pytest
import rclpy
from conftest import SCENARIOS
from rclpy.parameter import Parameter

from derg_ros.config.scenario import load_scenario
from derg_ros.radio.link import default_radius

FIG12 = SCENARIOS / 'fig12.yaml'


@pytest.fixture
def ros_args(request):
    rclpy.init(args=['--ros-args', *request.param])
    yield
    rclpy.try_shutdown()


@pytest.mark.parametrize('ros_args', [[]], indirect=True)
def test_radio_bridge_says_the_scenarios_radio(ros_args):
    from derg_ros.nodes.radio_bridge import RadioBridge
    scenario = load_scenario(FIG12)
    radio, erg = scenario.radio, scenario.erg
    node = RadioBridge([Parameter('scenario', value=str(FIG12))])
    try:
        got = {k: node.get_parameter(k).value
               for k in ('policy', 'rate', 'delay', 'jitter', 'loss', 'radius')}
        assert got == {'policy': radio.policy, 'rate': radio.rate, 'delay': radio.delay,
                       'jitter': 0.0, 'loss': radio.loss,
                       'radius': radio.radius or default_radius(
                           erg.agents.zeta, scenario.vehicle.radius, erg.s_a)}
        assert node.radio.params.delay == radio.delay and node.radius == got['radius']
    finally:
        node.destroy_node()
    node = RadioBridge([Parameter('scenario', value=str(FIG12)),
                        Parameter('delay', value=0.02), Parameter('loss', value=0.1),
                        Parameter('policy', value='decentralized')])
    try:
        assert (node.radio.params.delay, node.radio.params.loss, node.policy) == (
            0.02, 0.1, 'decentralized')
    finally:
        node.destroy_node()


@pytest.mark.parametrize(('ros_args', 'asked'), [
    (['-p', f'scenario:={FIG12}'], None),
    (['-p', f'scenario:={FIG12}', '-p', 'filter:=cbf_si'], 'cbf_si')], indirect=['ros_args'])
def test_derg_swarm_says_the_scenarios_filter_and_policy(ros_args, asked):
    from derg_ros.config.scenario import scenario_with_filter
    from derg_ros.nodes.derg_swarm import SwarmHost
    host = SwarmHost()
    try:
        name = host.get_parameter('filter').value
        want = load_scenario(FIG12)
        assert name == (asked or want.reference_filter.name)
        want = scenario_with_filter(want, name)
        assert host.get_parameter('policy').value == want.radio.policy
        agent = host.agents[0]
        assert agent.get_parameter('policy').value == want.radio.policy
        assert agent.get_parameter('filter').value == name
    finally:
        host.destroy_node()
