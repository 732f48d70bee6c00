"""Navigation field (25)-(36) and the projection at the static margins."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from derg_ros.core.admissible import admissible_goal
from derg_ros.core.navigation import (
    NeighbourSet,
    circulation,
    constraint_scratch,
    navigation_field_into,
    navigation_terms,
    pack_neighbours,
    pack_obstacles,
    pack_walls,
    repulsion_magnitude,
    smoothing,
    tuning_vector,
)
from derg_ros.core.params import ConstraintTuning
from derg_ros.core.projection import project_step_into
from derg_ros.core.world import World

pytestmark = pytest.mark.unit
WALL = ConstraintTuning(1.5, 1.0, 0.01)
OBST = ConstraintTuning(20.0, 1.0, 0.05, 0.2)
AGENT = ConstraintTuning(50.0, 1.5, 0.01, 0.1)
R_A = 0.08
EMPTY = World.empty()


def corner_world() -> World:
    """A corner of two walls with a cylinder and a sphere near it."""
    return World(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), np.array([2.0, 2.0]),
                 np.array([[1.2, 0.4, 1.0], [0.3, 1.3, 1.0]]), np.array([0.3, 0.25]),
                 np.array([True, False]))


def oblique_world() -> World:
    """Two oblique walls, a vertical one at 45 deg in the plane and one tilted 53 deg from
    the vertical (a sloping ceiling), with corner_world's cylinder and sphere."""
    normals = np.array([[1.0, 1.0, 0.0], [-0.6, 0.0, 0.8]])
    normals[0] /= np.sqrt(2.0)
    return World(normals, np.array([2.0, 1.6]), np.array([[1.2, 0.4, 1.0], [0.3, 1.3, 1.0]]),
                 np.array([0.3, 0.25]), np.array([True, False]))


def terms(p_v, world, neighbours=None, *, goal=None, s_a=0.2, cylinder=True):
    return navigation_terms(np.asarray(p_v, float), p_v if goal is None else goal, world,
                            neighbours, radius=R_A, eta=0.05, walls=WALL, obstacles=OBST,
                            agents=AGENT, s_a=s_a, cylinder=cylinder)


def test_smoothed_direction_eq27():
    assert smoothing(5.0, 0.05) == pytest.approx(0.2)          # x / ||x||
    assert smoothing(0.01, 0.05) == pytest.approx(20.0)        # x / eta inside eta
    t = terms(np.zeros(3), EMPTY, goal=np.array([3.0, 4.0, 0.0]))
    np.testing.assert_allclose(t.attraction, [0.6, 0.8, 0.0])
    t = terms(np.zeros(3), EMPTY, goal=np.array([0.01, 0.0, 0.0]))
    np.testing.assert_allclose(t.attraction, [0.2, 0.0, 0.0])


def test_wall_repulsion_hand_values():
    world = World(np.array([[1.0, 0.0, 0.0]]), np.array([2.0]), np.zeros((0, 3)),
                  np.zeros(0), np.zeros(0, bool))
    # clearance h = 2 - 0.08 - 1.42 = 0.5 -> (1 - 0.5) / (1 - 0.01).
    t = terms(np.array([1.42, 0.0, 0.0]), world)
    np.testing.assert_allclose(t.wall_clearance, [0.5])
    np.testing.assert_allclose(t.walls, [-0.5 / 0.99, 0.0, 0.0])
    assert repulsion_magnitude(1.2, WALL.zeta, WALL.delta) == 0.0
    assert repulsion_magnitude(WALL.delta, WALL.zeta, WALL.delta) == pytest.approx(1.0)


def test_obstacle_repulsion_and_circulation():
    world = World(np.zeros((0, 3)), np.zeros(0), np.array([[0.0, 0.0, 5.0]]), np.array([0.5]),
                  np.array([True]))
    p_v = np.array([1.0, 0.0, 1.0])  # xy distance 1.0, clearance 0.42
    t = terms(p_v, world)
    np.testing.assert_allclose(t.obstacle_clearance, [0.42])
    mag = (1.0 - 0.42) / (1.0 - 0.05)
    np.testing.assert_allclose(t.obstacles, [mag, OBST.alpha, 0.0], atol=1e-12)


