"""Benchmark: batched simulator throughput and the full Table 2 campaign's wall time.

Run: .venv/bin/python benchmarks/bench_campaign.py [--seconds 1.0] [--worlds 25]
     [--plants paper,drone_models:first_principles:cf2x_L250 [--plant-cells '0,4;34,34']]

For every (N_o, N_a) cell of Table 2 and each setting family (NF-only, D-ERG), one batch of
M worlds is simulated for a short horizon with the same code the campaign runs
(:func:`derg_ros.campaign.run_chunk`). It prints agent-steps per second and extrapolates the
full campaign (4 settings x 7 cells x 500 runs x the campaign horizon) on this machine's
cores, assuming the process pool scales linearly (2 jobs on 2 cores). Each figure is the
median of ``--repeats`` runs; a single-world, single-agent batch is the baseline. The
extrapolation simulates every world to the horizon; ``--retire-cells`` times full-horizon
batches with and without the campaign's retirement of arrived worlds. ``--plants`` times
the same batches flown on each plant instead (``--plant``), repeat by repeat alternated, and
prints every repeat, the medians per agent-step and each plant's ratio to the first.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from dataclasses import replace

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
    parser.add_argument('--plants', default='',
                        help="compare the plants flown (comma-separated --plant names, the "
                             "first the baseline) instead of the campaign's extrapolation")
    parser.add_argument('--plant-cells', default='0,4;21,21;34,34',
                        help="the cells of --plants, e.g. '0,4;34,34'")
    args = parser.parse_args()
    if args.plants:
        compare_plants(args.plants.split(','), args.plant_cells, args.worlds, args.repeats,
                       args.seconds)
        return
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


def compare_plants(plants: list[str], cells: str, worlds: int, repeats: int,
                   seconds: float) -> None:
    """Per agent-step cost of the same D-ERG batches (setting 2a) flown on each plant, the
    repeats alternated plant by plant; every repeat, the medians and the ratios to the
    first plant."""
    steps = round(seconds / 0.002)
    print(f'{"cell":>7} {"plant":>40} {"us/agent-step":>14} {"ratio":>6}  repeats [us]')
    for text in cells.split(';'):
        cell = tuple(int(c) for c in text.split(','))
        chunks = {p: prepare_chunk('2a', cell, list(range(worlds)),
                                   replace(CampaignParams(horizon=seconds), plant=p))
                  for p in plants}
        for p in plants:                                  # compiled before the clock
            simulate_chunk(chunks[p], seconds, retire=False)
        samples: dict[str, list[float]] = {p: [] for p in plants}
        for _ in range(repeats):
            for p in plants:
                t0 = time.perf_counter()
                simulate_chunk(chunks[p], seconds, retire=False)
                samples[p].append((time.perf_counter() - t0) / (steps * worlds * cell[1]) * 1e6)
        base = statistics.median(samples[plants[0]])
        for p in plants:
            med = statistics.median(samples[p])
            print(f'{text:>7} {p:>40} {med:>14.3f} {med / base:>6.2f}  '
                  + ' '.join(f'{v:.3f}' for v in samples[p]), flush=True)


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
