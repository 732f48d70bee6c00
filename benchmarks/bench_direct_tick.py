"""Benchmark: derg_agent's tick with rclpy's take and publish beside the same tick with
rcl's take and publish inside the compiled call (``tick_direct``), in one process.

Run: .venv/bin/python benchmarks/bench_direct_tick.py [--scenario fig13] [--agent 5]
     [--ticks 3000] [--repeats 5] [--cold-mb 0] [--domain-id N]

One agent of the scenario is built as derg_agent builds it, with its real rclpy
subscription and publishers; a second node of the process publishes its odometry (at
rest at its start, stamped now) before each tick and subscribes to its p^v and radio copy,
so that each publish is delivered. Each repeat runs ``--ticks`` ticks with rclpy's calls
(the fused tick, ``tick_agents``) and then as many with the direct path (``go_direct``),
and prints the wall time and the thread's CPU time of one tick (µs, medians over the
repeat's ticks), and their ratio. ``--cold-mb`` > 0: before each tick, untimed, read a
buffer of that many MB, so that each tick starts with cold caches, as one among a dozen
processes on two cores.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def flight(agent, source, publisher, ticks: int, scratch) -> tuple[float, float]:
    """``ticks`` ticks of ``agent``, each after one odometry; medians of the tick's wall
    and thread time [µs]."""
    import numpy as np

    from derg_msgs_py.stream_codecs import odometry_values
    from derg_ros.core.model import hover_state
    values = odometry_values(hover_state(agent.starts[agent.agent_id]))
    walls, cpus = [], []
    for _ in range(ticks):
        publisher.publish(agent.odom_codec.encode(values, time.time()))
        time.sleep(0.002)
        if scratch is not None:
            scratch.sum()
        begin, cpu = time.perf_counter(), time.thread_time()
        agent.tick()
        cpus.append(time.thread_time() - cpu)
        walls.append(time.perf_counter() - begin)
        for _ in range(4):                  # untimed: the p^v and its radio copy heard
            source.spin_once(timeout_sec=0)
    return 1e6 * float(np.median(walls)), 1e6 * float(np.median(cpus))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default='fig13')
    parser.add_argument('--agent', type=int, default=5)
    parser.add_argument('--ticks', type=int, default=3000)
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--cold-mb', type=float, default=0.0)
    parser.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID',
                                                                             '90')))
    args = parser.parse_args()
    import numpy as np
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile

    from derg_msgs_py import agent_namespace, odom_topic, pv_topic, radio_pv_topic
    from derg_msgs_py.qos import STATE_QOS
    from derg_ros.nodes.derg_agent import AgentNode

    rclpy.init(domain_id=args.domain_id)
    scenario = ROOT / 'config' / 'scenarios' / f'{args.scenario}.yaml'
    agent = AgentNode(namespace=agent_namespace(args.agent), parameter_overrides=[
        Parameter('id', value=args.agent), Parameter('scenario', value=str(scenario))])
    agent.compile_tick()
    agent.destroy_timer(agent.tick_timer)
    node = Node('bench_direct_tick_source')
    publisher = node.create_publisher(Odometry, odom_topic(args.agent), STATE_QOS)
    deep = QoSProfile(depth=10, reliability=STATE_QOS.reliability)
    received = [0]

    def heard(_msg: PoseStamped) -> None:
        received[0] += 1
    node.create_subscription(PoseStamped, pv_topic(args.agent), heard, deep)
    node.create_subscription(PoseStamped, radio_pv_topic(args.agent), lambda _m: None, deep)
    source = SingleThreadedExecutor()
    source.add_node(node)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not (publisher.get_subscription_count() and
                                               agent.pv_pub.get_subscription_count()):
        source.spin_once(timeout_sec=0.02)
    scratch = np.ones(int(args.cold_mb * 2 ** 20 / 8)) if args.cold_mb > 0 else None
    print(f'bench_direct_tick: {args.scenario} agent {args.agent}, {args.ticks} ticks a '
          f'repeat, {args.repeats} repeats, cold {args.cold_mb:g} MB; µs a tick (wall, CPU)')
    rows = []
    flight(agent, source, publisher, 100, scratch)           # the first odometry, warm-up
    for repeat in range(args.repeats):
        rclpy_path = flight(agent, source, publisher, args.ticks, scratch)
        agent.go_direct()
        if agent.direct is None:
            raise SystemExit('bench_direct_tick: the direct path is not available here')
        fused, heard = agent.fused.fused, received[0]
        direct = flight(agent, source, publisher, args.ticks, scratch)
        agent.leave_direct()
        rows.append((rclpy_path, direct))
        print(f'  run {repeat}: rclpy calls {rclpy_path[0]:6.1f} {rclpy_path[1]:6.1f} | '
              f'direct {direct[0]:6.1f} {direct[1]:6.1f} | CPU ratio '
              f'{direct[1] / rclpy_path[1]:.2f} | direct ticks fused '
              f'{agent.fused.fused - fused}, p^v heard {received[0] - heard}', flush=True)
    medians = [statistics.median(r[k][j] for r in rows) for k in (0, 1) for j in (0, 1)]
    print(f'median: rclpy calls wall {medians[0]:.1f} CPU {medians[1]:.1f} us; direct wall '
          f'{medians[2]:.1f} CPU {medians[3]:.1f} us; CPU ratio {medians[3] / medians[1]:.2f}')
    agent.destroy_node()
    node.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main()
