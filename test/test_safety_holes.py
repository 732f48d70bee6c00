"""The findings of the adversarial test of the running graph (issue 11), one test each.

Each drives the nodes in-process (harness.py: agents on a fake clock flown by the core's
physics, an attacker calling the same callbacks DDS would), or the log summary on a log
that holds what an attacker published. Each failed on the code before the plausibility
guards.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import rclpy
from conftest import SCENARIOS
from harness import Capture, FakeClock, FakeStream, SwarmLoop, make_agent, swap_scenario
from rclpy.parameter import Parameter

from derg_msgs_py.codecs import (
    neighbours_from_message,
    neighbours_message,
    pose_from_reference,
)
from derg_ros.core.checks import ConfigError
from derg_ros.core.model import hover_state
from derg_ros.runtime.agent import (
    HOLD_NEIGHBOURS,
    HOLD_NEIGHBOURS_REFUSED,
    HOLD_NONE,
    HOLD_ODOMETRY,
    HOLD_ODOMETRY_REFUSED,
    HOLD_RADIO_QUIET,
)

pytestmark = [pytest.mark.ros, pytest.mark.integration]
R_A = 0.08          # config/crazyflie.yaml: vehicle radius [m]


@pytest.fixture
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture
def swap(tmp_path, ros):
    loop = SwarmLoop(swap_scenario(tmp_path))
    yield loop
    loop.destroy()


def test_unattacked_swap_is_safe_and_arrives(swap):
    """The reference run the attacks below are measured against."""
    swap.run(7.0)
    assert swap.pair_distance().min() > 2 * R_A
    assert swap.pair_distance('v').min() > 2 * R_A + 2 * 0.55
    np.testing.assert_allclose(swap.x[:, 0], [2.0, -2.0], atol=0.1)
    assert not np.array(swap.record['hold'])[200:].any()


# --- 1. neighbour data stamped in the future --------------------------------------------
def test_future_stamped_neighbour_burst_is_refused_and_the_swap_stays_safe(swap):
    def burst(loop):
        if abs(loop.clock.t - loop.start - 0.5) < 0.011:    # 0.5 s in, for 10 ms
            far = loop.clock.t + 1000.0
            loop.send(0, [2], [far], [[60.0, 0.0, 1.0]])
            loop.send(1, [1], [far], [[-60.0, 0.0, 1.0]])

    swap.run(7.0, burst)
    assert swap.pair_distance().min() > 2 * R_A        # was 0.0006 m: they flew through
    hold = np.array(swap.record['hold'])
    t = np.array(swap.record['t']) - swap.start
    refused = t[(hold == HOLD_NEIGHBOURS_REFUSED).any(axis=1)]
    assert refused.size and refused.min() >= 0.489 and refused.max() <= 0.52 + 0.1
    assert not hold[t > 0.7].any()                     # resumed once good data came back
    for node in swap.nodes:
        assert node.runtime.neighbours.refusals['future stamp'] >= 1
        assert node.runtime.neighbours.stamp.max() <= swap.clock.t   # never stored
    np.testing.assert_allclose(swap.x[:, 0], [2.0, -2.0], atol=0.1)


# --- 10. plausible-looking rows "100 m away" at 1 kHz ------------------------------------
def test_neighbour_rows_far_away_at_1khz_are_refused_and_the_margin_holds(swap):
    def flood(loop):
        for _ in range(2):                                 # 1 kHz against 500 Hz ticks
            loop.send(0, [2], [loop.clock.t], [[100.0, 0.0, 1.0]])

    swap.run(7.0, flood)
    # the agents' references keep the D-ERG's own margin 2 R_a + 2 S_a (was 0.39 m)
    assert swap.pair_distance('v').min() > 2 * R_A + 2 * 0.55
    assert swap.nodes[0].runtime.neighbours.refusals['implausible jump'] > 1000
    assert swap.nodes[0].runtime.hold_reason == HOLD_NEIGHBOURS_REFUSED


# --- 3. odometry stamped in the future ---------------------------------------------------
def test_future_stamped_odometry_is_refused_and_never_freezes_the_agent(swap):
    node = swap.nodes[0]

    def spoof(loop):
        if abs(loop.clock.t - loop.start - 0.5) < 0.001:
            x = hover_state(np.array([-2.0, 0.0, 1.0]))
            from derg_msgs_py.stream_codecs import odometry_values
            node.odom.put(node.odom_codec.encode(odometry_values(x[None])[0],
                                                 loop.clock.t + 9999.0))

    swap.run(2.0, spoof)
    hold = np.array(swap.record['hold'])[:, 0]
    t = np.array(swap.record['t']) - swap.start
    assert (hold == HOLD_ODOMETRY_REFUSED).any()
    assert not hold[t > 0.5 + 0.05 + 0.004].any()          # one odom_timeout at most
    assert node.runtime.odom_stamp <= swap.clock.t          # the spoofed stamp was not kept
    assert swap.x[0, 0] > -1.0                              # it flew on (was frozen 16 s)


def test_odometry_age_is_bounded_in_both_directions(ros, tmp_path):
    clock = FakeClock(50.0)
    node = make_agent(swap_scenario(tmp_path), 1, clock)
    try:
        rt = node.runtime
        x = hover_state(np.array([-2.0, 0.0, 1.0]))
        assert rt.on_odometry(x, 50.0, 50.0) is None
        cause, message = rt.on_odometry(x, 50.02, 50.0)     # 20 ms ahead: beyond 10 ms
        assert cause == 'future stamp' and '0.020 s ahead' in message
        assert rt.on_odometry(x, 50.005, 50.0) is None      # within the tolerance
        assert rt.hold_reason_at(50.01) == HOLD_ODOMETRY_REFUSED
        assert rt.hold_reason_at(50.051) == HOLD_NONE        # refusal over, data fresh
        assert rt.hold_reason_at(50.06) == HOLD_ODOMETRY     # stale
        assert rt.on_odometry(np.full(12, np.nan), 50.06, 50.06)[0] == 'not finite'
    finally:
        node.destroy_node()


# --- 4. ids outside the scenario -----------------------------------------------------------
def test_unknown_neighbour_ids_are_refused_and_the_hold_ends(swap):
    node = swap.nodes[0]
    swap.run(0.3)

    def rows(loop):
        if abs(loop.clock.t - loop.start - 0.4) < 0.001:
            loop.send(0, [50], [loop.clock.t], [[0.0, 1.0, 1.0]])

    swap.run(0.5, rows)
    assert 50 not in node.runtime.neighbours.slots
    assert node.runtime.neighbours.refusals == {'unknown id': 1}
    hold = np.array(swap.record['hold'])[:, 0]
    t = np.array(swap.record['t']) - swap.start
    assert (hold[(t > 0.4) & (t < 0.49)] == HOLD_NEIGHBOURS_REFUSED).all()
    assert not hold[t > 0.4 + 0.1 + 0.004].any()            # resumed after one timeout
    with warnings.catch_warnings():
        warnings.simplefilter('error')                      # no RuntimeWarning on the cast
        node.on_neighbours(neighbours_message(np.array([1e300]), np.array([swap.clock.t]),
                                              np.zeros((1, 3))))
    assert node.runtime.neighbours.refusals['malformed'] == 1
    assert len(node.runtime.neighbours.slots) == 1          # agent 2 only


# --- 5. floods -----------------------------------------------------------------------------
class CountingLogger:
    def __init__(self):
        self.lines = []

    def warning(self, message, **_):
        self.lines.append(message)

    info = error = warning


def test_a_goal_flood_costs_one_decode_per_tick_and_a_few_log_lines(swap):
    node = swap.nodes[0]
    swap.run(0.1)
    calls = []
    real = node.runtime.set_goal
    node.runtime.set_goal = lambda r: calls.append(r) or real(r)
    node.log.logger = node._logger = CountingLogger()
    for k in range(1000):                                   # 1 kHz for a second, at once
        node.on_goal(pose_from_reference(np.array([1.0, 0.1 * (k % 7), 1.0, 0.0]),
                                         swap.clock.t))
        node.on_goal(pose_from_reference(np.array([np.nan, 0.0, 1.0, 0.0]), swap.clock.t))
    assert calls == []                                      # nothing done in the callbacks
    swap.run(0.004)
    assert len(calls) <= 1                                  # the newest, on the tick
    assert len(node.log.logger.lines) <= 2


def test_a_huge_neighbour_message_is_refused_without_growing_the_table(swap):
    node = swap.nodes[0]
    swap.run(0.1)
    rows = 10_000
    swap.send(0, np.arange(rows) % 3 + 1, np.full(rows, swap.clock.t),
              np.tile([0.0, 1.0, 1.0], (rows, 1)))
    assert len(node.runtime.neighbours.slots) == 1           # was 10,002 slots kept forever
    assert node.runtime.neighbours.refusals == {'too many rows': rows}


# --- 2. planar agents ranged in the plane; a floor -----------------------------------------
def test_cylinder_agents_are_ranged_in_the_plane(ros, tmp_path):
    from derg_ros.nodes.radio_bridge import RadioBridge
    for shape, heard in (('cylinder', True), ('sphere', False)):
        bridge = RadioBridge([Parameter('scenario', value=str(
            swap_scenario(tmp_path, shape=shape, z2=9.0, name=shape)))])
        try:
            bridge.read_streams = lambda: None
            bridge.pubs = [Capture() for _ in bridge.ids]
            bridge.position[:] = [[0.0, 0.0, 1.0], [0.3, 0.0, 9.0]]   # 8 m apart in z
            bridge.shared[:] = bridge.position
            bridge.shared_stamp[:] = bridge.now_s()
            bridge.tick()
            ids, _, _ = neighbours_from_message(bridge.pubs[0].sent[-1])
            assert (ids.tolist() == [2]) is heard, shape
            assert bridge.radius < 8.0
        finally:
            bridge.destroy_node()


def test_the_offline_radio_ranges_cylinders_in_the_plane():
    from derg_ros.radio.channel import RadioState
    from derg_ros.radio.link import RadioParams
    p = np.array([[[0.0, 0.0, 1.0], [0.3, 0.0, 9.0]]])
    for cylinder, heard in ((True, True), (False, False)):
        radio = RadioState(RadioParams(), p, 0.002, 3.0, cylinder=cylinder)
        radio.stamp[:] = -1.0                              # so a delivery shows
        radio.update(0.0, p, p)
        assert bool(radio.stamp[0, 0, 1] == 0.0) is heard


def test_a_goal_below_the_floor_is_clamped_with_a_warning(ros, tmp_path):
    from derg_ros.core.admissible import admissible_reference
    clock = FakeClock()
    floor = make_agent(swap_scenario(tmp_path, extra='  floor: 0.0\n  ceiling: 3.0',
                                     name='floored'), 1, clock)
    bare = make_agent(swap_scenario(tmp_path, extra='  floor: none', name='bare'), 1, clock)
    try:
        accepted, message = floor.runtime.set_goal(np.array([0.0, 0.0, -5.0, 0.0]))
        assert accepted and 'outside wall 4' in message
        goal = admissible_reference(floor.runtime.r, floor.runtime.settings.world,
                                    floor.runtime.governor)
        assert goal[2] >= R_A                               # clamped above the floor
        accepted, message = bare.runtime.set_goal(np.array([0.0, 0.0, -5.0, 0.0]))
        assert accepted and 'below the ground' in message and 'world.floor' in message
        accepted, message = floor.runtime.set_goal(np.array([0.0, 0.0, 9.0, 0.0]))
        assert 'outside wall 5' in message                  # the ceiling
    finally:
        floor.destroy_node()
        bare.destroy_node()


def test_floor_and_ceiling_are_validated(tmp_path):
    from derg_ros.core.world import parse_world
    world = parse_world({'floor': 0.0, 'ceiling': 2.5})
    np.testing.assert_allclose(world.wall_normals, [[0, 0, -1], [0, 0, 1]])
    np.testing.assert_allclose(world.wall_offsets, [0.0, 2.5])
    with pytest.raises(ConfigError, match='world.ceiling: must be above the floor'):
        parse_world({'floor': 1.0, 'ceiling': 0.5})
    with pytest.raises(ConfigError, match='world.floor: expected a number'):
        parse_world({'floor': 'low'})


# --- 9. sim_world flies only plausible p^v -------------------------------------------------
def test_sim_world_refuses_implausible_references(ros):
    from derg_ros.nodes.sim_world import SimWorld
    sim = SimWorld([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml'))])
    try:
        clock = FakeClock(sim.guard.stamp[0] + 1.0)
        sim.now_s = clock
        sim.pv_in = [FakeStream() for _ in sim.ids]
        start = sim.v[0].copy()
        codec = sim.pv_codec

        def offer(v, stamp):
            from derg_msgs_py.stream_codecs import reference_values
            sim.pv_in[0].put(codec.encode(reference_values(np.asarray(v, float)), stamp))
            sim.read_references()
            return sim.v[0].copy()

        beyond = [-4.8, start[1], start[2], 0.0]             # 8 cm beyond the x wall
        np.testing.assert_array_equal(offer(beyond, clock.t), start)
        assert sim.guard.refusals == {'beyond a wall': 1}
        step = start + [0.5, 0.0, 0.0, 0.0]                  # 0.5 m in 1 s: plausible
        np.testing.assert_array_equal(offer(step, clock.t), step)
        clock.t += 0.01
        jump = step + [0.5, 0.0, 0.0, 0.0]                   # 0.5 m in 10 ms: not
        np.testing.assert_array_equal(offer(jump, clock.t), step)
        np.testing.assert_array_equal(offer(step + [0.01, 0, 0, 0], clock.t + 0.05), step)
        np.testing.assert_array_equal(offer(step + [0.01, 0, 0, 0], clock.t - 0.5), step)
        assert sim.guard.refusals == {'beyond a wall': 1, 'implausible jump': 1,
                                      'future stamp': 1, 'old stamp': 1}
    finally:
        sim.destroy_node()


def _bridge_on_fake_streams():
    """radio_bridge on fig12, reading fake odometry and p^v streams on a fake clock 1 s
    after its start; returns (bridge, clock)."""
    from derg_ros.nodes.radio_bridge import RadioBridge
    bridge = RadioBridge([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml'))])
    clock = FakeClock(bridge.pv_guard.stamp[0] + 1.0)
    bridge.now_s = clock
    bridge.pv_in = [FakeStream() for _ in bridge.ids]
    bridge.odom_in = [FakeStream() for _ in bridge.ids]
    return bridge, clock


def test_radio_bridge_does_not_forward_future_stamps(ros):
    bridge, clock = _bridge_on_fake_streams()
    try:
        from derg_msgs_py.stream_codecs import reference_values
        start = bridge.pv_guard.point[0]
        bridge.pv_in[0].put(bridge.pv_codec.encode(reference_values(
            np.array([*start, 0.0])), clock.t + 1000.0))
        bridge.read_streams()
        assert not np.isfinite(bridge.shared_stamp[0])       # not stored, not forwarded
        bridge.pv_in[0].put(bridge.pv_codec.encode(reference_values(
            np.array([*start, 0.0])), clock.t))
        bridge.read_streams()
        assert bridge.shared_stamp[0] == clock.t
    finally:
        bridge.destroy_node()


# --- the radio goes quiet near the edge of the range (the overloaded fig13 graph) ----------
def _edge_outage(tmp_path, outage):
    """The swap with the radio's range (3.86 m): starting 4 m apart, the agents first hear
    each other near the edge; 0.1 s after the first packet, ``outage(loop, start)`` starts
    for 3 s. Returns the loop and the outage's start [s of the run]."""
    from derg_ros.radio.link import default_radius
    loop = SwarmLoop(swap_scenario(tmp_path), radius=default_radius(1.5, R_A, 0.55))
    began: list[float] = []

    def attack(loop):
        t = loop.clock.t - loop.start
        if loop.nodes[0].runtime.neighbours.slots and not began:
            began.append(t + 0.1)
        if began and began[0] <= t < began[0] + 3.0:
            outage(loop, began[0])
        else:
            loop.radio_on, loop.frozen = True, None

    loop.run(8.0, attack)
    return loop, began[0]


