"""``derg_recorder``: records the derg_ros topics of a swarm to an MCAP file.

``ros2 run derg_ros derg_recorder --ros-args -p scenario:=scenarios/fig13.yaml
-p output:=run.mcap``

Every topic of every agent (odometry, p^v, goals, neighbour data, diagnostics), the wand and
the motor voltages. Readers are drained at ``rate`` (no callback per 500 Hz message) with a
history deep enough for the gap between drains, and the serialized messages are written as
they came off the wire, stamped with their receive time.
"""

from __future__ import annotations

import sys

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from derg_msgs_py import (
    MOTORS_TOPIC,
    WAND_TOPIC,
    diagnostics_topic,
    goal_topic,
    neighbours_topic,
    odom_topic,
    pv_topic,
)
from derg_msgs_py.mcap_log import McapLog, write_bag_metadata
from derg_msgs_py.qos import keep_last
from derg_ros.nodes.common import PolledStream, describe, resolve_config, run_node, tap_node
from derg_ros.scenario import load_scenario

TYPE_NAMES = {Odometry: 'nav_msgs/msg/Odometry', PoseStamped: 'geometry_msgs/msg/PoseStamped',
              Float64MultiArray: 'std_msgs/msg/Float64MultiArray'}


def recorded_topics(ids: list[int]) -> list[tuple[str, type, bool]]:
    """(topic, type, reliable) of everything a swarm run records."""
    out = [(WAND_TOPIC, PoseStamped, False), (MOTORS_TOPIC, Float64MultiArray, False)]
    for i in ids:
        out += [(odom_topic(i), Odometry, False), (pv_topic(i), PoseStamped, False),
                (goal_topic(i), PoseStamped, True),
                (neighbours_topic(i), Float64MultiArray, False),
                (diagnostics_topic(i), Float64MultiArray, False)]
    return out


class Recorder(Node):
    """Drains the swarm's topics into an MCAP log."""

    teardown_limit = None
    """No bound on the teardown: its final drain and the MCAP summary must be written
    (``common.run_node``)."""

    def __init__(self) -> None:
        super().__init__('derg_recorder')
        self.declare_parameter('scenario', 'scenarios/fig13.yaml', describe('scenario YAML'))
        self.declare_parameter('output', 'derg_run.mcap', describe('MCAP file to write'))
        self.declare_parameter('rate', 50.0, describe('drain rate [Hz]', 1.0, 1000.0))
        scenario = load_scenario(resolve_config(self.get_parameter('scenario').value))
        rate = self.get_parameter('rate').value
        depth = max(10, int(3 * 500 / rate))            # three drains' worth at 500 Hz
        self.tap = tap_node(self)
        self.file = open(self.get_parameter('output').value, 'wb')  # noqa: SIM115
        self.log = McapLog(self.file)
        self.streams = []
        for topic, msg_type, reliable in recorded_topics([a.id for a in scenario.agents]):
            qos = keep_last(depth, reliable)
            self.streams.append((PolledStream(self, self.tap, msg_type, topic, qos),
                                 self.log.channel(topic, TYPE_NAMES[msg_type])))
        self.create_timer(1.0 / rate, self.drain)
        self.get_logger().info(f'recording {len(self.streams)} topics to '
                               f'{self.get_parameter("output").value}')

    def drain(self) -> None:
        """Write every message taken since the last drain."""
        for stream, channel in self.streams:
            for data, received in stream.take_all():
                self.log.write(channel, received, data)

    def destroy_node(self) -> None:
        """Drain once more and close the file."""
        self.drain()
        self.log.close()
        self.file.close()
        write_bag_metadata(self.file.name)     # the folder is a rosbag2 bag
        self.get_logger().info(f'{self.log.count} messages recorded')
        self.tap.destroy_node()
        super().destroy_node()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_recorder``."""
    return run_node(Recorder, argv)


if __name__ == '__main__':
    sys.exit(main())
