"""The peers of derg_ros.core.peers (issue 18): the CBF-QP and BVC filters against hand-derived
values, their QPs against a real QP solver (Clarabel through qpsolvers), the
reference-level guarantee of the CBF-QP as a property, and their selection everywhere."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from derg_ros.campaign.paper import FILTER_SETTINGS, settings_of_filters
from derg_ros.config.files import config_dir
from derg_ros.config.scenario import load_scenario
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.core import derg_step as peer_step
from derg_ros.core.checks import ConfigError
from derg_ros.core.governor import governor_step
from derg_ros.core.governor_constants import FILTER_CODES, acceleration_box
from derg_ros.core.model import hover_state
from derg_ros.core.navigation import NEIGHBOUR_COLUMNS, NEIGHBOUR_VELOCITY, NeighbourSet
from derg_ros.core.params import FILTERS, ErgParams, FilterParams
from derg_ros.core.peers.bvc import buffered_cell_rows_into
from derg_ros.core.peers.cbf import cbf_si_rows_into, nominal_velocity_into
from derg_ros.core.peers.cbf_di import BOX_ROWS, cbf_di_reference_into, cbf_di_rows_into
from derg_ros.core.projection import (
    PROJECTION_EXACT,
    PROJECTION_FREE,
    PROJECTION_HELD,
    nearest_point_into,
    project_step_into,
)
from derg_ros.core.world import World, pack_world
from derg_ros.design.store import designed_governor
from derg_ros.radio.channel import RadioState
from derg_ros.radio.link import RadioParams
from derg_ros.radio.receiver import neighbour_rows
from derg_ros.sim.simulator import simulate_batch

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
    assert FILTER_CODES == {'derg': peer_step.FILTER_DERG, 'nf': peer_step.FILTER_NF,
                            'cbf_si': peer_step.FILTER_CBF_SI,
                            'bvc': peer_step.FILTER_BVC,
                            'cbf_di': peer_step.FILTER_CBF_DI,
                            'orca': peer_step.FILTER_ORCA}
    assert set(FILTERS) == set(FILTER_SETTINGS) | {'orca'}      # ORCA is planar: no campaign
    assert settings_of_filters('derg,cbf_si') == ('2a', '2b', 'cbf_si')
    with pytest.raises(ValueError, match='orca is planar'):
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


def test_cbf_di_braking_barrier_at_a_wall():
    """The second-order CBF's wall row, by hand: an agent 1 m from the wall x <= 1 flying
    at it at 2 m/s must keep -a_x >= b with b of the braking barrier
    h = sqrt(2 a_b (d - delta)) + d_dot; at rest far from it the row is implied by the box
    (only the box's 6 rows are written)."""
    gov = peer_governor('cbf_di')
    vehicle, c = gov.vehicle, gov.constants
    a_b = acceleration_box(vehicle)
    corner = np.array([a_b, a_b, a_b + vehicle.gravity])        # the worst corner
    assert vehicle.mass * np.linalg.norm(corner) == pytest.approx(vehicle.thrust_max)
    assert 5.3 < a_b < 5.45                                     # the Crazyflie: 5.38 m/s^2
    walls = pack_world(one_wall(1.0)).walls[0]
    none = np.zeros((0, 5))
    bounds, normals = np.empty(BOX_ROWS + 1), np.empty((BOX_ROWS + 1, 3))
    p, velocity = np.zeros(3), np.array([2.0, 0.0, 0.0])
    count = cbf_di_rows_into(p, velocity, walls, none, np.zeros((0, NEIGHBOUR_COLUMNS)), c,
                             bounds, normals)
    assert count == BOX_ROWS + 1
    np.testing.assert_array_equal(bounds[:BOX_ROWS], -a_b)
    d = 1.0 - vehicle.radius - gov.erg.walls.delta
    root = np.sqrt(2.0 * a_b * d)
    want = -5.0 * (root - 2.0) + a_b * 2.0 / root
    np.testing.assert_allclose(normals[BOX_ROWS], [-1.0, 0.0, 0.0])
    assert bounds[BOX_ROWS] == pytest.approx(want, rel=1e-12)
    far = cbf_di_rows_into(p, np.zeros(3), pack_world(one_wall(20.0)).walls[0], none,
                           np.zeros((0, NEIGHBOUR_COLUMNS)), c, bounds, normals)
    assert far == BOX_ROWS


@settings(max_examples=200, deadline=None)
@given(st.floats(0.05, 3.0), st.floats(-4.0, 2.0), st.floats(0.0, 0.4),
       st.floats(0.5, 20.0))
def test_the_braking_barrier_with_a_reaction_time(gap, closing, lag, gain):
    """The row of h = sqrt(2 alpha (d - D + tau d_dot)) + d_dot at a wall (d_ddot = n^T a,
    no tangential term): an acceleration on the bound gives dh/dt = -gamma h, checked by
    a central difference of h along (d, d_dot); with tau = 0 it is Wang et al.'s row of
    test_cbf_di_braking_barrier_at_a_wall, bit for bit."""
    from derg_ros.core.peers.cbf_di import braking_barrier_bound
    brake, reach = 5.38, 0.5
    d = reach + gap
    if not d - reach + lag * closing > 1e-3:
        return                                           # h's root is not smooth there

    def h(d: float, d_dot: float) -> float:
        return np.sqrt(2.0 * brake * (d - reach + lag * d_dot)) + d_dot

    b = braking_barrier_bound(d, reach, closing, 0.0, brake, gain, lag)
    step = 1e-6
    dh_dt = ((h(d + step * closing, closing + step * b)
              - h(d - step * closing, closing - step * b)) / (2.0 * step))
    assert dh_dt == pytest.approx(-gain * h(d, closing), rel=1e-5, abs=1e-5)
    root = np.sqrt(2.0 * brake * (d - reach))
    plain = -gain * (root + closing) - brake * closing / root
    assert braking_barrier_bound(d, reach, closing, 0.0, brake, gain, 0.0) == plain


def test_the_attitude_lag_by_hand():
    """tau of the attitude loop: roll's J = 17.31e-6 kg m^2, k_R = 0.005, k_omega = 0.001
    give the poles (-k_omega +- sqrt(k_omega^2 - 4 J k_R)) / 2J = -5.53 and -52.2 1/s
    (overdamped), so tau = 1 / 5.53 s = 0.181 s; pitch's 17.94e-6 gives 0.180 s."""
    from derg_ros.core.governor_constants import attitude_lag
    vehicle, gains = vehicle_and_gains()
    j, k_r, k_w = 17.31e-6, 0.005, 0.001
    slow = (-k_w + np.sqrt(k_w ** 2 - 4 * j * k_r)) / (2 * j)
    assert slow == pytest.approx(-5.5292, abs=1e-3)
    assert attitude_lag(vehicle, gains) == pytest.approx(-1.0 / slow, rel=1e-12)


def test_cbf_di_pair_row_uses_the_shared_velocity():
    """A neighbour 1 m ahead closing at 3 m/s gives the pair row half the braking bound
    with alpha = 2 a_b; the same neighbour at rest gives a weaker (smaller) bound, so the
    shared velocity changes what the agent may do."""
    gov = peer_governor('cbf_di')
    c, a_b, r_a = gov.constants, acceleration_box(gov.vehicle), gov.vehicle.radius
    bounds, normals = np.empty(BOX_ROWS + 1), np.empty((BOX_ROWS + 1, 3))
    nb = np.zeros((1, NEIGHBOUR_COLUMNS))
    nb[0, :3], nb[0, 3] = [1.0, 0.0, 0.0], 1.0
    nb[0, NEIGHBOUR_VELOCITY] = -1.5                     # it flies at us at 1.5 m/s
    p, velocity = np.zeros(3), np.array([1.5, 0.0, 0.0])
    empty = np.zeros((0, 4)), np.zeros((0, 5))
    assert cbf_di_rows_into(p, velocity, *empty, nb, c, bounds, normals) == BOX_ROWS + 1
    np.testing.assert_allclose(normals[BOX_ROWS], [-1.0, 0.0, 0.0])
    root = np.sqrt(4.0 * a_b * (1.0 - 2 * r_a - gov.erg.agents.delta))
    assert bounds[BOX_ROWS] == pytest.approx(0.5 * (-5.0 * (root - 3.0)
                                                    + 2 * a_b * 3.0 / root), rel=1e-12)
    closing = bounds[BOX_ROWS]
    nb[0, NEIGHBOUR_VELOCITY] = 0.0
    cbf_di_rows_into(p, velocity, *empty, nb, c, bounds, normals)
    assert bounds[BOX_ROWS] < closing


def test_the_radio_carries_the_velocities_it_is_given():
    """Shared points of 6 columns (cbf_di) reach the packed neighbour rows' velocity
    columns; 3-column points leave them 0."""
    shared = np.zeros((1, 2, 6))
    shared[0, 1, :3] = [1.0, 0.0, 0.0]
    shared[0, :, 3:] = [[0.1, 0.2, 0.3], [-0.4, 0.5, -0.6]]
    for width in (6, 3):
        radio = RadioState(RadioParams(policy='decentralized', rate=500.0), shared[..., :width],
                           DT, 5.0)
        radio.update(0.0, shared[..., :width], shared[..., :3])
        packed, hold = radio.neighbour_rows(0.0, shared[..., :3], 0.0, 1.0)
        assert not hold.any()
        got = packed[0, 0, 0, NEIGHBOUR_VELOCITY:]
        np.testing.assert_array_equal(got, [-0.4, 0.5, -0.6] if width == 6 else 0.0)
        np.testing.assert_array_equal(packed[0, 1, 0, NEIGHBOUR_VELOCITY:],
                                      [0.1, 0.2, 0.3] if width == 6 else 0.0)
    rows6, *_ = neighbour_rows(0.0, np.zeros((1, 1)), shared[0, 1:, :], np.ones((1, 1), bool),
                               np.ones((1, 1)), np.zeros((1, 3)), 5.0, 0.1, 'decentralized',
                               0.0, 1.0)
    np.testing.assert_array_equal(rows6[0, 0, NEIGHBOUR_VELOCITY:], [-0.4, 0.5, -0.6])


@settings(max_examples=20, deadline=None)
@given(start=st.floats(-3.0, 1.0), speed=st.floats(0.0, 4.0), height=st.floats(-0.5, 0.5))
def test_cbf_di_keeps_the_double_integrator_off_the_wall(start, speed, height):
    """On its own model, a double integrator d^2p/dt^2 = a with a = K_P (p^v - p) - K_D dp/dt
    the outer loop's command, the second-order CBF keeps the wall margin from any start
    within its braking reach (h >= 0 at t = 0), heading at the wall at up to 4 m/s."""
    gov = peer_governor('cbf_di')
    c, a_b = gov.constants, acceleration_box(gov.vehicle)
    k_p, k_d = gov.gains.k_p, gov.gains.k_d
    walls = pack_world(one_wall(2.0)).walls[0]
    limit = 2.0 - gov.vehicle.radius - gov.erg.walls.delta
    speed = min(speed, np.sqrt(2.0 * a_b * (limit - start)))          # h(0) >= 0
    p, v = np.array([start, 0.0, height]), np.array([speed, 0.0, 0.0])
    goal = np.array([6.0, 0.0, height])
    out, b, n = np.empty(3), np.empty(BOX_ROWS + 1), np.empty((BOX_ROWS + 1, 3))
    none = np.zeros((0, 5)), np.zeros((0, NEIGHBOUR_COLUMNS))
    for _ in range(2000):
        cbf_di_reference_into(p, v, goal, walls, *none, c, out, b, n)
        a = k_p * (out - p) - k_d * v
        assert np.all(np.abs(a) <= a_b + 1e-9)
        v = v + a * DT
        p = p + v * DT
        assert p[0] <= limit + 1e-6


def test_cbf_di_on_the_physics_against_the_derg():
    """Streamed at a wall 3 m away at the nominal 2.8 m/s on the 12-state physics: the
    D-ERG keeps its distance; the double-integrator CBF, whose model has no attitude loop
    (the true acceleration lags the command by about 0.25 s), goes past the wall margin
    before it comes back (docs/peers.md). Both stay stable and unsaturated."""
    starts = np.array([[[-1.0, 0.0, 0.0]]])
    r = np.array([[[6.0, 0.0, 0.0, 0.0]]])
    vehicle, gains = vehicle_and_gains()
    derg = designed_governor(vehicle, gains, ErgParams(dsm='opt_inv', kappa_s=6.0, s_a=0.5))
    clearance = {}
    for name, gov in (('derg', derg), ('cbf_di', peer_governor('cbf_di'))):
        stats, rec = simulate_batch(
            hover_state(starts), np.concatenate([starts, np.zeros((1, 1, 1))], -1),
            lambda t: r, np.array([0.0]), one_wall(2.0), gov, 5.0, record=True)
        assert not stats.unstable.any() and stats.saturated_steps[0] == 0
        clearance[name] = stats.min_wall_clearance[0]
        assert rec['x'][-1, 0, 0, 0] < 2.0 - vehicle.radius            # back inside
    assert clearance['derg'] > 0.05
    assert clearance['cbf_di'] < 0.0


def test_cbf_di_with_the_attitude_lag_keeps_its_margin_on_the_physics():
    """The same wall, cbf_di with the attitude loop's reaction time (tau = 0.181 s) in its
    braking barriers: at gamma = 5 it stops within 1 cm of the margin (docs/peers.md: -0.3
    cm; without tau it goes 26 cm past), stable and unsaturated."""
    from derg_ros.core.governor_constants import attitude_lag
    starts = np.array([[[-1.0, 0.0, 0.0]]])
    r = np.array([[[6.0, 0.0, 0.0, 0.0]]])
    vehicle, gains = vehicle_and_gains()
    gov = peer_governor('cbf_di', cbf_lag=attitude_lag(vehicle, gains))
    stats, rec = simulate_batch(
        hover_state(starts), np.concatenate([starts, np.zeros((1, 1, 1))], -1),
        lambda t: r, np.array([0.0]), one_wall(2.0), gov, 5.0, record=True)
    assert not stats.unstable.any() and stats.saturated_steps[0] == 0
    assert stats.min_wall_clearance[0] > -0.01
    assert rec['x'][-1, 0, 0, 0] > 1.8                    # it got there


def clarabel_least_distance(u_nom: np.ndarray, normals: np.ndarray, bounds: np.ndarray
                            ) -> np.ndarray:
    """min ||u - u_nom||^2 s.t. normals u >= bounds, by Clarabel through qpsolvers."""
    qpsolvers = pytest.importorskip('qpsolvers')
    from scipy import sparse

    return qpsolvers.solve_qp(sparse.eye(3, format='csc'), -u_nom,
                              sparse.csc_matrix(-normals), -bounds, solver='clarabel',
                              tol_feas=1e-11, tol_gap_abs=1e-11, tol_gap_rel=1e-11)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), kind=st.sampled_from(['cbf_si', 'bvc', 'cbf_di']))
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
    neighbours = np.zeros((4, NEIGHBOUR_COLUMNS))
    neighbours[:, :3] = p + rng.normal(0, 1.0, (4, 3))
    neighbours[:, 3] = 1.0
    neighbours[:, 4] = rng.uniform(0, 0.05, 4)
    neighbours[:, NEIGHBOUR_VELOCITY:] = rng.normal(0, 1.0, (4, 3))
    size = 4 + 3 + 4 + BOX_ROWS
    h, n, m, s = np.empty(size), np.empty((size, 3)), np.empty(size), np.empty(size)
    u = np.empty(3)
    nominal_velocity_into(p, p + rng.normal(0, 3, 3), 2.8, 0.05, u)
    if kind == 'cbf_di':                  # general bounds (the box, braking barriers)
        count = cbf_di_rows_into(p, rng.normal(0, 1.5, 3), packed.walls[0],
                                 packed.obstacles[0], neighbours, gov.constants, h, n)
        u *= 3.0
        want = clarabel_least_distance(u.copy(), n[:count], h[:count])
        code = nearest_point_into(u, h, n, count, np.inf)
        assert (code == PROJECTION_HELD) == (want is None)
        if want is not None:
            np.testing.assert_allclose(u, want, atol=1e-6)
        return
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
        nb = np.zeros((3, 2, NEIGHBOUR_COLUMNS))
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
    for name in ('cbf_si', 'bvc', 'cbf_di'):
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
        load_scenario(path, reference_filter='rvo')
    with pytest.raises(ConfigError, match='orca.*planar'):
        load_scenario(config_dir() / 'scenarios' / 'fig13.yaml', reference_filter='orca')
    assert load_scenario(path, reference_filter='orca').radio.policy == 'decentralized'


