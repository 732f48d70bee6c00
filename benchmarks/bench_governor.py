"""Benchmark: microseconds per governor step (Algorithm 1), the PSC and the RK4 physics.

Run: .venv/bin/python benchmarks/bench_governor.py [--baseline DIR] [--repeats 7]

The issue's case is one agent with 4 walls, 5 obstacles and 8 neighbours (agent
constraints on, the goal already admissible), then batches of 9 and 100 agents: through
``governor_step`` (any shapes, packed per call) and, where the code has it, through the
rows a node keeps (``GovernorKernel.step``, one compiled call; its ratio is against the
baseline's own kernel rows, or its ``governor_step`` when it has none). Each figure is the
median over repeats of the mean of many calls; every repeat is printed too. With
``--baseline DIR`` (a git worktree of another commit, e.g. the last numpy one:
``git worktree add /tmp/wt_numpy 26a5d69``) the same cases are timed with that code in a
subprocess of the same run, and the ratio is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def samples_us(fn, calls: int, repeats: int) -> list[float]:
    """``repeats`` means of ``calls`` calls each [us], after a warm-up."""
    for _ in range(50):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        out.append((time.perf_counter() - t0) / calls * 1e6)
    return out


def governor_factory(governor_module):
    """What builds a designed Governor in this checkout, whatever its age: since issue 14
    ``designed_governor`` (in ``governor_constants``, earlier in ``governor``); before,
    ``Governor`` designed itself."""
    try:
        from derg_ros.design.store import designed_governor
        return designed_governor
    except ImportError:
        return getattr(governor_module, 'designed_governor', governor_module.Governor)


def case_world():
    """The issue's world: 4 walls, 5 obstacles (two of them cylinders)."""
    from derg_ros.core.world import World
    return World(np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]]),
                 np.full(4, 5.0),
                 np.array([[1, 1, 1], [2, 2, 2], [-1, -2, 1], [3, -3, 1], [0, 3, 2.0]]),
                 np.full(5, 0.5), np.array([0, 1, 0, 1, 0], dtype=bool))


def case_rows(n: int):
    """The issue's ``n`` agents (seed 0): states x (n, 12), applied v and goals r (n, 4),
    8 neighbours each (``NeighbourSet``, shapes (n, 8, ...))."""
    from derg_ros.core.model import hover_state
    from derg_ros.core.navigation import NeighbourSet
    rng = np.random.default_rng(0)
    x = hover_state(rng.uniform(-2, 2, size=(n, 3)) + [0, 0, 1.0])
    x[:, 6:9] = rng.normal(scale=0.3, size=(n, 3))
    v = np.concatenate([x[:, :3] + 0.05, np.zeros((n, 1))], axis=1)
    r = np.concatenate([rng.uniform(-3, 3, size=(n, 3)), np.zeros((n, 1))], axis=1)
    points = v[:, None, :3] + rng.uniform(-1.5, 1.5, size=(n, 8, 3))
    return x, v, r, NeighbourSet(points, np.ones((n, 8), dtype=bool), np.full((n, 8), 0.01))


def measure(repeats: int, scale: float = 1.0) -> dict[str, list[float]]:
    """Every case of this checkout (whatever its governor's implementation)."""
    from derg_ros.core import governor as governor_module
    from derg_ros.core.control import pre_stabilizing_control
    from derg_ros.core.governor import governor_step
    make = governor_factory(governor_module)
    from derg_ros.config.scenario import load_scenario
    from derg_ros.core.model import rk4_step
    from derg_ros.core.navigation import NeighbourSet

    world = case_world()
    # the node path packs its world once (compiled code); older code takes the World
    from derg_ros.core import world as world_module
    packed = getattr(world_module, 'pack_world',
                     getattr(governor_module, 'pack_world', lambda w: w))(world)
    sc = load_scenario(ROOT / 'config' / 'scenarios' / 'fig13.yaml')
    gov = make(sc.vehicle, sc.gains, sc.erg, agent_constraints=True)
    results = {}
    for n in (1, 9, 100):
        x, v, r, nb = case_rows(n)
        if n == 1:
            x, v, r = x[0], v[0], r[0]
            nb = NeighbourSet(nb.points[0], nb.valid[0], nb.margin[0])
        calls = max(1, int((4000 if n == 1 else 400) * scale))
        if hasattr(governor_module, 'GovernorKernel'):     # the nodes' prepared rows
            from derg_ros.core.navigation import pack_neighbours
            kernel = governor_module.GovernorKernel(gov, packed, agents=n, slots=8)
            kernel.x[:], kernel.v[:], kernel.r[:] = x, v, r
            kernel.neighbours[:] = pack_neighbours(nb, (n,)).reshape(n, 8, -1)
            results[f'kernel rows N={n}'] = samples_us(kernel.step, calls, repeats)
        results[f'governor N={n}'] = samples_us(
            lambda x=x, v=v, r=r, nb=nb: governor_step(x, v, r, packed, gov, neighbours=nb,
                                                       goal_admissible=True),
            calls, repeats)
        results[f'PSC N={n}'] = samples_us(
            lambda x=x, v=v: pre_stabilizing_control(x, v, gov.controller), calls, repeats)
        u = pre_stabilizing_control(x, v, gov.controller).voltages
        results[f'RK4 N={n}'] = samples_us(
            lambda x=x, u=u: rk4_step(x, u, 0.002, sc.vehicle, gov.controller.mixer),
            calls, repeats)
    if hasattr(governor_module, 'GovernorKernel'):
        results['kernel rows (34, 34) N=34'] = samples_us(
            campaign_cell_kernel(gov, governor_module, world_module),
            max(1, int(300 * scale)), repeats)
    return results