def test_a_quiet_radio_holds_the_agents_near_the_edge_of_the_range(tmp_path, ros):
    """A neighbour that falls silent near the edge was taken to have left the range even
    when the whole radio had gone quiet: the agents flew into each other."""
    def silence(loop, _start):
        loop.radio_on = False

    loop, start = _edge_outage(tmp_path, silence)
    try:
        assert loop.pair_distance().min() > 2 * R_A
        assert loop.pair_distance('v').min() > 2 * R_A + 2 * 0.55    # (37)'s own margin
        hold = np.array(loop.record['hold'])
        t = np.array(loop.record['t']) - loop.start
        quiet = (t > start + 0.1 + 0.004) & (t < start + 3.0)
        assert (hold[quiet] == HOLD_RADIO_QUIET).all()
        assert not hold[t > start + 3.0 + 0.1].any()           # resumed with the radio
        np.testing.assert_allclose(loop.x[:, 0], [2.0, -2.0], atol=0.1)
    finally:
        loop.destroy()


def test_rows_that_keep_arriving_with_an_old_point_hold_the_agent(tmp_path, ros):
    """The radio keeps forwarding each sender's last p^v (its stream stalled on the way to
    the radio): in range, with data too old to use."""
    def stall(loop, _start):
        if loop.frozen is None:
            loop.frozen = (np.full(2, loop.clock.t), loop.v[:, :3].copy())

    loop, start = _edge_outage(tmp_path, stall)
    try:
        assert loop.pair_distance().min() > 2 * R_A
        assert loop.pair_distance('v').min() > 2 * R_A + 2 * 0.55
        hold = np.array(loop.record['hold'])
        t = np.array(loop.record['t']) - loop.start
        stale = (t > start + 0.1 + 0.004) & (t < start + 3.0)
        assert (hold[stale] == HOLD_NEIGHBOURS).all()
        assert not hold[t > start + 3.0 + 0.1].any()
        np.testing.assert_allclose(loop.x[:, 0], [2.0, -2.0], atol=0.1)
    finally:
        loop.destroy()


