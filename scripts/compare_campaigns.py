"""Pair two derg_campaign result folders run by run (same setting, cell and seed) and print
a markdown table of their verdicts and minima: before → after.

Run: .venv/bin/python scripts/compare_campaigns.py results/table2 results/table2_certified
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def load_runs(folder: Path) -> dict[tuple[str, str], dict[int, dict]]:
    """{(setting, 'N_o,N_a'): {seed: row}} of a campaign's ``runs/*.jsonl``."""
    out: dict[tuple[str, str], dict[int, dict]] = {}
    for path in sorted((folder / 'runs').glob('*.jsonl')):
        setting, n_o, n_a = path.stem.split('_')
        rows = {}
        for line in path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                rows[int(row['seed'])] = row
        out[(setting, f'{n_o},{n_a}')] = rows
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('before', type=Path)
    parser.add_argument('after', type=Path)
    args = parser.parse_args(argv)
    before, after = load_runs(args.before), load_runs(args.after)
    print('| setting, cell | paired runs | I | C | D | verdict changed | smallest pair [m] | '
          'smallest obstacle clearance [m] |')
    print('|---|---|---|---|---|---|---|---|')
    totals = {'runs': 0, 'I': [0, 0], 'C': [0, 0], 'D': [0, 0], 'changed': 0}

    def cell_order(key: tuple[str, str]) -> tuple[str, int]:
        return key[0], -int(key[1].split(',')[1])

    for key in sorted(after, key=cell_order):
        if key not in before:
            continue
        seeds = sorted(set(before[key]) & set(after[key]))
        if not seeds:
            continue
        b = [before[key][s] for s in seeds]
        a = [after[key][s] for s in seeds]
        counts = {v: (sum(r[v] for r in b), sum(r[v] for r in a)) for v in ('I', 'C', 'D')}
        changed = sum(any(x[v] != y[v] for v in ('I', 'C', 'D')) for x, y in zip(b, a))
        pair = (min(r['min_pair_distance'] for r in b), min(r['min_pair_distance'] for r in a))
        clear = (min(r['min_obstacle_clearance'] for r in b),
                 min(r['min_obstacle_clearance'] for r in a))
        print(f'| {key[0]}, ({key[1].replace(",", ", ")}) | {len(seeds)} | '
              + ' | '.join(f'{counts[v][0]} → {counts[v][1]}' for v in ('I', 'C', 'D'))
              + f' | {changed} | {pair[0]:.3f} → {pair[1]:.3f} | '
                f'{clear[0]:.4f} → {clear[1]:.4f} |')
        totals['runs'] += len(seeds)
        totals['changed'] += changed
        for v in ('I', 'C', 'D'):
            totals[v][0] += counts[v][0]
            totals[v][1] += counts[v][1]
    print(f'| all | {totals["runs"]} | '
          + ' | '.join(f'{totals[v][0]} → {totals[v][1]}' for v in ('I', 'C', 'D'))
          + f' | {totals["changed"]} | | |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
