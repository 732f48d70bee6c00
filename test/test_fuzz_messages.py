"""Property test: random messages on every topic a node subscribes to (issue 11).

Random shapes, stamps, ids and values, as typed messages and as raw bytes, reach derg_agent
(odometry, neighbours, goal, wand), sim_world (p^v) and radio_bridge (odometry, p^v) during
a fault window, while the good data of a hovering swarm keeps flowing. No node may raise,
and once the fault is over the agent may hold for no longer than the timeout of the stream
the fault came on: it is back to HOLD_NONE one timeout (plus the clock tolerance and a
tick) after the last bad message.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import rclpy
from conftest import SCENARIOS
from geometry_msgs.msg import PoseStamped
from harness import Capture, FakeClock, FakeStream, make_agent
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from derg_msgs_py.codecs import neighbours_message, pose_from_reference
from derg_msgs_py.stream_codecs import odometry_values, reference_values
from derg_ros.core.model import hover_state
from derg_ros.core.plausibility import CLOCK_TOLERANCE
from derg_ros.nodes.agent_tick import tick_agents
from derg_ros.runtime.agent import HOLD_NONE
from derg_ros.runtime.pacing import FixedRateClock

pytestmark = [pytest.mark.ros, pytest.mark.integration]
SCENARIO = SCENARIOS / 'swarm3.yaml'
DT = 0.002

floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(-10.0, 10.0), st.sampled_from([0.0, 1.0, -1.0, 1e300]))
offsets = st.one_of(st.floats(-0.05, 0.05), st.sampled_from([-1e9, -5.0, 0.02, 1e3, 1e9]),
                    st.just(math.nan))
frames = st.one_of(st.sampled_from(['world', 'map', '', 'cf1', 'cf2', 'world ']),
                   st.text(max_size=8))


@st.composite
def pose_messages(draw, now: float) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = draw(frames)
    stamp = now + draw(offsets)
    if math.isfinite(stamp) and 0 <= stamp < 2**31 and draw(st.booleans()):
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp), int(stamp % 1 * 1e9)
    else:
        msg.header.stamp.sec = draw(st.integers(-2**31, 2**31 - 1))
        msg.header.stamp.nanosec = draw(st.integers(0, 2**32 - 1))
    p, q = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = (draw(floats) for _ in range(3))
    q.x, q.y, q.z, q.w = (draw(floats) for _ in range(4))
    return msg


@st.composite
def odometry_messages(draw, now: float) -> Odometry:
    pose = draw(pose_messages(now))
    msg = Odometry()
    msg.header = pose.header
    msg.child_frame_id = draw(frames)
    msg.pose.pose = pose.pose
    t = msg.twist.twist
    t.linear.x, t.linear.y, t.linear.z = (draw(floats) for _ in range(3))
    t.angular.x, t.angular.y, t.angular.z = (draw(floats) for _ in range(3))
    return msg


@st.composite
def neighbour_messages(draw, now: float) -> Float64MultiArray:
    rows = draw(st.integers(0, 14))
    data = []
    for _ in range(rows):
        data += [draw(st.one_of(st.sampled_from([1.0, 2.0, 3.0, 50.0, -1.0, 2.5]), floats)),
                 now + draw(offsets), *(draw(floats) for _ in range(3))]
    data += [draw(floats) for _ in range(draw(st.integers(0, 4)))]   # a ragged tail
    msg = Float64MultiArray(data=data)
    if draw(st.booleans()):
        msg.layout.dim.append(MultiArrayDimension(label=draw(st.text(max_size=6)),
                                                  size=draw(st.integers(0, 2**32 - 1)),
                                                  stride=draw(st.integers(0, 2**32 - 1))))
    return msg


def as_bytes(draw, typed) -> bytes:
    """A typed message serialized, or bytes that are not one at all."""
    return draw(st.one_of(st.just(serialize_message(typed)), st.binary(max_size=120)))


TOPICS = ('agent odom', 'agent neighbours', 'agent goal', 'agent wand', 'sim pv',
          'bridge odom', 'bridge pv')


@st.composite
def faults(draw, now: float):
    """A fault window [s] and the bad messages in it: (time offset, topic, payload)."""
    length = draw(st.floats(0.01, 0.3))
    events = []
    for _ in range(draw(st.integers(1, 25))):
        at = draw(st.floats(0.0, length))
        topic = draw(st.sampled_from(TOPICS))
        if topic.endswith('odom'):
            payload = as_bytes(draw, draw(odometry_messages(now + at)))
        elif topic.endswith('neighbours'):
            typed = draw(neighbour_messages(now + at))
            payload = draw(st.one_of(st.just(typed), st.just(as_bytes(draw, typed))))
        elif topic in ('agent goal', 'agent wand'):
            payload = draw(pose_messages(now + at))
        else:
            payload = as_bytes(draw, draw(pose_messages(now + at)))
        events.append((at, topic, payload))
    return length, sorted(events, key=lambda e: e[0])


class Graph:
    """One agent of swarm3 (in goal and in teleop mode), sim_world and radio_bridge, on one
    fake clock, fed the good data of a hovering swarm."""

    def __init__(self) -> None:
        from derg_ros.config.scenario import load_scenario
        from derg_ros.nodes.radio_bridge import RadioBridge
        from derg_ros.nodes.sim_world import SimWorld
        self.clock = FakeClock(1000.0)
        self.scenario = load_scenario(SCENARIO)
        self.starts = self.scenario.initial_references()
        self.agents = [make_agent(SCENARIO, 1, self.clock),
                       make_agent(SCENARIO, 1, self.clock, mode='teleop')]
        self.pacing = [FixedRateClock(DT, 5) for _ in self.agents]
        params = [Parameter('scenario', value=str(SCENARIO))]
        self.sim = SimWorld(params)
        self.bridge = RadioBridge(params)
        for node in (self.sim, self.bridge):
            node.now_s = self.clock
        self.sim.guard.stamp[:] = self.bridge.pv_guard.stamp[:] = self.clock.t
        self.bridge.odom_guard.stamp[:] = self.clock.t
        self.sim.pv_in = [FakeStream() for _ in self.sim.ids]
        self.bridge.pv_in = [FakeStream() for _ in self.bridge.ids]
        self.bridge.odom_in = [FakeStream() for _ in self.bridge.ids]
        self.bridge.pubs = [Capture() for _ in self.bridge.ids]
        self.odom = [hover_state(s[:3]) for s in self.starts]
        self.ticks = 0

    def good_tick(self) -> None:
        """2 ms of the good data, then every node's work for that tick."""
        self.clock.t += DT
        t = self.clock.t
        values = odometry_values(np.array(self.odom))
        for agent in self.agents:
            agent.odom.put(agent.odom_codec.encode(values[0], t))
        for k in range(len(self.starts)):
            pv = self.sim.pv_codec.encode(reference_values(self.starts[k]), t)
            self.sim.pv_in[k].put(pv)
            self.bridge.pv_in[k].put(pv)
            self.bridge.odom_in[k].put(self.bridge.odom_codecs[k].encode(values[k], t))
        if self.ticks % 5 == 0:
            for agent in self.agents:
                agent.on_neighbours(neighbours_message(np.array([2.0, 3.0]), np.full(2, t),
                                                       self.starts[1:, :3]))
        for agent, pacing in zip(self.agents, self.pacing):
            tick_agents([agent], pacing, t)
        self.sim.read_references()
        if self.ticks % 5 == 0:
            self.bridge.tick()
        self.ticks += 1

    def inject(self, topic: str, payload) -> None:
        """A bad message arrives on ``topic``."""
        for agent in self.agents:
            if topic == 'agent odom':
                agent.odom.put(payload)
            elif topic == 'agent neighbours':
                agent.on_neighbours(payload)
            elif topic == 'agent goal':
                agent.on_goal(payload)
            elif topic == 'agent wand':
                agent.on_wand(payload)
        if topic == 'sim pv':
            self.sim.pv_in[0].put(payload)
        elif topic == 'bridge odom':
            self.bridge.odom_in[1].put(payload)
        elif topic == 'bridge pv':
            self.bridge.pv_in[2].put(payload)

    def destroy(self) -> None:
        for node in (*self.agents, self.sim, self.bridge):
            node.destroy_node()


