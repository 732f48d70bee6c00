"""Benchmark: microseconds per governor step (Algorithm 1) in CPython + numpy.

Run: .venv/bin/python benchmarks/bench_governor.py
One agent with 4 walls and 5 obstacles (the issue's case), then batches of agents. Each
figure is the median over repeats; the PSC alone is measured in the same run as a baseline.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from derg_ros.control import pre_stabilizing_control
from derg_ros.governor import Governor, governor_step
from derg_ros.model import hover_state, rk4_step
from derg_ros.scenario import load_scenario
from derg_ros.world import World

ROOT = Path(__file__).resolve().parent.parent
WORLD = World(np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]]),
              np.full(4, 5.0),
              np.array([[1, 1, 1], [2, 2, 2], [-1, -2, 1], [3, -3, 1], [0, 3, 2.0]]),
              np.full(5, 0.5), np.array([0, 1, 0, 1, 0], dtype=bool))


def median_us(fn, calls: int, repeats: int = 7) -> float:
    """Median over ``repeats`` of the mean time of ``calls`` calls [us]."""
    for _ in range(50):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(samples)


def main() -> None:
    sc = load_scenario(ROOT / 'config' / 'scenarios' / 'fig10.yaml')
    gov = Governor(sc.vehicle, sc.gains, sc.erg)
    print(f'{"case":<44} {"us/step":>9} {"us/agent":>9} {"vs PSC":>7}')
    for n in (1, 9, 100):
        rng = np.random.default_rng(0)
        x = hover_state(rng.uniform(-2, 2, size=(n, 3)) + [0, 0, 1.0])
        x[:, 6:9] = rng.normal(scale=0.3, size=(n, 3))
        v = np.concatenate([x[:, :3] + 0.05, np.zeros((n, 1))], axis=1)
        r = np.concatenate([rng.uniform(-3, 3, size=(n, 3)), np.zeros((n, 1))], axis=1)
        if n == 1:
            x, v, r = x[0], v[0], r[0]
        calls = 2000 if n == 1 else 500
        psc = median_us(lambda x=x, v=v: pre_stabilizing_control(x, v, gov.controller), calls)
        step = median_us(lambda x=x, v=v, r=r: governor_step(x, v, r, WORLD, gov), calls)
        u = pre_stabilizing_control(x, v, gov.controller).voltages
        rk4 = median_us(lambda x=x, u=u: rk4_step(x, u, 0.002, sc.vehicle,
                                                  gov.controller.mixer), calls)
        print(f'{f"governor step, N={n}, 4 walls, 5 obstacles":<44} {step:>9.1f} '
              f'{step / n:>9.2f} {step / psc:>7.2f}')
        print(f'{f"  PSC alone (baseline), N={n}":<44} {psc:>9.1f} {psc / n:>9.2f} {1.0:>7.2f}')
        print(f'{f"  RK4 physics step, N={n}":<44} {rk4:>9.1f} {rk4 / n:>9.2f} '
              f'{rk4 / psc:>7.2f}')
    print('budget: 2000 us per step (500 Hz)')


if __name__ == '__main__':
    main()
