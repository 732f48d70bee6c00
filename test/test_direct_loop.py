"""derg_agent's compiled tick loop (derg_ros/nodes/direct_loop.py, ``DirectLoop``) on the
node's own tick thread, through real DDS in one process: the ticks of no news run inside
the loop, and each tick that needs Python is handed back: a goal, a neighbour packet, an
odometry the fused step cannot judge, the diagnostics. What goes out is what the runtime
holds, the pacing's records are whole, nothing is compiled in flight, and the loop stops
and gives its rcl objects back."""

import threading
import time

import numpy as np
import pytest
from conftest import SCENARIOS
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray

from derg_msgs_py import (
    agent_namespace,
    diagnostics_topic,
    goal_topic,
    neighbours_topic,
    odom_topic,
    pv_topic,
    radio_pv_topic,
)
from derg_msgs_py.codecs import reference_from_pose
from derg_msgs_py.qos import GOAL_PUB_QOS, STATE_QOS
from derg_msgs_py.stream_codecs import odometry_values
from derg_ros.core.compiled import compiled_signatures
from derg_ros.core.model import hover_state

pytestmark = [pytest.mark.ros]


class Flight:
    """Agent 1 of ``scenario`` on its tick thread (the direct path and its loop), fed its
    odometry at rest at 500 Hz by a thread, its p^v, radio copy and diagnostics heard
    by a sink the test spins."""

    def __init__(self, scenario: str) -> None:
        from derg_ros.nodes.derg_agent import AgentNode
        from derg_ros.runtime.pacing import compile_pacing
        self.agent = AgentNode(namespace=agent_namespace(1), parameter_overrides=[
            Parameter('id', value=1),
            Parameter('scenario', value=str(SCENARIOS / f'{scenario}.yaml'))])
        compile_pacing()                       # what compile_before_ready adds to the tick
        self.agent.compile_tick()
        self.source = Node('direct_loop_source')
        self.odom = self.source.create_publisher(Odometry, odom_topic(1), STATE_QOS)
        self.goal = self.source.create_publisher(PoseStamped, goal_topic(1), GOAL_PUB_QOS)
        self.neighbours = self.source.create_publisher(Float64MultiArray,
                                                       neighbours_topic(1), STATE_QOS)
        self.heard: dict[str, list] = {'pv': [], 'radio': [], 'diag': []}
        deep = QoSProfile(depth=1000, reliability=STATE_QOS.reliability)
        for key, topic, kind in (('pv', pv_topic(1), PoseStamped),
                                 ('radio', radio_pv_topic(1), PoseStamped),
                                 ('diag', diagnostics_topic(1), Float64MultiArray)):
            self.source.create_subscription(kind, topic, self.heard[key].append, deep)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.source)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (
                self.odom.get_subscription_count() and self.goal.get_subscription_count()
                and self.agent.pv_pub.get_subscription_count()):
            self.executor.spin_once(timeout_sec=0.02)
        x = hover_state(self.agent.starts[1])
        self.values = odometry_values(x)
        self.bad_odometry = threading.Event()
        self.feeding = True
        self.feeder = threading.Thread(target=self.feed, daemon=True)
        self.feeder.start()
        self.thread = None

    def feed(self) -> None:
        while self.feeding:
            if self.bad_odometry.is_set():
                self.bad_odometry.clear()
                msg = Odometry()
                msg.header.frame_id = 'map'
                self.odom.publish(serialize_message(msg))
            else:
                self.odom.publish(self.agent.odom_codec.encode(self.values, time.time()))
            time.sleep(0.002)

    def start(self) -> None:
        from derg_ros.nodes.tick_thread import start_tick_thread
        self.spin(0.3)                            # the first odometry waits
        self.thread = start_tick_thread(self.agent)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def stop(self) -> None:
        if self.thread is not None:
            self.thread.join_and_raise()
            self.thread = None

    def close(self) -> None:
        self.stop()
        self.feeding = False
        self.feeder.join(1.0)
        self.agent.destroy_node()
        self.source.destroy_node()


@pytest.fixture
def fig8(ros):
    flight = Flight('fig8')
    yield flight
    flight.close()


