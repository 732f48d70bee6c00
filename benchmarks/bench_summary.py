"""Benchmark: the summary of a long graph run, in time and memory.

Run: .venv/bin/python benchmarks/bench_summary.py [--seconds 600] [--repeats 1]
     [--log RUN.mcap] [--baseline COMMIT] [--no-plots]

Without ``--log`` it writes a log of ``--seconds`` of Fig. 13 at the rates derg_run records
(9 agents: odometry and p^v at 500 Hz, diagnostics at 50 Hz, neighbour rows at 100 Hz,
motors at 500 Hz, sim_world's clearance windows at 50 Hz, the goals at their times; the
agents fly circles, so every state differs), about 24 MB a minute as derg_run's are. Each
repeat then summarises it in a fresh process, as ``derg_run`` does after a run (the log
summary, the arrival and neighbour-age figures, summary.json, trajectory.csv and, unless
``--no-plots``, the figures), and prints the wall time (and how much of it the imports
took, which derg_run has paid before its summary), its share of the run's duration and the
process's peak resident memory, after the floor of any such process (numpy, numba and its
first compiled call, rclpy, mcap and matplotlib, without package code). ``--baseline
COMMIT`` summarises the same log with that commit's code too (a git worktree), side by
side, repeat by repeat.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

SUMMARISE = r"""
import json, resource, sys, time
from pathlib import Path
start = time.perf_counter()
from derg_ros.tools import log_summary
from derg_ros.sim.outputs import write_outputs
from derg_ros.nodes import run_outputs
from derg_ros.config.scenario import load_scenario
imported = time.perf_counter()
path, scenario_path, t0, out, plots = sys.argv[1:6]
scenario = load_scenario(scenario_path)
result, counts, report = log_summary.result_from_log(path, scenario, t0=float(t0))
if 'arrival' in report:        # one pass over the log
    arrival, ages = report['arrival'], report['neighbour_age']
else:                          # older code: two more passes
    arrival = run_outputs.arrival_stats(path)
    ages = log_summary.neighbour_data_age(path, [a.id for a in scenario.agents])
summary = write_outputs(result, scenario, Path(out), plots=plots == '1',
                        extra={'flight': report['flight']})
wall = time.perf_counter() - start
print(json.dumps({'wall_s': wall, 'imports_s': imported - start, 'peak_rss_mb': resource.getrusage(
    resource.RUSAGE_SELF).ru_maxrss / 1024, 'steps': int(len(result.t)),
    'collisions': summary['collisions'], 'topics': len(arrival), 'age_rows': ages.get('rows')}))
"""


FLOOR = r"""
import json, resource
peak = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
rows = {'python': peak()}
import numpy
rows['numpy'] = peak()
import numba
rows['import numba'] = peak()
@numba.njit(cache=False)
def twice(x):
    return 2.0 * x
