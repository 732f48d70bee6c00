"""Benchmark: what each reader of a 500 Hz stream costs, the publisher and the reader.

Run: .venv/bin/python benchmarks/bench_readers.py [--topics 9] [--readers 0,1,2,3]
     [--seconds 8] [--take-rate 100] [--domain-id 93]

A stand-alone floor, no package code: one process publishes ``--topics`` PoseStamped
topics at 500 Hz (pre-serialized bytes, no executor, as the nodes' tick threads do), and
``--readers`` other processes each take the newest message of every topic at
``--take-rate`` Hz (serialized, KEEP_LAST 1, never spun: the nodes' polled streams). Printed
per reader count: the publisher's process CPU [cores] and each reader's, and how many
messages each reader took. In the graph, each of sim_world's odometry streams and each
agent's p^v has three readers at 500 Hz (the consumer, radio_bridge and the recorder),
although radio_bridge takes them at the radio's 100 Hz.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import threading
import time

PUBLISH_RATE = 500.0
"""[Hz] The rate of every published topic (the graph's odometry and p^v)."""
SETTLE = 3.0
"""[s] Discovery time before the publisher's CPU is counted."""


def process_cores(start_cpu: float, start_wall: float) -> float:
    """This process's CPU [cores] since (``start_cpu`` [s], ``start_wall`` [s])."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return (r.ru_utime + r.ru_stime - start_cpu) / (time.monotonic() - start_wall)


def paced(rate: float, seconds: float, body) -> None:
    """``body()`` every 1/``rate`` s on absolute deadlines for ``seconds``."""
    period = 1.0 / rate
    end = deadline = time.monotonic()
    end += seconds
    while time.monotonic() < end:
        deadline += period
        wait = deadline - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        body()


def role(kind: str, topics: int, seconds: float, take_rate: float) -> None:
    """One process of the benchmark: ``pub`` or ``read``; prints its figures."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message

    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                     history=HistoryPolicy.KEEP_LAST)
    rclpy.init()
    node = rclpy.create_node(f'bench_readers_{kind}_{os.getpid()}')
    names = [f'/bench_readers/t{k}' for k in range(topics)]
    if kind == 'pub':
        pubs = [node.create_publisher(PoseStamped, name, qos) for name in names]
        data = serialize_message(PoseStamped())
        time.sleep(SETTLE)
        r = resource.getrusage(resource.RUSAGE_SELF)
        cpu, wall = r.ru_utime + r.ru_stime, time.monotonic()

        def publish() -> None:
            for pub in pubs:
                pub.publish(data)
        paced(PUBLISH_RATE, seconds, publish)
        print(f'pub {process_cores(cpu, wall):.4f}', flush=True)
    else:
        subs = [node.create_subscription(PoseStamped, name, lambda _m: None, qos, raw=True)
                for name in names]
        done = threading.Event()                   # the parent closes stdin: stop
        threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
        taken, first, last = 0, None, None
        period = 1.0 / take_rate
        deadline = time.monotonic()
        while not done.is_set():
            deadline += period
            wait = deadline - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            got = 0
            for sub in subs:
                with sub.handle:
                    got += sub.handle.take_message(sub.msg_type, True) is not None
            if got:                    # the figures span the first to the last message
                r = resource.getrusage(resource.RUSAGE_SELF)
                last = (r.ru_utime + r.ru_stime, time.monotonic())
                first = first or last
                taken += got
        cores = ((last[0] - first[0]) / max(last[1] - first[1], 1e-9)
                 if first and last[1] > first[1] else float('nan'))
        print(f'read {cores:.4f} {taken}', flush=True)
    node.destroy_node()
    rclpy.shutdown()


def one_count(readers: int, args: argparse.Namespace) -> tuple[float, list[float], list[int]]:
    """The publisher's cores, each reader's cores and its messages taken, with ``readers``
    reader processes."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(args.domain_id))
    me = [sys.executable, __file__, '--role']
    common = ['--topics', str(args.topics), '--seconds', str(args.seconds),
              '--take-rate', str(args.take_rate)]
    reading = [subprocess.Popen(me + ['read'] + common, env=env, stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True) for _ in range(readers)]
    try:
        pub = subprocess.run(me + ['pub'] + common, env=env, capture_output=True, text=True,
                             timeout=args.seconds + 60, check=True)
        outs = [proc.communicate(input='', timeout=60)[0].split() for proc in reading]
    finally:
        for proc in reading:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return (float(pub.stdout.split()[1]), [float(o[1]) for o in outs],
            [int(o[2]) for o in outs])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--topics', type=int, default=9)
    parser.add_argument('--readers', default='0,1,2,3')
    parser.add_argument('--seconds', type=float, default=8.0)
    parser.add_argument('--take-rate', type=float, default=100.0)
    parser.add_argument('--repeats', type=int, default=1)
    parser.add_argument('--domain-id', type=int, default=93)
    parser.add_argument('--role', choices=('pub', 'read'), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role:
        role(args.role, args.topics, args.seconds, args.take_rate)
        return
    print(f'{args.topics} topics at {PUBLISH_RATE:g} Hz, readers taking at '
          f'{args.take_rate:g} Hz, {args.seconds:g} s a run', flush=True)
    for readers in (int(r) for r in args.readers.split(',')):
        pubs, each = [], []
        for rep in range(args.repeats):
            pub, cores, taken = one_count(readers, args)
            pubs.append(pub)
            each.extend(cores)
            print(f'  {readers} readers, run {rep}: publisher {pub:.3f} cores, readers '
                  f'{", ".join(f"{c:.3f}" for c in cores) or "-"} cores, took '
                  f'{", ".join(map(str, taken)) or "-"}', flush=True)
        print(f'{readers} readers: publisher median {statistics.median(pubs):.3f} cores'
              + (f', a reader median {statistics.median(each):.3f} cores' if each else ''),
              flush=True)


if __name__ == '__main__':
    main()
