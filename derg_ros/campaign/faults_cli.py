"""``derg_faults``: run, resume or report the fault campaign.

``derg_faults run --sims 500 --out DIR [--jobs N] [--cells '21,21;28,28'] [--settings 2a,1a]
[--faults mass,wind_0.2,...] [--harden margin|METRES]``,
``derg_faults report --out DIR [--markdown [--versus DIR]]``"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from derg_ros.campaign.engine import (
    SchedulerLostError,
    WorkerCodeMismatchError,
    campaign_stopped,
    report_failed_batches,
)
from derg_ros.campaign.fault_runs import (
    FAULT_CELLS,
    FAULT_SETTINGS,
    HARDENING,
    parse_harden,
    run_faults,
    tabulate_faults,
)
from derg_ros.campaign.fault_tables import (
    format_fault_markdown,
    format_fault_table,
    format_versus_markdown,
)
from derg_ros.campaign.options import (
    add_batch_arguments,
    add_selection_arguments,
    add_world_arguments,
    campaign_params,
    check_batch,
    parse_settings,
    subcommand_argv,
)
from derg_ros.campaign.placement import PlacementError
from derg_ros.sim.faults import FAULT_LEVELS, Fault, all_faults


def parse_faults(text: str) -> list[Fault]:
    """'all'; 'issue' (every level within the issue's ranges, :data:`ISSUE_RANGE`) or
    'beyond' (the levels above them); or comma-separated classes (every level) and labels
    (one level, e.g. ``wind_0.2``). In the order of :data:`FAULT_LEVELS`."""
    faults = all_faults()
    if text == 'all':
        return faults
    if text in ('issue', 'beyond'):
        return [f for f in faults if f.in_issue_range == (text == 'issue')]
    wanted = [w.strip() for w in text.split(',') if w.strip()]
    labels = {f.label for f in faults}
    unknown = [w for w in wanted if w not in FAULT_LEVELS and w not in labels]
    if not wanted or unknown:
        raise argparse.ArgumentTypeError(
            f'{", ".join(unknown) or text!r}: not a fault class or label; classes are '
            f'{", ".join(FAULT_LEVELS)}, labels like '
            f'{", ".join(f.label for f in faults[1:4])}')
    return [f for f in faults if f.kind in wanted or f.label in wanted]


def _harden(text: str) -> str:
    """``--harden``: :func:`~derg_ros.campaign.fault_runs.parse_harden`, refused as argparse
    refuses a bad value (exit 2, one line)."""
    try:
        return parse_harden(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix('--harden: ')) from None


COMMANDS = ('run', 'report')
"""derg_faults' subcommands; ``run`` is the one a command line without one names."""


def add_faults_argument(parser: argparse.ArgumentParser) -> None:
    """``--faults``: which classes and levels (default ``all``)."""
    parser.add_argument('--faults', type=parse_faults, default='all',
                        help="'all', 'issue' (the issue's levels), 'beyond' (ours above "
                             "them), or comma-separated classes and class_level labels")


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``derg_faults``: its subcommands, each option with its default
    and help (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='derg_faults', description=__doc__.splitlines()[0])
    parser.epilog = (
        "The fault campaign (`docs/faults.md`): Table 2's worlds and verdicts under each "
        'fault class and level of `derg_ros.sim.faults` (`issue`: the levels within the '
        "issue's ranges; `beyond`: ours above them; model error, odometry noise, bias and "
        'freeze, a stopped governor, wind gusts, radio loss, delay and jitter, '
        'adversarial goal streams); parallel and resumable, writes `DIR/faults.json` (per '
        'setting, fault and cell: runs, C and its agent/obstacle/wall parts, I, D, '
        'D_moving, smallest distances, saturated share, median time to goal; the '
        'robustness margin per class) and `DIR/params.json`. A command line without a '
        'subcommand is `run` (`--report` names the other).')
    sub = parser.add_subparsers(dest='command', required=True, metavar='{run,report}')
    what = 'setting, fault and cell'
    run = sub.add_parser('run', help='run or resume the fault campaign',
                         description='Run the fault campaign, or resume it from what DIR '
                                     'holds.')
    add_world_arguments(run, what=what, cells=FAULT_CELLS, settings=FAULT_SETTINGS)
    add_batch_arguments(run)
    add_faults_argument(run)
    run.add_argument('--harden', type=_harden, default='none',
                     metavar='{none,margin,METRES}',
                     help='; '.join(f'{k}: {v}' for k, v in HARDENING.items()))
    report = sub.add_parser('report', help='tabulate the runs finished so far',
                            description='Simulate nothing: tabulate the runs finished so far '
                                        'in --out (a running or killed campaign).')
    add_selection_arguments(report, what=what, cells=FAULT_CELLS, settings=FAULT_SETTINGS)
    add_faults_argument(report)
    report.add_argument('--markdown', action='store_true',
                        help='the table and the margins as Markdown')
    report.add_argument('--versus', default=None, metavar='DIR',
                        help='with --markdown: the runs of --out beside those of DIR (the '
                             'plain table of the same seeds), as plain -> --out')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_faults``."""
    given = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(subcommand_argv(given, COMMANDS))
    settings = parse_settings(parser, args.settings, args.filter)
    out = Path(args.out)
    if args.command == 'report':
        return _report(parser, args, settings, out)
    check_batch(parser, args)
    params = campaign_params(parser, args, retire=not args.no_retire)
    try:
        result = run_faults(out, args.sims, args.jobs, args.cells, settings, args.faults,
                            params, harden=args.harden, chunk=args.chunk, seeds=args.seeds,
                            progress=not args.no_progress, argv=['derg_faults', *given],
                            scheduler=args.scheduler, dashboard=args.dashboard)
    except (PlacementError, ValueError) as exc:
        print(f'derg_faults: {exc}', file=sys.stderr)
        return 2
    except (SchedulerLostError, WorkerCodeMismatchError) as exc:
        return campaign_stopped('derg_faults', exc)
    print(format_fault_table(result, args.cells))
    wall = result['sessions'][-1]['wall_time_s']
    where = args.scheduler or f'{args.jobs} local workers'
    print(f'wall time {wall:.1f} s on {where}; {out}/faults.json')
    return report_failed_batches('derg_faults', result['failed_batches'])


def _report(parser: argparse.ArgumentParser, args: argparse.Namespace,
            settings: tuple[str, ...], out: Path) -> int:
    """``derg_faults report``: the table (or its markdown, or the comparison) of the runs
    finished in --out."""
    if args.versus and not args.markdown:
        parser.error('--versus goes with --markdown')
    if not (out / 'params.json').exists():
        print(f'derg_faults: {out} holds no fault campaign (no params.json)', file=sys.stderr)
        return 2
    result = tabulate_faults(out, args.sims, args.cells, settings, args.faults)
    if args.versus:
        if not (Path(args.versus) / 'params.json').exists():
            print(f'derg_faults: --versus {args.versus} holds no fault campaign (no '
                  'params.json)', file=sys.stderr)
            return 2
        plain = tabulate_faults(Path(args.versus), args.sims, args.cells, settings,
                                args.faults)
        print(format_versus_markdown(plain, result, args.cells))
        return 0
    print((format_fault_markdown if args.markdown else format_fault_table)(result, args.cells))
    return 0


if __name__ == '__main__':
    sys.exit(main())