@pytest.mark.parametrize('cylinder', [True, False])
def test_circulation_direction_matches_eqs_32_33(rng, cylinder):
    """(-n_y, n_x, 0) for cylinders, w x n / ||w x n|| for spheres (w = (1, 1, 1)/sqrt 3):
    a unit vector perpendicular to the normal."""
    w = np.ones(3) / np.sqrt(3.0)
    for _ in range(20):
        normal = rng.normal(size=3)
        if cylinder:
            normal[2] = 0.0                           # radial normals of vertical cylinders
        normal /= np.linalg.norm(normal)
        circ = np.array(circulation(*normal, cylinder))
        if cylinder:
            expected = np.array([-normal[1], normal[0], 0.0])
        else:
            expected = np.cross(w, normal) / np.linalg.norm(np.cross(w, normal))
        np.testing.assert_allclose(circ, expected, atol=1e-12)
        assert circ @ normal == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(circulation(*w, False), 0.0, atol=1e-12)  # parallel to w


def test_agent_repulsion_eq35_and_range():
    nb = NeighbourSet(np.array([[1.0, 0.0, 0.0], [9.0, 0.0, 0.0]]), np.array([True, False]))
    t = terms(np.zeros(3), EMPTY, nb)
    c_ik = 1.0 - 2 * R_A - 0.4
    np.testing.assert_allclose(t.agent_clearance[0], c_ik)
    assert np.isinf(t.agent_clearance[1])
    mag = (AGENT.zeta - c_ik) / (AGENT.zeta - AGENT.delta)
    np.testing.assert_allclose(t.agents, [-mag, -AGENT.alpha, 0.0], atol=1e-12)
    # spheres range in 3-D, cylinders in the plane
    above = NeighbourSet(np.array([[0.0, 0.0, 1.0]]), np.array([True]))
    assert terms(np.zeros(3), EMPTY, above).agent_clearance[0] == pytest.approx(
        -2 * R_A - 0.4)
    assert terms(np.zeros(3), EMPTY, above, cylinder=False).agent_clearance[0] == \
        pytest.approx(c_ik)


def test_goal_beyond_a_corner_projects_to_the_corner():
    world = World(np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), np.array([4.8, 2.0]),
                  np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool))
    goal = admissible_goal(np.array([5.5, -2.5, 1.5]), world, R_A, WALL, OBST)
    np.testing.assert_allclose(goal, [4.8 - R_A - WALL.delta, -2.0 + R_A + WALL.delta, 1.5],
                               atol=1e-9)
    inside = np.array([1.0, 0.0, 1.0])
    np.testing.assert_array_equal(admissible_goal(inside, world, R_A, WALL, OBST), inside)


def test_goals_beyond_oblique_walls_project_onto_their_margins():
    """A wedge of two vertical walls at +-45 deg, c_hat = (1, +-1, 0)/sqrt(2), d = 2: a goal
    beyond the tip goes to the tip, where both margins are met, x = sqrt(2) (2 - R_a -
    delta_w), y = 0; a goal beyond one wall only goes along that wall's normal onto its
    margin, (0, 5) - (5/sqrt(2) - b) c_hat with b = 2 - R_a - delta_w."""
    root2 = np.sqrt(2.0)
    normals = np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 0.0]]) / root2
    world = World(normals, np.array([2.0, 2.0]), np.zeros((0, 3)), np.zeros(0),
                  np.zeros(0, bool))
    b = 2.0 - R_A - WALL.delta
    tip = admissible_goal(np.array([9.0, 0.0, 1.2]), world, R_A, WALL, OBST)
    np.testing.assert_allclose(tip, [root2 * b, 0.0, 1.2], atol=1e-9)
    side = admissible_goal(np.array([0.0, 5.0, 1.0]), world, R_A, WALL, OBST)
    np.testing.assert_allclose(side, np.array([0.0, 5.0, 1.0]) - (5.0 / root2 - b)
                               * normals[0], atol=1e-9)
    clearance = terms(side, world).wall_clearance
    assert clearance[0] == pytest.approx(WALL.delta, abs=1e-9) and clearance[1] > WALL.delta
    slope = oblique_world()                   # the sloping ceiling: a goal above it comes down
    high = admissible_goal(np.array([0.0, 0.0, 5.0]), slope, R_A, WALL, OBST)
    assert terms(high, slope).wall_clearance[1] == pytest.approx(WALL.delta, abs=1e-9)
    np.testing.assert_allclose(np.cross(high - [0.0, 0.0, 5.0], slope.wall_normals[1]), 0.0,
                               atol=1e-9)                        # along its normal


