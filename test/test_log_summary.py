"""The graph's log is read defensively (issue 11, findings 6 and 7): what anyone on the
domain published on the recorded topics is skipped and counted, never fatal."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENARIOS
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray

from derg_msgs_py import (
    MOTORS_TOPIC,
    WAND_TOPIC,
    body_frame,
    diagnostics_topic,
    goal_topic,
    odom_topic,
    pv_topic,
)
from derg_msgs_py.codecs import (
    DIAGNOSTIC_FIELDS,
    diagnostics_message,
    motors_message,
    odometry_from_state,
    pose_from_reference,
)
from derg_msgs_py.mcap_log import McapLog
from derg_ros.config.scenario import load_scenario
from derg_ros.core.model import hover_state

pytestmark = [pytest.mark.ros, pytest.mark.unit]
T0 = 1000.0
"""ROS time [s] of the log's scenario time 0."""
TYPES = {Odometry: 'nav_msgs/msg/Odometry', PoseStamped: 'geometry_msgs/msg/PoseStamped',
         Float64MultiArray: 'std_msgs/msg/Float64MultiArray'}


class Log:
    """A graph log written by hand: what sim_world, the agents and the player publish."""

    def __init__(self, path):
        self.stream = open(path, 'wb')  # noqa: SIM115
        self.log = McapLog(self.stream)

    def put(self, topic, msg, received: float) -> None:
        data = msg if isinstance(msg, bytes) else serialize_message(msg)
        kind = Float64MultiArray if isinstance(msg, bytes) else type(msg)
        self.log.write(self.log.channel(topic, TYPES[kind]), int(received * 1e9), data)

    def close(self) -> None:
        self.log.close()
        self.stream.close()


def hovering_log(path, scenario, seconds=2.0, attack=None):
    """Every agent hovering at its start for ``seconds`` at 100 Hz, with its p^v, motors and
    diagnostics; ``attack(log, t)`` adds what an attacker published."""
    log = Log(path)
    starts = scenario.initial_references()
    ids = [a.id for a in scenario.agents]
    hover_u = scenario.vehicle.hover_voltage
    for k in range(int(seconds * 100)):
        t = T0 + 0.01 * k
        for i, agent in enumerate(ids):
            x = hover_state(starts[i, :3])
            log.put(odom_topic(agent), odometry_from_state(x, t, body_frame(agent)), t + 1e-4)
            log.put(pv_topic(agent), pose_from_reference(starts[i], t), t + 1e-4)
            log.put(diagnostics_topic(agent), diagnostics_message(
                {'delta': 1.0, 'hold': 0.0}), t + 1e-4)
        log.put(MOTORS_TOPIC, motors_message(np.full((len(ids), 4), hover_u)), t + 1e-4)
        if attack is not None:
            attack(log, t)
    log.close()


