"""derg_agent's tick with rcl's take and publish inside the compiled call
(derg_ros/nodes/rcl_direct.py, ``tick_direct``), through real DDS in one process: what it
publishes is what the Python path would (the p^v of the runtime's v, its radio copy every
fifth tick), an odometry the fused step cannot judge reaches the Python path whole, nothing
is compiled after the node was compiled, and the rcl objects are given back."""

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

from derg_msgs_py import agent_namespace, odom_topic, pv_topic, radio_pv_topic
from derg_msgs_py.codecs import reference_from_pose
from derg_msgs_py.qos import STATE_QOS
from derg_msgs_py.stream_codecs import odometry_values
from derg_ros.core.compiled import compiled_signatures
from derg_ros.core.model import hover_state

pytestmark = [pytest.mark.ros]


class Rig:
    """An agent of fig8 (id 1) on its own tick, a source of its odometry and a sink of
    its p^v and radio copy, on the process's domain."""

    def __init__(self, **params) -> None:
        from derg_ros.nodes.derg_agent import AgentNode
        overrides = [Parameter('id', value=1),
                     Parameter('scenario', value=str(SCENARIOS / 'fig8.yaml'))]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        self.agent = AgentNode(namespace=agent_namespace(1), parameter_overrides=overrides)
        self.agent.compile_tick()
        self.agent.destroy_timer(self.agent.tick_timer)   # ticked here, as its thread does
        self.source = Node('direct_tick_source')
        self.odom = self.source.create_publisher(Odometry, odom_topic(1), STATE_QOS)
        self.pv: list[PoseStamped] = []
        self.radio: list[PoseStamped] = []
        deep = QoSProfile(depth=200, reliability=STATE_QOS.reliability)   # keeps them all
        self.source.create_subscription(PoseStamped, pv_topic(1), self.pv.append, deep)
        self.source.create_subscription(PoseStamped, radio_pv_topic(1), self.radio.append, deep)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.source)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (
                self.odom.get_subscription_count() and
                self.agent.pv_pub.get_subscription_count() and
                self.agent.radio_pv_pub.get_subscription_count()):
            self.executor.spin_once(timeout_sec=0.02)
        self.x = hover_state(self.agent.starts[1])

    def tick(self, data: bytes | None = None) -> None:
        """Send ``data`` (default: the odometry at rest, stamped now), wait for it, tick."""
        if data is None:
            data = self.agent.odom_codec.encode(odometry_values(self.x), time.time())
        self.odom.publish(data)
        time.sleep(0.002)
        self.agent.tick()

    def drain(self) -> None:
        for _ in range(50):
            self.executor.spin_once(timeout_sec=0.005)

    def close(self) -> None:
        self.agent.leave_direct()
        self.agent.destroy_node()
        self.source.destroy_node()


@pytest.fixture
def rig(ros):
    made = Rig()
    yield made
    made.close()


def test_the_compiled_tick_takes_and_publishes_through_rcl(rig):
    rig.agent.go_direct()
    assert rig.agent.direct is not None
    before = compiled_signatures()
    for _ in range(100):
        rig.tick()
        rig.executor.spin_once(timeout_sec=0)
    rig.drain()
    assert compiled_signatures() == before          # ready meant compiled
    assert rig.agent.fused.fused == 99              # the first odometry: the Python path
    assert rig.agent.runtime.odom_stamp > time.time() - 1.0
    assert 90 <= len(rig.pv) <= 100
    assert 18 <= len(rig.radio) <= 20               # every fifth tick
    v, t = reference_from_pose(rig.pv[-1])
    np.testing.assert_array_equal(v, rig.agent.runtime.v)
    assert abs(t - time.time()) < 1.0
    assert rig.agent.runtime.hold_reason == 0


@pytest.mark.parametrize('frame', ['map', 'a_frame_of_another_length'])
def test_odometry_the_fused_step_cannot_judge_reaches_the_python_path(rig, frame):
    rig.agent.go_direct()
    for _ in range(5):
        rig.tick()
    msg = Odometry()
    msg.header.frame_id = frame
    rig.tick(serialize_message(msg))
    assert rig.agent.runtime.odom_refusals.get('malformed') == 1
    assert rig.agent.fused.fused == 4
    for _ in range(5):
        rig.tick()
    assert rig.agent.fused.fused == 9               # fused again after it
    rig.drain()
    assert len(rig.pv) >= 9


