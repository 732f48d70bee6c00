"""The identified plant (derg_ros.core.identified_plant) against drone-models itself: the
library's first-principles dynamics, called directly in a process of its own
(test/identified_oracle.py), on random states, rotor speeds, commands and forces, to 1e-9;
the constants read from its files against its own load_params; and the refusals of
--plant."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from derg_ros.config.plant import (
    library_configurations,
    parse_plant,
    speed_of_thrust,
)
from derg_ros.core.checks import ConfigError
from derg_ros.core.identified_plant import (
    PLANT_RPM2THRUST,
    PLANT_U_MAX,
    PLANT_U_MIN,
    PLANT_VOLT2RPM,
    command_rpm_into,
    identified_derivative_into,
    identified_rk4_into,
    motor_polynomial,
)

ORACLE = Path(__file__).resolve().parent / 'identified_oracle.py'
CASES = 200
CONFIGURATIONS = ('cf2x_L250', 'cf2x_P250', 'cf2x_T350', 'cf21B_500')


def random_inputs(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """States over a wide flight envelope (tilts to 80 deg, 5 m/s, 20 rad/s), rotor speeds
    and commands over 0-30,000 rpm on either side of each other, and forces to 0.5 N."""
    x = np.zeros((n, 12))
    x[:, :3] = rng.uniform(-3, 3, (n, 3))
    x[:, 3:5] = rng.uniform(-1.4, 1.4, (n, 2))
    x[:, 5] = rng.uniform(-np.pi, np.pi, n)
    x[:, 6:9] = rng.uniform(-5, 5, (n, 3))
    x[:, 9:12] = rng.uniform(-20, 20, (n, 3))
    return {'x': x, 'rotor': rng.uniform(0, 30000, (n, 4)),
            'command': rng.uniform(0, 30000, (n, 4)), 'force': rng.uniform(-0.5, 0.5, (n, 3))}


@cache
def library_answers(configuration: str, seed: int) -> tuple[dict, dict]:
    """The inputs and the library's answers (test/identified_oracle.py) for one
    configuration."""
    inputs = random_inputs(np.random.default_rng(seed), CASES)
    request = {'configuration': configuration, **{k: v.tolist() for k, v in inputs.items()}}
    env = dict(os.environ, SCIPY_ARRAY_API='1')
    done = subprocess.run([sys.executable, str(ORACLE)], input=json.dumps(request),
                          capture_output=True, text=True, env=env, timeout=120, check=True)
    return inputs, json.loads(done.stdout)


def ours(plant, inputs: dict, rotor_lag: bool) -> tuple[np.ndarray, np.ndarray]:
    """The compiled derivative of every case: (n, 12) and (n, 4)."""
    n = inputs['x'].shape[0]
    out, rotor_out = np.empty((n, 12)), np.empty((n, 4))
    for i in range(n):
        identified_derivative_into(inputs['x'][i], inputs['rotor'][i], inputs['command'][i],
                                   inputs['force'][i], plant.constants, rotor_lag, out[i],
                                   rotor_out[i])
    return out, rotor_out


@pytest.mark.parametrize('configuration', CONFIGURATIONS)
def test_the_compiled_model_is_the_librarys_to_1e_9(configuration: str) -> None:
    inputs, answer = library_answers(configuration, 7)
    plant = parse_plant(f'drone_models:first_principles:{configuration}')
    for lag, key in ((True, 'lagged'), (False, 'direct')):
        out, rotor_out = ours(plant, inputs, lag)
        lib = answer[key]
        np.testing.assert_allclose(out[:, :3], lib['pos_dot'], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(out[:, 6:9], lib['vel_dot'], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(out[:, 9:12], lib['ang_vel_dot'], rtol=1e-9, atol=1e-9)
        if lag:
            np.testing.assert_allclose(rotor_out, lib['rotor_dot'], rtol=1e-9, atol=1e-9)
        else:
            assert not rotor_out.any()


def test_a_changed_term_fails_the_check() -> None:
    """The comparison can fail: the same check with the drag's sign turned is off."""
    inputs, answer = library_answers('cf2x_L250', 7)
    plant = parse_plant('drone_models:first_principles:cf2x_L250')
    wrong = plant.constants.copy()
    wrong[13:16] *= -1.0                                   # PLANT_DRAG
    out, _ = ours(type(plant)(plant.model, plant.configuration, wrong), inputs, True)
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(out[:, 6:9], answer['lagged']['vel_dot'], rtol=1e-9,
                                   atol=1e-9)