def test_goal_inside_obstacle_moves_to_its_margin():
    world = corner_world()
    goal = admissible_goal(np.array([1.25, 0.45, 0.0]), world, R_A, WALL, OBST)
    assert terms(goal, world).obstacle_clearance[0] == pytest.approx(OBST.delta, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.floats(-1.0, 1.6), st.floats(-1.0, 1.6), st.floats(0.5, 1.5),
       st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.integers(0, 10_000),
       st.booleans())
def test_static_margins_stay_invariant_with_several_active_constraints(x, y, z, bias, seed,
                                                                      oblique):
    """Random walks of p^v under random fields: h_j >= min(h_j(0), delta_j) for every j,
    with axis-aligned walls or oblique ones."""
    world = oblique_world() if oblique else corner_world()
    rng = np.random.default_rng(seed)
    neighbour = NeighbourSet(np.array([[1.5, 1.5, 1.0]]), np.array([True]))
    p_v = np.array([x, y, z])

    walls, obstacles = pack_walls(world), pack_obstacles(world)
    packed = pack_neighbours(neighbour, ())[0]

    def constraints(p):
        cons = constraint_scratch(5)
        count = navigation_field_into(p, p, walls, obstacles, packed, R_A, 0.05,
                                      tuning_vector(WALL), tuning_vector(OBST),
                                      tuning_vector(AGENT), 0.1, True, np.empty((4, 3)),
                                      *cons)
        assert count == 5
        return cons

    floor = np.minimum(constraints(p_v).clearance, constraints(p_v).margin)
    for _ in range(150):
        cons = constraints(p_v)
        step = 0.03 * (np.array(bias) + rng.normal(size=3))
        project_step_into(step, *cons, 5)
        p_v = p_v + step
        h = constraints(p_v).clearance
        assert np.all(h >= floor - 1e-9)
        floor = np.maximum(floor, np.minimum(h, constraints(p_v).margin))


def least_distance_qp(normal: np.ndarray, bound: np.ndarray, step: np.ndarray) -> np.ndarray:
    """An independent solution of min ||x - s|| s.t. N x >= b: Lawson and Hanson's
    least-distance program through NNLS (scipy's active-set solver; Solving Least Squares
    Problems, ch. 23). With d = x - s: min ||d|| s.t. N d >= b - N s =: g; for
    E = [N^T; g^T] and f = (0, 0, 0, 1), the NNLS solution u >= 0 of E u ~ f gives
    r = E u - f and d = -r[:3] / r[3]."""
    from scipy.optimize import nnls
    gap = bound - normal @ step
    e = np.vstack([normal.T, gap[None]])
    u, _ = nnls(e, np.array([0.0, 0.0, 0.0, 1.0]), maxiter=10_000)
    r = e @ u - np.array([0.0, 0.0, 0.0, 1.0])
    return step - r[:3] / r[3]


def projection_kkt_residual(normal: np.ndarray, bound: np.ndarray, step: np.ndarray,
                            point: np.ndarray, active: float = 1e-9) -> float:
    """How far ``point`` is from meeting the KKT conditions of min ||x - s||^2 / 2 s.t.
    N x >= b at a feasible point: x - s = N_A^T lambda with lambda >= 0 over the rows A
    active at x (within ``active``); the residual of the nonnegative least squares fit of
    that lambda (scipy's NNLS), 0 for the projection. A test of ``point`` itself, with no
    second solver to trust."""
    from scipy.optimize import nnls
    rows = normal[np.abs(normal @ point - bound) <= active]
    if not len(rows):
        return float(np.linalg.norm(point - step))
    _, residual = nnls(rows.T, point - step, maxiter=10_000)
    return float(residual)


