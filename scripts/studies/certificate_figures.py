"""Figs. 8-13 offline on the sampled and on the proven set (results/proven_set): peak
speed, distance flown towards the goals, yaw rate, U range, min Delta^s and the swarm's
verdicts (arrived: ended within 0.1 m of its desired reference), one row per run.

    .venv/bin/python scripts/studies/certificate_figures.py [--only fig8 fig9]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from derg_ros.config.files import config_dir
from derg_ros.config.scenario import load_scenario
from derg_ros.sim.metrics import summarize
from derg_ros.sim.simulator import simulate

RUNS = [('fig8', dsm) for dsm in ('trad_lyap', 'opt_lyap', 'opt_inv')] + [
    (name, None) for name in ('fig9', 'fig10', 'fig11', 'fig12', 'fig13')]
ARRIVED = 0.1
"""[m] An agent has arrived when it ends this close to its desired reference (its last goal,
or the end of its wand path)."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--only', nargs='*', default=None, help='scenario names to run')
    args = parser.parse_args()
    print('| run | certificate | peak speed [m/s] | travelled [m] | max |omega_z| [rad/s] | '
          'U [V] | min Delta^s | min Delta^s_psi | collisions | arrived |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for name, dsm in RUNS:
        if args.only and name not in args.only:
            continue
        for certificate in ('sampled', 'proven'):
            scenario = load_scenario(config_dir() / 'scenarios' / f'{name}.yaml', dsm=dsm)
            scenario = replace(scenario, erg=replace(scenario.erg, certificate=certificate))
            result = simulate(scenario)
            summary = summarize(result, scenario)
            agents = summary['agents']
            p = result.x[..., 0:3]
            travelled = float(np.linalg.norm(np.diff(p, axis=0), axis=-1).sum(axis=0).max())
            yaw_rate = float(np.nanmax(np.abs(result.x[..., 11])))
            label = f'{name} {dsm}' if dsm else f'{name} {scenario.erg.dsm}'
            arrived = int((np.linalg.norm(result.x[-1, :, 0:3] - result.r[-1, :, 0:3], axis=-1)
                           <= ARRIVED).sum())
            print(f"| {label} | {certificate} | {max(a['peak_speed'] for a in agents):.3f} | "
                  f"{travelled:.3f} | {yaw_rate:.3f} | "
                  f"{min(a['u_min'] for a in agents):.3f}-{max(a['u_max'] for a in agents):.3f}"
                  f" | {float(np.nanmin(result.delta['dsm_s'])):.4g} | "
                  f"{float(np.nanmin(result.delta['dsm_yaw'])):.4g} | "
                  f"{summary.get('collisions', 0)} | {arrived}/{len(agents)} |", flush=True)


if __name__ == '__main__':
    main()