twice(1.0)
rows['one compiled call'] = peak()
import rclpy, mcap, matplotlib
rows['rclpy, mcap, matplotlib'] = peak()
print(json.dumps(rows))
"""
"""The memory floor of any summary process, without package code: the peak resident memory
of a fresh interpreter after each import the summary needs, and after numba's first
compiled call (which loads its compiler)."""


def memory_floor() -> dict[str, float]:
    """:data:`FLOOR` in a fresh interpreter: peak MB after each step."""
    proc = subprocess.run([sys.executable, '-c', FLOOR], capture_output=True, text=True,
                          check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def write_log(path: Path, seconds: float) -> tuple[Path, float]:
    """A Fig. 13 log of ``seconds`` at derg_run's rates; (scenario file, t0)."""
    from rclpy.serialization import serialize_message

    from derg_msgs_py import (
        CLEARANCE_TOPIC,
        MOTORS_TOPIC,
        body_frame,
        diagnostics_topic,
        goal_topic,
        neighbours_topic,
        odom_topic,
        pv_topic,
    )
    from derg_msgs_py.codecs import (
        DIAGNOSTIC_FIELDS,
        clearance_message,
        motors_message,
        neighbours_message,
        pose_from_reference,
    )
    from derg_msgs_py.fixed_layout import (
        FixedLayoutCodec,
        diagnostics_codec,
        odometry_codec,
        pose_codec,
    )
    from derg_msgs_py.mcap_log import McapLog
    from derg_msgs_py.stream_codecs import odometry_values, reference_values
    from derg_ros.config.scenario import load_scenario
    from derg_ros.core.model import hover_state

    text = (ROOT / 'config' / 'scenarios' / 'fig13.yaml').read_text()
    scenario_path = path.with_suffix('.yaml')
    scenario_path.write_text(text.replace('vehicle_config: ../crazyflie.yaml',
                                          f'vehicle_config: {ROOT}/config/crazyflie.yaml')
                             .replace('duration: 105.0', f'duration: {seconds}'))
    scenario = load_scenario(scenario_path)
    ids = [a.id for a in scenario.agents]
    n = len(ids)
    starts = scenario.initial_references()
    t0 = 1000.0
    dt = 0.002
    odom = [odometry_codec(body_frame(i)) for i in ids]
    pose = pose_codec()
    diag = diagnostics_codec()
    motors = FixedLayoutCodec(motors_message(np.zeros((n, 4))),
                              [f'data[{k}]' for k in range(4 * n)], strings=0)
    diag_row = np.zeros(len(DIAGNOSTIC_FIELDS))
    diag_row[DIAGNOSTIC_FIELDS.index('delta')] = 1.0
    hover = np.full(4 * n, scenario.vehicle.hover_voltage)
    with open(path, 'wb') as stream:
        log = McapLog(stream)
        ch = {}
        for i in ids:
            ch[odom_topic(i)] = log.channel(odom_topic(i), 'nav_msgs/msg/Odometry')
            ch[pv_topic(i)] = log.channel(pv_topic(i), 'geometry_msgs/msg/PoseStamped')
            ch[goal_topic(i)] = log.channel(goal_topic(i), 'geometry_msgs/msg/PoseStamped')
            for topic in (diagnostics_topic(i), neighbours_topic(i)):
                ch[topic] = log.channel(topic, 'std_msgs/msg/Float64MultiArray')
        for topic in (MOTORS_TOPIC, CLEARANCE_TOPIC):
            ch[topic] = log.channel(topic, 'std_msgs/msg/Float64MultiArray')
        phase = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
        goals = sorted((g.t, k, g) for k, a in enumerate(scenario.agents) for g in a.goals)
        for step in range(int(round(seconds / dt))):
            t = t0 + step * dt
            ns = int(round(t * 1e9)) + 100_000
            angle = 0.2 * (t - t0) + phase
            p = starts[:, :3] + 0.3 * np.stack([np.cos(angle), np.sin(angle),
                                                np.zeros(n)], axis=-1)
            x = hover_state(p, starts[:, 3])
            x[:, 6] = -0.06 * np.sin(angle)
            x[:, 7] = 0.06 * np.cos(angle)
            values = odometry_values(x)
            for k, i in enumerate(ids):
                log.write(ch[odom_topic(i)], ns, odom[k].encode(values[k], t))
                log.write(ch[pv_topic(i)], ns, pose.encode(reference_values(
                    np.array([*p[k], starts[k, 3]])), t))
            log.write(ch[MOTORS_TOPIC], ns, motors.encode(hover, None))
            if step % 10 == 0:
                for i in ids:
                    log.write(ch[diagnostics_topic(i)], ns, diag.encode(diag_row, None))
                log.write(ch[CLEARANCE_TOPIC], ns, serialize_message(clearance_message(
                    [t - t0, 0.5, np.inf, 0.3])))
            if step % 5 == 0:
                for k, i in enumerate(ids):
                    others = [j for j in range(n) if j != k][:8]
                    log.write(ch[neighbours_topic(i)], ns, serialize_message(
                        neighbours_message(np.array([ids[j] for j in others], float),
                                           np.full(len(others), t - 0.012), p[others])))
            while goals and goals[0][0] <= t - t0:
                _, k, g = goals.pop(0)
                log.write(ch[goal_topic(ids[k])], ns, serialize_message(pose_from_reference(
                    np.array([*g.position, g.yaw]), t)))
        log.close()
    return scenario_path, t0


