"""ament_python packaging: package.xml, resource marker, setup.cfg, installed layout."""

import configparser
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from conftest import ROOT  # noqa: I001

pytestmark = pytest.mark.unit


def test_package_xml_is_format3_ament_python():
    root = ET.parse(ROOT / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == 'derg_ros'
    assert root.find('export/build_type').text == 'ament_python'
    deps = {e.text for e in root.findall('exec_depend')}
    assert {'rclpy', 'geometry_msgs', 'nav_msgs', 'std_msgs', 'python3-numpy',
            'python3-scipy'} <= deps


def test_resource_marker_and_setup_cfg():
    assert (ROOT / 'resource' / 'derg_ros').is_file()
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / 'setup.cfg')
    assert cfg['install']['install_scripts'] == '$base/lib/derg_ros'
    assert cfg['develop']['script_dir'] == '$base/lib/derg_ros'


def test_core_never_imports_rclpy():
    for path in (ROOT / 'derg_ros').glob('*.py'):
        text = path.read_text()
        assert 'import rclpy' not in text and 'from rclpy' not in text, path


def test_install_into_a_prefix_like_colcon(tmp_path):
    build = tmp_path / 'build'
    prefix = tmp_path / 'install'
    subprocess.run([sys.executable, 'setup.py', '-q', 'build', '--build-base', str(build),
                    'install', '--prefix', str(prefix), '--single-version-externally-managed',
                    '--record', str(tmp_path / 'record.txt')],
                   cwd=ROOT, check=True, capture_output=True)
    assert (prefix / 'share/ament_index/resource_index/packages/derg_ros').is_file()
    assert (prefix / 'share/derg_ros/package.xml').is_file()
    assert (prefix / 'share/derg_ros/config/crazyflie.yaml').is_file()
    assert (prefix / 'share/derg_ros/config/scenarios/fig8.yaml').is_file()
    for exe in ('derg_sim', 'derg_design', 'derg_campaign', 'derg_agent', 'derg_swarm',
                'sim_world', 'radio_bridge', 'derg_recorder', 'derg_goal', 'wand_teleop',
                'derg_run'):
        assert (prefix / 'lib/derg_ros' / exe).is_file(), exe
    assert (prefix / 'share/derg_ros/config/derg_agent.yaml').is_file()


def test_a_read_only_install_compiles_into_the_user_cache(tmp_path):
    """The compiled kernels start from an install whose package folder the user cannot
    write (a colcon install owned by root): numba caches them in the user's cache folder,
    and a second start loads them from there."""
    import os
    import shutil
    import tempfile
    if os.geteuid() != 0 or shutil.which('setpriv') is None:
        pytest.skip('needs root and setpriv to run as another user')
    base = Path(tempfile.mkdtemp(prefix='derg_ro_'))
    try:
        base.chmod(0o755)
        prefix = base / 'install'
        subprocess.run([sys.executable, 'setup.py', '-q', 'build', '--build-base',
                        str(base / 'build'), 'install', '--prefix', str(prefix),
                        '--single-version-externally-managed',
                        '--record', str(base / 'record.txt')],
                       cwd=ROOT, check=True, capture_output=True)
        site = next(prefix.glob('lib/python3*/site-packages'))
        home = base / 'home'
        home.mkdir()
        os.chown(home, 65534, 65534)
        env = {k: v for k, v in os.environ.items()
               if k not in ('NUMBA_CACHE_DIR', 'XDG_CACHE_HOME', 'PYTHONPATH')}
        env.update(HOME=str(home), PYTHONPATH=str(site))
        probe = ('import numpy as np, derg_ros.model as m; '
                 f'assert m.__file__.startswith({str(site)!r}), m.__file__; '
                 'print(m.rotation_matrix(np.zeros(3))[0, 0])')
        for _ in range(2):
            proc = subprocess.run(['setpriv', '--reuid=65534', '--regid=65534',
                                   '--clear-groups', sys.executable, '-c', probe],
                                  env=env, cwd=home, capture_output=True, text=True,
                                  timeout=300)
            assert proc.returncode == 0, proc.stderr
            assert proc.stdout.strip() == '1.0'
        cached = list((home / '.cache').rglob('*.nbi'))
        assert any('model' in p.name for p in cached), cached
        assert not list(site.rglob('*.nbi')), 'wrote into the read-only install'
    finally:
        shutil.rmtree(base)