def test_orca_polygons_and_the_planar_rule():
    """The walls become slabs beyond each vertical wall (moved in by delta_w), counter-
    clockwise; a cylinder obstacle a 16-gon around R_o + delta_o; a sphere, a sphere agent
    or a tilted wall is refused, a floor ignored."""
    from derg_ros.core.peers.orca import obstacle_polygons, planar_problem
    gov = peer_governor('orca', cylinders=True)
    world = World(np.array([[1.0, 0, 0], [0, 0, -1.0]]), np.array([2.0, 0.0]),
                  np.array([[0.0, 1.0, 0.0]]), np.array([0.3]), np.ones(1, bool))
    packed = pack_world(world)
    assert planar_problem(walls=packed.walls[0], obstacles=packed.obstacles[0],
                          cylinder=True) is None
    wall, circle = obstacle_polygons(walls=packed.walls[0], obstacles=packed.obstacles[0],
                                     c=gov.constants)
    xs = [x for x, _ in wall]
    assert min(xs) == pytest.approx(2.0 - gov.erg.walls.delta) and max(xs) > min(xs)
    area = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(wall, wall[1:] + wall[:1]))
    assert area > 0                                                   # counter-clockwise
    radii = [np.hypot(x, y - 1.0) for x, y in circle]
    inscribed = min(radii) * np.cos(np.pi / len(circle))
    assert len(circle) == 16 and inscribed == pytest.approx(0.3 + gov.erg.obstacles.delta)
    sphere = pack_world(World(world.wall_normals, world.wall_offsets, world.obstacle_centers,
                              world.obstacle_radii, np.zeros(1, bool)))
    assert 'cylinder' in planar_problem(walls=sphere.walls[0], obstacles=sphere.obstacles[0],
                                        cylinder=True)
    assert 'cylinder agents' in planar_problem(walls=packed.walls[0],
                                               obstacles=packed.obstacles[0], cylinder=False)
    tilted = np.array([[0.6, 0.0, 0.8, 1.0]])
    assert 'vertical' in planar_problem(walls=tilted, obstacles=packed.obstacles[0],
                                        cylinder=True)


