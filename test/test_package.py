"""ament_python packaging: package.xml, resource marker, setup.cfg, installed layout."""

import configparser
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from conftest import ROOT, next_domain_id  # noqa: I001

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
    for exe in ('derg_sim', 'derg_design', 'derg_campaign', 'derg_faults', 'derg_agent',
                'derg_swarm', 'sim_world', 'radio_bridge', 'derg_recorder', 'derg_goal',
                'wand_teleop', 'derg_run'):
        assert (prefix / 'lib/derg_ros' / exe).is_file(), exe
    assert (prefix / 'share/derg_ros/config/derg_agent.yaml').is_file()
    assert (prefix / 'share/derg_ros/launch/swarm.launch.py').is_file()
    assert (prefix / 'share/derg_ros/rosdep/derg_ros.yaml').is_file()
    assert (prefix / 'share/derg_ros/config/fastdds_shm.xml').is_file()
    assert (prefix / 'lib/derg_ros/derg_warm').is_file()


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
        probe = ('import numpy as np, derg_ros.core.model as m; '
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


def _declared_distributions() -> list[str]:
    """setup.py's install_requires and the ROS client wheels (requirements-ros.txt), which
    stand for package.xml's rclpy and message packages here."""
    import ast
    tree = ast.parse((ROOT / 'setup.py').read_text())
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call)
                and getattr(n.func, 'id', '') == 'setup')
    install = next(k.value for k in call.keywords if k.arg == 'install_requires')
    names = [ast.literal_eval(e) for e in install.elts]
    for line in (ROOT / 'requirements-ros.txt').read_text().splitlines():
        line = line.split('#', 1)[0].strip()
        if line:
            names.append(line.split('==')[0])
    return names


def _closure(names: list[str]) -> set[str]:
    """Those distributions and everything they require (markers evaluated here)."""
    import importlib.metadata as md

    from packaging.requirements import Requirement
    seen, todo = set(), list(names)
    while todo:
        name = todo.pop()
        key = name.lower().replace('_', '-')
        if key in seen:
            continue
        seen.add(key)
        for req in md.distribution(name).requires or []:
            r = Requirement(req)
            if r.marker is None or r.marker.evaluate({'extra': ''}):
                todo.append(r.name)
    return seen


