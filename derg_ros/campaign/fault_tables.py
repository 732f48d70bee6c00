"""The fault campaign's tables: the plain-text table derg_faults prints, the markdown of
results/faults*/ and the comparison of a plain and a hardened campaign, from the tabulated
counts of :func:`~derg_ros.campaign.fault_runs.tabulate_faults`."""

from __future__ import annotations

from derg_ros.campaign.paper import SETTING_LABELS


def _num(value: float | None, fmt: str) -> str:
    return '-' if value is None else format(value, fmt)


def _margin_text(level, runs: int) -> str:
    if level is not None:
        return str(level)
    return 'not run' if runs == 0 else f'none in {runs} runs a level'


def format_fault_table(result: dict, cells) -> str:
    """The fault table as text: one line per setting, class and level, each cell's
    runs, C (pair/obstacle/wall), I, D, D_moving, smallest distances, saturation and time
    to goal."""
    lines = []
    head = ('fault', 'runs', 'C', 'C_a/o/w', 'I', 'D', 'D_mov', 'min pair', 'min obst',
            'sat %', 't_goal')
    for setting, faults in result['table'].items():
        for cell in cells:
            key = f'{cell[0]},{cell[1]}'
            lines.append(f'{setting}) {SETTING_LABELS[setting]}, (N_o, N_a) = ({key})')
            lines.append(f'{head[0]:<26}' + ''.join(f'{h:>10}' for h in head[1:]))
            for label, entry in faults.items():
                e = entry['cells'][key]

                share = e['saturated_share']
                cols = (e['runs'], e['C'], f"{e['C_pair']}/{e['C_obstacle']}/{e['C_wall']}",
                        e['I'], e['D'], e['D_moving'], _num(e['min_pair_distance'], '.3f'),
                        _num(e['min_obstacle_clearance'], '.3f'),
                        _num(None if share is None else 100 * share, '.3f'),
                        _num(e['median_time_to_goal'], '.1f'))
                lines.append(f'{label:<26}' + ''.join(f'{c:>10}' for c in cols))
            margin = {kind: m[key] for kind, m in result['robustness_margin'][setting].items()}
            runs = {kind: m[key] for kind, m in
                    result['robustness_margin_runs'][setting].items()}
            base = result['no_fault_collisions'][setting].get(key, 0)
            if base:
                lines.append(f'robustness margin: none to speak of, C = {base} with no '
                             'fault (compare each level with the no-fault row)')
            else:
                lines.append('robustness margin (first level with C > 0): ' + ', '.join(
                    f'{kind} {_margin_text(v, runs[kind])}' for kind, v in margin.items()
                    if kind != 'none'))
            lines.append('')
    return '\n'.join(lines)


def _margin_markdown(result: dict, setting: str, kind: str, key: str) -> str:
    base = result['no_fault_collisions'][setting].get(key, 0)
    if base:
        return f'none to speak of (C = {base} with no fault)'
    level = result['robustness_margin'][setting][kind][key]
    runs = result['robustness_margin_runs'][setting][kind][key]
    if level is None:
        return _margin_text(level, runs)
    entry = next(e for e in result['table'][setting].values()
                 if e['kind'] == kind and e['level'] == level)['cells'][key]
    return f"{level} ({entry['C']} of {entry['runs']})"


def format_fault_markdown(result: dict, cells) -> str:
    """The fault table as Markdown (for ``docs/faults.md``): per setting, one row per
    class and level with each cell's runs, C (pair/obstacle/wall), D (D_moving), smallest
    obstacle clearance [m] and median time to goal [s]; then the robustness margins, one
    row per class and one column per setting and cell."""
    keys = [f'{c[0]},{c[1]}' for c in cells]
    head = ['fault'] + [f'{h} ({k})' for k in keys for h in (
        'runs', 'C (a/o/w)', 'D (moving)', 'min obst [m]', 't_goal [s]')]
    out = []
    for setting, faults in result['table'].items():
        out += [f'**{setting}) {SETTING_LABELS[setting]}**', '',
                '| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
        for label, entry in faults.items():
            cols = [label]
            for key in keys:
                e = entry['cells'][key]
                cols += [str(e['runs']),
                         f"{e['C']} ({e['C_pair']}/{e['C_obstacle']}/{e['C_wall']})",
                         f"{e['D']} ({e['D_moving']})",
                         _num(e['min_obstacle_clearance'], '.3f'),
                         _num(e['median_time_to_goal'], '.1f')]
            out.append('| ' + ' | '.join(cols) + ' |')
        out.append('')
    columns = [(s, k) for s in result['table'] for k in keys]
    out += ['**Robustness margin** (the first level with C > 0, and its C)', '',
            '| class | ' + ' | '.join(f'{s} ({k})' for s, k in columns) + ' |',
            '|' + '---|' * (len(columns) + 1)]
    kinds = dict.fromkeys(k for m in result['robustness_margin'].values() for k in m)
    for kind in kinds:
        if kind == 'none':
            continue
        out.append(f'| {kind} | ' + ' | '.join(
            _margin_markdown(result, s, kind, k) for s, k in columns) + ' |')
    return '\n'.join(out)


def format_versus_markdown(plain: dict, hardened: dict, cells) -> str:
    """Two tabulations of the same seeds side by side as Markdown (for ``docs/faults.md``):
    per setting, one row per class and level with its runs and, per cell, C, D, the
    smallest obstacle clearance [m] and the median time to goal [s], each as
    ``plain → hardened``. A level only one of them ran is left out."""
    keys = [f'{c[0]},{c[1]}' for c in cells]
    head = ['fault', 'runs'] + [f'{h} plain → hardened ({k})' for k in keys for h in (
        'C', 'D', 'min obst [m]', 't_goal [s]')]
    out = []
    for setting, faults in hardened['table'].items():
        out += [f'**{setting}) {SETTING_LABELS[setting]}**', '',
                '| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
        for label, entry in faults.items():
            before = plain['table'].get(setting, {}).get(label)
            if before is None:
                continue
            runs = {min(e['cells'][k]['runs'] for k in keys) for e in (before, entry)}
            cols = [label, '/'.join(str(r) for r in sorted(runs))]
            for key in keys:
                a, b = before['cells'][key], entry['cells'][key]
                cols += [f"{a['C']} → {b['C']}", f"{a['D']} → {b['D']}",
                         f"{_num(a['min_obstacle_clearance'], '.3f')} → "
                         f"{_num(b['min_obstacle_clearance'], '.3f')}",
                         f"{_num(a['median_time_to_goal'], '.1f')} → "
                         f"{_num(b['median_time_to_goal'], '.1f')}"]
            out.append('| ' + ' | '.join(cols) + ' |')
        out.append('')
    return '\n'.join(out).rstrip('\n')