def test_the_kkt_residual_finds_a_point_that_is_not_the_projection():
    normal, bound = np.array([[1.0, 0.0, 0.0]]), np.array([0.0])
    step = np.array([-1.0, 1.0, 0.0])
    assert projection_kkt_residual(normal, bound, step, np.array([0.0, 1.0, 0.0])) == 0.0
    assert projection_kkt_residual(normal, bound, step, np.array([0.0, 0.5, 0.0])) > 0.1
    assert projection_kkt_residual(normal, bound, step, np.array([1.0, 1.0, 0.0])) > 1.0


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 30), st.floats(1e-4, 0.05), st.integers(0, 2**32 - 1),
       st.booleans())
def test_projection_is_the_exact_projection_onto_the_polyhedron(j, scale, seed, crowded):
    """Algorithm 1 lines 20-21 exactly: the step becomes its Euclidean projection onto
    {s : n_j^T s >= -share_j max(h_j - delta_j, 0)}, certified by the KKT conditions of
    that QP (feasible to 1e-12, and s* - s a nonnegative combination of the rows active
    at s*, to 1e-9: sufficient for a convex QP, :func:`projection_kkt_residual`); it is
    never zeroed when a nonzero feasible step exists, and a step that violates nothing is
    returned unchanged. ``crowded`` puts every constraint within a step of its margin
    (many candidates, parallel normals). (Lawson and Hanson's least-distance program
    through NNLS is not the oracle here: at j=13, scale=1/32, seed=1630 it put the
    projection 8 m away, where Clarabel and the KKT conditions put it at the origin.)"""
    from derg_ros.core.projection import PROJECTION_EXACT, PROJECTION_FREE
    rng = np.random.default_rng(seed)
    normal = rng.normal(size=(j, 3))
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    if crowded and j > 2:
        normal[1] = normal[0]                               # two agents in one direction
        normal[2] = -normal[0]                              # and one opposite
    normal[rng.random(j) < 0.1] = 0.0                      # coincident points: no normal
    margin, share = np.full(j, 0.01), rng.choice([0.5, 1.0], size=j)
    spread = scale if crowded else 0.3
    clearance = margin + rng.exponential(spread, size=j) * (rng.random(j) < 0.8)
    clearance[rng.random(j) < 0.15] = np.inf               # unused slots
    step = scale * rng.normal(size=3)
    bound = -share * np.maximum(clearance - margin, 0.0)
    used = np.isfinite(clearance)
    s = step.copy()
    code = project_step_into(s, clearance, normal, margin, share, j)
    if not (bound[used] - normal[used] @ step > 1e-12).any():
        assert code == PROJECTION_FREE
        np.testing.assert_array_equal(s, step)
        return
    assert code == PROJECTION_EXACT
    assert np.all(normal[used] @ s >= bound[used] - 1e-12)
    assert projection_kkt_residual(normal[used], bound[used], step, s) <= 1e-9