def test_the_nodes_start_with_only_the_declared_dependencies(tmp_path):
    """A fresh venv holding only the declared dependencies (linked from this one, no
    network), the package installed into it as colcon does: every node starts and says it is
    ready, and ends cleanly on SIGINT; cvxpy, clarabel and foxglove are absent, so the
    nodes run on the shipped offline design; derg_design says what it needs."""
    import importlib.metadata as md
    import os
    import signal
    import time

    venv = tmp_path / 'venv'
    subprocess.run([sys.executable, '-m', 'venv', '--without-pip', str(venv)], check=True)
    site = next(venv.glob('lib/python3*/site-packages'))
    dists = _closure(_declared_distributions())
    assert not dists & {'cvxpy-base', 'clarabel', 'foxglove-sdk', 'scs', 'osqp'}, dists
    for name in sorted(dists):
        dist = md.distribution(name)
        for f in dist.files or []:
            src = Path(dist.locate_file(f))
            dst = Path(os.path.normpath(site / f))
            if not src.is_file() or dst.exists() or 'bin' in dst.relative_to(venv).parts[:1]:
                continue
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.symlink_to(src)
    py = venv / 'bin' / 'python'
    subprocess.run([str(py), 'setup.py', '-q', 'build', '--build-base', str(tmp_path / 'b'),
                    'install', '--prefix', str(venv), '--single-version-externally-managed',
                    '--record', str(tmp_path / 'record.txt')],      # what colcon runs
                   check=True, capture_output=True, cwd=ROOT)
    exe_dir = venv / 'lib' / 'derg_ros'                           # setup.cfg's script dir
    probe = subprocess.run([str(py), '-c', 'import cvxpy'], capture_output=True, text=True)
    assert probe.returncode != 0                               # really not there
    env = {k: v for k, v in os.environ.items() if k not in ('PYTHONPATH', 'VIRTUAL_ENV')}
    env.update(ROS_DOMAIN_ID=str(next_domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PATH=f'{venv / "bin"}:{env.get("PATH", "")}')
    design = subprocess.run([str(exe_dir / 'derg_design'),
                             str(ROOT / 'config' / 'crazyflie.yaml')], env=env, cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert design.returncode == 2 and 'cvxpy' in design.stderr, design.stderr
    scenario = 'scenarios/swarm3.yaml'
    nodes = {
        'derg_agent': ['-p', 'id:=1', '-p', f'scenario:={scenario}'],
        'derg_swarm': ['-p', f'scenario:={scenario}'],
        'sim_world': ['-p', f'scenario:={scenario}'],
        'radio_bridge': ['-p', f'scenario:={scenario}'],
        'derg_recorder': ['-p', f'scenario:={scenario}', '-p',
                          f'output:={tmp_path / "run.mcap"}'],
    }
    for exe, params in nodes.items():
        proc = subprocess.Popen([str(exe_dir / exe), '--ros-args', *params], env=env,
                                cwd=tmp_path, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        try:
            seen = []
            end = time.monotonic() + 120
            while time.monotonic() < end:
                line = proc.stdout.readline()
                seen.append(line)
                if 'ready: spinning' in line or not line:
                    break
            assert any('ready: spinning' in s for s in seen), (exe, ''.join(seen))
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=30) == 0, (exe, proc.stdout.read())
        finally:
            if proc.poll() is None:
                proc.kill()
    players = {                                 # the two players end on their own
        'derg_goal': ['--id', '1', '--position', '0', '0', '1', '--wait', '0.5',
                      '--linger', '0.2'],
        'wand_teleop': ['--scenario', str(ROOT / 'config' / 'scenarios' / 'fig11.yaml'),
                        '--duration', '1'],
    }
    for exe, args in players.items():
        done = subprocess.run([str(exe_dir / exe), *args], env=env, cwd=tmp_path,
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 0 and 'playing' in done.stdout + done.stderr, \
            (exe, done.stdout + done.stderr)


def test_a_one_host_run_gives_its_nodes_the_shared_memory_profile(monkeypatch):
    """derg_run's nodes on one host get config/fastdds_shm.xml (a 30 ms port health check,
    UDP on loopback), unless a profile is set already; across namespace hosts, UDP only."""
    from derg_ros.nodes import graph_processes
    monkeypatch.delenv(graph_processes.FASTDDS_PROFILE_VARIABLE, raising=False)
    monkeypatch.delenv('FASTDDS_BUILTIN_TRANSPORTS', raising=False)
    env = graph_processes.node_environment(42, across_hosts=False)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and env['ROS_DOMAIN_ID'] == '42'
    profile = Path(env[graph_processes.FASTDDS_PROFILE_VARIABLE])
    assert profile == ROOT / 'config' / 'fastdds_shm.xml'
    ns = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ET.parse(profile).getroot()
    assert root.find('.//p:healthy_check_timeout_ms', ns).text == '30'
    assert [a.text for a in root.findall('.//p:interfaceWhiteList/p:address', ns)] == [
        '127.0.0.1']
    monkeypatch.setenv(graph_processes.FASTDDS_PROFILE_VARIABLE, '/mine.xml')   # the user's wins
    assert graph_processes.node_environment(42, across_hosts=False)[
        graph_processes.FASTDDS_PROFILE_VARIABLE] == '/mine.xml'
    monkeypatch.delenv(graph_processes.FASTDDS_PROFILE_VARIABLE)
    env = graph_processes.node_environment(42, across_hosts=True)
    assert graph_processes.FASTDDS_PROFILE_VARIABLE not in env
    assert env['FASTDDS_BUILTIN_TRANSPORTS'] == 'UDPv4'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
