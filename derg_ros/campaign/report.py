"""Table 2 from the store: counts per setting and cell, the table laid out beside the paper's,
and ``table2.json``."""

from __future__ import annotations

import json
from pathlib import Path

from derg_ros.campaign.paper import CELLS, PAPER_TABLE2, SETTING_LABELS, SETTINGS
from derg_ros.campaign.store import load_finished, runs_file
from derg_ros.verdicts import (
    AT_REST_SPEED,
    CRITERIA,
)


def tabulate(out: Path, sims: int, cells: tuple[tuple[int, int], ...],
             settings: tuple[str, ...] = SETTINGS) -> dict:
    """table2.json content from the finished runs."""
    table = {}
    for setting in settings:
        table[setting] = {}
        for cell in cells:
            rows = [r for s, r in load_finished(runs_file(out, setting, cell)).items()
                    if s < sims]
            # rows written before max_stuck_speed was recorded say nothing about rest
            known = [r for r in rows if r['D'] and 'max_stuck_speed' in r]
            table[setting][f'{cell[0]},{cell[1]}'] = {
                'N_o': cell[0], 'N_a': cell[1], 'runs': len(rows),
                'I': sum(r['I'] for r in rows), 'C': sum(r['C'] for r in rows),
                'D': sum(r['D'] for r in rows), 'D_speed_known': len(known),
                'D_at_rest': sum(r['max_stuck_speed'] < AT_REST_SPEED for r in known)}
    return table


def deadlock_summary(table: dict) -> str:
    """How many deadlocks are static (stuck agents at rest at the horizon), per setting, over
    the deadlocked runs whose stuck agents' speeds were recorded."""
    parts = []
    for setting, cells in table.items():
        known = sum(e['D_speed_known'] for e in cells.values())
        rest = sum(e['D_at_rest'] for e in cells.values())
        parts.append(f'{setting} {rest} of {known}')
    return (f'deadlocks at rest (stuck agents slower than {AT_REST_SPEED:g} m/s at the '
            f'horizon), of the deadlocked runs with recorded speeds: {", ".join(parts)}')


def format_table(table: dict, cells: tuple[tuple[int, int], ...]) -> str:
    """The table laid out like the paper's, ours / paper's in each entry. The runs behind
    each count are one row when every setting has the same, else one row per setting."""
    head = '                           ' + ''.join(f'{f"{o},{a}":>11}' for o, a in cells)
    runs = {setting: [t[f'{o},{a}']['runs'] for o, a in cells] for setting, t in table.items()}
    lines = ['N_o,N_a' + head[7:]]
    if len({tuple(r) for r in runs.values()}) == 1:
        lines.append('runs                       ' + ''.join(
            f'{n:>11}' for n in next(iter(runs.values()))))
    else:
        lines += [f'{f"runs {setting}":<27}' + ''.join(f'{n:>11}' for n in counts)
                  for setting, counts in runs.items()]
    for setting in table:
        for key in ('I', 'C', 'D'):
            cols = []
            for o, a in cells:
                ours = table[setting][f'{o},{a}'][key]
                j = CELLS.index((o, a)) if (o, a) in CELLS else None
                paper = '-' if j is None else PAPER_TABLE2[setting][key][j]
                cols.append(f'{f"{ours}/{paper}":>11}')
            label = f'{setting}) {SETTING_LABELS[setting]}' if key == 'I' else ''
            lines.append(f'{label:<22} #{key}  ' + ''.join(cols))
    return '\n'.join(lines) + '\n(each entry: ours/paper; paper with 500 runs a cell)'


def report(out: Path, sims: int, cells: tuple[tuple[int, int], ...],
           settings: tuple[str, ...] = SETTINGS) -> dict:
    """table2.json of the runs finished so far in ``out``, simulating nothing (where a
    running or killed campaign stands); ``complete`` says whether every run is there."""
    stamp = out / 'params.json'
    if not stamp.exists():
        raise ValueError(f'{out} holds no campaign (no params.json)')
    return write_table2(out, sims, cells, settings, {
        **json.loads(stamp.read_text()), 'wall_time_s': None, 'jobs': None})


def write_table2(out: Path, sims: int, cells: tuple[tuple[int, int], ...],
                  settings: tuple[str, ...], run: dict) -> dict:
    """Tabulate the finished runs, write ``out/table2.json`` with ``run`` (the
    :func:`campaign_stamp`, wall time, jobs) and return it."""
    table = tabulate(out, sims, cells, settings)
    finished = sum(e['runs'] for t in table.values() for e in t.values())
    result = {'sims': sims, **run, 'table': table, 'finished_runs': finished,
              'complete': finished == sims * len(cells) * len(settings),
              'criteria': CRITERIA, 'paper': PAPER_TABLE2}
    (out / 'table2.json').write_text(json.dumps(result, indent=2))
    return result
