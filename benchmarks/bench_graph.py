"""Benchmark: the ROS graph at 500 Hz on this machine, per layout and swarm size.

Run: .venv/bin/python benchmarks/bench_graph.py [--scenario scenarios/fig13.yaml]
     [--duration 30] [--layouts single,process] [--sweep 3,6,9,12,16] [--realtime 0,10]
     [--record-states full|radio] [--keep DIR]

Each run goes through ``derg_run`` (recorder, sim_world, radio_bridge, agents). Figures,
from each 500 Hz node's own clock (derg_ros.runtime.pacing, graph.json 'ticks') over the scenario's
window, from the moment derg_goal or wand_teleop starts playing to the end (the window of the
CPU shares; start-up and DDS discovery are in graph.json's 'ticks_whole_run'): the share of the
nominal ticks whose timer callback ran, the share of 2 ms steps run (a late tick makes up
what it missed), the p50 / p99 of the callback period, sim_world's real-time factor; from
the recorder's receive times, the share of p^v messages that arrived; the CPU time one
tick's work takes (p50 / p99, thread time, against the 2 ms budget); the CPU share of
every node (1.0 = one core) and the cores the hypervisor stole (VM steal, /proc/stat).
Targets: >= 99% of ticks, p99 <= 3 ms, real-time factor >= 0.99. ``--sweep`` runs a grid
swarm of each size to find the largest that holds them.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent


def grid_scenario(n: int, path: Path) -> Path:
    """n agents on a 1.2 m grid, each going 1 m along x and back (spheres, no walls)."""
    side = int(n ** 0.5 + 0.999)
    agents = []
    for k in range(n):
        x, y = 1.2 * (k % side), 1.2 * (k // side)
        agents.append({'id': k + 1, 'start': [x, y, 1.0],
                       'goals': [{'t': 1.0, 'position': [x + 1.0, y, 1.0]},
                                 {'t': 8.0, 'position': [x, y, 1.0]}]})
    data = {'fileversion': 1, 'name': f'grid{n}', 'duration': 15.0, 'agent_shape': 'sphere',
            'vehicle_config': str(ROOT / 'config' / 'crazyflie.yaml'),
            'erg': {'dsm': 'opt_inv', 'kappa_s': 5.4, 's_a': 0.25,
                    'agents': {'kappa': 50.0, 'zeta': 0.3, 'delta': 0.01, 'alpha': 0.2}},
            'radio': {'policy': 'distributed'}, 'world': {}, 'agents': agents}
    path.write_text(yaml.safe_dump(data))
    return path


RUN_TIMEOUT = 300.0
"""Seconds a run may take beyond its duration (start-up, summary) before it is stopped and
reported as a timeout."""


def agents_in(scenario: str) -> int:
    """The number of agents of a scenario file."""
    return len(yaml.safe_load(Path(scenario).read_text())['agents'])


def run(scenario: str, layout: str, duration: float, out: Path, domain: int,
        realtime: int = 0, record_states: str = 'full') -> dict:
    """One derg_run (``realtime``: SCHED_RR priority of the 500 Hz nodes, 0 off;
    ``record_states``: derg_run --record-states); returns the figures."""
    cmd = [sys.executable, '-m', 'derg_ros.nodes.derg_run', scenario, '--out', str(out),
           '--layout', layout, '--duration', str(duration), '--domain-id', str(domain),
           '--no-plots', '--realtime', str(realtime), '--record-states', record_states]
    # the code run is this checkout's (python -m puts its folder first on the path, before
    # any PYTHONPATH): to time another commit, run that worktree's own bench_graph.py
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    child = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = child.communicate(timeout=duration + RUN_TIMEOUT)
    except subprocess.TimeoutExpired:      # Ctrl-C to the whole run, then SIGKILL
        os.killpg(child.pid, signal.SIGINT)
        try:
            child.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(child.pid, signal.SIGKILL)
            child.communicate()
        return {'agents': agents_in(scenario), 'exit_code': 'timeout',
                'incomplete_causes': [f'derg_run did not end within {duration + RUN_TIMEOUT:g} '
                                      's (the graph did not start, or its summary ran long)']}
    proc = subprocess.CompletedProcess(cmd, child.returncode, stdout, stderr)
    if proc.returncode != 0 and not (out / 'graph.json').exists():
        raise RuntimeError(proc.stdout[-2000:] + proc.stderr[-2000:])
    graph = json.loads((out / 'graph.json').read_text())
    if 'ticks' not in graph or 'arrival' not in graph:   # no summary of the log at all
        raise RuntimeError(proc.stdout[-2000:] + proc.stderr[-2000:])
    arrival = graph['arrival']
    pv = {t: a for t, a in arrival.items() if t.endswith('/pv') and '/radio/' not in t}
    odom = [a for t, a in arrival.items() if t.endswith('/odom') and '/radio/' not in t]
    ticks = graph['ticks']                       # each node's own FixedRateClock figures
    agents = [v for n, v in ticks.items() if n != 'sim_world']
    sim = ticks['sim_world']
    return {
        'agents': len(pv),
        'agent_tick_share_min': min(a['tick_share'] for a in agents),
        'agent_step_share_min': min(a['step_share'] for a in agents),
        'agent_p50_ms': max(a['period_p50_ms'] for a in agents),
        'agent_p99_ms': max(a['period_p99_ms'] for a in agents),
        'agent_max_ms': max(a['period_max_ms'] for a in agents),
        'agent_work_p50_ms': max(a['work_p50_ms'] for a in agents),
        'agent_work_p99_ms': max(a['work_p99_ms'] for a in agents),
        'sim_work_p50_ms': sim['work_p50_ms'], 'sim_work_p99_ms': sim['work_p99_ms'],
        'sim_tick_share': sim['tick_share'], 'sim_step_share': sim['step_share'],
        'sim_p50_ms': sim['period_p50_ms'], 'sim_p99_ms': sim['period_p99_ms'],
        'sim_max_ms': sim['period_max_ms'],
        'stalls_over_10ms': {n: v.get('periods_over_10ms') for n, v in ticks.items()},
        'real_time_factor': sim['real_time_factor'],
        # none recorded at all (a cold numba cache can outlast a short run): 0, not a crash
        'pv_arrival_share_min': min((a['rate_hz'] for a in pv.values()), default=0.0) / 500.0,
        'odom_arrival_share': odom[0]['rate_hz'] / 500.0 if odom else 0.0,
        'neighbour_age_p50_ms': graph['neighbour_age'].get('p50_ms', float('nan')),
        'cpu_total': graph['cpu_total'], 'cpu_share': graph['cpu_share'],
        'machine_busy': graph['machine_busy'], 'machine_steal': graph['machine_steal'],
        # a run the graph itself failed (a node that froze for over 1 s: tick_gaps) still
        # has its figures; its exit code and causes say why it failed
        'exit_code': proc.returncode,
        'incomplete_causes': (json.loads((out / 'summary.json').read_text()).get(
            'incomplete_causes', []) if (out / 'summary.json').exists() else []),
    }


def meets_targets(f: dict) -> bool:
    """>= 99% of ticks, p99 <= 3 ms, real-time factor >= 0.99."""
    return (f['exit_code'] == 0 and f['agent_tick_share_min'] >= 0.99
            and f['sim_tick_share'] >= 0.99
            and f['agent_p99_ms'] <= 3.0 and f['sim_p99_ms'] <= 3.0
            and f['real_time_factor'] >= 0.99)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default=str(ROOT / 'config/scenarios/fig13.yaml'))
    parser.add_argument('--duration', type=float, default=30.0)
    parser.add_argument('--layouts', default='single,process')
    parser.add_argument('--sweep', default='', help='swarm sizes, e.g. 3,6,9,12,16')
    parser.add_argument('--keep', default='', help='copy every run directory (logs, '
                        'graph.json, tick statistics) here')
    parser.add_argument('--domain-id', type=int, default=60,
                        help='ROS domain id of the first run; run k uses this + k')
    parser.add_argument('--realtime', default='0',
                        help='SCHED_RR priorities of the 500 Hz nodes to compare, e.g. 0,10 '
                             '(0: the normal scheduler; derg_run --realtime)')
    parser.add_argument('--record-states', default='full', choices=('full', 'radio'),
                        help="the recorder's states: the 500 Hz streams (the default) or "
                             'their radio-rate copies (derg_run --record-states)')
    args = parser.parse_args()
    other = os.environ.get('PYTHONPATH', '')
    if other and Path(other.split(os.pathsep)[0]).resolve() != ROOT:
        print(f'bench_graph: PYTHONPATH={other} is ignored: the runs use the code of {ROOT} '
              "(run the other checkout's own benchmarks/bench_graph.py to time it)",
              file=sys.stderr)
    layouts = [(lay, int(rt)) for lay in args.layouts.split(',')
               for rt in args.realtime.split(',')]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        jobs = [(args.scenario, lay) for lay in layouts]
        if args.sweep:
            jobs = [(str(grid_scenario(int(n), tmp / f'grid{n}.yaml')), lay)
                    for n in args.sweep.split(',') for lay in layouts]
        for k, (scenario, (layout, realtime)) in enumerate(jobs):
            f = run(scenario, layout, args.duration, tmp / f'run{k}', args.domain_id + k,
                    realtime, args.record_states)
            f.update(scenario=Path(scenario).stem, layout=layout, realtime=realtime,
                     ok=meets_targets(f))
            rows.append(f)
            if args.keep:
                shutil.copytree(tmp / f'run{k}', Path(args.keep) / f'run{k}',
                                dirs_exist_ok=True)
            label = f'{layout}/rr{realtime}' if realtime else layout
            if f['exit_code'] == 'timeout':
                print(f"{f['scenario']:>8} {label:>13} N={f['agents']:>2}  "
                      f"{f['incomplete_causes'][0]} | misses targets", flush=True)
                continue
            print(f"{f['scenario']:>8} {label:>13} N={f['agents']:>2}  agent ticks "
                  f"{100 * f['agent_tick_share_min']:5.1f}% steps "
                  f"{100 * f['agent_step_share_min']:5.1f}% p50 {f['agent_p50_ms']:.2f} "
                  f"p99 {f['agent_p99_ms']:.2f} max {f['agent_max_ms']:.0f} ms | sim ticks "
                  f"{100 * f['sim_tick_share']:5.1f}% steps {100 * f['sim_step_share']:5.1f}% "
                  f"p50 {f['sim_p50_ms']:.2f} p99 {f['sim_p99_ms']:.2f} max "
                  f"{f['sim_max_ms']:.0f} ms RTF {f['real_time_factor']:.3f} | pv arrivals "
                  f"{100 * f['pv_arrival_share_min']:5.1f}% | work per tick: agents p50 "
                  f"{f['agent_work_p50_ms']:.2f} p99 {f['agent_work_p99_ms']:.2f} ms, sim p50 "
                  f"{f['sim_work_p50_ms']:.2f} p99 {f['sim_work_p99_ms']:.2f} ms | CPU "
                  f"{f['cpu_total']:.2f} cores, "
                  f"steal {f['machine_steal']:.2f} | exit {f['exit_code']} | "
                  f"{'meets' if f['ok'] else 'misses'} targets", flush=True)
    print(json.dumps(rows, indent=1))


if __name__ == '__main__':
    main()