def test_a_sender_that_leaves_the_range_is_dropped_while_the_radio_is_heard():
    """The other side of the rule: silence from a sender near the edge, with the radio
    heard, is a sender that left: no hold."""
    from derg_ros.radio.receiver import neighbour_rows
    stamp, heard = np.array([0.0]), np.array([True])
    points, p_v = np.array([[3.8, 0.0, 1.0]]), np.array([0.0, 0.0, 1.0])
    args = (1.0, stamp, points, heard, np.array([4.3]), p_v, 3.86, 0.1, 'distributed',
            0.55, 1.0)
    def hold_with(delivered_age: float, radio_age: float) -> bool:
        return bool(neighbour_rows(*args, delivered_age=np.array([delivered_age]),
                                   radio_age=np.array(radio_age))[1])

    assert not hold_with(1.0, 0.01)
    assert hold_with(0.01, 0.01)                  # still arriving, 1 s old: in range
    assert hold_with(1.0, 0.5)                    # radio quiet
    hold = hold_with(1.0, np.nan)
    assert not hold                               # never heard the radio: no quiet rule


def test_radio_bridge_sends_every_agent_a_message_every_tick(ros):
    """An agent with nothing in range gets an empty message: the radio's heartbeat."""
    from derg_msgs_py.stream_codecs import odometry_values
    bridge, clock = _bridge_on_fake_streams()
    try:
        bridge.pubs = [Capture() for _ in bridge.ids]
        far = np.array(bridge.pv_guard.point, dtype=float)
        far[0] += [50.0, 0.0, 0.0]                   # agent 0 out of everyone's range
        for k, stream in enumerate(bridge.odom_in):
            stream.put(bridge.odom_codecs[k].encode(odometry_values(
                hover_state(far[k])[None])[0], clock.t))
        bridge.tick()
        for pub in bridge.pubs:
            assert len(pub.sent) == 1
        ids, _, _ = neighbours_from_message(bridge.pubs[0].sent[0])
        assert ids.size == 0
    finally:
        bridge.destroy_node()


