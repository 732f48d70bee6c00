"""What a ROS 2 user meets in the first hour: no hidden helper nodes, every parameter with
its range or choices, a misspelt parameter answered with the closest name, use_sim_time
fixed after start, a second agent of one id refused, compiles said and done ahead
(``derg_warm``), rosdep keys that exist, a launch file with derg_run's node list, and
diagnostics readable without the docs."""

from __future__ import annotations

import ast
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
import types
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import rclpy
import yaml
from conftest import ROOT, SCENARIOS, child_env, read_rest, read_until
from rclpy.parameter import Parameter

from derg_msgs_py import agent_namespace

pytestmark = [pytest.mark.ros]


@pytest.fixture
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


def _agent(*ros_args: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'derg_ros.nodes.derg_agent', '--ros-args',
                             *ros_args], cwd=ROOT, env=env or child_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


# --- helper nodes -----------------------------------------------------------------------

def test_polled_streams_are_the_nodes_own_and_no_executor_takes_them(ros):
    """A polled subscription is listed under its node (``ros2 node info``), left out of
    what an executor serves, and keeps its messages for the tick's take while the executor
    spins."""
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from std_msgs.msg import Float64

    from derg_msgs_py.qos import STATE_QOS
    from derg_ros.nodes.streams import PolledStream, PollingNode

    owner = PollingNode('owner', namespace='/cf7')
    stream = PolledStream(owner, Float64, 'level', STATE_QOS)
    sender = Node('sender')
    pub = sender.create_publisher(Float64, '/cf7/level', STATE_QOS)
    assert stream.topic == '/cf7/level'
    assert stream.sub not in list(owner.subscriptions)
    executor = EventsExecutor()
    executor.add_node(owner)
    spinning = threading.Event()
    spinning.set()

    def spin():
        while spinning.is_set():
            executor.spin_once(timeout_sec=0.05)
    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        end = time.monotonic() + 10
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            time.sleep(0.05)
        for k in range(5):
            pub.publish(Float64(data=float(k)))
            time.sleep(0.05)
        time.sleep(0.3)                    # the executor spins all along; nothing calls back
        data = stream.take()
        assert data is not None
        from rclpy.serialization import deserialize_message
        assert deserialize_message(data, Float64).data == 4.0
        topics = {t for t, _ in sender.get_subscriber_names_and_types_by_node('owner', '/cf7')}
        assert '/cf7/level' in topics, topics
    finally:
        spinning.clear()
        thread.join(5)
        executor.shutdown()
        owner.destroy_node()
        sender.destroy_node()


# --- parameters ---------------------------------------------------------------------------

def _nodes():
    """derg_agent (id 2), derg_swarm, sim_world and radio_bridge of swarm3, in-process."""
    from derg_ros.nodes.derg_agent import AgentNode
    from derg_ros.nodes.derg_swarm import SwarmHost
    from derg_ros.nodes.radio_bridge import RadioBridge
    from derg_ros.nodes.sim_world import SimWorld
    return [AgentNode(namespace=agent_namespace(2), parameter_overrides=[
                Parameter('id', value=2)]), SwarmHost(), SimWorld(), RadioBridge()]


def test_every_parameter_says_its_range_or_its_choices():
    """``ros2 param describe``: a range for every number (erg.dt's is the core's
    [ERG_DT_MIN, ERG_DT_MAX]), the choices of every choice, and words for the rest; every
    one read-only, use_sim_time included (fixed once the node runs)."""
    from derg_ros.core.params import ERG_DT_MAX, ERG_DT_MIN
    from derg_ros.nodes.parameters import fix_ros_own_parameters
    rclpy.init(args=['params', '--ros-args', '-p', f'scenario:={SCENARIOS / "swarm3.yaml"}'])
    nodes = _nodes()
    try:
        for node in nodes:
            fix_ros_own_parameters(node)
            for name in node._parameters:                   # noqa: SLF001
                d = node.describe_parameter(name)
                if name == 'start_type_description_service':   # rclpy's own, read-only
                    continue
                assert d.read_only, (node.get_name(), name)
                assert d.floating_point_range or d.integer_range or d.additional_constraints, (
                    node.get_name(), name)
        agent = nodes[0]
        dt = agent.describe_parameter('erg.dt').floating_point_range[0]
        assert (dt.from_value, dt.to_value) == (ERG_DT_MIN, ERG_DT_MAX)
        assert 'one of: goal, teleop' in agent.describe_parameter('mode').additional_constraints
        assert 'opt_inv' in agent.describe_parameter('erg.dsm').additional_constraints
        assert '0 < value < 1' in agent.describe_parameter('erg.epsilon').additional_constraints
        assert 'set at start only' in agent.describe_parameter('use_sim_time').description
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()


