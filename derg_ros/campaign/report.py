"""Table 2 from the store: counts per setting and cell, the table laid out beside the paper's,
and ``table2.json``."""

from __future__ import annotations

import json
from pathlib import Path

from derg_ros.campaign.paper import CELLS, PAPER_TABLE2, SETTING_LABELS, SETTINGS
from derg_ros.campaign.store import load_finished, runs_file
from derg_ros.core.verdicts import CRITERIA

COUNTS = ('I', 'C', 'C_wall', 'D', 'D_moving')
"""The verdicts counted per cell (``runner.run_verdicts``); the paper reports I, C, D."""


def tabulate(out: Path, sims: int, cells: tuple[tuple[int, int], ...],
             settings: tuple[str, ...] = SETTINGS) -> dict:
    """table2.json content from the finished runs."""
    table = {}
    for setting in settings:
        table[setting] = {}
        for cell in cells:
            rows = [r for s, r in load_finished(runs_file(out, setting, cell)).items()
                    if s < sims]
            table[setting][f'{cell[0]},{cell[1]}'] = {
                'N_o': cell[0], 'N_a': cell[1], 'runs': len(rows),
                **{key: sum(bool(r.get(key)) for r in rows) for key in COUNTS},
                'projection_holds': sum(r.get('projection_holds', 0) for r in rows),
                **arrival_and_saturation(rows)}
    return table


def arrival_and_saturation(rows: list[dict]) -> dict:
    """The mean time to goal [s] of the runs whose agents all arrived (None without one),
    how many did, and the worst share of agent-steps with a saturated motor (the peers'
    table, issue 18)."""
    times = [r['time_to_goal'] for r in rows if r.get('time_to_goal') is not None]
    shares = [r['saturated_share'] for r in rows if 'saturated_share' in r]
    return {'arrived': len(times),
            'time_to_goal_mean': sum(times) / len(times) if times else None,
            'saturated_share_max': max(shares) if shares else None}


def filter_rows(table: dict, cells: tuple[tuple[int, int], ...]) -> list[tuple]:
    """One row per setting (filter) and cell, in the table's order: the setting's label,
    the cell 'N_o,N_a', runs, I, C, C_wall, D, D_moving, the mean time to goal [s] of the
    runs that arrived (or '-'), how many arrived, and the worst saturated share (or '-')."""
    rows = []
    for setting, t in table.items():
        for o, a in cells:
            e = t[f'{o},{a}']
            mean, worst = e.get('time_to_goal_mean'), e.get('saturated_share_max')
            rows.append((f'{setting}) {SETTING_LABELS[setting]}', f'{o},{a}', e['runs'],
                         e['I'], e['C'], e['C_wall'], e['D'], e['D_moving'],
                         '-' if mean is None else f'{mean:.2f}', e.get('arrived', 0),
                         '-' if worst is None else f'{worst:.4f}'))
    return rows


def format_filter_table(table: dict, cells: tuple[tuple[int, int], ...]) -> str:
    """:func:`filter_rows` as aligned text."""
    lines = [f'{"setting":<34}{"N_o,N_a":>8}{"runs":>6}{"I":>5}{"C":>5}{"C_wall":>7}'
             f'{"D":>5}{"D_mov":>6}{"t_goal [s]":>11}{"arrived":>8}{"sat max":>9}']
    widths = (8, 6, 5, 5, 7, 5, 6, 11, 8, 9)
    for label, *cols in filter_rows(table, cells):
        lines.append(f'{label:<34}' + ''.join(f'{c:>{w}}' for c, w in zip(cols, widths)))
    return '\n'.join(lines)


def format_filter_markdown(table: dict, cells: tuple[tuple[int, int], ...]) -> str:
    """:func:`filter_rows` as a Markdown table (for ``docs/peers.md``), C with its wall part
    in parentheses."""
    lines = ['| setting | cell | runs | I | C (wall) | D | D_moving | mean time to goal [s] '
             '| arrived | worst saturated share |', '|' + '---|' * 10]
    for label, cell, runs, i, c, wall, d, moving, mean, arrived, worst in filter_rows(
            table, cells):
        lines.append(f'| {label} | ({cell.replace(",", ", ")}) | {runs} | {i} | {c} ({wall}) '
                     f'| {d} | {moving} | {mean} | {arrived} | {worst} |')
    return '\n'.join(lines)


LABEL_WIDTH = 33
"""Characters before the first cell column: the setting's label (23) and ' #' key (10)."""


def format_table(table: dict, cells: tuple[tuple[int, int], ...]) -> str:
    """The table laid out like the paper's, ours / paper's in each entry ('-' where the
    paper has no such count). The runs behind each count are one row when every setting
    has the same, else one row per setting."""
    runs = {setting: [t[f'{o},{a}']['runs'] for o, a in cells] for setting, t in table.items()}
    lines = [f'{"N_o,N_a":<{LABEL_WIDTH}}' + ''.join(f'{f"{o},{a}":>11}' for o, a in cells)]
    if len({tuple(r) for r in runs.values()}) == 1:
        lines.append(f'{"runs":<{LABEL_WIDTH}}' + ''.join(
            f'{n:>11}' for n in next(iter(runs.values()))))
    else:
        lines += [f'{f"runs {setting}":<{LABEL_WIDTH}}' + ''.join(f'{n:>11}' for n in counts)
                  for setting, counts in runs.items()]
    for setting in table:
        for key in COUNTS:
            cols = []
            for o, a in cells:
                ours = table[setting][f'{o},{a}'][key]
                j = CELLS.index((o, a)) if (o, a) in CELLS else None
                paper = PAPER_TABLE2.get(setting, {})
                paper = '-' if j is None or key not in paper else paper[key][j]
                cols.append(f'{f"{ours}/{paper}":>11}')
            label = f'{setting}) {SETTING_LABELS[setting]}' if key == 'I' else ''
            lines.append(f'{f"{label:<23} #{key}":<{LABEL_WIDTH}}' + ''.join(cols))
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
