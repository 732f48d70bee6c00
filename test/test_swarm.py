"""Swarm D-ERG: Figs. 12-13, radio and stale data, two-agent property test, bad input."""

import dataclasses

import numpy as np
import pytest
from conftest import SCENARIOS, run_scenario
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from derg_ros.campaign import CampaignParams, PlacementError, place_cell, prepare_chunk
from derg_ros.config.scenario import load_scenario
from derg_ros.core.checks import ConfigError
from derg_ros.core.model import hover_state
from derg_ros.core.world import World
from derg_ros.design.store import designed_governor
from derg_ros.radio.channel import RadioState
from derg_ros.radio.link import RadioParams, default_radius
from derg_ros.radio.receiver import worst_case_reference
from derg_ros.sim.simulator import simulate_batch


@pytest.mark.unit
def test_worst_case_reference_remark1():
    p_k = np.array([[2.0, 0.0, 1.0]])
    wc = worst_case_reference(p_k, np.array([0.0, 0.0, 1.0]), 0.5)
    np.testing.assert_allclose(wc, [[1.5, 0.0, 1.0]])
    assert default_radius(1.5, 0.08, 0.8) == pytest.approx(1.5 + 0.16 + 3.2)


@pytest.mark.unit
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), uniform=st.booleans(), cylinder=st.booleans())
def test_running_minima_are_bit_for_bit_those_of_every_distance(seed, uniform, cylinder):
    """The simulator's cheaper pair minimum (one square root per world) equals the minimum
    of every pair distance exactly; the compiled obstacle clearances (9), per-world
    layouts and cylinders included, equal the definition written out here."""
    from derg_ros.core.world import norm, obstacle_clearance
    from derg_ros.sim.batch import pair_distances

    rng = np.random.default_rng(seed)
    m, n, o = 3, 5, 4
    p = rng.uniform(-3, 3, (m, n, 3))
    radii = np.full((m, 1, o), 0.8) if uniform else rng.uniform(0.2, 1.0, (m, 1, o))
    world = World(np.zeros((0, 3)), np.zeros(0), rng.uniform(-3, 3, (m, 1, o, 3)), radii,
                  np.broadcast_to(rng.random(o) < 0.5, (m, 1, o)))
    gap = p[:, :, None] - p[:, None]
    squared = gap[..., 0] * gap[..., 0] + gap[..., 1] * gap[..., 1]   # in the kernel's order
    if not cylinder:
        squared = squared + gap[..., 2] * gap[..., 2]
    every = np.where(np.eye(n, dtype=bool), np.inf, np.sqrt(squared)).min(axis=(-1, -2))
    assert np.array_equal(pair_distances(p, cylinder), every)
    if cylinder:
        gap = gap[..., :2]
    by_norm = np.where(np.eye(n, dtype=bool), np.inf, norm(gap)).min(axis=(-1, -2))
    np.testing.assert_allclose(pair_distances(p, cylinder), by_norm, rtol=1e-15, atol=0)
    p[1, 2] = np.nan                                      # numpy's min: NaN propagates
    assert np.isnan(pair_distances(p, cylinder)[1]) and np.isfinite(
        pair_distances(p, cylinder)[[0, 2]]).all()
    diff = p[:, :, None, :] - world.obstacle_centers                 # (m, n, o, 3)
    diff[..., 2] = np.where(world.obstacle_is_cylinder, 0.0, diff[..., 2])
    by_hand = np.sqrt((diff ** 2).sum(-1)) - radii - 0.08
    np.testing.assert_allclose(obstacle_clearance(p, world, 0.08), by_hand, rtol=0,
                               atol=1e-12)


