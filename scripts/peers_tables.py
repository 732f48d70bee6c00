"""Print the Markdown tables of docs/peers.md ("Table 2 at 500 runs a cell" and "The γ sweep
on Table 2") from the committed ``table2.json`` files under ``results/peers``.

Run: .venv/bin/python scripts/peers_tables.py [--results results/peers]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

from derg_ros.campaign.paper import CELLS as TABLE2_CELLS

CELLS = tuple(f'{o},{a}' for o, a in TABLE2_CELLS)
"""Table 2's cells (N_o, N_a) (``derg_ros.campaign.paper.CELLS``), as table2.json keys
them."""

TABLE2_ROWS = (
    ('D-ERG (2a)', 'table2_derg_nf', '2a'),
    ('NF-only (1a)', 'table2_derg_nf', '1a'),
    ('cbf_si, γ = 5', 'table2_full', 'cbf_si'),
    ('bvc', 'table2_full', 'bvc'),
    ('cbf_di, γ = 5', 'table2_full', 'cbf_di'),
    ('cbf_di, τ = 0.181 s, γ = 1', 'table2_lag_gamma1', 'cbf_di'),
)
"""(label, folder under results/peers, setting) of each row of the 500-run tables."""

GAMMAS = ('0.5', '1', '2', '5')
"""The γ [1/s] of results/peers/gamma_sweep/gamma_G."""


def _cell_label(cell: str) -> str:
    return f'({cell.replace(",", ", ")})'


def _share(value: float | None) -> str:
    return '-' if value is None else ('0' if value == 0 else f'{value:.4f}')


def _time(value: float | None) -> str:
    return '-' if value is None else f'{value:.2f}'


def table2_tables(*, results: Path) -> str:
    """The four per-cell tables (C, D / D_moving, time to goal, saturation), one row per
    filter of :data:`TABLE2_ROWS`."""
    rows = [(label, json.loads((results / folder / 'table2.json').read_text())['table'][s])
            for label, folder, s in TABLE2_ROWS]
    head = ('| filter | ' + ' | '.join(map(_cell_label, CELLS)) + ' |\n|'
            + '---|' * (len(CELLS) + 1))
    columns: list[tuple[str, Callable[[dict], str]]] = [
        ('C (at a wall), of 500 runs a cell',
         lambda e: f"{e['C']} ({e['C_wall']})" if e['C'] else '0'),
        ('D / D_moving (I where it is not 0)',
         lambda e: f"{e['D']} / {e['D_moving']}" + (f" (I {e['I']})" if e['I'] else '')),
        ('Mean time to goal [s] of the runs whose agents all arrived (how many)',
         lambda e: f"{_time(e['time_to_goal_mean'])} ({e['arrived']})"),
        ("Worst share of an agent's steps with a motor saturated",
         lambda e: _share(e['saturated_share_max'])),
    ]
    out = []
    for title, entry in columns:
        out += [f'**{title}**', '', head]
        out += [f'| {label} | ' + ' | '.join(entry(t[c]) for c in CELLS) + ' |'
                for label, t in rows]
        out.append('')
    return '\n'.join(out)


def gamma_sweep_tables(*, results: Path) -> str:
    """One table per filter of the γ sweep: per γ, C over the 7 cells and per cell, the
    stuck runs, the arrived runs, the time to goal at (21, 21) and (34, 34) and the worst
    saturated share."""
    out = []
    for setting, label in (('cbf_di', 'cbf_di, τ = 0.181 s'), ('cbf_si', 'cbf_si')):
        out += [f'**{label}**', '',
                '| γ [1/s] | C (wall), 175 runs | C per cell | D / D_moving | arrived '
                '| mean time to goal at (21, 21) / (34, 34) [s] | worst saturated share |',
                '|' + '---|' * 7]
        for gamma in GAMMAS:
            t = json.loads((results / 'gamma_sweep' / f'gamma_{gamma}' / 'table2.json'
                            ).read_text())['table'][setting]

            def total(key: str, t: dict = t) -> int:
                return sum(t[c][key] for c in CELLS)

            worst = max(t[c]['saturated_share_max'] for c in CELLS)
            out.append(
                f"| {gamma} | {total('C')} ({total('C_wall')}) | "
                f"{' '.join(str(t[c]['C']) for c in CELLS)} | "
                f"{total('D')} / {total('D_moving')} | {total('arrived')} | "
                f"{_time(t['21,21']['time_to_goal_mean'])} / "
                f"{_time(t['34,34']['time_to_goal_mean'])} | {_share(worst)} |")
        out.append('')
    return '\n'.join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--results', type=Path, default=Path('results/peers'),
                        help='the folder holding table2_*/ and gamma_sweep/')
    args = parser.parse_args(argv)
    print(table2_tables(results=args.results))
    print(gamma_sweep_tables(results=args.results))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
