"""In-process rclpy tests of the nodes' logic: derg_agent, radio_bridge, sim_world."""

import math
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from conftest import ROOT, SCENARIOS, child_env, next_domain_id, read_rest, read_until
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from derg_msgs_py import agent_namespace, pv_topic
from derg_msgs_py.codecs import (
    DIAGNOSTIC_FIELDS,
    diagnostics_from_message,
    neighbours_from_message,
    pose_from_reference,
)
from derg_msgs_py.qos import STATE_QOS
from derg_ros.core.model import hover_state

pytestmark = [pytest.mark.ros, pytest.mark.integration]


@pytest.fixture
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


class Capture:
    """Stands in for a publisher: keeps what would have been published."""

    def __init__(self):
        self.sent = []

    def publish(self, msg):
        self.sent.append(msg)


def make_agent(scenario='fig12', agent_id=1, **params):
    from derg_ros.nodes.derg_agent import AgentNode
    overrides = [Parameter('id', value=agent_id),
                 Parameter('scenario', value=str(SCENARIOS / f'{scenario}.yaml'))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    node = AgentNode(parameter_overrides=overrides, namespace=agent_namespace(agent_id))
    node.pv_pub, node.diag_pub = Capture(), Capture()
    return node


def feed_odometry(node, x, stamp):
    assert node.runtime.on_odometry(x, stamp, stamp) is None


def test_agent_waits_for_odometry_then_follows_goals(ros):
    from derg_ros.runtime.agent_step import step_agents as step
    node = make_agent()
    try:
        node.tick()
        assert node.pv_pub.sent == [] and node.waiting_logged      # nothing before odometry
        start = np.array([-3.2, 1.0, 1.0])
        now = node.now_s()
        feed_odometry(node, hover_state(start), now)
        node.publish_tick(now)          # first tick after odometry: hold where it is
        step([node.runtime], now)
        node.publish_tick(now)
        assert len(node.pv_pub.sent) >= 1
        np.testing.assert_allclose(node.runtime.v[:3], start, atol=0.01)  # wall repulsion only
        node.on_goal(pose_from_reference(np.array([-4.3, -0.25, 1.0, 0.0]), now))
        node.apply_inputs(now)
        for k in range(50):
            t = now + 0.002 * (k + 1)
            feed_odometry(node, hover_state(start), t)
            step([node.runtime], t)
        assert node.runtime.v[1] < start[1] - 0.05       # moving towards the goal
        goal = node.runtime.r.copy()
        node.on_goal(pose_from_reference(np.array([np.nan, 0.0, 1.0, 0.0]), now))
        node.apply_inputs(now)
        np.testing.assert_array_equal(node.runtime.r, goal)   # NaN refused, last goal kept
        node.on_goal(pose_from_reference(np.array([0.0, 0.0, 1.0, 0.0]), now, frame='map'))
        node.apply_inputs(now)
        np.testing.assert_array_equal(node.runtime.r, goal)   # other frame refused
        accepted, warning = node.runtime.set_goal(np.array([9.0, 0.0, 1.0, 0.0]))
        assert accepted and 'outside wall' in warning           # inadmissible: warned
    finally:
        node.destroy_node()


def test_an_agent_on_the_proven_set_keeps_its_state_in_the_set_of_its_reference(ros):
    """``-p erg.certificate:=proven``: the node flies the shipped proven set; a far goal
    moves p^v only as far as the state stays in the set of the next reference."""
    from derg_ros.core.safety_margin import proven_level
    from derg_ros.runtime.agent_step import step_agents
    node = make_agent(**{'erg.certificate': 'proven'})
    try:
        p = node.runtime.governor.design.proven
        assert node.runtime.governor.constants[0]['proven_on']
        start = np.array([-3.2, 1.0, 1.0])
        feed_odometry(node, hover_state(start), 1.0)
        node.runtime.set_goal(np.array([-4.3, -0.25, 1.0, 0.0]))
        for k in range(20):
            t = 1.0 + 0.002 * (k + 1)
            feed_odometry(node, hover_state(start), t)
            step_agents([node.runtime], t)
            assert proven_level(hover_state(start), node.runtime.v, p) <= 1.0
        assert 0.0 < np.linalg.norm(node.runtime.v[:3] - start) < 0.002
    finally:
        node.destroy_node()


def test_agent_holds_on_stale_odometry_and_says_so(ros):
    from derg_ros.runtime.agent import HOLD_ODOMETRY
    from derg_ros.runtime.agent_step import step_agents
    node = make_agent()
    try:
        start = np.array([-3.2, 1.0, 1.0])
        feed_odometry(node, hover_state(start), 10.0)
        node.runtime.set_goal(np.array([-4.3, -0.25, 1.0, 0.0]))
        first_hold = None
        for k in range(40):                         # no new odometry after t = 10 s
            t = 10.0 + 0.002 * (k + 1)
            step_agents([node.runtime], t)
            if node.runtime.hold_reason == HOLD_ODOMETRY and first_hold is None:
                first_hold, held = t, node.runtime.v.copy()
        assert first_hold == pytest.approx(10.05, abs=0.0021)  # first tick past 50 ms
        step_agents([node.runtime], 10.2)
        np.testing.assert_array_equal(node.runtime.v, held)   # Delta = 0: v stays put
        node.ticks = node.diag_every - 1
        node.publish_tick(10.2)
        diag = diagnostics_from_message(
            deserialize_message(node.diag_pub.sent[-1], Float64MultiArray))
        assert diag['hold'] == HOLD_ODOMETRY and diag['delta'] == 0.0
        assert diag['odom_age'] == pytest.approx(0.2)
        diag = np.array(list(diag.values()))
        assert diag[DIAGNOSTIC_FIELDS.index('hold')] == HOLD_ODOMETRY
        assert diag[DIAGNOSTIC_FIELDS.index('delta')] == 0.0
        assert diag[DIAGNOSTIC_FIELDS.index('odom_age')] == pytest.approx(0.2)
    finally:
        node.destroy_node()


def test_agent_holds_when_a_near_neighbour_falls_silent(ros):
    from derg_ros.runtime.agent import HOLD_NEIGHBOURS, HOLD_NONE
    from derg_ros.runtime.agent_step import step_agents
    node = make_agent()
    try:
        start = np.array([-3.2, 1.0, 1.0])
        for t in (5.0, 5.05):
            feed_odometry(node, hover_state(start), t)
            node.on_neighbours(_neighbours([2], [t], [[-2.0, 0.0, 1.0]]))
        step_agents([node.runtime], 5.05)
        assert node.runtime.hold_reason == HOLD_NONE
        feed_odometry(node, hover_state(start), 5.3)     # fresh odometry, silent neighbour
        node.on_neighbours(_neighbours([], [], np.zeros((0, 3))))  # the radio's heartbeat
        step_agents([node.runtime], 5.3)
        assert node.runtime.hold_reason == HOLD_NEIGHBOURS
        node.on_neighbours(_neighbours([1], [5.3], [[0.0, 0.0, 1.0]]))  # own id: refused
        assert 1 not in node.runtime.neighbours.slots
    finally:
        node.destroy_node()


def _neighbours(ids, stamps, points):
    from derg_msgs_py.codecs import neighbours_message
    return neighbours_message(np.array(ids), np.array(stamps), np.array(points, dtype=float))


def test_agent_teleop_follows_the_wand_and_refuses_nan(ros):
    node = make_agent('fig11', 1)
    try:
        assert node.runtime.teleop
        node.on_wand(pose_from_reference(np.array([1.0, 0.0, 1.5, 0.0]), 0.0))
        node.apply_inputs(0.0)
        np.testing.assert_allclose(node.runtime.r[:3], [2.2, 1.2, 1.5])
        assert node.runtime.r[3] == pytest.approx(-3 * math.pi / 4)   # faces the wand
        r = node.runtime.r.copy()
        node.on_wand(pose_from_reference(np.array([np.inf, 0.0, 1.5, 0.0]), 0.0))
        node.apply_inputs(0.0)
        np.testing.assert_array_equal(node.runtime.r, r)
    finally:
        node.destroy_node()


def test_agent_refuses_unknown_id(ros):
    from derg_ros.core.checks import ConfigError
    with pytest.raises(ConfigError, match='agent 42 is not in scenario fig12'):
        make_agent(agent_id=42)


def _run_agent(tmp_path, params_text):
    path = tmp_path / 'params.yaml'
    path.write_text(params_text)
    env = child_env()
    return subprocess.run(
        [sys.executable, '-m', 'derg_ros.nodes.derg_agent', '--ros-args', '-p', 'id:=1',
         '--params-file', str(path)], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=60)


def test_agent_refuses_an_ill_typed_params_file(tmp_path):
    proc = _run_agent(tmp_path, '/**:\n  ros__parameters:\n    erg:\n      kappa_s: fast\n')
    assert proc.returncode == 2
    assert 'erg.kappa_s' in proc.stderr


def test_agent_refuses_a_bad_value_in_the_params_file(tmp_path):
    proc = _run_agent(tmp_path, '/**:\n  ros__parameters:\n    erg:\n      walls:\n'
                                '        delta: 5.0\n')
    assert proc.returncode == 2
    assert 'erg.walls.delta' in proc.stderr


def _start_agent(*ros_args):
    env = child_env()
    return subprocess.run([sys.executable, '-m', 'derg_ros.nodes.derg_agent', '--ros-args',
                           *ros_args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=60)


def test_agent_refuses_a_misspelt_parameter_naming_it(tmp_path):
    proc = _start_agent('-p', 'id:=1', '-p', 'kapa_s:=2.0')
    assert proc.returncode == 2, proc.stderr
    assert 'unknown parameter kapa_s' in proc.stderr and 'kappa_s' in proc.stderr
    proc = _run_agent(tmp_path, '/**:\n  ros__parameters:\n    erg:\n      kapa_s: 2.0\n')
    assert proc.returncode == 2 and 'unknown parameter erg.kapa_s' in proc.stderr


def test_agent_without_id_or_with_a_missing_params_file_is_refused_in_one_line(tmp_path):
    proc = _start_agent()
    assert proc.returncode == 2
    assert "parameter 'id' is required" in proc.stderr and 'out of range' not in proc.stderr
    proc = _start_agent('-p', 'id:=1', '--params-file', str(tmp_path / 'nope.yaml'))
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert lines == [f'[FATAL] refusing to start: --params-file {tmp_path / "nope.yaml"}: '
                     f'no such file'], proc.stderr


def test_radio_bridge_limits_range_and_loses_packets(ros):
    from derg_ros.nodes.radio_bridge import RadioBridge
    bridge = RadioBridge([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml')),
                          Parameter('radius', value=2.0), Parameter('loss', value=0.5),
                          Parameter('seed', value=4)])
    try:
        bridge.read_streams = lambda: None
        bridge.pubs = [Capture() for _ in bridge.ids]
        bridge.position[:] = [[0, 0, 1], [1.5, 0, 1], [0, 1.5, 1], [9, 0, 1], [9, 1, 1.0]]
        bridge.shared[:] = bridge.position
        bridge.shared_stamp[:] = 1.0
        for _ in range(400):
            bridge.tick()
        heard = {}
        for i, cap in enumerate(bridge.pubs):
            ids = [int(k) for msg in cap.sent for k in neighbours_from_message(msg)[0]]
            heard[bridge.ids[i]] = {k: ids.count(k) for k in set(ids)}
        assert set(heard[1]) == {2, 3}                 # 4 and 5 are out of range
        assert set(heard[4]) == {5} and 1 not in heard[4]
        assert 150 < heard[1][2] < 250                  # half of 400 ticks lost
        sent, delivered, lost = bridge.radio.counts
        assert lost > 0 and delivered > 0 and sent == 400 * len(bridge.ids)
    finally:
        bridge.destroy_node()


def test_sim_world_zero_order_hold(ros):
    from derg_ros.nodes.sim_world import PV_SILENCE, SimWorld
    sim = SimWorld([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml'))])
    talker = rclpy.create_node('pv_talker')
    try:
        start = sim.x[:, :3].copy()
        sim.read_references()                 # no p^v yet: every agent hovers at its start
        for _ in range(500):
            sim.step()
        np.testing.assert_allclose(sim.x[:, :3], start, atol=1e-6)
        pub = talker.create_publisher(PoseStamped, pv_topic(1), STATE_QOS)
        target = np.array([-3.0, 1.0, 1.2, 0.0])
        end = time.monotonic() + 10.0
        while time.monotonic() < end and not np.allclose(sim.v[0], target):
            pub.publish(pose_from_reference(target, sim.get_clock().now().nanoseconds * 1e-9))
            time.sleep(0.02)
            sim.read_references()
        np.testing.assert_allclose(sim.v[0], target)
        np.testing.assert_allclose(sim.v[1:, :3], start[1:])    # others still held
        for _ in range(1500):                 # 3 s: agent 1 goes to the held p^v
            sim.step()
        np.testing.assert_allclose(sim.x[0, :3], target[:3], atol=0.02)
        np.testing.assert_allclose(sim.x[1:, :3], start[1:], atol=1e-6)
        # agent 1's p^v has stopped: named once it has been missing for PV_SILENCE; the
        # agents that never sent one are not (they have not started)
        silent = [c for c in sim.log.counts if c.startswith('silent')]
        assert silent == [], silent
        time.sleep(PV_SILENCE + 0.1)
        sim.read_references()
        assert [c for c in sim.log.counts if c.startswith('silent')] == ['silent 0']
        np.testing.assert_allclose(sim.v[0], target)              # still flying the last
    finally:
        talker.destroy_node()
        sim.destroy_node()


def test_sim_world_publishes_the_minima_of_every_step_of_a_window(ros):
    """/sim_world/clearance holds the smallest pair distance and clearances over every
    physics step since the last message, not those of the step it is sent at."""
    from derg_ros.core.world import clearances
    from derg_ros.nodes.sim_world import SimWorld
    sim = SimWorld([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml'))])
    try:
        sim.clearance_pub = Capture()
        start = sim.v[0].copy()
        towards = (sim.x[1, :3] - sim.x[0, :3]) / np.linalg.norm(sim.x[1, :3] - sim.x[0, :3])
        sim.v[0, :3] += 0.4 * towards                       # agent 1 steps towards agent 2
        want = np.full(3, np.inf)
        for k in range(1000):
            if k == 500:
                sim.v[0] = start                            # and back
            sim.step()
            p = sim.x[:, :3]
            gaps = p[:, None, :2] - p[None, :, :2]            # fig12's agents: cylinders
            d = np.linalg.norm(gaps, axis=-1)[np.triu_indices(len(p), 1)]
            walls, _ = clearances(p, sim.guard.world, sim.vehicle.radius)
            want = np.minimum(want, [d.min(), np.inf, walls.min()])
        final = np.linalg.norm(sim.x[0, :2] - sim.x[1, :2])
        assert want[0] < final - 0.05                       # the window's minimum is earlier
        sim.ticks_to_clearance = 1
        sim.publish_clearance(1.25)
        (data,) = sim.clearance_pub.sent
        got = np.asarray(deserialize_message(data, Float64MultiArray).data)
        assert got[0] == 1.25
        np.testing.assert_allclose(got[1:], want, rtol=0, atol=1e-12)
        assert np.all(sim.window[1:] == np.inf)              # a new window
    finally:
        sim.destroy_node()


def test_agent_starts_from_the_shipped_params_file_and_stops_on_ctrl_c():
    import signal
    env = child_env()
    proc = subprocess.Popen(
        [sys.executable, '-m', 'derg_ros.nodes.derg_agent', '--ros-args', '-p', 'id:=3',
         '--params-file', str(ROOT / 'config' / 'derg_agent.yaml')],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        seen = read_until(proc, 'waiting for odometry on /cf3/odom')
        assert any('agent 3: goal mode, distributed policy, opt_inv' in s for s in seen), seen
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_formation_file_is_validated(tmp_path):
    from derg_ros.core.checks import ConfigError
    from derg_ros.nodes.derg_goal import parse_formation
    good = tmp_path / 'f.yaml'
    good.write_text('goals:\n  - {id: 1, position: [0, 0, 1], yaw_deg: 90}\n')
    (agent_id, r), = parse_formation(str(good))
    assert agent_id == 1 and r[3] == pytest.approx(math.pi / 2)
    bad = tmp_path / 'b.yaml'
    bad.write_text('goals:\n  - {id: -2, position: [0, 0, 1]}\n')
    with pytest.raises(ConfigError, match=r'goals\[0\]\.id'):
        parse_formation(str(bad))
    broken = tmp_path / 'c.yaml'
    broken.write_text('goals: [ {id: 1, position: [0, 0')
    with pytest.raises(ConfigError):
        parse_formation(str(broken))


SLOW_CALLBACK_NODE = """
import sys, time
from derg_ros.nodes.graph_node import GraphNode
from derg_ros.nodes.lifecycle import run_node

class Slow(GraphNode):
    def __init__(self):
        super().__init__('slow_callback')
        self.create_timer(0.01, self.work)

    def work(self):
        print('callback started', flush=True)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:     # bytecode all along: where KeyboardInterrupt lands
            pass
        print('callback finished', flush=True)

    def destroy_node(self):
        print('destroyed', flush=True)
        super().destroy_node()

sys.exit(run_node(Slow, sys.argv))
"""


@pytest.mark.parametrize('signame', ['SIGINT', 'SIGTERM'])
def test_a_signal_lets_the_running_callback_finish_before_cleanup(signame):
    """Ctrl-C (or derg_run's SIGTERM) in the middle of a callback must not cut it short: the
    recorder's log was left with a half-written record that way."""
    code, seen, rest, _ = interrupted(SLOW_CALLBACK_NODE, 'callback started',
                                      signame=signame, after=0.2)   # inside the 1 s callback
    lines = [s.strip() for s in rest.splitlines() if s.strip()]
    assert code == 0, seen + rest
    assert lines[:3] == ['callback finished', f'[INFO] {signame}: tearing down',
                         'destroyed'], seen + rest
    assert 'KeyboardInterrupt' not in rest and 'Traceback' not in rest, rest


def test_a_signal_leaves_the_context_valid_until_the_loop_has_stopped():
    """What derg_goal and wand_teleop rely on: after SIGINT the publisher still works (the
    loop ends at its next check). With rclpy's own handlers the context was shut down
    under a running publish, and derg_goal exited 1 with 'publisher's context is invalid'."""
    code = ('import os, signal, rclpy\n'
            'from std_msgs.msg import String\n'
            'from derg_ros.nodes.lifecycle import init_ros\n'
            'stop = init_ros(["x"])\n'
            'node = rclpy.create_node("signal_probe")\n'
            'pub = node.create_publisher(String, "signal_probe", 10)\n'
            'os.kill(os.getpid(), signal.SIGINT)\n'
            'pub.publish(String(data="after the signal"))\n'
            'print("published", stop.signum == signal.SIGINT, rclpy.ok())\n'
            'node.destroy_node(); rclpy.try_shutdown()\n')
    env = child_env()
    proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.split() == ['published', 'True', 'True'], proc.stdout + proc.stderr


def test_derg_goal_stops_cleanly_on_ctrl_c():
    import signal
    env = child_env()
    proc = subprocess.Popen(
        [sys.executable, '-m', 'derg_ros.nodes.derg_goal', '--id', '1', '--position', '0', '0',
         '1', '--wait', '0.2', '--linger', '30'],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        seen = read_until(proc, '/cf1/goal <-')
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        rest = read_rest(proc, timeout=20)
        assert proc.returncode == 0, seen + [rest]
        assert 'Traceback' not in rest, rest
    finally:
        if proc.poll() is None:
            proc.kill()


HUNG_TEARDOWN = """
import time
from derg_ros.nodes.graph_node import GraphNode
from derg_ros.nodes.lifecycle import run_node

class Hung(GraphNode):
    def __init__(self):
        super().__init__('hung_teardown')

    def destroy_node(self):
        time.sleep(60.0)                     # a teardown that never ends

raise SystemExit(run_node(Hung))
"""


def interrupted(script: str, marker: str, *, signame: str = 'SIGINT', after: float = 0.0
                ) -> tuple[int, str, str, float]:
    """Run a node ``script`` in a child and send it ``signame`` ``after`` seconds once its
    output shows ``marker``: (exit code, its output up to the marker, the rest, seconds
    from the signal to its end). The child is killed if it outlives the test."""
    import signal
    proc = subprocess.Popen([sys.executable, '-c', script], cwd=ROOT, env=child_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        seen = ''.join(read_until(proc, marker))
        time.sleep(after)
        stopped = time.monotonic()
        proc.send_signal(getattr(signal, signame))
        rest = read_rest(proc, timeout=30)
        return proc.returncode, seen, rest, time.monotonic() - stopped
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.ros
def test_a_hung_teardown_ends_the_process_with_a_warning():
    """A node whose rclpy teardown hangs after a Ctrl-C still ends, within the teardown
    limit, with exit code 0 and a line saying so (sim_world hung once until SIGKILL)."""
    code, seen, out, took = interrupted(HUNG_TEARDOWN, 'ready: spinning')
    assert code == 0, seen + out
    assert 'teardown still running 5 s after the stop signal' in out, out
    assert took < 15.0, took


HUNG_PLAYER = """
import time
from derg_ros.nodes import derg_goal

derg_goal.GoalSender.destroy_node = lambda self: time.sleep(60.0)   # a teardown that hangs
raise SystemExit(derg_goal.main(['derg_goal', '--id', '1', '--position', '0', '0', '1',
                                 '--wait', '0.2', '--linger', '60']))
"""


@pytest.mark.ros
def test_a_player_whose_teardown_hangs_still_ends_in_the_limit():
    """derg_goal stopped while its Fast DDS teardown hangs (seen once in a full suite run,
    until derg_run's SIGKILL): it ends within the teardown limit, saying so."""
    code, seen, out, took = interrupted(HUNG_PLAYER, 'playing')
    assert code == 0, seen + out
    assert 'teardown still running 5 s after the stop signal' in out, out
    assert took < 15.0, took


STUCK_CALLBACK = """
import time
from derg_ros.nodes.graph_node import GraphNode
from derg_ros.nodes.lifecycle import run_node

class Stuck(GraphNode):
    def __init__(self):
        super().__init__('stuck_callback')
        self.create_timer(0.5, self.stuck)

    def stuck(self):
        print('hanging now', flush=True)
        time.sleep(60.0)                     # a callback that never returns to the spin loop

raise SystemExit(run_node(Stuck))
"""


@pytest.mark.ros
def test_a_callback_that_never_returns_still_ends_the_process_with_its_stacks():
    """The stop is bounded from the signal, not from the teardown: a node whose spin loop
    never gets back from a callback ends within derg_run's 8 s grace, exit 1, every
    thread's stack (the stuck callback's line) in its output."""
    code, seen, out, took = interrupted(STUCK_CALLBACK, 'hanging now')
    assert code == 1, seen + out
    assert 'in stuck' in out and 'Thread' in out, out
    assert took < 8.0, took


SIGNAL_WHILE_BLOCKED = """
import os, signal, threading, time
from derg_ros.nodes.teardown import StopRequest

stop = StopRequest().install()
stop.limit = 1.0
signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})   # the main thread never runs
threading.Timer(0.2, os.kill, args=(os.getpid(), signal.SIGINT)).start()  # the handler
time.sleep(10.0)
"""


def test_a_stop_signal_the_main_thread_cannot_take_still_bounds_the_stop():
    """A SIGINT that reaches the process while its main thread cannot run the Python
    handler (here: it blocks the signal and sleeps; in a node, a callback that has just
    entered a blocking call) is heard through the wakeup fd: the stop is bounded from the
    signal (limit 1 s + the stacks' 1.5 s, exit 1 with every stack), not from the end of
    the sleep (10 s)."""
    start = time.monotonic()
    proc = subprocess.run([sys.executable, '-c', SIGNAL_WHILE_BLOCKED], cwd=ROOT,
                          capture_output=True, text=True, timeout=30)
    took = time.monotonic() - start
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert 'time.sleep' in proc.stderr or 'line 9' in proc.stderr, proc.stderr
    assert took < 8.0, took


def test_goals_match_every_publisher_without_a_qos_warning(ros):
    """The goal QoS pair: ``ros2 topic pub``'s default profile, derg_goal's, and a reader
    that joins late all match the agent's one goal subscription. Neither side sees an
    incompatible-QoS event, and the goal arrives."""
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSPresetProfiles

    from derg_msgs_py import goal_topic
    from derg_msgs_py.qos import GOAL_PUB_QOS, GOAL_SUB_QOS

    agent = make_agent(agent_id=1)
    subs = agent.get_subscriptions_info_by_topic(goal_topic(1))
    assert len(subs) == 1 and subs[0].qos_profile.durability == GOAL_SUB_QOS.durability
    user = Node('goal_user')
    events = []
    pubs = []
    topic_pub = QoSPresetProfiles.get_from_short_key('default')   # what ros2 topic pub uses
    for name, qos in (('ros2 topic pub', topic_pub), ('derg_goal', GOAL_PUB_QOS)):
        cb = PublisherEventCallbacks(incompatible_qos=lambda e, n=name: events.append(n))
        pubs.append(user.create_publisher(PoseStamped, goal_topic(1), qos, event_callbacks=cb))
    got = []

    def reader(name):
        cb = SubscriptionEventCallbacks(incompatible_qos=lambda e: events.append(name))
        return user.create_subscription(PoseStamped, goal_topic(1), got.append, GOAL_SUB_QOS,
                                        event_callbacks=cb)
    reader('agent-like reader')
    executor = SingleThreadedExecutor()
    for n in (agent, user):
        executor.add_node(n)
    try:
        end = time.monotonic() + 15.0
        late = None
        while time.monotonic() < end and not (late and len(got) >= 6
                                               and agent.runtime.r is not None):
            for k, pub in enumerate(pubs):
                pub.publish(pose_from_reference(np.array([0.1 * k, 0.0, 1.0, 0.0]), 0.0))
            if late is None and time.monotonic() > end - 14.0:
                late = reader('late reader')            # joins after goals went out
            executor.spin_once(timeout_sec=0.1)
        assert events == [], f'incompatible QoS reported by {events}'
        assert got, 'no goal arrived'
        assert agent.runtime.r is not None      # the agent's own reader, taken by its tick
    finally:
        executor.shutdown()
        user.destroy_node()
        agent.destroy_node()


def _start(agent_args, domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.Popen([sys.executable, '-m', 'derg_ros.nodes.derg_agent', '--ros-args',
                             *agent_args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _names_in_graph(node, want, timeout=20.0):
    end = time.monotonic() + timeout
    names = []
    while time.monotonic() < end:
        names = node.get_node_names_and_namespaces()
        if all(w in names for w in want):
            break
        time.sleep(0.2)
    return names


def test_agents_are_namespaced_by_id_and_honour_remaps(tmp_path, monkeypatch):
    """``-p id:=3`` and ``-p id:=4`` give /cf3/derg_agent and /cf4/derg_agent (no helper
    nodes, no name twice; ``ros2 node info`` shows each agent's polled inputs as its own
    subscriptions); ``ros2 param get /cf3/derg_agent id`` is 3 (here through the parameter
    service); ``-r __ns:=/lab`` moves the node, and a topic remap reaches the polled
    odometry; a params file keyed by the full node name applies (a bad value there is
    refused)."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.node import Node

    from derg_ros.nodes.lifecycle import READY
    domain, refused_domain = next_domain_id(), next_domain_id()
    bad = tmp_path / 'cf5.yaml'
    bad.write_text('/cf5/derg_agent:\n  ros__parameters:\n    erg:\n      kappa_s: -1.0\n')
    refused = subprocess.run([sys.executable, '-m', 'derg_ros.nodes.derg_agent', '--ros-args',
                              '-p', 'id:=5', '--params-file', str(bad)], cwd=ROOT,
                             env=dict(os.environ, ROS_DOMAIN_ID=str(refused_domain),
                                      ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'),
                             capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and 'erg.kappa_s' in refused.stderr, refused.stderr
    procs = [_start(['-p', 'id:=3'], domain), _start(['-p', 'id:=4'], domain),
             _start(['-p', 'id:=6', '-r', '__ns:=/lab', '-r', 'odom:=/vicon/cf6'], domain)]
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    procs.append(subprocess.Popen(      # derg_swarm under a namespace: its agents nest in it
        [sys.executable, '-m', 'derg_ros.nodes.derg_swarm', '--ros-args', '-p',
         f'scenario:={SCENARIOS / "swarm3.yaml"}', '-r', '__ns:=/hall', '-r', '__node:=host'],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    procs.append(subprocess.Popen(      # one host of a spread swarm: only its own agents
        [sys.executable, '-m', 'derg_ros.nodes.derg_swarm', '--ros-args', '-p',
         f'scenario:={SCENARIOS / "swarm3.yaml"}', '-p', 'ids:=[2]', '-r', '__ns:=/ward',
         '-r', '__node:=host'],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    unknown = subprocess.run(
        [sys.executable, '-m', 'derg_ros.nodes.derg_swarm', '--ros-args', '-p',
         f'scenario:={SCENARIOS / "swarm3.yaml"}', '-p', 'ids:=[2,7]'], cwd=ROOT,
        env=dict(env, ROS_DOMAIN_ID=str(refused_domain)), capture_output=True, text=True,
        timeout=120)
    assert unknown.returncode == 2 and 'ids [2, 7]' in unknown.stderr, unknown.stderr
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    rclpy.init()
    probe = Node('naming_probe')
    try:
        outputs = [read_until(p, READY) for p in procs]
        assert all(any(READY in s for s in out) for out in outputs), outputs
        assert any('odometry on /vicon/cf6' in s for s in read_until(procs[2], 'odometry on'))
        want = [('derg_agent', '/cf3'), ('derg_agent', '/cf4'), ('derg_agent', '/lab'),
                ('host', '/hall'), ('derg_agent', '/hall/cf1'),
                ('derg_agent', '/hall/cf2'), ('derg_agent', '/hall/cf3'), ('host', '/ward'),
                ('derg_agent', '/ward/cf2')]
        names = _names_in_graph(probe, want)
        assert all(w in names for w in want), names
        ours = [n for n in names if n[0].startswith(('derg_agent', 'host'))]
        assert len(ours) == len(set(ours)) == 9, names
        assert not [n for n in names if n[0].endswith('_tap')], names
        assert ('derg_agent', '/ward/cf1') not in names
        inputs = {t for t, _ in probe.get_subscriber_names_and_types_by_node('derg_agent',
                                                                            '/cf3')}
        assert {'/cf3/odom', '/cf3/neighbours', '/cf3/goal'} <= inputs, inputs
        lab = {t for t, _ in probe.get_subscriber_names_and_types_by_node('derg_agent', '/lab')}
        assert '/vicon/cf6' in lab, lab
        hosted = {t for t, _ in probe.get_subscriber_names_and_types_by_node('derg_agent',
                                                                             '/hall/cf2')}
        assert '/hall/cf2/odom' in hosted, hosted
        client = probe.create_client(GetParameters, '/cf3/derg_agent/get_parameters')
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(GetParameters.Request(names=['id']))
        rclpy.spin_until_future_complete(probe, future, timeout_sec=10.0)
        assert future.result().values[0].integer_value == 3
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.mark.skipif(shutil.which('ros2') is None, reason='no ros2 command line here')
def test_ros2_cli_sees_one_node_per_agent():
    domain = next_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    procs = [subprocess.Popen(['ros2', 'run', 'derg_ros', 'derg_agent', '--ros-args', '-p',
                               f'id:={i}'], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for i in (3, 4)]
    try:
        time.sleep(8.0)
        listed = subprocess.run(['ros2', 'node', 'list'], env=env, capture_output=True,
                                text=True, timeout=30)
        assert '/cf3/derg_agent' in listed.stdout and '/cf4/derg_agent' in listed.stdout
        assert 'share an exact name' not in listed.stdout + listed.stderr
        got = subprocess.run(['ros2', 'param', 'get', '/cf3/derg_agent', 'id'], env=env,
                             capture_output=True, text=True, timeout=30)
        assert '3' in got.stdout.split()[-1]
    finally:
        for p in procs:
            p.terminate()
            p.wait(timeout=20)


def test_the_recorder_status_line_says_where_the_run_is():
    """t since the first goal, odometry share of 500 Hz, agents at their goals, the
    smallest pair distance so far (agents' metric) and holds, from drained messages."""
    from rclpy.serialization import serialize_message

    from derg_msgs_py import diagnostics_topic, goal_topic, odom_topic
    from derg_msgs_py.codecs import diagnostics_message, odometry_from_state
    from derg_ros.config.scenario import load_scenario
    from derg_ros.nodes.recorder import RunStatus
    sc = load_scenario(SCENARIOS / 'swarm3.yaml')
    status = RunStatus(sc)
    points = {1: [0.0, 0.0, 1.0], 2: [0.3, 0.4, 1.5], 3: [3.0, 0.0, 1.0]}
    for i, p in points.items():
        odom = serialize_message(odometry_from_state(hover_state(np.array(p)), 1.0, f'cf{i}'))
        status.take(odom_topic(i), [(odom, 0)] * 500)     # 500 messages in the period
        goal = np.array([*p, 0.0]) if i < 3 else np.array([0.0, 2.0, 1.0, 0.0])
        status.take(goal_topic(i), [(serialize_message(pose_from_reference(goal, 1.0)), 0)])
        hold = 5.0 if i == 2 else 0.0
        status.take(diagnostics_topic(i), [(serialize_message(diagnostics_message(
            {'hold': hold})), 0)])
    status.take(odom_topic(1), [(b'not cdr', 0)])         # malformed: skipped, no raise
    status.after_drain()
    line = status.line(2.0)
    want = 0.5 if sc.agents_are_cylinders else math.sqrt(0.09 + 0.16 + 0.25)
    assert 'odometry 50% of 500 Hz' in line and 'at goal 2/3' in line, line
    assert f'smallest pair {want:.3f} m (sampled)' in line and 'holding 1' in line, line
    # t counts from the first goal taken, a moment ago (a loaded machine: a few tenths)
    assert line.startswith('status: t ') and float(line.split()[2]) < 2.0, line
    from derg_msgs_py import CLEARANCE_TOPIC
    from derg_msgs_py.codecs import clearance_message
    windows = [serialize_message(clearance_message([t, pair, np.inf, 1.0]))
               for t, pair in ((0.02, 0.61), (0.04, 0.42), (0.06, 0.55))]
    status.take(CLEARANCE_TOPIC, [(w, 0) for w in windows])    # sim_world's own minima win
    status.after_drain()
    assert 'smallest pair 0.420 m | holding' in status.line(2.0)


def _listen(topics, qos, seconds, until=None, origin=None):
    """Messages received on each topic over ``seconds`` [s] (or until ``until(got)``), with
    their arrival times [s] since ``origin`` (time.monotonic(); default: now):
    {topic: [(t, PoseStamped)]}."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    node = Node('player_probe')
    got = {topic: [] for topic in topics}
    start = time.monotonic() if origin is None else origin
    for topic in topics:
        node.create_subscription(PoseStamped, topic, lambda m, tp=topic: got[tp].append(
            (time.monotonic() - start, m)), qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while time.monotonic() - start < seconds and not (until and until(got)):
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
    return got


def test_derg_goal_play_sends_each_scenario_goal_at_its_time(ros):
    """``derg_goal --play swarm3.yaml`` publishes every agent's goal of the scenario, after
    its time t (1 s) from the start of play, and repeats it while it plays."""
    import signal

    from derg_msgs_py import goal_topic
    from derg_msgs_py.codecs import reference_from_pose
    from derg_msgs_py.qos import GOAL_SUB_QOS
    from derg_ros.config.scenario import load_scenario
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    goals = {goal_topic(a.id): a.goals[0] for a in scenario.agents}
    proc = subprocess.Popen(
        [sys.executable, '-m', 'derg_ros.nodes.derg_goal', '--play', str(SCENARIOS /
                                                                         'swarm3.yaml'),
         '--wait', '0.5'], cwd=ROOT, env=child_env(int(os.environ['ROS_DOMAIN_ID'])),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert any('playing' in s for s in read_until(proc, 'playing the schedule')), 'no play'
        played = time.monotonic()
        got = _listen(list(goals), GOAL_SUB_QOS, 20.0, origin=played,
                      until=lambda g: all(len(v) >= 2 for v in g.values()))
        for topic, goal in goals.items():
            assert len(got[topic]) >= 2, (topic, got)           # sent, then repeated
            r, _ = reference_from_pose(got[topic][0][1])
            np.testing.assert_allclose(r[:3], goal.position, atol=1e-12)
            assert r[3] == pytest.approx(goal.yaw, abs=1e-12)
            assert got[topic][0][0] >= goal.t - 0.1, (topic, got[topic][0][0])  # not early
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0, read_rest(proc)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_wand_teleop_plays_the_scenarios_wand_path_at_100_hz(ros):
    """``wand_teleop --scenario fig11.yaml`` publishes the scripted wand path on /wand/pose
    at about 100 Hz, each pose on the path at its stamp, and ends by itself after
    ``--duration``."""
    from derg_msgs_py import WAND_TOPIC
    from derg_msgs_py.codecs import reference_from_pose
    from derg_msgs_py.qos import WAND_QOS
    from derg_ros.config.scenario import load_scenario
    wand = load_scenario(SCENARIOS / 'fig11.yaml').wand
    proc = subprocess.Popen(
        [sys.executable, '-m', 'derg_ros.nodes.wand_teleop', '--scenario',
         str(SCENARIOS / 'fig11.yaml'), '--duration', '4.0'], cwd=ROOT,
        env=child_env(int(os.environ['ROS_DOMAIN_ID'])), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        read_until(proc, 'playing the schedule')
        got = _listen([WAND_TOPIC], WAND_QOS, 3.0)[WAND_TOPIC]
        assert proc.wait(timeout=20) == 0, read_rest(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    arrivals = np.array([t for t, _ in got])
    assert len(got) > 100 and np.median(np.diff(arrivals)) == pytest.approx(0.01, abs=0.004)
    poses = np.array([reference_from_pose(m)[0][:3] for _, m in got])
    assert np.linalg.norm(poses[-1] - poses[0]) > 0.1       # fig11's wand leaves at t = 2 s
    # every pose lies on the scripted path (sampled each 1 ms: within half a sample's travel)
    speed = np.max(np.linalg.norm(np.diff(wand.positions, axis=0), axis=1)
                   / np.diff(wand.times))
    path = wand.position_at(np.linspace(0.0, 5.0, 5001))
    gap = max(np.min(np.linalg.norm(path - q, axis=1)) for q in poses)
    assert gap <= 0.5e-3 * speed + 1e-9, gap


def test_a_node_says_ready_and_stopping_on_derg_status_with_its_pid():
    """Every node started by run_node says ``ready`` (and ``stopping`` on a signal) on the
    latched /derg/status with its pid: what derg_run waits on instead of its logs. A
    process that never reports is named when the wait times out; a foreign message on the
    topic is ignored."""
    import signal

    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    from derg_ros.nodes.status import StatusListener, parse_status
    domain = next_domain_id()
    listener = StatusListener(domain_id=domain)
    proc = subprocess.Popen(
        [sys.executable, '-m', 'derg_ros.nodes.sim_world', '--ros-args', '-p',
         f'scenario:={SCENARIOS / "swarm3.yaml"}'], cwd=ROOT, env=child_env(domain),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        got = listener.wait_for('ready', {'sim_world': proc.pid}, 90.0,
                                lambda: [] if proc.poll() is None else ['sim_world'])
        assert got['sim_world'].node == '/sim_world' and got['sim_world'].t > 0
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, read_rest(proc)
        end = time.monotonic() + 10.0
        while listener.get(proc.pid, 'stopping') is None and time.monotonic() < end:
            time.sleep(0.05)
        assert listener.get(proc.pid, 'stopping').detail == 'SIGINT'
        with pytest.raises(RuntimeError, match=r"\['ghost'\] did not report 'ready'"):
            listener.wait_for('ready', {'ghost': 2**22 + 1}, 0.3, lambda: [])
    finally:
        listener.close()
        if proc.poll() is None:
            proc.kill()
    assert parse_status(DiagnosticStatus(name='/x', message='ready')) is None   # no pid
    assert parse_status(DiagnosticStatus(name='/x', message='hello', values=[
        KeyValue(key='pid', value='1'), KeyValue(key='t', value='0.0')])) is None


def test_the_radio_hears_every_kth_message_and_reads_no_500hz_stream(ros):
    """The radio-rate copies: an agent sends the same bytes as its p^v on radio/pv every
    5th tick (500 Hz, radio.rate 100 Hz), sim_world its odometry on radio/odom every 5th
    step, and radio_bridge subscribes to those copies only, never to /cf{i}/pv or
    /cf{i}/odom (a 500 Hz stream costs each reader every message)."""
    from derg_msgs_py import odom_topic, radio_odom_topic, radio_pv_topic
    from derg_ros.nodes.radio_bridge import RadioBridge
    from derg_ros.nodes.sim_world import SimWorld
    node = make_agent()
    node.radio_pv_pub = Capture()
    sim = SimWorld([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml'))])
    sim.odom_pub = [Capture() for _ in sim.ids]
    sim.radio_odom_pub = [Capture() for _ in sim.ids]
    bridge = RadioBridge([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml'))])
    try:
        now = node.now_s()
        feed_odometry(node, hover_state(np.array([-3.2, 1.0, 1.0])), now)
        for k in range(20):
            node.runtime.v = np.array([-3.2, 1.0, 1.0 + 0.001 * k, 0.0])
            node.publish_tick(now + 0.002 * k)
        end = time.monotonic() + 10.0
        while len(sim.odom_pub[0].sent) < 20 and time.monotonic() < end:
            sim.tick()                                   # publishes on ticks with steps due
            time.sleep(0.002)
        assert len(node.pv_pub.sent) == 20 and len(node.radio_pv_pub.sent) == 4
        assert all(any(r == p for p in node.pv_pub.sent) for r in node.radio_pv_pub.sent)
        for full, radio in zip(sim.odom_pub, sim.radio_odom_pub):
            assert len(full.sent) >= 20 and radio.sent == full.sent[::5]
        topics = {s.topic for s in bridge.odom_in + bridge.pv_in}
        assert topics == {radio_odom_topic(i) for i in bridge.ids} | {
            radio_pv_topic(i) for i in bridge.ids}
        assert not topics & ({odom_topic(i) for i in bridge.ids} | {
            pv_topic(i) for i in bridge.ids})
    finally:
        bridge.destroy_node()
        sim.destroy_node()
        node.destroy_node()