@settings(max_examples=400, deadline=None)
@given(st.integers(1, 12), st.integers(0, 2**32 - 1), st.booleans(), st.booleans())
def test_the_dual_method_and_the_face_enumeration_agree(k, seed, origin_inside, parallel):
    """The projection's two methods (derg_ros.core.projection) on the same k rows, every row a
    candidate: both hold exactly when P is empty (for P without 0), and otherwise give the
    same point to 1e-9 of its size (at least 1 m), feasible to 1e-12. ``parallel`` repeats
    a normal, scaled (the crowded case of a campaign)."""
    from derg_ros.core.projection import (
        PROJECTION_FREE,
        PROJECTION_HELD,
        dual_projection_into,
        enumerated_projection_into,
    )
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(k, 3))
    if parallel and k > 1:
        normals[-1] = normals[0] * rng.uniform(0.5, 2.0)
    bounds = -rng.exponential(0.5, k) if origin_inside else rng.normal(0.0, 0.5, k)
    point = rng.normal(0.0, 2.0, 3)
    by_faces, by_dual = point.copy(), point.copy()
    if not np.any(bounds - normals @ point > 1e-12):
        assert dual_projection_into(by_dual, bounds, normals, k) == PROJECTION_FREE
        np.testing.assert_array_equal(by_dual, point)
        return
    faces = enumerated_projection_into(by_faces, bounds, normals, k, np.arange(k), k)
    dual = dual_projection_into(by_dual, bounds, normals, k)
    if origin_inside:
        assert dual != PROJECTION_HELD
    assert (faces == PROJECTION_HELD) == (dual == PROJECTION_HELD)
    if dual != PROJECTION_HELD:
        assert np.all(normals @ by_dual >= bounds - 1e-12)
        scale = max(1.0, float(np.abs(by_faces).max()))     # 1e-9 of the point's size:
        np.testing.assert_allclose(by_dual, by_faces, rtol=0, atol=1e-9 * scale)  # 108 m off
        # with two parallel walls the two methods were seen 2.1e-9 apart (2e-11 relative)


def test_projection_by_hand():
    """Hand-derived projections: a corner of two walls at their margins keeps only the
    free z component; a wedge of normals at +-30 deg from x stops a step along -x (it lies
    in the wedge's polar cone, so the nearest feasible point is the apex); a constraint
    1 mm outside its margin, shared by half, lets the step use 0.5 mm of it."""
    normal = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    margin = np.full(2, 0.01)
    s = np.array([-0.003, -0.002, 0.004])
    project_step_into(s, margin.copy(), normal, margin, np.ones(2), 2)
    np.testing.assert_allclose(s, [0.0, 0.0, 0.004], rtol=0, atol=1e-15)
    wedge = np.array([[np.cos(np.pi / 6), np.sin(np.pi / 6), 0.0],
                      [np.cos(np.pi / 6), -np.sin(np.pi / 6), 0.0]])
    s = np.array([-0.01, 0.0, 0.0])
    project_step_into(s, margin.copy(), wedge, margin, np.ones(2), 2)
    np.testing.assert_allclose(s, 0.0, rtol=0, atol=1e-15)
    s = np.array([0.002, -0.003, 0.0])
    project_step_into(s, np.array([0.011]), normal[1:], margin[:1], np.array([0.5]), 1)
    np.testing.assert_allclose(s, [0.002, -0.0005, 0.0], rtol=0, atol=1e-15)


_GOVERNORS = {}


