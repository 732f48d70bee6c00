"""Safety findings of the second graph probe and the vehicle-file fuzz, one test each:
a state that does not match its applied reference, designs reused for vehicles they do
not cover, settings outside the certificate, config paths and keys, duplicate sources.
Each failed on the code before its fix."""

from __future__ import annotations

import os

import pytest
from conftest import ROOT

from derg_ros.config.files import load_yaml
from derg_ros.core.checks import ConfigError


# --- config files that are not files, and keys given twice ----------------------------
@pytest.mark.parametrize('path, text', [('/dev/zero', 'not a regular file'),
                                        ('/', 'not a regular file')])
def test_a_config_path_that_is_not_a_regular_file_is_refused_in_one_line(path, text):
    with pytest.raises(ConfigError, match=text) as err:
        load_yaml(path)
    assert '\n' not in str(err.value)


def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / 'scenario.yaml'
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match='not a regular file'):
        load_yaml(fifo)


def test_a_duplicate_key_is_refused_naming_it_and_its_line(tmp_path):
    path = tmp_path / 'dup.yaml'
    path.write_text('vehicle:\n  mass: 0.0346\n  radius: 0.08\n  mass: 0.5\n')
    with pytest.raises(ConfigError, match=r"line 4, column 3: duplicate key 'mass'") as err:
        load_yaml(path)
    assert '\n' not in str(err.value)
    path.write_text('a: {b: 1}\nc: [{b: 1}, {b: 2}]\n')      # the same key in two mappings
    assert load_yaml(path) == {'a': {'b': 1}, 'c': [{'b': 1}, {'b': 2}]}


# --- settings outside the certificate are named at load --------------------------------
def test_settings_outside_the_certificate_are_named_in_one_warning_line(tmp_path, capsys):
    from dataclasses import replace

    from derg_ros.core.governor_constants import certificate_exceptions, certificate_warning
    from derg_ros.core.params import ErgParams, FilterParams
    from derg_ros.tools.derg_sim import main as derg_sim
    assert certificate_exceptions(erg=ErgParams()) == []
    assert certificate_warning('x', erg=ErgParams()) is None
    found = certificate_exceptions(erg=replace(ErgParams(), yaw_erg=False, attitude_set=None),
                                   reference_filter=FilterParams(name='bvc'),
                                   governor_on=False)
    assert len(found) == 4 and 'erg.yaw_erg false' in found[2]
    scenario = ROOT / 'config' / 'scenarios' / 'fig8.yaml'
    assert derg_sim([str(scenario), '--out', str(tmp_path / 'a'), '--no-plots']) == 0
    assert 'outside the certificate' not in capsys.readouterr().err
    assert derg_sim([str(scenario), '--out', str(tmp_path / 'b'), '--no-plots',
                     '--no-yaw-erg']) == 0
    lines = [ln for ln in capsys.readouterr().err.splitlines() if 'certificate' in ln]
    assert len(lines) == 1 and 'erg.yaw_erg false' in lines[0]


# --- a design covers the vehicle it is used for -----------------------------------------
def _variant(scale_k_r: float = 1.0, scale_k_p: float = 1.0, scale_k_t: float = 1.0,
             scale_mass: float = 1.0):
    from dataclasses import replace

    from derg_ros.config.vehicle import load_vehicle_config
    vehicle, gains = load_vehicle_config(ROOT / 'config' / 'crazyflie.yaml')
    vehicle = replace(vehicle, mass=vehicle.mass * scale_mass,
                      thrust_constant=vehicle.thrust_constant * scale_k_t)
    return vehicle, replace(gains, k_r=gains.k_r * scale_k_r, k_p=gains.k_p * scale_k_p)


def test_the_design_hash_covers_the_whole_vehicle_the_gains_and_the_attitude_set():
    from dataclasses import replace

    from derg_ros.core.params import AttitudeSet, ErgParams
    from derg_ros.design.store import design_inputs, inputs_hash
    vehicle, gains = _variant()
    base = inputs_hash(design_inputs(vehicle, gains, ErgParams()))
    changed = [
        (replace(vehicle, arm_length=vehicle.arm_length * 0.5), gains, ErgParams()),
        (replace(vehicle, inertia=vehicle.inertia * 1.1), gains, ErgParams()),
        (replace(vehicle, torque_constant=vehicle.torque_constant * 2), gains, ErgParams()),
        (vehicle, replace(gains, k_r=gains.k_r * 0.5), ErgParams()),
        (vehicle, replace(gains, k_omega=gains.k_omega * 0.5), ErgParams()),
        (vehicle, gains, ErgParams(attitude_set=AttitudeSet(tilt_error=0.5))),
        (vehicle, gains, ErgParams(attitude_set=None))]
    hashes = {inputs_hash(design_inputs(*c)) for c in changed}
    assert base not in hashes and len(hashes) == len(changed)


