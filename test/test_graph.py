"""End to end through the real ROS graph (derg_run): 3 agents for 14 s, both layouts."""

import dataclasses
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
from conftest import ROOT, SCENARIOS, read_rest, read_until

pytestmark = [pytest.mark.ros, pytest.mark.integration, pytest.mark.slow]
STEAL_LIMIT = 0.1
"""Cores the hypervisor may take during a run before its timing checks are only reported."""


@pytest.mark.parametrize('layout', ['single', 'process'])
def test_three_agents_through_the_graph(tmp_path, layout, ros_domain):
    out = tmp_path / layout
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    # the one-process layout asks for SCHED_RR (granted or refused with a warning; one
    # process per agent would overload 2 cores under it and starve the radio)
    realtime = ['--realtime', '10'] if layout == 'single' else []
    proc = subprocess.run(
        [sys.executable, '-m', 'derg_ros.nodes.derg_run', str(SCENARIOS / 'swarm3.yaml'),
         '--out', str(out), '--layout', layout, '--domain-id', str(ros_domain), '--no-plots',
         *realtime], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count('derg_run: status: t ') >= 2, proc.stdout    # every 5 s
    summary = json.loads((out / 'summary.json').read_text())
    graph = json.loads((out / 'graph.json').read_text())
    assert all(code == 0 for code in graph['exit_codes'].values()), graph['exit_codes']
    if realtime:       # the 500 Hz nodes and the radio said whether they got it
        assert set(graph['realtime']) == {'sim_world', 'derg_swarm', 'radio_bridge'}, \
            graph['realtime']
    assert summary['collisions'] == 0 and summary['source'] == 'ros_graph'
    assert summary['min_pair_distance'] >= 0.16
    for agent in summary['agents']:
        assert agent['final_error'] < 0.1, agent
        assert agent['min_wall_clearance'] >= 0.0
        assert not agent['unstable']
    assert (out / 'run.mcap').stat().st_size > 0
    # The run folder is a rosbag2 bag: an independent reader (rosbags) opens it, its counts
    # are the log's, and one message of every type decodes.
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(out) as bag:
        assert bag.message_count == sum(graph['messages'].values()) > 0, graph['messages']
        decoded = {}
        for conn, _, raw in bag.messages():
            if conn.msgtype not in decoded:
                decoded[conn.msgtype] = store.deserialize_cdr(raw, conn.msgtype)
    assert set(decoded) == {'nav_msgs/msg/Odometry', 'geometry_msgs/msg/PoseStamped',
                            'std_msgs/msg/Float64MultiArray'}, set(decoded)
    assert decoded['nav_msgs/msg/Odometry'].header.frame_id == 'world'
    # Timing: the one-process layout holds the rate on 2 cores; one process per agent (6
    # Python processes) is measured by benchmarks/bench_graph.py and only checked for safety
    # here. A VM whose hypervisor took CPU time during the run (steal, from /proc/stat) does
    # not have the 2 cores; the timing checks are then reported, not asserted.
    steal = graph['machine_steal']
    if layout == 'single' and steal > STEAL_LIMIT:
        warnings.warn(f'timing not asserted: the hypervisor took {steal:.2f} cores '
                      f'during the run (rates {graph["arrival"]}, ticks {graph["ticks"]})',
                      stacklevel=1)
    elif layout == 'single':
        # The governor keeps the wall clock (late ticks are made up, derg_ros.runtime.pacing): at
        # least 90% of the 2 ms steps run, which a stalled timer or a blocked executor
        # fails. How much p^v reaches the recorder is the recorder's share of 2 cores beside
        # three SCHED_RR nodes, a speed figure (benchmarks/bench_graph.py): 160-412 Hz at
        # zero steal on 2026-12-17. It is reported against the 95% of 500 Hz; only
        # a stream that hardly flows (below 25%) fails here.
        assert graph['ticks']['derg_swarm']['step_share'] >= 0.90, graph['ticks']
        for agent in summary['agents']:
            rate = graph['arrival'][f"/cf{agent['id']}/pv"]['rate_hz']
            assert rate >= 0.25 * 500.0, (agent['id'], rate, graph['ticks'])
            if rate < 0.95 * 500.0:
                warnings.warn(f"/cf{agent['id']}/pv arrived at {rate:.0f} Hz, below 95% "
                              f"of 500 Hz (ticks {graph['ticks']})", stacklevel=1)
        # the offline simulator predicts the graph
        from derg_ros.config.scenario import load_scenario
        from derg_ros.sim.metrics import summarize
        from derg_ros.sim.simulator import simulate
        # The offline twin gets the radio delay the graph had: the median age of the
        # neighbour data as the recorder received it (DDS and scheduling latency; the
        # stale-data margins grow with it, and so does the minimum pair distance).
        scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
        age = graph['neighbour_age']['p50_ms'] * 1e-3
        assert 0.0 < age < 0.05, graph['neighbour_age']
        offline = simulate(scenario, radio=dataclasses.replace(scenario.radio, delay=age))
        graph_end = np.loadtxt(out / 'trajectory.csv', delimiter=',', skiprows=1)
        last = graph_end[graph_end[:, 0] == graph_end[:, 0].max()][:, 2:5]
        np.testing.assert_allclose(last, offline.x[-1, :, :3], atol=0.05)
        offline_min = summarize(offline, scenario)['min_pair_distance']
        # The twin has the graph's delay but not the p^v samples that sim_world missed (p^v
        # below 95% of 500 Hz: sim_world holds the last one for a tick). At full rate the two
        # agree to 2 cm; with missed samples (CI on 2026-12-16: 424 Hz, 2.05 cm) to 5 cm, the
        # tolerance of the final positions.
        full_rate = all(graph['arrival'][f"/cf{a['id']}/pv"]['rate_hz'] >= 0.95 * 500.0
                        for a in summary['agents'])
        tolerance = 0.02 if full_rate else 0.05
        assert abs(summary['min_pair_distance'] - offline_min) < tolerance, (
            age, offline_min, graph['arrival'])
        ticks = graph['ticks']
        assert set(ticks) == {'sim_world', 'derg_swarm'}
        assert ticks['sim_world']['real_time_factor'] > 0.9, ticks
        # the figures cover the scenario's window (as the CPU shares do); start-up is in
        # ticks_whole_run
        whole = graph['ticks_whole_run']
        for name, t in ticks.items():
            assert t['window'] == 'from scenario start', t
            assert 0 < t['callbacks'] < whole[name]['callbacks']


def test_the_log_opens_with_the_standard_mcap_ros2_decoder(tmp_path):
    """A recorded log decodes with mcap_ros2 (what Foxglove-style tools use), schemas and
    all; the fast codecs read the same values."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.serialization import serialize_message

    from derg_msgs_py.codecs import odometry_from_state
    from derg_msgs_py.mcap_log import McapLog

    path = tmp_path / 'x.mcap'
    x = np.array([1.0, 2, 3, 0.1, 0.2, 0.3, 0.5, 0, 0, 0, 0, 0])
    with path.open('wb') as fh:
        log = McapLog(fh)
        ch = log.channel('/cf1/odom', 'nav_msgs/msg/Odometry')
        log.write(ch, 1_000, serialize_message(odometry_from_state(x, 1.0, 'cf1')))
        log.close()
    with path.open('rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        msgs = list(reader.iter_decoded_messages())
    assert len(msgs) == 1
    decoded = msgs[0].decoded_message
    assert decoded.child_frame_id == 'cf1'
    assert decoded.pose.pose.position.y == pytest.approx(2.0)


@pytest.mark.parametrize('how,code', [('ctrl-c to the group', 130),
                                      ('sigterm to derg_run', 143)])
def test_ctrl_c_stops_the_whole_graph(tmp_path, how, code, ros_domain):
    """SIGINT to derg_run's process group (what Ctrl-C does), or SIGTERM to derg_run alone,
    stops every node cleanly and still leaves a readable log and a summary; also when the
    parent left SIGINT ignored (as a shell does for its background jobs)."""
    import signal
    out = tmp_path / 'int'
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    proc = subprocess.Popen(
        [sys.executable, '-m', 'derg_ros.nodes.derg_run', str(SCENARIOS / 'swarm3.yaml'),
         '--out', str(out), '--domain-id', str(ros_domain), '--no-plots'],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    seen = read_until(proc, 'derg_run: status: t ', timeout=150)   # once the scenario plays
    assert any('status: t ' in s for s in seen), ''.join(seen)
    if how == 'ctrl-c to the group':
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGTERM)
    text = ''.join(seen) + read_rest(proc, timeout=120)
    assert proc.returncode == code, text
    graph = json.loads((out / 'graph.json').read_text())
    unclean = {name: c for name, c in graph['exit_codes'].items() if c != 0}
    assert not unclean, (unclean, {name: (out / 'logs' / f'{name}.log').read_text(
        errors='replace')[-3000:] for name in unclean})
    assert (out / 'summary.json').exists()


def test_a_log_cut_short_is_still_read(tmp_path):
    from rclpy.serialization import serialize_message

    from derg_msgs_py.codecs import pose_from_reference
    from derg_msgs_py.mcap_log import McapLog
    from derg_msgs_py.mcap_read import read_log
    path = tmp_path / 'cut.mcap'
    with path.open('wb') as fh:
        log = McapLog(fh)
        ch = log.channel('/cf1/pv', 'geometry_msgs/msg/PoseStamped')
        for k in range(3):
            log.write(ch, 1000 * (k + 1), serialize_message(
                pose_from_reference(np.array([k, 0.0, 1.0, 0.0]), 0.0)))
        log.close()
    whole = list(read_log(path))
    data = path.read_bytes()
    path.write_bytes(data[:len(data) * 2 // 3])          # the summary and footer are gone
    cut = list(read_log(path))
    assert len(whole) == 3 and [m[2] for m in cut] == [m[2] for m in whole][:len(cut)]
    assert len(cut) == 3
    from rosbags.rosbag2 import Reader

    from derg_msgs_py.mcap_read import recover_log, write_bag_metadata
    write_bag_metadata(path)                   # no summary left: counted by reading through
    assert 'message_count: 3' in (tmp_path / 'metadata.yaml').read_text()
    assert recover_log(path) == 3              # what derg_run does: the log gets its end
    assert (tmp_path / 'cut.mcap.cut').read_bytes() == data[:len(data) * 2 // 3]
    assert [m[2] for m in read_log(path)] == [m[2] for m in whole]
    write_bag_metadata(path)
    with Reader(tmp_path) as bag:              # now a bag an independent reader opens
        assert bag.message_count == 3 and [c.topic for c in bag.connections] == ['/cf1/pv']
        assert len(list(bag.messages())) == 3
    assert recover_log(path) == 0              # a complete log is left alone


@pytest.mark.parametrize('args,needle', [
    (['--domain-id', '421'], 'outside [0, 232]'),
    (['--domain-id', '-1'], 'outside [0, 232]'),
    (['--realtime', '100'], 'outside [0, 99]'),
])
def test_derg_run_refuses_a_bad_domain_id_or_priority_before_starting_anything(
        tmp_path, capsys, args, needle):
    from derg_ros.nodes.derg_run import main
    assert main([str(SCENARIOS / 'swarm3.yaml'), '--out', str(tmp_path / 'x'), *args]) == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / 'x').exists()


def test_realtime_priority_is_applied_to_every_thread_or_refused_with_the_fix():
    """In a child process (the test runner keeps its scheduler): either every thread ends
    up under SCHED_RR at the priority, or the message says what permission is missing and
    nothing changed."""
    import subprocess
    import sys
    code = (
        'import os, threading, time\n'
        'from derg_ros.nodes.tick_thread import set_realtime_priority\n'
        't = threading.Thread(target=time.sleep, args=(2,)); t.start()\n'
        'ok, msg = set_realtime_priority(7)\n'
        'tids = [int(x) for x in os.listdir("/proc/self/task")]\n'
        'pol = {os.sched_getscheduler(x) for x in tids}\n'
        'prio = {os.sched_getparam(x).sched_priority for x in tids}\n'
        'print(ok, len(tids), pol == {os.SCHED_RR}, prio == {7}, pol == {os.SCHED_OTHER})\n'
        'print(msg)\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.splitlines()
    ok, threads, all_rr, all_prio, all_normal = out[0].split()
    assert int(threads) >= 2
    if ok == 'True':
        assert all_rr == 'True' and all_prio == 'True' and 'SCHED_RR priority 7' in out[1]
    else:
        assert all_normal == 'True' and 'CAP_SYS_NICE' in out[1]


def test_a_refused_realtime_priority_names_the_missing_permission(monkeypatch):
    import os

    from derg_ros.nodes import tick_thread

    def refuse(*_):
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(os, 'sched_setscheduler', refuse)
    applied, message = tick_thread.set_realtime_priority(10)
    assert not applied and 'CAP_SYS_NICE' in message and 'normal priority' in message


def test_a_node_killed_at_the_stop_is_an_error_of_the_run():
    from derg_ros.nodes.derg_run import unclean_stops
    codes = {'recorder': 0, 'sim_world': 0, 'derg_swarm': -9, 'radio_bridge': 1,
             'derg_goal': -15}
    causes = unclean_stops(codes, ended_early={'derg_goal': {'exit_code': -15, 'at': 1.0}})
    assert len(causes) == 2, causes
    assert causes[0].startswith('derg_swarm did not stop cleanly (exit code -9: killed')
    assert causes[1].startswith('radio_bridge did not stop cleanly (exit code 1;')
    assert unclean_stops({'recorder': 0, 'sim_world': 0}, ended_early={}) == []
    # the player has played its part: the stop signal ending it is no error, a kill is
    assert unclean_stops({'wand_teleop': -2}, ended_early={}, player='wand_teleop') == []
    assert len(unclean_stops({'wand_teleop': -9}, ended_early={}, player='wand_teleop')) == 1