def test_malformed_messages_in_the_log_are_skipped_and_counted(tmp_path):
    from derg_ros.sim.metrics import summarize
    from derg_ros.tools.log_summary import result_from_log
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    path = tmp_path / 'run.mcap'

    def attack(log, t):
        if abs(t - T0 - 0.5) > 1e-6:
            return
        bad = odometry_from_state(hover_state(np.array([0.0, 0.0, 1.0])), t, body_frame(1))
        bad.pose.pose.orientation.w = 0.0                  # zero quaternion
        log.put(odom_topic(1), bad, t)
        other = odometry_from_state(hover_state(np.array([0.0, 0.0, 1.0])), t, body_frame(1))
        other.header.frame_id = 'map'
        log.put(odom_topic(1), other, t)
        nan = odometry_from_state(hover_state(np.array([np.nan, 0.0, 1.0])), t,
                                  body_frame(2))
        log.put(odom_topic(2), nan, t)                     # must not mark agent 2 unstable
        future = odometry_from_state(hover_state(np.array([0.0, 0.0, 1.0])), t + 9999.0,
                                     body_frame(3))
        log.put(odom_topic(3), future, t)
        log.put(MOTORS_TOPIC, motors_message(np.zeros((2, 4))), t)      # wrong length
        log.put(diagnostics_topic(1), Float64MultiArray(data=[1.0, 2.0]), t)
        log.put(goal_topic(1), pose_from_reference(np.array([2.0, -0.9, 1.0, 0.0]), 0.0),
                t)                                          # stamp 0: ros2 topic pub
        log.put(pv_topic(2), b'\x00\x01garbage', t)
        log.put(diagnostics_topic(2), b'\x00\x01garbage', t)

    hovering_log(path, scenario, attack=attack)
    result, counts, report = result_from_log(str(path), scenario, t0=T0)
    skipped = report['skipped']
    assert skipped['/cf1/odom: not decodable (frame, quaternion or layout)'] == 2
    assert skipped['/cf2/odom: not finite'] == 1
    assert skipped['/cf3/odom: stamp far from its receive time'] == 1
    assert skipped[f'{MOTORS_TOPIC}: 8 values, expected 12'] == 1
    assert skipped[f'/cf1/derg_diagnostics: 2 values, expected {len(DIAGNOSTIC_FIELDS)}'] == 1
    assert skipped['/cf1/goal: restamped with its receive time'] == 1
    assert skipped['/cf2/pv: not decodable (frame, position or quaternion)'] == 1
    assert skipped['/cf2/derg_diagnostics: not decodable'] == 1
    assert report['skipped_total'] == sum(skipped.values())
    assert not result.unstable.any()
    assert np.isfinite(result.x).all()
    np.testing.assert_allclose(result.r[-1, 0, :3], [2.0, -0.9, 1.0])   # the goal at 0.5 s
    summary = summarize(result, scenario)
    assert summary['collisions'] == 0


def test_a_teleop_log_is_summarised(tmp_path):
    """fig11 never got a summary: the wand's (K, 4) poses went into the formation as is."""
    from derg_ros.tools.log_summary import result_from_log
    scenario = load_scenario(SCENARIOS / 'fig11.yaml')
    path = tmp_path / 'run.mcap'

    def wand(log, t):
        log.put(WAND_TOPIC, pose_from_reference(np.array([1.0, 0.0, 1.5, 0.0]), t), t)

    hovering_log(path, scenario, seconds=1.0, attack=wand)
    result, _, report = result_from_log(str(path), scenario)
    offsets = np.array([a.offset for a in scenario.agents])
    np.testing.assert_allclose(result.r[-1, :, :3], [1.0, 0.0, 1.5] + offsets)
    assert report['skipped'] == {}


def test_long_holds_are_listed():
    from derg_ros.tools.log_figures import long_holds
    t = np.arange(0.0, 5.0, 0.02)
    codes = np.zeros((len(t), 2))
    codes[(t >= 1.0) & (t < 3.0), 0] = 1             # 2 s of stale odometry
    codes[(t >= 1.0) & (t < 1.5), 1] = 2             # 0.5 s: not listed
    codes[t >= 4.0, 1] = 5                           # to the end, 1 s: not over 1 s
    holds = long_holds([(t, codes[:, 0]), (t, codes[:, 1])], [7, 8])
    assert len(holds) == 1
    assert holds[0]['agent'] == 7 and holds[0]['reason'] == 'stale or missing odometry'
    assert holds[0]['duration'] == pytest.approx(2.0, abs=0.021)
    assert not holds[0]['until_end']


def test_a_log_without_any_odometry_says_so(tmp_path):
    from derg_ros.tools.log_summary import result_from_log
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    path = tmp_path / 'run.mcap'
    log = Log(path)
    log.put(pv_topic(1), pose_from_reference(np.zeros(4), T0), T0)
    log.close()
    with pytest.raises(ValueError, match='no odometry of any agent'):
        result_from_log(str(path), scenario)