@pytest.mark.parametrize('variant, strategy', [({'scale_k_r': 0.5}, 'opt_inv'),
                                               ({'scale_k_p': 2.0, 'scale_k_t': 0.97},
                                                'opt_inv'),
                                               ({'scale_k_r': 0.5}, 'trad_lyap')])
def test_a_vehicle_the_design_does_not_cover_is_refused_naming_what_failed(variant, strategy):
    from derg_ros.core.params import ErgParams
    from derg_ros.design.store import designed_governor
    vehicle, gains = _variant(**variant)
    with pytest.raises(ConfigError, match=rf'does not cover this vehicle.*{strategy}: \d+ of '
                                          r'\d+ starts .* leave \[0, 3.5\] V') as err:
        designed_governor(vehicle, gains, ErgParams(dsm=strategy))
    assert '\n' not in str(err.value)
    # NF-only claims no certificate: it is solved and flown, not refused
    gov = designed_governor(vehicle, gains, ErgParams(constant_delta=2.8))
    assert gov.erg.constant_delta == 2.8


def test_a_heavier_vehicle_is_solved_checked_and_flown():
    from derg_ros.core.params import ErgParams
    from derg_ros.design.store import _CHECKED, design_inputs, designed_governor, inputs_hash
    vehicle, gains = _variant(scale_mass=1.2)
    gov = designed_governor(vehicle, gains, ErgParams())
    inputs = design_inputs(vehicle, gains, ErgParams())
    check = _CHECKED[inputs_hash({k: v for k, v in inputs.items() if k != 's_a'})]
    assert set(check) == {'trad_lyap', 'opt_lyap', 'opt_inv'}
    assert all(row['left_limits'] == 0 and row['in_set'] > 100 for row in check.values())
    assert gov.design.thrust_limits[1] > 0


def test_every_shipped_design_carries_a_passed_check():
    from derg_ros.design.store import shipped_designs
    shipped = shipped_designs()
    assert sorted(path.stem for path, _ in shipped.values()) == [
        'cf2x_L250', 'cf2x_P250', 'cf2x_T350', 'crazyflie', 'fig12', 'fig13']
    for path, record in shipped.values():
        assert set(record['check']) == {'trad_lyap', 'opt_lyap', 'opt_inv'}, path
        assert all(row['left_limits'] == 0 for row in record['check'].values()), path


def test_derg_design_write_refuses_a_design_that_fails_the_check(tmp_path, capsys):
    import yaml

    from derg_ros.tools.derg_design import main as derg_design
    data = load_yaml(ROOT / 'config' / 'crazyflie.yaml')
    data['control']['k_r'] = [0.5 * k for k in data['control']['k_r']]
    bad = tmp_path / 'soft_attitude.yaml'
    bad.write_text(yaml.safe_dump(data))
    assert derg_design([str(bad), '--write', '--out', str(tmp_path / 'design')]) == 1
    err = capsys.readouterr().err
    assert 'not written' in err and 'opt_inv:' in err
    assert not (tmp_path / 'design' / 'soft_attitude.yaml').exists()
    good = tmp_path / 'crazyflie.yaml'
    good.write_text((ROOT / 'config' / 'crazyflie.yaml').read_text())
    assert derg_design([str(good), '--write', '--out', str(tmp_path / 'design')]) == 0
    assert (tmp_path / 'design' / 'crazyflie.yaml').exists()


# --- a state that does not match its applied reference ----------------------------------
def _outside_limits_after(loop, t0: float) -> float:
    """The largest commanded motor voltage beyond [U_min, U_max] [V] after time t0 of the
    loop's record (the PSC recomputed from the recorded states and references)."""
    import numpy as np

    from derg_ros.core.control import pre_stabilizing_control
    t = np.array(loop.record['t']) - loop.start
    x, v = np.array(loop.record['x'])[t > t0], np.array(loop.record['v'])[t > t0]
    u = pre_stabilizing_control(x, v, loop.controller).voltages
    vehicle = loop.scenario.vehicle
    return float(max(u.max() - vehicle.motor_voltage_max, vehicle.motor_voltage_min - u.min(),
                     0.0))


