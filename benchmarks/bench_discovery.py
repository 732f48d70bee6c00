"""Benchmark: how long a process that joins the graph takes to see a running node, with no
package code (plain rclpy nodes), under each Fast DDS profile.

Run: .venv/bin/python benchmarks/bench_discovery.py [--runs 10] [--profiles none,shm]
     [--domain-id N]

A plain rclpy node runs (``--role running``); then, ``--runs`` times, a fresh process
(``--role joining``) makes a node and polls the graph until it lists the running one, and
prints the milliseconds from its node's creation. Profiles: ``none`` (Fast DDS's defaults:
a participant announces itself every 3 s), ``shm`` (config/fastdds_shm.xml, which derg_run
gives its nodes: shared memory, UDP on loopback, an announcement every 0.5 s). Both the
running and the joining process get the profile. This is the floor under a ros2 tool's
first answer and under an agent's duplicate check (``lifecycle.DuplicateWatch``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROFILES = {'none': None, 'shm': ROOT / 'config' / 'fastdds_shm.xml'}


def role(name: str) -> None:
    """``running``: a node that spins until killed; ``joining``: the milliseconds until
    the graph lists the running node."""
    import rclpy
    from rclpy.node import Node
    rclpy.init()
    if name == 'running':
        node = Node('running')
        print('up', flush=True)
        while True:
            rclpy.spin_once(node, timeout_sec=0.1)
    t0 = time.monotonic()
    node = Node('joining')
    while ('running', '/') not in node.get_node_names_and_namespaces():
        if time.monotonic() - t0 > 30:
            raise SystemExit('the running node was not discovered in 30 s')
        time.sleep(0.005)
    print(f'{1e3 * (time.monotonic() - t0):.0f}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=10)
    parser.add_argument('--profiles', default='none,shm')
    parser.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID',
                                                                             109)))
    parser.add_argument('--role', default='', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role:
        role(args.role)
        return
    for name in args.profiles.split(','):
        env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id),
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
        if PROFILES[name] is not None:
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(PROFILES[name])
        me = [sys.executable, __file__]
        running = subprocess.Popen(me + ['--role', 'running'], env=env,
                                   stdout=subprocess.PIPE, text=True)
        try:
            running.stdout.readline()
            time.sleep(1.0)
            runs = []
            for _ in range(args.runs):
                out = subprocess.run(me + ['--role', 'joining'], env=env, check=True,
                                     capture_output=True, text=True, timeout=60)
                runs.append(float(out.stdout.strip()))
        finally:
            running.kill()
            running.wait()
        print(f'profile {name}: a joining process saw the running node after [ms] '
              + ' '.join(f'{r:.0f}' for r in runs)
              + f'; median {statistics.median(runs):.0f}, max {max(runs):.0f}')


if __name__ == '__main__':
    main()