@pytest.mark.parametrize('configuration', CONFIGURATIONS)
def test_the_constants_are_the_librarys(configuration: str) -> None:
    _, answer = library_answers(configuration, 7)
    lib = answer['params']
    c = parse_plant(f'drone_models:first_principles:{configuration}').constants
    assert c[0] == lib['mass'] and c[1] == -lib['gravity_vec'][2]
    assert c[2:5].tolist() == np.diag(lib['J']).tolist()
    assert c[7:10].tolist() == lib['rpm2thrust'] and c[16:20].tolist() == lib['rotor_dyn_coef']
    assert c[24:36].tolist() == np.ravel(lib['mixing_matrix']).tolist()
    # the voltage limits give the identified thrust limits of a motor
    a0, a1 = c[PLANT_VOLT2RPM], c[PLANT_VOLT2RPM + 1]
    thrust = c[PLANT_RPM2THRUST:PLANT_RPM2THRUST + 3]
    for at, limit in ((PLANT_U_MIN, 'thrust_min'), (PLANT_U_MAX, 'thrust_max')):
        assert motor_polynomial(thrust, a0 + a1 * c[at]) == pytest.approx(lib[limit],
                                                                          rel=1e-12)


def test_commands_are_clamped_to_the_plants_limits() -> None:
    plant = parse_plant('drone_models:first_principles:cf2x_L250')
    c = plant.constants
    out = np.empty(4)
    command_rpm_into(np.array([-1.0, 0.5 * (c[PLANT_U_MIN] + c[PLANT_U_MAX]), 9.0, 2.0]), c,
                     out)
    a0, a1 = c[PLANT_VOLT2RPM], c[PLANT_VOLT2RPM + 1]
    assert out.tolist() == [a0 + a1 * c[PLANT_U_MIN],
                            a0 + a1 * 0.5 * (c[PLANT_U_MIN] + c[PLANT_U_MAX]),
                            a0 + a1 * c[PLANT_U_MAX], a0 + a1 * 2.0]


def test_hover_is_an_equilibrium_of_the_rk4_step() -> None:
    """At rest, level, each rotor at the hover speed and commanded to it, one RK4 step
    leaves the state where it was."""
    plant = parse_plant('drone_models:first_principles:cf2x_P250')
    c = plant.constants
    speed = plant.hover_speed()
    assert 4 * motor_polynomial(c[7:10], speed) == pytest.approx(c[0] * c[1], rel=1e-12)
    u = (speed - c[PLANT_VOLT2RPM]) / c[PLANT_VOLT2RPM + 1]
    x, rotor = np.zeros(12), np.full(4, speed)
    x_next, rotor_next = np.empty(12), np.empty(4)
    identified_rk4_into(x, rotor, np.full(4, u), np.zeros(3), 0.002, c, True, x_next,
                        rotor_next, np.empty((6, 16)))
    assert np.abs(x_next).max() < 1e-12
    np.testing.assert_allclose(rotor_next, rotor, rtol=1e-12)
    assert speed_of_thrust(c[7:10], 0.0) >= 0.0


def test_plant_names_are_refused_in_one_line() -> None:
    assert parse_plant('paper') is None and parse_plant(None) is None
    assert set(CONFIGURATIONS) <= set(library_configurations())
    for text, says in (('drone_models:first_principles:cf9', 'has no configuration'),
                       ('drone_models:so_rpy:cf2x_L250', 'cannot be flown'),
                       ('drone_models:cf2x_L250', 'expected'),
                       ('crazyflie', 'expected')):
        with pytest.raises(ConfigError, match=says) as info:
            parse_plant(text)
        assert '\n' not in str(info.value)
    with pytest.raises(ConfigError, match='cf2x_L250, cf2x_P250'):
        parse_plant('drone_models:first_principles:cf9')


def hover_offset(plant, vehicle, k_p: float, mass_scale: float = 1.0) -> float:
    """The height [m] above its reference at which the design's PSC holds an identified
    vehicle at rest (hand-derived): the plant carries its weight at the voltage U* of
    4 F(a_0 + a_1 U*) = m_p g, the PSC commands T = 4 K_T U*^2 there, and (12) with e = 0
    velocity gives T = m_d (g + k_p (z^v - z)), so z - z^v = (g - T / m_d) / k_p."""
    c = plant.constants
    speed = speed_of_thrust(c[PLANT_RPM2THRUST:PLANT_RPM2THRUST + 3],
                            mass_scale * c[0] * c[1] / 4.0)
    u = (speed - c[PLANT_VOLT2RPM]) / c[PLANT_VOLT2RPM + 1]
    thrust = 4.0 * vehicle.thrust_constant * u * u
    return (vehicle.gravity - thrust / vehicle.mass) / k_p


