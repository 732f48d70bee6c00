"""``derg_campaign``: run, resume, report or explain the Table 2 campaign.

``derg_campaign run --sims 500 --out DIR [--jobs N] [--horizon S] [--cells ...]``,
``derg_campaign report --out DIR [--markdown]``,
``derg_campaign explain SETTING:N_o,N_a:SEED --out DIR``"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from derg_ros.campaign.engine import (
    SchedulerLostError,
    WorkerCodeMismatchError,
    campaign_stopped,
    report_failed_batches,
)
from derg_ros.campaign.explain import explain_run, format_explanation
from derg_ros.campaign.options import (
    add_batch_arguments,
    add_selection_arguments,
    add_world_arguments,
    campaign_params,
    check_batch,
    parse_cells,
    parse_settings,
    subcommand_argv,
)
from derg_ros.campaign.paper import (
    ALL_SETTINGS,
    CELLS,
    PEER_SETTINGS,
    SETTINGS,
    CampaignParams,
    params_of_stamp,
)
from derg_ros.campaign.placement import PlacementError
from derg_ros.campaign.report import (
    format_filter_markdown,
    format_filter_table,
    format_table,
    report,
)
from derg_ros.campaign.runner import run_campaign
from derg_ros.campaign.store import load_finished, runs_file


def _explain(parser: argparse.ArgumentParser, text: str, out: Path,
             params: CampaignParams) -> int:
    try:
        setting, cell_text, seed_text = text.split(':')
        (cell,), seed = parse_cells(cell_text), int(seed_text)
    except (ValueError, argparse.ArgumentTypeError):
        parser.error(f'explain: expected SETTING:N_o,N_a:SEED (e.g. 2a:34,34:2), got {text!r}')
    if setting not in ALL_SETTINGS or seed < 0:
        parser.error(f'explain: setting must be one of {",".join(ALL_SETTINGS)} and the seed '
                     f'>= 0, got {text!r}')
    stamp = out / 'params.json'
    if stamp.exists():                    # replay the campaign's run, not a different one
        params = params_of_stamp(params, json.loads(stamp.read_text()))
    try:
        result = explain_run(setting, cell, seed, params)
    except PlacementError as exc:
        print(f'derg_campaign: {exc}', file=sys.stderr)
        return 2
    print(format_explanation(result))
    row = load_finished(runs_file(out, setting, cell)).get(seed)
    if row is not None:
        same = all(row.get(k) == result['verdicts'][k] for k in ('I', 'C', 'D'))
        print(f"the campaign's row for this run: I={row['I']} C={row['C']} D={row['D']} "
              f"({'the same verdicts' if same else 'DIFFERENT verdicts'})")
    path = out / 'explain' / f'{setting}_{cell[0]}_{cell[1]}_{seed}.json'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    print(path)
    return 0


def print_filter_table(table: dict, cells: tuple[tuple[int, int], ...],
                       filters: str | None) -> None:
    """The filters' table (time to goal, saturation) after the paper's, when filters were
    chosen or a peer is in the table."""
    if filters is not None or any(s in PEER_SETTINGS for s in table):
        print(format_filter_table(table, cells))


COMMANDS = ('run', 'report', 'explain')
"""derg_campaign's subcommands; ``run`` is the one a command line without one names."""


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``derg_campaign``: its subcommands, each option with its default
    and help (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='derg_campaign', description=__doc__.splitlines()[0])
    parser.epilog = (
        'Table 2 Monte Carlo campaign, parallel and resumable (batches as tasks on a Dask '
        'cluster: `--scheduler tcp://HOST:8786`, or a local cluster of `--jobs` workers; '
        '`docs/scaling_out.md`); writes `DIR/table2.json` (I, C, C_wall, D, D_moving per '
        'setting and cell) and `DIR/params.json` (the choices, and per start or resume '
        'the git commit, dirty flag, package versions, command line and wall time), '
        "prints the table beside the paper's. A command line without a subcommand is "
        '`run` (`--report` and `--explain SPEC` name the other two).')
    sub = parser.add_subparsers(dest='command', required=True, metavar='{run,report,explain}')
    what = 'setting and cell'
    run = sub.add_parser('run', help='run or resume the campaign',
                         description='Run the campaign, or resume it from what DIR holds.')
    add_world_arguments(run, what=what, cells=CELLS, settings=SETTINGS)
    add_batch_arguments(run)
    report_ = sub.add_parser('report', help='tabulate the runs finished so far',
                             description='Simulate nothing: tabulate the runs finished so '
                                         'far in --out (a running or killed campaign).')
    add_selection_arguments(report_, what=what, cells=CELLS, settings=SETTINGS)
    report_.add_argument('--markdown', action='store_true',
                         help="the filters' table (one row per setting and cell, with time to "
                              'goal and saturation) as Markdown')
    explain = sub.add_parser('explain', help='replay one run and say why it ended as it did',
                             description='Replay one run, recording every step, and say why '
                                         'its stuck agents are stuck and how its unstable '
                                         'ones tumbled (writes DIR/explain/*.json; with the '
                                         "horizon, delay, spacing and delta_o of DIR's "
                                         'campaign when it has one).')
    explain.add_argument('run', metavar='SETTING:N_o,N_a:SEED', help='the run, e.g. 2a:34,34:2')
    add_world_arguments(explain, what=what, cells=CELLS, settings=SETTINGS)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_campaign``."""
    given = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(subcommand_argv(given, COMMANDS))
    settings = parse_settings(parser, args.settings, args.filter)
    if args.command == 'explain':
        return _explain(parser, args.run, Path(args.out), campaign_params(parser, args))
    if args.command == 'report':
        return _report(args, settings)
    check_batch(parser, args)
    params = campaign_params(parser, args, retire=not args.no_retire)
    try:
        result = run_campaign(Path(args.out), args.sims, args.jobs, args.cells, params,
                              chunk=args.chunk, progress=not args.no_progress,
                              settings=settings, seeds=args.seeds,
                              argv=['derg_campaign', *given],
                              scheduler=args.scheduler, dashboard=args.dashboard)
    except (PlacementError, ValueError) as exc:
        print(f'derg_campaign: {exc}', file=sys.stderr)
        return 2
    except (SchedulerLostError, WorkerCodeMismatchError) as exc:
        return campaign_stopped('derg_campaign', exc)
    print(format_table(result['table'], args.cells))
    print_filter_table(result['table'], args.cells, args.filter)
    where = args.scheduler or f'{args.jobs} local workers'
    print(f"wall time {result['wall_time_s']:.1f} s on {where}; {args.out}/table2.json")
    return report_failed_batches('derg_campaign', result['failed_batches'])


def _report(args: argparse.Namespace, settings: tuple[str, ...]) -> int:
    """``derg_campaign report``: the table of the runs finished in --out."""
    if args.sims < 1:
        print('derg_campaign: --sims must be >= 1', file=sys.stderr)
        return 2
    try:
        result = report(Path(args.out), args.sims, args.cells, settings)
    except ValueError as exc:
        print(f'derg_campaign: {exc}', file=sys.stderr)
        return 2
    if args.markdown:
        print(format_filter_markdown(result['table'], args.cells))
        return 0
    print(format_table(result['table'], args.cells))
    print_filter_table(result['table'], args.cells, args.filter)
    print(f"{result['finished_runs']} of {args.sims * len(args.cells) * len(settings)} "
          f"runs finished ({'complete' if result['complete'] else 'in progress'}); "
          f"{args.out}/table2.json")
    return 0
