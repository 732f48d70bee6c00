"""Benchmark: the process layout's floor, with no package code: N agent-like processes, one
sim-like process and one recorder-like process at 500 Hz on this machine.

Run: .venv/bin/python benchmarks/bench_graph_floor.py [--agents 9] [--seconds 20]
     [--realtime 0] [--agent-work none|kernel] [--topics state|graph] [--domain-id N]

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

``--topics graph``: every stream the graph's process layout carries, at its rate, instead of
the two state streams alone. Each agent also takes its neighbour rows and publishes its
radio-rate p^v copy every 5th tick, publishes a diagnostics array every 10th, and spins an
executor on another thread, as the nodes do beside their tick thread: a second node of the
process with a 1 Hz timer and its parameter services (the nodes hide their polled
subscriptions from their executor; a second node is this script's way to do the same). The
sim also publishes the motors every tick, the radio-rate odometry copies every 5th and a
clearance array every 10th. A radio-like process at 100 Hz takes the 2N radio-rate copies
and publishes N neighbour arrays; the recorder also reads the neighbours, diagnostics,
motors and clearance. No package code runs in any of them but the compiled step.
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

    from derg_ros.config.scenario import load_scenario
    from derg_ros.core.governor import GovernorKernel
    from derg_ros.core.navigation import pack_neighbours
    from derg_ros.core.world import pack_world
    from derg_ros.design.store import designed_governor
    sc = load_scenario(ROOT / 'config' / 'scenarios' / 'fig13.yaml')
    gov = designed_governor(sc.vehicle, sc.gains, sc.erg, agent_constraints=True)
    kernel = GovernorKernel(gov, pack_world(case_world()), agents=1, slots=8)
    x, v, r, nb = case_rows(1)
    kernel.x[:], kernel.v[:], kernel.r[:] = x, v, r
    kernel.neighbours[:] = pack_neighbours(nb, (1,)).reshape(1, 8, -1)
    for _ in range(50):
        kernel.step()
    return kernel.step


RADIO_EVERY, DIAGNOSTICS_EVERY = 5, 10
"""Ticks per radio packet (100 Hz) and per diagnostics array (50 Hz) at 500 Hz."""


def array(values: int):
    """A serialized Float64MultiArray of ``values`` zeros (the neighbours, diagnostics,
    motors and clearance arrays are of this type)."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray
    return serialize_message(Float64MultiArray(data=[0.0] * values))


def graph_agent(node, index: int, step, measure_from: float, seconds: float) -> dict:
    """An agent with every stream of derg_agent (``--topics graph``), an executor spinning
    a second node (a 1 Hz timer, parameter services) on another thread."""
    import threading

    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray
    odom = node.create_subscription(Odometry, f'odom{index}', lambda _m: None, qos(), raw=True)
    neighbours = node.create_subscription(Float64MultiArray, f'nb{index}', lambda _m: None,
                                          qos(), raw=True)
    pub = node.create_publisher(PoseStamped, f'pv{index}', qos())
    radio = node.create_publisher(PoseStamped, f'rpv{index}', qos())
    diag = node.create_publisher(Float64MultiArray, f'diag{index}', qos())
    served = rclpy.create_node(f'floor_agent_{index}_served')
    served.create_timer(1.0, lambda: None)
    data, diagnostics, ticks = serialize_message(PoseStamped()), array(24), [0]

    def tick() -> None:
        take(odom)
        step()
        pub.publish(data)
        ticks[0] += 1
        if ticks[0] % RADIO_EVERY == 0:
            take(neighbours)
            radio.publish(data)
        if ticks[0] % DIAGNOSTICS_EVERY == 0:
            diag.publish(diagnostics)
    executor = SingleThreadedExecutor()
    executor.add_node(served)

    def spin() -> None:
        try:
            executor.spin()
        except ExternalShutdownException:
            pass
    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    out = loop(seconds, tick, measure_from)
    rclpy.try_shutdown()
    spinner.join(1.0)
    return out


