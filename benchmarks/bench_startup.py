"""Benchmark: how long a node's core takes to start, with a cold and a warm numba cache,
and how long ``derg_agent`` takes to say it is ready.

Run: .venv/bin/python benchmarks/bench_startup.py [--warm 3] [--no-cold] [--ready 5]
     [--first-pv 5] [--refusals 5] [--param-list 5]

Each start is a fresh interpreter that imports the core, gets the offline design of a
scenario (Algorithm 1 lines 1-4: the shipped one, or solved when none matches) and makes
the first compiled calls a node makes (one governor step through ``GovernorKernel``, the
PSC, one RK4 step). "Cold" uses an empty ``NUMBA_CACHE_DIR`` (everything is compiled);
"warm" starts reuse it. With ``--no-cold`` the warm starts use numba's own cache in the
checkout (the one the set-up fills) and nothing is compiled first. ``--ready N`` then
starts the real node N times (``derg_agent -p id:=3`` on the scenario, numba's own
cache) and times it from exec to its ``ready: spinning`` line: compiled, loaded and its
tick called once (the target: 1 s); after each, the floor of any node of numba and rclpy
(:data:`FLOOR`) the same way. ``--first-pv N`` installs the package into a fresh prefix
as colcon does (its numba cache empty), times one start of ``derg_agent`` from it to its
first p^v (a stand-in for sim_world sends the agent's odometry at 500 Hz), runs the
install's ``derg_warm``, then times N more starts (the target: 2 s). ``--refusals N``
times N starts of each misconfigured ``derg_agent`` (no id, an unknown id, a misspelt
parameter, a value out of range, a missing params file) to its exit 2 (the target: 1 s).
``--param-list N`` starts a 3-agent graph (three derg_agent processes, sim_world,
radio_bridge, with derg_run's Fast DDS profile unless one is set) and times, N times, what
``ros2 param list`` does: list_parameters on every node of the graph through rclpy's
clients, all at once, from this process (the graph known, as the ros2 daemon knows it) and
from a fresh process without and with the profile (discovery included; the target: 2 s).
Every run is printed, then the medians.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from derg_ros.nodes.lifecycle import READY  # noqa: E402 - the checkout's own package

PROBE = """
import json, time
t0 = time.perf_counter()
from derg_ros.core.control import pre_stabilizing_control
from derg_ros.core.governor import GovernorKernel
from derg_ros.design.store import designed_governor
from derg_ros.core.model import rk4_step
from derg_ros.config.scenario import load_scenario
from derg_ros.core.world import pack_world
t1 = time.perf_counter()
sc = load_scenario({scenario!r})
gov = designed_governor(sc.vehicle, sc.gains, sc.erg, agent_constraints=sc.n_agents > 1)
t2 = time.perf_counter()
k = GovernorKernel(gov, pack_world(sc.world), agents=1, slots=8)
k.x[0, :3] = k.v[0, :3] = k.r[0, :3] = sc.initial_references()[0, :3]
k.step()
u = pre_stabilizing_control(k.x, k.v, gov.controller).voltages
rk4_step(k.x, u, sc.erg.dt, sc.vehicle, gov.controller.mixer)
t3 = time.perf_counter()
print(json.dumps({{'imports': t1 - t0, 'design': t2 - t1, 'first_calls': t3 - t2}}))
"""


def start(scenario: str, cache: str | None) -> dict[str, float]:
    """One fresh interpreter's start-up figures [s] (``cache``: the numba cache directory;
    None: numba's own)."""
    env = dict(os.environ)
    if cache is not None:
        env['NUMBA_CACHE_DIR'] = cache
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, '-c', PROBE.format(scenario=scenario)], cwd=ROOT,
                          env=env, capture_output=True, text=True, check=True)
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    figures['process'] = time.perf_counter() - t0
    return figures


