"""``derg_sim SCENARIO --out DIR [--dsm ...] [--no-yaw-erg] [--no-governor]``: one scenario
through the offline simulator, its outputs written by :mod:`derg_ros.sim.outputs`."""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from derg_ros.config.files import resolve_config
from derg_ros.config.overrides import add_scenario_overrides, with_overrides
from derg_ros.config.plant import (
    PAPER_PLANT,
    PLANT_HELP,
    IdentifiedPlant,
    check_plant_matches,
    parse_plant,
)
from derg_ros.config.scenario import Scenario, load_scenario
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.core.checks import ConfigError
from derg_ros.core.governor_constants import certificate_warning
from derg_ros.core.params import CERTIFICATES, DSM_STRATEGIES
from derg_ros.sim.outputs import write_outputs
from derg_ros.sim.simulator import simulate


def run(scenario: Scenario, out: Path, *, plots: bool = True,
        plant: IdentifiedPlant | None = None) -> dict:
    """Simulate ``scenario`` and write summary.json, trajectory.csv and figures to ``out``;
    ``plant``: the vehicles flown (None: the paper's model)."""
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with tqdm(total=round(scenario.duration / scenario.erg.dt), unit='step', desc='derg_sim',
              disable=not sys.stderr.isatty(), leave=False) as bar:
        result = simulate(scenario, progress=lambda done, _total: bar.update(done - bar.n),
                          plant=plant)
    wall = time.perf_counter() - start
    return write_outputs(result, scenario, out, plots=plots, extra={'wall_time_s': wall})


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``derg_sim``: every option with its default and help
    (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='derg_sim',
                                     description='Run a D-ERG scenario offline (no ROS).')
    parser.add_argument('scenario', help='scenario YAML, e.g. config/scenarios/fig8.yaml')
    parser.add_argument('--out', required=True, help='output directory')
    parser.add_argument('--dsm', choices=DSM_STRATEGIES, help='saturation DSM strategy')
    parser.add_argument('--certificate', choices=CERTIFICATES, default=None,
                        help='what the saturation DSMs rest on: the sampled set or the '
                             "proven 12-state set (default: the scenario's erg.certificate)")
    parser.add_argument('--no-yaw-erg', action='store_true', help='apply psi^v = psi^r')
    parser.add_argument('--no-governor', action='store_true',
                        help='apply v = r: shows what the governor prevents')
    parser.add_argument('--no-plots', action='store_true', help='skip the PNG figures')
    parser.add_argument('--plant', default=PAPER_PLANT, metavar='PLANT',
                        help=f'the vehicles flown, with the design unchanged: {PLANT_HELP}')
    parser.add_argument('--vehicle', default=None, metavar='FILE',
                        help="the design's vehicle and PSC gains instead of the scenario's "
                             '(a vehicle file, e.g. config/identified/cf2x_L250.yaml; one '
                             'made from an identified plant needs that --plant)')
    add_scenario_overrides(parser)
    parser.epilog = (
        'A closed-loop offline run; writes `summary.json`, `trajectory.csv` and PNG '
        'figures.')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_sim``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario, dsm=args.dsm,
                                 yaw_erg=False if args.no_yaw_erg else None,
                                 governor=not args.no_governor, policy=args.policy,
                                 reference_filter=args.filter)
        scenario = with_overrides(scenario, delay=args.delay, jitter=args.jitter,
                                  loss=args.loss)
        plant = parse_plant(args.plant)
        if args.vehicle is not None:
            vehicle_file = resolve_config(args.vehicle)
            check_plant_matches(vehicle_file, plant)
            vehicle, gains = load_vehicle_config(vehicle_file)
            scenario = replace(scenario, vehicle=vehicle, gains=gains)
        if args.certificate is not None:
            scenario = replace(scenario, erg=replace(scenario.erg,
                                                     certificate=args.certificate))
    except ConfigError as exc:
        print(f'derg_sim: {exc}', file=sys.stderr)
        return 2
    warning = certificate_warning(f'derg_sim: {scenario.name}', erg=scenario.erg,
                                  reference_filter=scenario.reference_filter,
                                  governor_on=scenario.governor)
    if warning:
        print(f'warning: {warning}', file=sys.stderr)
    summary = run(scenario, Path(args.out), plots=not args.no_plots, plant=plant)
    if scenario.n_agents > 1:
        print(f"swarm: min pair distance {summary['min_pair_distance']:.3f} m, collisions "
              f"{summary['collisions']}, deadlocks {summary['deadlocks']}, max settling "
              f"{summary['max_settling_time']:.2f} s ({summary['policy']})")
    for agent in summary['agents']:
        print(f"agent {agent['id']}: peak speed {agent['peak_speed']:.3f} m/s, settling "
              f"{agent['settling_time']:.2f} s, U in [{agent['u_min']:.3f}, "
              f"{agent['u_max']:.3f}] V, min DSM {agent['min_dsm']}, unstable "
              f"{agent['unstable']}")
    print(f"wrote {args.out}/summary.json, trajectory.csv and figures "
          f"({summary['wall_time_s']:.1f} s)")
    return 0


if __name__ == '__main__':
    sys.exit(main())
