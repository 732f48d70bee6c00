"""``derg_sim SCENARIO --out DIR [--dsm ...] [--no-yaw-erg] [--no-governor]``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from derg_ros.config import DSM_STRATEGIES, FILTERS
from derg_ros.config_io import ConfigError
from derg_ros.governor_constants import certificate_warning
from derg_ros.metrics import summarize
from derg_ros.scenario import Scenario, load_scenario
from derg_ros.simulator import SimResult, simulate

TRAJECTORY_COLUMNS = (
    ['t', 'agent', 'px', 'py', 'pz', 'roll', 'pitch', 'yaw', 'vx', 'vy', 'vz', 'wx', 'wy',
     'wz', 'pvx', 'pvy', 'pvz', 'yaw_v', 'rx', 'ry', 'rz', 'yaw_r', 'U1', 'U2', 'U3', 'U4',
     'thrust', 'delta', 'dsm_s', 'dsm_w', 'dsm_o', 'dsm_a', 'dsm_yaw'])


TRAJECTORY_BLOCK = 2000
"""Steps of trajectory.csv formatted at once (the file is written block by block, so a
long run's needs no copy of the whole trajectory)."""


def write_trajectory(result: SimResult, scenario: Scenario, path: Path) -> Path:
    """The trajectory as CSV, one row per step and agent (columns: TRAJECTORY_COLUMNS)."""
    steps, n = result.t.shape[0], scenario.n_agents
    ids = np.array([a.id for a in scenario.agents], dtype=float)
    with open(path, 'w') as f:
        f.write(','.join(TRAJECTORY_COLUMNS) + '\n')
        for a in range(0, steps, TRAJECTORY_BLOCK):
            b = min(a + TRAJECTORY_BLOCK, steps)
            cols = [np.repeat(result.t[a:b], n), np.tile(ids, b - a)]
            for arr in (result.x, result.v, result.r, result.voltages):
                cols.extend(arr[a:b].reshape((b - a) * n, -1).T)
            cols.append(result.thrust[a:b].reshape(-1))
            for key in ('delta', 'dsm_s', 'dsm_w', 'dsm_o', 'dsm_a', 'dsm_yaw'):
                cols.append(result.delta[key][a:b].reshape(-1))
            np.savetxt(f, np.column_stack(cols), delimiter=',', fmt='%.6g')
    return path


def run(scenario: Scenario, out: Path, *, plots: bool = True) -> dict:
    """Simulate ``scenario`` and write summary.json, trajectory.csv and figures to ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with tqdm(total=round(scenario.duration / scenario.erg.dt), unit='step', desc='derg_sim',
              disable=not sys.stderr.isatty(), leave=False) as bar:
        result = simulate(scenario, progress=lambda done, _total: bar.update(done - bar.n))
    wall = time.perf_counter() - start
    return write_outputs(result, scenario, out, plots=plots, extra={'wall_time_s': wall})


def write_outputs(result: SimResult, scenario: Scenario, out: Path, *, plots: bool = True,
                  extra: dict | None = None) -> dict:
    """summary.json (with ``extra`` keys), trajectory.csv and the figures of one run."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(result, scenario)
    summary.update(extra or {})
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    write_trajectory(result, scenario, out / 'trajectory.csv')
    if plots:
        from derg_ros.plots import (
            plot_agent,
            plot_pair_distances,
            plot_snapshots_3d,
            plot_xy,
        )

        for i in range(scenario.n_agents):
            plot_agent(result, scenario, i, out / f'agent{scenario.agents[i].id}.png')
        plot_xy(result, scenario, out / 'top_view.png')
        if scenario.n_agents > 1:
            plot_pair_distances(result, scenario, out / 'pair_distance.png')
            if scenario.wand is not None:          # teleop: evenly spaced instants
                marks = np.linspace(0.0, scenario.duration, 9).tolist()
            else:                                  # mid-segment between goal switches
                times = sorted({0.0, *scenario.goal_times().tolist(), scenario.duration})
                marks = [0.5 * (a + b) for a, b in zip(times[:-1], times[1:])] + [times[-1]]
            plot_snapshots_3d(result, scenario, out / 'snapshots.png', marks[:9])
    return summary


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_sim``."""
    parser = argparse.ArgumentParser(prog='derg_sim',
                                     description='Run a D-ERG scenario offline (no ROS).')
    parser.add_argument('scenario', help='scenario YAML, e.g. config/scenarios/fig8.yaml')
    parser.add_argument('--out', required=True, help='output directory')
    parser.add_argument('--dsm', choices=DSM_STRATEGIES, help='saturation DSM strategy')
    parser.add_argument('--no-yaw-erg', action='store_true', help='apply psi^v = psi^r')
    parser.add_argument('--no-governor', action='store_true',
                        help='apply v = r: shows what the governor prevents')
    parser.add_argument('--policy', choices=('distributed', 'decentralized'),
                        help='share p^v (distributed) or p (decentralized), Remark 1')
    parser.add_argument('--delay', type=float, help='radio latency [s] (overrides the file)')
    parser.add_argument('--filter', choices=FILTERS,
                        help="the agents' reference filter (overrides the file's; default "
                             'derg): the D-ERG, NF-only or a peer of docs/peers.md')
    parser.add_argument('--no-plots', action='store_true', help='skip the PNG figures')
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario, dsm=args.dsm,
                                 yaw_erg=False if args.no_yaw_erg else None,
                                 governor=not args.no_governor, policy=args.policy,
                                 reference_filter=args.filter)
        if args.delay is not None:
            if not args.delay >= 0.0:
                raise ConfigError(f'--delay: must be >= 0, got {args.delay}')
            scenario = dataclasses.replace(
                scenario, radio=dataclasses.replace(scenario.radio, delay=args.delay))
    except ConfigError as exc:
        print(f'derg_sim: {exc}', file=sys.stderr)
        return 2
    warning = certificate_warning(f'derg_sim: {scenario.name}', erg=scenario.erg,
                                  reference_filter=scenario.reference_filter,
                                  governor_on=scenario.governor)
    if warning:
        print(f'warning: {warning}', file=sys.stderr)
    summary = run(scenario, Path(args.out), plots=not args.no_plots)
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