def graph_sim(node, agents: int, measure_from: float, seconds: float) -> dict:
    """The sim with every stream of sim_world (``--topics graph``)."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray
    pubs = [node.create_publisher(Odometry, f'odom{k}', qos()) for k in range(agents)]
    radio = [node.create_publisher(Odometry, f'rodom{k}', qos()) for k in range(agents)]
    subs = [node.create_subscription(PoseStamped, f'pv{k}', lambda _m: None, qos(), raw=True)
            for k in range(agents)]
    motors_pub = node.create_publisher(Float64MultiArray, 'motors', qos())
    clearance_pub = node.create_publisher(Float64MultiArray, 'clearance', qos())
    data, motors, clearance, ticks = (serialize_message(Odometry()), array(4 * agents),
                                      array(8), [0])

    def tick() -> None:
        for sub in subs:
            take(sub)
        for p in pubs:
            p.publish(data)
        motors_pub.publish(motors)
        ticks[0] += 1
        if ticks[0] % RADIO_EVERY == 0:
            for p in radio:
                p.publish(data)
        if ticks[0] % DIAGNOSTICS_EVERY == 0:
            clearance_pub.publish(clearance)
    return loop(seconds, tick, measure_from)


def graph_radio(node, agents: int, measure_from: float, seconds: float) -> dict:
    """The radio at 100 Hz (``--topics graph``): takes the 2N radio-rate copies and
    publishes N neighbour arrays of N - 1 rows of 5."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Float64MultiArray
    subs = [node.create_subscription(t, f'{name}{k}', lambda _m: None, qos(), raw=True)
            for k in range(agents) for t, name in ((Odometry, 'rodom'), (PoseStamped, 'rpv'))]
    pubs = [node.create_publisher(Float64MultiArray, f'nb{k}', qos()) for k in range(agents)]
    rows = array(5 * (agents - 1))

    def tick() -> None:
        for sub in subs:
            take(sub)
        for p in pubs:
            p.publish(rows)
    return loop(seconds, tick, measure_from, period=RADIO_EVERY * PERIOD)


def run_role(role: str, index: int, agents: int, seconds: float, priority: int,
             work: str, measure_from: float, topics: str = 'state') -> dict:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray
    rclpy.init()
    node = rclpy.create_node(f'floor_{role}_{index}')
    realtime(priority)
    if topics == 'graph' and role == 'agent':
        step = governor_call() if work == 'kernel' else (lambda: None)
        return graph_agent(node, index, step, measure_from, seconds)
    if topics == 'graph' and role == 'sim':
        out = graph_sim(node, agents, measure_from, seconds)
    elif role == 'radio':
        out = graph_radio(node, agents, measure_from, seconds)
    elif role == 'agent':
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
        streams = [(Odometry, 'odom'), (PoseStamped, 'pv')]
        if topics == 'graph':
            streams += [(Float64MultiArray, 'nb'), (Float64MultiArray, 'diag')]
        subs = [node.create_subscription(t, f'{name}{k}', lambda _m: None, qos(30), raw=True)
                for k in range(agents) for t, name in streams]
        if topics == 'graph':
            subs += [node.create_subscription(Float64MultiArray, name, lambda _m: None,
                                              qos(30), raw=True)
                     for name in ('motors', 'clearance')]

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
    parser.add_argument('--topics', choices=('state', 'graph'), default='state',
                        help="graph: every stream of the graph's process layout at its rate, "
                             'and a radio-like process (state: the odometry and p^v only)')
    parser.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID',
                                                                             107)))
    parser.add_argument('--measure-from', type=float, default=0.0, help=argparse.SUPPRESS)
    parser.add_argument('--role', default='', help=argparse.SUPPRESS)
    parser.add_argument('--index', type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role:
        priority = 0 if args.role == 'recorder' else args.realtime   # the radio's too, as
        # derg_run gives radio_bridge the 500 Hz nodes' priority
        print(json.dumps(run_role(args.role, args.index, args.agents, args.seconds, priority,
                                  args.agent_work, args.measure_from, args.topics)))
        return
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    # every process measures the same window, after the slowest start-up (the package's
    # imports, with --agent-work kernel, take seconds of CPU an agent on two cores)
    measure_from = time.monotonic() + (3.0 + 1.5 * args.agents
                                       if args.agent_work == 'kernel' else 3.0)
    me = [sys.executable, __file__, '--agents', str(args.agents), '--seconds',
          str(args.seconds), '--realtime', str(args.realtime), '--agent-work', args.agent_work,
          '--topics', args.topics, '--measure-from', repr(measure_from)]
    roles = [('sim', 0), ('recorder', 0)] + [('agent', k) for k in range(args.agents)]
    if args.topics == 'graph':
        roles.insert(2, ('radio', 0))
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
          f'(the recorder at normal priority), agent work: {args.agent_work}, topics: '
          f'{args.topics}')
    for role, got in rows.items():
        print(f'  {role:8s}: worst tick share {100 * min(r["tick_share"] for r in got):.1f}%, '
              f'worst p99 period {max(r["p99_ms"] for r in got):.2f} ms, cores median '
              f'{statistics.median(r["cores"] for r in got):.3f} (each: '
              + ', '.join(f'{r["cores"]:.3f}' for r in got) + ')')


if __name__ == '__main__':
    main()
