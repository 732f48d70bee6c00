"""``derg_warm``: fill numba's cache with every kernel the 500 Hz nodes and the radio call in
their tick, so that no node compiles at its start (``ros2 run derg_ros derg_warm`` once
after ``colcon build``; the set-up scripts run it too).

Builds sim_world, radio_bridge and derg_swarm for a few scenarios in one process (goal and
teleop mode, the shared points with and without velocities, one agent alone) and runs each
node's ``compile_tick``, as ``run_node`` does before it says ready. Nothing is published;
DDS stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless set). The
cache is the one the nodes use: beside the installed sources when they are writable, else
numba's per-user cache (``~/.cache/numba`` or ``NUMBA_CACHE_DIR``). A warm cache only
loads: a few seconds.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

WARM_CASES = (
    ('swarm3', []),
    ('swarm3', ['-p', 'filter:=cbf_di', '-p', 'policy:=decentralized', '-p',
                'velocities:=true']),
    ('fig11', []),
    ('fig8', []),
)
"""(scenario, ROS arguments): the kinds of tick there are (a batched swarm, a swarm
sharing velocities, a teleop formation, one agent)."""


def warm(*, quiet: bool = False) -> int:
    """Compile (or load) every case's tick; returns how many compiled functions the
    nodes' ticks hold."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
    import rclpy

    from derg_ros.config.files import config_dir
    from derg_ros.core.compiled import compiled_signatures, uncached_functions
    from derg_ros.nodes.derg_swarm import SwarmHost
    from derg_ros.nodes.radio_bridge import RadioBridge
    from derg_ros.nodes.sim_world import SimWorld
    from derg_ros.nodes.tick_thread import compile_before_ready

    if not quiet:
        print(f'derg_warm: {uncached_functions()} compiled functions lack a copy in '
              "numba's cache; compiling the nodes' ticks", flush=True)
    for name, extra in WARM_CASES:
        path = config_dir() / 'scenarios' / f'{name}.yaml'
        rclpy.init(args=['derg_warm', '--ros-args', '--log-level', 'error', '-p',
                         f'scenario:={path}', *extra])
        try:
            nodes = [SimWorld(), SwarmHost()]
            if name != 'fig8':
                nodes.append(RadioBridge())
            for node in nodes:
                compile_before_ready(node)
            for node in nodes:
                node.destroy_node()
        finally:
            rclpy.try_shutdown()
    return sum(compiled_signatures().values())


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``derg_warm``: every option with its default and help
    (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='derg_warm', description=__doc__.splitlines()[0])
    parser.add_argument('--quiet', action='store_true', help='print only the last line')
    parser.epilog = (
        "Compiles every kernel of the nodes' ticks into numba's cache (the nodes' own "
        'cache: beside writable installed sources, else `~/.cache/numba` or '
        '`NUMBA_CACHE_DIR`), so that no node compiles at its start; about a minute on a '
        'fresh install, a few seconds when warm; the set-up scripts run it.')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Command line: ``derg_warm [--quiet]``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    start = time.perf_counter()
    count = warm(quiet=args.quiet)
    print(f"derg_warm: numba cache: {count} compiled functions of the nodes' ticks ready in "
          f'{time.perf_counter() - start:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
