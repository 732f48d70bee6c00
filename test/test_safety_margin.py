"""DSM terms (39), (47), (55), (56), (58)."""

import numpy as np
import pytest

from derg_ros.core.safety_margin import (
    block_quadratic,
    block_quadratic_rows,
    dsm_position_constraints,
    dsm_saturation_invariant,
    dsm_yaw,
    motor_margin,
    signed_square_threshold,
    total_dsm,
)

pytestmark = pytest.mark.unit


def test_block_quadratic_matches_full_form(rng):
    block = np.array([[2.0, 0.3], [0.3, 0.5]])
    e, e_dot = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    full = np.kron(block, np.eye(3))
    z = np.concatenate([e, e_dot], axis=-1)
    expected = np.einsum('ni,ij,nj->n', z, full, z)
    np.testing.assert_allclose(block_quadratic_rows(block, e, e_dot), expected)
    assert block_quadratic(block, e[1], e_dot[1]) == pytest.approx(expected[1])


def test_motor_margin_hand_values():
    u = np.array([2.659, 2.659, 2.659, 2.659])
    assert motor_margin(u, 0.0, 3.5) == pytest.approx((3.5 - 2.659) / 1.75)
    assert motor_margin(np.array([3.6, 2.0, 2.0, 2.0]), 0.0, 3.5) < 0
    assert dsm_yaw(motor_margin(np.array([3.6, 2.0, 2.0, 2.0]), 0.0, 3.5), 1.8) == 0.0


def test_invariant_dsm_takes_the_smaller_term():
    gamma = (0.32, 0.50)
    u = np.full(4, 2.659)
    level = (0.32 - 0.1) / 0.41
    assert dsm_saturation_invariant(0.1, min(gamma), 0.5 * sum(gamma),
                                    motor_margin(u, 0.0, 3.5), 2.0) == pytest.approx(
        2.0 * min(level, (3.5 - 2.659) / 1.75))


def test_signed_threshold_is_negative_beyond_the_constraint():
    assert signed_square_threshold(-0.2, 9.625) == pytest.approx(-9.625 * 0.04)
    d = dsm_position_constraints(np.array([0.5, -0.01]), 0.0, 9.625, 1.5)
    assert d == pytest.approx(-1.5 * 9.625 * 1e-4)
    assert np.isinf(dsm_position_constraints(np.zeros(0), 0.0, 9.6, 1.5))


def test_total_dsm_eq39():
    assert total_dsm(2.0, 0.5, np.inf, 0.7) == 0.5
    assert total_dsm(-1.0, 0.5, np.inf, np.inf) == 0.0