@pytest.mark.unit
def test_instability_is_the_firmware_tumble_check():
    """Tilted past 60 deg for up to 1 s and back is a hard turn, not an instability; longer
    is (the Crazyflie supervisor's tumble check); a flip past 85 deg, a speed over 10 m/s or
    a non-finite state is at once. The recorded-trajectory rule gives the same verdicts."""
    from derg_ros.core.instability import tilted_time_after, unstable_along, unstable_now
    from derg_ros.core.verdicts import TUMBLE_TIME

    dt = 0.002
    t = dt * np.arange(1, 1001)                               # 2 s
    x = np.zeros((len(t), 4, 12))
    x[:, 1, 3] = np.deg2rad(70.0)                               # 2 s at 70 deg
    x[:, 2, 3] = np.where(t <= 0.9, np.deg2rad(70.0), 0.0)      # 0.9 s at 70 deg, back
    x[:, 2, 3] += np.where((t > 1.0) & (t <= 1.9), np.deg2rad(70.0), 0.0)  # and again
    x[500, 3, 6] = 11.0                                         # one sample at 11 m/s
    fallen = unstable_along(t, x)
    assert fallen[-1].tolist() == [False, True, False, True]
    late = int(np.argmax(fallen[:, 1]))
    assert t[late] == pytest.approx(TUMBLE_TIME + dt)           # first sample past 1 s
    assert fallen[500, 3] and not fallen[499, 3]
    assert not fallen[:, [0, 2]].any()          # level; two 0.9 s tilts: the timer restarts
    assert (np.diff(fallen.astype(int), axis=0) >= 0).all()     # a fall is never undone
    held = tilted_time_after(np.array([0.5, 0.5]), np.deg2rad([70.0, 50.0]), dt)
    np.testing.assert_allclose(held, [0.5 + dt, 0.0])           # past 60 deg: counts on
    assert unstable_now(np.zeros(2), np.zeros(2), np.array([True, False]),
                   np.array([True, False])).tolist() == [True, True]


@pytest.mark.unit
def test_radio_rate_delay_range_and_loss():
    dt = 0.002
    p = np.array([[[0.0, 0, 1], [1.0, 0, 1], [9.0, 0, 1]]])
    radio = RadioState(RadioParams(delay=0.02), p, dt, radius=3.0)
    moved = p.copy()
    for k in range(100):
        moved[0, 1, 0] = 1.0 + 0.01 * k
        radio.update(k * dt, moved, moved)
    t = 99 * dt
    # 100 Hz ticks (every 5 steps) delivering the point of 10 steps (20 ms) ago.
    assert radio.stamp[0, 0, 1] == pytest.approx(95 * dt - 0.02)
    assert radio.received[0, 0, 1, 0] == pytest.approx(1.0 + 0.01 * 85)
    # out of range: never heard beyond the initial point
    assert radio.stamp[0, 0, 2] == 0.0
    nb, hold = radio.neighbours(t, p[..., :3], 0.2, 3.0)
    assert nb.valid[0, 0, 1] and not nb.valid[0, 0, 2]
    np.testing.assert_allclose(nb.margin[0, 0, 1], 3.0 * (t - radio.stamp[0, 0, 1]))
    assert not hold.any()
    lossy = RadioState(RadioParams(loss=0.5, seed=3), p, dt, radius=3.0)
    delivered = 0
    for k in range(0, 5000, 1):
        before = lossy.stamp[0, 0, 1]
        lossy.update(k * dt, p, p)
        delivered += lossy.stamp[0, 0, 1] != before
    assert 400 < delivered < 600  # 1000 ticks, half lost


@pytest.mark.unit
@pytest.mark.parametrize('jitter', [0.005, 0.01])
def test_jitter_below_the_radio_period_is_not_rounded_up_to_it(jitter):
    """Sent at the 100 Hz ticks, a packet arrives at the first 2 ms step at or after
    send + U(0, jitter): its latency spreads over the steps up to jitter (mean about half
    of it plus half a step), and 5 ms and 10 ms of jitter differ. (A radio that delivered
    only at its ticks made both one whole 10 ms period.)"""
    dt = 0.002
    p = np.array([[[0.0, 0, 1], [1.0, 0, 1]]])
    radio = RadioState(RadioParams(jitter=jitter, seed=5), p, dt, radius=3.0)
    lags = []
    for k in range(1, 5001):
        t = k * dt
        before = radio.stamp[0, 0, 1]
        radio.update(t, p, p, stamps=np.array([[t, t]]))
        if radio.stamp[0, 0, 1] != before:
            lags.append(t - radio.stamp[0, 0, 1])
    lags = np.round(np.array(lags) / dt).astype(int)
    steps = int(np.ceil(jitter / dt - 1e-9))
    assert set(lags.tolist()) <= set(range(0, steps + 1)), sorted(set(lags.tolist()))
    assert len(set(lags.tolist())) >= steps                # spread, not one value
    assert np.mean(lags) * dt == pytest.approx(jitter / 2 + dt / 2, abs=0.6 * dt)
    assert len(lags) > 900                                 # of 1,000 ticks sent