def test_orca_head_on_on_the_physics_and_in_the_agent_runtime():
    """Two cylinder agents swap through each other: ORCA (through RVO2) turns them aside,
    they do not collide (they come within 0.17 m, inside ORCA's combined radius of
    2 R_a + delta_a + stale margin: the vehicles lag the velocities ORCA plans) and reach
    their goals, stable and unsaturated. The node's runtime
    computes the same reference as the simulator's filter for the same inputs."""
    pytest.importorskip('pyrvo')
    from derg_ros.core.peers.orca import OrcaFilter
    from derg_ros.runtime.agent import AgentRuntime, AgentSettings
    from derg_ros.runtime.agent_step import step_agents
    gov = peer_governor('orca', cylinders=True)
    walls = World(np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]), np.full(4, 6.0),
                  np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool))
    starts = np.array([[[-3.0, 0.0, 1.0], [3.0, 0.05, 1.0]]])
    r = np.array([[[3.0, 0.0, 1.0, 0.0], [-3.0, 0.0, 1.0, 0.0]]])
    v0 = np.concatenate([starts, np.zeros((1, 2, 1))], -1)
    stats, rec = simulate_batch(hover_state(starts), v0, lambda t: r, np.array([0.0]), walls,
                                gov, 10.0, record=True)
    assert stats.min_pair_distance[0] > 2 * gov.vehicle.radius     # no collision (the
    assert np.all(stats.final_error < 0.05) and not stats.unstable.any()   # margin: 0.17 m)
    assert stats.saturated_steps[0] == 0
    gap = rec['x'][:, 0, :, 1]                    # they turned aside in y
    assert np.abs(gap[:, 0] - gap[:, 1]).max() > 0.2
    runtime = AgentRuntime(AgentSettings(1, walls), gov)
    x = hover_state(np.array([0.0, 0.0, 1.0]))
    x[6] = 1.0
    runtime.on_odometry(x, 1.0, 1.0)
    runtime.set_goal(np.array([3.0, 0.0, 1.0, 0.0]))
    out = step_agents([runtime], 1.002)[0]
    want = np.empty(3)
    packed = pack_world(walls)
    OrcaFilter(walls=packed.walls[0], obstacles=packed.obstacles[0], c=gov.constants,
               dt=DT).reference_into(p=x[:3], goal=np.array([3.0, 0, 1.0]),
                                     neighbours=np.zeros((0, NEIGHBOUR_COLUMNS)), out=want)
    np.testing.assert_allclose(out[:3], want, atol=1e-6)


