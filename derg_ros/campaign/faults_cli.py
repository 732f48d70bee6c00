"""``derg_faults``: run, resume or report the fault campaign.

``derg_faults --sims 500 --out DIR [--jobs N] [--cells '21,21;28,28'] [--settings 2a,1a]
[--faults mass,wind_0.2,...] [--harden margin] [--report [--markdown [--versus DIR]]]``"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from derg_ros.campaign.cli import (
    _parse_cells,
    add_peer_arguments,
    parse_settings,
    peer_arguments,
)
from derg_ros.campaign.engine import (
    SchedulerLostError,
    WorkerCodeMismatchError,
    add_cluster_arguments,
    campaign_stopped,
    report_failed_batches,
)
from derg_ros.campaign.fault_runs import (
    FAULT_CELLS,
    FAULT_SETTINGS,
    HARDENING,
    format_fault_markdown,
    format_fault_table,
    format_versus_markdown,
    run_faults,
    tabulate_faults,
)
from derg_ros.campaign.paper import ALL_SETTINGS, CampaignParams
from derg_ros.campaign.placement import SPACINGS, PlacementError
from derg_ros.core.checks import ConfigError
from derg_ros.core.params import parse_tuning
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


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``derg_faults``: every option with its default and help
    (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='derg_faults', description=__doc__.splitlines()[0])
    parser.add_argument('--sims', type=int, default=500, help='runs per setting, fault and cell')
    parser.add_argument('--out', required=True, help='output directory (resumable)')
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 1,
                        help='worker processes of the local Dask cluster (not used with '
                             '--scheduler)')
    parser.add_argument('--cells', type=_parse_cells, default=FAULT_CELLS,
                        help="'N_o,N_a;N_o,N_a;...' (default '21,21;28,28')")
    parser.add_argument('--settings', default=','.join(FAULT_SETTINGS),
                        help='comma-separated Table 2 settings (default 2a,1a), of '
                             + ','.join(ALL_SETTINGS))
    parser.add_argument('--filter', default=None,
                        help='comma-separated reference filters instead of --settings '
                             '(as derg_campaign --filter)')
    parser.add_argument('--faults', type=parse_faults, default=all_faults(),
                        help="'all', 'issue' (the issue's levels), 'beyond' (ours above "
                             "them), or comma-separated classes and class_level labels")
    parser.add_argument('--harden', choices=tuple(HARDENING), default='none',
                        help='; '.join(f'{k}: {v}' for k, v in HARDENING.items()))
    parser.add_argument('--horizon', type=float, default=CampaignParams.horizon,
                        help='simulated time per run [s]')
    parser.add_argument('--chunk', type=int, default=25, help='worlds simulated per batch')
    parser.add_argument('--spacing', choices=tuple(SPACINGS), default='margins')
    add_peer_arguments(parser)
    parser.add_argument('--delta-o', type=float, default=CampaignParams.obstacles.delta,
                        help='static safety margin delta_o of the obstacles [m]')
    add_cluster_arguments(parser)
    parser.add_argument('--no-progress', action='store_true')
    parser.add_argument('--report', action='store_true',
                        help='simulate nothing: tabulate the runs finished so far in --out')
    parser.add_argument('--markdown', action='store_true',
                        help='with --report: the table and the margins as Markdown')
    parser.add_argument('--versus', default=None, metavar='DIR',
                        help='with --report --markdown: the runs of --out beside those of '
                             'DIR (the plain table of the same seeds), as plain -> --out')
    parser.epilog = (
        "The fault campaign (`docs/faults.md`): Table 2's worlds and verdicts under each "
        'fault class and level of `derg_ros.sim.faults` (`issue`: the levels within the '
        "issue's ranges; `beyond`: ours above them; model error, odometry noise, bias and "
        'freeze, a stopped governor, wind gusts, radio loss, delay and jitter, '
        'adversarial goal streams); parallel and resumable, writes `DIR/faults.json` (per '
        'setting, fault and cell: runs, C and its agent/obstacle/wall parts, I, D, '
        'D_moving, smallest distances, saturated share, median time to goal; the '
        'robustness margin per class) and `DIR/params.json`.')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_faults``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.markdown and not args.report:
        parser.error('--markdown goes with --report')
    if args.versus and not args.markdown:
        parser.error('--versus goes with --report --markdown')
    if args.sims < 1 or args.jobs < 1 or args.chunk < 1 or not args.horizon > 0:
        parser.error('--sims, --jobs and --chunk must be >= 1 and --horizon > 0')
    settings = parse_settings(parser, args.settings, args.filter)
    try:
        obstacles = parse_tuning({'delta': args.delta_o}, '--delta-o', CampaignParams.obstacles)
    except ConfigError as exc:
        parser.error(str(exc))
    params = CampaignParams(horizon=args.horizon, spacing=args.spacing, obstacles=obstacles,
                            **peer_arguments(parser, args))
    out = Path(args.out)
    if args.report:
        if not (out / 'params.json').exists():
            print(f'derg_faults: {out} holds no fault campaign (no params.json)',
                  file=sys.stderr)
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
        print((format_fault_markdown if args.markdown else format_fault_table)(
            result, args.cells))
        return 0
    try:
        result = run_faults(out, args.sims, args.jobs, args.cells, settings, args.faults,
                            params, harden=args.harden, chunk=args.chunk,
                            progress=not args.no_progress,
                            argv=['derg_faults', *(sys.argv[1:] if argv is None else argv)],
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


if __name__ == '__main__':
    sys.exit(main())
