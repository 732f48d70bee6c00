"""``derg_recorder``: records the derg_ros topics of a swarm to an MCAP file.

``ros2 run derg_ros derg_recorder --ros-args -p scenario:=scenarios/fig13.yaml
-p output:=run.mcap``

Every topic of every agent (odometry, p^v, goals, neighbour data, diagnostics), the wand and
the motor voltages; with ``-p states:=radio`` the odometry and p^v at the radio's rate
(their ``/cf{i}/radio/*`` copies) instead of 500 Hz. Readers are drained at ``rate`` (no
callback per 500 Hz message) with a history deep enough for the gap between drains, and the
serialized messages are written as they came off the wire, stamped with their receive time.

Every ``status_period`` seconds it logs one ``status:`` line (``derg_run`` prints them):
seconds since the first goal or wand pose, the odometry's arrival rate against 500 Hz,
how many agents are within 0.1 m of their goal, the smallest pair distance so far (agents'
metric: sim_world's minimum over every physics step, ``/sim_world/clearance``; without
sim_world, the newest positions of each drain, marked ``sampled``) and how many agents
hold.
"""

from __future__ import annotations

import importlib.util
import math
import sys
import time
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from derg_msgs_py import (
    CLEARANCE_TOPIC,
    MOTORS_TOPIC,
    STATE_RATES,
    WAND_TOPIC,
    body_frame,
    diagnostics_topic,
    goal_topic,
    neighbours_topic,
    odom_topic,
    pv_topic,
    radio_odom_topic,
    radio_pv_topic,
)
from derg_msgs_py.codecs import CLEARANCE_FIELDS, DIAGNOSTIC_FIELDS
from derg_msgs_py.fixed_layout import diagnostics_codec, odometry_codec, pose_codec
from derg_msgs_py.mcap_log import McapLog
from derg_msgs_py.mcap_read import write_bag_metadata
from derg_msgs_py.qos import keep_last
from derg_msgs_py.stream_codecs import decode_odometry, decode_reference
from derg_ros.config.files import resolve_config
from derg_ros.config.scenario import Scenario, load_scenario
from derg_ros.core.checks import ConfigError
from derg_ros.nodes.lifecycle import run_node
from derg_ros.nodes.parameters import BOOLEAN, SCENARIO_PATH, describe
from derg_ros.nodes.streams import PolledStream, PollingNode
from derg_ros.sim.batch import pair_distances

TYPE_NAMES = {Odometry: 'nav_msgs/msg/Odometry', PoseStamped: 'geometry_msgs/msg/PoseStamped',
              Float64MultiArray: 'std_msgs/msg/Float64MultiArray'}


def recorded_topics(ids: list[int], *, states: str = 'full') -> list[tuple[str, type, bool]]:
    """(topic, type, reliable) of everything a swarm run records; the odometry and p^v at
    the rate ``states`` names (:data:`STATE_RATES`)."""
    if states not in STATE_RATES:
        raise ConfigError(f'states: expected one of {list(STATE_RATES)}, got {states!r}')
    odom, pv = (odom_topic, pv_topic) if states == 'full' else (radio_odom_topic,
                                                                radio_pv_topic)
    out = [(WAND_TOPIC, PoseStamped, False), (MOTORS_TOPIC, Float64MultiArray, False),
           (CLEARANCE_TOPIC, Float64MultiArray, True)]
    for i in ids:
        out += [(odom(i), Odometry, False), (pv(i), PoseStamped, False),
                (goal_topic(i), PoseStamped, True),
                (neighbours_topic(i), Float64MultiArray, False),
                (diagnostics_topic(i), Float64MultiArray, False)]
    return out


AT_GOAL = 0.1
"""An agent this close to its goal [m] counts as at it in the status line."""