def test_a_log_whose_odometry_lies_outside_the_window_says_so(tmp_path):
    """A run whose every odometry stamp lies before the player started (an overloaded
    graph) is refused with a message, not an IndexError in the metrics."""
    from derg_ros.tools.log_summary import result_from_log
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    path = tmp_path / 'run.mcap'
    hovering_log(path, scenario, seconds=0.5)
    with pytest.raises(ValueError, match='no odometry stamped within the scenario window'):
        result_from_log(str(path), scenario, t0=T0 + 100.0)


def test_the_pair_distance_compares_states_of_one_stamp(tmp_path):
    """A starved recorder: agent 1 flies 1 m ahead of agent 2 in a line at 1 m/s, but its
    odometry is missing for 0.6 s. Holding its last state would let agent 2 close in on a
    position agent 1 had left (0.4 m); the states of one stamp are never closer than 1 m."""
    from derg_ros.sim.metrics import summarize
    from derg_ros.tools.log_summary import result_from_log
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    path = tmp_path / 'run.mcap'
    log = Log(path)
    for k in range(200):
        t = T0 + 0.01 * k
        for agent, x0 in ((1, -1.0), (2, -2.0), (3, -2.0)):
            p = np.array([x0 + 0.01 * k, -0.9 if agent < 3 else 1.0, 1.0])
            if agent == 1 and 50 <= k < 110:
                continue                                   # dropped by the recorder
            state = hover_state(p)
            state[6] = 1.0                                 # 1 m/s along x
            log.put(odom_topic(agent), odometry_from_state(state, t, body_frame(agent)),
                    t + 1e-4)
    log.close()
    result, _, _ = result_from_log(str(path), scenario, t0=T0)
    assert result.pair_distance.min() == pytest.approx(1.0, abs=1e-9)
    assert summarize(result, scenario)['min_pair_distance'] == pytest.approx(1.0, abs=1e-9)


def test_the_flight_minima_come_from_sim_worlds_windows(tmp_path):
    """sim_world's /sim_world/clearance windows give the run's minima and their verdicts,
    whatever the recorder missed of the odometry; a malformed window is skipped."""
    from derg_msgs_py import CLEARANCE_TOPIC
    from derg_msgs_py.codecs import clearance_message
    from derg_ros.tools.log_summary import result_from_log
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    radius = scenario.vehicle.radius

    def windows(pair_low):
        def attack(log, t):
            k = round((t - T0) / 0.01)
            if k % 2 == 0:
                pair = pair_low if k == 100 else 1.5
                log.put(CLEARANCE_TOPIC, clearance_message([t - T0, pair, np.inf, 0.3 - k * 1e-3]),
                        t)
            if k == 7:
                log.put(CLEARANCE_TOPIC, Float64MultiArray(data=[1.0, 2.0]), t)
        return attack

    path = tmp_path / 'safe.mcap'
    hovering_log(path, scenario, attack=windows(0.7))
    _, _, report = result_from_log(str(path), scenario, t0=T0)
    flight = report['flight']
    assert flight['windows'] == 100
    assert flight['min_pair_distance'] == pytest.approx(0.7)
    assert flight['min_obstacle_clearance'] is None           # swarm3 has no obstacle
    assert flight['min_wall_clearance'] == pytest.approx(0.3 - 0.198)
    assert not flight['collision'] and not flight['wall_violation']
    assert report['skipped'][f'{CLEARANCE_TOPIC}: 2 values, expected 4'] == 1
    path = tmp_path / 'hit.mcap'
    hovering_log(path, scenario, attack=windows(2 * radius - 0.01))
    assert result_from_log(str(path), scenario, t0=T0)[2]['flight']['collision']


