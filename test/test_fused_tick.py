"""derg_agent's fused tick (one compiled call, derg_ros/nodes/fused_tick.py) gives the same
bytes as the Python path it replaces, tick by tick, on a flight that meets every unusual
input: odometry of another frame, a quaternion that is no rotation, a NaN state, a future
stamp, an older stamp, missing odometry, refused neighbour rows, a silent radio, new goals
and a state outside the certified set that re-anchors v."""

import numpy as np
import pytest
from conftest import SCENARIOS
from harness import Capture, FakeClock, make_agent
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message

from derg_msgs_py.codecs import neighbours_message, pose_from_reference
from derg_msgs_py.stream_codecs import odometry_values, reference_values
from derg_ros.config.scenario import load_scenario
from derg_ros.core.control import Controller, pre_stabilizing_control
from derg_ros.core.model import hover_state, rk4_step
from derg_ros.nodes.streams import HandedStream

pytestmark = [pytest.mark.ros]


def odometry_bytes(node, x: np.ndarray, t: float, case: str) -> bytes:
    """The odometry message of state x stamped t, spoiled as ``case`` says."""
    values = odometry_values(x)
    if case == 'nan':
        values = values.copy()
        values[0] = np.nan
    elif case == 'no rotation':
        values = values.copy()
        values[3:7] = 0.0
    elif case == 'future':
        t += 1.0
    elif case == 'older':
        t -= 0.05
    if case == 'other frame':
        msg = Odometry()
        msg.header.frame_id = 'map'
        return serialize_message(msg)
    return node.odom_codec.encode(values, t)


def case_at(k: int) -> str | None:
    """The odometry of tick k: None (nothing taken) or a case of :func:`odometry_bytes`."""
    cases = {50: 'other frame', 80: 'no rotation', 120: 'nan', 160: 'future', 200: 'older',
             201: 'older'}
    if 300 <= k < 340:           # missing odometry: a hold past odom_timeout
        return None
    if 400 <= k < 420:           # spoofed states 1 m off: outside the set, re-anchored
        return 'offset'
    return cases.get(k, 'ok')


def fly_both(scenario: str, agent_id: int, ticks: int, neighbours: bool) -> tuple:
    """Two copies of one agent, fused and Python, flown on the same inputs; each tick's
    published bytes and runtime state compared. Returns the fused node's counters."""
    sc = load_scenario(SCENARIOS / f'{scenario}.yaml')
    clock = FakeClock(100.0)
    nodes = [make_agent(SCENARIOS / f'{scenario}.yaml', agent_id, clock) for _ in range(2)]
    fused, python = nodes
    python.fused = None
    for node in nodes:
        node.radio_pv_pub = Capture()
        node.neighbours_in, node.command_in = HandedStream(), HandedStream()
    spec = next(a for a in sc.agents if a.id == agent_id)
    others = [a for a in sc.agents if a.id != agent_id]
    controller = Controller(sc.vehicle, sc.gains)
    x = hover_state(np.asarray(spec.start, dtype=float))
    dt = sc.erg.dt
    goals = [np.array([*spec.start[:2], spec.start[2] + 0.5, 0.3]),
             np.array([*spec.goals[0].position, 0.0]) if spec.goals else None]
    try:
        for k in range(ticks):
            clock.t += dt
            t = clock.t
            case = case_at(k)
            if case is not None:
                sent = x.copy()
                if case == 'offset':
                    sent[:3] += 1.0
                data = odometry_bytes(fused, sent, t, case if case != 'offset' else 'ok')
            if neighbours and k % 5 == 0 and not 600 <= k < 700:     # a quiet radio
                ids = [a.id for a in others] + ([99] if k == 250 else [])   # 99: refused
                points = np.array([[*a.start] for a in others] + ([[0.0, 0.0, 1.0]]
                                  if k == 250 else []))
                msg = serialize_message(neighbours_message(
                    np.array(ids, float), np.full(len(ids), t), points))
            goal = goals[0] if k == 30 else goals[1] if k == 500 else None
            for node in nodes:
                if case is not None:
                    node.odom.put(data)
                if neighbours and k % 5 == 0 and not 600 <= k < 700:
                    node.neighbours_in.put(msg)
                if goal is not None:
                    node.command_in.put(serialize_message(pose_from_reference(goal, t)))
                node.tick()
            a, b = fused.runtime, python.runtime
            assert len(fused.pv_pub.sent) == len(python.pv_pub.sent), f'tick {k}'
            if fused.pv_pub.sent:     # the fields and stamps, bit for bit (CDR padding is
                for codec, out in ((python.pv_codec, 'pv_pub'),      # not initialised)
                                   (python.diag_codec, 'diag_pub')):
                    got = [codec.decode(node.__dict__[out].sent[-1]) if node.__dict__[
                        out].sent else None for node in nodes]
                    assert repr(got[0]) == repr(got[1]), f'tick {k}: {out}'
            assert len(fused.diag_pub.sent) == len(python.diag_pub.sent), f'tick {k}'
            assert a.hold_reason == b.hold_reason, f'tick {k}'
            assert a.odom_stamp == b.odom_stamp and a.odom_refusals == b.odom_refusals
            np.testing.assert_array_equal(a.x, b.x)
            np.testing.assert_array_equal(a.v, b.v)
            assert a.reanchor.count == b.reanchor.count and a.reanchor.done == b.reanchor.done
            assert a.reanchor.previous_stamp == b.reanchor.previous_stamp
            np.testing.assert_array_equal(a.reanchor.previous, b.reanchor.previous)
            np.testing.assert_array_equal(a.last_output.rows[a.last_row],
                                          b.last_output.rows[b.last_row])
            assert fused.status(t).values == python.status(t).values
            if a.v is not None:
                u = pre_stabilizing_control(x, a.v, controller).voltages
                x = rk4_step(x, u, dt, sc.vehicle, controller.mixer)
        assert len(fused.pv_pub.sent) == len(python.pv_pub.sent) > ticks - 10
        return fused.fused.fused, a.reanchor.done, dict(a.odom_refusals), a.hold_reason
    finally:
        for node in nodes:
            node.destroy_node()


