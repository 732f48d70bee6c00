"""Governor step (Algorithm 1): purity, batching, bad input, inadmissible goals."""

import numpy as np
import pytest

from derg_ros.config.scenario import AgentSpec, Goal, Scenario
from derg_ros.core.admissible import admissible_reference
from derg_ros.core.governor import governor_step
from derg_ros.core.governor_constants import Governor
from derg_ros.core.model import hover_state
from derg_ros.core.navigation import NeighbourSet
from derg_ros.core.params import ErgParams
from derg_ros.core.world import World, obstacle_clearance, wall_clearance
from derg_ros.design.store import designed_governor
from derg_ros.sim.simulator import simulate

WORLD = World(np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]]),
              np.array([3.0, 3.0, 3.0, 3.0]),
              np.array([[1.0, 1.0, 1.0], [-1.5, 0.5, 1.0], [0.5, -1.5, 1.5], [2.0, -2.0, 1.0],
                        [-2.0, -2.0, 1.0]]),
              np.full(5, 0.3), np.array([True, False, True, False, False]))


@pytest.fixture(scope='module')
def gov(crazyflie):
    vehicle, gains = crazyflie
    return designed_governor(vehicle, gains, ErgParams(dsm='opt_inv', kappa_s=5.4))


def _inputs(rng, lead=()):
    x = hover_state(rng.uniform(-1, 1, size=lead + (3,)) + np.array([0, 0, 1.0]))
    x[..., 6:9] = rng.normal(scale=0.3, size=lead + (3,))
    v = np.concatenate([x[..., :3] + rng.normal(scale=0.05, size=lead + (3,)),
                        np.zeros(lead + (1,))], axis=-1)
    r = np.concatenate([rng.uniform(-2.5, 2.5, size=lead + (3,)),
                        rng.uniform(-1, 1, size=lead + (1,))], axis=-1)
    return x, v, r


@pytest.mark.unit
def test_step_is_pure_and_deterministic(gov, rng):
    x, v, r = _inputs(rng)
    copies = [a.copy() for a in (x, v, r)]
    a = governor_step(x, v, r, WORLD, gov)
    b = governor_step(x, v, r, WORLD, gov)
    for before, after in zip(copies, (x, v, r)):
        np.testing.assert_array_equal(before, after)
    np.testing.assert_array_equal(a.v, b.v)
    assert a.delta >= 0.0


@pytest.mark.unit
def test_a_precomputed_admissible_goal_gives_the_same_step(gov, rng):
    """goal_admissible=True with admissible_reference(r) is the per-step computation done
    once: same output, for goals inside walls, beyond them and inside obstacles."""
    x, v, r = _inputs(rng, (64,))
    r[:16, :3] *= 2.0                                  # many beyond the walls
    r[16:20, :3] = WORLD.obstacle_centers[:4]          # inside obstacles
    goal = admissible_reference(r, WORLD, gov)
    assert not np.allclose(goal[:20, :3], r[:20, :3])
    np.testing.assert_array_equal(goal[..., 3], r[..., 3])
    direct = governor_step(x, v, r, WORLD, gov)
    cached = governor_step(x, v, goal, WORLD, gov, goal_admissible=True)
    np.testing.assert_array_equal(cached.v, direct.v)
    np.testing.assert_array_equal(cached.delta, direct.delta)


