"""Benchmark: a swarm through cflib and UDP, in the ROS graph, against virtual Crazyflies.

Run: .venv/bin/python benchmarks/bench_crazyflies.py [--swarm crazyflies/virtual_fig13.yaml]
     [--scenario scenarios/fig13.yaml] [--duration 60] [--layout single] [--realtime 0]
     [--repeats 1] [--out DIR]

Each repeat starts ``derg_virtual_cf`` (every drone of the swarm file, one process, its
report written at the end) and then ``derg_run SCENARIO --crazyflies SWARM``: the recorder,
crazyflie_bridge in sim_world's place, radio_bridge, the agents and the goal player. The
bridge connects to every drone through cflib, takes them off to their start poses, and
flies the agents' p^v at the radio's rate. It prints, per repeat and as medians:

- the collisions and minima of what the virtual drones flew until the stop (the fleet's
  own report: every 2 ms physics step, not the sampled odometry; derg_run lands the drones
  at the scenario's end, and the landing counts), and whether they landed;
- the agents' tick share and p99 period from the scenario's start (derg_run's graph.json);
- each drone's setpoint rate while flying, against the radio's rate (the bridge's log);
- the radio path's latency: cflib's 95th-percentile round trip of its link pings (the
  bridge's /diagnostics, last second) and how old each p^v was when the bridge took it;
- the holds the agents logged and the links the bridge found lost;
- the virtual fleet's own CPU over derg_run's run (``fleet_cores``: it shares the machine
  with the graph here; real drones do not).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PYTHON = sys.executable


def fleet_command(swarm: str, scenario: str, report: Path) -> list[str]:
    return [PYTHON, '-m', 'derg_ros.crazyflie.virtual', '--swarm', swarm, '--scenario',
            scenario, '--report', str(report)]


def one_run(args: argparse.Namespace, out: Path) -> dict:
    """One repeat: the fleet, then derg_run; its figures."""
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
    report = out / 'fleet.json'
    with open(out / 'fleet.log', 'w') as log:
        fleet = subprocess.Popen(fleet_command(args.swarm, args.scenario, report), cwd=ROOT,
                                 env=env, stdout=log, stderr=subprocess.STDOUT,
                                 start_new_session=True)
    try:
        deadline = time.monotonic() + 120.0
        while 'drones:' not in (out / 'fleet.log').read_text():
            if fleet.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError('derg_virtual_cf did not start: '
                                   + (out / 'fleet.log').read_text()[-500:])
            time.sleep(0.2)
        cmd = [PYTHON, '-m', 'derg_ros.nodes.derg_run', args.scenario, '--crazyflies',
               args.swarm, '--duration', str(args.duration), '--layout', args.layout,
               '--realtime', str(args.realtime), '--record-states', 'radio', '--no-plots',
               '--out', str(out / 'run')]
        cpu, wall = process_cpu(fleet.pid), time.monotonic()
        run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                             timeout=args.duration + 600)
        fleet_cores = (process_cpu(fleet.pid) - cpu) / (time.monotonic() - wall)
        (out / 'derg_run.log').write_text(run.stdout + run.stderr)
    finally:
        if fleet.poll() is None:
            os.killpg(fleet.pid, signal.SIGTERM)
            fleet.wait(30)
    return {**figures(out, run.returncode), 'fleet_cores': fleet_cores}


def process_cpu(pid: int) -> float:
    """CPU seconds (user + system) a process has used so far (Linux /proc)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def figures(out: Path, code: int) -> dict:
    """What one repeat's files say."""
    fleet = json.loads((out / 'fleet.json').read_text())
    graph = json.loads((out / 'run' / 'graph.json').read_text())
    bridge_log = (out / 'run' / 'logs' / 'crazyflie_bridge.log').read_text()
    rates = [float(r) for r in re.findall(r'cf\d+ ([0-9.]+|nan)', bridge_log.split(
        'setpoint rate while flying [Hz]:')[-1].splitlines()[0])] if (
        'setpoint rate while flying' in bridge_log) else []
    age = re.search(r'p\^v age when taken \[ms\]: p50 ([0-9.]+), p99 ([0-9.]+), max ([0-9.]+)',
                    bridge_log)
    agents = {k: v for k, v in graph.get('ticks', {}).items() if k.startswith('derg_')}
    agent_logs = ''.join(p.read_text() for p in (out / 'run' / 'logs').glob('derg_*.log'))
    return {'derg_run_exit': code, 'collision': fleet['collision'],
            'wall_hit': fleet['wall_hit'], 'min_pair_distance': fleet['min_pair_distance'],
            'min_pair_distance_after_stop': fleet['min_pair_distance_after_stop'],
            'landed': 'every Crazyflie landed' in (out / 'derg_run.log').read_text(),
            'min_wall_clearance': fleet['min_wall_clearance'],
            'tick_share_min': min((v['tick_share'] for v in agents.values()), default=None),
            'period_p99_ms_max': max((v['period_p99_ms'] for v in agents.values()),
                                     default=None),
            'setpoint_rate_min_hz': min(rates) if rates else None,
            'setpoint_rates_hz': rates,
            'round_trip_p95_ms': round_trips(out),
            'pv_age_ms': None if age is None else [float(g) for g in age.groups()],
            'holds_logged': agent_logs.count('holding p^v'),
            'links_lost': bridge_log.count('link lost'),
            'cpu_share': graph.get('cpu_share', {}), 'steal': graph.get('machine_steal')}


def round_trips(out: Path) -> float | None:
    """The largest of the drones' last cflib round trips [ms] that the bridge logged at
    its teardown (None: none)."""
    found = re.findall(r'round trip p95 \[ms\]: ([0-9., cf]+)', (
        out / 'run' / 'logs' / 'crazyflie_bridge.log').read_text())
    values = [float(v) for v in re.findall(r'cf\d+ ([0-9.]+)', found[-1])] if found else []
    return max(values) if values else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--swarm', default='crazyflies/virtual_fig13.yaml')
    parser.add_argument('--scenario', default='scenarios/fig13.yaml')
    parser.add_argument('--duration', type=float, default=60.0, help='scenario seconds')
    parser.add_argument('--layout', default='single', choices=('single', 'process'))
    parser.add_argument('--realtime', type=int, default=0, help='SCHED_RR priority (0: off)')
    parser.add_argument('--repeats', type=int, default=1)
    parser.add_argument('--out', default=None, help='keep each repeat here (default: a '
                        'temporary folder)')
    args = parser.parse_args(argv)
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix='bench_cf_'))
    runs = []
    for k in range(args.repeats):
        result = one_run(args, root / f'run{k}')
        runs.append(result)
        print(json.dumps({'repeat': k, **result}), flush=True)
    for key in ('tick_share_min', 'period_p99_ms_max', 'setpoint_rate_min_hz',
                'round_trip_p95_ms', 'min_pair_distance', 'fleet_cores'):
        values = [r[key] for r in runs if r[key] is not None]
        if values:
            print(f'{key}: median {statistics.median(values):.4g} of {values}')
    print(f'collisions: {sum(r["collision"] for r in runs)} of {len(runs)} runs; '
          f'derg_run exits {[r["derg_run_exit"] for r in runs]}; files in {root}')
    return 0 if all(r['derg_run_exit'] == 0 for r in runs) else 1


if __name__ == '__main__':
    sys.exit(main())
