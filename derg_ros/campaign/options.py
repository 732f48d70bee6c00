"""The options derg_campaign and derg_faults share, declared once: which runs
(:func:`add_selection_arguments`), how they are flown (:func:`add_world_arguments`), how they
are computed (:func:`add_batch_arguments`), their checks (:func:`campaign_params`,
:func:`check_batch`), and the reading of a command line of the form before subcommands
(:func:`subcommand_argv`)."""

from __future__ import annotations

import argparse
import os

from derg_ros.campaign.engine import (
    add_cluster_arguments,
)
from derg_ros.campaign.paper import (
    ALL_SETTINGS,
    CELLS,
    PEER_SETTINGS,
    CampaignParams,
    settings_of_filters,
)
from derg_ros.campaign.placement import SPACINGS
from derg_ros.config.files import config_dir
from derg_ros.config.plant import PAPER_PLANT, PLANT_HELP, check_plant_matches, flown_plant
from derg_ros.core.checks import ConfigError
from derg_ros.core.param_parsers import parse_tuning
from derg_ros.core.params import FilterParams


def parse_cells(text: str) -> tuple[tuple[int, int], ...]:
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


def parse_seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(sorted({int(v) for v in text.split(',')}))
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r}: expected seeds like 2,5,12') from None
    if not seeds or seeds[0] < 0:
        raise argparse.ArgumentTypeError(f'{text!r}: seeds must be >= 0')
    return seeds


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


def subcommand_argv(argv: list[str], commands: tuple[str, ...]) -> list[str]:
    """``argv`` with its subcommand first. A command line of the form before subcommands
    (``--report``, ``--explain SPEC``, or neither: ``run``) is read as the subcommand it
    names, so that the command lines the results record still run."""
    argv = list(argv)
    if not argv or argv[0] in commands or argv[0] in ('-h', '--help'):
        return argv
    if '--report' in argv and 'report' in commands:
        argv.remove('--report')
        return ['report', *argv]
    for k, word in enumerate(argv):
        if 'explain' in commands and (word == '--explain' or word.startswith('--explain=')):
            spec = argv[k + 1:k + 2] if word == '--explain' else [word.split('=', 1)[1]]
            rest = argv[:k] + argv[k + 1 + (word == '--explain'):]
            return ['explain', *spec, *rest]
    return ['run', *argv]


def add_world_arguments(parser: argparse.ArgumentParser, *, what: str,
                        cells: tuple[tuple[int, int], ...], settings: tuple[str, ...]) -> None:
    """The options that say which runs a campaign holds and how they are flown, declared
    once for derg_campaign and derg_faults: ``--sims`` (per ``what``), ``--out``, the worlds
    (``--horizon``, ``--cells``, ``--spacing``, ``--delay``, ``--delta-o``, ``--kappa-o``,
    ``--delta-a``) and the filters (``--settings``, ``--filter``, ``--cbf-gain``,
    ``--cbf-lag``). ``cells`` and ``settings`` are the tool's defaults.
    :func:`campaign_params` checks them."""
    add_selection_arguments(parser, what=what, cells=cells, settings=settings)
    parser.add_argument('--horizon', type=float, default=CampaignParams.horizon,
                        help='simulated time per run [s]')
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
    parser.add_argument('--plant', default=PAPER_PLANT, metavar='PLANT',
                        help=f'the vehicles flown, with the design unchanged: {PLANT_HELP}')
    parser.add_argument('--vehicle', default='crazyflie.yaml', metavar='FILE',
                        help="the design's vehicle file in config/ (identified/cf2x_L250.yaml: "
                             'the design model of an identified Crazyflie, made by '
                             'derg_design --identified; it needs that --plant)')
    add_peer_arguments(parser)


def add_selection_arguments(parser: argparse.ArgumentParser, *, what: str,
                            cells: tuple[tuple[int, int], ...],
                            settings: tuple[str, ...]) -> None:
    """Which runs: ``--sims`` per ``what``, ``--out``, ``--cells``, ``--settings`` and
    ``--filter`` (what a report reads and a run writes)."""
    parser.add_argument('--sims', type=int, default=500, help=f'runs per {what}')
    parser.add_argument('--out', required=True, help='output directory (resumable)')
    parser.add_argument('--cells', type=parse_cells, default=cells,
                        help="'all' or 'N_o,N_a;N_o,N_a;...' (default '"
                             + ';'.join(f'{o},{a}' for o, a in cells) + "')")
    parser.add_argument('--settings', default=','.join(settings),
                        help=f'comma-separated subset of {",".join(ALL_SETTINGS)}')
    parser.add_argument('--filter', default=None,
                        help='comma-separated reference filters instead of --settings: '
                             'derg (2a,2b), nf (1a,1b), ' + ', '.join(PEER_SETTINGS)
                             + ' (docs/peers.md)')


def add_batch_arguments(parser: argparse.ArgumentParser) -> None:
    """How a run is computed, declared once for derg_campaign and derg_faults: ``--jobs``,
    ``--chunk``, ``--seeds``, ``--no-retire``, ``--no-progress`` and the cluster
    (``--scheduler``, ``--dashboard``). :func:`check_batch` checks them."""
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 1,
                        help='worker processes of the local Dask cluster (not used with '
                             '--scheduler)')
    parser.add_argument('--chunk', type=int, default=25, help='worlds simulated per batch')
    parser.add_argument('--seeds', type=parse_seeds, default=None,
                        help='comma-separated runs (seeds, each < --sims) to simulate instead '
                             'of all of them')
    parser.add_argument('--no-retire', action='store_true',
                        help='simulate every world to the horizon, even once all its agents '
                             'have arrived (same verdicts, about 2-3x slower)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    add_cluster_arguments(parser)


def check_batch(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """:func:`add_batch_arguments`' options against ``--sims`` (``parser.error`` names the
    option)."""
    if args.sims < 1 or args.jobs < 1 or args.chunk < 1:
        parser.error('--sims, --jobs and --chunk must be >= 1')
    if args.seeds is not None and max(args.seeds) >= args.sims:
        parser.error(f'--seeds: every seed must be < --sims ({args.sims}), got '
                     f'{max(args.seeds)}')


def campaign_params(parser: argparse.ArgumentParser, args: argparse.Namespace, *,
                    retire: bool = True) -> CampaignParams:
    """The :class:`CampaignParams` of :func:`add_world_arguments`' options, each checked
    (``parser.error`` names the option); ``retire``: arrived worlds leave their batch."""
    if args.sims < 1 or not args.horizon > 0:
        parser.error('--sims must be >= 1 and --horizon > 0')
    if not args.delay >= 0.0:
        parser.error('--delay must be >= 0')
    peer = peer_arguments(parser, args)
    try:
        obstacles = parse_tuning({'delta': args.delta_o, 'kappa': args.kappa_o},
                                 '--delta-o/--kappa-o', CampaignParams.obstacles)
        agents = parse_tuning({'delta': args.delta_a}, '--delta-a', CampaignParams.agents)
        check_plant_matches(config_dir() / args.vehicle, flown_plant(args.plant))
    except ConfigError as exc:
        parser.error(str(exc))
    return CampaignParams(horizon=args.horizon, delay=args.delay, retire=retire,
                          spacing=args.spacing, obstacles=obstacles, agents=agents,
                          plant=args.plant, vehicle=args.vehicle, **peer)
