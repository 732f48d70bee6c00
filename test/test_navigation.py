"""Navigation field (25)-(36) and the projection at the static margins."""

from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from derg_ros.config import ConstraintTuning
from derg_ros.navigation import (
    NeighbourSet,
    admissible_goal,
    agent_constraints,
    circulation_direction,
    obstacle_constraints,
    project_step,
    repulsion_magnitude,
    smoothed_direction,
    stack_constraints,
    wall_constraints,
)
from derg_ros.world import World

pytestmark = pytest.mark.unit
WALL = ConstraintTuning(1.5, 1.0, 0.01)
OBST = ConstraintTuning(20.0, 1.0, 0.05, 0.2)
AGENT = ConstraintTuning(50.0, 1.5, 0.01, 0.1)
R_A = 0.08


def corner_world() -> World:
    """A corner of two walls with a cylinder and a sphere near it."""
    return World(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), np.array([2.0, 2.0]),
                 np.array([[1.2, 0.4, 1.0], [0.3, 1.3, 1.0]]), np.array([0.3, 0.25]),
                 np.array([True, False]))


def test_smoothed_direction_eq27():
    np.testing.assert_allclose(smoothed_direction(np.array([3.0, 4.0, 0.0]), 0.05),
                               [0.6, 0.8, 0.0])
    np.testing.assert_allclose(smoothed_direction(np.array([0.01, 0.0, 0.0]), 0.05),
                               [0.2, 0.0, 0.0])


def test_wall_repulsion_hand_values():
    world = World(np.array([[1.0, 0.0, 0.0]]), np.array([2.0]), np.zeros((0, 3)),
                  np.zeros(0), np.zeros(0, bool))
    # clearance h = 2 - 0.08 - 1.42 = 0.5 -> (1 - 0.5) / (1 - 0.01).
    rho, cons = wall_constraints(np.array([1.42, 0.0, 0.0]), world, R_A, WALL)
    np.testing.assert_allclose(cons.clearance, [0.5])
    np.testing.assert_allclose(rho, [-0.5 / 0.99, 0.0, 0.0])
    assert repulsion_magnitude(np.array(1.2), WALL) == 0.0
    assert repulsion_magnitude(np.array(WALL.delta), WALL) == pytest.approx(1.0)


def test_obstacle_repulsion_and_circulation():
    world = World(np.zeros((0, 3)), np.zeros(0), np.array([[0.0, 0.0, 5.0]]), np.array([0.5]),
                  np.array([True]))
    p_v = np.array([1.0, 0.0, 1.0])  # xy distance 1.0, clearance 0.42
    rho, cons = obstacle_constraints(p_v, world, R_A, OBST)
    np.testing.assert_allclose(cons.clearance, [0.42])
    mag = (1.0 - 0.42) / (1.0 - 0.05)
    np.testing.assert_allclose(rho, [mag, OBST.alpha, 0.0], atol=1e-12)
    normals = np.random.default_rng(1).normal(size=(20, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    circ = circulation_direction(normals, False)
    np.testing.assert_allclose(np.einsum('ij,ij->i', circ, normals), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(circ, axis=-1), 1.0)


def test_agent_repulsion_eq35_and_range():
    nb = NeighbourSet(np.array([[1.0, 0.0, 0.0], [9.0, 0.0, 0.0]]), np.array([True, False]))
    rho, cons = agent_constraints(np.zeros(3), nb, R_A, 0.2, AGENT, cylinder=True)
    c_ik = 1.0 - 2 * R_A - 0.4
    np.testing.assert_allclose(cons.clearance[0], c_ik)
    assert np.isinf(cons.clearance[1])
    mag = (AGENT.zeta - c_ik) / (AGENT.zeta - AGENT.delta)
    np.testing.assert_allclose(rho, [-mag, -AGENT.alpha, 0.0], atol=1e-12)


def test_goal_beyond_a_corner_projects_to_the_corner():
    world = World(np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), np.array([4.8, 2.0]),
                  np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool))
    goal = admissible_goal(np.array([5.5, -2.5, 1.5]), world, R_A, WALL, OBST)
    np.testing.assert_allclose(goal, [4.8 - R_A - WALL.delta, -2.0 + R_A + WALL.delta, 1.5],
                               atol=1e-9)
    inside = np.array([1.0, 0.0, 1.0])
    np.testing.assert_array_equal(admissible_goal(inside, world, R_A, WALL, OBST), inside)


def test_goal_inside_obstacle_moves_to_its_margin():
    world = corner_world()
    goal = admissible_goal(np.array([1.25, 0.45, 0.0]), world, R_A, WALL, OBST)
    _, cons = obstacle_constraints(goal, world, R_A, OBST)
    assert cons.clearance[0] == pytest.approx(OBST.delta, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.floats(-1.0, 1.6), st.floats(-1.0, 1.6), st.floats(0.5, 1.5),
       st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.integers(0, 10_000))
def test_static_margins_stay_invariant_with_several_active_constraints(x, y, z, bias, seed):
    """Random walks of p^v under random fields: h_j >= min(h_j(0), delta_j) for every j."""
    world = corner_world()
    rng = np.random.default_rng(seed)
    neighbour = NeighbourSet(np.array([[1.5, 1.5, 1.0]]), np.array([True]))
    p_v = np.array([x, y, z])

    def constraints(p):
        parts = [wall_constraints(p, world, R_A, WALL)[1],
                 obstacle_constraints(p, world, R_A, OBST)[1],
                 agent_constraints(p, neighbour, R_A, 0.1, AGENT, cylinder=True)[1]]
        return stack_constraints(parts)

    floor = np.minimum(constraints(p_v).clearance, constraints(p_v).margin)
    for _ in range(150):
        cons = constraints(p_v)
        step = 0.03 * (np.array(bias) + rng.normal(size=3))
        p_v = p_v + project_step(step, cons)
        h = constraints(p_v).clearance
        assert np.all(h >= floor - 1e-9)
        floor = np.maximum(floor, np.minimum(h, constraints(p_v).margin))



