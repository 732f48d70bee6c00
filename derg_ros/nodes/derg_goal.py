"""``derg_goal``: send goals to agents.

- ``derg_goal --id 3 --position 1.0 0.5 1.2 [--yaw-deg 90]``: one goal on ``/cf3/goal``;
- ``derg_goal --formation formation.yaml``: a whole formation, a YAML list
  ``goals: [{id: 1, position: [x, y, z], yaw_deg: 0}, ...]``;
- ``derg_goal --play scenario.yaml``: the scenario's timed goals, t measured from start.

Goals go out reliable and transient local, after the agent's subscription is matched, and
are repeated every second (an agent applies a repeated goal once), so a subscriber whose side
of discovery finished late still gets them.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.utilities import remove_ros_args

from derg_msgs_py import goal_topic
from derg_msgs_py.codecs import pose_from_reference
from derg_msgs_py.qos import GOAL_PUB_QOS
from derg_ros.config.files import load_yaml, resolve_config
from derg_ros.config.scenario import load_scenario
from derg_ros.core.checks import ConfigError, check_float, check_vector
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

REPEAT_PERIOD = 1.0
"""Current goals are published again every this many seconds [s]."""


def parse_formation(path: str) -> list[tuple[int, np.ndarray]]:
    """[(id, r (4,))] of a formation file; ConfigError names a bad field."""
    data = load_yaml(resolve_config(path))
    goals = data.get('goals') if isinstance(data, dict) else None
    if not isinstance(goals, list) or not goals:
        raise ConfigError(f'{path}: goals: expected a non-empty list of {{id, position}}')
    out = []
    for k, g in enumerate(goals):
        where = f'goals[{k}]'
        if not isinstance(g, dict) or 'id' not in g or 'position' not in g:
            raise ConfigError(f'{where}: expected a mapping with id and position')
        if isinstance(g['id'], bool) or not isinstance(g['id'], int) or g['id'] < 0:
            raise ConfigError(f'{where}.id: expected a non-negative integer, got {g["id"]!r}')
        yaw = math.radians(check_float(g.get('yaw_deg', 0.0), f'{where}.yaw_deg'))
        out.append((g['id'], np.array([*check_vector(g['position'], f'{where}.position'),
                                       yaw])))
    return out


class GoalSender(GraphNode):
    """Publishes goals to /cf{i}/goal."""

    def __init__(self) -> None:
        super().__init__('derg_goal')
        self.pubs: dict[int, object] = {}

    def publisher(self, agent_id: int):
        """The goal publisher of one agent."""
        if agent_id not in self.pubs:
            self.pubs[agent_id] = self.create_publisher(PoseStamped, goal_topic(agent_id),
                                                        GOAL_PUB_QOS)
        return self.pubs[agent_id]

    def wait_for_agents(self, ids: list[int], timeout: float,
                        stop: StopRequest | None = None) -> list[int]:
        """Wait until every agent's goal subscription is matched (or a stop signal); returns
        those missing (:func:`~derg_ros.nodes.lifecycle.unmatched_after`)."""
        return unmatched_after({i: self.publisher(i) for i in ids}, timeout=timeout, stop=stop)

    def send(self, agent_id: int, r: np.ndarray) -> None:
        """Publish one goal (not logged: a log line costs 1-30 ms, see :meth:`log_sent`)."""
        self.publisher(agent_id).publish(pose_from_reference(r, now_seconds(self)))

    def log_sent(self, agent_id: int, r: np.ndarray) -> None:
        """Say which goal went out."""
        self.get_logger().info(f'/cf{agent_id}/goal <- {np.round(r, 3).tolist()}')


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``derg_goal``: every option with its default and help
    (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='derg_goal', description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument('--id', type=int, help='agent id (with --position)')
    group.add_argument('--formation', help='YAML file of goals')
    group.add_argument('--play', help='scenario YAML whose timed goals are played')
    parser.add_argument('--position', type=float, nargs=3, metavar=('X', 'Y', 'Z'))
    parser.add_argument('--yaw-deg', type=float, default=0.0)
    parser.add_argument('--wait', type=float, default=PLAYER_WAIT, help='wait for agents [s]')
    parser.add_argument('--linger', type=float, default=3.0,
                        help='keep repeating the goals this long after the last [s] '
                             '(--play repeats them until stopped)')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_goal``."""
    argv = sys.argv if argv is None else argv
    parser = build_parser()
    args = parser.parse_args(remove_ros_args(argv)[1:])
    stop = StopRequest().install()   # a Ctrl-C while the scenario loads is a clean stop too
    try:
        if args.id is not None:
            if args.position is None:
                parser.error('--id needs --position X Y Z')
            r = np.array([*args.position, math.radians(args.yaw_deg)])
            if not np.all(np.isfinite(r)):
                parser.error(f'goal {r.tolist()} is not finite')
            schedule = [(0.0, args.id, r)]
        elif args.formation:
            schedule = [(0.0, i, r) for i, r in parse_formation(args.formation)]
        else:
            scenario = load_scenario(resolve_config(args.play))
            schedule = sorted(((g.t, a.id, np.array([*g.position, g.yaw]))
                               for a in scenario.agents for g in a.goals),
                              key=lambda e: e[0])
    except ConfigError as exc:
        print(f'derg_goal: {exc}', file=sys.stderr)
        return 2
    if stop.signum is not None:
        return 0
    init_ros(argv, stop)      # Ctrl-C / SIGTERM end the loop between two publishes
    node = GoalSender()
    status = StatusPublisher(node)   # made now: its discovery, too, falls before t = 0
    try:
        ids = sorted({i for _, i, _ in schedule})
        missing = node.wait_for_agents(ids, args.wait, stop)
        if missing:
            node.get_logger().warning(f'no agent listening on {[goal_topic(i) for i in missing]}'
                                      f' after {args.wait:g} s; sending anyway')
        if args.play:
            stop.sleep(PLAYER_SETTLE)       # the graph's own stall at our arrival: before t = 0
        node.get_logger().info(PLAYING)
        status.say('playing')                  # derg_run's scenario time 0
        start = time.monotonic()
        current: dict[int, np.ndarray] = {}
        last_repeat = time.monotonic()
        pending = list(schedule)
        linger_end = None
        while stop.signum is None:
            now = time.monotonic() - start
            sent = []
            while pending and pending[0][0] <= now:
                _, agent_id, r = pending.pop(0)
                current[agent_id] = r
                node.send(agent_id, r)
                sent.append(agent_id)
            for agent_id in sent:     # logged after all are out: a log line costs 1-30 ms
                node.log_sent(agent_id, current[agent_id])
            if not pending and linger_end is None:
                linger_end = time.monotonic() + (math.inf if args.play else args.linger)
            if linger_end is not None and time.monotonic() >= linger_end:
                break
            if time.monotonic() - last_repeat >= REPEAT_PERIOD:
                # repeat the current goals: a reader that matched late still gets them (the
                # agent applies a repeated goal once)
                for agent_id, r in current.items():
                    node.send(agent_id, r)
                last_repeat = time.monotonic()
            time.sleep(0.01)
    except KeyboardInterrupt:
        pass
    finally:
        bounded_teardown(node, stop)
    return 0


if __name__ == '__main__':
    sys.exit(main())