def test_the_ticks_of_no_news_run_in_the_compiled_loop(fig8):
    agent = fig8.agent
    before = compiled_signatures()
    fig8.start()
    loop = agent.loop
    assert loop is not None
    fig8.spin(2.0)
    asked = time.monotonic()
    fig8.stop()
    assert time.monotonic() - asked < 0.5              # the loop sees the stop
    fig8.spin(0.3)
    assert compiled_signatures() == before             # ready meant compiled
    ticks = agent.ticks - 1                             # the id's offset (derg_agent: 1)
    assert ticks > 500
    assert loop.ran > 0.9 * ticks
    assert agent.fused.fused >= ticks - 2               # the first odometry: the Python path
    assert agent.runtime.hold_reason == 0
    assert abs(agent.runtime.odom_stamp - time.time()) < 1.0
    np.testing.assert_array_equal(agent.runtime.reanchor.previous, agent.runtime.x)
    pv, radio, diag = (fig8.heard[k] for k in ('pv', 'radio', 'diag'))
    assert len(pv) >= 0.95 * ticks
    assert abs(len(radio) - len(pv) / 5) <= 0.05 * len(pv) + 2      # every fifth tick
    assert abs(len(diag) - ticks / 10) <= 0.05 * ticks + 2          # 50 Hz
    v, stamp = reference_from_pose(pv[-1])
    np.testing.assert_array_equal(v, agent.runtime.v)
    assert abs(stamp - time.time()) < 1.0
    record = agent.clock.record()                       # the pacing's records are whole
    assert agent.clock.steps == int(record['due'].sum())
    assert agent.clock.callbacks == len(record['times'])
    stepped = record['due'] > 0
    assert np.isfinite(record['busy'][stepped]).mean() > 0.99
    assert np.all(record['busy'][stepped][np.isfinite(record['busy'][stepped])] < 0.05)
    assert np.all(np.diff(record['times']) > 0)
    assert loop.io.handles == [] and not loop.io.io.any()     # given back at the stop
    assert agent.loop is None and agent.direct is None


def test_a_goal_sent_during_the_loop_reaches_the_runtime(fig8):
    fig8.start()
    fig8.spin(0.5)
    ran = fig8.agent.loop.ran
    goal = PoseStamped()
    goal.header.frame_id = 'world'
    goal.pose.position.x, goal.pose.position.y, goal.pose.position.z = 4.0, 1.0, 0.75
    goal.pose.orientation.w = 1.0
    fig8.goal.publish(goal)
    fig8.spin(1.0)
    loop = fig8.agent.loop
    assert loop.ran > ran + 200                         # the loop went on
    fig8.stop()
    rt = fig8.agent.runtime
    np.testing.assert_allclose(rt.r[:3], [4.0, 1.0, 0.75])
    assert rt.v[2] > 0.25 + 1e-3                        # p^v climbs towards it


def test_odometry_the_fused_step_cannot_judge_takes_the_python_path(fig8):
    from derg_ros.nodes.direct_loop import EXIT_FALLBACK
    fig8.start()
    fig8.spin(0.5)
    loop = fig8.agent.loop
    fig8.bad_odometry.set()
    fig8.spin(0.5)
    ran = loop.ran
    fig8.spin(0.5)
    fig8.stop()
    assert fig8.agent.runtime.odom_refusals.get('malformed') == 1
    assert loop.exits[EXIT_FALLBACK] >= 1
    assert loop.ran > ran + 100                         # back in the loop after it


def test_a_neighbour_packet_is_handed_to_the_runtimes_rules(ros):
    flight = Flight('fig13')
    try:
        flight.start()
        flight.spin(0.5)
        loop = flight.agent.loop
        table = flight.agent.runtime.neighbours
        bad = Float64MultiArray()
        bad.data = [1.0, 2.0, 3.0]                      # no layout: malformed
        flight.neighbours.publish(bad)
        flight.spin(0.5)
        ran = loop.ran
        flight.spin(0.5)
        flight.stop()
        assert table.refusals.get('malformed', 0) >= 1
        assert flight.agent.runtime.hold_reason != 0 or loop.ran > ran
    finally:
        flight.close()