@pytest.mark.integration
@pytest.mark.parametrize('configuration', ('cf2x_L250', 'cf2x_T350'))
def test_the_design_holds_an_identified_vehicle_where_the_hand_derivation_says(
        configuration: str) -> None:
    """Three agents hover with their references held, on the identified plant with and
    without rotor lag: each settles at the hand-derived height offset (the design's thrust
    map is not the plant's), level and still, with its x and y unchanged; the lag changes
    the transient, not the rest."""
    from derg_ros.campaign import CampaignParams, prepare_chunk
    from derg_ros.sim.simulator import simulate_batch

    name = f'drone_models:first_principles:{configuration}'
    chunk = prepare_chunk('2a', (0, 3), [0], CampaignParams(plant=name))
    gov, x0, v0 = chunk['gov'], chunk['x0'], chunk['v0']
    offset = hover_offset(chunk['plant'], gov.vehicle, gov.controller.gains.k_p)
    assert abs(offset) > 0.05                                   # the maps differ
    paths = []
    for lag in (True, False):
        plant = parse_plant(name, rotor_lag=lag)
        _, rec = simulate_batch(x0, v0, lambda t: v0, np.array([]), chunk['world'], gov, 12.0,
                                record=True, plant=plant)
        x = rec['x'][-1, 0]
        np.testing.assert_allclose(x[:, 2] - v0[0, :, 2], offset, atol=2e-4)
        np.testing.assert_allclose(x[:, :2], v0[0, :, :2], atol=1e-6)
        assert np.abs(x[:, 3:5]).max() < 1e-6 and np.abs(x[:, 6:12]).max() < 1e-4
        paths.append(rec['x'][:500, 0, 0, 2])
    assert np.abs(paths[0] - paths[1]).max() > 1e-3


@pytest.mark.integration
def test_a_mass_fault_scales_the_identified_vehicle() -> None:
    """derg_faults' mass error acts on an identified plant too: +-10 % of its mass moves
    each agent's rest height to the hand-derived offset of the scaled mass."""
    from derg_ros.campaign import CampaignParams, prepare_chunk
    from derg_ros.sim.faults import Fault, FaultInjection
    from derg_ros.sim.simulator import simulate_batch

    name = 'drone_models:first_principles:cf2x_P250'
    chunk = prepare_chunk('2a', (0, 3), [0], CampaignParams(plant=name))
    gov, x0, v0 = chunk['gov'], chunk['x0'], chunk['v0']
    faults = FaultInjection(Fault('mass', 0.1), gov.vehicle, [0], 3, horizon=12.0)
    _, rec = simulate_batch(x0, v0, lambda t: v0, np.array([]), chunk['world'], gov, 12.0,
                            record=True, plant=chunk['plant'], faults=faults)
    for i, sign in enumerate(faults.sign[0]):
        want = hover_offset(chunk['plant'], gov.vehicle, gov.controller.gains.k_p,
                            mass_scale=1.0 + 0.1 * sign)
        assert rec['x'][-1, 0, i, 2] - v0[0, i, 2] == pytest.approx(want, abs=2e-4)


@pytest.mark.integration
def test_sim_world_flies_the_identified_plant_as_the_offline_loop_does(ros) -> None:
    """sim_world -p plant:=drone_models:...: its compiled steps (and its Python path)
    fly the same vehicles as the offline closed loop with the same references held (v =
    r, no governor), to 1e-12 after 1 s; a plant name it does not know stops it."""
    from conftest import SCENARIOS
    from rclpy.parameter import Parameter

    from derg_ros.config.scenario import load_scenario
    from derg_ros.nodes.sim_world import SimWorld
    from derg_ros.sim.simulator import simulate_batch

    name = 'drone_models:first_principles:cf2x_L250'
    path = SCENARIOS / 'fig12.yaml'
    sim = SimWorld([Parameter('scenario', value=str(path)), Parameter('plant', value=name)])
    try:
        sim.compile_tick()
        v = sim.v.copy()
        v[:, :3] += np.array([0.3, -0.2, 0.1])          # every agent steps off its start
        sim.v[:] = v
        x0, rotors0 = sim.x.copy(), sim.rotors.copy()
        for _ in range(5):
            sim.fused_steps(100)
        fused = sim.x.copy()
        sim.x[:], sim.rotors[:] = x0, rotors0
        for _ in range(500):
            sim.step()
        np.testing.assert_allclose(sim.x, fused, rtol=0, atol=1e-12)
    finally:
        sim.destroy_node()
    scenario = load_scenario(path)
    gov = sim.governor
    _, rec = simulate_batch(x0[None], v[None], lambda t: v[None], np.array([]),
                            scenario.world, gov, 1.002, record=True, governor_on=False,
                            plant=parse_plant(name))
    np.testing.assert_allclose(rec['x'][500, 0], fused, rtol=0, atol=1e-12)  # after 500
    assert np.abs(fused[:, :3] - x0[:, :3]).max() > 0.05                     # it moved
    with pytest.raises(ConfigError, match='has no configuration'):
        SimWorld([Parameter('scenario', value=str(path)),
                  Parameter('plant', value='drone_models:first_principles:cf0')])


