"""PSC (12)-(15): hover, attitude construction, convergence, batching."""

import numpy as np
import pytest

from derg_ros.core.control import (
    Controller,
    attitude_error,
    desired_attitude,
    pre_stabilizing_control,
)
from derg_ros.core.model import hover_state, rk4_step, rotation_matrix

pytestmark = pytest.mark.unit


def test_hover_gives_hover_voltages(crazyflie):
    vehicle, gains = crazyflie
    ctrl = Controller(vehicle, gains)
    x = hover_state(np.array([1.0, 1.0, 1.0]), 0.3)
    out = pre_stabilizing_control(x, np.array([1.0, 1.0, 1.0, 0.3]), ctrl)
    np.testing.assert_allclose(out.voltages, vehicle.hover_voltage, rtol=1e-9)
    np.testing.assert_allclose(out.torque, 0.0, atol=1e-12)
    assert out.thrust == pytest.approx(vehicle.mass * vehicle.gravity)


def test_desired_attitude_points_thrust_and_heading(rng):
    td = rng.normal(size=(40, 3)) + np.array([0, 0, 2.0])
    yaw = rng.uniform(-3, 3, size=40)
    r_d = desired_attitude(td, yaw)
    np.testing.assert_allclose(r_d[..., :, 2], td / np.linalg.norm(td, axis=-1)[:, None],
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r_d), 1.0, atol=1e-12)
    level = desired_attitude(np.array([0.0, 0.0, 1.0]), np.array(0.8))
    np.testing.assert_allclose(level, rotation_matrix(np.array([0.0, 0.0, 0.8])), atol=1e-12)


def test_attitude_error_vanishes_at_target_and_is_odd(rng):
    r = rotation_matrix(rng.uniform(-1, 1, size=3))
    np.testing.assert_allclose(attitude_error(r, r), 0.0, atol=1e-12)
    small = rotation_matrix(np.array([0.01, 0.0, 0.0]))
    np.testing.assert_allclose(attitude_error(small, np.eye(3)), [0.01, 0, 0], rtol=1e-3)
    np.testing.assert_allclose(attitude_error(np.eye(3), small), [-0.01, 0, 0],
                               rtol=1e-3)
    for _ in range(20):                  # odd: swapping R and R^d, or reversing the rotation
        a, b = rotation_matrix(rng.uniform(-3, 3, size=3)), rotation_matrix(
            rng.uniform(-3, 3, size=3))
        np.testing.assert_allclose(attitude_error(b, a), -np.array(attitude_error(a, b)),
                                   rtol=0, atol=1e-15)
        angles = rng.uniform(-1.5, 1.5, size=3) * (np.arange(3) == rng.integers(3))
        np.testing.assert_allclose(attitude_error(rotation_matrix(-angles), np.eye(3)),
                                   -np.array(attitude_error(rotation_matrix(angles),
                                                            np.eye(3))), atol=1e-15)


def test_small_step_converges_without_saturation(crazyflie):
    vehicle, gains = crazyflie
    ctrl = Controller(vehicle, gains)
    x = hover_state(np.array([0.0, 0.0, 1.0]))
    v = np.array([0.15, -0.1, 1.1, 0.2])   # (0.3, -0.2, 1.2, 0.4) asks for 3.70 V at first
    for _ in range(4000):
        out = pre_stabilizing_control(x, v, ctrl)
        assert np.all((vehicle.motor_voltage_min <= out.voltages)    # unclamped: the PSC
                      & (out.voltages <= vehicle.motor_voltage_max))  # never asked for more
        x = rk4_step(x, out.voltages, 0.002, vehicle, ctrl.mixer)
    np.testing.assert_allclose(x[:3], v[:3], atol=1e-3)
    assert x[5] == pytest.approx(0.2, abs=1e-3)


def test_batched_control_matches_single_calls(crazyflie, rng):
    vehicle, gains = crazyflie
    ctrl = Controller(vehicle, gains)
    x = rng.normal(scale=0.2, size=(2, 3, 12))
    v = rng.normal(scale=0.5, size=(2, 3, 4))
    batched = pre_stabilizing_control(x, v, ctrl)
    for idx in np.ndindex(x.shape[:-1]):
        single = pre_stabilizing_control(x[idx], v[idx], ctrl)
        np.testing.assert_allclose(batched.voltages[idx], single.voltages, rtol=1e-12)
        np.testing.assert_allclose(batched.thrust[idx], single.thrust, rtol=1e-12)
