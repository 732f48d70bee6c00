"""Benchmark: does a flood on one agent's inputs starve the swarm?

Run: .venv/bin/python benchmarks/bench_flood.py [--duration 12] [--rate 1000]
     [--floods none,goal,neighbours,none-teleop,wand] [--repeats 1]
     [--realtime 10] [--record-states radio]

Each run is ``derg_run`` in the one-process layout (all agents in one process, which a
flood must not starve): ``scenarios/swarm3.yaml``, or ``scenarios/fig11.yaml`` (teleop) for
the wand. Once the schedule plays, a second rclpy process floods at ``--rate`` Hz for the
rest of the run: ``goal``, PoseStamped goals on /cf1/goal, every other one NaN and the
others all different; ``neighbours``, 12-row messages of far-away points stamped now on
/cf1/neighbours; ``wand``, wand poses on /wand/pose. Printed per run: the governor's step
share during the flood (derg_swarm's own tick record between the flood's first and last
message) and over the scenario, work per tick, warning lines in the swarm's log,
collisions (sim_world's), and the flood's message count; then each process's CPU
[cores] over the scenario (the flooder's over its flood) and the machine's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FLOODER = r"""
import sys, time
import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from std_msgs.msg import Float64MultiArray
from derg_msgs_py.codecs import neighbours_message, pose_from_reference
from derg_msgs_py.qos import GOAL_PUB_QOS, STATE_QOS, WAND_QOS
import os
kind, rate, seconds, go = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
rclpy.init()
node = rclpy.create_node('flooder')
if kind == 'goal':
    pub = node.create_publisher(PoseStamped, '/cf1/goal', GOAL_PUB_QOS)
elif kind == 'wand':
    pub = node.create_publisher(PoseStamped, '/wand/pose', WAND_QOS)
else:
    pub = node.create_publisher(Float64MultiArray, '/cf1/neighbours', STATE_QOS)
while not os.path.exists(go):      # ready (imports and discovery) before the run plays
    time.sleep(0.01)
now = lambda: node.get_clock().now().nanoseconds * 1e-9
sent, start, first, cpu = 0, time.monotonic(), now(), time.process_time()
while time.monotonic() - start < seconds:
    if kind == 'goal':
        x = np.nan if sent % 2 else 2.0 + 0.001 * (sent % 100)   # a new goal each time
        pub.publish(pose_from_reference(np.array([x, -0.9, 1.0, 0.0]), now()))
    elif kind == 'wand':
        x = 0.5 + 0.001 * (sent % 100)                             # a new pose each time
        pub.publish(pose_from_reference(np.array([x, -0.25, 1.0, 0.0]), now()))
    else:
        pub.publish(neighbours_message(np.tile([2.0, 3.0], 6), np.full(12, now()),
                                       np.full((12, 3), 100.0)))
    sent += 1
    time.sleep(max(0.0, start + sent / rate - time.monotonic()))
print(first, now(), sent, time.process_time() - cpu, flush=True)
node.destroy_node()
rclpy.shutdown()
"""


SCENARIO = {'wand': 'scenarios/fig11.yaml', 'none-teleop': 'scenarios/fig11.yaml'}
"""The scenario of a flood (swarm3 for the others): the wand floods a teleop swarm;
``none-teleop`` is the same teleop swarm without a flood, the wand flood's baseline."""
QUIET = ('none', 'none-teleop')
"""The runs without a flood."""


def steps_during(out: Path, start: float, end: float) -> float:
    """derg_swarm's governor steps per nominal tick between ROS times ``start`` and
    ``end`` [s], from its tick record (logs/derg_swarm.ticks.npz)."""
    import numpy as np
    with np.load(out / 'logs' / 'derg_swarm.ticks.npz') as data:
        times, due, dt = data['times'], data['due'], float(data['dt'])
    inside = (times >= start) & (times <= end)
    return float(due[inside].sum() / ((end - start) / dt)) if end > start else float('nan')


