"""``derg_campaign``: run, resume, report or explain the Table 2 campaign.

``derg_campaign --sims 500 --out DIR [--jobs N] [--horizon S] [--cells ...] [--report [--markdown]]
[--explain SETTING:N_o,N_a:SEED]``"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from derg_ros.campaign.engine import (
    SchedulerLostError,
    WorkerCodeMismatchError,
    add_cluster_arguments,
    campaign_stopped,
    report_failed_batches,
)
from derg_ros.campaign.explain import explain_run, format_explanation
from derg_ros.campaign.paper import (
    ALL_SETTINGS,
    CELLS,
    PEER_SETTINGS,
    SETTINGS,
    CampaignParams,
    params_of_stamp,
    settings_of_filters,
)
from derg_ros.campaign.placement import SPACINGS, PlacementError
from derg_ros.campaign.report import (
    format_filter_markdown,
    format_filter_table,
    format_table,
    report,
)
from derg_ros.campaign.runner import run_campaign
from derg_ros.campaign.store import load_finished, runs_file
from derg_ros.core.checks import ConfigError
from derg_ros.core.param_parsers import parse_tuning
from derg_ros.core.params import FilterParams


def _parse_cells(text: str) -> tuple[tuple[int, int], ...]:
    if text == 'all':
        return CELLS
    cells = []
    for part in text.split(';'):
        try:
            o, a = (int(v) for v in part.split(','))
        except ValueError:
            raise argparse.ArgumentTypeError(f'cell {part!r}: expected N_o,N_a') from None
        if o < 0 or a < 1:
            raise argparse.ArgumentTypeError(f'cell {part!r}: need N_o >= 0 and N_a >= 1')
        cells.append((o, a))
    return tuple(cells)


def _parse_seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(sorted({int(v) for v in text.split(',')}))
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r}: expected seeds like 2,5,12') from None
    if not seeds or seeds[0] < 0:
        raise argparse.ArgumentTypeError(f'{text!r}: seeds must be >= 0')
    return seeds


def _explain(parser: argparse.ArgumentParser, text: str, out: Path,
             params: CampaignParams) -> int:
    try:
        setting, cell_text, seed_text = text.split(':')
        (cell,), seed = _parse_cells(cell_text), int(seed_text)
    except (ValueError, argparse.ArgumentTypeError):
        parser.error(f'--explain: expected SETTING:N_o,N_a:SEED (e.g. 2a:34,34:2), got {text!r}')
    if setting not in ALL_SETTINGS or seed < 0:
        parser.error(f'--explain: setting must be one of {",".join(ALL_SETTINGS)} and the seed '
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


def add_peer_arguments(parser: argparse.ArgumentParser) -> None:
    """``--cbf-gain`` and ``--cbf-lag``, the peers' constants a campaign may change (both
    stamped into DIR/params.json when not the default)."""
    parser.add_argument('--cbf-gain', type=float, default=FilterParams.cbf_gain,
                        help='gamma [1/s] of the CBF-QP peers cbf_si and cbf_di (default '
                             f'{FilterParams.cbf_gain:g}; stamped into DIR/params.json)')
    parser.add_argument('--cbf-lag', default=str(FilterParams.cbf_lag),
                        help="tau [s], cbf_di's reaction time in its braking barriers, or "
                             "'attitude': the attitude loop's slowest time constant "
                             '(default 0: the barrier of Wang et al.; stamped into '
                             'DIR/params.json)')


def peer_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace
                   ) -> dict[str, float]:
    """The checked ``cbf_gain`` and ``cbf_lag`` of :func:`add_peer_arguments` (``attitude``
    resolved for the Crazyflie: :func:`~derg_ros.core.governor_constants.attitude_lag`)."""
    if not args.cbf_gain > 0.0:
        parser.error('--cbf-gain must be > 0')
    if args.cbf_lag == 'attitude':
        from derg_ros.config.files import config_dir
        from derg_ros.config.vehicle import load_vehicle_config
        from derg_ros.core.governor_constants import attitude_lag
        lag = attitude_lag(*load_vehicle_config(config_dir() / 'crazyflie.yaml'))
    else:
        try:
            lag = float(args.cbf_lag)
        except ValueError:
            lag = float('nan')
        if not lag >= 0.0 or lag == float('inf'):
            parser.error(f"--cbf-lag: expected seconds >= 0 or 'attitude', got "
                         f'{args.cbf_lag!r}')
    return {'cbf_gain': args.cbf_gain, 'cbf_lag': lag}


def parse_settings(parser: argparse.ArgumentParser, settings: str,
                   filters: str | None) -> tuple[str, ...]:
    """The settings of ``--filter`` when given, else of ``--settings`` (a parser error
    names what is wrong)."""
    if filters is not None:
        try:
            return settings_of_filters(filters)
        except ValueError as exc:
            parser.error(str(exc))
    chosen = tuple(s.strip() for s in settings.split(','))
    if not chosen or any(s not in ALL_SETTINGS for s in chosen):
        parser.error(f'--settings: expected a subset of {",".join(ALL_SETTINGS)}, '
                     f'got {settings!r}')
    return chosen


def print_filter_table(table: dict, cells: tuple[tuple[int, int], ...],
                       filters: str | None) -> None:
    """The filters' table (time to goal, saturation) after the paper's, when filters were
    chosen or a peer is in the table."""
    if filters is not None or any(s in PEER_SETTINGS for s in table):
        print(format_filter_table(table, cells))


def add_run_arguments(parser: argparse.ArgumentParser, *, what: str,
                      cells: tuple[tuple[int, int], ...], settings: tuple[str, ...],
                      markdown: str) -> None:
    """The options derg_campaign and derg_faults share, declared once: the runs (``--sims``
    per ``what``, ``--out``, ``--jobs``, ``--chunk``, ``--seeds``, ``--no-retire``,
    ``--no-progress``), the worlds (``--horizon``, ``--cells``, ``--spacing``, ``--delay``,
    ``--delta-o``, ``--kappa-o``, ``--delta-a``), the filters (``--settings``, ``--filter``,
    ``--cbf-gain``, ``--cbf-lag``), the cluster (``--scheduler``, ``--dashboard``) and the
    report (``--report``, ``--markdown``: ``markdown`` says what it prints). ``cells`` and
    ``settings`` are the tool's defaults. :func:`campaign_params` checks them."""
    parser.add_argument('--sims', type=int, default=500, help=f'runs per {what}')
    parser.add_argument('--out', required=True, help='output directory (resumable)')
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 1,
                        help='worker processes of the local Dask cluster (not used with '
                             '--scheduler)')
    parser.add_argument('--chunk', type=int, default=25, help='worlds simulated per batch')
    parser.add_argument('--seeds', type=_parse_seeds, default=None,
                        help='comma-separated runs (seeds, each < --sims) to simulate instead '
                             'of all of them')
    parser.add_argument('--no-retire', action='store_true',
                        help='simulate every world to the horizon, even once all its agents '
                             'have arrived (same verdicts, about 2-3x slower)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--horizon', type=float, default=CampaignParams.horizon,
                        help='simulated time per run [s]')
    parser.add_argument('--cells', type=_parse_cells, default=cells,
                        help="'all' or 'N_o,N_a;N_o,N_a;...' (default '"
                             + ';'.join(f'{o},{a}' for o, a in cells) + "')")
    parser.add_argument('--spacing', choices=tuple(SPACINGS), default='margins',
                        help='agent-agent spacing at the start and the goal: ' + '; '.join(
                            f'{k}: {v}' for k, v in SPACINGS.items()))
    parser.add_argument('--delay', type=float, default=0.0,
                        help='radio delay of the shared p^v [s] (100 Hz delivery)')
    parser.add_argument('--delta-o', type=float, default=CampaignParams.obstacles.delta,
                        help='static safety margin delta_o of the obstacles [m], in (0, zeta_o)')
    parser.add_argument('--kappa-o', type=float, default=CampaignParams.obstacles.kappa,
                        help='gain kappa_o of the obstacle DSM (61) (section 8.5: 20)')
    parser.add_argument('--delta-a', type=float, default=CampaignParams.agents.delta,
                        help='static safety margin delta_a of the agent constraint (37) [m], '
                             'in (0, zeta_a) (the paper gives none for Table 2)')
    parser.add_argument('--settings', default=','.join(settings),
                        help=f'comma-separated subset of {",".join(ALL_SETTINGS)}')
    parser.add_argument('--filter', default=None,
                        help='comma-separated reference filters instead of --settings: '
                             'derg (2a,2b), nf (1a,1b), ' + ', '.join(PEER_SETTINGS)
                             + ' (docs/peers.md)')
    add_peer_arguments(parser)
    add_cluster_arguments(parser)
    parser.add_argument('--report', action='store_true',
                        help='simulate nothing: tabulate the runs finished so far in --out '
                             '(a running or killed campaign)')
    parser.add_argument('--markdown', action='store_true', help=f'with --report: {markdown}')