@pytest.mark.parametrize('scenario,agent_id,neighbours', [
    ('fig12', 1, True), ('fig13', 9, True), ('fig8', 1, False)])
def test_the_fused_tick_publishes_what_the_python_path_publishes(ros, scenario, agent_id,
                                                                 neighbours):
    fused, anchored, refusals, _ = fly_both(scenario, agent_id, 760, neighbours)
    assert anchored == 2            # at the spoofed states, then back at the true ones
    assert refusals.get('not finite') == 1 and refusals.get('future stamp') == 1
    assert refusals.get('malformed') == 2            # another frame; no rotation
    assert 600 < fused < 760                         # most ticks fused, the unusual not


def test_an_agent_tick_is_fused_unless_told_otherwise(ros):
    node = make_agent(SCENARIOS / 'fig12.yaml', 1, FakeClock(100.0))
    try:
        assert node.fused is not None
        node.radio_pv_pub = Capture()
        node.neighbours_in, node.command_in = HandedStream(), HandedStream()
        x = hover_state(np.array([-3.2, 1.0, 1.0]))
        for _ in range(20):
            node.now_s.t += 0.002
            node.odom.put(node.odom_codec.encode(odometry_values(x), node.now_s.t))
            node.tick()
        assert node.fused.fused == 19                # the first odometry: the Python path
        assert len(node.pv_pub.sent) == 20 and isinstance(node.pv_pub.sent[-1], bytes)
    finally:
        node.destroy_node()


def obstacle_scenario(directory) -> object:
    """fig12 with an obstacle at (0, -1.2, 1) of radius 0.3 (between agents 3 and 4)."""
    text = (SCENARIOS / 'fig12.yaml').read_text()
    text = text.replace('vehicle_config: ../crazyflie.yaml',
                        f'vehicle_config: {SCENARIOS.parent / "crazyflie.yaml"}')
    text = text.replace('  floor: none',
                        '  floor: none\n  obstacles:\n    - {center: [0.0, -1.2, 1.0], '
                        'radius: 0.3, shape: cylinder}')
    path = directory / 'fig12_obstacle.yaml'
    path.write_text(text)
    return path