def campaign_cell_kernel(gov, governor_module, world_module):
    """``GovernorKernel.step`` of a Table 2 (34, 34) cell: 34 agents in one world of 6 walls
    and 34 cylinders, each hearing the 33 others (about what the campaign's worlds hold)."""
    from derg_ros.core.model import hover_state
    from derg_ros.core.world import World

    rng = np.random.default_rng(1)
    n, n_o, k = 34, 34, 33
    walls = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    world = World(walls, np.full(6, 10.0),
                  np.c_[rng.uniform(-9, 9, (n_o, 2)), np.ones(n_o)], np.full(n_o, 0.3),
                  np.ones(n_o, dtype=bool))
    kernel = governor_module.GovernorKernel(gov, world_module.pack_world(world), agents=n,
                                            slots=k)
    x = hover_state(rng.uniform(-8, 8, (n, 3)) * [1, 1, 0] + [0, 0, 1.0])
    x[:, 6:9] = rng.normal(scale=0.3, size=(n, 3))
    kernel.x[:] = x
    kernel.v[:, :3] = x[:, :3] + 0.05
    kernel.r[:, :3] = rng.uniform(-8, 8, (n, 3)) * [1, 1, 0] + [0, 0, 1.0]
    kernel.neighbours[:, :, :3] = kernel.v[:, None, :3] + rng.uniform(-6, 6, (n, k, 3)) * [1, 1, 0]
    kernel.neighbours[:, :, 3], kernel.neighbours[:, :, 4] = 1.0, 0.01
    return kernel.step


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--baseline', help='checkout of the code to compare with')
    parser.add_argument('--repeats', type=int, default=7)
    parser.add_argument('--json', action='store_true', help='print raw samples as JSON')
    parser.add_argument('--scale', type=float, default=1.0,
                        help='fraction of the calls per repeat (smoke tests)')
    args = parser.parse_args(argv)
    ours = measure(args.repeats, args.scale)
    if args.json:
        print(json.dumps(ours))
        return 0
    base = None
    if args.baseline:
        env = dict(os.environ, PYTHONPATH=str(Path(args.baseline).resolve()))
        proc = subprocess.run([sys.executable, __file__, '--json', '--repeats',
                               str(args.repeats), '--scale', str(args.scale)], env=env,
                              capture_output=True, text=True, cwd=args.baseline, check=True)
        base = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f'{"case (4 walls, 5 obstacles, 8 neighbours)":<44} {"us/call":>9} {"us/agent":>9}'
          + (f' {"baseline":>9} {"ratio":>7}' if base else ''))
    for case, values in ours.items():
        n = int(case.rsplit('=', 1)[1])
        med = statistics.median(values)
        line = f'{case:<44} {med:>9.2f} {med / n:>9.3f}'
        if base and case.startswith('kernel rows') and case not in base:
            b = statistics.median(base[f'governor N={n}'])   # numpy code: no such path
            line += f' {b:>9.1f} {b / med:>7.1f}'
        elif base:
            b = statistics.median(base[case])
            line += f' {b:>9.1f} {b / med:>7.1f}'
        print(line)
        print(f'{"  runs":<44} ' + ' '.join(f'{s:.2f}' for s in values))
        if base:
            print(f'{"  baseline runs":<44} ' + ' '.join(f'{s:.1f}' for s in base[case]))
    print('budget: 2000 us per step (500 Hz); target for the governor N=1: 5 us')
    return 0


if __name__ == '__main__':
    sys.exit(main())
