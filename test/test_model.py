"""Model (3)-(6): motor map, kinematics, saturation, integrator."""

import numpy as np
import pytest

from derg_ros.core.model import (
    ATT,
    hover_state,
    mixer_matrix,
    rk4_step,
    rotation_matrix,
    state_derivative,
    voltages_from_wrench,
    wrench_from_voltages,
)
from derg_ros.core.rotation import euler_from_rotation

pytestmark = pytest.mark.unit


def test_mixer_round_trip_and_hover(crazyflie):
    vehicle, _ = crazyflie
    m = mixer_matrix(vehicle)
    u = np.array([0.4, 1e-4, -2e-4, 3e-5])
    np.testing.assert_allclose(wrench_from_voltages(voltages_from_wrench(u, np.linalg.inv(m)),
                                                    m), u, rtol=1e-12, atol=1e-15)
    hover = np.full(4, vehicle.hover_voltage)
    np.testing.assert_allclose(wrench_from_voltages(hover, m),
                               [vehicle.mass * vehicle.gravity, 0, 0, 0], atol=1e-15)
    assert vehicle.hover_voltage == pytest.approx(2.6592, abs=1e-4)
    assert vehicle.thrust_max == pytest.approx(0.588, abs=1e-9)


def test_rotation_is_orthonormal_and_inverts(rng):
    euler = rng.uniform([-1.2, -1.2, -3], [1.2, 1.2, 3], size=(50, 3))
    r = rotation_matrix(euler)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    np.testing.assert_allclose(euler_from_rotation(r), euler, atol=1e-10)


def test_hover_is_an_equilibrium(crazyflie):
    vehicle, _ = crazyflie
    x = hover_state(np.array([1.0, 2.0, 3.0]), 0.7)
    dx = state_derivative(x, np.full(4, vehicle.hover_voltage), vehicle, mixer_matrix(vehicle))
    np.testing.assert_allclose(dx, 0.0, atol=1e-12)


def test_voltages_are_clamped_inside_the_physics(crazyflie):
    vehicle, _ = crazyflie
    m = mixer_matrix(vehicle)
    x = hover_state(np.zeros(3))
    high = state_derivative(x, np.array([9.0, 3.5, 5.0, 3.5]), vehicle, m)
    capped = state_derivative(x, np.full(4, 3.5), vehicle, m)
    np.testing.assert_array_equal(high, capped)
    low = state_derivative(x, np.array([-2.0, 0.0, 0.0, 0.0]), vehicle, m)
    np.testing.assert_allclose(low[8], -vehicle.gravity)


def test_batched_derivative_matches_single_calls(crazyflie, rng):
    vehicle, _ = crazyflie
    m = mixer_matrix(vehicle)
    x = rng.normal(scale=0.3, size=(3, 4, 12))
    u = rng.uniform(1.0, 3.4, size=(3, 4, 4))
    batched = state_derivative(x, u, vehicle, m)
    for idx in np.ndindex(x.shape[:-1]):
        np.testing.assert_allclose(batched[idx], state_derivative(x[idx], u[idx], vehicle, m),
                                   rtol=1e-12, atol=1e-14)


def test_rk4_is_fourth_order(crazyflie):
    vehicle, _ = crazyflie
    m = mixer_matrix(vehicle)
    x0 = hover_state(np.zeros(3))
    x0[9:12] = [2.0, -1.0, 0.5]
    u = np.array([2.7, 2.6, 2.65, 2.62])

    def run(dt, t=0.2):
        x = x0.copy()
        for _ in range(int(round(t / dt))):
            x = rk4_step(x, u, dt, vehicle, m)
        return x

    ref = run(0.0005)
    e1 = np.linalg.norm((run(0.004) - ref)[ATT])
    e2 = np.linalg.norm((run(0.002) - ref)[ATT])
    assert e1 / e2 > 10.0


def test_one_rotation_serves_the_model_and_the_codecs(rng):
    """derg_ros.core.rotation is the one ZYX convention: the model's compiled R equals it entry for
    entry, R^T and R invert each other, the quaternion of the angles rotates as R does, and
    the codecs' twist is R^T p_dot (a hand-checked case: yaw 90 deg takes world x to body -y)."""
    from derg_msgs_py.stream_codecs import odometry_values, state_from_odometry_values
    from derg_ros.core.rotation import (
        body_from_world,
        quaternion_from_euler,
        rotation_entries,
        world_from_body,
    )
    for _ in range(20):
        euler = rng.uniform(-1.4, 1.4, size=3)
        r = np.array(rotation_entries(*euler)).reshape(3, 3)
        np.testing.assert_array_equal(rotation_matrix(euler), r)
        v = rng.normal(size=3)
        np.testing.assert_allclose(world_from_body(*euler, *body_from_world(*euler, *v)), v,
                                   atol=1e-14)
        qx, qy, qz, qw = quaternion_from_euler(*euler)     # R v = q v q*
        qv = np.array([qx, qy, qz])
        rotated = v + 2.0 * np.cross(qv, np.cross(qv, v) + qw * v)
        np.testing.assert_allclose(r @ v, rotated, atol=1e-14)
    np.testing.assert_allclose(body_from_world(0.0, 0.0, np.pi / 2, 1.0, 0.0, 0.0),
                               [0.0, -1.0, 0.0], atol=1e-15)
    x = np.concatenate([rng.normal(size=3), rng.uniform(-1.4, 1.4, size=3),
                        rng.normal(size=6)])
    values = odometry_values(x)
    np.testing.assert_allclose(values[7:10], body_from_world(*x[3:6], *x[6:9]), atol=1e-15)
    np.testing.assert_allclose(state_from_odometry_values(values), x, atol=1e-12)