def sim_message(sim, k: int, point: np.ndarray, t: float, case: str) -> bytes:
    """Agent k's p^v message at ``point`` (4,) stamped t, spoiled as ``case`` says."""
    if case == 'other frame':
        msg = pose_from_reference(point, t)
        msg.header.frame_id = 'map'
        return serialize_message(msg)
    point = point.copy()
    if case == 'nan':
        point[1] = np.nan
    elif case == 'jump':
        point[0] += 2.0
    elif case == 'future':
        t += 1.0
    elif case == 'old':
        t -= 1.0
    return sim.pv_codec.encode(reference_values(point), t)


def test_sim_worlds_fused_tick_holds_and_publishes_what_the_python_path_does(
        ros, tmp_path, monkeypatch):
    """Two sim_worlds, one fused (the p^v taken, the physics stepped and the odometry
    encoded in one compiled call each) and one by the Python path, on the same messages,
    with late ticks that catch up 2 or 3 steps: agents 1-2 follow a slow path with a spoilt
    message now and then (another frame, NaN, a jump, a future and an older stamp);
    agents 3-5 fall silent past the guard's resync time and come back beyond a wall,
    inside the obstacle and 3 m away from their vehicle (outside its certified set)."""
    from derg_ros.core.plausibility import RESYNC_AFTER
    from derg_ros.nodes import sim_world
    scenario = obstacle_scenario(tmp_path)
    clock = FakeClock(100.0)
    monkeypatch.setattr(sim_world, 'now_seconds', lambda _node: clock.t)
    sims = []
    for _ in range(2):
        sim = sim_world.SimWorld([Parameter('scenario', value=str(scenario))])
        sim.now_s = clock
        sim.guard.stamp[:] = clock.t
        sim.pv_in = [HandedStream() for _ in sim.ids]
        sim.odom_pub = [Capture() for _ in sim.ids]
        sim.radio_odom_pub = [Capture() for _ in sim.ids]
        sim.motors_pub, sim.clearance_pub = Capture(), Capture()
        sims.append(sim)
    fused, python = sims
    python.intake, python.fused = None, False
    rng = np.random.default_rng(7)
    start = fused.v.copy()
    quiet = int((RESYNC_AFTER + 0.1) / fused.dt)
    silent = {k: range(50 * k, 50 * k + quiet) for k in (2, 3, 4)}   # apart: one a tick
    comeback = {2: np.array([5.5, 0.0, 1.0, 0.0]), 3: np.array([0.0, -1.2, 1.0, 0.0]),
                4: start[4] + [-3.0, 0.0, 0.0, 0.0]}
    try:
        for tick in range(900):
            clock.t += fused.dt * (1 + (tick % 97 == 0) + (tick % 89 == 0))   # late ticks
            t = clock.t
            for k in range(len(fused.ids)):
                point = start[k] + [0.0, 0.0, 0.2 * min(tick * fused.dt, 1.0), 0.0]
                case = 'ok'
                if k < 2 and rng.random() < 0.05:
                    case = rng.choice(['other frame', 'nan', 'jump', 'future', 'old'])
                if k in comeback and tick in silent[k]:
                    continue
                if k in comeback and tick == silent[k][-1] + 1:
                    point = comeback[k]
                data = sim_message(fused, k, point, t, case)
                for sim in sims:
                    sim.pv_in[k].put(data)
            for sim in sims:
                sim.tick()
            for k, codec in enumerate(python.odom_codec):
                got = [codec.decode(sim.odom_pub[k].sent[-1]) for sim in sims]
                assert repr(got[0]) == repr(got[1]), f'tick {tick}, agent {k}'
                assert len(fused.radio_odom_pub[k].sent) == len(python.radio_odom_pub[k].sent)
            for out, codec in (('motors_pub', python.motors_codec),
                               ('clearance_pub', python.clearance_codec)):
                sent = [getattr(sim, out).sent for sim in sims]
                assert len(sent[0]) == len(sent[1]), f'tick {tick}: {out}'
                got = [codec.decode(m[-1]) if m else None for m in sent]   # the newest
                assert repr(got[0]) == repr(got[1]), f'tick {tick}: {out}'
            np.testing.assert_array_equal(fused.v, python.v, err_msg=f'tick {tick}')
            np.testing.assert_array_equal(fused.x, python.x, err_msg=f'tick {tick}')
            np.testing.assert_array_equal(fused.guard.point, python.guard.point)
            np.testing.assert_array_equal(fused.guard.stamp, python.guard.stamp)
            np.testing.assert_array_equal(fused.pv_taken_at, python.pv_taken_at)
            assert fused.guard.refusals == python.guard.refusals, f'tick {tick}'
            assert fused.log.counts == python.log.counts, f'tick {tick}'
        refusals = fused.guard.refusals
        for cause in ('implausible jump', 'future stamp', 'old stamp', 'beyond a wall',
                      'inside an obstacle', 'state outside the certified set'):
            assert refusals.get(cause, 0) >= 1, (cause, refusals)
        assert fused.log.counts.get('p^v malformed', 0) >= 2       # another frame; NaN
        assert 700 < fused.intake.fused < 900
        assert fused.clock.steps == python.clock.steps > 900       # the late ticks caught up
    finally:
        for sim in sims:
            sim.destroy_node()