def test_the_closest_declared_name_is_suggested():
    from derg_ros.nodes.parameters import closest_parameter
    declared = ['erg.kappa_s', 'erg.kappa_s_yaw', 'erg.walls.kappa', 'odom_timeout', 'mode']
    assert closest_parameter('kapa_s', declared) == 'erg.kappa_s'
    assert closest_parameter('erg.kappa_sy', declared) == 'erg.kappa_s'
    assert closest_parameter('odom_timout', declared) == 'odom_timeout'
    assert closest_parameter('frobnicate', declared) is None


def test_a_misconfigured_agent_refuses_in_one_short_line():
    """A misspelt key: one line naming the closest declared parameter, no statistics line
    after it; the other refusals (no id, an unknown id, a value out of range) in one line
    each, before any kernel runs (their time: benchmarks/bench_startup.py --refusals)."""
    cases = {('-p', 'id:=3', '-p', 'kapa_s:=1.0'): 'did you mean erg.kappa_s?',
             (): "parameter 'id' is required",
             ('-p', 'id:=42'): 'agent 42 is not in scenario fig13',
             ('-p', 'id:=3', '-p', 'erg.dt:=0.5'): 'erg.dt'}
    for args, words in cases.items():
        proc = subprocess.run([sys.executable, '-m', 'derg_ros.nodes.derg_agent',
                               '--ros-args', *args], cwd=ROOT, env=child_env(),
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (args, proc.stderr)
        fatal = [s for s in proc.stderr.splitlines() if s.startswith('[FATAL]')]
        assert len(fatal) == 1 and words in fatal[0], (args, proc.stderr)
        assert len(fatal[0]) < 400, fatal[0]
        assert 'ticks:' not in proc.stdout + proc.stderr, (args, proc.stdout)


def _client_call(node, service_type, name, request, timeout=20.0):
    client = node.create_client(service_type, name)
    assert client.wait_for_service(timeout_sec=timeout), name
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    node.destroy_client(client)
    return future.result()


def test_use_sim_time_cannot_be_switched_mid_flight_and_every_node_lists_its_parameters(
        monkeypatch):
    """``ros2 param set /cf3/derg_agent use_sim_time true`` is refused as read-only (the
    agent's clock stays the system's); and every node of a running graph (3 agents in
    their own processes, sim_world, radio_bridge) answers list_parameters, as
    ``ros2 param list`` asks it: no node on the graph lacks the service."""
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import ListParameters, SetParameters
    from rclpy.node import Node

    from derg_ros.nodes.lifecycle import READY
    env = child_env()
    monkeypatch.setenv('ROS_DOMAIN_ID', env['ROS_DOMAIN_ID'])
    scen = f'scenario:={SCENARIOS / "swarm3.yaml"}'
    procs = [_agent('-p', f'id:={i}', '-p', scen, env=env) for i in (1, 2, 3)]
    for module in ('sim_world', 'radio_bridge'):
        procs.append(subprocess.Popen([sys.executable, '-m', f'derg_ros.nodes.{module}',
                                       '--ros-args', '-p', scen], cwd=ROOT, env=env,
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True))
    rclpy.init()
    probe = Node('param_probe')
    try:
        for p in procs:
            assert any(READY in s for s in read_until(p, READY)), p.args
        value = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=True)
        result = _client_call(probe, SetParameters, '/cf3/derg_agent/set_parameters',
                              SetParameters.Request(parameters=[ParameterMsg(
                                  name='use_sim_time', value=value)])).results[0]
        assert not result.successful and 'read-only' in result.reason, result
        want = {'/cf1/derg_agent', '/cf2/derg_agent', '/cf3/derg_agent', '/sim_world',
                '/radio_bridge'}
        end = time.monotonic() + 20
        names: set[str] = set()
        while time.monotonic() < end and not want <= names:
            names = {ns.rstrip('/') + '/' + n
                     for n, ns in probe.get_node_names_and_namespaces()}
            time.sleep(0.2)
        assert want <= names, names
        for name in sorted(names - {'/param_probe'}):
            got = _client_call(probe, ListParameters, f'{name}/list_parameters',
                               ListParameters.Request())
            assert got is not None and got.result.names, name
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
        _stop(*procs)