@pytest.mark.unit
@pytest.mark.parametrize('cylinder', [True, False, np.array([True, False, True]),
                                      np.zeros((2, 1, 0), dtype=bool)])
def test_circulation_direction_matches_eqs_32_33(rng, cylinder):
    """(-n_y, n_x, 0) for cylinders, w x n / ||w x n|| for spheres; empty stays empty."""
    from derg_ros.navigation import CIRCULATION_AXIS, circulation_direction
    shape = (np.shape(cylinder) if np.ndim(cylinder) else (5,)) + (3,)
    normal = rng.normal(size=shape)
    normal[..., 2] = 0.0                              # radial normals of vertical cylinders
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    circ = circulation_direction(normal, cylinder)
    assert circ.shape == normal.shape and circ.dtype == np.float64
    planar = np.stack([-normal[..., 1], normal[..., 0], 0 * normal[..., 0]], -1)
    spatial = np.cross(CIRCULATION_AXIS, normal)
    spatial /= np.maximum(np.linalg.norm(spatial, axis=-1, keepdims=True), 1e-12)
    expected = np.where(np.asarray(cylinder)[..., None], planar, spatial)
    np.testing.assert_allclose(circ, expected, atol=1e-12)


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 6), st.integers(1, 40), st.floats(1e-4, 0.5), st.integers(0, 10_000))
def test_projection_skipping_out_of_reach_constraints_is_bit_identical(m, j, scale, seed):
    """Leaving out the constraints a step cannot reach changes no bit of the result."""
    from derg_ros.navigation import Constraints
    rng = np.random.default_rng(seed)
    normal = rng.normal(size=(m, j, 3))
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    normal[rng.random((m, j)) < 0.1] = 0.0                 # coincident points: no normal
    clearance = rng.exponential(0.3, size=(m, j)) - 0.02   # some inside their margin
    clearance[rng.random((m, j)) < 0.2] = np.inf           # unused slots
    cons = Constraints(clearance, normal, np.full(j, 0.01), rng.choice([0.5, 1.0], size=j))
    step = scale * rng.normal(size=(m, 3))
    with mock.patch('derg_ros.navigation._constraints_within_reach',
                    lambda bound, normal, _step: (bound, normal)):   # every constraint
        every = project_step(step, cons)
    np.testing.assert_array_equal(project_step(step, cons), every)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 4), st.integers(2, 12), st.integers(0, 10_000))
def test_governor_on_in_range_neighbours_only_is_bit_identical(crazyflie, m, n, seed):
    """radio.in_range_only drops unused slots; the governor's output is the same."""
    from derg_ros.config import ErgParams
    from derg_ros.governor import Governor, governor_step
    from derg_ros.model import hover_state
    from derg_ros.radio import in_range_only
    rng = np.random.default_rng(seed)
    vehicle, gains = crazyflie
    gov = Governor(vehicle, gains, ErgParams(agents=AGENT, obstacles=OBST, walls=WALL,
                                             s_a=0.1),
                   agent_constraints=True, agents_are_cylinders=bool(seed % 2))
    p = rng.uniform(-1.5, 1.5, size=(m, n, 3))
    x = hover_state(p)
    x[..., 6:9] = rng.normal(scale=0.3, size=(m, n, 3))
    v = np.concatenate([p + rng.normal(scale=0.05, size=p.shape), np.zeros((m, n, 1))], -1)
    r = np.concatenate([rng.uniform(-1.5, 1.5, size=(m, n, 3)), np.zeros((m, n, 1))], -1)
    points = np.broadcast_to(v[:, None, :, :3], (m, n, n, 3))
    valid = (rng.random((m, n, n)) < 0.4) & ~np.eye(n, dtype=bool)
    full = NeighbourSet(points, valid, rng.uniform(0, 0.05, size=(m, n, n)))
    kept = in_range_only(full)
    assert kept.valid.shape[-1] == max(1, valid.sum(-1).max()) or valid.sum(-1).max() == n
    a = governor_step(x, v, r, corner_world(), gov, full)
    b = governor_step(x, v, r, corner_world(), gov, kept)
    for field, got, want in zip(a._fields, b, a):
        np.testing.assert_array_equal(got, want, err_msg=field)


@pytest.mark.unit
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), kept=st.integers(1, 7))
def test_take_slots_is_take_along_axis(seed, kept):
    """The flat gather of the culling helpers equals np.take_along_axis along the slot axis,
    for slot arrays with and without a trailing vector axis, and for broadcast views."""
    from derg_ros.navigation import take_slots

    rng = np.random.default_rng(seed)
    order = rng.integers(0, 7, (2, 3, kept))
    scalars, vectors = rng.random((2, 3, 7)), rng.random((2, 3, 7, 3))
    assert np.array_equal(take_slots(scalars, order),
                          np.take_along_axis(scalars, order, axis=-1))
    assert np.array_equal(take_slots(vectors, order),
                          np.take_along_axis(vectors, order[..., None], axis=-2))
    shared = np.broadcast_to(rng.random((7, 3)), (2, 3, 7, 3))
    assert np.array_equal(take_slots(shared, order),
                          np.take_along_axis(shared, order[..., None], axis=-2))