def test_orca_depends_only_on_this_steps_inputs():
    """An ORCA filter that has seen four neighbours, then one, plans what a fresh filter
    plans from the same inputs: no stale RVO2 agent is left in the kd-tree (pyrvo's
    ``clear_agents`` left freed agents there, and runs were not reproducible). And the
    same inputs twice give the same reference."""
    pytest.importorskip('pyrvo')
    from derg_ros.core.peers.orca import OrcaFilter
    gov = peer_governor('orca', cylinders=True)
    packed = pack_world(World(np.array([[1.0, 0, 0], [-1, 0, 0]]), np.full(2, 6.0),
                              np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool)))

    def fresh() -> OrcaFilter:
        return OrcaFilter(walls=packed.walls[0], obstacles=packed.obstacles[0],
                          c=gov.constants, dt=DT)

    def rows(points: list[tuple[float, float, float, float]]) -> np.ndarray:
        out = np.zeros((len(points), NEIGHBOUR_COLUMNS))
        for q, (x, y, v_x, v_y) in enumerate(points):
            out[q, 0:3] = x, y, 1.0
            out[q, 3] = 1.0                                               # in use
            out[q, NEIGHBOUR_VELOCITY:NEIGHBOUR_VELOCITY + 2] = v_x, v_y
        return out

    p, goal = np.array([0.0, 0.0, 1.0]), np.array([3.0, 0.0, 1.0])
    crowd = rows([(0.4, 0.05, -1.0, 0.0), (0.3, -0.3, 0.0, 1.0), (0.5, 0.3, -0.5, -0.5),
                  (0.2, 0.2, 0.0, 0.0)])
    one = rows([(1.5, 0.6, -1.0, 0.0)])
    used, new = fresh(), fresh()
    scratch = np.empty(3)
    for _ in range(3):
        used.reference_into(p=p, goal=goal, neighbours=crowd, out=scratch)
    new.planned = used.planned
    got, want = np.empty(3), np.empty(3)
    used.reference_into(p=p, goal=goal, neighbours=one, out=got)
    new.reference_into(p=p, goal=goal, neighbours=one, out=want)
    sim = used.sim                    # RVO2 found the one neighbour, not a stale agent
    assert [sim.get_agent_agent_neighbor(0, j)
            for j in range(sim.get_agent_num_agent_neighbors(0))] == [1]
    np.testing.assert_array_equal(got, want)
    again = fresh()
    again.planned = new.planned = used.planned = (0.5, 0.0)
    for flt in (used, new, again):
        flt.reference_into(p=p, goal=goal, neighbours=crowd, out=scratch)
        assert np.all(np.isfinite(scratch))
    assert used.planned == new.planned == again.planned


