"""Certificate holes found by fuzzing the governor offline (issue 19): the decentralized
worst-case point, starts the policy cannot certify, goals between two governor steps."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from harness import CRAZYFLIE

from derg_ros.config.scenario import load_scenario
from derg_ros.core.checks import ConfigError
from derg_ros.sim.batch import first_steps_at_or_after
from derg_ros.sim.simulator import simulate

pytestmark = pytest.mark.integration
R_A = 0.08

PAIR = """
name: pair
vehicle_config: {crazyflie}
duration: {duration}
agent_shape: {shape}
erg: {{dsm: opt_inv, kappa_s: 5.4, yaw_erg: true, s_a: {s_a},
      agents: {{kappa: 50.0, zeta: 1.5, delta: 0.1, alpha: 0.1}}}}
radio: {{policy: {policy}, rate: 100.0, timeout: 0.1}}
world: {{}}
agents:
  - {{id: 1, start: [0.0, 0.0, 1.0], goals: {goals}}}
  - {{id: 2, start: [{gap}, 0.0, 1.0]}}
"""


def pair(tmp_path, *, gap=3.0, s_a=0.7, policy='decentralized', shape='cylinder',
         goals='[]', duration=2.0):
    path = tmp_path / 'pair.yaml'
    path.write_text(PAIR.format(crazyflie=CRAZYFLIE, gap=gap, s_a=s_a, policy=policy,
                                shape=shape, goals=goals, duration=duration))
    return load_scenario(path)


def test_the_worst_case_point_never_lies_behind_the_reference():
    from derg_ros.core.navigation import (
        ConstraintTuning,
        NeighbourSet,
        agent_constraints_into,
        constraint_scratch,
        pack_neighbours,
        tuning_vector,
    )
    from derg_ros.radio.receiver import WORST_CASE_EPSILON, worst_case_reference
    p_v = np.array([0.0, 0.0, 1.0])
    s_a = 0.7
    far = worst_case_reference(np.array([[2.0, 0.0, 1.0]]), p_v, s_a)
    np.testing.assert_allclose(far, [[2.0 - s_a, 0.0, 1.0]])         # Remark 1 as printed
    near = worst_case_reference(np.array([[0.25, 0.0, 1.0]]), p_v, s_a)
    np.testing.assert_allclose(near, [[WORST_CASE_EPSILON, 0.0, 1.0]])  # not at -0.45
    tuning = ConstraintTuning(50.0, 1.5, 0.1, 0.0)
    for k_point in ([0.25, 0.0, 1.0], [0.25, 0.1, 3.0]):           # the z gap is ignored
        wc = worst_case_reference(np.array([k_point]), p_v, s_a, cylinder=True)
        rho, cons = np.zeros(3), constraint_scratch(1)
        agent_constraints_into(p_v, pack_neighbours(NeighbourSet(wc, np.array([True])), ())[0],
                               R_A, s_a, tuning_vector(tuning), True, rho, *cons, 0)
        away = -np.array(k_point[:2]) / np.linalg.norm(k_point[:2])
        assert cons.normal[0, :2] @ away == pytest.approx(1.0)       # away from p_k
        assert rho[:2] @ away > 0.0                                   # repulsion too
        assert cons.clearance[0] == pytest.approx(-2 * R_A - 2 * s_a, abs=1e-5)


def test_close_decentralized_agents_hold_instead_of_pulling_together(tmp_path):
    """Two agents hovering 0.25 m apart with S_a = 0.7 collided after 0.35 s (0.0002 m):
    the worst-case point lay behind p^v_i and the repulsion pointed at the neighbour."""
    scenario = pair(tmp_path)
    starts = [dataclasses.replace(a, start=np.array([0.25 * k, 0.0, 1.0]))
              for k, a in enumerate(scenario.agents)]       # past the loader, on purpose
    result = simulate(dataclasses.replace(scenario, agents=tuple(starts)))
    assert result.pair_distance.min() >= 0.25 - 1e-6
    np.testing.assert_allclose(result.v[-1, :, :3], [[0.0, 0.0, 1.0], [0.25, 0.0, 1.0]],
                               atol=1e-9)                   # the references hold
    assert result.held.all()


def test_the_loader_refuses_starts_the_policy_cannot_certify(tmp_path):
    with pytest.raises(ConfigError) as err:
        pair(tmp_path, gap=2.0)                         # needs 2 R_a + 3 S_a = 2.26 m
    message = str(err.value)
    assert '\n' not in message
    assert ('agents 1 and 2 start 2.000 m apart (xy), closer than the 2.260 m that (37)-(38) '
            'need at t = 0 (2 R_a + 3 S_a, decentralized policy)') in message
    pair(tmp_path, gap=2.0, policy='distributed')       # 1.56 m is enough sharing p^v
    with pytest.raises(ConfigError, match=r'1.000 m apart \(3-D\), closer than the 1.560 m'):
        pair(tmp_path, gap=1.0, policy='distributed', shape='sphere')
    pair(tmp_path, gap=2.3)


def test_a_goal_between_two_steps_is_applied_at_the_next_one(tmp_path):
    np.testing.assert_array_equal(first_steps_at_or_after(np.array([0.3027, 0.3, 0.0]),
                                                          0.002), [152, 150, 0])
    scenario = pair(tmp_path, gap=4.0, policy='distributed', duration=1.5,
                    goals='[{t: 0.3027, position: [-1.0, 0.0, 1.0]}]')
    result = simulate(scenario)
    k = np.searchsorted(result.t, 0.3027 - 1e-12)
    np.testing.assert_allclose(result.t[k], 0.304)
    np.testing.assert_allclose(result.r[k, 0, :3], [-1.0, 0.0, 1.0])   # was never applied
    np.testing.assert_allclose(result.r[k - 1, 0, :3], [0.0, 0.0, 1.0])
    assert result.v[-1, 0, 0] < -0.5                                   # and flown


# ------------------------------------------------------------- the motor-limit certificate

def _design():
    from derg_ros.core.control import Controller
    from derg_ros.core.params import ErgParams
    from derg_ros.design.offline import design_erg
    vehicle, gains = CRAZYFLIE_CONFIG
    return design_erg(vehicle, gains, ErgParams()), Controller(vehicle, gains)


def _crazyflie_config():
    from derg_ros.config.vehicle import load_vehicle_config
    return load_vehicle_config(CRAZYFLIE)


CRAZYFLIE_CONFIG = _crazyflie_config()


@pytest.mark.parametrize('strategy', ['trad_lyap', 'opt_lyap', 'opt_inv'])
def test_the_saturation_set_keeps_the_motors_in_limits_in_the_full_loop(strategy):
    """From states of the certified set (V <= Gamma, the shipped inner-loop bounds, motor
    margin above its reserve), the 12-state loop with the reference held keeps every U_j
    in [U_min, U_max] for 2 s."""
    from derg_ros.core.params import AttitudeSet
    from derg_ros.design.verification import certify_saturation_set
    design, ctrl = _design()
    report = certify_saturation_set(design, ctrl, AttitudeSet(), strategy=strategy, n=400,
                                    seed=11)
    assert report['in_set'] > 100, report
    assert report['left_limits'] == 0, report


def test_the_full_loop_check_finds_a_set_that_is_too_large():
    """The same check fails with yaw rates up to 2 rad/s in the set (what the paper's yaw
    DSM (56) lets psi^v reach at kappa_{s,psi} = 1.8): the check can fail."""
    from derg_ros.core.params import AttitudeSet
    from derg_ros.design.verification import certify_saturation_set
    design, ctrl = _design()
    report = certify_saturation_set(design, ctrl, AttitudeSet(yaw_rate=2.0, motor_reserve=0.0),
                                    strategy='opt_inv', n=400, seed=11)
    assert report['left_limits'] > 0, report
    assert report['u_max'] > 3.5, report


def test_the_inner_loop_bounds_stop_the_reference():
    """A yaw rate beyond the set's bound makes Delta^s and Delta_psi zero (the reference
    holds); the same state at rest moves it. Off (attitude_set: false), the paper's DSMs
    alone would move it."""
    from derg_ros.core.governor import governor_step
    from derg_ros.core.model import hover_state
    from derg_ros.core.params import ErgParams
    from derg_ros.core.world import World
    from derg_ros.design.store import designed_governor
    vehicle, gains = CRAZYFLIE_CONFIG
    x = hover_state(np.array([0.0, 0.0, 1.0]))
    v = np.array([0.0, 0.0, 1.0, 0.0])
    r = np.array([2.0, 0.0, 1.0, 1.0])
    spinning = x.copy()
    spinning[11] = 0.8                                     # yaw rate above 0.5 rad/s
    for erg, moves in ((ErgParams(), False), (ErgParams(attitude_set=None), True)):
        gov = designed_governor(vehicle, gains, erg)
        still = governor_step(x, v, r, World.empty(), gov)
        spun = governor_step(spinning, v, r, World.empty(), gov)
        assert still.delta > 0 and still.dsm_yaw > 0
        assert (spun.delta > 0) == moves and (spun.dsm_yaw > 0) == moves, (erg, spun)
        assert np.allclose(spun.v, v) != moves


def test_the_attitude_set_is_read_from_the_erg_mapping():
    """``erg.attitude_set``: false for the paper's DSMs alone, a mapping overrides single
    bounds, a misspelt bound is refused with its name."""
    from derg_ros.core.param_parsers import parse_erg
    from derg_ros.core.params import AttitudeSet
    assert parse_erg({}).attitude_set == AttitudeSet()
    assert parse_erg({'attitude_set': False}).attitude_set is None
    assert parse_erg({'attitude_set': {'yaw_rate': 0.4}}).attitude_set == AttitudeSet(
        yaw_rate=0.4)
    with pytest.raises(ConfigError, match='yaw_rat'):
        parse_erg({'attitude_set': {'yaw_rat': 0.4}})
    with pytest.raises(ConfigError, match='tilt_error'):
        parse_erg({'attitude_set': {'tilt_error': -1.0}})