@pytest.mark.parametrize('case,cause', [
    ('ok', 'accepted'), ('nan point', 'not finite'), ('nan stamp', 'not finite'),
    ('future', 'future stamp'), ('same stamp', 'old stamp'), ('jump', 'implausible jump'),
    ('jump after silence', 'accepted'), ('beyond wall', 'beyond a wall'),
    ('in obstacle', 'inside an obstacle'), ('outside set', 'state outside the certified set')])
def test_each_rule_of_the_guard_names_its_cause(case, cause):
    """guard_cause, the one implementation of ReferenceGuard's rules (sim_world's fused
    intake and check_all), on a hand-made case of each rule."""
    from derg_ros.core.plausibility import GUARD_CAUSES, RESYNC_AFTER, guard_cause
    walls = np.array([[1.0, 0.0, 0.0, 2.0]])            # x <= 2 - radius
    obstacles = np.array([[0.0, 1.0, 1.0, 0.2, 0.0]])   # a sphere at (0, 1, 1), R 0.2
    last, last_stamp, now = np.array([0.0, 0.0, 1.0]), 10.0, 10.02
    point, stamp, level = last + [0.01, 0.0, 0.0], 10.02, 0.5
    if case == 'nan point':
        point[2] = np.nan
    elif case == 'nan stamp':
        stamp = np.nan
    elif case == 'future':
        stamp = now + 0.02
    elif case == 'same stamp':
        stamp = last_stamp
    elif case in ('jump', 'jump after silence'):
        point = last + [1.0, 0.0, 0.0]              # 1 m in 20 ms at 1 m/s
        if case == 'jump after silence':
            now = stamp = last_stamp + RESYNC_AFTER + 0.01
    elif case == 'beyond wall':
        now = stamp = last_stamp + RESYNC_AFTER + 0.01
        point = np.array([1.95, 0.0, 1.0])
    elif case == 'in obstacle':
        now = stamp = last_stamp + RESYNC_AFTER + 0.01
        point = np.array([0.0, 0.85, 1.0])
    elif case == 'outside set':
        level = 5.0
    code = guard_cause(point, stamp, last, last_stamp, now, 0.01, 1.0, walls, obstacles,
                       0.1, level, True, 2.0)
    assert GUARD_CAUSES[code] == cause


