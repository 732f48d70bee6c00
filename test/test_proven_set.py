"""The proven invariant set of the 12-state loop (design/interval_dual.py, remainder.py,
proven_set.py): verified derivatives that contain the true ones, the interval Jacobian of
the flown loop against finite differences at points of its box, the remainder bound, the
independent check of every step of the proof, and the nonlinear loop from the set's
boundary staying inside it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mpmath import iv

from derg_ros.config.files import config_dir
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.core.control import Controller, pre_stabilizing_control
from derg_ros.core.model import rk4_step
from derg_ros.design.interval_dual import IntervalDual, UndecidedError
from derg_ros.design.invariant import closed_loop, closed_loop_jacobian, reach
from derg_ros.design.proven_set import (
    ProvenSet,
    check_proven_set,
    largest_proven_set,
    lmi_margin,
)
from derg_ros.design.remainder import closed_loop_intervals, remainder_bound, sub_boxes

VEHICLE = str(config_dir() / 'crazyflie.yaml')


def test_interval_duals_contain_the_value_and_derivative_of_every_point():
    x, y = IntervalDual.box([0.1, -0.4], [0.3, 0.2])
    f = (x * y + x.sin()) / (2.0 + y.cos()) - (1.0 + x * x).sqrt()
    rng = np.random.default_rng(0)
    for _ in range(200):
        a, b = rng.uniform(0.1, 0.3), rng.uniform(-0.4, 0.2)
        value = (a * b + math.sin(a)) / (2 + math.cos(b)) - math.sqrt(1 + a * a)
        h = 1e-7
        fa = lambda s, t: (s * t + math.sin(s)) / (2 + math.cos(t)) - math.sqrt(1 + s * s)  # noqa: E731
        grad = ((fa(a + h, b) - fa(a - h, b)) / (2 * h), (fa(a, b + h) - fa(a, b - h)) / (2 * h))
        assert f.value.a <= value <= f.value.b
        for g, d in zip(f.grad, grad, strict=True):
            assert g.a - 1e-6 <= d <= g.b + 1e-6


def test_an_undecided_comparison_raises_instead_of_guessing():
    (x,) = IntervalDual.box([-0.1], [0.2])
    with pytest.raises(UndecidedError):
        max(x, 0.0)
    assert min(x, 1.0) is x            # decided: x < 1 on the whole box
    assert abs(IntervalDual(iv.mpf([-2, -1]))).value.a == 1


def test_sub_boxes_cover_the_box():
    half = np.linspace(0.1, 1.2, 12)
    boxes = sub_boxes(half, (3, 4))
    assert len(boxes) == 4
    lows, highs = np.array([b[0] for b in boxes]), np.array([b[1] for b in boxes])
    assert np.allclose(lows.min(axis=0), -half) and np.allclose(highs.max(axis=0), half)


@pytest.fixture(scope='module')
def loop():
    vehicle, gains = load_vehicle_config(VEHICLE)
    a, _, _ = closed_loop_jacobian(vehicle, gains)
    return vehicle, gains, a


def test_the_interval_jacobian_holds_the_flown_loop_at_points_of_its_box(loop):
    vehicle, gains, a = loop
    half = np.array([0.004, 0.004, 0.006, 0.003, 0.003, 0.002,
                     0.01, 0.01, 0.017, 0.03, 0.03, 0.008])
    bounds = closed_loop_intervals(*load_vehicle_config(VEHICLE), half)
    assert not isinstance(bounds, str), bounds
    rhs, voltages = closed_loop(vehicle, gains, np.zeros(4))
    rng = np.random.default_rng(1)
    c = remainder_bound(bounds, a)
    for _ in range(60):
        x = rng.uniform(-1.0, 1.0, 12) * half
        jac = np.empty((12, 12))
        for j in range(12):
            dx = np.zeros(12)
            dx[j] = 1e-7
            jac[:, j] = (rhs(x + dx) - rhs(x - dx)) / 2e-7
        slack = 1e-5 * (1.0 + np.abs(jac))
        assert np.all(jac >= bounds.jacobian_low - slack)
        assert np.all(jac <= bounds.jacobian_high + slack)
        u = voltages(x)
        assert np.all(u >= bounds.voltage_low) and np.all(u <= bounds.voltage_high)
        r = rhs(x) - rhs(np.zeros(12)) - a @ x          # the remainder obeys |r| <= C |e|
        assert np.all(np.abs(r) <= c @ np.abs(x) + 1e-12)
    assert np.all(bounds.rest < 1e-12)


def test_a_box_where_a_motor_can_clamp_is_not_proven():
    half = np.full(12, 0.5)
    assert isinstance(closed_loop_intervals(*load_vehicle_config(VEHICLE), half), str)


@pytest.fixture(scope='module')
def proven():
    found, log = largest_proven_set(*load_vehicle_config(VEHICLE))
    assert found is not None, log
    return found


def test_every_step_of_the_proof_checks_out_without_the_solver(proven, loop):
    vehicle = loop[0]
    assert check_proven_set(proven, u_min=vehicle.motor_voltage_min,
                            u_max=vehicle.motor_voltage_max) == []
    assert lmi_margin(proven) <= 1e-9


def test_the_check_refuses_a_set_larger_than_its_proof(proven, loop):
    vehicle = loop[0]
    larger = ProvenSet(0.5 * proven.p, proven.sigma, proven.half_widths, proven.decay,
                       proven.a, proven.c, proven.intervals)
    failures = check_proven_set(larger, u_min=vehicle.motor_voltage_min,
                                u_max=vehicle.motor_voltage_max)
    assert any('LMI' in f for f in failures) and any('box' in f for f in failures)
    narrow = check_proven_set(proven, u_min=vehicle.motor_voltage_min,
                              u_max=float(proven.intervals.voltage_high.max()) - 1e-3)
    assert any('voltages' in f for f in narrow)


def test_the_flown_loop_from_the_boundary_stays_in_the_set(proven, loop):
    """From points of V = 1 the loop with the reference held (RK4, 0.1 ms, and the 2 ms
    zero-order hold the simulator flies) keeps V below 1 and the motors in limits."""
    vehicle, gains, _ = loop
    ctrl = Controller(vehicle, gains)
    root = np.linalg.cholesky(np.linalg.inv(proven.p))
    rng = np.random.default_rng(2)
    for hold in (1, 20):
        for _ in range(20):
            d = rng.normal(size=12)
            x = root @ (d / np.linalg.norm(d))
            for k in range(600):
                if k % hold == 0:
                    u = pre_stabilizing_control(x, np.zeros(4), ctrl).voltages
                    assert np.all(u > vehicle.motor_voltage_min)
                    assert np.all(u < vehicle.motor_voltage_max)
                x = rk4_step(x, u, 1e-4, vehicle, ctrl.mixer)
                assert x @ proven.p @ x <= 1.0 + 1e-9
    assert np.all(reach(np.eye(12), proven.p) <= proven.half_widths * (1 + 1e-9))


@pytest.fixture(scope='module')
def proven_governor():
    from dataclasses import replace

    from derg_ros.config.scenario import load_scenario
    from derg_ros.design.store import designed_governor

    scenario = load_scenario(config_dir() / 'scenarios' / 'fig8.yaml')
    erg = replace(scenario.erg, certificate='proven')
    return scenario, designed_governor(scenario.vehicle, scenario.gains, erg)


def test_the_level_is_the_same_about_any_heading(proven_governor):
    from derg_ros.core.safety_margin import proven_level

    _, gov = proven_governor
    p = gov.design.proven
    rng = np.random.default_rng(3)
    e = rng.normal(size=12) * reach(np.eye(12), p) * 0.3
    v0 = np.array([1.0, -2.0, 1.5, 0.0])
    x0 = e.copy()
    x0[0:3] += v0[:3]
    assert proven_level(x0, v0, p) == pytest.approx(e @ p @ e, rel=1e-12)
    for yaw in (0.7, -2.9, 3.1):
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        x = x0.copy()
        x[0:3] = v0[:3] + rot @ e[0:3]
        x[6:9] = rot @ e[6:9]
        x[5] = e[5] + yaw
        v = np.array([*v0[:3], yaw])
        assert proven_level(x, v, p) == pytest.approx(e @ p @ e, rel=1e-9)


def test_a_step_that_would_leave_the_proven_set_is_shortened(proven_governor):
    from derg_ros.core.governor import governor_step
    from derg_ros.core.model import hover_state
    from derg_ros.core.safety_margin import proven_level

    scenario, gov = proven_governor
    start = scenario.agents[0].start
    x, v = hover_state(start), np.array([*start, 0.0])
    far = np.array([start[0] + 3.0, start[1], start[2], 1.0])
    out = governor_step(x, v, far, scenario.world, gov)
    level = proven_level(x, out.v, gov.design.proven)
    assert 0.99 < level <= 1.0                       # as far as the set allows, no further
    assert 0.0 < np.linalg.norm(out.v[:3] - v[:3]) < gov.erg.dt * gov.erg.kappa_s
    assert out.dsm_s == pytest.approx(gov.erg.kappa_s * min(1.0, 0.48), rel=0.05)


def test_the_proven_certificate_needs_a_design_with_its_set(proven_governor):
    from dataclasses import replace

    from derg_ros.core.governor_constants import Governor

    _, gov = proven_governor
    with pytest.raises(ValueError, match='proven set'):
        Governor(gov.vehicle, gov.gains, gov.erg, design=replace(gov.design, proven=None))