# --- duplicates ---------------------------------------------------------------------------

def test_a_second_agent_of_one_id_is_refused_and_the_first_flies_on():
    from derg_ros.nodes.lifecycle import READY
    env = child_env()
    first = _agent('-p', 'id:=3', env=env)
    try:
        assert any(READY in s for s in read_until(first, READY))
        second = subprocess.run([sys.executable, '-m', 'derg_ros.nodes.derg_agent',
                                 '--ros-args', '-p', 'id:=3'], cwd=ROOT, env=env,
                                capture_output=True, text=True, timeout=60)
        assert second.returncode == 2, second.stderr
        assert '/cf3/derg_agent already runs on this ROS graph' in second.stderr
        time.sleep(0.5)
        assert first.poll() is None                     # the one that ran goes on
    finally:
        _stop(first)
    assert 'already runs' not in read_rest(first)


# --- compiles -----------------------------------------------------------------------------

def test_a_first_start_says_it_compiles_before_it_says_ready(tmp_path):
    """An empty numba cache: the agent says it is compiling, for about how long and that
    derg_warm does it ahead, before its ready line (stopped once it has said so)."""
    from derg_ros.nodes.lifecycle import READY
    proc = _agent('-p', 'id:=3', env=dict(child_env(), NUMBA_CACHE_DIR=str(tmp_path)))
    try:
        lines = read_until(proc, 'compiling the kernels', timeout=120)
        assert any('compiling the kernels' in s and 'derg_warm' in s for s in lines), lines
        assert not any(READY in s for s in lines), lines
    finally:
        proc.kill()
        proc.wait()


