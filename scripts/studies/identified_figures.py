"""Figs. 8-13 offline with the paper's design, flown on the paper's plant and on
drone-models' identified Crazyflies (results/identified_plants): one row per run and plant.
With ``--ablation``, one configuration flown with and without its rotor lag and its drag
(what the design's model leaves out).

    .venv/bin/python scripts/studies/identified_figures.py [--only fig8 fig9]
    .venv/bin/python scripts/studies/identified_figures.py --ablation [--configuration cf2x_L250]
    .venv/bin/python scripts/studies/identified_figures.py --own-design

``--own-design``: each identified Crazyflie flown with a design of its own
(config/identified/CONFIGURATION.yaml, ``derg_design --identified``) instead of the paper's.

Columns: collisions (steps with a pair, obstacle or wall collision), the smallest pair
distance and obstacle and wall clearances [m], the commanded voltages against the flown
plant's limits, the share of steps with a motor saturated, the peak tilt, min Delta^s (the
certificate's margin: below 0 the state has left the certified set of its p^v), the largest
final distance to the desired reference and how many agents ended within 0.1 m of it.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from derg_ros.config.files import config_dir
from derg_ros.config.plant import IdentifiedPlant, identified_vehicle_path, parse_plant
from derg_ros.config.scenario import load_scenario
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.core.identified_plant import PLANT_DRAG
from derg_ros.sim.metrics import summarize
from derg_ros.sim.simulator import simulate

RUNS = [('fig8', dsm) for dsm in ('trad_lyap', 'opt_lyap', 'opt_inv')] + [
    (name, None) for name in ('fig9', 'fig10', 'fig11', 'fig12', 'fig13')]
CONFIGURATIONS = ('cf2x_L250', 'cf2x_P250', 'cf2x_T350')
ARRIVED = 0.1
"""[m] An agent has arrived when it ends this close to its desired reference."""


def without_drag(plant: IdentifiedPlant) -> IdentifiedPlant:
    """``plant`` with its drag matrix zero."""
    constants = plant.constants.copy()
    constants[PLANT_DRAG:PLANT_DRAG + 3] = 0.0
    return replace(plant, constants=constants)


def row(label: str, plant_label: str, name: str, dsm: str | None,
        plant: IdentifiedPlant | None, own_design: bool = False) -> str:
    """One run's row of the table; ``own_design``: the design of the plant's own model."""
    scenario = load_scenario(config_dir() / 'scenarios' / f'{name}.yaml', dsm=dsm)
    if own_design:
        vehicle, gains = load_vehicle_config(identified_vehicle_path(plant.configuration))
        scenario = replace(scenario, vehicle=vehicle, gains=gains)
    result = simulate(scenario, plant=plant)
    summary = summarize(result, scenario)
    agents = summary['agents']
    low, high = summary['plant_voltage_limits']

    def least(key: str) -> str:
        values = [a[key] for a in agents if a[key] is not None]
        return f'{min(values):.3f}' if values else '-'
    pair = summary.get('min_pair_distance')
    final = np.linalg.norm(result.x[-1, :, 0:3] - result.r[-1, :, 0:3], axis=-1)
    return (f"| {label} | {plant_label} | {summary.get('collisions', 0)} | "
            f"{'-' if pair is None else f'{pair:.3f}'} | {least('min_obstacle_clearance')} | "
            f"{least('min_wall_clearance')} | "
            f"{min(a['u_min'] for a in agents):.3f}-{max(a['u_max'] for a in agents):.3f} "
            f"({low:.2f}-{high:.2f}) | {max(a['saturated_fraction'] for a in agents):.4f} | "
            f"{max(a['peak_tilt_deg'] for a in agents):.1f} | "
            f"{float(np.nanmin(result.delta['dsm_s'])):.4g} | {final.max():.3f} | "
            f"{int((final <= ARRIVED).sum())}/{len(agents)} |")


HEADER = ('| run | plant | collisions | min pair [m] | min obstacle [m] | min wall [m] | '
          'U [V] (plant limits) | saturated steps | peak tilt [deg] | min Delta^s | '
          'final error [m] | arrived |\n|---|---|---|---|---|---|---|---|---|---|---|---|')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--only', nargs='*', default=None, help='scenario names to run')
    parser.add_argument('--ablation', action='store_true',
                        help='one configuration with and without rotor lag and drag')
    parser.add_argument('--own-design', action='store_true',
                        help='each identified Crazyflie with its own design')
    parser.add_argument('--configuration', default='cf2x_L250',
                        help='the configuration of --ablation')
    args = parser.parse_args()
    print(HEADER)
    for name, dsm in RUNS:
        if args.only and name not in args.only:
            continue
        label = f'{name} {dsm}' if dsm else name
        if args.ablation:
            full = parse_plant(f'drone_models:first_principles:{args.configuration}')
            for tag, plant in (('lag and drag', full), ('no lag', replace(full, rotor_lag=False)),
                               ('no drag', without_drag(full)),
                               ('neither', without_drag(replace(full, rotor_lag=False)))):
                print(row(label, f'{args.configuration}, {tag}', name, dsm, plant), flush=True)
            continue
        if not args.own_design:
            print(row(label, 'paper', name, dsm, None), flush=True)
        for configuration in CONFIGURATIONS:
            plant = parse_plant(f'drone_models:first_principles:{configuration}')
            tag = f'{configuration}, own design' if args.own_design else configuration
            print(row(label, tag, name, dsm, plant, args.own_design), flush=True)


if __name__ == '__main__':
    main()