def campaign_params(parser: argparse.ArgumentParser, args: argparse.Namespace
                    ) -> CampaignParams:
    """The :class:`CampaignParams` of :func:`add_run_arguments`' options, each checked
    (``parser.error`` names the option)."""
    if args.markdown and not args.report:
        parser.error('--markdown goes with --report')
    if args.sims < 1 or args.jobs < 1 or args.chunk < 1 or not args.horizon > 0:
        parser.error('--sims, --jobs and --chunk must be >= 1 and --horizon > 0')
    if not args.delay >= 0.0:
        parser.error('--delay must be >= 0')
    if args.seeds is not None and max(args.seeds) >= args.sims:
        parser.error(f'--seeds: every seed must be < --sims ({args.sims}), got '
                     f'{max(args.seeds)}')
    peer = peer_arguments(parser, args)
    try:
        obstacles = parse_tuning({'delta': args.delta_o, 'kappa': args.kappa_o},
                                 '--delta-o/--kappa-o', CampaignParams.obstacles)
        agents = parse_tuning({'delta': args.delta_a}, '--delta-a', CampaignParams.agents)
    except ConfigError as exc:
        parser.error(str(exc))
    return CampaignParams(horizon=args.horizon, delay=args.delay, retire=not args.no_retire,
                          spacing=args.spacing, obstacles=obstacles, agents=agents, **peer)


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``derg_campaign``: every option with its default and help
    (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='derg_campaign', description=__doc__.splitlines()[0])
    add_run_arguments(parser, what='setting and cell', cells=CELLS, settings=SETTINGS,
                      markdown="the filters' table (one row per setting and cell, with time "
                               'to goal and saturation) as Markdown')
    parser.add_argument('--explain', metavar='SETTING:N_o,N_a:SEED',
                        help='replay one run, recording every step, and say why its stuck '
                             'agents are stuck (writes DIR/explain/*.json; with the '
                             "horizon, delay, spacing and delta_o of DIR's campaign when it "
                             'has one)')
    parser.epilog = (
        'Table 2 Monte Carlo campaign, parallel and resumable (batches as tasks on a Dask '
        'cluster: `--scheduler tcp://HOST:8786`, or a local cluster of `--jobs` workers; '
        '`docs/scaling_out.md`); writes `DIR/table2.json` (I, C, C_wall, D, D_moving per '
        'setting and cell) and `DIR/params.json` (the choices, and per start or resume '
        'the git commit, dirty flag, package versions, command line and wall time), '
        "prints the table beside the paper's. With `--explain SETTING:N_o,N_a:SEED` it "
        'replays one campaign run and says why its stuck agents are stuck and how its '
        'unstable ones tumbled.')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_campaign``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    params = campaign_params(parser, args)
    settings = parse_settings(parser, args.settings, args.filter)
    if args.explain:
        return _explain(parser, args.explain, Path(args.out), params)
    if args.report:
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
    try:
        result = run_campaign(Path(args.out), args.sims, args.jobs, args.cells, params,
                              chunk=args.chunk, progress=not args.no_progress,
                              settings=settings, seeds=args.seeds,
                              argv=['derg_campaign', *(sys.argv[1:] if argv is None else argv)],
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
