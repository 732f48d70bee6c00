"""``python -m derg_ros.tools.reproduce``: Fig. 8's comparison, run on a shortened Fig. 8."""

import json
import subprocess
import sys

import pytest
import yaml

from derg_ros.config.files import config_dir
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.core.params import DSM_STRATEGIES
from derg_ros.tools.reproduce import PAPER_RATIO_OPT_INV_TRAD


@pytest.fixture
def short_fig8(tmp_path):
    """Fig. 8 cut to its first transition (4 s of flight) with the shipped vehicle."""
    data = yaml.safe_load((config_dir() / 'scenarios' / 'fig8.yaml').read_text())
    data['vehicle_config'] = str(config_dir() / 'crazyflie.yaml')
    data['duration'] = 4.0
    data['agents'][0]['goals'] = data['agents'][0]['goals'][:1]
    path = tmp_path / 'fig8_short.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


def test_reproduce_writes_the_comparison_of_the_three_strategies(short_fig8, tmp_path):
    out = tmp_path / 'out'
    proc = subprocess.run([sys.executable, '-m', 'derg_ros.tools.reproduce', '--scenario',
                           str(short_fig8), '--out', str(out), '--no-plots'],
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    comparison = json.loads((out / 'comparison.json').read_text())
    rows = comparison['rows']
    assert set(rows) == {*DSM_STRATEGIES, 'no_governor'}
    for name in (*DSM_STRATEGIES, 'no_governor'):
        assert (out / name / 'summary.json').exists()
        assert not list((out / name).glob('*.png'))          # --no-plots
    vehicle, _ = load_vehicle_config(config_dir() / 'crazyflie.yaml')
    for dsm in DSM_STRATEGIES:
        row = rows[dsm]
        assert not row['unstable']
        assert vehicle.motor_voltage_min <= row['u_min'] <= row['u_max'] \
            <= vehicle.motor_voltage_max
    assert rows['no_governor']['unstable']          # the step saturates the motors unguarded
    # The ordering of Fig. 8: each less conservative DSM lets the reference move faster.
    peaks = [rows[dsm]['peak_speed'] for dsm in ('trad_lyap', 'opt_lyap', 'opt_inv')]
    assert peaks == sorted(peaks) and peaks[0] < peaks[2]
    ratio = rows['opt_inv']['peak_speed'] / rows['trad_lyap']['peak_speed']
    assert comparison['opt_inv_over_trad_peak_speed'] == pytest.approx(ratio)
    # the first transition holds the figure's peaks: within 10% of the paper's ratio
    assert ratio == pytest.approx(PAPER_RATIO_OPT_INV_TRAD, rel=0.10)
    assert f'(paper {PAPER_RATIO_OPT_INV_TRAD})' in proc.stdout
    assert 'trad_lyap' in proc.stdout and 'no_governor' in proc.stdout


def test_reproduce_refuses_a_missing_scenario_in_one_line(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'derg_ros.tools.reproduce', '--scenario',
                           str(tmp_path / 'nope.yaml'), '--out', str(tmp_path / 'out')],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2
    assert 'nope.yaml' in proc.stderr and 'Traceback' not in proc.stderr