@pytest.fixture
def ros():
    import rclpy
    rclpy.init()
    yield
    rclpy.try_shutdown()


def test_a_teleported_vehicle_re_anchors_its_agent_and_flies_within_its_limits(tmp_path, ros):
    """Mid-swap both vehicles are put back at their starts (a restarted simulator, a reset
    vehicle): each agent holds while it confirms the new state, then re-anchors p^v at it
    and flies on within the motor limits, without a collision."""
    import numpy as np
    from harness import SwarmLoop, swap_scenario

    from derg_ros.core.model import hover_state
    from derg_ros.core.reanchor import REANCHOR_CONFIRMATIONS
    from derg_ros.runtime.agent import HOLD_STATE_OUTSIDE_SET
    loop = SwarmLoop(swap_scenario(tmp_path))
    try:
        loop.run(1.5)
        before = loop.v.copy()
        starts = loop.scenario.initial_references()
        assert np.linalg.norm(before[:, :3] - starts[:, :3], axis=-1).min() > 1.0
        loop.x = hover_state(starts[:, :3], starts[:, 3])       # the teleport
        t_jump = loop.clock.t - loop.start
        loop.run(8.0)
        t = np.array(loop.record['t']) - loop.start
        hold = np.array(loop.record['hold'])
        v = np.array(loop.record['v'])
        after = t > t_jump
        confirming = after & (hold == HOLD_STATE_OUTSIDE_SET).any(axis=1)
        assert confirming.sum() >= REANCHOR_CONFIRMATIONS - 2     # held while confirming
        settled = np.flatnonzero(after)[REANCHOR_CONFIRMATIONS + 2]
        np.testing.assert_allclose(v[settled, :, :3], starts[:, :3], atol=0.02)  # re-anchored
        assert all(n.runtime.reanchor.done == 1 for n in loop.nodes)
        assert _outside_limits_after(loop, t_jump + 0.05) == 0.0
        assert loop.pair_distance().min() > 2 * 0.08
        np.testing.assert_allclose(loop.x[:, 0], [2.0, -2.0], atol=0.1)   # and arrives
    finally:
        loop.destroy()


@pytest.mark.integration
def test_a_vehicle_teleported_in_the_batched_simulator_re_anchors_as_the_agent_does():
    """The offline twin of the test above: swarm3's agent 1 moved 1.8 m by hand at 2 s.
    Without the re-anchor the PSC drives it back at its still v from outside the certified
    set: the motors saturate and it crashes into the wall. With it, v is re-anchored after
    the confirmations and the vehicle flies within the motor limits from 50 ms after the
    jump to its goal, every agent arriving."""
    import numpy as np

    from derg_ros.config.scenario import load_scenario
    from derg_ros.core.model import hover_state
    from derg_ros.core.reanchor import REANCHOR_CONFIRMATIONS
    from derg_ros.design.store import designed_governor
    from derg_ros.sim.batch import Teleport
    from derg_ros.sim.simulator import simulate_batch

    sc = load_scenario(ROOT / 'config' / 'scenarios' / 'swarm3.yaml')
    gov = designed_governor(sc.vehicle, sc.gains, sc.erg, agent_constraints=True,
                            agents_are_cylinders=sc.agents_are_cylinders,
                            reference_filter=sc.reference_filter)
    v0 = sc.initial_references()[None]
    offset = np.zeros((1, sc.n_agents, 3))
    offset[0, 0] = [1.5, 1.0, 0.0]
    runs = {}
    for reanchor in (False, True):
        runs[reanchor] = simulate_batch(
            hover_state(v0[..., :3], v0[..., 3]), v0, lambda t: sc.reference_at(t)[None],
            sc.goal_times(), sc.world, gov, sc.duration, radio=sc.radio, record=True,
            teleports=[Teleport(2.0, offset)], reanchor=reanchor)
    lo, hi = sc.vehicle.motor_voltage_min, sc.vehicle.motor_voltage_max
    held, _ = runs[False]
    assert held.crashed[0, 0] and held.u_max[0] > hi + 1.0         # what the hold does
    stats, rec = runs[True]
    jump = int(round(2.0 / sc.erg.dt))
    assert np.abs(rec['v'][jump + REANCHOR_CONFIRMATIONS, 0, 0, :3]
                  - rec['x'][jump + REANCHOR_CONFIRMATIONS, 0, 0, :3]).max() < 0.05
    after = rec['u'][jump + int(round(0.05 / sc.erg.dt)):]
    assert lo - 1e-9 <= after.min() and after.max() <= hi + 1e-9
    assert not stats.crashed.any() and not stats.unstable.any()
    assert stats.final_error.max() < 0.05 and stats.min_wall_clearance[0] > 0


