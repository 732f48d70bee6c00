"""The 500 Hz inputs of a node: streams polled at the consumer's tick (no callback), the
plausibility guard on the newest message of each, and log lines rate-limited per cause."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.qos import HistoryPolicy

from derg_ros.config.scenario import Scenario
from derg_ros.core.governor import Governor
from derg_ros.core.plausibility import ReferenceGuard
from derg_ros.core.reanchor import MISMATCH_LEVEL, certified_level
from derg_ros.nodes.graph_node import GraphNode


class CauseLog:
    """Log lines rate-limited per cause, so that a flood of one fault neither floods the log
    nor hides another fault (rclpy's own throttle is per call site, whatever the cause).

    The first line of a cause goes out at once; later ones at most once per ``period``
    seconds, each saying how many of that cause were held back since the last one.
    """

    def __init__(self, logger: Any, period: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger = logger
        self.period = period
        self.clock = clock
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        """Every event per cause, logged or held back."""

    def _emit(self, level: str, cause: str, message: str) -> bool:
        self.counts[cause] = self.counts.get(cause, 0) + 1
        now = self.clock()
        if now - self._last.get(cause, -np.inf) < self.period:
            self._held[cause] = self._held.get(cause, 0) + 1
            return False
        held = self._held.pop(cause, 0)
        self._last[cause] = now
        if held:
            message += f' ({held} more of this kind in the last {self.period:g} s)'
        if level == 'warning':      # one call site per severity: rclpy keys its logging
            self.logger.warning(message)   # context by call site and refuses a change
        else:
            self.logger.info(message)
        return True

    def warning(self, cause: str, message: str) -> bool:
        """Log a warning of ``cause`` unless one was logged within ``period``."""
        return self._emit('warning', cause, message)

    def info(self, cause: str, message: str) -> bool:
        """Log an info line of ``cause`` unless one was logged within ``period``."""
        return self._emit('info', cause, message)


def guarded_newest(taken: list[bytes | None],
                   decode: Callable[[int, bytes], tuple[np.ndarray, float]], guard: Any,
                   now: float, log: CauseLog, what: str, names: list[str], *,
                   log_malformed: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The newest message of each of N streams (``taken``, None where nothing came),
    decoded (``decode(k, data)``) and put through a
    :class:`~derg_ros.core.plausibility.ReferenceGuard` in one vectorised call (its point: the
    first 3 values). A message that does not decode is skipped (logged as malformed with
    ``log_malformed``, where no other node warns of it), a refusal logged by its cause (an
    older message than the last is just stale: counted, not logged). Returns the accepted
    (stream indices (M,), decoded values (M, D), stamps (M,))."""
    ks, values, stamps = [], [], []
    for k, data in enumerate(taken):
        if data is None:
            continue
        try:
            value, stamp = decode(k, data)
        except Exception as exc:               # noqa: BLE001 - rclpy raises its own types
            if log_malformed:
                log.warning(f'{what} malformed', f'{names[k]} {what} refused ({exc})')
            continue
        ks.append(k)
        values.append(value)
        stamps.append(stamp)
    if not ks:
        return np.zeros(0, int), np.zeros((0, 0)), np.zeros(0)
    ks_arr, values_arr, stamps_arr = np.array(ks), np.array(values), np.array(stamps)
    refused = guard.check_all(ks_arr, values_arr[:, :3], stamps_arr, now)
    for k, cause, message in refused:
        if cause != 'old stamp':
            log.warning(f'{what} {cause}', f'{names[k]} {what} refused ({message})')
    keep = ~np.isin(ks_arr, [k for k, _, _ in refused])
    return ks_arr[keep], values_arr[keep], stamps_arr[keep]


def reference_guard(start: np.ndarray, now: float, scenario: Scenario, governor: Governor,
                    states: Callable[[], np.ndarray]) -> ReferenceGuard:
    """The guard of the p^v a vehicle is flown to (sim_world's and crazyflie_bridge's
    :class:`~derg_ros.core.plausibility.ReferenceGuard`): from ``start`` (N, 3) [m; world]
    at ``now`` [s], no faster than the speed bound, inside the world, and never a p^v
    whose vehicle (``states()``: the N 12-states now) is outside its certified set."""
    return ReferenceGuard(start, now, scenario.erg.speed_bound, world=scenario.world,
                          radius=scenario.vehicle.radius,
                          state_level=lambda ks, points: certified_level(
                              states()[ks], points, governor),
                          level_limit=MISMATCH_LEVEL)


class PollingNode(GraphNode):
    """A node whose high-rate inputs are polled (:class:`PolledStream`): their subscriptions
    are the node's own, so ``ros2 node info`` lists them and its remaps apply, but no
    executor calls them back. rclpy's executors (the EventsExecutor and the Python ones)
    collect a node's subscriptions from :attr:`subscriptions`; this node leaves the polled
    ones out of it. The node still destroys them with itself."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._polled: set[Any] = set()
        super().__init__(*args, **kwargs)

    @property
    def subscriptions(self) -> Iterator[Any]:
        """The subscriptions an executor serves: those with a callback."""
        polled = self._polled
        return iter([s for s in Node.subscriptions.fget(self) if s not in polled])

    def create_polled_subscription(self, msg_type: Any, topic: str, qos: Any) -> Any:
        """A raw subscription of this node that only :class:`PolledStream` takes from."""
        sub = self.create_subscription(msg_type, topic, _never, qos, raw=True)
        self._polled.add(sub)
        return sub


class PolledStream:
    """The newest message of a high-rate topic, taken when the consumer ticks.

    The subscription is the owner's (:class:`PollingNode`), hidden from its executor, so a
    500 Hz stream costs no callback; :meth:`take` drains the reader (KEEP_LAST 1) and
    returns the newest serialized message, or None when nothing new arrived. This is how
    rclpy's own ``wait_for_message`` takes a message.
    """

    def __init__(self, owner: PollingNode, msg_type: Any, topic: str, qos: Any) -> None:
        """``topic`` as ``owner`` names it (its namespace and remaps apply)."""
        self.sub = owner.create_polled_subscription(msg_type, topic, qos)
        self.topic = self.sub.topic_name
        self.keep_one = qos.history == HistoryPolicy.KEEP_LAST and qos.depth == 1

    def take(self) -> bytes | None:
        """Newest serialized message since the last take, or None. A KEEP_LAST 1 reader
        holds at most one message, so one take empties it."""
        if self.keep_one:
            with self.sub.handle:
                got = self.sub.handle.take_message(self.sub.msg_type, True)
            return None if got is None else got[0]
        newest = None
        with self.sub.handle:
            while True:
                got = self.sub.handle.take_message(self.sub.msg_type, True)
                if got is None:
                    return newest
                newest = got[0]

    def take_all(self) -> list[tuple[bytes, int]]:
        """Every message since the last take (up to the reader's depth), with its
        receive time [ns]."""
        out = []
        with self.sub.handle:
            while True:
                got = self.sub.handle.take_message(self.sub.msg_type, True)
                if got is None:
                    return out
                info = got[1] or {}
                out.append((got[0], int(info.get('received_timestamp', 0))))


class HandedStream:
    """A :class:`PolledStream` fed in-process instead of by DDS: :meth:`put` hands it a
    serialized message (replacing one not taken yet, as a KEEP_LAST 1 reader does) and
    :meth:`take` returns it once. For driving a node's tick without a graph (the test
    harness, benchmarks/bench_tick.py)."""

    def __init__(self) -> None:
        self.data: bytes | None = None

    def put(self, data: bytes) -> None:
        """A message arrives (it replaces an untaken one)."""
        self.data = data

    def take(self) -> bytes | None:
        """The newest message since the last take, or None."""
        data, self.data = self.data, None
        return data


def _never(_msg: Any) -> None:  # pragma: no cover - a polled stream has no callback
    raise RuntimeError('a polled stream is never spun')


SOURCE_CHECK_PERIOD = 1.0
"""[s] How often :class:`SourceWatch` counts the publishers of its topics."""


class SourceWatch:
    """Two sources for one agent id: the publishers of each agent's topic (``/cf{i}/pv``),
    counted every :data:`SOURCE_CHECK_PERIOD` from the ROS graph. A topic with more than
    one publisher (a second ``derg_agent -p id:=i``, whichever started first, or any
    other node publishing there) is named with its publishers' node names, rate-limited,
    and kept in :attr:`found`; ``on_change(ever)`` hears every change of the set with
    every duplicate seen so far (the node's ``duplicate`` status on ``/derg/status``,
    listed in derg_run's summary)."""

    def __init__(self, node: Node, topics: list[str], names: list[str], log: CauseLog, *,
                 on_change: Callable[[dict[str, list[str]]], None] | None = None) -> None:
        self.node, self.topics, self.names, self.log = node, topics, names, log
        self.on_change = on_change
        self.found: dict[str, list[str]] = {}
        """Agent name -> the node names publishing its topic, where there are several."""
        self.ever: dict[str, list[str]] = {}
        """Every duplicate seen since the start (the last set of publishers of each)."""
        node.create_timer(SOURCE_CHECK_PERIOD, self.check)

    def check(self) -> None:
        """Count the publishers of every topic; name the topics with more than one."""
        found = {}
        for topic, name in zip(self.topics, self.names):
            infos = self.node.get_publishers_info_by_topic(topic)
            if len(infos) > 1:
                found[name] = sorted(f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                                     for i in infos)
                self.log.warning(f'duplicate {name}', (
                    f'two sources for {name}: {topic} has {len(infos)} publishers '
                    f'({", ".join(found[name])}); each agent id must run once'))
        if found != self.found:
            self.found = found
            self.ever.update(found)
            if self.on_change is not None:
                self.on_change(self.ever)


def duplicate_detail(found: dict[str, list[str]]) -> str:
    """The ``detail`` of a ``duplicate`` status: 'cf2: /cf2/derg_agent, /cf2/derg_agent'
    per agent, '; '-separated."""
    return '; '.join(f'{name}: {", ".join(nodes)}' for name, nodes in sorted(found.items()))


def watch_sources(node: GraphNode, ids: list[int], log: CauseLog) -> SourceWatch:
    """A :class:`SourceWatch` of agents ``ids``' p^v topics for ``node`` (sim_world,
    radio_bridge) that says every change on ``/derg/status`` (``duplicate``, a warning)
    through the node's ``status_publisher``, which :func:`~derg_ros.nodes.lifecycle.run_node`
    sets."""
    from diagnostic_msgs.msg import DiagnosticStatus

    from derg_msgs_py import pv_topic

    def changed(found: dict[str, list[str]]) -> None:
        if node.status_publisher is not None:
            node.status_publisher.say('duplicate', duplicate_detail(found),
                                      level=DiagnosticStatus.WARN)
    return SourceWatch(node, [pv_topic(i) for i in ids], [f'cf{i}' for i in ids], log,
                       on_change=changed)