def summarise(log: Path, scenario: Path, t0: float, out: Path, plots: bool,
              tree: Path) -> dict:
    """One summary in a fresh process running the code of ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    proc = subprocess.run([sys.executable, '-c', SUMMARISE, str(log), str(scenario), repr(t0),
                           str(out), '1' if plots else '0'], cwd=tree, env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f'summary failed in {tree}: {proc.stderr[-3000:]}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=600.0)
    parser.add_argument('--repeats', type=int, default=1)
    parser.add_argument('--log', type=Path, help='a recorded run.mcap (with --scenario, --t0)')
    parser.add_argument('--scenario', type=Path, help="the recorded run's scenario")
    parser.add_argument('--t0', type=float, help="ROS time [s] of the recorded run's start")
    parser.add_argument('--baseline', help='a commit whose code summarises the same log too')
    parser.add_argument('--no-plots', action='store_true')
    args = parser.parse_args()
    floor = memory_floor()
    print('memory floor, a fresh interpreter without package code (peak MB): ' + ', '.join(
        f'{step} {mb:.0f}' for step, mb in floor.items()), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.log:
            log, scenario, t0 = args.log, args.scenario, args.t0
            from derg_ros.config.scenario import load_scenario
            seconds = load_scenario(scenario).duration
        else:
            log = tmp / 'run.mcap'
            scenario, t0 = write_log(log, args.seconds)
            seconds = args.seconds
        print(f'log {log.stat().st_size / 1e6:.1f} MB for {seconds:g} s of flight', flush=True)
        trees = {'this tree': ROOT}
        if args.baseline:
            base = tmp / 'baseline'
            subprocess.run(['git', 'worktree', 'add', '--detach', str(base), args.baseline],
                           cwd=ROOT, check=True, capture_output=True)
            trees[f'baseline {args.baseline}'] = base
        runs: dict[str, list[dict]] = {name: [] for name in trees}
        try:
            for rep in range(args.repeats):
                for name, tree in trees.items():
                    row = summarise(log, scenario, t0, tmp / f'out{rep}', not args.no_plots,
                                    tree)
                    runs[name].append(row)
                    print(f"{name:>24} repeat {rep}: {row['wall_s']:7.1f} s "
                          f"({100 * row['wall_s'] / seconds:5.1f} % of the run; "
                          f"{row['imports_s']:.1f} s of it importing), peak "
                          f"{row['peak_rss_mb']:7.0f} MB, {row['steps']} instants, "
                          f"collisions {row['collisions']}", flush=True)
        finally:
            if args.baseline:
                subprocess.run(['git', 'worktree', 'remove', '--force', str(base)], cwd=ROOT,
                               capture_output=True)
        for name, rows in runs.items():
            wall = statistics.median(r['wall_s'] for r in rows)
            rss = statistics.median(r['peak_rss_mb'] for r in rows)
            print(f'{name:>24} median: {wall:.1f} s ({100 * wall / seconds:.1f} % of '
                  f'{seconds:g} s), peak {rss:.0f} MB over {len(rows)} runs')
        if args.baseline:
            ours = statistics.median(r['wall_s'] for r in runs['this tree'])
            theirs = statistics.median(r['wall_s'] for r in runs[f'baseline {args.baseline}'])
            print(f'time ratio (this tree / baseline): {ours / theirs:.3f}')


if __name__ == '__main__':
    main()