def test_one_spoofed_odometry_sample_never_moves_p_v(tmp_path, ros):
    import numpy as np
    from harness import SwarmLoop, swap_scenario

    from derg_msgs_py.stream_codecs import odometry_values
    from derg_ros.core.reanchor import REANCHOR_CONFIRMATIONS

    def spoof(loop):
        # every few ticks one sample 100 m away: never REANCHOR_CONFIRMATIONS in a row
        if loop.ticks % (REANCHOR_CONFIRMATIONS // 2) == 0 and loop.ticks > 100:
            node = loop.nodes[0]
            x = loop.x[0].copy()
            x[0] += 100.0
            node.odom.put(node.odom_codec.encode(odometry_values(x[None])[0],
                                                 loop.clock.t))

    loop = SwarmLoop(swap_scenario(tmp_path))
    try:
        loop.run(7.0, spoof)
        v = np.array(loop.record['v'])
        assert np.abs(v[:, 0, 0]).max() < 5.0
        assert loop.nodes[0].runtime.reanchor.done == 0
        assert loop.pair_distance().min() > 2 * 0.08
    finally:
        loop.destroy()


def test_sim_world_flies_no_p_v_its_vehicle_is_far_from_and_holds_it_where_it_is(ros):
    import numpy as np
    from harness import FakeClock, FakeStream
    from rclpy.parameter import Parameter

    from derg_msgs_py.stream_codecs import reference_values
    from derg_ros.core.plausibility import STATE_OUTSIDE
    from derg_ros.nodes.sim_world import SimWorld
    sim = SimWorld([Parameter('scenario', value=str(ROOT / 'config' / 'scenarios' /
                                                     'fig12.yaml'))])
    try:
        clock = FakeClock(sim.guard.stamp[0] + 2.0)    # past the resync: no jump test
        sim.now_s = clock
        sim.pv_in = [FakeStream() for _ in sim.ids]
        start = sim.v[0].copy()

        def offer(v):
            sim.pv_in[0].put(sim.pv_codec.encode(reference_values(np.asarray(v, float)),
                                                 clock.t))
            sim.read_references()
            clock.t += 0.002
            return sim.v[0].copy()

        far = start + [4.0, 0.0, 0.0, 0.0]            # the p^v of a swarm before a restart
        np.testing.assert_array_equal(offer(far), start)
        assert sim.guard.refusals == {STATE_OUTSIDE: 1}
        near = start + [0.3, 0.0, 0.0, 0.0]
        np.testing.assert_array_equal(offer(near), near)      # inside the set: flown
        sim.x[0, 0:3] += [3.0, 0.0, 0.0]                       # the vehicle is moved away
        here = sim.x[0, 0:3].copy()
        held = offer(near + [0.01, 0.0, 0.0, 0.0])
        np.testing.assert_allclose(held[:3], here)          # held at its own position
        assert sim.guard.refusals[STATE_OUTSIDE] == 2
        np.testing.assert_array_equal(offer(held + [0.01, 0, 0, 0]), held + [0.01, 0, 0, 0])
    finally:
        sim.destroy_node()


# --- two sources for one agent id ---------------------------------------------------------
@pytest.mark.parametrize('which', ['sim_world', 'radio_bridge'])
def test_two_sources_for_one_agent_id_are_named_by_sim_world_and_radio_bridge(ros, which):
    import time

    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter

    from derg_msgs_py import pv_topic
    from derg_msgs_py.qos import STATE_QOS
    from derg_ros.nodes.radio_bridge import RadioBridge
    from derg_ros.nodes.sim_world import SimWorld
    make = SimWorld if which == 'sim_world' else RadioBridge
    node = make([Parameter('scenario', value=str(ROOT / 'config' / 'scenarios' /
                                                 'fig12.yaml'))])
    said = []

    class Status:
        def say(self, state, detail, level=None):
            said.append((state, detail))

    node.status_publisher = Status()
    first = rclpy.create_node('derg_agent', namespace='/cf2')
    second = rclpy.create_node('derg_agent', namespace='/cf2')
    pubs = [n.create_publisher(PoseStamped, pv_topic(2), STATE_QOS) for n in (first, second)]
    try:
        node.sources.check()
        end = time.monotonic() + 10.0
        while not node.sources.found and time.monotonic() < end:
            time.sleep(0.1)
            node.sources.check()
        assert node.sources.found == {'cf2': ['/cf2/derg_agent', '/cf2/derg_agent']}
        assert said[-1] == ('duplicate', 'cf2: /cf2/derg_agent, /cf2/derg_agent')
        second.destroy_publisher(pubs[1])
        end = time.monotonic() + 10.0
        while node.sources.found and time.monotonic() < end:
            time.sleep(0.1)
            node.sources.check()
        assert node.sources.found == {} and 'cf2' in node.sources.ever   # still listed
        assert said[-1] == ('duplicate', 'cf2: /cf2/derg_agent, /cf2/derg_agent')
    finally:
        first.destroy_node()
        second.destroy_node()
        node.destroy_node()


# --- the ground is the default floor --------------------------------------------------------
def test_a_scenario_without_a_floor_gets_the_ground_and_a_goal_below_it_is_clamped(tmp_path,
                                                                                     ros):
    import numpy as np
    from harness import FakeClock, make_agent, swap_scenario

    from derg_ros.core.admissible import admissible_reference
    from derg_ros.core.world import parse_world
    ground = parse_world({'walls': [{'normal': [1.0, 0.0, 0.0], 'offset': 4.8}]})
    np.testing.assert_allclose(ground.wall_normals[-1], [0.0, 0.0, -1.0])
    assert ground.wall_offsets[-1] == 0.0
    assert parse_world(None).n_walls == 1                     # no world at all: the ground
    assert parse_world({'floor': 'none'}).n_walls == 0        # said otherwise
    assert parse_world({'floor': None}).n_walls == 0
    cube = parse_world({'walls': [{'normal': [0.0, 0.0, -1.0], 'offset': 8.0}]})
    assert cube.n_walls == 1                                   # a floor given as a wall
    agent = make_agent(swap_scenario(tmp_path), 1, FakeClock())
    try:
        accepted, message = agent.runtime.set_goal(np.array([0.0, 0.0, -2.44, 0.0]))
        assert accepted and 'outside wall 4' in message
        goal = admissible_reference(agent.runtime.r, agent.runtime.settings.world,
                                    agent.runtime.governor)
        assert goal[2] >= 0.08                                 # clamped above the ground
    finally:
        agent.destroy_node()


# --- a silent neighbour is named -------------------------------------------------------------
def test_a_silent_neighbour_is_named_in_the_diagnostics_and_the_summary(tmp_path, ros):
    """Agent 2's shared p^v stops at 1 s, its last rows still forwarded with their old
    stamp (a dead agent process: radio_bridge keeps its last p^v): agent 1 holds on stale
    neighbour data and names agent 2 and how long it has been silent."""
    import numpy as np
    from harness import SwarmLoop, swap_scenario

    from derg_msgs_py.codecs import DIAGNOSTIC_FIELDS
    from derg_ros.runtime.agent import HOLD_NEIGHBOURS
    from derg_ros.tools.log_figures import long_holds
    loop = SwarmLoop(swap_scenario(tmp_path))
    diag = []

    def freeze(loop):
        t = loop.clock.t - loop.start
        if loop.frozen is None and t >= 1.0:
            loop.frozen = (np.full(2, loop.clock.t), loop.v[:, :3].copy())
        if loop.nodes[0].runtime.last_output is not None:
            diag.append((t, loop.nodes[0].diagnostics_values(loop.clock.t)))

    try:
        loop.run(3.0, freeze)
    finally:
        loop.destroy()
    t = np.array([d[0] for d in diag])
    rows = np.array([d[1] for d in diag])
    hold = rows[:, DIAGNOSTIC_FIELDS.index('hold')]
    who = rows[:, DIAGNOSTIC_FIELDS.index('silent_neighbour')]
    silent_for = rows[:, DIAGNOSTIC_FIELDS.index('silent_for')]
    late = t > 1.5
    assert (hold[late] == HOLD_NEIGHBOURS).all()
    assert (who[late] == 2).all() and (who[t < 0.9] == 0).all()
    np.testing.assert_allclose(silent_for[late], t[late] - 1.0, atol=0.02)
    holds = long_holds([(t, hold, who)], [1])
    assert holds[0]['silent_neighbours'] == [2] and holds[0]['until_end']
