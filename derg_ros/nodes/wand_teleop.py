"""``wand_teleop``: publishes ``/wand/pose`` at 100 Hz, scripted or from the keyboard.

- ``wand_teleop --scenario scenarios/fig11.yaml``: the scenario's wand path, t from start;
- ``wand_teleop --keyboard --start 0.9 -0.25 1.0``: w/s move x, a/d y, r/f z by ``--step``
  metres; q quits. Needs a terminal.
"""

from __future__ import annotations

import argparse
import select
import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.utilities import remove_ros_args

from derg_msgs_py import WAND_TOPIC
from derg_msgs_py.codecs import pose_from_reference
from derg_msgs_py.qos import WAND_QOS
from derg_ros.config.files import resolve_config
from derg_ros.config.scenario import load_scenario
from derg_ros.core.checks import ConfigError
from derg_ros.core.teleop import WAND_RATE
from derg_ros.nodes.graph_node import GraphNode
from derg_ros.nodes.lifecycle import (
    PLAYER_SETTLE,
    PLAYER_WAIT,
    PLAYING,
    init_ros,
    now_seconds,
    unmatched_after,
)
from derg_ros.nodes.status import StatusPublisher
from derg_ros.nodes.teardown import StopRequest, bounded_teardown

KEYS = {'w': (0, 1.0), 's': (0, -1.0), 'a': (1, 1.0), 'd': (1, -1.0), 'r': (2, 1.0),
        'f': (2, -1.0)}


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``wand_teleop``: every option with its default and help
    (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='wand_teleop', description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument('--scenario', help='scenario YAML with a wand block')
    group.add_argument('--keyboard', action='store_true')
    parser.add_argument('--start', type=float, nargs=3, default=[0.0, 0.0, 1.0])
    parser.add_argument('--step', type=float, default=0.1, help='keyboard step [m]')
    parser.add_argument('--duration', type=float, default=None, help='stop after [s]')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``wand_teleop``."""
    argv = sys.argv if argv is None else argv
    parser = build_parser()
    args = parser.parse_args(remove_ros_args(argv)[1:])
    stop = StopRequest().install()   # a Ctrl-C while the scenario loads is a clean stop too
    wand = None
    if args.scenario:
        try:
            wand = load_scenario(resolve_config(args.scenario)).wand
        except ConfigError as exc:
            print(f'wand_teleop: {exc}', file=sys.stderr)
            return 2
        if wand is None:
            print(f'wand_teleop: {args.scenario} has no wand block', file=sys.stderr)
            return 2
    elif not sys.stdin.isatty():
        print('wand_teleop: --keyboard needs a terminal', file=sys.stderr)
        return 2
    if stop.signum is not None:
        return 0
    init_ros(argv, stop)      # Ctrl-C / SIGTERM end the loop between two publishes
    node = GraphNode('wand_teleop')
    pub = node.create_publisher(PoseStamped, WAND_TOPIC, WAND_QOS)
    status = StatusPublisher(node)   # made now: its discovery, too, falls before t = 0
    position = np.array(args.start, dtype=float)
    if wand is not None:         # scripted: once a reader is matched, the graph settles
        unmatched_after({WAND_TOPIC: pub}, timeout=PLAYER_WAIT, stop=stop)
        stop.sleep(PLAYER_SETTLE)
    node.get_logger().info(PLAYING)
    status.say('playing')                  # derg_run's scenario time 0
    start = time.monotonic()
    old_tty = None
    try:
        if args.keyboard:
            import termios
            import tty
            old_tty = termios.tcgetattr(sys.stdin)
            tty.setcbreak(sys.stdin.fileno())
            print('w/s: x, a/d: y, r/f: z, q: quit', file=sys.stderr)
        while rclpy.ok() and stop.signum is None:
            t = time.monotonic() - start
            if args.duration is not None and t > args.duration:
                break
            if wand is not None:
                position = wand.position_at(t)
            elif select.select([sys.stdin], [], [], 0.0)[0]:
                key = sys.stdin.read(1)
                if key == 'q':
                    break
                if key in KEYS:
                    axis, sign = KEYS[key]
                    position[axis] += sign * args.step
            stamp = now_seconds(node)
            pub.publish(pose_from_reference(np.array([*position, 0.0]), stamp))
            time.sleep(max(0.0, 1.0 / WAND_RATE - (time.monotonic() - start - t)))
    except KeyboardInterrupt:
        pass
    finally:
        if old_tty is not None:
            import termios
            termios.tcsetattr(sys.stdin, termios.TCSADRAIN, old_tty)
        bounded_teardown(node, stop)
    return 0


if __name__ == '__main__':
    sys.exit(main())
