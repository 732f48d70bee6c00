"""The invariant ellipsoid of the linearised 12-state closed loop (design/invariant.py):
the Jacobian against hand-derived entries, the LMI's residual, the bounds at the set's
vertices, and the linear loop from those vertices staying in the set."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from derg_ros.config.files import config_dir
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.design.invariant import (
    bound_rows,
    closed_loop_jacobian,
    invariant_ellipsoid,
    lmi_residual,
    motor_margins,
    reach,
    vertex,
    voltage_extremes,
)

TILT = 0.3
"""[rad] The attitude bound the tests ask of the set."""


@pytest.fixture(scope='module')
def loop():
    vehicle, gains = load_vehicle_config(config_dir() / 'crazyflie.yaml')
    a, k, u_hover = closed_loop_jacobian(vehicle, gains)
    return vehicle, gains, a, k, u_hover


@pytest.fixture(scope='module')
def ellipsoid(loop):
    vehicle, _, a, k, u_hover = loop
    rows, bounds = bound_rows(k, motor_margins(vehicle, u_hover), tilt_max=TILT)
    return rows, bounds, invariant_ellipsoid(a, rows, bounds, decay=0.2)


@pytest.mark.unit
def test_the_jacobian_is_the_hand_derived_vertical_loop_and_hurwitz(loop):
    """About hover, z'' = (T - m g) / m with T = m (g - k_P e_z - k_D e_z'): the row of z''
    is -k_P on z and -k_D on z'; the hover voltages are the vehicle's; every eigenvalue is
    stable; a step ten times larger gives the same Jacobian."""
    vehicle, gains, a, k, u_hover = loop
    assert a[8, 2] == pytest.approx(-gains.k_p, rel=1e-6)
    assert a[8, 8] == pytest.approx(-gains.k_d, rel=1e-6)
    assert np.allclose(a[0:3, 6:9], np.eye(3), atol=1e-9)                   # p' = velocity
    assert np.allclose(u_hover, vehicle.hover_voltage, rtol=1e-9)
    assert np.linalg.eigvals(a).real.max() < 0.0
    a10, k10, _ = closed_loop_jacobian(vehicle, gains, step=1e-5)
    assert np.allclose(a10, a, rtol=1e-4, atol=1e-6) and np.allclose(k10, k, rtol=1e-4,
                                                                     atol=1e-6)


@pytest.mark.unit
def test_the_lmi_holds_and_the_set_keeps_every_bound(loop, ellipsoid):
    _, _, a, k, u_hover = loop
    rows, bounds, p = ellipsoid
    assert np.linalg.eigvalsh(p).min() > 0.0
    assert lmi_residual(a, p, decay=0.2) <= 1e-6
    assert np.all(reach(rows, p) <= bounds * (1.0 + 1e-5))
    assert np.isclose(reach(rows, p) / bounds, 1.0, atol=1e-4).any()    # as large as allowed
    low, high = voltage_extremes(k, p, u_hover)
    vehicle = loop[0]
    assert low.min() >= vehicle.motor_voltage_min - 1e-5
    assert high.max() <= vehicle.motor_voltage_max + 1e-5


@pytest.mark.unit
def test_the_linear_loop_from_each_vertex_stays_in_the_set(loop, ellipsoid):
    """From the vertex of each bound, e(t) = expm(A t) e0: V = e^T P e never rises, and
    decays at least at rate 2 lambda."""
    _, _, a, _, _ = loop
    rows, _, p = ellipsoid
    for row in rows:
        e0 = vertex(row, p)
        assert e0 @ p @ e0 == pytest.approx(1.0, rel=1e-9)
        for t in np.linspace(0.0, 5.0, 51):
            e = expm(a * t) @ e0
            assert e @ p @ e <= np.exp(-0.4 * t) + 1e-6


@pytest.mark.unit
def test_a_decay_faster_than_the_loop_has_no_invariant_set(loop):
    """The check can fail: no ellipsoid decays faster than the slowest eigenvalue."""
    vehicle, _, a, k, u_hover = loop
    slowest = -np.linalg.eigvals(a).real.max()
    rows, bounds = bound_rows(k, motor_margins(vehicle, u_hover), tilt_max=TILT)
    with pytest.raises(RuntimeError, match='no solution'):
        invariant_ellipsoid(a, rows, bounds, decay=1.5 * slowest)