def test_derg_warm_fills_the_cache_the_nodes_use():
    """On a warm cache (the set-up ran it) derg_warm only loads, and says what it did."""
    proc = subprocess.run([sys.executable, '-m', 'derg_ros.nodes.warm'], cwd=ROOT,
                          env=child_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    last = proc.stdout.strip().splitlines()[-1]
    assert re.match(r"derg_warm: numba cache: \d+ compiled functions of the nodes' ticks "
                    r'ready in [\d.]+ s', last), proc.stdout


# --- rosdep -------------------------------------------------------------------------------

def test_every_declared_dependency_is_a_rosdep_key_that_resolves_on_noble():
    """package.xml's keys: ROS Jazzy packages, rosdistro keys with an Ubuntu rule that
    covers noble (rosdep/rosdistro_keys.yaml, the facts), or this package's own pip keys
    (rosdep/derg_ros.yaml); and every runtime requirement of setup.py is one of them."""
    facts = yaml.safe_load((ROOT / 'rosdep' / 'rosdistro_keys.yaml').read_text())
    ours = yaml.safe_load((ROOT / 'rosdep' / 'derg_ros.yaml').read_text())
    root = ET.parse(ROOT / 'package.xml').getroot()
    keys = {e.text for tag in ('depend', 'exec_depend', 'build_depend', 'test_depend')
            for e in root.findall(tag)}

    def on_noble(rule) -> bool:
        return isinstance(rule, list) or (isinstance(rule, dict) and (
            rule.get('noble') or ('*' in rule and rule.get('noble', 1) is not None)))
    pypi = {}
    for key in keys:
        if key in facts['jazzy_packages']:
            continue
        if key in facts['python_yaml']:
            assert on_noble(facts['python_yaml'][key]['ubuntu']), key
            pypi[facts['python_yaml'][key]['pypi']] = key
            continue
        assert key in ours, f'{key}: no rosdep key in rosdistro or rosdep/derg_ros.yaml'
        assert key not in facts['python_yaml'], key           # never shadow rosdistro's
        pip = ours[key]['ubuntu']['pip']['packages']
        assert len(pip) == 1, key
        pypi[pip[0]] = key
    assert not keys & set(facts['absent']) - set(ours), keys
    setup = (ROOT / 'setup.py').read_text()
    block = re.search(r'install_requires=\[(.*?)\]', setup, re.S).group(1)
    required = {re.split(r'[<>=!~ ]', r.strip(" '\n"))[0].lower()
                for r in block.split(',') if r.strip(" '\n")}
    missing = {r for r in required - {'setuptools'} if r not in pypi}
    assert not missing, f'install_requires without a rosdep key in package.xml: {missing}'


# --- launch -------------------------------------------------------------------------------

class _Recorder:
    """Stands in for a launch class: keeps its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _fake_launch(monkeypatch):
    """``launch`` and ``launch_ros`` as recording stand-ins (ros2launch is not installable
    here); LaunchConfiguration(name).perform(context) reads ``context[name]``."""
    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]
    launch = types.ModuleType('launch')
    launch.LaunchDescription = _Recorder
    actions = types.ModuleType('launch.actions')
    actions.DeclareLaunchArgument = _Recorder
    actions.OpaqueFunction = _Recorder
    subs = types.ModuleType('launch.substitutions')
    subs.LaunchConfiguration = LaunchConfiguration
    ros = types.ModuleType('launch_ros')
    ros_actions = types.ModuleType('launch_ros.actions')
    ros_actions.Node = _Recorder
    for name, module in (('launch', launch), ('launch.actions', actions),
                         ('launch.substitutions', subs), ('launch_ros', ros),
                         ('launch_ros.actions', ros_actions)):
        monkeypatch.setitem(sys.modules, name, module)


def test_the_launch_file_imports_only_launch_and_starts_what_derg_run_starts(
        monkeypatch, tmp_path):
    """launch/swarm.launch.py imports only launch and launch_ros at the top (the package
    inside the function that runs at launch); its nodes for a scenario are derg_run's, the
    same executables with the same parameters, from one function
    (``graph_spec.graph_nodes``)."""
    path = ROOT / 'launch' / 'swarm.launch.py'
    tree = ast.parse(path.read_text())
    top = {a.name.split('.')[0] for n in tree.body if isinstance(n, ast.Import) for a in n.names}
    top |= {n.module.split('.')[0] for n in tree.body if isinstance(n, ast.ImportFrom)}
    assert top == {'launch', 'launch_ros'}, top
    _fake_launch(monkeypatch)
    namespace: dict = {}
    exec(compile(path.read_text(), str(path), 'exec'), namespace)   # noqa: S102
    description = namespace['generate_launch_description']()
    entities = description.args[0]
    declared = {e.args[0]: e.kwargs['default_value'] for e in entities[:-1]}
    assert declared['scenario'] == 'scenarios/fig13.yaml' and declared['layout'] == 'single'
    function = entities[-1].kwargs['function']
    record = tmp_path / 'run.mcap'
    for scenario, layout in (('fig13', 'process'), ('fig11', 'single')):
        context = {'scenario': str(SCENARIOS / f'{scenario}.yaml'), 'layout': layout,
                   'record': str(record), 'record_states': 'full'}
        launched = [n.kwargs for n in function(context)]
        started = _derg_run_commands(monkeypatch, scenario, layout, tmp_path)
        assert [k['executable'] for k in launched] == [
            _executable(cmd) for cmd in started], (launched, started)
        for kwargs, cmd in zip(launched, started):
            module_at = cmd.index('-m') + 2
            end = cmd.index('--ros-args') if '--ros-args' in cmd else len(cmd)
            assert kwargs.get('arguments', []) == cmd[module_at:end], (kwargs, cmd)
            params = kwargs.get('parameters', [{}])[0]
            given = dict(p.split(':=', 1) for p in cmd[cmd.index('--ros-args') + 2::2]
                         ) if '--ros-args' in cmd else {}
            ours = {k: v for k, v in given.items() if k not in ('tick_stats', 'output')}
            from derg_ros.nodes.graph_spec import parameter_text
            assert {k: parameter_text(v) for k, v in params.items()
                    if k not in ('tick_stats', 'output')} == ours, (kwargs, cmd)


def _executable(cmd: list[str]) -> str:
    from derg_ros.nodes.graph_spec import EXECUTABLES
    return EXECUTABLES[cmd[cmd.index('-m') + 1].rsplit('.', 1)[1]]


def _derg_run_commands(monkeypatch, scenario: str, layout: str, tmp_path: Path
                       ) -> list[list[str]]:
    """The commands derg_run starts for a scenario, the player included (nothing runs:
    Graph.start records, the status listener lets the graph be ready at once and stops the
    run when it waits for the player)."""
    from derg_ros.nodes import derg_run
    started: list[list[str]] = []
    calls = {'n': 0}

    class Listener:
        def __init__(self, **_kwargs):
            pass

        def wait_for(self, *_args):
            calls['n'] += 1
            if calls['n'] > 1:
                raise RuntimeError('stop here')
            return {}

        def close(self):
            pass
    monkeypatch.setattr(derg_run, 'StatusListener', Listener)
    monkeypatch.setattr(derg_run, 'DISCOVERY', 0.0)
    names: list[str] = []

    def start(_self, name, cmd):
        names.append(name)
        started.append(cmd)
    monkeypatch.setattr(derg_run.Graph, 'start', start)
    monkeypatch.setattr(derg_run.Graph, 'pids', lambda self: dict.fromkeys(names, 0))
    monkeypatch.setattr(derg_run.Graph, 'stop', lambda self, grace=8.0: {})
    monkeypatch.setattr(derg_run, 'realtime_applied', lambda *_a: {})
    monkeypatch.setattr(derg_run, 'duplicate_sources', lambda *_a: {})
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:                            # derg_run takes the stop signals, then ignores them
        code = derg_run.main([str(SCENARIOS / f'{scenario}.yaml'), '--out',
                               str(tmp_path / f'{scenario}_{layout}'), '--layout', layout])
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    assert code == 1 and calls['n'] == 2, code
    return started


# --- diagnostics --------------------------------------------------------------------------

def test_diagnostics_are_readable_without_the_docs(ros):
    """The diagnostics array's dimension names its fields; /diagnostics says in words what
    the agent does (waiting, governing) with every field as a key/value pair."""
    import numpy as np
    from diagnostic_msgs.msg import DiagnosticStatus

    from derg_msgs_py.codecs import DIAGNOSTIC_FIELDS, diagnostics_message
    from derg_ros.core.model import hover_state
    from derg_ros.nodes.agent_tick import tick_agents
    from derg_ros.nodes.derg_agent import AgentNode
    from derg_ros.runtime.pacing import FixedRateClock
    label = diagnostics_message({}).layout.dim[0].label
    assert all(f in label for f in DIAGNOSTIC_FIELDS), label
    node = AgentNode(namespace=agent_namespace(1), parameter_overrides=[
        Parameter('id', value=1), Parameter('scenario', value=str(SCENARIOS / 'fig8.yaml'))])
    try:
        waiting = node.status(100.0)
        assert waiting.level == DiagnosticStatus.WARN and 'waiting for odometry' in \
            waiting.message
        assert waiting.name == '/cf1/derg_agent' and not waiting.values
        start = node.starts[1]
        node.runtime.on_odometry(hover_state(start), 100.0, 100.0)
        clock = FixedRateClock(node.runtime.governor.erg.dt)
        node.pv_pub = node.diag_pub = node.radio_pv_pub = types.SimpleNamespace(
            publish=lambda _m: None)
        tick_agents([node], clock, 100.0)
        tick_agents([node], clock, 100.002)
        governing = node.status(100.002)
        assert governing.level == DiagnosticStatus.OK and governing.message == 'governing'
        values = {kv.key: float(kv.value) for kv in governing.values}
        assert list(values) == list(DIAGNOSTIC_FIELDS)
        assert values['hold'] == 0.0 and np.allclose(
            [values['v_x'], values['v_y'], values['v_z']], start, atol=1e-3)
        assert math.isfinite(values['delta'])
    finally:
        node.destroy_node()


# --- the README from an installed workspace -----------------------------------------------

def test_the_readme_ros_commands_name_installed_paths():
    """Every ``ros2 ...`` line of the README names files where an install has them
    (share/derg_ros/...), never a path of the source tree."""
    text = (ROOT / 'README.md').read_text()
    lines = [s for s in text.splitlines() if re.search(r'(^|`)ros2 (run|launch)', s)]
    assert lines
    for line in lines:
        for path in re.findall(r'(?:--params-file|scenario:=)\s*([^\s\]`]+)', line):
            assert 'share/derg_ros' in path or not path.startswith(('config/', './')), line
    assert 'ros2 run derg_ros derg_warm' in text
    assert 'ros2 launch derg_ros swarm.launch.py' in text
    assert os.path.isfile(ROOT / 'rosdep' / 'derg_ros.yaml')
