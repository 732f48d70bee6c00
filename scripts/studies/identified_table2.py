"""Table 2's D-ERG rows on the paper's plant and on the identified Crazyflies, side by
side, from the stores of ``derg_campaign run --sims 100 --cells all --settings 2a
[--plant PLANT [--vehicle identified/CONF.yaml]]`` (results/identified_plants).

    .venv/bin/python scripts/studies/identified_table2.py [--setting 2b] DIR [DIR ...]

One row per cell and store: runs, I, C split into agent pairs, obstacles and walls, D (at
rest short of the goal), D_moving, the mean time to goal of the runs that arrived, and the
largest share of one run's agent-steps with a motor saturated (against the flown plant's
voltage limits), and the range of the motor voltages commanded over every run [V] ('-' for a
store whose rows predate the rows' ``u_min`` / ``u_max``); a last row per store sums every
cell.
"""

from __future__ import annotations

import argparse
import json
import tarfile
from pathlib import Path


def rows_of(store: Path, setting: str = '2a') -> dict[str, list[dict]]:
    """The runs of one setting of a campaign store by cell name (``21_21``): its ``runs/``
    folder, or the ``runs.tar.xz`` that results/ keeps of it."""
    texts, head = {}, f'{setting}_'
    if (store / 'runs').is_dir():
        texts = {path.name: path.read_text()
                 for path in (store / 'runs').glob(f'{head}*.jsonl')}
    elif (store / 'runs.tar.xz').is_file():
        with tarfile.open(store / 'runs.tar.xz') as archive:
            for member in archive.getmembers():
                name = Path(member.name).name
                if member.isfile() and name.startswith(head) and name.endswith('.jsonl'):
                    texts[name] = archive.extractfile(member).read().decode()
    return {name[len(head):-len('.jsonl')]: [json.loads(s) for s in text.splitlines() if s]
            for name, text in sorted(texts.items())}


def line(name: str, cell: str, runs: list[dict]) -> str:
    """One row of the table."""
    count = lambda key: sum(bool(r[key]) for r in runs)             # noqa: E731
    times = [r['time_to_goal'] for r in runs if r.get('time_to_goal') is not None]
    mean = f'{sum(times) / len(times):.2f}' if times else '-'
    return (f"| {name} | {cell} | {len(runs)} | {count('I')} | {count('C')} "
            f"({count('C_pair')}/{count('C_obstacle')}/{count('C_wall')}) | {count('D')} | "
            f"{count('D_moving')} | {mean} | "
            f"{max(r['saturated_share'] for r in runs):.4f} | {voltage_range(runs)} |")


def voltage_range(runs: list[dict]) -> str:
    """'U_lo-U_hi' [V] over the runs, '-' where a run lacks them."""
    if not runs or any('u_min' not in r for r in runs):
        return '-'
    return f"{min(r['u_min'] for r in runs):.3f}-{max(r['u_max'] for r in runs):.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('stores', nargs='+', type=Path)
    parser.add_argument('--setting', default='2a', help="Table 2's setting (default 2a)")
    args = parser.parse_args()
    print('| store | cell | runs | I | C (pairs/obstacles/walls) | D | D_moving | '
          'time to goal [s] | worst saturated share | U range [V] |\n'
          '|---|---|---|---|---|---|---|---|---|---|')
    for store in args.stores:
        cells = rows_of(store, args.setting)
        stamp = json.loads((store / 'params.json').read_text())
        name = f"{stamp.get('plant', 'paper')}, {stamp.get('vehicle', 'crazyflie.yaml')}"
        for cell in sorted(cells, key=lambda c: tuple(int(k) for k in c.split('_'))):
            print(line(name, f"({cell.replace('_', ', ')})", cells[cell]))
        print(line(name, 'all', [r for runs in cells.values() for r in runs]))


if __name__ == '__main__':
    main()
