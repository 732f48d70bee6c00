"""Benchmark: what one rclpy take or publish costs a 500 Hz node, by the readers it has.

Run: .venv/bin/python benchmarks/bench_dds_ops.py [--seconds 8] [--readers 0,1,2]
     [--domain-id N]

No package code: a stand-alone floor for derg_agent's tick outside the executor. A source
process publishes nav_msgs/Odometry at 500 Hz (pre-serialized). The measured process
takes the newest odometry raw from a KEEP_LAST 1 reader (as ``PolledStream`` does), takes
twice from readers that nothing publishes on (derg_agent's neighbour and goal readers
between their messages), and publishes one pre-serialized PoseStamped (its p^v), every
2 ms on absolute deadlines, never spun. ``--readers`` runs it with that many other
processes subscribed to the PoseStamped, each taking it at 500 Hz (sim_world and the
recorder are p^v's readers in the graph). Prints, per run, the median wall time of each
call [us], the tick thread's CPU per tick and the whole process's CPU (Python, rclpy and
Fast DDS's own threads) [cores].
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

PERIOD = 0.002


def qos(depth: int = 1):
    """Best effort, KEEP_LAST ``depth``: the nodes' state streams (derg_msgs_py.qos)."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                      history=HistoryPolicy.KEEP_LAST)


def take(sub) -> bytes | None:
    """The newest serialized message of a never-spun raw subscription, or None."""
    with sub.handle:
        got = sub.handle.take_message(sub.msg_type, True)
    return None if got is None else got[0]


def paced(seconds: float, body) -> None:
    """``body()`` every :data:`PERIOD` on absolute deadlines for ``seconds``."""
    start = time.monotonic()
    k = 0
    while True:
        k += 1
        deadline = start + k * PERIOD
        if deadline - start > seconds:
            return
        pause = deadline - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        body()


def stopped(run) -> None:
    """``run()`` until it ends or the process is told to stop (SIGTERM: rclpy's handler
    shuts the context down, and the next take or publish raises)."""
    import rclpy
    try:
        run()
    except Exception:               # noqa: BLE001 - rclpy's errors after its shutdown
        if rclpy.ok():
            raise
    finally:
        rclpy.try_shutdown()


def source(seconds: float) -> None:
    """Publish Odometry at 500 Hz."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    rclpy.init()
    node = rclpy.create_node('dds_ops_source')
    pub = node.create_publisher(Odometry, 'odom', qos())
    data = serialize_message(Odometry())
    stopped(lambda: paced(seconds, lambda: pub.publish(data)))


def reader(seconds: float) -> None:
    """Take the PoseStamped at 500 Hz, raw, never spun."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    rclpy.init()
    node = rclpy.create_node('dds_ops_reader')
    sub = node.create_subscription(PoseStamped, 'pv', lambda _m: None, qos(), raw=True)

    stopped(lambda: paced(seconds, lambda: take(sub)))


def measured(seconds: float) -> dict[str, float]:
    """The agent-like loop; per-call medians [us] and CPU figures."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray
    rclpy.init()
    node = rclpy.create_node('dds_ops_agent')
    odom = node.create_subscription(Odometry, 'odom', lambda _m: None, qos(), raw=True)
    empty = [node.create_subscription(Float64MultiArray, f'quiet{k}', lambda _m: None,
                                      qos(), raw=True) for k in range(2)]
    pub = node.create_publisher(PoseStamped, 'pv', qos())
    data = serialize_message(PoseStamped())
    times: dict[str, list[float]] = {'take odometry': [], 'take empty': [], 'publish': []}
    taken = [0]

    def tick() -> None:
        t0 = time.perf_counter()
        if take(odom) is not None:
            taken[0] += 1
        t1 = time.perf_counter()
        for sub in empty:
            take(sub)
        t2 = time.perf_counter()
        pub.publish(data)
        t3 = time.perf_counter()
        times['take odometry'].append(t1 - t0)
        times['take empty'].append((t2 - t1) / len(empty))
        times['publish'].append(t3 - t2)

    paced(1.0, tick)                              # discovery, first messages
    for v in times.values():
        v.clear()
    taken[0] = 0
    cpu0, thread0, wall0 = time.process_time(), time.thread_time(), time.monotonic()
    paced(seconds, tick)
    cpu, thread = time.process_time() - cpu0, time.thread_time() - thread0
    wall = time.monotonic() - wall0
    ticks = len(times['publish'])
    out = {name: 1e6 * statistics.median(v) for name, v in times.items()}
    out.update({'tick thread us a tick': 1e6 * thread / ticks, 'process cores': cpu / wall,
                'odometry taken': taken[0] / ticks})
    rclpy.shutdown()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=8.0)
    parser.add_argument('--readers', default='0,1,2')
    parser.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID',
                                                                             103)))
    parser.add_argument('--role', default='', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == 'source':
        source(args.seconds)
        return
    if args.role == 'reader':
        reader(args.seconds)
        return
    if args.role == 'measured':
        print(json.dumps(measured(args.seconds)))
        return
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    me = [sys.executable, __file__, '--seconds']
    print(f'bench_dds_ops: {args.seconds:g} s a run; medians of every call [us]')
    for count in (int(c) for c in args.readers.split(',')):
        life = str(args.seconds + 8.0)
        helpers = [subprocess.Popen(me + [life, '--role', 'source'], env=env)]
        helpers += [subprocess.Popen(me + [life, '--role', 'reader'], env=env)
                    for _ in range(count)]
        time.sleep(2.0)
        try:
            got = subprocess.run(me + [str(args.seconds), '--role', 'measured'], env=env,
                                 capture_output=True, text=True, timeout=args.seconds + 60)
        finally:
            for p in helpers:
                p.terminate()
            for p in helpers:
                p.wait(timeout=20)
        if got.returncode != 0:
            raise SystemExit(f'bench_dds_ops: the measured process failed:\n{got.stderr}')
        row = json.loads(got.stdout.strip().splitlines()[-1])
        print(f'  {count} p^v readers: ' + ', '.join(
            f'{name} {value:.3f}' if 'cores' in name or 'taken' in name
            else f'{name} {value:.1f}' for name, value in row.items()))


if __name__ == '__main__':
    main()