def test_the_swarms_fused_tick_publishes_what_the_python_path_publishes(ros):
    """derg_swarm's batch: nine agents of fig13 fused in one call (fused_agents_tick) and
    the same nine on the Python path, on the same inputs; each agent meets the unusual
    inputs of :func:`case_at` at its own times (so that most ticks have one agent that
    takes the whole batch to the Python path and the rest are fused)."""
    from derg_ros.nodes.agent_tick import tick_agents
    from derg_ros.nodes.fused_tick import FusedTick
    from derg_ros.runtime.agent import HOLD_NEIGHBOURS, HOLD_RADIO_QUIET
    from derg_ros.runtime.agent_step import PaddedTables
    from derg_ros.runtime.pacing import FixedRateClock
    sc = load_scenario(SCENARIOS / 'fig13.yaml')
    clock = FakeClock(100.0)
    groups = [[make_agent(SCENARIOS / 'fig13.yaml', a.id, clock) for a in sc.agents]
              for _ in range(2)]
    for node in groups[0] + groups[1]:
        node.radio_pv_pub = Capture()
        node.neighbours_in, node.command_in = HandedStream(), HandedStream()
    pads = [PaddedTables(), PaddedTables()]
    fused = FusedTick([n.runtime for n in groups[0]], odom_codecs=[n.odom_codec for n in
                                                                   groups[0]],
                      pv_codec=groups[0][0].pv_codec, padding=pads[0])
    pacing = [FixedRateClock(sc.erg.dt, 5), FixedRateClock(sc.erg.dt, 5)]
    controller = Controller(sc.vehicle, sc.gains)
    v0 = sc.initial_references()
    x = hover_state(v0[:, :3], v0[:, 3])
    ids = [a.id for a in sc.agents]
    held_for_radio = False
    try:
        for k in range(700):
            clock.t += sc.erg.dt * (2 if k % 151 == 0 else 1)       # a late tick now and then
            t = clock.t
            v = np.array([n.runtime.v if n.runtime.v is not None else v0[j]
                          for j, n in enumerate(groups[0])])
            msgs = []
            for j in range(len(ids)):
                case = case_at(k - 37 * j) if k > 37 * j else 'ok'
                if case is None:
                    msgs.append(None)
                    continue
                sent = x[j].copy()
                if case == 'offset':
                    sent[:3] += 1.0
                msgs.append(odometry_bytes(groups[0][j], sent, t,
                                           case if case != 'offset' else 'ok'))
            radio = None
            if k % 5 == 0 and not 400 <= k < 470:            # a radio outage: a hold
                radio = [serialize_message(neighbours_message(
                    np.array([ids[i] for i in range(len(ids)) if i != j], float),
                    np.full(len(ids) - 1, t), np.delete(v[:, :3], j, axis=0)))
                    for j in range(len(ids))]
            for g, group in enumerate(groups):
                for j, node in enumerate(group):
                    if msgs[j] is not None:
                        node.odom.put(msgs[j])
                    if radio is not None:
                        node.neighbours_in.put(radio[j])
                    if k == 1500 // 3:
                        node.command_in.put(serialize_message(pose_from_reference(
                            np.array([*sc.agents[j].start[:2], 1.5, 0.0]), t)))
                tick_agents(group, pacing[g], t, padding=pads[g],
                            fused=fused if g == 0 else None)
            for a, b in zip(*groups):
                assert len(a.pv_pub.sent) == len(b.pv_pub.sent), f'tick {k}'
                if a.pv_pub.sent:
                    got = [b.pv_codec.decode(n.pv_pub.sent[-1]) for n in (a, b)]
                    assert repr(got[0]) == repr(got[1]), f'tick {k}, agent {a.agent_id}'
                assert len(a.diag_pub.sent) == len(b.diag_pub.sent), f'tick {k}'
                if a.diag_pub.sent:                                          # the newest
                    got = [b.diag_codec.decode(n.diag_pub.sent[-1]) for n in (a, b)]
                    assert repr(got[0]) == repr(got[1]), f'tick {k}'
                ra, rb = a.runtime, b.runtime
                assert ra.hold_reason == rb.hold_reason, f'tick {k}, agent {a.agent_id}'
                assert ra.odom_stamp == rb.odom_stamp and ra.odom_refusals == rb.odom_refusals
                np.testing.assert_array_equal(ra.v, rb.v)
                np.testing.assert_array_equal(ra.x, rb.x)
                assert ra.reanchor.count == rb.reanchor.count
                np.testing.assert_array_equal(ra.reanchor.previous, rb.reanchor.previous)
                np.testing.assert_array_equal(ra.last_output.rows[ra.last_row],
                                              rb.last_output.rows[rb.last_row])
            held_for_radio = held_for_radio or any(
                n.runtime.hold_reason in (HOLD_RADIO_QUIET, HOLD_NEIGHBOURS) for n in groups[0])
            if all(n.runtime.v is not None for n in groups[0]):
                v = np.array([n.runtime.v for n in groups[0]])
                u = pre_stabilizing_control(x, v, controller).voltages
                x = rk4_step(x, u, sc.erg.dt, sc.vehicle, controller.mixer)
        assert 150 < fused.fused < 700, fused.fused      # fused ticks and Python ones
        assert held_for_radio, 'the outage held no agent'
        assert sum(n.runtime.reanchor.done for n in groups[0]) >= 9
    finally:
        for node in groups[0] + groups[1]:
            node.destroy_node()
