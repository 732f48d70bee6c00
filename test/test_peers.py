"""The peers of derg_ros.peers (issue 18): the CBF-QP and BVC filters against hand-derived
values, their QPs against a real QP solver (Clarabel through qpsolvers), the
reference-level guarantee of the CBF-QP as a property, and their selection everywhere."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from derg_ros import governor as governor_module
from derg_ros.campaign.paper import FILTER_SETTINGS, settings_of_filters
from derg_ros.config import FILTERS, ErgParams, FilterParams, load_vehicle_config
from derg_ros.config_io import ConfigError, config_dir
from derg_ros.governor import governor_step
from derg_ros.governor_constants import FILTER_CODES, designed_governor
from derg_ros.model import hover_state
from derg_ros.navigation import NeighbourSet
from derg_ros.peers.bvc import buffered_cell_rows_into
from derg_ros.peers.cbf import cbf_si_rows_into, nominal_velocity_into
from derg_ros.projection import PROJECTION_EXACT, PROJECTION_FREE, project_step_into
from derg_ros.scenario import load_scenario
from derg_ros.simulator import simulate_batch
from derg_ros.world import World, pack_world

DT = 0.002


@functools.cache
def vehicle_and_gains():
    return load_vehicle_config(config_dir() / 'crazyflie.yaml')


@functools.cache
def peer_governor(name: str, *, s_a: float = 0.5, cylinders: bool = False, **filter_args):
    vehicle, gains = vehicle_and_gains()
    return designed_governor(vehicle, gains, ErgParams(dsm='opt_inv', kappa_s=6.0, s_a=s_a),
                             agent_constraints=True, agents_are_cylinders=cylinders,
                             reference_filter=FilterParams(name, **filter_args))


def one_wall(offset: float) -> World:
    """The wall x <= offset (c_hat = +x)."""
    return World(np.array([[1.0, 0.0, 0.0]]), np.array([offset]), np.zeros((0, 3)),
                 np.zeros(0), np.zeros(0, bool))


def no_neighbours() -> NeighbourSet:
    return NeighbourSet(np.zeros((1, 3)), np.zeros(1, bool))


def test_filter_codes_match_the_kernel():
    assert FILTER_CODES == {'derg': governor_module.FILTER_DERG, 'nf': governor_module.FILTER_NF,
                            'cbf_si': governor_module.FILTER_CBF_SI,
                            'bvc': governor_module.FILTER_BVC}
    assert set(FILTERS) == set(FILTER_SETTINGS)
    assert settings_of_filters('derg,cbf_si') == ('2a', '2b', 'cbf_si')
    with pytest.raises(ValueError, match='orca'):
        settings_of_filters('orca')
    with pytest.raises(ConfigError, match='cbf_gain'):
        FilterParams('cbf_si', cbf_gain=0.0)
    with pytest.raises(ConfigError, match='not one of'):
        FilterParams('cbf')


def test_cbf_si_slows_to_gamma_h_at_a_wall():
    """Hand-derived: goal beyond a wall 1 m ahead. The wall's barrier h = d - R_a - x - delta
    allows u_x <= gamma h; away from it u = u_nom (2.8 m/s towards the goal)."""
    gov = peer_governor('cbf_si', cbf_gain=2.0)
    r_a, delta = gov.vehicle.radius, gov.erg.walls.delta
    x0 = hover_state(np.zeros((1, 3)))
    v = np.zeros((1, 4))
    r = np.array([[5.0, 0.0, 0.0, 0.0]])
    for wall, expect in ((1.0, 2.0 * (1.0 - r_a - delta)), (20.0, 2.8)):
        out = governor_step(x0, v, r, one_wall(wall), gov, neighbours=no_neighbours(),
                            goal_admissible=True)
        u = (out.v[0, :3] - v[0, :3]) / DT
        np.testing.assert_allclose(u, [expect, 0.0, 0.0], rtol=1e-9, atol=1e-12)


def test_cbf_si_squared_barrier_of_an_obstacle():
    """h = ||p - o||^2 - D^2 gives n^T u >= -gamma (d^2 - D^2) / (2 d); heading straight at
    the obstacle the filtered speed is exactly that."""
    gov = peer_governor('cbf_si', cbf_gain=3.0)
    o, radius = np.array([1.5, 0.0, 0.0]), 0.8
    world = World(np.zeros((0, 3)), np.zeros(0), o[None], np.array([radius]),
                  np.zeros(1, bool))
    reach = radius + gov.vehicle.radius + gov.erg.obstacles.delta
    out = governor_step(hover_state(np.zeros((1, 3))), np.zeros((1, 4)),
                        np.array([[6.0, 0.0, 0.0, 0.0]]), world, gov,
                        neighbours=no_neighbours(), goal_admissible=True)
    speed = out.v[0, 0] / DT
    assert speed == pytest.approx(3.0 * (1.5 ** 2 - reach ** 2) / (2 * 1.5), rel=1e-9)
    assert speed < 2.8                                  # the barrier is active


def test_bvc_keeps_the_reference_in_the_buffered_cell():
    """Agent at 0, neighbour at (1, 0, 0), goal beyond it: the reference stops at the
    buffered bisector x = 1/2 - R_a (reached from below, never passed)."""
    gov = peer_governor('bvc')
    r_a = gov.vehicle.radius
    x = hover_state(np.zeros((1, 3)))
    v = np.zeros((1, 4))
    r = np.array([[3.0, 0.0, 0.0, 0.0]])
    neighbours = NeighbourSet(np.array([[[1.0, 0.0, 0.0]]]), np.ones((1, 1), bool))
    empty = World(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0),
                  np.zeros(0, bool))
    xs = []
    for _ in range(400):
        v = governor_step(x, v, r, empty, gov, neighbours=neighbours, goal_admissible=True).v
        xs.append(v[0, 0])
    assert max(xs) == pytest.approx(0.5 - r_a, abs=1e-12)
    assert np.all(np.diff(xs) >= -1e-15)
    assert xs[0] == pytest.approx(2.8 * DT, rel=1e-9)   # the streamed setpoint, u_nom dt


def clarabel_least_distance(u_nom: np.ndarray, normals: np.ndarray, bounds: np.ndarray
                            ) -> np.ndarray:
    """min ||u - u_nom||^2 s.t. normals u >= bounds, by Clarabel through qpsolvers."""
    qpsolvers = pytest.importorskip('qpsolvers')
    from scipy import sparse

    return qpsolvers.solve_qp(sparse.eye(3, format='csc'), -u_nom,
                              sparse.csc_matrix(-normals), -bounds, solver='clarabel',
                              tol_feas=1e-11, tol_gap_abs=1e-11, tol_gap_rel=1e-11)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), kind=st.sampled_from(['cbf_si', 'bvc']))
def test_the_peers_qp_is_the_real_qp_solution(seed, kind):
    """The compiled least-distance projection of each peer's constraint rows equals the QP
    solved by Clarabel, on random worlds near many constraints."""
    rng = np.random.default_rng(seed)
    gov = peer_governor(kind, s_a=0.3)
    world = World(np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]]),
                  rng.uniform(0.3, 1.5, 4), rng.uniform(-2, 2, (3, 3)), rng.uniform(0.1, 0.4, 3),
                  np.zeros(3, bool))
    packed = pack_world(world)
    p = rng.uniform(-0.2, 0.2, 3)
    neighbours = np.zeros((4, 5))
    neighbours[:, :3] = p + rng.normal(0, 1.0, (4, 3))
    neighbours[:, 3] = 1.0
    neighbours[:, 4] = rng.uniform(0, 0.05, 4)
    size = 4 + 3 + 4
    h, n, m, s = np.empty(size), np.empty((size, 3)), np.empty(size), np.empty(size)
    u = np.empty(3)
    nominal_velocity_into(p, p + rng.normal(0, 3, 3), 2.8, 0.05, u)
    if kind == 'cbf_si':
        count = cbf_si_rows_into(p, packed.walls[0], packed.obstacles[0], neighbours,
                                 gov.constants, h, n, m, s)
    else:
        count = buffered_cell_rows_into(p, packed.walls[0], packed.obstacles[0], neighbours,
                                        gov.constants, h, n, m, s)
    want = clarabel_least_distance(u.copy(), n[:count], -np.maximum(h[:count], 0.0))
    code = project_step_into(u, h, n, m, s, count)
    assert code in (PROJECTION_FREE, PROJECTION_EXACT)
    np.testing.assert_allclose(u, want, atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_cbf_si_keeps_every_reference_barrier_nonnegative(seed):
    """The CBF-QP's guarantee is at the reference level: three references filtered together
    (each seeing the others' current p^v), with random goals through each other and an
    obstacle, never leave {h >= 0} (walls, obstacle, pairs at 2 R_a + 2 S_a + delta)."""
    rng = np.random.default_rng(seed)
    gov = peer_governor('cbf_si', s_a=0.3, cbf_gain=float(rng.choice([1.0, 5.0, 20.0])))
    r_a = gov.vehicle.radius
    world = World(np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]]),
                  np.full(4, 3.0), np.zeros((1, 3)), np.array([0.5]), np.zeros(1, bool))
    starts = np.array([[-2.0, -1.5, 0.0], [0.0, 2.0, 0.0], [2.0, -1.5, 0.0]])
    starts[:, 2] = rng.uniform(-0.3, 0.3, 3)
    v = np.concatenate([starts, np.zeros((3, 1))], axis=1)
    goals = np.concatenate([-starts + rng.normal(0, 0.3, (3, 3)), np.zeros((3, 1))], axis=1)
    x = hover_state(starts)
    pair_floor = 2 * r_a + 2 * 0.3 + gov.erg.agents.delta
    for _ in range(1500):
        nb = np.zeros((3, 2, 5))
        for i in range(3):
            others = [k for k in range(3) if k != i]
            nb[i, :, :3], nb[i, :, 3] = v[others, :3], 1.0
        v = governor_step(x, v, goals, world, gov, neighbours=nb).v.copy()
        d = np.linalg.norm(v[:, None, :3] - v[None, :, :3], axis=-1)[np.triu_indices(3, 1)]
        assert d.min() >= pair_floor - 1e-9
        assert np.all(np.linalg.norm(v[:, :3], axis=1) >= 0.5 + r_a + gov.erg.obstacles.delta
                      - 1e-9)
        assert np.all(np.abs(v[:, :2]) <= 3.0 - r_a - gov.erg.walls.delta + 1e-9)


def test_peers_hold_on_bad_input_and_stale_data():
    """A NaN goal or a hold (stale neighbours) keeps v, as the D-ERG does."""
    for name in ('cbf_si', 'bvc'):
        gov = peer_governor(name)
        x = hover_state(np.zeros((2, 3)))
        v = np.array([[0.1, 0.2, 0.3, 0.0], [0.1, 0.2, 0.3, 0.0]])
        r = np.array([[np.nan, 0.0, 0.0, 0.0], [4.0, 0.0, 0.0, 0.0]])
        out = governor_step(x, v, r, one_wall(10.0), gov,
                            neighbours=NeighbourSet(np.zeros((2, 1, 3)), np.zeros((2, 1), bool)),
                            hold=np.array([False, True]))
        np.testing.assert_array_equal(out.v, v)
        assert np.all(out.delta == 0.0)


def head_on(name: str):
    gov = peer_governor(name, s_a=1.2)
    walls = World(np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1],
                            [0, 0, -1]]), np.full(6, 8.0), np.zeros((0, 3)), np.zeros(0),
                  np.zeros(0, bool))
    starts = np.array([[[-4.0, 0, 0], [4, 0, 0.1]]])
    r = np.concatenate([np.array([[[4.0, 0, 0], [-4, 0, 0]]]), np.zeros((1, 2, 1))], -1)
    v0 = np.concatenate([starts, np.zeros((1, 2, 1))], -1)
    return simulate_batch(hover_state(starts), v0, lambda t: r, np.array([0.0]), walls, gov,
                          12.0, record=True), gov


def test_head_on_swap_through_the_closed_loop():
    """Two agents swap through each other on the 12-state physics: the CBF-QP keeps its
    references 2 R_a + 2 S_a apart (shared p^v at 100 Hz, stale-data margins); BVC keeps the
    references in cells built from positions; both reach their goals."""
    (stats, rec), gov = head_on('cbf_si')
    pv = rec['v'][:, 0, :, :3]
    gap = np.linalg.norm(pv[:, 0] - pv[:, 1], axis=-1)
    assert gap.min() >= 2 * gov.vehicle.radius + 2 * 1.2 - 1e-9
    assert np.all(stats.final_error < 0.05)
    (stats, rec), _ = head_on('bvc')
    assert np.all(stats.final_error < 0.05)
    assert not stats.unstable.any()


def test_selection_in_scenarios_and_the_node_rules():
    """``filter:`` / ``--filter`` reaches the scenario; BVC shares positions (the radio
    becomes decentralized, the start spacing stays that of 2 R_a + 2 S_a)."""
    path = config_dir() / 'scenarios' / 'fig12.yaml'
    assert load_scenario(path).reference_filter.name == 'derg'
    scenario = load_scenario(path, reference_filter='bvc')
    assert scenario.reference_filter.name == 'bvc'
    assert scenario.radio.policy == 'decentralized'
    with pytest.raises(ConfigError, match='--filter'):
        load_scenario(path, reference_filter='orca')