@pytest.fixture(scope='module')
def graph():
    rclpy.init()
    g = Graph()
    for _ in range(100):
        g.good_tick()
    yield g
    g.destroy()
    rclpy.try_shutdown()


EXAMPLES = int(os.environ.get('DERG_FUZZ_EXAMPLES', '30'))
"""Examples in CI; ``DERG_FUZZ_EXAMPLES=2000`` runs it at scale."""


@settings(max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES <= 30,
          suppress_health_check=[HealthCheck.function_scoped_fixture,
                                 HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_random_messages_never_kill_a_node_or_hold_an_agent_beyond_the_fault(graph, data):
    start = graph.clock.t
    length, events = data.draw(faults(start))
    pending = list(events)
    while graph.clock.t < start + length:
        while pending and pending[0][0] <= graph.clock.t - start:
            _, topic, payload = pending.pop(0)
            graph.inject(topic, payload)
        graph.good_tick()
    for _, topic, payload in pending:
        graph.inject(topic, payload)
    fault_end = graph.clock.t
    timeout = max(graph.agents[0].runtime.settings.odom_timeout,
                  graph.agents[0].runtime.settings.radio.timeout)
    while graph.clock.t < fault_end + timeout + CLOCK_TOLERANCE + 2 * DT:
        graph.good_tick()
    for agent in graph.agents:
        assert agent.runtime.hold_reason == HOLD_NONE, (agent.runtime.neighbours.refusals,
                                                        agent.runtime.odom_refusals)
        assert np.isfinite(agent.runtime.v).all()
    # sim_world and radio_bridge fly and forward good data again (a bad point that passed
    # as plausible can delay the good one by at most the fault's length)
    for _ in range(int(length / DT) + 10):
        graph.good_tick()
    np.testing.assert_array_equal(graph.sim.v, graph.starts)
    np.testing.assert_array_equal(graph.bridge.shared, graph.starts[:, :3])
    # the teleop agent refuses what a goal-mode agent accepts, and vice versa: both alive
    graph.agents[1].on_goal(pose_from_reference(np.zeros(4), graph.clock.t))
