"""Benchmark: the campaign on Dask against the process pool it replaced, side by side.

Run: .venv/bin/python benchmarks/bench_dask.py [--sims 500] [--cells all] [--jobs 2]
     [--repeats 1] [--baseline pool|COMMIT] [--horizon 30] [--per-cell] [--out FILE.json]
     [--resume]

The candidate is this checkout's ``derg_campaign`` on its embedded LocalCluster of
``--jobs`` workers. The baseline, ``--baseline pool`` (the default), is the same
``derg_campaign`` with the engine it had before Dask, a ``concurrent.futures`` process
pool of ``--jobs`` workers (benchmarks/pool_campaign.py): the same kernel, batches and
store, so the ratio is the engine's alone. ``--baseline COMMIT`` runs that commit's
``derg_campaign`` instead (db1a4e4 is the last with the pool), checked out in a git
worktree with this checkout's venv: the engine and every kernel change since. Each repeat
runs both on the same runs (fresh stores), in alternating order, and prints both wall
times; the summary gives the medians and their ratio (Dask / pool). The defaults are the
full Table 2 (14,000 runs each: hours on 2 cores); ``--sims 2 --cells '0,4' --horizon 1``
is the smoke size. The verdicts (I, C, D) of the two are compared run for run; they are
equal on the same code, and may differ from db1a4e4's, whose offline design ran on as
many BLAS threads as the machine has (the last bit of Gamma differs from today's
one-thread design). ``--out`` writes the figures as JSON after every campaign (wall times
so far, then the verdicts and the ratio), with both commits, the command and the package
versions, so a run of hours that is cut off still leaves what it measured.

``--per-cell`` times each cell as a campaign of its own, the two engines side by side on
it (pool first on the first cell, Dask first on the next, and so on); a repeat's time is
the sum over its cells, so each engine's start-up counts once a cell. That pairs every
cell's two timings in the same minutes of this noisy machine, and with ``--resume`` a
measurement longer than one sitting goes on from the last cell it finished (same commits
and arguments, checked).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from derg_ros.campaign.paper import CELLS  # noqa: E402  (this checkout's, not the venv's)
from derg_ros.config.provenance import provenance  # noqa: E402

DASK = ['-m', 'derg_ros.campaign']
"""How derg_campaign starts: this tree's module, on Dask (or a baseline commit's, on its pool)."""
POOL = [str(ROOT / 'benchmarks' / 'pool_campaign.py')]
"""``--baseline pool``: this tree's derg_campaign with a process pool for an engine."""


def campaign(tree: Path, out: Path, args: argparse.Namespace, *, runner: list[str],
             sims: int | None = None, cells: str | None = None,
             horizon: float | None = None) -> float:
    """Wall time [s] of one derg_campaign of the tree ``tree`` into ``out``, started
    as ``python RUNNER ...``."""
    env = dict(os.environ, PYTHONPATH=str(tree), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    cells = cells or args.cells
    cmd = [sys.executable, *runner, '--sims', str(sims or args.sims),
           '--jobs', str(args.jobs), '--horizon', str(horizon or args.horizon), '--out',
           str(out), '--no-progress'] + (['--cells', cells] if cells != 'all' else [])
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f'{tree}: derg_campaign failed:\n{proc.stdout}\n{proc.stderr}')
    return wall


def verdicts(out: Path) -> dict:
    rows = {}
    for path in sorted((out / 'runs').glob('*.jsonl')):
        for line in path.read_text().splitlines():
            row = json.loads(line)
            rows[path.stem, row['seed']] = (row['I'], row['C'], row['D'])
    return rows


def record(path: Path | None, figures: dict) -> None:
    """Write ``figures`` to ``path`` (atomically), if one was asked for."""
    if path is not None:
        tmp = path.with_suffix('.tmp')
        tmp.write_text(json.dumps(figures, indent=1) + '\n')
        tmp.replace(path)


def units(args: argparse.Namespace) -> list[tuple[int, str]]:
    """The (repeat, cells) pairs to time: the whole --cells per repeat, or each cell alone."""
    if not args.per_cell:
        return [(r, args.cells) for r in range(args.repeats)]
    cells = [f'{o},{a}' for o, a in CELLS] if args.cells == 'all' else args.cells.split(';')
    return [(r, c) for r in range(args.repeats) for c in cells]