def test_a_log_without_clearance_windows_says_the_flight_is_unknown(tmp_path):
    from derg_ros.tools.log_summary import result_from_log
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    path = tmp_path / 'run.mcap'
    hovering_log(path, scenario, seconds=0.5)
    assert result_from_log(str(path), scenario, t0=T0)[2]['flight'] == {'windows': 0}


def test_spoofed_odometry_is_counted_and_the_verdicts_come_from_the_flight(tmp_path):
    """One odometry 100 m off and one at x = 1e300 (the probe's two spoofs) used to write
    collisions into summary.json: they are skipped and counted per topic, and the
    collision count and minima are sim_world's."""
    from derg_msgs_py import CLEARANCE_TOPIC
    from derg_msgs_py.codecs import clearance_message
    from derg_ros.sim.metrics import summarize
    from derg_ros.tools.log_figures import verdicts_from_flight
    from derg_ros.tools.log_summary import result_from_log
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    starts = scenario.initial_references()

    def attack(log, t):
        k = round((t - T0) / 0.01)
        if k % 2 == 0:
            log.put(CLEARANCE_TOPIC, clearance_message([t - T0, 1.5, np.inf, 0.3]), t)
        if k == 50:
            jump = hover_state(starts[0, :3] + [100.0, 0.0, 0.0])
            log.put(odom_topic(1), odometry_from_state(jump, t + 5e-3, body_frame(1)),
                    t + 5e-3)
        if k == 70:
            absurd = hover_state(np.array([1e300, 0.0, 1.0]))
            log.put(odom_topic(2), odometry_from_state(absurd, t + 5e-3, body_frame(2)),
                    t + 5e-3)
        if 120 <= k < 140:                        # a second source, 3 m away, for 0.2 s
            other = hover_state(starts[2, :3] + [0.0, 3.0, 0.0])
            log.put(odom_topic(3), odometry_from_state(other, t + 5e-3, body_frame(3)),
                    t + 5e-3)

    path = tmp_path / 'spoofed.mcap'
    hovering_log(path, scenario, attack=attack)
    result, _, report = result_from_log(str(path), scenario, t0=T0)
    skipped = report['skipped']
    assert skipped['/cf1/odom: spoofed (leaves the one track sim_world flew)'] == 1
    assert skipped['/cf2/odom: absurd (|x| > 1e+06 m)'] == 1
    assert skipped['/cf3/odom: spoofed (leaves the one track sim_world flew)'] == 20
    assert np.abs(result.x[..., 0:3] - starts[None, :, :3]).max() < 1e-9
    summary = verdicts_from_flight(summarize(result, scenario), report['flight'])
    assert summary['collisions'] == 0 and summary['collisions_recorded'] == 0
    assert summary['min_wall_clearance'] == pytest.approx(0.3)
    assert summary['collisions_source'].startswith('sim_world')


def test_the_collision_count_is_sim_worlds_even_when_the_odometry_says_otherwise(tmp_path):
    from derg_msgs_py import CLEARANCE_TOPIC
    from derg_msgs_py.codecs import clearance_message
    from derg_ros.sim.metrics import summarize
    from derg_ros.tools.log_figures import verdicts_from_flight
    from derg_ros.tools.log_summary import result_from_log
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    radius = scenario.vehicle.radius

    def attack(log, t):
        k = round((t - T0) / 0.01)
        if k % 2 == 0:
            pair = 2 * radius - 0.02 if k in (40, 42, 44) else 1.5
            log.put(CLEARANCE_TOPIC, clearance_message([t - T0, pair, np.inf, 0.3]), t)

    path = tmp_path / 'hit.mcap'
    hovering_log(path, scenario, attack=attack)
    result, _, report = result_from_log(str(path), scenario, t0=T0)
    recorded = summarize(result, scenario)
    assert recorded['collisions'] == 0                   # the hovering odometry: none
    summary = verdicts_from_flight(recorded, report['flight'])
    assert summary['collisions'] == 3 and report['flight']['collision_windows'] == 3
    assert summary['min_pair_distance'] == pytest.approx(2 * radius - 0.02)
    assert verdicts_from_flight(recorded, {'windows': 0})['collisions_source'] == \
        'recorded odometry'