# --- bad configs ---------------------------------------------------------------------------
def test_bad_config_files_are_refused_in_one_line(tmp_path):
    from derg_ros.config.files import MAX_CONFIG_BYTES, load_yaml
    from derg_ros.config.scenario import load_scenario
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(bytes(range(256)) * 4)
    broken = tmp_path / 'broken.yaml'
    broken.write_text('agents: [ {id: 1, start: [0, 0\nradio: {')
    huge = tmp_path / 'huge.yaml'
    huge.write_text('a: 1\n' + '#' * MAX_CONFIG_BYTES)
    for path, text in ((binary, 'not a text file'), (broken, 'not valid YAML at line 2'),
                       (huge, 'too large')):
        with pytest.raises(ConfigError, match=text) as err:
            load_yaml(path)
        assert '\n' not in str(err.value)
    fig12 = (SCENARIOS / 'fig12.yaml').read_text().replace(
        'vehicle_config: ../crazyflie.yaml', f'vehicle_config: {SCENARIOS.parent}/crazyflie.yaml')

    def scenario_with(extra: str):
        path = tmp_path / 'bad.yaml'
        path.write_text(fig12.replace('\nradio:', '\nradio_shipped:') + extra)  # one radio

        return load_scenario(path)

    with pytest.raises(ConfigError, match=r'radio.rate: must be >= 1.0, got 1e-12'):
        scenario_with('\nradio: {rate: 1.0e-12}\n')
    with pytest.raises(ConfigError, match=r'radio.timeout: must be > one packet period'):
        scenario_with('\nradio: {rate: 5.0, timeout: 0.1}\n')
    with pytest.raises(ConfigError, match=r'radio.delay: delay \+ 1/rate = 0.11 s must be '
                                          r'<= timeout = 0.1 s'):
        scenario_with('\nradio: {rate: 100.0, timeout: 0.1, delay: 0.1}\n')