FLOOR = """
import numba, numpy, rclpy, rclpy.node
@numba.njit(cache=True)
def twice(x):
    return 2.0 * x
twice(numpy.ones(3))
rclpy.init()
node = rclpy.node.Node('ready_floor')
print('ready', flush=True)
"""
"""The floor of a node's ready time: numpy, numba and rclpy imported, one cached compiled
function called (numba builds its target context at the first call), one node made."""


def stop_all(*procs: subprocess.Popen, timeout: float = 15.0) -> None:
    """SIGINT to each process still running, then each waited for (killed past
    ``timeout`` seconds), its output drained."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def time_to_line(cmd: list[str], env: dict, word: str, timeout: float = 60.0) -> float:
    """Seconds from exec of ``cmd`` to its first output line holding ``word``; the process is
    then stopped with SIGINT."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if word in line:
                return time.perf_counter() - t0
            if time.perf_counter() - t0 > timeout:
                break
        raise RuntimeError(f'{cmd[1:3]} never said {word!r} (exit {proc.poll()}): '
                           f'{"".join(lines)[-2000:]}')
    finally:
        stop_all(proc)


def node_ready(scenario: str, agent_id: int, domain: int, floor: Path) -> tuple[float, float]:
    """(seconds from exec to derg_agent's ready line (agent ``agent_id`` of ``scenario``), seconds
    from exec to the ready line of ``floor``, a file holding :data:`FLOOR`), one after the
    other."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain))
    agent = time_to_line([sys.executable, '-m', 'derg_ros.nodes.derg_agent', '--ros-args',
                          '-p', f'id:={agent_id}', '-p', f'scenario:={scenario}'], env, READY)
    return agent, time_to_line([sys.executable, str(floor)], env, 'ready')


def install_like_colcon(prefix: Path) -> dict:
    """The package built and installed into ``prefix`` as colcon's ament_python build does
    (``setup.py install --prefix``); returns the environment that runs it from there
    (``PYTHONPATH`` its site-packages, ``AMENT_PREFIX_PATH`` the prefix: what
    ``install/setup.bash`` sets)."""
    subprocess.run([sys.executable, 'setup.py', '-q', 'build', '--build-base',
                    str(prefix / 'build'), 'install', '--prefix', str(prefix),
                    '--single-version-externally-managed', '--record',
                    str(prefix / 'record.txt')], cwd=ROOT, check=True, capture_output=True)
    site = next(prefix.glob('lib/python3*/site-packages'))
    return dict(os.environ, PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(prefix))


def first_pv(prefix: Path, env: dict, agent_id: int, domain: int,
             timeout: float = 120.0) -> float:
    """Seconds from exec of the installed ``derg_agent -p id:=agent_id`` (fig13) to the
    first p^v it publishes, while this process sends it hover odometry at its start at
    500 Hz (as sim_world would)."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry

    from derg_msgs_py import body_frame, odom_topic, pv_topic
    from derg_msgs_py.fixed_layout import odometry_codec
    from derg_msgs_py.qos import STATE_QOS
    from derg_msgs_py.stream_codecs import odometry_values
    from derg_ros.config.scenario import load_scenario
    from derg_ros.core.model import hover_state
    start = next(a.start for a in load_scenario(ROOT / 'config/scenarios/fig13.yaml').agents
                 if a.id == agent_id)
    values = odometry_values(hover_state(start))
    codec = odometry_codec(body_frame(agent_id))
    env = dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain))
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    rclpy.init()
    node = rclpy.create_node('first_pv_probe')
    got: list[float] = []
    pub = node.create_publisher(Odometry, odom_topic(agent_id), STATE_QOS)
    node.create_subscription(PoseStamped, pv_topic(agent_id),
                             lambda _m: got.append(time.perf_counter()), STATE_QOS, raw=True)
    t0 = time.perf_counter()
    proc = subprocess.Popen([str(prefix / 'lib' / 'derg_ros' / 'derg_agent'), '--ros-args',
                             '-p', f'id:={agent_id}'], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, cwd=prefix)
    try:
        next_send = t0
        while not got and time.perf_counter() - t0 < timeout and proc.poll() is None:
            now = time.perf_counter()
            if now >= next_send:
                pub.publish(codec.encode(values, time.time()))
                next_send += 0.002
            rclpy.spin_once(node, timeout_sec=max(0.0, min(0.002, next_send - now)))
        if not got:
            raise RuntimeError(f'no p^v from the installed derg_agent (exit {proc.poll()})')
        return got[0] - t0
    finally:
        stop_all(proc)
        node.destroy_node()
        rclpy.try_shutdown()