def neighbour_test_governor(vehicle, gains, *, cylinder: bool):
    """The governor of the neighbour-rows test, designed once for all its examples (each
    example's own design would repeat the same offline solves 40 times)."""
    from derg_ros.core.params import ErgParams
    from derg_ros.design.store import designed_governor
    if cylinder not in _GOVERNORS:
        _GOVERNORS[cylinder] = designed_governor(
            vehicle, gains, ErgParams(agents=AGENT, obstacles=OBST, walls=WALL, s_a=0.1),
            agent_constraints=True, agents_are_cylinders=cylinder)
    return _GOVERNORS[cylinder]


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 4), st.integers(2, 12), st.integers(0, 10_000))
def test_governor_on_in_range_neighbours_only_is_bit_identical(crazyflie, m, n, seed):
    """radio.neighbour_rows keeps the used slots only (in order, K' the most any receiver
    uses): they are the slots the rule of its docstring uses, and the governor's output on
    them is the same, bit for bit, as on every slot with the unused ones masked."""
    from derg_ros.core.governor import governor_step
    from derg_ros.core.model import hover_state
    from derg_ros.radio.receiver import neighbour_rows
    rng = np.random.default_rng(seed)
    vehicle, gains = crazyflie
    gov = neighbour_test_governor(vehicle, gains, cylinder=bool(seed % 2))
    p = rng.uniform(-1.5, 1.5, size=(m, n, 3))
    x = hover_state(p)
    x[..., 6:9] = rng.normal(scale=0.3, size=(m, n, 3))
    v = np.concatenate([p + rng.normal(scale=0.05, size=p.shape), np.zeros((m, n, 1))], -1)
    r = np.concatenate([rng.uniform(-1.5, 1.5, size=(m, n, 3)), np.zeros((m, n, 1))], -1)
    points = np.broadcast_to(v[:, None, :, :3], (m, n, n, 3))
    t, timeout, radius, speed = 1.0, 0.1, 2.0, 1.0
    stamp = t - rng.uniform(0.0, 0.15, size=(m, n, n))
    heard = (rng.random((m, n, n)) < 0.7) & ~np.eye(n, dtype=bool)
    age = t - stamp
    gap = points - v[..., None, :3]
    dist = np.linalg.norm(gap[..., :2] if seed % 2 else gap, axis=-1)
    used = heard & (age <= timeout) & (dist <= radius + speed * age)   # the rule, by hand
    packed, _, _, _ = neighbour_rows(t, stamp, points, heard, np.zeros((m, n, n)), v[..., :3],
                                     radius, timeout, 'distributed', 0.1, speed,
                                     cylinder=bool(seed % 2))
    assert packed.shape[-2] == max(1, used.sum(-1).max())
    for w in range(m):
        for i in range(n):
            count = used[w, i].sum()
            np.testing.assert_array_equal(packed[w, i, :count, :3], points[w, i][used[w, i]])
            np.testing.assert_array_equal(packed[w, i, :count, 4], speed * age[w, i][used[w, i]])
            assert (packed[w, i, :count, 3] == 1.0).all() and not packed[w, i, count:, 3].any()
    full = NeighbourSet(points, used, speed * age)
    a = governor_step(x, v, r, corner_world(), gov, neighbours=full)
    b = governor_step(x, v, r, corner_world(), gov, neighbours=packed)
    for field, got, want in zip(a._fields, b, a):
        np.testing.assert_array_equal(got, want, err_msg=field)


def all_sweeps_of_dykstra(goal, normals, limit, sweeps=50):
    """The test's oracle: Dykstra's projections onto {n_j^T p <= limit_j}, every sweep
    run (no stop at the fixed point), as the definition writes them."""
    x, corrections = goal.copy(), np.zeros((len(limit), 3))
    for _ in range(sweeps):
        for j in range(len(limit)):
            y = x + corrections[j]
            excess = max(np.einsum('k,k->', normals[j], y) - limit[j], 0.0)   # its sums
            x_new = y - excess * normals[j]
            corrections[j], x = y - x_new, x_new
    return x


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 6), st.integers(0, 2**32 - 1))
def test_the_wall_projection_stops_at_its_fixed_point_with_every_sweeps_result(walls, seed):
    """The goal's projection into the walls' margins (section 7.2) stops once a sweep
    changes nothing. That is the result of all 50 sweeps to the bit, on random rooms and
    goals far outside them; with one wall it is also the exact projection (an independent
    least-distance solver) to 1e-9 m. (With two or three walls at acute angles, 50 sweeps
    of Dykstra's method are not enough: 1 mm off with two, up to 0.15 m with three on
    20,000 random rooms. The shipped rooms' walls are at right angles, where two sweeps
    are exact.)"""
    from derg_ros.core.admissible import project_into_walls
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(walls, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    offsets = rng.uniform(1.0, 5.0, walls)
    world = World(normals, offsets, np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool))
    goal = rng.uniform(-10.0, 10.0, 3)
    got = project_into_walls(goal, world, R_A, WALL.delta)
    limit = offsets - R_A - WALL.delta
    np.testing.assert_array_equal(got, all_sweeps_of_dykstra(goal, normals, limit)
                                  if (normals @ goal > limit + 1e-12).any() else goal)
    if walls == 1:
        np.testing.assert_allclose(got, least_distance_qp(-normals, -limit, goal),
                                   rtol=0, atol=1e-9)
