"""Benchmark: the fault table's cost per class and level, and the whole table's wall time.

Run: .venv/bin/python benchmarks/bench_faults.py [--worlds 25] [--horizon 30] [--repeats 1]
[--profile]

For each setting (2a, 1a), cell ((21, 21), (28, 28)) and fault of
:func:`derg_ros.sim.faults.all_faults`, one batch of ``--worlds`` worlds is flown with the code
``derg_faults`` runs (:func:`derg_ros.campaign.fault_runs.run_fault_chunk`), one process. It
prints the wall time of each batch (the median of ``--repeats``), the seconds a run, and
the whole table's wall time at ``--sims`` runs a class, level and cell on ``--jobs``
processes, assuming the pool scales linearly (as ``bench_campaign.py`` measured for 2
jobs on 2 cores). ``derg_faults`` itself records the measured wall time of a real table in
``faults.json``.

It also prints the agent-steps flown and their rate, the cost the kernels set. With
``--profile`` the batches run under cProfile and the functions that took the most time are
printed: where a run's seconds go.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time
from dataclasses import replace

from derg_ros.campaign.fault_runs import FAULT_CELLS, FAULT_SETTINGS, run_fault_chunk
from derg_ros.campaign.faults_cli import parse_faults
from derg_ros.campaign.paper import CampaignParams

TARGET_MINUTES = 30.0
"""The issue's target for the whole table on this machine."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--worlds', type=int, default=25, help='worlds per timed batch')
    parser.add_argument('--horizon', type=float, default=CampaignParams.horizon)
    parser.add_argument('--repeats', type=int, default=1)
    parser.add_argument('--sims', type=int, default=500)
    parser.add_argument('--jobs', type=int, default=2)
    parser.add_argument('--faults', type=parse_faults, default=parse_faults('all'))
    parser.add_argument('--cells', default='21,21;28,28')
    parser.add_argument('--profile', action='store_true',
                        help='run under cProfile and print where the time goes')
    args = parser.parse_args()
    cells = tuple(tuple(int(v) for v in c.split(',')) for c in args.cells.split(';'))
    params = replace(CampaignParams(), horizon=args.horizon)
    seeds = list(range(args.worlds))
    for setting in FAULT_SETTINGS:        # compile, and design each governor once
        run_fault_chunk(setting, args.faults[0], (5, 5), [0], replace(params, horizon=0.1))
    total, steps, seconds = 0.0, 0, 0.0
    profiler = cProfile.Profile() if args.profile else None
    for setting in FAULT_SETTINGS:
        for cell in cells:
            for fault in args.faults:
                times = []
                for _ in range(args.repeats):
                    if profiler is not None:
                        profiler.enable()
                    t0 = time.perf_counter()
                    rows = run_fault_chunk(setting, fault, cell, seeds, params)
                    times.append(time.perf_counter() - t0)
                    if profiler is not None:
                        profiler.disable()
                    steps += sum(row['agent_steps'] for row in rows)
                    seconds += times[-1]
                per_run = statistics.median(times) / args.worlds
                total += per_run * args.sims
                print(f'{setting} {cell[0]},{cell[1]} {fault.label:<24} '
                      f'{statistics.median(times):7.2f} s for {args.worlds} runs '
                      f'({per_run:.3f} s a run; every run: '
                      f'{", ".join(f"{t:.2f}" for t in times)} s)', flush=True)
    print(f'agent-steps flown: {steps:,} in {seconds:.1f} s, '
          f'{steps / max(seconds, 1e-9):,.0f} a second '
          f'({1e6 * seconds / max(steps, 1):.2f} us an agent-step, everything included)')
    if profiler is not None:
        pstats.Stats(profiler).sort_stats('tottime').print_stats(15)
    minutes = total / args.jobs / 60.0
    print(f'whole table: {len(FAULT_SETTINGS)} settings x {len(cells)} cells x '
          f'{len(args.faults)} faults x {args.sims} runs, {args.horizon:g} s horizon: '
          f'{minutes:.1f} min on {args.jobs} jobs (extrapolated; target '
          f'{TARGET_MINUTES:g} min: {"met" if minutes <= TARGET_MINUTES else "missed"}); '
          f'default cells {FAULT_CELLS}')


if __name__ == '__main__':
    main()