def one_run(flood: str, rate: float, duration: float, out: Path, domain: int, *,
            realtime: int = 0, record_states: str = 'full') -> dict:
    """derg_run with a flood of ``flood`` (or none) on agent 1; the figures. ``realtime``:
    derg_run's ``--realtime`` (SCHED_RR for sim_world, radio_bridge and the agents; 0:
    normal priority)."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(domain))
    run = subprocess.Popen(
        [sys.executable, '-m', 'derg_ros.nodes.derg_run',
         SCENARIO.get(flood, 'scenarios/swarm3.yaml'), '--out',
         str(out), '--domain-id', str(domain), '--duration', str(duration), '--no-plots',
         '--realtime', str(realtime), '--record-states', record_states],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    sent, window, flooder_cpu = 0, (float('nan'), float('nan')), float('nan')
    go = out.parent / f'{out.name}.go'
    flooder = None
    if flood not in QUIET:               # started now: it floods from the moment of 'go'
        flooder = subprocess.Popen([sys.executable, '-c', FLOODER, flood, str(rate),
                                    str(max(0.5, duration - 2.0)), str(go)], cwd=ROOT, env=env,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        log = out / 'logs' / ('wand_teleop.log' if flood in SCENARIO else 'derg_goal.log')
        end = time.monotonic() + 120.0
        while not (log.exists() and 'playing the schedule' in log.read_text()):
            if run.poll() is not None or time.monotonic() > end:
                raise RuntimeError(f'derg_run did not play: {run.communicate()[0][-2000:]}')
            time.sleep(0.1)
        go.touch()
        if flooder is not None:
            stdout, _ = flooder.communicate(timeout=duration + 60)
            if flooder.returncode == 0:
                first, last, count, cpu = stdout.split()[-4:]
                sent, window = int(count), (float(first), float(last))
                flooder_cpu = float(cpu) / max(window[1] - window[0], 1e-9)
            else:
                sent = -1
        text, _ = run.communicate(timeout=duration + 120)
    finally:
        for proc in (run, flooder):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    graph = json.loads((out / 'graph.json').read_text())
    summary = json.loads((out / 'summary.json').read_text())
    if 'derg_swarm' not in graph.get('ticks', {}):
        raise RuntimeError(f'derg_run (exit {run.returncode}) recorded no tick statistics of '
                           f'derg_swarm: {text[-2000:]}')
    ticks = graph['ticks']['derg_swarm']
    lines = (out / 'logs' / 'derg_swarm.log').read_text(errors='replace').splitlines()
    return {'flood': flood, 'rate_hz': rate if flood not in QUIET else 0, 'sent': sent,
            'exit_code': run.returncode, 'step_share': ticks['step_share'],
            'step_share_during_flood': (steps_during(out, *window) if flood not in QUIET
                                        else float('nan')),
            'flight_collision': summary.get('flight', {}).get('collision'),
            'unstable': [a['id'] for a in summary.get('agents', []) if a.get('unstable')],
            'work_p50_ms': ticks['work_p50_ms'], 'work_p99_ms': ticks['work_p99_ms'],
            'warning_lines': sum('[WARN]' in s for s in lines),
            'collisions': summary.get('collisions'), 'steal': graph.get('machine_steal'),
            'incomplete_causes': summary.get('incomplete_causes', []),
            'cores': {**{name: round(c, 3) for name, c in graph.get('cpu_share', {}).items()},
                      'flooder': round(flooder_cpu, 3)},
            'machine_busy': graph.get('machine_busy')}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=12.0)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--floods', default='none,goal,neighbours,none-teleop,wand')
    parser.add_argument('--repeats', type=int, default=1)
    parser.add_argument('--realtime', type=int, default=0,
                        help="derg_run's --realtime (SCHED_RR priority; 0: normal priority)")
    parser.add_argument('--record-states', default='full', choices=('full', 'radio'),
                        help="derg_run's --record-states (the recorder's odometry and p^v "
                             'at 500 Hz or at the radio rate)')
    parser.add_argument('--domain-id', type=int, default=40,
                        help='ROS domain id of the first run; later runs count up from it')
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for k, flood in enumerate(args.floods.split(',')):
                f = one_run(flood, args.rate, args.duration, Path(tmp) / f'{flood}{rep}',
                            args.domain_id + 4 * rep + k, realtime=args.realtime,
                            record_states=args.record_states)
                rows.append(f)
                print(f"{flood:>10} {f['rate_hz']:6.0f} Hz sent {f['sent']:6d} | governor "
                      f"steps {100 * f['step_share_during_flood']:5.1f}% during the flood, "
                      f"{100 * f['step_share']:5.1f}% over the run, work p50 "
                      f"{f['work_p50_ms']:.2f} p99 {f['work_p99_ms']:.2f} ms | "
                      f"{f['warning_lines']} warning lines | "
                      f"collisions {f['collisions']} | steal {f['steal']:.2f} | exit "
                      f"{f['exit_code']}", flush=True)
                print('           cores: ' + ', '.join(f'{k} {c:.2f}' for k, c in
                                               f['cores'].items())
                      + f" | machine busy {f['machine_busy']:.2f} of 2", flush=True)
    print(json.dumps(rows, indent=1))


if __name__ == '__main__':
    main()
