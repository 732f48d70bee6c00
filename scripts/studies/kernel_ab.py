"""One checkout's compiled governor rows and closed-loop step, timed, for an interleaved
A/B of two checkouts (the code before a structural change and after it).

Run, alternating the two checkouts several times:
  PYTHONPATH=CHECKOUT .venv/bin/python scripts/studies/kernel_ab.py CHECKOUT [--pin CPU]

Prints one JSON line: ``N9`` and ``cell34`` (µs a ``GovernorKernel.step`` of 9 agents with 4
walls, 5 obstacles and 8 neighbours, and of a Table 2 (34, 34) cell: the cases of
benchmarks/bench_governor.py), ``m25_0_1`` and ``m25_13_13`` (µs a simulator step of 25
worlds at cells (0, 1) and (13, 13), setting 2a: what benchmarks/bench_campaign.py times),
each the best of 5 repeats. The checkout's own ``benchmarks/bench_governor.py`` builds the
cases, so both sides time the same worlds.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def best_us(f, calls: int, repeats: int = 5) -> float:
    """The best of ``repeats`` means of ``calls`` calls of ``f`` [µs] (after one call)."""
    f()
    best = float('inf')
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            f()
        best = min(best, (time.perf_counter() - t) / calls * 1e6)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('checkout', type=Path)
    parser.add_argument('--pin', type=int, default=None, help='run on this CPU only')
    args = parser.parse_args()
    if args.pin is not None:
        os.sched_setaffinity(0, {args.pin})
    root = args.checkout.resolve()
    sys.path[:0] = [str(root), str(root / 'benchmarks')]
    import bench_governor as bg

    from derg_ros.campaign import CampaignParams, prepare_chunk, simulate_chunk
    from derg_ros.config.scenario import load_scenario
    from derg_ros.core import governor as gm
    from derg_ros.core import world as wm
    from derg_ros.core.navigation import pack_neighbours
    from derg_ros.design.store import designed_governor

    sc = load_scenario(root / 'config/scenarios/fig13.yaml')
    gov = designed_governor(sc.vehicle, sc.gains, sc.erg, agent_constraints=True)
    x, v, r, nb = bg.case_rows(9)
    rows = gm.GovernorKernel(gov, wm.pack_world(bg.case_world()), agents=9, slots=8)
    rows.x[:], rows.v[:], rows.r[:] = x, v, r
    rows.neighbours[:] = pack_neighbours(nb, (9,)).reshape(9, 8, -1)
    out = {'N9': best_us(rows.step, 2000),
           'cell34': best_us(bg.campaign_cell_kernel(gov, gm, wm), 500)}
    params = CampaignParams(horizon=0.5)
    for cell in ((0, 1), (13, 13)):
        chunk = prepare_chunk('2a', cell, list(range(25)), params)
        out[f'm25_{cell[0]}_{cell[1]}'] = best_us(lambda c=chunk: simulate_chunk(c, 0.5), 1,
                                                 3) / 250
    print(json.dumps({k: round(val, 2) for k, val in out.items()}))


if __name__ == '__main__':
    main()