@pytest.mark.unit
def test_a_catch_up_step_is_steps_times_as_long_and_keeps_the_margins(gov, rng):
    """steps=k (a late tick in the nodes) moves v k times as far where nothing is active,
    never faster than the speed cap per second, and never past a static margin."""
    empty = World(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0),
                  np.zeros(0, dtype=bool))
    x, v, r = _inputs(rng, (64,))
    one = governor_step(x, v, r, empty, gov)
    two = governor_step(x, v, r, empty, gov, steps=2)
    np.testing.assert_allclose(two.v - v, 2.0 * (one.v - v), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(two.delta, one.delta)
    near = v.copy()                 # within 5 cm of the +x wall, goals beyond it
    near[:, 0] = 3.0 - gov.vehicle.radius - rng.uniform(0.0, 0.05, 64)
    near[:, 1:3] = [0.0, 1.0]
    x = hover_state(near[:, :3])
    x[:, 6] = 0.5
    v, r = near, near + np.array([2.0, 0.0, 0.0, 0.0])
    for k in (2, 5):
        out = governor_step(x, v, r, WORLD, gov, steps=k)
        speed = np.linalg.norm(out.v[..., :3] - v[..., :3], axis=-1) / (k * gov.erg.dt)
        assert np.all(speed <= gov.erg.reference_speed_max * (1 + 1e-12))
        margin = gov.erg.walls.delta
        before = wall_clearance(v[..., :3], WORLD, gov.vehicle.radius).min(axis=-1)
        after = wall_clearance(out.v[..., :3], WORLD, gov.vehicle.radius).min(axis=-1)
        assert np.all(after >= np.minimum(before, margin) - 1e-12)


@pytest.mark.unit
def test_batched_step_matches_single_calls(gov, rng):
    x, v, r = _inputs(rng, (3, 4))
    nb = NeighbourSet(rng.uniform(-2, 2, size=(3, 4, 2, 3)), rng.random((3, 4, 2)) > 0.3)
    gov_a = Governor(gov.vehicle, gov.gains, gov.erg, agent_constraints=True, design=gov.design)
    batched = governor_step(x, v, r, WORLD, gov_a, neighbours=nb)
    for idx in np.ndindex(x.shape[:-1]):
        single = governor_step(x[idx], v[idx], r[idx], WORLD, gov_a,
                               neighbours=NeighbourSet(nb.points[idx], nb.valid[idx]))
        np.testing.assert_allclose(batched.v[idx], single.v, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(batched.delta[idx], single.delta, rtol=1e-12)


@pytest.mark.unit
@pytest.mark.parametrize('bad', [np.nan, np.inf, -np.inf])
def test_non_finite_goal_holds_the_reference(gov, rng, bad):
    x, v, r = _inputs(rng)
    r[1] = bad
    out = governor_step(x, v, r, WORLD, gov)
    np.testing.assert_array_equal(out.v, v)
    assert out.delta == 0.0


def _single(gov, goals, world, duration):
    agent = AgentSpec(1, np.array([0.0, 0.0, 1.0]), 0.0, tuple(goals))
    return Scenario('unit', gov.vehicle, gov.gains, gov.erg, world, (agent,), duration)


@pytest.mark.integration
def test_goal_inside_obstacle_ends_at_nearest_admissible_point(gov):
    world = World(np.zeros((0, 3)), np.zeros(0), np.array([[2.0, 0.0, 1.0]]), np.array([0.5]),
                  np.array([False]))
    # goal 0.2 m inside the sphere, on the line from the start: nearest admissible point is
    # on the margin sphere at clearance delta_o.
    sc = _single(gov, [Goal(0.1, np.array([1.7, 0.1, 1.0]), 0.0, False)], world, 8.0)
    res = simulate(sc, gov)
    h = obstacle_clearance(res.v[:, 0, :3], world, gov.vehicle.radius)[:, 0]
    assert h.min() >= gov.erg.obstacles.delta - 1e-9
    tail = res.v[-1000:, 0, :3]
    assert np.ptp(tail, axis=0).max() < 1e-3  # at rest: no orbit, no oscillation
    # The field's fixed point is within the smoothing radius eta of the margin point: there
    # the attraction l(r - p^v, eta) of (27) has fallen to the repulsion's size.
    assert gov.erg.obstacles.delta <= h[-1] <= gov.erg.obstacles.delta + gov.erg.eta + 1e-3
    radial = (res.v[-1, 0, :3] - world.obstacle_centers[0])
    goal_dir = np.array([1.7, 0.1, 1.0]) - world.obstacle_centers[0]
    cos = radial @ goal_dir / np.linalg.norm(radial) / np.linalg.norm(goal_dir)
    assert cos > 0.999
    assert obstacle_clearance(res.x[:, 0, :3], world, gov.vehicle.radius).min() >= 0.0


@pytest.mark.integration
def test_goal_outside_walls_ends_at_the_wall_margin(gov):
    world = World(np.array([[1.0, 0.0, 0.0]]), np.array([1.5]), np.zeros((0, 3)), np.zeros(0),
                  np.zeros(0, bool))
    sc = _single(gov, [Goal(0.1, np.array([3.0, 0.5, 1.0]), 0.0, False)], world, 12.0)
    res = simulate(sc, gov)
    h_v = wall_clearance(res.v[:, 0, :3], world, gov.vehicle.radius)[:, 0]
    assert h_v.min() >= gov.erg.walls.delta - 1e-9
    # Gamma_w of (57) shrinks like h^2, so p^v creeps onto the margin monotonically.
    assert gov.erg.walls.delta <= h_v[-1] <= 0.1
    assert np.all(np.diff(h_v[-2500:]) <= 1e-12)
    # ... and slides along it towards the foot of the goal (y = 0.5), without overshoot.
    assert 0.35 < res.v[-1, 0, 1] <= 0.5
    assert np.all(np.diff(res.v[-2500:, 0, 1]) >= -1e-12)
    assert wall_clearance(res.x[:, 0, :3], world, gov.vehicle.radius).min() >= 0.0


def test_a_governor_is_given_its_design_and_solves_nothing(gov, monkeypatch):
    """Governor takes its offline design explicitly (no hidden solve, no hidden load):
    without one it is refused; with one, nothing of the offline design runs."""
    import derg_ros.core.governor_constants as governor_module
    from derg_ros.design import store
    assert not hasattr(governor_module, 'offline_design')   # the core reads no design
    with pytest.raises(TypeError, match='design'):
        Governor(gov.vehicle, gov.gains, gov.erg)                    # noqa: B018

    def refuse(*_args, **_kwargs):
        raise AssertionError('Governor ran the offline design')
    monkeypatch.setattr(store, 'offline_design', refuse)
    again = Governor(gov.vehicle, gov.gains, gov.erg, design=gov.design)
    np.testing.assert_array_equal(again.constants, gov.constants)
    assert again == gov and {'controller', 'constants'} <= set(vars(again))
