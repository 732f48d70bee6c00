"""The smallest ``derg_faults --harden`` margin that gives no collision on an identified
Crazyflie flown with its own design, found by bisection (results/identified_plants/harden).

    .venv/bin/python scripts/studies/identified_harden.py --conf cf2x_L250 --out DIR \
        [--sims 500] [--block 100] [--cells '21,21;28,28'] [--upper 0.02] \
        [--resolution 0.0025] [--jobs 2]

Each margin X tried is one ``derg_faults run`` store, ``DIR/margin_X``: setting 2a, no
fault, ``--plant drone_models:first_principles:CONF --vehicle identified/CONF.yaml
--harden X``, the cells asked for. It is run ``--block`` seeds at a time (the store
resumes) and stops at the first block with a collision: a margin fails on its first
collision, and passes with none in ``--sims`` runs of every cell. X = 0 is tried first;
if it fails, ``--upper`` is doubled until a margin passes, then the interval is halved
until it is narrower than ``--resolution``. This assumes that C falls as the margin grows,
which nothing proves (a larger margin changes every trajectory): the table lists every
margin tried, so a reader sees whether the runs agree with it.

Prints the table (Markdown) and writes ``DIR/bisection.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

PLANT = 'drone_models:first_principles:{conf}'
VEHICLE = 'identified/{conf}.yaml'


def margin_name(margin: float) -> str:
    """The store's folder name of a margin [m]: ``margin_0.0125``."""
    return f'margin_{margin:g}'


def cell_counts(store: Path) -> dict[str, dict]:
    """Runs, C (with its agent, obstacle and wall parts), D and the smallest obstacle
    clearance per cell, from the store's ``faults.json``."""
    table = json.loads((store / 'faults.json').read_text())['table']['2a']['none']['cells']
    return {cell: {k: entry[k] for k in (
        'runs', 'C', 'C_pair', 'C_obstacle', 'C_wall', 'D', 'min_obstacle_clearance',
        'median_time_to_goal')} for cell, entry in table.items()}


def try_margin(margin: float, *, conf: str, out: Path, sims: int, block: int, cells: str,
               jobs: int) -> dict:
    """Run the margin's store a block at a time until a collision or ``sims`` runs a cell;
    the counts and whether it passed."""
    store = out / margin_name(margin)
    done = 0
    while done < sims:
        done = min(sims, done + block)
        command = [str(Path(sys.executable).parent / 'derg_faults'), 'run', '--sims',
                   str(done), '--jobs', str(jobs), '--cells', cells, '--settings', '2a',
                   '--faults', 'none', '--plant', PLANT.format(conf=conf), '--vehicle',
                   VEHICLE.format(conf=conf), '--harden', repr(margin), '--out', str(store),
                   '--no-progress']
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL, env=os.environ)
        counts = cell_counts(store)
        collided = sum(c['C'] for c in counts.values())
        print(f'# margin {margin:g} m: {done} runs a cell, C {collided}', file=sys.stderr,
              flush=True)
        if collided:
            return {'margin': margin, 'passed': False, 'runs_a_cell': done, 'cells': counts}
    return {'margin': margin, 'passed': True, 'runs_a_cell': done, 'cells': counts}


def bisect(*, conf: str, out: Path, sims: int, block: int, cells: str, jobs: int,
           upper: float, resolution: float) -> dict:
    """The bisection of the module's docstring; every margin tried, in order."""
    tried = []

    def run(margin: float) -> bool:
        tried.append(try_margin(margin, conf=conf, out=out, sims=sims, block=block,
                                cells=cells, jobs=jobs))
        return tried[-1]['passed']

    if run(0.0):
        return {'smallest': 0.0, 'tried': tried}
    low, high = 0.0, upper
    while not run(high):
        low, high = high, 2.0 * high
        if high > 1.0:
            return {'smallest': None, 'tried': tried}
    while high - low > resolution:
        middle = 0.5 * (low + high)
        if run(middle):
            high = middle
        else:
            low = middle
    return {'smallest': high, 'tried': tried}


def markdown(conf: str, result: dict) -> str:
    """The table of every margin tried."""
    lines = [f'### {conf}, its own design (identified/{conf}.yaml), setting 2a', '',
             '| margin [m] | runs a cell | cell | C (pairs/obstacles/walls) | D | '
             'min obstacle clearance [m] | median time to goal [s] | verdict |',
             '|---|---|---|---|---|---|---|---|']
    for entry in result['tried']:
        for cell, c in entry['cells'].items():
            clearance = c['min_obstacle_clearance']
            median = c['median_time_to_goal']
            lines.append(
                f"| {entry['margin']:g} | {c['runs']} | ({cell.replace(',', ', ')}) | "
                f"{c['C']} ({c['C_pair']}/{c['C_obstacle']}/{c['C_wall']}) | {c['D']} | "
                f"{'-' if clearance is None else f'{clearance:.4f}'} | "
                f"{'-' if median is None else f'{median:.2f}'} | "
                f"{'pass' if entry['passed'] else 'fail'} |")
    smallest = result['smallest']
    lines += ['', 'Smallest margin: ' + ('none found up to 1 m' if smallest is None else
                                         f'{smallest:g} m')]
    return '\n'.join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--conf', required=True, help='a cf2x configuration of drone_models')
    parser.add_argument('--out', required=True, type=Path)
    parser.add_argument('--sims', type=int, default=500)
    parser.add_argument('--block', type=int, default=100)
    parser.add_argument('--cells', default='21,21;28,28')
    parser.add_argument('--jobs', type=int, default=2)
    parser.add_argument('--upper', type=float, default=0.02,
                        help='[m] the first margin tried above 0')
    parser.add_argument('--resolution', type=float, default=0.0025, help='[m]')
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    result = bisect(conf=args.conf, out=args.out, sims=args.sims, block=args.block,
                    cells=args.cells, jobs=args.jobs, upper=args.upper,
                    resolution=args.resolution)
    (args.out / 'bisection.json').write_text(json.dumps(
        {'conf': args.conf, 'sims': args.sims, 'cells': args.cells, **result}, indent=2))
    print(markdown(args.conf, result))


if __name__ == '__main__':
    main()