class RunStatus:
    """What the status line says, from the newest messages of each drain."""

    def __init__(self, scenario: Scenario, *, states: str = 'full') -> None:
        ids = [a.id for a in scenario.agents]
        self.index = {i: k for k, i in enumerate(ids)}
        self.cylinder = scenario.agents_are_cylinders
        self.nominal = 1.0 / scenario.erg.dt if states == 'full' else scenario.radio.rate
        self.codecs = {i: odometry_codec(body_frame(i)) for i in ids}
        self.pose = pose_codec()
        self.diag = diagnostics_codec()
        self.hold_at = DIAGNOSTIC_FIELDS.index('hold')
        self.delta_at = DIAGNOSTIC_FIELDS.index('delta')
        self.ids = ids
        self.position = np.full((len(ids), 3), np.nan)
        self.pv = np.full((len(ids), 3), np.nan)
        self.delta = np.full(len(ids), np.nan)
        self.goal = np.full((len(ids), 3), np.nan)
        self.hold = np.zeros(len(ids), dtype=bool)
        self.odom_count = 0
        self.smallest = math.inf
        """Smallest pair distance of the newest positions of each drain [m]."""
        self.flown = math.inf
        """Smallest pair distance of sim_world's windows [m] (+inf before the first)."""
        self.started: float | None = None
        self.kind: dict[str, tuple[str, int]] = {}
        for i in ids:
            self.kind[odom_topic(i)] = self.kind[radio_odom_topic(i)] = ('odom', i)
            self.kind[goal_topic(i)] = ('goal', i)
            self.kind[diagnostics_topic(i)] = ('diag', i)
            self.kind[pv_topic(i)] = self.kind[radio_pv_topic(i)] = ('pv', i)
        self.kind[WAND_TOPIC] = ('wand', -1)
        self.kind[CLEARANCE_TOPIC] = ('clearance', -1)

    def take(self, topic: str, batch: list[tuple[bytes, int]]) -> None:
        """Note the newest message of one topic's drained batch (malformed ones are the
        agents' business, not the status line's: skipped)."""
        kind, i = self.kind.get(topic, ('', -1))
        if not batch or not kind:
            return
        data = batch[-1][0]
        try:
            if kind == 'clearance':            # every window of the batch: each is a minimum
                for window, _ in batch:
                    pair = deserialize_message(window, Float64MultiArray).data
                    if len(pair) == len(CLEARANCE_FIELDS) and pair[1] < self.flown:
                        self.flown = float(pair[1])
            elif kind == 'odom':
                self.odom_count += len(batch)
                self.position[self.index[i]] = decode_odometry(data, self.codecs[i])[0][:3]
            elif kind == 'goal':
                self.goal[self.index[i]] = decode_reference(data, self.pose)[0][:3]
            elif kind == 'pv':
                self.pv[self.index[i]] = decode_reference(data, self.pose)[0][:3]
            elif kind == 'diag':
                values = self.diag.decode(data)[0]
                self.hold[self.index[i]] = values[self.hold_at] != 0
                self.delta[self.index[i]] = values[self.delta_at]
        except (ValueError, TypeError, IndexError, RuntimeError):  # rclpy's RMWError too
            return
        if kind in ('goal', 'wand') and self.started is None:
            self.started = time.monotonic()

    def after_drain(self) -> None:
        """Update the smallest pair distance with the newest positions (only while no
        sim_world window has come: the status line shows the windows' minimum then)."""
        if (not math.isfinite(self.flown) and np.all(np.isfinite(self.position))
                and len(self.position) > 1):
            self.smallest = min(self.smallest, float(pair_distances(self.position,
                                                                    self.cylinder)))

    def line(self, period: float) -> str:
        """The status line, and restart the odometry count."""
        t = 0.0 if self.started is None else time.monotonic() - self.started
        n = len(self.position)
        rate = self.odom_count / (period * n * self.nominal)
        self.odom_count = 0
        near = np.linalg.norm(self.position - self.goal, axis=1) < AT_GOAL
        if math.isfinite(self.flown):
            smallest = f'{self.flown:.3f} m'
        elif math.isfinite(self.smallest):
            smallest = f'{self.smallest:.3f} m (sampled)'
        else:
            smallest = 'n/a'
        return (f'status: t {t:.1f} s | odometry {100 * rate:.0f}% of '
                f'{self.nominal:g} Hz | at goal {int(near.sum())}/{n} | smallest pair '
                f'{smallest} | holding {int(self.hold.sum())}')