def resumed(path: Path | None, figures: dict) -> dict:
    """The units already timed in ``path`` by the same code and arguments, else none."""
    if path is None or not path.exists():
        return {}
    old = json.loads(path.read_text())
    same = (old.get('candidate', {}).get('git_commit') == figures['candidate']['git_commit']
            and old.get('baseline_commit') == figures['baseline_commit']
            and {k: v for k, v in old.get('args', {}).items() if k != 'resume'}
            == {k: v for k, v in figures['args'].items() if k != 'resume'})
    if not same:
        raise SystemExit(f'{path}: was written by other code or arguments; '
                         'not resuming into it (move it away or drop --resume)')
    figures['sittings'] = old.get('sittings', []) + figures['sittings']
    return old.get('units', {})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--sims', type=int, default=500)
    parser.add_argument('--cells', default='all')
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 1)
    parser.add_argument('--horizon', type=float, default=30.0)
    parser.add_argument('--repeats', type=int, default=1)
    parser.add_argument('--baseline', default='pool',
                        help="the commit whose process pool is the baseline, or 'pool': "
                             'this checkout on a process pool (benchmarks/pool_campaign.py)')
    parser.add_argument('--per-cell', action='store_true',
                        help='time each cell as a campaign of its own, both engines side by '
                             'side, alternating cell by cell; the totals are the sums')
    parser.add_argument('--out', type=Path, default=None,
                        help='JSON file of the figures, rewritten after every campaign')
    parser.add_argument('--resume', action='store_true',
                        help='with --out: keep the units --out already holds (same commits '
                             'and arguments) and time only the rest')
    args = parser.parse_args()
    if args.resume and args.out is None:
        parser.error('--resume needs --out')
    work = Path(tempfile.mkdtemp(prefix='bench_dask_'))
    base, base_runner = ROOT, POOL
    if args.baseline != 'pool':
        base, base_runner = work / 'baseline', DASK    # DASK's module is the pool there
        subprocess.run(['git', 'worktree', 'add', '--detach', str(base), args.baseline],
                       cwd=ROOT, check=True, capture_output=True)
    engines = {'pool': (base, base_runner), 'dask': (ROOT, DASK)}
    figures: dict = {'candidate': provenance(tree=ROOT),
                     'baseline_commit': provenance(tree=base)['git_commit'],
                     'args': {k: str(v) for k, v in vars(args).items()},
                     'cpus': os.cpu_count()}
    figures['sittings'] = [figures['candidate']['started_utc']]     # one per invocation
    try:
        done = resumed(args.out, figures) if args.resume else {}
        figures['units'] = done
        for name, (tree, runner) in engines.items():            # compile each tree's kernels
            campaign(tree, work / f'warm_{name}', args, runner=runner, sims=1, cells='0,1',
                     horizon=0.1)
        for i, (r, cells) in enumerate(units(args)):
            key = f'{r}:{cells}'
            if key in done:
                print(f'repeat {r + 1} cells {cells}: timed before, kept', flush=True)
                continue
            order = ['pool', 'dask'][::1 if i % 2 == 0 else -1]
            unit: dict = {'first': order[0]}
            for name in order:
                tree, runner = engines[name]
                unit[name] = campaign(tree, work / f'{name}_{i}', args, runner=runner,
                                      cells=cells)
                print(f'repeat {r + 1} cells {cells}: {name:<4} {unit[name]:9.1f} s',
                      flush=True)
            pool, dask = verdicts(work / f'pool_{i}'), verdicts(work / f'dask_{i}')
            unit.update(runs=len(pool), verdicts_equal=sum(pool[k] == dask.get(k) for k in pool))
            figures['units'][key] = unit
            record(args.out, figures)
            for name in ('pool', 'dask'):                       # the verdicts are counted
                shutil.rmtree(work / f'{name}_{i}', ignore_errors=True)
        times = {name: [sum(u[name] for k, u in done.items() if k.startswith(f'{r}:'))
                        for r in range(args.repeats)] for name in ('pool', 'dask')}
        first = [u for k, u in done.items() if k.startswith('0:')]
        runs, same = sum(u['runs'] for u in first), sum(u['verdicts_equal'] for u in first)
        print(f'runs {runs} each; verdicts (I, C, D) equal in {same} of {runs}')
        med = {k: statistics.median(v) for k, v in times.items()}
        print(f"median: pool {med['pool']:.1f} s, dask {med['dask']:.1f} s; "
              f"dask / pool = {med['dask'] / med['pool']:.3f} "
              f"(every run: pool {times['pool']}, dask {times['dask']})")
        figures.update(wall_s=times, runs=runs, verdicts_equal=same, median_s=med,
                       ratio=med['dask'] / med['pool'])
        record(args.out, figures)
    finally:
        if base != ROOT:
            subprocess.run(['git', 'worktree', 'remove', '--force', str(base)], cwd=ROOT,
                           check=False, capture_output=True)
        shutil.rmtree(work, ignore_errors=True)


if __name__ == '__main__':
    main()