@pytest.mark.unit
def test_silent_link_inside_range_holds():
    dt = 0.002
    p = np.array([[[0.0, 0, 1], [1.0, 0, 1]]])
    radio = RadioState(RadioParams(loss=0.0), p, dt, radius=3.0)
    radio.update(0.0, p, p)
    # the link dies: nothing is delivered after t = 0
    _, hold = radio.neighbours(0.2, p, 0.2, 3.0)
    assert hold.all()


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize('policy', ['distributed', 'decentralized'])
def test_fig12_no_collision(policy):
    scenario, result, summary = run_scenario('fig12', policy=policy)
    assert summary['collisions'] == 0
    assert result.pair_distance.min() >= 2 * scenario.vehicle.radius
    assert all(not a['unstable'] for a in summary['agents'])
    assert all(a['min_wall_clearance'] >= 0.0 for a in summary['agents'])
    assert all(a['final_error'] < 0.1 for a in summary['agents'])


@pytest.mark.integration
@pytest.mark.slow
def test_fig12_sharing_pv_settles_faster():
    _, _, dist = run_scenario('fig12', policy='distributed')
    _, _, dec = run_scenario('fig12', policy='decentralized')
    first_dist = max(a['settling_times'][0] for a in dist['agents'])
    first_dec = max(a['settling_times'][0] for a in dec['agents'])
    assert first_dist < first_dec


@pytest.mark.integration
@pytest.mark.slow
def test_fig13_no_collision_and_goals_reached():
    scenario, result, summary = run_scenario('fig13')
    assert summary['collisions'] == 0
    assert result.pair_distance.min() >= 2 * scenario.vehicle.radius
    assert summary['deadlocks'] == 0
    assert all(a['final_error'] < 0.1 for a in summary['agents'])


@pytest.mark.integration
@pytest.mark.slow
def test_fig13_with_20ms_delay_no_collision():
    scenario = load_scenario(SCENARIOS / 'fig13.yaml')
    scenario = dataclasses.replace(scenario, duration=60.0,
                                   radio=dataclasses.replace(scenario.radio, delay=0.02))
    from derg_ros.sim.simulator import simulate
    result = simulate(scenario)
    assert result.pair_distance.min() >= 2 * scenario.vehicle.radius


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6), st.floats(0.0, 0.04),
       st.floats(0.0, 0.3), st.integers(0, 99))
@pytest.mark.integration
@pytest.mark.slow
def test_two_agents_random_goals_and_delays_never_collide(goals, delay, loss, seed):
    base = load_scenario(SCENARIOS / 'fig12.yaml')
    gov = designed_governor(base.vehicle, base.gains, base.erg, agent_constraints=True)
    starts = np.array([[[-1.5, 0.0, 1.0], [1.5, 0.0, 1.0]]])
    g = np.array(goals).reshape(1, 2, 3) * np.array([1.0, 0.5, 0.3]) + [0, 0, 1.0]
    v0 = np.concatenate([starts, np.zeros((1, 2, 1))], axis=-1)
    r = np.concatenate([g, np.zeros((1, 2, 1))], axis=-1)
    stats, _ = simulate_batch(hover_state(starts), v0, lambda t: r if t > 0 else v0,
                              np.array([0.002]), World.empty(), gov, 5.0,
                              radio=RadioParams(delay=delay, loss=loss, seed=seed))
    assert stats.min_pair_distance[0] >= 2 * base.vehicle.radius


@pytest.mark.unit
def test_overlapping_starts_are_refused_with_agent_names(tmp_path):
    import yaml
    from conftest import ROOT
    data = yaml.safe_load((SCENARIOS / 'fig12.yaml').read_text())
    data['agents'][1]['start'] = list(data['agents'][0]['start'])
    data['agents'][1]['start'][0] += 0.05
    data['vehicle_config'] = str(ROOT / 'config' / 'crazyflie.yaml')
    path = tmp_path / 's.yaml'
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r'agents 1 and 2 start 0.050 m apart \(xy\)'):
        load_scenario(path)


