"""Chaos and attacks on the running graph (derg_run on swarm3): a node killed, a stalled
simulator, a radio that exits cleanly, and an attacker on the same domain."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, SCENARIOS, log_lines

pytestmark = [pytest.mark.ros, pytest.mark.integration, pytest.mark.slow]
R_A = 0.08
PLAYING = 'playing the schedule'
SHM_LOST_AFTER = 4.0
"""[s] A stream silent this long after a 2 s stall was lost for good, not delayed."""


def start_run(out: Path, domain: int, *args: str, duration: float = 10.0) -> subprocess.Popen:
    """derg_run on swarm3 in its own session (so the test can clean up by process group)."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.Popen(
        [sys.executable, '-m', 'derg_ros.nodes.derg_run', str(SCENARIOS / 'swarm3.yaml'),
         '--out', str(out), '--domain-id', str(domain), '--no-plots', '--duration',
         str(duration), *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True)


def wait_playing(out: Path, run: subprocess.Popen, timeout: float = 120.0) -> None:
    """Until the goal player has started (scenario time 0)."""
    end = time.monotonic() + timeout
    log = out / 'logs' / 'derg_goal.log'
    while time.monotonic() < end and run.poll() is None:
        if log.exists() and PLAYING in log.read_text(errors='replace'):
            return
        time.sleep(0.1)
    raise AssertionError(f'derg_run never played (exit {run.poll()})')


def child_pid(parent: int, *words: str) -> int:
    """PID of derg_run's child whose command line holds every word."""
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / 'stat').read_text().rsplit(')', 1)[1].split()[1])
            cmd = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == parent and all(w in cmd for w in words):
            return int(entry.name)
    raise AssertionError(f'no child of {parent} runs {words}')


def finish(run: subprocess.Popen, timeout: float = 120.0) -> tuple[int, str]:
    try:
        text, _ = run.communicate(timeout=timeout)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
    return run.returncode, text


def disturbed_run(out: Path, domain: int, disturb, *args: str,
                  duration: float = 10.0) -> tuple[int, str]:
    """derg_run with ``disturb(run)`` called once the scenario plays; (exit code, output).
    Whatever happens, nothing of the run is left behind."""
    run = start_run(out, domain, *args, duration=duration)
    try:
        wait_playing(out, run)
        disturb(run)
        return finish(run)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)


