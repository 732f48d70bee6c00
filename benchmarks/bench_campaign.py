"""Benchmark: batched simulator throughput and the full Table 2 campaign's wall time.

Run: .venv/bin/python benchmarks/bench_campaign.py [--seconds 1.0] [--worlds 25]

For every (N_o, N_a) cell of Table 2 and each setting family (NF-only, D-ERG), one batch of
M worlds is simulated for a short horizon with the same code the campaign runs
(:func:`derg_ros.campaign.run_chunk`). It prints agent-steps per second and extrapolates the
full campaign (4 settings x 7 cells x 500 runs x the campaign horizon) on this machine's
cores, assuming the process pool scales linearly (2 jobs on 2 cores). Each figure is the
median of ``--repeats`` runs; a single-world, single-agent batch is the baseline. The
extrapolation simulates every world to the horizon; ``--retire-cells`` times full-horizon
batches with and without the campaign's retirement of arrived worlds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from derg_ros.campaign import CELLS, SETTINGS, CampaignParams, prepare_chunk, simulate_chunk


def time_chunk(setting: str, cell: tuple[int, int], worlds: int, params: CampaignParams,
               repeats: int) -> tuple[float, float]:
    """Median wall times [s] of preparing (placement) and simulating one batch."""
    prep, sim = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        chunk = prepare_chunk(setting, cell, list(range(worlds)), params)
        t1 = time.perf_counter()
        simulate_chunk(chunk, params.horizon)
        sim.append(time.perf_counter() - t1)
        prep.append(t1 - t0)
    return statistics.median(prep), statistics.median(sim)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=1.0, help='simulated time per batch')
    parser.add_argument('--worlds', type=int, default=25, help='worlds M per batch')
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--sims', type=int, default=500)
    parser.add_argument('--retire-cells', default='',
                        help="also time full-horizon batches with and without retiring "
                             "arrived worlds, e.g. '0,4;16,16'")
    args = parser.parse_args()
    params = CampaignParams(horizon=args.seconds)
    steps = round(args.seconds / 0.002)
    jobs = os.cpu_count() or 1
    for setting in ('1a', '2a'):      # the offline design, once per process
        prepare_chunk(setting, (0, 1), [0], params)
    base = time_chunk('2a', (0, 1), 1, params, args.repeats)[1]
    print(f'baseline M=1 N=1: {steps / base:,.0f} agent-steps/s')
    print(f'{"cell":>7} {"setting":>8} {"M x N":>9} {"agent-steps/s":>14} {"vs base":>8} '
          f'{"place s":>8} {"campaign s":>11}')
    total = 0.0
    full = CampaignParams().horizon
    for cell in CELLS:
        for setting in ('1a', '2a'):
            prep, wall = time_chunk(setting, cell, args.worlds, params, args.repeats)
            rate = steps * args.worlds * cell[1] / wall
            # two settings of each family share this cost (1a~1b, 2a~2b)
            campaign = 2 * (wall * full / args.seconds + prep) / args.worlds * args.sims
            total += campaign
            print(f'{f"{cell[0]},{cell[1]}":>7} {setting:>8} {f"{args.worlds}x{cell[1]}":>9} '
                  f'{rate:>14,.0f} {rate / (steps / base):>8.1f} {prep:>8.2f} '
                  f'{campaign:>11.0f}')
    print(f'full campaign ({len(SETTINGS)} settings x {len(CELLS)} cells x {args.sims} runs x '
          f'{full:g} s): {total:,.0f} s on 1 core, {total / jobs / 60:,.1f} min on {jobs} '
          f'cores (target 15 min), every world simulated to the horizon')
    if args.retire_cells:
        measure_retirement(args.retire_cells, args.worlds, args.repeats)


def measure_retirement(cells: str, worlds: int, repeats: int) -> None:
    """Wall time of one batch at the full horizon with and without retiring arrived worlds
    (the campaign's default), medians; the ratio is what the extrapolation above lacks."""
    params = CampaignParams()
    print(f'{"cell":>7} {"setting":>8} {"M x N":>9} {"to horizon s":>13} {"retiring s":>11} '
          f'{"ratio":>6}')
    for text in cells.split(';'):
        cell = tuple(int(c) for c in text.split(','))
        for setting in ('1a', '2a'):
            chunk = prepare_chunk(setting, cell, list(range(worlds)), params)
            times = {}
            for retire in (False, True):
                samples = []
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    simulate_chunk(chunk, params.horizon, retire=retire)
                    samples.append(time.perf_counter() - t0)
                times[retire] = statistics.median(samples)
            print(f'{text:>7} {setting:>8} {f"{worlds}x{cell[1]}":>9} {times[False]:>13.1f} '
                  f'{times[True]:>11.1f} {times[False] / times[True]:>6.2f}', flush=True)


if __name__ == '__main__':
    main()