def test_the_batches_hold_every_message_in_write_order_and_a_cut_log_up_to_its_cut(tmp_path):
    from derg_msgs_py.mcap_read import read_log, read_log_batches

    def by_topic(messages):
        out = {}
        for topic, _, log_time, data in messages:
            out.setdefault(topic, []).append((log_time, data))
        return out

    def batched(path):
        out = {}
        for batch in read_log_batches(path):
            for topic, (log_times, datas) in batch.items():
                out.setdefault(topic, []).extend(zip(log_times, datas))
        return out

    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    path = tmp_path / 'run.mcap'
    hovering_log(path, scenario, seconds=30.0)             # several chunks
    whole = by_topic(read_log(path))
    assert batched(path) == whole
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(path.read_bytes()[:path.stat().st_size // 2])   # a killed writer
    got = batched(cut)
    assert 0 < sum(map(len, got.values())) < sum(map(len, whole.values()))
    assert all(messages == whole[topic][:len(messages)] for topic, messages in got.items())


def test_a_long_run_is_summarised_on_a_bounded_time_base(tmp_path, monkeypatch):
    """A run of more agent-instants than SUMMARY_AGENT_SAMPLES is kept on a coarser base:
    the same verdicts, about that many instants, states that are recorded ones."""
    from derg_ros.tools import log_summary
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    path = tmp_path / 'run.mcap'
    hovering_log(path, scenario, seconds=3.0)
    full, _, full_report = log_summary.result_from_log(str(path), scenario, t0=T0)
    assert full_report['period'] == 0.0
    monkeypatch.setattr(log_summary, 'SUMMARY_AGENT_SAMPLES', 300)
    thin, counts, report = log_summary.result_from_log(str(path), scenario, t0=T0)
    assert report['period'] == pytest.approx(scenario.duration * 3 / 300)
    assert len(thin.t) <= 300 / 3 * 3.0 / scenario.duration + 2 < len(full.t)
    assert set(np.round(thin.t, 9)) <= set(np.round(full.t, 9))      # recorded instants
    assert report['arrival'] == full_report['arrival']              # every message counted
    assert report['arrival'][odom_topic(1)]['messages'] == counts[odom_topic(1)] == 300


def test_the_arrival_figures_are_those_of_every_gap_within_a_bin(tmp_path):
    from derg_ros.tools.log_buffers import Gaps
    rng = np.random.default_rng(3)
    times = np.cumsum(rng.exponential(0.002, 20000))
    gaps = Gaps()
    ns = (times * 1e9).astype(np.int64)
    for a in range(0, len(ns), 4096):
        gaps.add_arrivals(ns[a:a + 4096])
    exact = np.diff(ns) * 1e-9
    figures = gaps.figures()
    assert figures['messages'] == len(times)
    assert figures['gap_max_ms'] == pytest.approx(exact.max() * 1e3)
    for q, key in ((0.5, 'gap_p50_ms'), (0.99, 'gap_p99_ms')):
        assert figures[key] == pytest.approx(np.quantile(exact, q) * 1e3, rel=0.015)


def test_a_state_older_than_its_max_age_is_not_carried_over_a_gap(tmp_path):
    """A restarted sim_world: the odometry stops for 2 s, and after it agent 1's state
    comes one stamp before agent 2's. Its last state of the killed sim_world (2 m away)
    is not held into that row: the row is left out and counted, and no step of the
    trajectory after the gap moves a vehicle faster than it flew."""
    from derg_ros.tools.log_summary import result_from_log
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    path = tmp_path / 'run.mcap'
    log = Log(path)
    starts = scenario.initial_references()
    for k in list(range(100)) + list(range(300, 400)):
        t = T0 + 0.01 * k
        for i, agent in enumerate((1, 2, 3)):
            if k == 300 and agent == 2:
                continue                                  # its first new state comes later
            p = starts[i, :3] + (np.array([2.0, 0.0, 0.0]) if k >= 300 else 0.0)
            log.put(odom_topic(agent), odometry_from_state(hover_state(p), t,
                                                           body_frame(agent)), t + 1e-4)
    log.close()
    result, _, report = result_from_log(str(path), scenario, t0=T0)
    assert report['stale_rows'] == 1
    assert len(result.t) == 199
    steps = np.diff(result.t) < 0.05
    jump = np.linalg.norm(np.diff(result.x[:, :, :3], axis=0), axis=-1)[steps]
    assert jump.max() < 1e-9                           # hovering: no step moves a vehicle


def test_a_log_of_the_radio_rate_copies_is_summarised_as_the_full_one(tmp_path):
    """derg_run --record-states radio logs /cf{i}/radio/odom and /cf{i}/radio/pv (every 5th
    message, the same bytes) instead of /cf{i}/odom and /cf{i}/pv: the summary reads them
    as the odometry and p^v, and the recorder's topics are those copies."""
    from derg_msgs_py import radio_odom_topic, radio_pv_topic
    from derg_ros.core.checks import ConfigError
    from derg_ros.nodes.recorder import recorded_topics
    from derg_ros.tools.log_summary import result_from_log
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    ids = [a.id for a in scenario.agents]
    topics = {t for t, _, _ in recorded_topics(ids, states='radio')}
    assert {radio_odom_topic(i) for i in ids} <= topics and not topics & {
        odom_topic(i) for i in ids}
    with pytest.raises(ConfigError, match='states'):
        recorded_topics(ids, states='half')
    path = tmp_path / 'radio.mcap'
    log = Log(path)
    starts = scenario.initial_references()
    for k in range(100):
        t = T0 + 0.01 * k
        for i, agent in enumerate(ids):
            p = starts[i, :3] + np.array([0.001 * k, 0.0, 0.0])
            log.put(radio_odom_topic(agent), odometry_from_state(hover_state(p), t,
                                                                 body_frame(agent)), t + 1e-4)
            log.put(radio_pv_topic(agent), pose_from_reference(np.array([*p, 0.0]), t),
                    t + 1e-4)
    log.close()
    result, _, report = result_from_log(str(path), scenario, t0=T0)
    assert len(result.t) == 100 and report['skipped_total'] == 0
    np.testing.assert_allclose(result.x[-1, :, 0], starts[:, 0] + 0.099, atol=1e-12)
    np.testing.assert_allclose(result.v[-1, :, 0], starts[:, 0] + 0.099, atol=1e-12)


def test_the_first_step_after_a_goal_is_timed_from_the_goal_to_the_first_moved_p_v():
    """graph.json's ``first_step_after_goal``: from the goal's stamp to the first p^v after
    it that differs from the one before it (p^v repeated while held does not count)."""
    from derg_ros.tools.log_figures import first_step_after_goal, first_step_figures
    t = 10.0 + 0.002 * np.arange(20)
    pv = np.zeros((20, 4))
    pv[9:] = [0.001, 0.0, 0.0, 0.0]                        # moves at t = 10.018
    assert first_step_after_goal(np.array([10.004, 12.0]), t, pv) == pytest.approx(0.014)
    assert first_step_after_goal(np.array([]), t, pv) is None           # no goal
    assert first_step_after_goal(np.array([10.02]), t, pv) is None       # never moved after
    assert first_step_after_goal(np.array([9.0]), t[5:], pv[5:]) == pytest.approx(1.018)
    figures = first_step_figures({'1': 0.014, '2': None, '3': 0.004}, 0.002)
    assert figures['max_ms'] == pytest.approx(14.0) and figures['never_moved'] == ['2']
    assert figures['resolution_ms'] == pytest.approx(2.0)