REFUSALS = {
    'no id': [],
    'unknown id': ['-p', 'id:=42'],
    'misspelt parameter': ['-p', 'id:=3', '-p', 'kapa_s:=1.0'],
    'value out of range': ['-p', 'id:=3', '-p', 'erg.dt:=0.5'],
    'missing params file': ['-p', 'id:=3', '--params-file', '/nonexistent/derg_agent.yaml'],
}
"""Misconfigured starts of derg_agent (``--refusals``): name -> ROS arguments."""


def refusal_seconds(args: list[str], domain: int) -> float:
    """Seconds from exec of ``derg_agent --ros-args *args`` to its exit, which must be 2."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, '-m', 'derg_ros.nodes.derg_agent', '--ros-args',
                           *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=120)
    seconds = time.perf_counter() - t0
    if proc.returncode != 2:
        raise RuntimeError(f'{args}: exit {proc.returncode}, not 2: {proc.stderr[-500:]}')
    return seconds


def param_list_seconds(domain: int, runs: int) -> list[float]:
    """A 3-agent graph of swarm3 (three derg_agent processes, sim_world, radio_bridge);
    ``runs`` times, the seconds to call list_parameters on every node of the graph at once
    and have every answer, as ``ros2 param list`` does (its clients made anew each time)."""
    import rclpy
    from rcl_interfaces.srv import ListParameters

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain))
    graph_env = dict(env)      # the graph's nodes with derg_run's Fast DDS profile, the
    graph_env.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE',       # fresh process without
                         str(ROOT / 'config' / 'fastdds_shm.xml'))
    scen = f'scenario:={ROOT / "config/scenarios/swarm3.yaml"}'
    cmds = [[sys.executable, '-m', 'derg_ros.nodes.derg_agent', '--ros-args', '-p',
             f'id:={i}', '-p', scen] for i in (1, 2, 3)]
    cmds += [[sys.executable, '-m', f'derg_ros.nodes.{m}', '--ros-args', '-p', scen]
             for m in ('sim_world', 'radio_bridge')]
    procs = [subprocess.Popen(c, cwd=ROOT, env=graph_env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for c in cmds]
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    rclpy.init()
    node = rclpy.create_node('param_list_probe')
    out: list[float] = []
    fresh_out: list[float] = []
    fresh_profiled: list[float] = []
    try:
        for proc in procs:
            for line in proc.stdout:
                if READY in line:
                    break
        want = 5
        end = time.monotonic() + 30
        while len(node.get_node_names_and_namespaces()) < want + 1 and time.monotonic() < end:
            time.sleep(0.1)
        for _ in range(runs):
            t0 = time.perf_counter()
            names = [ns.rstrip('/') + '/' + n for n, ns in node.get_node_names_and_namespaces()
                     if n != 'param_list_probe']
            clients = [node.create_client(ListParameters, f'{n}/list_parameters')
                       for n in names]
            for client in clients:
                if not client.wait_for_service(timeout_sec=10.0):
                    raise RuntimeError(f'{client.srv_name}: no service')
            futures = [c.call_async(ListParameters.Request()) for c in clients]
            while not all(f.done() for f in futures) and time.perf_counter() - t0 < 30:
                rclpy.spin_once(node, timeout_sec=0.01)
            if not all(f.done() and f.result().result.names for f in futures):
                raise RuntimeError('a node did not list its parameters')
            out.append(time.perf_counter() - t0)
            for client in clients:
                node.destroy_client(client)
            print(f'  list_parameters on {len(names)} nodes: {out[-1]:.3f} s', flush=True)
        for label, fresh_env, times in (('without', env, fresh_out),
                                        ('with', graph_env, fresh_profiled)):
            for _ in range(runs):          # a fresh process: discovery included
                t0 = time.perf_counter()
                fresh = subprocess.run([sys.executable, '-c', FRESH_PARAM_LIST, *GRAPH_NAMES],
                                       env=fresh_env, capture_output=True, text=True,
                                       timeout=60)
                if fresh.returncode != 0:
                    raise RuntimeError(f'fresh param list failed: {fresh.stderr[-500:]}')
                times.append(time.perf_counter() - t0)
                print(f'  fresh process {label} the profile: {fresh.stdout.strip()}, '
                      f'{times[-1]:.3f} s in all', flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        stop_all(*procs, timeout=20.0)
    return out, fresh_out, fresh_profiled


FRESH_PARAM_LIST = """
import sys, time
t0 = time.perf_counter()
import rclpy
from rcl_interfaces.srv import ListParameters
rclpy.init()
node = rclpy.create_node('fresh_param_list')
t1 = time.perf_counter()
want = set(sys.argv[1:])                          # the graph's nodes
def seen():
    return {ns.rstrip('/') + '/' + n for n, ns in node.get_node_names_and_namespaces()}