def test_a_tiny_erg_dt_is_refused_under_its_own_name():
    from derg_ros.core.param_parsers import parse_erg
    with pytest.raises(ConfigError, match=r'erg.dt: must be >= 0.0002, got 1e-09'):
        parse_erg({'dt': 1e-9})


def test_radio_bridge_refuses_a_rate_it_cannot_run(ros):
    from derg_ros.nodes.radio_bridge import RadioBridge
    with pytest.raises(ConfigError, match=r'^rate: must be in \[1, 1000\] Hz'):
        RadioBridge([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml')),
                     Parameter('rate', value=1e-12)])
    with pytest.raises(ConfigError, match=r"^delay \+ jitter \+ 1/rate = 0.13 s must be <= "
                                          r"the scenario's radio.timeout = 0.1 s"):
        RadioBridge([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml')),
                     Parameter('delay', value=0.1), Parameter('jitter', value=0.02)])


def test_a_hold_that_flaps_is_logged_at_most_once_a_second_and_ends_told(swap):
    node = swap.nodes[0]
    node._logger = node.log.logger = CountingLogger()

    def flap(loop):                                       # a refused row every 0.2 s
        if int(round((loop.clock.t - loop.start) / loop.dt)) % 100 == 0:
            loop.send(0, [1], [loop.clock.t], [[0.0, 0.0, 1.0]])      # its own id

    swap.run(2.0, flap)
    swap.run(1.2)
    lines = [s for s in node.log.logger.lines if 'holding' in s or s == 'resumed']
    assert 2 <= len(lines) <= 6, lines
    assert lines[-1] == 'resumed'
    assert math.isfinite(node.runtime.neighbours.refused_at)


def test_a_stream_silent_for_a_second_is_taken_up_again_where_it_is(ros):
    """radio_bridge (or sim_world) restarted mid-flight: the first points are far from the
    scenario's starts; they are refused for at most RESYNC_AFTER, then followed."""
    from derg_ros.core.plausibility import RESYNC_AFTER, ReferenceGuard
    guard = ReferenceGuard(np.zeros((1, 3)), 10.0, 3.0)
    far = np.array([5.0, 0.0, 1.0])
    assert guard.check(0, far, 10.1, 10.1)[0] == 'implausible jump'
    assert guard.check(0, far, 10.0 + RESYNC_AFTER + 0.01, 10.0 + RESYNC_AFTER + 0.01) is None
    assert guard.check(0, far + [1.0, 0, 0], 11.02, 11.02)[0] == 'implausible jump'
