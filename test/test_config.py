"""Bad configuration gives one clear error naming the field, never a numpy traceback."""

import subprocess
import sys

import pytest
import yaml
from conftest import ROOT, SCENARIOS  # noqa: I001

from derg_ros.config.scenario import load_scenario
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.core.checks import ConfigError

pytestmark = pytest.mark.unit


def _vehicle_file(tmp_path, mutate):
    data = yaml.safe_load((ROOT / 'config' / 'crazyflie.yaml').read_text())
    mutate(data)
    path = tmp_path / 'vehicle.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize('mutate,field', [
    (lambda d: d['vehicle'].pop('mass'), 'vehicle.mass: missing'),
    (lambda d: d['vehicle'].__setitem__('mass', -1.0), 'vehicle.mass: must be > 0'),
    (lambda d: d['vehicle'].__setitem__('mass', 'heavy'), 'vehicle.mass: expected a number'),
    (lambda d: d['vehicle'].__setitem__('motor_voltage_min', 4.0),
     'vehicle.motor_voltage_min: must be < motor_voltage_max'),
    (lambda d: d['control'].__setitem__('k_r', [1, 2]), 'control.k_r: expected a list of 3'),
    (lambda d: d['control'].__setitem__('k_p', float('nan')), 'control.k_p: must be finite'),
    (lambda d: d.pop('control'), 'control: missing'),
])
def test_bad_vehicle_config_names_the_field(tmp_path, mutate, field):
    with pytest.raises(ConfigError, match=field):
        load_vehicle_config(_vehicle_file(tmp_path, mutate))


def test_broken_yaml(tmp_path):
    path = tmp_path / 'broken.yaml'
    path.write_text('vehicle: [mass: 1\n  - :')
    with pytest.raises(ConfigError, match='not valid YAML'):
        load_vehicle_config(path)


def test_scenario_start_inside_wall_names_the_agent(tmp_path):
    data = yaml.safe_load((SCENARIOS / 'fig10.yaml').read_text())
    data['agents'][0]['start'] = [6.0, 0.0, 1.0]
    data['vehicle_config'] = str(ROOT / 'config' / 'crazyflie.yaml')
    path = tmp_path / 's.yaml'
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match='agent 1 start .* outside wall 0'):
        load_scenario(path)


def test_bad_erg_field(tmp_path):
    data = yaml.safe_load((SCENARIOS / 'fig10.yaml').read_text())
    data['erg']['walls']['delta'] = 2.0
    data['vehicle_config'] = str(ROOT / 'config' / 'crazyflie.yaml')
    path = tmp_path / 's.yaml'
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r'erg.walls.delta: must be < zeta'):
        load_scenario(path)


@pytest.mark.parametrize('tool', ['derg_ros.tools.derg_sim', 'derg_ros.tools.derg_design'])
def test_clis_report_without_traceback(tmp_path, tool):
    """A vehicle of mass 0 is refused by name, in one line: by derg_design given the
    vehicle file, and by derg_sim given a scenario whose vehicle_config is that file."""
    path = _vehicle_file(tmp_path, lambda d: d['vehicle'].__setitem__('mass', 0.0))
    if tool.endswith('derg_sim'):
        scenario = yaml.safe_load((SCENARIOS / 'fig8.yaml').read_text())
        scenario['vehicle_config'] = str(path)
        path = tmp_path / 'scenario.yaml'
        path.write_text(yaml.safe_dump(scenario))
    args = [sys.executable, '-m', tool, str(path)] + (['--out', str(tmp_path)]
                                                       if tool.endswith('derg_sim') else [])
    out = subprocess.run(args, capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2
    assert 'Traceback' not in out.stderr
    assert 'vehicle.mass: must be > 0' in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr


@pytest.mark.parametrize('version', [2, '1', True, None])
def test_a_file_of_another_fileversion_is_refused(tmp_path, version):
    """``fileversion`` is read: a vehicle or scenario file of another version is refused by
    name; one without the key is read as the current version."""
    vehicle = _vehicle_file(tmp_path, lambda d: d.__setitem__('fileversion', version))
    with pytest.raises(ConfigError, match=f'fileversion {version!r} is not supported'):
        load_vehicle_config(vehicle)
    scenario = yaml.safe_load((SCENARIOS / 'fig8.yaml').read_text())
    scenario.update(fileversion=version, vehicle_config=str(ROOT / 'config' / 'crazyflie.yaml'))
    path = tmp_path / 'scenario.yaml'
    path.write_text(yaml.safe_dump(scenario))
    with pytest.raises(ConfigError, match='scenario: fileversion'):
        load_scenario(path)
    del scenario['fileversion']
    path.write_text(yaml.safe_dump(scenario))
    assert load_scenario(path).name == 'fig8'
