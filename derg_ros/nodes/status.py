"""``/derg/status``: what each node says about itself, for a supervisor that listens.

Every node (through :func:`~derg_ros.nodes.lifecycle.run_node`) and each player publishes
``diagnostic_msgs/DiagnosticStatus`` on the absolute topic ``/derg/status``, reliable and
transient local (a supervisor that subscribes late still gets the history): ``name`` its
fully qualified node name, ``message`` one of :data:`STATES`, ``hardware_id`` its process
id, and the values ``pid``, ``t`` (ROS time [s] of the event) and ``detail`` (the granted
or refused real-time priority; the recorder's progress line).

``derg_run`` waits on this topic (:class:`StatusListener`) instead of reading its
children's logs: it matches each child by process id.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.node import Node

from derg_msgs_py import STATUS_TOPIC
from derg_msgs_py.qos import STATUS_QOS

STATES = ('compiling', 'ready', 'realtime', 'playing', 'progress', 'stopping', 'duplicate',
          'crazyflie', 'landed')
"""compiling: calling every compiled function of the tick once, before ready; ready:
spinning; realtime: the real-time request granted or refused (``detail``); playing: a
player started the scenario (its ``t`` is scenario time 0); progress: the recorder's
status line (``detail``); stopping: a signal ended the spin; duplicate: sim_world or
radio_bridge found several sources for one agent id (``detail``:
:func:`~derg_ros.nodes.streams.duplicate_detail` of every one seen so far); crazyflie: a
drone of crazyflie_bridge changed state (``detail``: ``cf3: landing: battery ...``);
landed: after its ``~/land``, every drone of crazyflie_bridge is down (derg_run waits for
it before it stops the graph)."""


class StatusPublisher:
    """One node's voice on ``/derg/status``."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.pub = node.create_publisher(DiagnosticStatus, STATUS_TOPIC, STATUS_QOS)

    def say(self, state: str, detail: str = '', *, level: bytes = DiagnosticStatus.OK) -> None:
        """Publish ``state`` (one of :data:`STATES`) stamped with the node's ROS time."""
        if state not in STATES:
            raise ValueError(f'status {state!r} is not one of {STATES}')
        t = self.node.get_clock().now().nanoseconds * 1e-9
        pid = str(os.getpid())
        self.pub.publish(DiagnosticStatus(
            level=level, name=self.node.get_fully_qualified_name(), message=state,
            hardware_id=pid, values=[KeyValue(key='pid', value=pid),
                                     KeyValue(key='t', value=repr(t)),
                                     KeyValue(key='detail', value=detail)]))


@dataclass(frozen=True)
class Status:
    """One status message as the listener keeps it."""

    pid: int
    node: str
    state: str
    t: float
    """ROS time [s] of the event, on the publisher's clock."""
    detail: str
    warning: bool


def parse_status(msg: DiagnosticStatus) -> Status | None:
    """The :class:`Status` of a message, or None for one that is not ours (anyone on the
    domain can publish on the topic; a malformed message is ignored, never fatal)."""
    values = {kv.key: kv.value for kv in msg.values}
    try:
        pid, t = int(values['pid']), float(values['t'])
    except (KeyError, ValueError):
        return None
    if msg.message not in STATES:
        return None
    return Status(pid, msg.name, msg.message, t, values.get('detail', ''),
                  msg.level != DiagnosticStatus.OK)


class StatusListener:
    """``derg_run``'s ear: a node of its own on ``/derg/status``, spun in a thread, keeping
    every status by process id. Its own ROS context on ``domain_id`` (discovery on this
    machine, or ``discovery='SUBNET'`` for a graph spread over network namespaces), so the
    supervisor's signal handling stays its own."""

    def __init__(self, *, domain_id: int,
                 on_progress: Callable[[Status], None] | None = None,
                 discovery: str = 'LOCALHOST') -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery
        self.context = Context()
        rclpy.init(args=[], context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('derg_run', context=self.context)
        self.lock = threading.Lock()
        self.seen: dict[int, dict[str, Status]] = {}
        self.on_progress = on_progress
        self.node.create_subscription(DiagnosticStatus, STATUS_TOPIC, self._heard,
                                      STATUS_QOS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self._spin, name='status', daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.running and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:        # noqa: BLE001 - a torn-down context ends the thread
                if self.running:
                    raise
                return

    def _heard(self, msg: DiagnosticStatus) -> None:
        status = parse_status(msg)
        if status is None:
            return
        with self.lock:
            self.seen.setdefault(status.pid, {})[status.state] = status
        if status.state == 'progress' and self.on_progress is not None:
            self.on_progress(status)

    def get(self, pid: int, state: str) -> Status | None:
        """The last ``state`` that process ``pid`` reported, or None."""
        with self.lock:
            return self.seen.get(pid, {}).get(state)

    def wait_for(self, state: str, pids: dict[str, int], timeout: float,
                 failed: Callable[[], list[str]]) -> dict[str, Status]:
        """Until every named process has reported ``state``: their statuses by name.
        RuntimeError naming those that died (``failed()``) or did not report within
        ``timeout`` seconds."""
        end = time.monotonic() + timeout
        while True:
            if failed():
                raise RuntimeError(f'nodes failed to start: {failed()}')
            got = {name: self.get(pid, state) for name, pid in pids.items()}
            waiting = [name for name, status in got.items() if status is None]
            if not waiting:
                return got
            if time.monotonic() > end:
                raise RuntimeError(f'{waiting} did not report {state!r} on {STATUS_TOPIC} '
                                   f'within {timeout:g} s')
            time.sleep(0.05)

    def close(self) -> None:
        """Stop the thread, then the node and the context."""
        import rclpy
        self.running = False
        self.thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
