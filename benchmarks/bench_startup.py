"""Benchmark: how long a node's core takes to start, with a cold and a warm numba cache.

Run: .venv/bin/python benchmarks/bench_startup.py [--warm 3] [--no-cold]

Each start is a fresh interpreter that imports the core, gets the offline design of a
scenario (Algorithm 1 lines 1-4: the shipped one, or solved when none matches) and makes
the first compiled calls a node makes (one governor step through ``GovernorKernel``, the
PSC, one RK4 step). "Cold" uses an empty ``NUMBA_CACHE_DIR`` (everything is compiled);
"warm" starts reuse it. Every run is printed, then the medians.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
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


def start(scenario: str, cache: str) -> dict[str, float]:
    """One fresh interpreter's start-up figures [s]."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, '-c', PROBE.format(scenario=scenario)], cwd=ROOT,
                          env=env, capture_output=True, text=True, check=True)
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    figures['process'] = time.perf_counter() - t0
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default=str(ROOT / 'config/scenarios/fig13.yaml'))
    parser.add_argument('--warm', type=int, default=3, help='warm starts')
    parser.add_argument('--no-cold', action='store_true',
                        help='skip the cold start (warm the cache without timing it)')
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix='derg_numba_') as cache:
        cold = start(args.scenario, cache)
        runs = [start(args.scenario, cache) for _ in range(args.warm)]
    keys = ('process', 'imports', 'design', 'first_calls')
    print(f'{"start":<8} ' + ' '.join(f'{k + " [s]":>16}' for k in keys))
    if not args.no_cold:
        print(f'{"cold":<8} ' + ' '.join(f'{cold[k]:>16.2f}' for k in keys))
    for r in runs:
        print(f'{"warm":<8} ' + ' '.join(f'{r[k]:>16.2f}' for k in keys))
    if runs:
        print(f'{"median":<8} ' + ' '.join(
            f'{statistics.median(r[k] for r in runs):>16.2f}' for k in keys) + '  (warm)')
    print('target: a node starts in under 2 s with a warm cache')
    return 0


if __name__ == '__main__':
    sys.exit(main())