class Recorder(PollingNode):
    """Drains the swarm's topics into an MCAP log."""

    teardown_limit = None
    """No bound on the teardown: its final drain and the MCAP summary must be written
    (``lifecycle.run_node``)."""

    def __init__(self) -> None:
        super().__init__('derg_recorder')
        self.declare_parameter('scenario', 'scenarios/fig13.yaml', describe(
            'scenario YAML', constraints=SCENARIO_PATH))
        self.declare_parameter('output', 'derg_run.mcap', describe(
            'MCAP file to write', constraints='a file path'))
        self.declare_parameter('rate', 50.0, describe('drain rate [Hz]', 1.0, 1000.0))
        self.declare_parameter('states', 'full', describe(
            'full | radio: log the odometry and p^v at 500 Hz, or their radio-rate copies '
            '(/cf{i}/radio/odom, /cf{i}/radio/pv; the recorder then reads no 500 Hz stream '
            "of them; the summary's collisions are sim_world's minima either way)",
            choices=tuple(STATE_RATES)))
        self.declare_parameter('status_period', 5.0, describe(
            'seconds between status lines (0: none)', 0.0, 3600.0))
        self.declare_parameter('scene_rate', 10.0, describe(
            'rate of the 3-D scene written to scene.mcap beside the log [Hz] (0: none)',
            0.0, 100.0))
        self.declare_parameter('live', False, describe(
            'also serve the scene live (Foxglove WebSocket on 127.0.0.1:live_port) and '
            'publish visualization_msgs/MarkerArray on /derg/markers', constraints=BOOLEAN))
        self.declare_parameter('live_port', 8765, describe(
            'port of the live Foxglove WebSocket server', 1, 65535, integer=True))
        scenario = load_scenario(resolve_config(self.get_parameter('scenario').value))
        rate = self.get_parameter('rate').value
        depth = max(10, int(3 * 500 / rate))            # three drains' worth at 500 Hz
        self.file = open(self.get_parameter('output').value, 'wb')  # noqa: SIM115
        self.log = McapLog(self.file)
        self.streams = []
        states = self.get_parameter('states').value
        for topic, msg_type, reliable in recorded_topics([a.id for a in scenario.agents],
                                                         states=states):
            qos = keep_last(depth, reliable)
            self.streams.append((PolledStream(self, msg_type, topic, qos),
                                 self.log.channel(topic, TYPE_NAMES[msg_type]), topic))
        self.status = RunStatus(scenario, states=states)
        self.status_period = self.get_parameter('status_period').value
        self.create_timer(1.0 / rate, self.drain)
        if self.status_period > 0:
            self.create_timer(self.status_period, self.report_status)
        self.scenario, self.scene, self.markers_pub = scenario, None, None
        scene_rate = self.get_parameter('scene_rate').value
        live = self.get_parameter('live').value
        self.live_port = self.get_parameter('live_port').value
        if importlib.util.find_spec('foxglove') is None:     # optional: the scene needs it
            if live:
                raise ConfigError('live: needs foxglove-sdk (pip install -r '
                                  'requirements.txt)')
            self.get_logger().warning('foxglove-sdk is not installed: no scene.mcap')
            scene_rate = 0.0
        if scene_rate > 0 or live:
            self.scene_file = Path(self.get_parameter('output').value).with_name('scene.mcap')
            if live:           # the server is up when the node says it is ready
                self.start_scene(live=True)
            self.create_timer(1.0 / (scene_rate or 10.0), self.publish_scene)
        self.get_logger().info(f'recording {len(self.streams)} topics to '
                               f'{self.get_parameter("output").value}')

    def drain(self) -> None:
        """Write every message taken since the last drain."""
        for stream, channel, topic in self.streams:
            batch = stream.take_all()
            for data, received in batch:
                self.log.write(channel, received, data)
            self.status.take(topic, batch)
        self.status.after_drain()

    def start_scene(self, *, live: bool) -> None:
        """Open scene.mcap (and, ``live``, the WebSocket server and the RViz markers); done
        on the first scene tick when not live, so foxglove's import does not slow the start.
        """
        from derg_ros.nodes.scene import MARKERS_TOPIC, SceneRecorder, world_shapes
        self.world_shapes = world_shapes(self.scenario)
        self.scene = SceneRecorder(self.scene_file, live=live, port=self.live_port)
        if live:
            from visualization_msgs.msg import MarkerArray
            self.markers_pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, 10)
            self.get_logger().info(f'live scene: Foxglove WebSocket on '
                                   f'ws://127.0.0.1:{self.scene.port}, RViz markers on '
                                   f'{MARKERS_TOPIC}')

    def publish_scene(self) -> None:
        """The world and every drone, p^v and goal, now (:mod:`derg_ros.nodes.scene`)."""
        from derg_ros.nodes.scene import agent_shapes, marker_array, scene_update
        if self.scene is None:
            self.start_scene(live=False)
        st = self.status
        shapes = self.world_shapes + agent_shapes(self.scenario, st.ids, st.position, st.pv,
                                                  st.goal, st.delta)
        stamp = self.get_clock().now().nanoseconds
        self.scene.log(scene_update(shapes, stamp), stamp)
        if self.markers_pub is not None:
            self.markers_pub.publish(marker_array(shapes, stamp))

    def report_status(self) -> None:
        """One status line (:class:`RunStatus`), logged and said on ``/derg/status``."""
        line = self.status.line(self.status_period)
        self.get_logger().info(line)
        if self.status_publisher is not None:
            self.status_publisher.say('progress', line)

    def destroy_node(self) -> None:
        """Drain once more and close the file."""
        self.drain()
        self.log.close()
        self.file.close()
        if self.scene is not None:
            self.scene.close()
        write_bag_metadata(self.file.name)     # the folder is a rosbag2 bag
        self.get_logger().info(f'{self.log.count} messages recorded')
        super().destroy_node()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_recorder``."""
    return run_node(Recorder, argv)


if __name__ == '__main__':
    sys.exit(main())