def trajectory(out: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t (T,), positions (T, N, 3)) of trajectory.csv."""
    rows = np.loadtxt(out / 'trajectory.csv', delimiter=',', skiprows=1)
    t = np.unique(rows[:, 0])
    n = len(np.unique(rows[:, 1]))
    return t, rows[:, 2:5].reshape(len(t), n, 3)


def test_an_agent_killed_mid_flight_is_reported_and_the_others_keep_clear(tmp_path, ros_domain):
    out = tmp_path / 'kill'

    def kill(run):
        # once agent 2 itself has said ready (the player may start before derg_run has
        # heard it on /derg/status, and a node killed before that "failed to start")
        log, end = out / 'logs' / 'derg_agent_2.log', time.monotonic() + 60.0
        while time.monotonic() < end and not (
                log.exists() and 'ready: spinning' in log.read_text(errors='replace')):
            time.sleep(0.1)
        time.sleep(2.5)                                  # mid-swap
        os.kill(child_pid(run.pid, 'derg_ros.nodes.derg_agent', 'id:=2'), signal.SIGKILL)

    code, text = disturbed_run(out, ros_domain, kill, '--layout', 'process')
    assert code == 1, text
    assert 'derg_agent_2 ended early, exit code -9' in text, text
    summary = json.loads((out / 'summary.json').read_text())
    graph = json.loads((out / 'graph.json').read_text())
    assert summary['incomplete'] and graph['incomplete']
    assert any('derg_agent_2 ended early (exit code -9' in c
               for c in summary['incomplete_causes']), summary['incomplete_causes']
    assert graph['ended_early']['derg_agent_2']['exit_code'] == -9
    _, p = trajectory(out)
    for other in (0, 2):                                 # agents 1 and 3 against 2's drone
        gap = np.linalg.norm(p[:, other, :2] - p[:, 1, :2], axis=-1)
        assert gap.min() >= 2 * R_A, (other, gap.min())


def received(out: Path, topic: str) -> tuple[np.ndarray, list[bytes]]:
    """Receive times [s] and payloads of one topic in run.mcap."""
    from derg_msgs_py.mcap_read import read_log
    t, data = [], []
    for name, _, log_time, payload in read_log(str(out / 'run.mcap')):
        if name == topic:
            t.append(log_time * 1e-9)
            data.append(payload)
    return np.array(t), data


def delivery_lost(out: Path, summary: dict) -> str:
    """What says a stream stayed lost after a 2 s stall ('' if none): sim_world named an
    agent's p^v silent for over :data:`SHM_LOST_AFTER`, or an agent held for its odometry
    that long."""
    silent = [float(t) for t in re.findall(r'no p\^v taken for (\d+\.\d) s', log_lines(
        out, nodes=['sim_world'], match='no p^v taken for', last=1000))]
    if silent and max(silent) > SHM_LOST_AFTER:
        return f'sim_world took no p^v for {max(silent):.1f} s (it said so)'
    held = [h for h in summary['holds_over_1s'] if h['reason'] == 'stale or missing odometry'
            and h['duration'] > SHM_LOST_AFTER]
    return (f"agents {[h['agent'] for h in held]} held for missing odometry for "
            f"{max(h['duration'] for h in held):.1f} s" if held else '')


def test_a_stalled_sim_world_makes_every_agent_hold_then_resume(tmp_path, ros_domain):
    """SIGSTOP on sim_world for 2 s. Every agent holds p^v while its odometry is missing,
    resumes and arrives; the stall is an error of the run (a node that did not tick for
    over a second), named in summary.json and graph.json, and derg_run exits 1. How the
    hold shows depends on Fast DDS: under
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps always adds its shared-memory
    transport, and a publisher to a stopped local reader can block in publish (on the
    port's interprocess mutex, or for the 1 s port health check): then derg_swarm's tick
    itself stalls (no p^v is published, which holds the drones as surely) and the
    diagnostics show a shorter hold or none. Either way the stall is reported: the
    agent's holds in its diagnostics during the stall (any longer than 0.1 s, not only
    summary.json's holds over 1 s) plus the tick's longest block last over 1.5 s."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    from derg_msgs_py import diagnostics_topic, odom_topic, pv_topic
    from derg_msgs_py.codecs import DIAGNOSTIC_FIELDS
    from derg_msgs_py.fixed_layout import pose_codec
    from derg_msgs_py.stream_codecs import decode_reference
    from derg_ros.tools.log_figures import long_holds

    out = tmp_path / 'stop'

    def stall(run):
        time.sleep(3.0)
        sim = child_pid(run.pid, 'derg_ros.nodes.sim_world')
        os.kill(sim, signal.SIGSTOP)
        time.sleep(2.0)
        os.kill(sim, signal.SIGCONT)

    # 20 s: 6 s past swarm3's own 14; the agents arrive 7-8 s in here, so a loaded CI
    # machine's holds still leave them time
    code, text = disturbed_run(out, ros_domain, stall, duration=20.0)
    assert code == 1, text                                   # a frozen node is an error
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['duration'] == 20.0                       # the run's window, not the file's
    graph = json.loads((out / 'graph.json').read_text())
    assert summary['incomplete'] and 'sim_world' in summary['tick_gaps'], summary['tick_gaps']
    assert any(c.startswith('sim_world did not tick for') for c in summary['incomplete_causes'])
    assert 1.5 < summary['tick_gaps']['sim_world'][0]['duration'] < 3.0
    lost = delivery_lost(out, summary)
    if lost:
        # Fast DDS's shared-memory delivery between a process stopped while its peers kept
        # sending and those peers can fail for good (eProsima/Fast-DDS issues 5053, 5469;
        # docs/plausibility.md): no p^v reaches sim_world again, or no odometry derg_swarm.
        # Safe (the vehicles fly the last p^v, the agents hold) and named, but the run
        # cannot resume.
        assert summary['collisions'] == 0
        pytest.xfail(f'Fast DDS shared memory lost a stream after the SIGSTOP: {lost}')
    blocked_ms = graph['ticks']['derg_swarm']['period_max_ms']
    codec = pose_codec()
    for agent in (1, 2, 3):
        t_odom, _ = received(out, odom_topic(agent))
        gaps = np.diff(t_odom)
        k = int(np.argmax(gaps))
        assert 1.8 < gaps[k] < 3.0, gaps[k]                  # the stall, seen by the recorder
        start, end = t_odom[k], t_odom[k + 1]
        t_pv, payloads = received(out, pv_topic(agent))
        during = [decode_reference(d, codec)[0] for t, d in zip(t_pv, payloads)
                  if start + 0.2 < t < end]
        if during:                                           # whatever was published: held
            assert np.ptp(np.array(during), axis=0).max() < 1e-9, agent
        t_diag, diag = received(out, diagnostics_topic(agent))
        codes = np.array([deserialize_message(d, Float64MultiArray).data[
            DIAGNOSTIC_FIELDS.index('hold')] for d in diag])
        during_stall = [h for h in long_holds([(t_diag, codes)], [agent], longer_than=0.1)
                        if start - 0.5 < h['start'] < end]
        hold = max(during_stall, key=lambda h: h['duration'], default=None)
        if hold is not None:
            assert hold['reason'] == 'stale or missing odometry', hold
            assert hold['duration'] < 3.0 and not hold['until_end'], hold
        held = (hold['duration'] if hold else 0.0) + blocked_ms * 1e-3
        assert held > 1.5, (agent, hold, blocked_ms)         # the stall is reported
    assert summary['collisions'] == 0
    arrived = {a['id']: (round(a['final_error'], 3), a['reach_times']) for a in summary['agents']}
    assert all(error < 0.1 for error, _ in arrived.values()), (      # resumed and arrived
        arrived, summary['holds_over_1s'], summary['stale_rows'], summary['duration'],
        log_lines(out, nodes=['sim_world', 'derg_swarm'], match='WARN'))


def test_a_killed_derg_run_leaves_no_node_running_and_a_readable_log(tmp_path, ros_domain):
    """kill -9 of derg_run itself: its nodes get SIGTERM from the kernel (PR_SET_PDEATHSIG)
    and stop as on a Ctrl-C, none runs on as an orphan, and the recorder closes its log."""
    from derg_msgs_py.mcap_read import log_is_complete
    out = tmp_path / 'orphans'
    run = start_run(out, ros_domain, duration=30.0)
    pids: dict[str, int] = {}

    def running(pid: int) -> bool:              # still this run's node, and not a zombie
        try:
            stat = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
            return stat != 'Z' and b'derg_ros.nodes' in Path(f'/proc/{pid}/cmdline').read_bytes()
        except OSError:
            return False

    try:
        wait_playing(out, run)
        names = ('sim_world', 'radio_bridge', 'derg_swarm', 'recorder', 'derg_goal')
        pids = {name: child_pid(run.pid, f'derg_ros.nodes.{name}') for name in names}
        os.kill(run.pid, signal.SIGKILL)
        run.wait(timeout=10)
        end = time.monotonic() + 20.0
        while time.monotonic() < end and any(running(p) for p in pids.values()):
            time.sleep(0.2)
        assert not [n for n, p in pids.items() if running(p)]
        assert log_is_complete(out / 'run.mcap')
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
        for pid in pids.values():                  # never an orphan left behind
            if running(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_radio_bridge_that_exits_cleanly_is_reported(tmp_path, ros_domain):
    out = tmp_path / 'term'

    def terminate(run):
        time.sleep(2.0)
        os.kill(child_pid(run.pid, 'derg_ros.nodes.radio_bridge'), signal.SIGTERM)

    code, text = disturbed_run(out, ros_domain, terminate, duration=8.0)
    assert code == 1, text
    assert 'radio_bridge ended early, exit code 0' in text, text
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['incomplete']
    assert any(c.startswith('radio_bridge ended early (exit code 0')
               for c in summary['incomplete_causes'])
    # the agents hold on their silent neighbours until the end, and the summary says so
    assert {h['agent'] for h in summary['holds_over_1s'] if h['until_end']} == {1, 2, 3}
    assert summary['collisions'] == 0


ATTACKER = r"""
import math, sys, time
import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray
from derg_msgs_py.codecs import neighbours_message, odometry_from_state, pose_from_reference
from derg_msgs_py.qos import GOAL_PUB_QOS, STATE_QOS
from derg_ros.core.model import hover_state

rclpy.init()
node = rclpy.create_node('attacker')
pub = lambda t, topic, qos=STATE_QOS: node.create_publisher(t, topic, qos)
nb1, pv1, odom2 = (pub(Float64MultiArray, '/cf1/neighbours'), pub(PoseStamped, '/cf1/pv'),
                   pub(Odometry, '/cf2/odom'))
goal3, motors = pub(PoseStamped, '/cf3/goal', GOAL_PUB_QOS), pub(Float64MultiArray,
                                                                  '/sim_world/motors')
diag1 = pub(Float64MultiArray, '/cf1/derg_diagnostics')
now = lambda: node.get_clock().now().nanoseconds * 1e-9
time.sleep(1.5)                                          # discovery
end = time.monotonic() + float(sys.argv[1])
sent = 0
# The state topics keep the last sample only, so packets sent back to back would overwrite
# each other in a busy reader's queue: each iteration sends one kind of each stream, in turn.
# The far row alternates sides (200 m apart): a first one that finds neighbour 2's slot
# stale (a busy reader, the 10,000-row packet) is taken as a reappearance, and the next is
# then the implausible jump, whichever got in first.
while time.monotonic() < end:
    t = now()
    if sent % 50 == 0:
        nb1.publish(neighbours_message(np.arange(10_000) % 3 + 1.0, np.full(10_000, t),
                                       np.zeros((10_000, 3))))           # 10,000 rows
    else:
        nb1.publish([
            neighbours_message(np.array([2.0]), np.array([t + 1000.0]),
                               np.array([[60.0, 0.0, 1.0]])),            # future, far
            neighbours_message(np.array([2.0]), np.array([t]),         # 100 m, each side
                               np.array([[100.0 * (-1) ** (sent // 3), 0.0, 1.0]])),
            neighbours_message(np.array([50.0, 1e300]), np.array([t, t]),
                               np.zeros((2, 3))),                        # unknown ids
        ][sent % 3])
    pv1.publish(pose_from_reference(np.array([9.0, -0.9, 1.0, 0.0]), t))  # beyond a wall
    if sent % 3 == 0:
        odom2.publish(odometry_from_state(hover_state(np.array([np.nan, 0.0, 1.0])), t,
                                          'cf2'))                        # not finite
    elif sent % 3 == 1:
        zero = odometry_from_state(hover_state(np.array([0.0, 0.0, 1.0])), t, 'cf2')
        zero.pose.pose.orientation.w = 0.0                               # zero quaternion
        odom2.publish(zero)
    else:
        odom2.publish(odometry_from_state(hover_state(np.array([0.0, 0.0, 1.0])),
                                          t + 9999.0, 'cf2'))            # ahead
    motors.publish(Float64MultiArray(data=[1.0, 2.0, 3.0]))
    diag1.publish(Float64MultiArray(data=[0.0]))
    if sent % 100 == 0:                                  # stamp 0, as ros2 topic pub sends
        goal3.publish(pose_from_reference(np.array([-2.0, -0.9, 1.0, 0.0]), 0.0))
    sent += 1
    time.sleep(0.002)
print('attacker sent', sent, flush=True)
node.destroy_node()
rclpy.shutdown()
"""


def test_an_attacker_on_the_domain_causes_no_collision_and_no_lost_summary(tmp_path, ros_domain):
    out = tmp_path / 'attack'
    attacker = []

    def attack(_run):
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                   ROS_DOMAIN_ID=str(ros_domain))
        try:
            attacker.append(subprocess.run([sys.executable, '-c', ATTACKER, '4.0'], cwd=ROOT,
                                           env=env, capture_output=True, text=True,
                                           timeout=60))
        except subprocess.TimeoutExpired as exc:
            raise AssertionError(f'the attacker hung: {exc.output}') from None

    code, text = disturbed_run(out, ros_domain, attack, duration=14.0)
    assert attacker[0].returncode == 0, attacker[0].stdout + attacker[0].stderr
    assert code == 0, text
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['collisions'] == 0 and summary['min_pair_distance'] > 2 * R_A
    assert not any(a['unstable'] for a in summary['agents']), summary['agents']
    for agent in summary['agents']:
        assert agent['min_wall_clearance'] >= 0.0
        assert agent['final_error'] < 0.1, agent        # all three still arrive
    assert summary['skipped_total'] > 0, summary
    skipped = summary['skipped_messages']
    assert any(k.startswith('/cf2/odom') for k in skipped), skipped
    assert any(k.startswith('/sim_world/motors') for k in skipped), skipped
    sim_log = (out / 'logs' / 'sim_world.log').read_text()
    assert 'cf1 p^v refused' in sim_log
    swarm_log = (out / 'logs' / 'derg_swarm.log').read_text()
    for cause in ('ahead of this clock', 'from its last one', 'rows refused',
                  'neighbour ids [1e+300]', 'quaternion', 'odometry is not a finite'):
        assert cause in swarm_log, cause
    assert swarm_log.count('\n') < 400, 'warnings are not rate-limited'


HUNG_NODE = """
import signal, time
from derg_ros.nodes.lifecycle import init_ros
init_ros([])                         # what every node does at start
for sig in (signal.SIGINT, signal.SIGTERM):
    signal.signal(sig, signal.SIG_IGN)
print('ready', flush=True)
def stuck_in_teardown():
    while True:
        time.sleep(0.05)
stuck_in_teardown()
"""


def test_a_node_that_will_not_stop_leaves_its_stacks_in_its_log(tmp_path, ros_env):
    """derg_run stops a node that takes neither SIGINT nor SIGTERM with SIGKILL, but first
    has it print every thread's stack into its log (faulthandler on SIGUSR1, set up by
    ``init_ros``), so a hung teardown in CI says where it hung."""
    from derg_ros.nodes.derg_run import Graph
    graph = Graph(tmp_path, ros_env)
    graph.start('stuck', [sys.executable, '-c', HUNG_NODE])
    end = time.monotonic() + 60                       # its first line: it is stuck now
    while 'ready' not in (tmp_path / 'stuck.log').read_text() and time.monotonic() < end:
        time.sleep(0.05)
    t0 = time.monotonic()
    codes = graph.stop(grace=1.0)
    assert codes == {'stuck': -signal.SIGKILL}
    assert time.monotonic() - t0 < 10
    log = (tmp_path / 'stuck.log').read_text()
    assert 'in stuck_in_teardown' in log and 'Current thread' in log, log


def test_a_restarted_sim_world_flies_every_vehicle_from_where_it_is(tmp_path, ros_domain):
    """kill -9 of sim_world mid-swap, and a new one for the same scenario 2 s later: it
    spawns the vehicles at their starts, far from their p^v. No vehicle is flown at a p^v
    it is far from: sim_world holds them, every agent re-anchors at its vehicle, and the
    swarm flies on without an instability or a collision."""
    out = tmp_path / 'restart'
    started = {}

    def restart(run):
        time.sleep(4.5)                      # mid-swap: the goals play 1 s in
        os.kill(child_pid(run.pid, 'derg_ros.nodes.sim_world'), signal.SIGKILL)
        time.sleep(2.0)
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                   ROS_DOMAIN_ID=str(ros_domain))
        log = open(out / 'logs' / 'sim_world_again.log', 'w')  # noqa: SIM115
        started['log'] = log
        started['proc'] = subprocess.Popen(
            [sys.executable, '-m', 'derg_ros.nodes.sim_world', '--ros-args', '-p',
             f'scenario:={SCENARIOS / "swarm3.yaml"}'], cwd=ROOT, env=env, stdout=log,
            stderr=subprocess.STDOUT, start_new_session=True)

    try:
        code, text = disturbed_run(out, ros_domain, restart, duration=24.0)
    finally:
        proc = started.get('proc')
        if proc is not None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            started['log'].close()
    assert code == 1 and 'sim_world ended early, exit code -9' in text, text
    swarm_log = (out / 'logs' / 'derg_swarm.log').read_text(errors='replace')
    for agent in (1, 2, 3):
        assert f'agent {agent}: state' in swarm_log and 're-anchored' in swarm_log, swarm_log
    summary = json.loads((out / 'summary.json').read_text())
    assert not any(a['unstable'] for a in summary['agents']), summary['agents']
    assert summary['flight']['windows'] and not summary['flight']['collision'], summary['flight']
    assert max(a['u_max'] for a in summary['agents']) <= 3.5, summary['agents']
    t, p = trajectory(out)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=-1) / np.diff(t)[:, None]
    # the restart itself teleports the vehicles across the one gap it leaves in the
    # odometry (a vehicle's state of the killed sim_world is never carried over it: the
    # summary's stale rows); every other step is a vehicle's motion
    assert int(np.sum(np.diff(t) > 1.0)) == 1, t                 # the restart's, only
    assert np.nanmax(speed[np.diff(t) < 0.05]) < 5.0             # nothing flew away
