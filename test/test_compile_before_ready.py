"""Ready means compiled: once a node has said ready, its tick compiles nothing (and loads
nothing from numba's cache). Each case runs in a fresh interpreter (in this one every
kernel has long been compiled): the nodes are built, :func:`compile_before_ready` runs as
in ``run_node``, then the graph flies its goals for two seconds and the compiled functions'
signatures are counted before and after."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import ROOT, child_env

pytestmark = [pytest.mark.ros, pytest.mark.slow]

FLIGHT = r"""
import json, sys, time
import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.experimental import EventsExecutor
from derg_msgs_py import WAND_TOPIC, goal_topic
from derg_msgs_py.codecs import pose_from_reference
from derg_msgs_py.qos import GOAL_PUB_QOS, WAND_QOS
from derg_ros.core.compiled import compiled_signatures
from derg_ros.nodes.tick_thread import compile_before_ready
from derg_ros.nodes.derg_agent import AgentNode
from derg_ros.nodes.derg_swarm import SwarmHost
from derg_ros.nodes.radio_bridge import RadioBridge
from derg_ros.nodes.sim_world import SimWorld
from derg_ros.config.scenario import load_scenario

scenario_path, layout, extra = sys.argv[1], sys.argv[2], sys.argv[3:]
scenario = load_scenario(scenario_path)
rclpy.init(args=['x', '--ros-args', '-p', f'scenario:={scenario_path}', *extra])
nodes = [SimWorld()]
if scenario.n_agents > 1:
    nodes.append(RadioBridge())
if layout == 'single':
    agents = SwarmHost()
    nodes.append(agents)
    hosted = agents.agents
else:
    hosted = [AgentNode(agent_id=a.id, scenario=scenario) for a in scenario.agents]
    nodes += hosted
for node in nodes:
    compile_before_ready(node)
before = compiled_signatures()
helper = rclpy.create_node('goals')
pubs = {a.id: helper.create_publisher(PoseStamped, goal_topic(a.id), GOAL_PUB_QOS)
        for a in scenario.agents}
wand = helper.create_publisher(PoseStamped, WAND_TOPIC, WAND_QOS)
centre = np.mean([a.start for a in scenario.agents], axis=0)
executor = EventsExecutor()
for node in [*nodes, *hosted, helper]:
    executor.add_node(node)
end = time.monotonic() + 3.0
while time.monotonic() < end:
    if scenario.wand is not None:        # teleop: the wand moves, the formation follows
        wand.publish(pose_from_reference(np.array([*centre, 0.0]) + [0.5, 0.3, 0.2, 0.0],
                                         0.0))
    for a in scenario.agents:
        pubs[a.id].publish(pose_from_reference(np.array([*a.start, 0.0]) + [0.5, 0.3, 0.2, 0.0],
                                               0.0))
    executor.spin_once(timeout_sec=0.05)
after = compiled_signatures()
moved = [float(np.linalg.norm(h.runtime.v[:3] - h.starts[h.agent_id]))
         if h.runtime.v is not None else None for h in hosted]
print(json.dumps({'new': {k: [before.get(k, 0), n] for k, n in after.items()
                          if n != before.get(k, 0)}, 'moved': moved,
                  'loaded': sum(before.values())}))
rclpy.try_shutdown()
"""


@pytest.mark.parametrize(('scenario', 'layout', 'extra'), [
    ('swarm3', 'single', []),
    ('fig11', 'single', []),                              # teleop: the wand path
    ('fig12', 'per_agent', []),                           # one agent, its own node
    ('swarm3', 'single', ['-p', 'filter:=cbf_di', '-p', 'policy:=decentralized',
                         '-p', 'velocities:=true']),
])
def test_a_ready_node_compiles_nothing_in_flight(scenario, layout, extra):
    proc = subprocess.run([sys.executable, '-c', FLIGHT,
                           str(ROOT / 'config' / 'scenarios' / f'{scenario}.yaml'), layout,
                           *extra], cwd=ROOT, env=child_env(), capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    found = json.loads(proc.stdout.splitlines()[-1])
    assert found['loaded'] > 0, found                 # the tick's kernels, before ready
    assert found['new'] == {}, found                  # nothing compiled in flight
    assert all(m is not None and m > 0.05 for m in found['moved']), found   # it flew