def test_the_rcl_objects_are_given_back(rig):
    rig.agent.go_direct()
    direct = rig.agent.direct
    rig.tick()
    rig.agent.leave_direct()
    assert rig.agent.direct is None and direct.handles == [] and not direct.io.any()
    direct.close()                                  # twice is harmless
    rig.tick()                                      # the Python path again
    rig.drain()
    assert rig.pv


def test_simulated_time_set_at_run_time_sends_the_tick_back_to_rclpys_calls(rig):
    rig.agent.go_direct()
    for _ in range(5):
        rig.tick()
    assert rig.agent.direct_clock and rig.agent.fused.fused == 4
    rig.agent.set_parameters([Parameter('use_sim_time', value=True)])
    assert not rig.agent.direct_clock
    rig.agent.now_s = time.time                       # no /clock here: the wall clock
    for _ in range(5):
        rig.tick()
    assert rig.agent.fused.fused == 9                 # fused, through rclpy's calls
    rig.drain()
    assert len(rig.pv) >= 9


def test_without_rcl_by_address_the_tick_keeps_rclpys_calls(rig, monkeypatch):
    from derg_ros.nodes import rcl_direct

    def missing():
        raise OSError('librcl.so: cannot open shared object file')
    monkeypatch.setattr(rcl_direct, 'rcl_libraries', missing)
    rig.agent.go_direct()
    assert rig.agent.direct is None and not rig.agent.direct_clock
    for _ in range(5):
        rig.tick()
    rig.drain()
    assert rig.agent.fused.fused == 4 and len(rig.pv) >= 4


def test_simulated_time_keeps_the_python_path(ros):
    rig = Rig(use_sim_time=True)
    try:
        rig.agent.go_direct()
        assert rig.agent.direct is None and not rig.agent.direct_clock
    finally:
        rig.close()


@pytest.fixture
def world(ros):
    """fig12's sim_world on the direct path, ticked here, and a source node beside it."""
    from derg_ros.nodes.sim_world import SimWorld
    sim = SimWorld([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml'))])
    source = Node('direct_world_source')
    sim.compile_tick()
    sim.destroy_timer(sim.tick_timer)
    sim.go_direct()
    yield sim, source
    sim.leave_direct()
    sim.destroy_node()
    source.destroy_node()


def test_sim_world_takes_every_pv_and_publishes_every_odometry_through_rcl(world):
    from derg_msgs_py.stream_codecs import reference_values
    sim, source = world
    assert sim.direct is not None
    before = compiled_signatures()
    deep = QoSProfile(depth=400, reliability=STATE_QOS.reliability)
    odom, radio = [], []
    for i in sim.ids:
        source.create_subscription(Odometry, odom_topic(i), odom.append, deep)
        source.create_subscription(Odometry, f'/cf{i}/radio/odom', radio.append, deep)
    pubs = [source.create_publisher(PoseStamped, pv_topic(i), STATE_QOS) for i in sim.ids]
    executor = SingleThreadedExecutor()
    executor.add_node(source)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not all(
            p.get_subscription_count() for p in [*pubs, *sim.odom_pub,
                                                 *sim.radio_odom_pub]):
        executor.spin_once(timeout_sec=0.02)
    raised = sim.v.copy()
    raised[:, 2] += 0.002                          # within the guard's speed bound
    for _ in range(10):
        for k, pub in enumerate(pubs):
            pub.publish(sim.pv_codec.encode(reference_values(raised[k]), time.time()))
        time.sleep(0.002)
        sim.tick()
        executor.spin_once(timeout_sec=0)
    for _ in range(50):
        executor.spin_once(timeout_sec=0.005)
    assert compiled_signatures() == before
    np.testing.assert_array_equal(sim.v, raised)   # every agent's p^v taken and held
    n = len(sim.ids)
    assert 9 * n <= len(odom) <= 10 * n
    assert 2 * n <= len(radio) <= 2 * n            # ticks 0 and 5
    assert sim.intake.fused >= 9


def test_sim_worlds_direct_intake_hands_an_unusual_pv_to_the_python_path(world):
    sim, source = world
    pub = source.create_publisher(PoseStamped, pv_topic(sim.ids[0]), STATE_QOS)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not pub.get_subscription_count():
        time.sleep(0.02)
    held = sim.v.copy()
    for _ in range(5):
        msg = PoseStamped()
        msg.header.frame_id = 'a_frame_of_another_length'
        pub.publish(msg)
        time.sleep(0.002)
        sim.tick()
    np.testing.assert_array_equal(sim.v, held)        # refused; the last one held
    assert sim.direct is not None and sim.intake.fused == 0
