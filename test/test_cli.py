"""derg_sim writes summary.json (all keys), trajectory.csv and figures; settling metric."""

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml
from conftest import ROOT, SCENARIOS  # noqa: I001

from derg_ros.config.scenario import load_scenario
from derg_ros.sim.metrics import settling_times

AGENT_KEYS = {'peak_speed', 'settling_time', 'min_dsm', 'u_min', 'u_max', 'min_wall_clearance',
              'min_obstacle_clearance', 'final_error', 'unstable'}


@pytest.mark.integration
def test_derg_sim_writes_its_outputs(tmp_path):
    data = yaml.safe_load((SCENARIOS / 'fig10.yaml').read_text())
    data['duration'] = 1.5
    data['vehicle_config'] = str(ROOT / 'config' / 'crazyflie.yaml')
    scenario = tmp_path / 'short.yaml'
    scenario.write_text(yaml.safe_dump(data))
    out = tmp_path / 'out'
    subprocess.run([sys.executable, '-m', 'derg_ros.tools.derg_sim', str(scenario), '--out',
                    str(out), '--dsm', 'opt_lyap'], check=True, capture_output=True, cwd=ROOT)
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['dsm'] == 'opt_lyap'
    assert AGENT_KEYS <= set(summary['agents'][0])
    header = (out / 'trajectory.csv').read_text().splitlines()[0].split(',')
    assert header[:5] == ['t', 'agent', 'px', 'py', 'pz'] and 'dsm_w' in header
    rows = np.loadtxt(out / 'trajectory.csv', delimiter=',', skiprows=1)
    assert rows.shape[0] == 750
    assert (out / 'agent1.png').stat().st_size > 10_000
    assert (out / 'top_view.png').is_file()


@pytest.mark.unit
def test_settling_time_of_a_known_response():
    scenario = load_scenario(SCENARIOS / 'fig8.yaml')
    t = np.arange(0.0, 25.0, 0.002)
    p = np.tile(scenario.agents[0].start, (t.size, 1))
    goal1, goal2 = (g.position for g in scenario.agents[0].goals)
    # first segment: exponential approach with time constant 1 s from t = 0.5
    s = (t >= 0.5) & (t < 12.5)
    p[s] = goal1 + (scenario.agents[0].start - goal1) * np.exp(-(t[s] - 0.5))[:, None]
    p[t >= 12.5] = goal2
    settle = settling_times(t, p, scenario, 0)
    assert settle[0] == pytest.approx(np.log(50.0), abs=0.01)  # e^-t = 2%
    assert settle[1] == 0.0


@pytest.mark.unit
def test_a_step_of_rounding_noise_settles_at_once():
    """An agent already at its goal (a step of 1e-16 m, as fig13's agent 1 at t = 53 s)
    has settling and reach times 0, not times set by a band of 2e-18 m."""
    scenario = load_scenario(SCENARIOS / 'fig8.yaml')
    t = np.arange(0.0, 25.0, 0.002)
    goal1, goal2 = (g.position for g in scenario.agents[0].goals)
    p = np.tile(goal2, (t.size, 1))
    p[t < 12.5] = goal1
    p[t >= 12.5] += 1e-16 * np.sin(np.arange(np.sum(t >= 12.5)))[:, None]   # float noise
    p[(t >= 12.5) & (t < 12.6)] += 2e-16
    assert settling_times(t, p, scenario, 0)[1] == 0.0
    assert settling_times(t, p, scenario, 0, first_entry=True)[1] == 0.0


def test_the_simulator_reports_its_progress_without_changing_the_run():
    """derg_sim's progress bar is fed by simulate(progress=...): called every second of
    simulated time and at the end, and the result is the same as without it."""
    import dataclasses

    from derg_ros.sim.simulator import simulate
    sc = dataclasses.replace(load_scenario(SCENARIOS / 'fig8.yaml'), duration=2.0)
    calls = []
    with_bar = simulate(sc, progress=lambda done, total: calls.append((done, total)))
    steps = with_bar.x.shape[0]
    assert calls[0] == (0, steps) and calls[-1] == (steps, steps)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls) and len(calls) >= 3
    np.testing.assert_array_equal(simulate(sc).x, with_bar.x)


@pytest.mark.unit
def test_derg_sim_and_derg_run_take_the_same_radio_and_filter_options():
    """One declared group (config.overrides.add_scenario_overrides) for both tools."""
    from derg_ros.nodes.derg_run import build_parser as run_parser
    from derg_ros.tools.derg_sim import build_parser as sim_parser

    def overrides(parser):
        return {a.dest: (a.option_strings, a.default, a.choices, a.help)
                for a in parser._actions                  # noqa: SLF001
                if a.dest in ('policy', 'filter', 'delay', 'jitter', 'loss')}
    assert overrides(sim_parser()) == overrides(run_parser())
    assert set(overrides(sim_parser())) == {'policy', 'filter', 'delay', 'jitter', 'loss'}


@pytest.mark.unit
def test_the_radio_overrides_replace_the_scenarios_and_are_checked():
    from derg_ros.config.overrides import with_overrides
    from derg_ros.core.checks import ConfigError
    scenario = load_scenario(SCENARIOS / 'swarm3.yaml')
    assert with_overrides(scenario) == scenario
    radio = with_overrides(scenario, delay=0.01, jitter=0.005, loss=0.2).radio
    assert (radio.delay, radio.jitter, radio.loss) == (0.01, 0.005, 0.2)
    assert radio.rate == scenario.radio.rate and radio.policy == scenario.radio.policy
    for kwargs, named in (({'delay': -0.1}, '--delay'), ({'loss': 1.0}, '--loss'),
                          ({'jitter': float('nan')}, '--jitter'),
                          ({'delay': 0.05, 'jitter': 0.05}, 'radio.timeout')):
        with pytest.raises(ConfigError, match=named):
            with_overrides(scenario, **kwargs)


@pytest.mark.unit
@pytest.mark.parametrize('option', [['--loss', '1.5'], ['--jitter', '-1'],
                                    ['--delay', '0.2', '--jitter', '0.2']])
def test_derg_sim_refuses_a_radio_override_in_one_line(option, tmp_path, capsys):
    from derg_ros.tools.derg_sim import main
    code = main([str(SCENARIOS / 'swarm3.yaml'), '--out', str(tmp_path), *option])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith('derg_sim: ') and err.count('\n') == 1, err
    assert not any(tmp_path.iterdir())
