"""Fill numba's cache with every kernel the 500 Hz nodes and the radio call in their tick,
so that a fresh checkout's first run compiles nothing (``scripts/setup_venv.sh`` runs it).

Builds sim_world, radio_bridge and derg_swarm for a few scenarios in one process (goal and
teleop mode, the shared points with and without velocities, one agent alone) and runs each
node's ``compile_tick``, as ``run_node`` does before it says ready. Nothing is published;
DDS stays on this machine. A warm cache only loads: a few seconds.

    .venv/bin/python scripts/fill_cache.py
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))        # this checkout's package (a worktree's too), not an install
CASES = (
    ('swarm3', []),
    ('swarm3', ['-p', 'filter:=cbf_di', '-p', 'policy:=decentralized', '-p',
                'velocities:=true']),
    ('fig11', []),
    ('fig8', []),
)
"""(scenario, ROS arguments): the kinds of tick there are (a batched swarm, a swarm
sharing velocities, a teleop formation, one agent)."""


def main() -> int:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))   # as env.sh
    import rclpy

    from derg_ros.compiled import compiled_signatures
    from derg_ros.nodes.derg_swarm import SwarmHost
    from derg_ros.nodes.lifecycle import compile_before_ready
    from derg_ros.nodes.radio_bridge import RadioBridge
    from derg_ros.nodes.sim_world import SimWorld

    start = time.perf_counter()
    for name, extra in CASES:
        path = ROOT / 'config' / 'scenarios' / f'{name}.yaml'
        rclpy.init(args=['fill_cache', '--ros-args', '--log-level', 'error', '-p',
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
    count = sum(compiled_signatures().values())
    print(f"numba cache: {count} compiled functions of the nodes' ticks ready in "
          f'{time.perf_counter() - start:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