while not want <= seen():
    rclpy.spin_once(node, timeout_sec=0.01)
t2 = time.perf_counter()
names = sorted(want)
clients = [node.create_client(ListParameters, f'{n}/list_parameters') for n in names]
for c in clients:
    assert c.wait_for_service(timeout_sec=20.0), c.srv_name
futures = [c.call_async(ListParameters.Request()) for c in clients]
while not all(f.done() for f in futures):
    rclpy.spin_once(node, timeout_sec=0.01)
assert all(f.result().result.names for f in futures)
t3 = time.perf_counter()
print(f'imports and init {t1 - t0:.2f} s, discovery {t2 - t1:.2f} s, '
      f'services and answers {t3 - t2:.2f} s')
"""
"""What ``ros2 param list`` does, in a process of its own (no ros2 daemon): rclpy, a node,
the discovery of the graph's nodes (named on its command line), then list_parameters on
every one."""

GRAPH_NAMES = ('/cf1/derg_agent', '/cf2/derg_agent', '/cf3/derg_agent', '/sim_world',
               '/radio_bridge')
"""The nodes of the 3-agent graph of ``--param-list``."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default=str(ROOT / 'config/scenarios/fig13.yaml'))
    parser.add_argument('--warm', type=int, default=3, help='warm starts')
    parser.add_argument('--no-cold', action='store_true',
                        help="no cold start: the warm starts use numba's own cache")
    parser.add_argument('--ready', type=int, default=0,
                        help='times to start derg_agent and time it to its ready line')
    parser.add_argument('--agent-id', type=int, default=3, help="the started agent's id")
    parser.add_argument('--refusals', type=int, default=0,
                        help='starts of each misconfigured derg_agent, timed to exit 2')
    parser.add_argument('--param-list', type=int, default=0,
                        help="times to list every node's parameters of a 3-agent graph")
    parser.add_argument('--first-pv', type=int, default=0,
                        help='starts of derg_agent from a fresh colcon-like install after '
                             'derg_warm, timed to their first p^v')
    parser.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID',
                                                                           '0')))
    args = parser.parse_args(argv)
    if args.no_cold:
        cold, runs = None, [start(args.scenario, None) for _ in range(args.warm)]
    else:
        with tempfile.TemporaryDirectory(prefix='derg_numba_') as cache:
            cold = start(args.scenario, cache)
            runs = [start(args.scenario, cache) for _ in range(args.warm)]
    keys = ('process', 'imports', 'design', 'first_calls')
    print(f'{"start":<8} ' + ' '.join(f'{k + " [s]":>16}' for k in keys))
    if cold is not None:
        print(f'{"cold":<8} ' + ' '.join(f'{cold[k]:>16.2f}' for k in keys))
    for r in runs:
        print(f'{"warm":<8} ' + ' '.join(f'{r[k]:>16.2f}' for k in keys))
    if runs:
        print(f'{"median":<8} ' + ' '.join(
            f'{statistics.median(r[k] for r in runs):>16.2f}' for k in keys) + '  (warm)')
    print('target: a node starts in under 2 s with a warm cache')
    if args.ready:
        with tempfile.TemporaryDirectory(prefix='derg_floor_') as folder:
            floor = Path(folder) / 'ready_floor.py'        # a file: numba caches next to it
            floor.write_text(FLOOR)
            subprocess.run([sys.executable, str(floor)], check=True, capture_output=True,
                           env=dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id)))
            pairs = [node_ready(args.scenario, args.agent_id, args.domain_id, floor)
                     for _ in range(args.ready)]
        agent, floor = [a for a, _ in pairs], [f for _, f in pairs]
        print('derg_agent ready [s]: ' + ' '.join(f'{r:.2f}' for r in agent)
              + f'; median {statistics.median(agent):.2f} (target 1 s)')
        print('floor (numba + one cached call + rclpy node) [s]: '
              + ' '.join(f'{r:.2f}' for r in floor) + f'; median {statistics.median(floor):.2f}'
              f'; derg_agent / floor = {statistics.median(agent) / statistics.median(floor):.2f}')
    if args.refusals:
        for name, ros_args in REFUSALS.items():
            runs = [refusal_seconds(ros_args, args.domain_id) for _ in range(args.refusals)]
            print(f'refusal, {name} [s]: ' + ' '.join(f'{r:.2f}' for r in runs)
                  + f'; median {statistics.median(runs):.2f} (target 1 s)')
    if args.param_list:
        runs, fresh, profiled = param_list_seconds(args.domain_id, args.param_list)
        print('ros2 param list of a 3-agent graph, graph known [s]: '
              + ' '.join(f'{r:.3f}' for r in runs) + f'; median {statistics.median(runs):.3f}')
        for label, times in (('without', fresh), ('with', profiled)):
            print(f'the same from a fresh process {label} the profile, discovery included '
                  '[s]: ' + ' '.join(f'{r:.2f}' for r in times)
                  + f'; median {statistics.median(times):.2f} (target 2 s)')
    if args.first_pv:
        with tempfile.TemporaryDirectory(prefix='derg_install_') as folder:
            prefix = Path(folder)                # an install whose agent compiles at start
            cold = first_pv(prefix, install_like_colcon(prefix), args.agent_id,
                            args.domain_id)
        print(f'fresh install, no derg_warm: derg_agent to its first p^v {cold:.2f} s '
              '(compiling)')
        with tempfile.TemporaryDirectory(prefix='derg_install_') as folder:
            prefix = Path(folder)                # another, warmed first
            env = install_like_colcon(prefix)
            t0 = time.perf_counter()
            warm = subprocess.run([str(prefix / 'lib' / 'derg_ros' / 'derg_warm')], env=env,
                                  cwd=prefix, capture_output=True, text=True, check=True)
            print(f'fresh install, derg_warm: {time.perf_counter() - t0:.1f} s ('
                  + warm.stdout.strip().splitlines()[-1] + ')')
            runs = [first_pv(prefix, env, args.agent_id, args.domain_id)
                    for _ in range(args.first_pv)]
        print('after derg_warm, derg_agent to its first p^v [s]: '
              + ' '.join(f'{r:.2f}' for r in runs)
              + f'; median {statistics.median(runs):.2f} (target 2 s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
