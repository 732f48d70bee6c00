"""Benchmark: how long a node's core takes to start, with a cold and a warm numba cache,
and how long ``derg_agent`` takes to say it is ready.

Run: .venv/bin/python benchmarks/bench_startup.py [--warm 3] [--no-cold] [--ready 5]

Each start is a fresh interpreter that imports the core, gets the offline design of a
scenario (Algorithm 1 lines 1-4: the shipped one, or solved when none matches) and makes
the first compiled calls a node makes (one governor step through ``GovernorKernel``, the
PSC, one RK4 step). "Cold" uses an empty ``NUMBA_CACHE_DIR`` (everything is compiled);
"warm" starts reuse it. With ``--no-cold`` the warm starts use numba's own cache in the
checkout (the one the set-up fills) and nothing is compiled first. ``--ready N`` then
starts the real node N times (``derg_agent -p id:=3`` on the scenario, numba's own
cache) and times it from exec to its ``ready: spinning`` line: compiled, loaded and its
tick called once (the target: 1 s); after each, the floor of any node of numba and rclpy
(:data:`FLOOR`) the same way. Every run is printed, then the medians.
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
from derg_ros.control import pre_stabilizing_control
from derg_ros.governor import GovernorKernel
from derg_ros.governor_constants import designed_governor
from derg_ros.model import rk4_step
from derg_ros.scenario import load_scenario
from derg_ros.world import pack_world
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
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def node_ready(scenario: str, agent_id: int, domain: int, floor: Path) -> tuple[float, float]:
    """(seconds from exec to derg_agent's ready line (agent ``agent_id`` of ``scenario``), seconds
    from exec to the ready line of ``floor``, a file holding :data:`FLOOR`), one after the
    other."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain))
    agent = time_to_line([sys.executable, '-m', 'derg_ros.nodes.derg_agent', '--ros-args',
                          '-p', f'id:={agent_id}', '-p', f'scenario:={scenario}'], env, READY)
    return agent, time_to_line([sys.executable, str(floor)], env, 'ready')


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default=str(ROOT / 'config/scenarios/fig13.yaml'))
    parser.add_argument('--warm', type=int, default=3, help='warm starts')
    parser.add_argument('--no-cold', action='store_true',
                        help="no cold start: the warm starts use numba's own cache")
    parser.add_argument('--ready', type=int, default=0,
                        help='times to start derg_agent and time it to its ready line')
    parser.add_argument('--agent-id', type=int, default=3, help="the started agent's id")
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
    return 0


if __name__ == '__main__':
    sys.exit(main())