def test_the_campaigns_cbf_gain_reaches_the_peers_and_the_stamp():
    """``--cbf-gain`` sets gamma of the CBF-QP peers, is stamped into params.json (only
    when not the default, so that older stores resume) and is read back from a stamp."""
    from derg_ros.campaign.paper import CampaignParams, campaign_stamp, params_of_stamp
    from derg_ros.campaign.runner import setting_governor
    vehicle, gains = vehicle_and_gains()
    default, gentle = CampaignParams(), CampaignParams(cbf_gain=1.0)
    assert 'cbf_gain' not in campaign_stamp(default)
    assert campaign_stamp(gentle)['cbf_gain'] == 1.0
    assert params_of_stamp(default, campaign_stamp(gentle)).cbf_gain == 1.0
    assert params_of_stamp(gentle, campaign_stamp(default)).cbf_gain == 5.0
    for name in ('cbf_si', 'cbf_di'):
        assert setting_governor(name, vehicle, gains, gentle).constants[0]['cbf_gain'] == 1.0
        assert setting_governor(name, vehicle, gains, default).constants[0]['cbf_gain'] == 5.0


def test_the_campaigns_cbf_lag_reaches_cbf_di_and_the_stamp():
    """``--cbf-lag`` (seconds, or ``attitude``: the attitude loop's 0.181 s) reaches
    cbf_di's constants and the stamp (only when not 0), and is read back; a negative or
    non-numeric value is refused with a message naming the flag."""
    import argparse

    from derg_ros.campaign.options import add_peer_arguments, peer_arguments
    from derg_ros.campaign.paper import CampaignParams, campaign_stamp, params_of_stamp
    from derg_ros.campaign.runner import setting_governor
    from derg_ros.core.governor_constants import attitude_lag
    vehicle, gains = vehicle_and_gains()
    parser = argparse.ArgumentParser()
    add_peer_arguments(parser)
    assert peer_arguments(parser, parser.parse_args([])) == {'cbf_gain': 5.0, 'cbf_lag': 0.0}
    tau = peer_arguments(parser, parser.parse_args(['--cbf-lag', 'attitude']))['cbf_lag']
    assert tau == attitude_lag(vehicle, gains)
    for bad in ('-0.1', 'slow', 'inf'):
        with pytest.raises(SystemExit):
            peer_arguments(parser, parser.parse_args(['--cbf-lag', bad]))
    lagged = CampaignParams(cbf_lag=tau)
    assert 'cbf_lag' not in campaign_stamp(CampaignParams())
    assert params_of_stamp(CampaignParams(), campaign_stamp(lagged)).cbf_lag == tau
    assert setting_governor('cbf_di', vehicle, gains, lagged).constants[0]['cbf_lag'] == tau
    with pytest.raises(ConfigError, match='cbf_lag'):
        FilterParams('cbf_di', cbf_lag=-1.0)
