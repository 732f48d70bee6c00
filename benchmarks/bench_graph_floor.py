"""Benchmark: the process layout's floor, with no package code: N agent-like processes, one
sim-like process and one recorder-like process at 500 Hz on this machine.

Run: .venv/bin/python benchmarks/bench_graph_floor.py [--agents 9] [--seconds 20]
     [--realtime 0] [--agent-work none|kernel] [--domain-id N]

Each agent process takes its newest Odometry raw and publishes one pre-serialized
PoseStamped every 2 ms (rclpy's ``loop_raw`` of ``../shared/floors/rclpy_500hz.py``). The
sim process publishes the N Odometry and takes the N PoseStamped every 2 ms. The recorder
process reads every one of the 2N topics (KEEP_LAST 30) and drains them at 50 Hz, as the
recorder does at full rate. No governor, no codec, no physics: what is left is rclpy, Fast
DDS and the scheduler. Each loop runs on absolute deadlines and skips the deadlines it
missed by more than a period, as the nodes' pacing does. Prints, per process kind, the worst
share of nominal ticks run, the worst p99 period, and each process's CPU [cores]: against
the targets (>= 99 % of ticks, p99 <= 3 ms), the floor of the graph's process layout.

``--agent-work kernel``: each agent tick also makes the one compiled call of a governor step
(``GovernorKernel.step`` of the package, one agent, 4 walls, 5 obstacles, 8 neighbours,
Fig. 13's design) between the take and the publish, with nothing else of the package around
it: what a tick costs that goes from the taken bytes to the published ones in one call.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

from bench_dds_ops import qos, take  # the same floor helpers (benchmarks/ is on the path)

PERIOD = 0.002


def realtime(priority: int) -> None:
    """SCHED_RR at ``priority`` for this process (0: the normal scheduler)."""
    if priority:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))


def loop(seconds: float, body, measure_from: float, period: float = PERIOD
         ) -> dict[str, float]:
    """``body()`` on absolute deadlines, measured for ``seconds`` from ``measure_from`` (a
    ``time.monotonic()`` reading, the same clock in every process: each process's start-up
    is over by then); a wake-up later than a period skips the deadlines it missed. Returns
    the tick share, the p99 period [ms] and the process CPU [cores] of the measured part."""
    start = time.monotonic()
    warmup = max(0.0, measure_from - start)
    k, ran, nominal, times = 0, 0, 0, []
    cpu0 = wall0 = None
    while True:
        k += 1
        deadline = start + k * period
        now = time.monotonic()
        if now - deadline > period:                    # late: skip what was missed
            k += int((now - deadline) / period)
            continue
        if deadline - now > 0:
            time.sleep(deadline - now)
        t = time.monotonic()
        if t - start > warmup:
            if cpu0 is None:
                cpu0, wall0, k0 = time.process_time(), t, k
            times.append(t)
            ran += 1
        if t - start > warmup + seconds:
            break
        body()
    nominal = k - k0 + 1
    periods = sorted(b - a for a, b in zip(times, times[1:]))
    return {'tick_share': ran / nominal, 'p99_ms': 1e3 * periods[int(0.99 * len(periods))],
            'cores': (time.process_time() - cpu0) / (time.monotonic() - wall0)}


def governor_call():
    """The package's compiled governor step for one agent, ready to call (``--agent-work
    kernel``): bench_governor's case (4 walls, 5 obstacles, 8 neighbours), Fig. 13's design."""
    from bench_governor import ROOT, case_rows, case_world

    from derg_ros.governor import GovernorKernel
    from derg_ros.governor_constants import designed_governor
    from derg_ros.navigation import pack_neighbours
    from derg_ros.scenario import load_scenario
    from derg_ros.world import pack_world
    sc = load_scenario(ROOT / 'config' / 'scenarios' / 'fig13.yaml')
    gov = designed_governor(sc.vehicle, sc.gains, sc.erg, agent_constraints=True)
    kernel = GovernorKernel(gov, pack_world(case_world()), agents=1, slots=8)
    x, v, r, nb = case_rows(1)
    kernel.x[:], kernel.v[:], kernel.r[:] = x, v, r
    kernel.neighbours[:] = pack_neighbours(nb, (1,)).reshape(1, 8, -1)
    for _ in range(50):
        kernel.step()
    return kernel.step


def run_role(role: str, index: int, agents: int, seconds: float, priority: int,
             work: str, measure_from: float) -> dict:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    rclpy.init()
    node = rclpy.create_node(f'floor_{role}_{index}')
    realtime(priority)
    if role == 'agent':
        odom = node.create_subscription(Odometry, f'odom{index}', lambda _m: None, qos(),
                                        raw=True)
        pub = node.create_publisher(PoseStamped, f'pv{index}', qos())
        data = serialize_message(PoseStamped())
        step = governor_call() if work == 'kernel' else (lambda: None)
        out = loop(seconds, lambda: (take(odom), step(), pub.publish(data)), measure_from)
    elif role == 'sim':
        pubs = [node.create_publisher(Odometry, f'odom{k}', qos()) for k in range(agents)]
        subs = [node.create_subscription(PoseStamped, f'pv{k}', lambda _m: None, qos(),
                                         raw=True) for k in range(agents)]
        data = serialize_message(Odometry())

        def tick() -> None:
            for sub in subs:
                take(sub)
            for pub in pubs:
                pub.publish(data)
        out = loop(seconds, tick, measure_from)
    else:
        subs = [node.create_subscription(t, f'{name}{k}', lambda _m: None, qos(30), raw=True)
                for k in range(agents) for t, name in ((Odometry, 'odom'), (PoseStamped, 'pv'))]

        def drain() -> None:
            for sub in subs:
                while take(sub) is not None:
                    pass
        out = loop(seconds, drain, measure_from, period=0.02)
    rclpy.try_shutdown()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--agents', type=int, default=9)
    parser.add_argument('--seconds', type=float, default=20.0)
    parser.add_argument('--realtime', type=int, default=0,
                        help='SCHED_RR priority of the 500 Hz processes (0: normal)')
    parser.add_argument('--agent-work', choices=('none', 'kernel'), default='none',
                        help="kernel: each agent tick also makes the package's compiled "
                             'governor call')
    parser.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID',
                                                                             107)))
    parser.add_argument('--measure-from', type=float, default=0.0, help=argparse.SUPPRESS)
    parser.add_argument('--role', default='', help=argparse.SUPPRESS)
    parser.add_argument('--index', type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role:
        priority = 0 if args.role == 'recorder' else args.realtime
        print(json.dumps(run_role(args.role, args.index, args.agents, args.seconds, priority,
                                  args.agent_work, args.measure_from)))
        return
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    # every process measures the same window, after the slowest start-up (the package's
    # imports, with --agent-work kernel, take seconds of CPU an agent on two cores)
    measure_from = time.monotonic() + (3.0 + 1.5 * args.agents
                                       if args.agent_work == 'kernel' else 3.0)
    me = [sys.executable, __file__, '--agents', str(args.agents), '--seconds',
          str(args.seconds), '--realtime', str(args.realtime), '--agent-work', args.agent_work,
          '--measure-from', repr(measure_from)]
    roles = [('sim', 0), ('recorder', 0)] + [('agent', k) for k in range(args.agents)]
    procs = [(role, subprocess.Popen(me + ['--role', role, '--index', str(k)], env=env,
                                     stdout=subprocess.PIPE, text=True))
             for role, k in roles]
    rows: dict[str, list[dict]] = {}
    for role, proc in procs:
        out, _ = proc.communicate(timeout=measure_from - time.monotonic() + args.seconds + 120)
        if proc.returncode != 0:
            raise SystemExit(f'bench_graph_floor: a {role} process failed')
        rows.setdefault(role, []).append(json.loads(out.strip().splitlines()[-1]))
    prio = f'SCHED_RR {args.realtime}' if args.realtime else 'normal priority'
    print(f'bench_graph_floor: {args.agents} agents, {args.seconds:g} s, {prio} '
          f'(the recorder at normal priority), agent work: {args.agent_work}')
    for role, got in rows.items():
        print(f'  {role:8s}: worst tick share {100 * min(r["tick_share"] for r in got):.1f}%, '
              f'worst p99 period {max(r["p99_ms"] for r in got):.2f} ms, cores median '
              f'{statistics.median(r["cores"] for r in got):.3f} (each: '
              + ', '.join(f'{r["cores"]:.3f}' for r in got) + ')')


if __name__ == '__main__':
    main()
