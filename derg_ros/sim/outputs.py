"""What ``derg_sim`` writes for a run: the trajectory CSV, summary.json and the
figures, from a :class:`~derg_ros.sim.simulator.SimResult`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from derg_ros.config.scenario import Scenario
from derg_ros.sim.metrics import summarize
from derg_ros.sim.simulator import SimResult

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


def write_outputs(result: SimResult, scenario: Scenario, out: Path, *, plots: bool = True,
                  extra: dict | None = None) -> dict:
    """summary.json (with ``extra`` keys), trajectory.csv and the figures of one run."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(result, scenario)
    summary.update(extra or {})
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    write_trajectory(result, scenario, out / 'trajectory.csv')
    if plots:
        from derg_ros.sim.plots import plot_agent, plot_pair_distances, plot_snapshots_3d, plot_xy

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