def test_the_identified_design_model_hovers_where_the_plant_does() -> None:
    """derg_design --identified's model of a plant: its hover voltage is the plant's (K_T
    from the motor map at hover), its mass, inertia and voltage limits the plant's, and
    its arm sqrt(2) L; the shipped vehicle files are that model (test_design checks their
    designs)."""
    from derg_ros.config.plant import hover_slopes, identified_vehicle, identified_vehicle_path
    from derg_ros.config.vehicle import load_vehicle_config

    for configuration in ('cf2x_L250', 'cf2x_P250', 'cf2x_T350'):
        plant = parse_plant(f'drone_models:first_principles:{configuration}')
        v = identified_vehicle(plant, radius=0.08)
        c = plant.constants
        u_plant = (plant.hover_speed() - c[PLANT_VOLT2RPM]) / c[PLANT_VOLT2RPM + 1]
        assert v.hover_voltage == pytest.approx(u_plant, rel=1e-12)
        assert (v.mass, v.motor_voltage_min, v.motor_voltage_max) == (c[0], *plant.u_limits)
        assert v.arm_length == pytest.approx(np.sqrt(2.0) * c[5], rel=1e-15)
        slope, model = hover_slopes(plant, v)
        assert slope > 0 and model > 0 and slope != pytest.approx(model, rel=1e-3)
        shipped, _ = load_vehicle_config(identified_vehicle_path(configuration))
        assert shipped.thrust_constant == pytest.approx(v.thrust_constant, rel=1e-12)
        assert shipped.motor_voltage_max == pytest.approx(v.motor_voltage_max, rel=1e-12)


def test_a_design_model_is_refused_on_another_plant() -> None:
    from derg_ros.config.files import config_dir
    from derg_ros.config.plant import check_plant_matches, identified_vehicle_path

    path = identified_vehicle_path('cf2x_L250')
    check_plant_matches(path, parse_plant('drone_models:first_principles:cf2x_L250'))
    check_plant_matches(config_dir() / 'crazyflie.yaml', None)
    for other in ('drone_models:first_principles:cf2x_P250', None):
        with pytest.raises(ConfigError, match='is the design model of') as info:
            check_plant_matches(path, None if other is None else parse_plant(other))
        assert '\n' not in str(info.value)


def test_derg_run_hands_the_plant_to_sim_world_and_refuses_a_bad_one(capsys) -> None:
    from conftest import SCENARIOS

    from derg_ros.config.scenario import load_scenario
    from derg_ros.nodes.derg_run import main as derg_run
    from derg_ros.nodes.graph_spec import graph_nodes

    path = SCENARIOS / 'fig12.yaml'
    name = 'drone_models:first_principles:cf2x_T350'
    for plant, want in (('paper', None), (name, name)):
        nodes = graph_nodes(load_scenario(path), path, record=Path('run.mcap'), plant=plant)
        sim = next(n for n in nodes if n.name == 'sim_world')
        assert sim.parameters.get('plant') == want
    assert derg_run([str(path), '--out', 'unused', '--plant', 'drone_models:x:y']) == 2
    assert 'cannot be flown' in capsys.readouterr().err


@pytest.mark.integration
def test_derg_fuzz_judges_the_flown_plant() -> None:
    """derg_fuzz --plant: the same draw on the proven set keeps Delta^s >= 0 on the paper's
    plant and leaves the set at once on an identified one (its hover height differs from
    the design's by 0.14 m, the set is 2 mm), an invariance violation; the voltages are
    judged against the flown plant's limits."""
    from derg_ros.tools.fuzz import fuzz_run

    paper = fuzz_run(20, np.pi, 'proven')
    flown = fuzz_run(20, np.pi, 'proven', 'drone_models:first_principles:cf2x_L250')
    assert paper['agents'] == flown['agents'] == 1 and paper['violations'] == []
    assert paper['min_dsm_s'] >= -1e-9 > flown['min_dsm_s']
    assert [v['kind'] for v in flown['violations']] == ['invariance']