@pytest.mark.unit
@pytest.mark.parametrize('spacing, zetas', [('margins', 1), ('spheres', 2)])
def test_placement_keeps_every_spacing_rule(spacing, zetas):
    """Starts and goals apart by 2 R_a + 2 S_a + zetas * zeta_a, clear of the obstacles'
    influence and of the walls' margins; obstacles' influence balls disjoint."""
    params, radius = CampaignParams(spacing=spacing), 0.08
    reach = params.obstacle_radius + radius + params.obstacles.zeta
    for seed in range(3):
        obstacles, starts, goals = place_cell(np.random.default_rng(seed), 21, 21, params,
                                              radius)
        assert obstacles.shape == (21, 3) and starts.shape == goals.shape == (21, 3)
        for points in (starts, goals):
            gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)
            gaps[np.diag_indices(21)] = np.inf
            assert gaps.min() >= 2 * radius + 2 * params.s_a + zetas * params.agents.zeta
            assert np.linalg.norm(points[:, None] - obstacles[None], axis=-1).min() >= reach
            assert np.abs(points).max() <= 8.0 - radius - params.walls.zeta
        gaps = np.linalg.norm(obstacles[:, None] - obstacles[None], axis=-1)
        gaps[np.diag_indices(21)] = np.inf
        assert gaps.min() >= 2 * reach
    with pytest.raises(ValueError, match="spacing 'x'"):
        place_cell(np.random.default_rng(0), 1, 1, CampaignParams(spacing='x'), radius)


@pytest.mark.unit
def test_impossible_placement_says_so():
    with pytest.raises(PlacementError, match='too dense'):
        place_cell(np.random.default_rng(0), 200, 200,
                   CampaignParams(attempts=200, restarts=2), 0.08)
    with pytest.raises(PlacementError, match=r"run 3 of cell \(200, 200\), spacing "
                                             r"'margins': cannot place .* too dense"):
        prepare_chunk('2a', (200, 200), [3], CampaignParams(attempts=50, restarts=1))


@pytest.mark.integration
@pytest.mark.slow
def test_fig11_wand_followed_formation_deforms_and_is_restored():
    scenario, result, summary = run_scenario('fig11')
    radius = scenario.vehicle.radius
    assert summary['collisions'] == 0
    assert result.pair_distance.min() >= 2 * radius
    assert all(a['min_wall_clearance'] >= 0.0 for a in summary['agents'])
    assert result.voltages.min() >= 0.0 and result.voltages.max() <= 3.5
    assert np.all(result.delta['delta'] >= 0.0)
    gap = np.linalg.norm(result.v[..., :3] - result.r[..., :3], axis=-1)   # (T, N)
    t = result.t
    # the wand pushes the right-hand slots past the x wall: the formation deforms there
    assert gap[(t > 4.0) & (t < 7.0)].max() > 0.2
    # the fast shake (16-18 s) outruns what the motors allow: p^v lags r
    assert gap[(t > 16.0) & (t < 18.0)].max() > 0.3
    # the wand rests from 19 s: the square is restored and followed
    assert all(a['final_error'] < 0.05 for a in summary['agents'])
    p_end = result.x[-1, :, :3]
    offsets = np.array([a.offset for a in scenario.agents])
    np.testing.assert_allclose(p_end - p_end.mean(axis=0), offsets - offsets.mean(axis=0),
                               atol=0.05)


@pytest.mark.unit
def test_formation_references_face_the_wand():
    from derg_ros.core.teleop import WandPath, formation_references
    wand = WandPath(np.array([0.0, 1.0]), np.array([[0.0, 0, 1], [1.0, 0, 1]]))
    np.testing.assert_allclose(wand.position_at(0.5), [0.5, 0.0, 1.0])
    np.testing.assert_allclose(wand.position_at(9.0), [1.0, 0.0, 1.0])
    r = formation_references(wand.position_at(0.0), np.array([[1.0, 0, 0], [0, -1.0, 0]]))
    np.testing.assert_allclose(r[:, :3], [[1.0, 0, 1], [0, -1.0, 1]])
    np.testing.assert_allclose(r[:, 3], [np.pi, np.pi / 2])
