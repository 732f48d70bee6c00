"""A node's life (:func:`run_node`): ROS start-up without rclpy's signal handlers, the
refused start (exit 2), the duplicate watch, the spin loop and the steps from made to
stopped. Its tick thread is :mod:`derg_ros.nodes.tick_thread`'s, its stop
:mod:`derg_ros.nodes.teardown`'s."""

from __future__ import annotations

import faulthandler
import gc
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.clock_type import ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from derg_ros.core.checks import ConfigError
from derg_ros.nodes.graph_node import GraphNode
from derg_ros.nodes.parameters import (
    check_params_files,
    fix_ros_own_parameters,
    refuse_unknown_parameters,
)
from derg_ros.nodes.status import StatusPublisher, parse_status
from derg_ros.nodes.teardown import (
    STACKS_SIGNAL,
    StopRequest,
    arm_teardown_watchdog,
)
from derg_ros.nodes.tick_thread import (
    compile_before_ready,
    set_realtime_priority,
    start_tick_thread,
)

READY = 'ready: spinning'
"""Logged by every node once it is built and about to spin (derg_run waits for it)."""
PLAYING = 'playing the schedule'
"""Logged by derg_goal --play and wand_teleop at scenario time 0 (derg_run's clock starts)."""
PLAYER_WAIT = 10.0
"""Seconds a player waits for its readers to match before it plays anyway."""
PLAYER_SETTLE = 1.0
"""Seconds a player (derg_goal --play, wand_teleop --scenario) waits once its readers are
matched before it says it is playing. A participant that joins a running graph makes the
others health-check a shared-memory port towards it, which can block a publisher for about
333 ms (eProsima/Fast-DDS issue 6535): a 500 Hz tick stalled that long at the player's
arrival. After the wait, that stall falls before scenario time 0."""


DUPLICATE_WINDOW = 5.0
"""Seconds after a node is made during which it looks for an older node of its own name
(:class:`DuplicateWatch`). Discovery of a node already running on this machine took
0.12-0.2 s or, every other start, 1.8-3.2 s (Fast DDS on loopback, with or without the
shared-memory profile and more initial announcements); an older node's status reaches the
new one after it."""


class DuplicateWatch:
    """A node started while an older node of the same full name runs (a second
    ``derg_agent -p id:=3``) refuses to run; the older one goes on. Every node says on
    ``/derg/status`` (reliable, transient local) when it starts compiling, naming the
    nodes it hosts (:func:`compile_before_ready`); this watch listens there for
    :data:`DUPLICATE_WINDOW` and, between the spin loop's slices, returns the refusal once
    another process has said so for one of this node's names before this node was made.
    The older node hears the younger one's later status and does nothing. A node killed
    with SIGKILL is no longer heard (its history went with it), so an agent restarted at
    once after a crash starts, although the dead one stays on the graph (``ros2 node
    list``) until its DDS lease ends. Only nodes with ``refuses_duplicates`` (the agents,
    derg_swarm's too) are watched: sim_world and radio_bridge name a p^v topic with two
    publishers instead (``SourceWatch``)."""

    def __init__(self, node: GraphNode, made_at: float) -> None:
        """``made_at``: ``time.time()`` before the node was made."""
        from diagnostic_msgs.msg import DiagnosticStatus

        from derg_msgs_py import STATUS_TOPIC
        from derg_msgs_py.qos import STATUS_QOS
        self.node, self.made_at = node, made_at
        self.names = set(node.hosted_names())
        self.until = time.monotonic() + DUPLICATE_WINDOW
        self.older: dict[str, int] = {}
        """Our names another, older process has: name -> its pid."""
        self.sub = node.create_subscription(DiagnosticStatus, STATUS_TOPIC, self._heard,
                                            STATUS_QOS)

    def _heard(self, msg: Any) -> None:
        status = parse_status(msg)
        if status is None or status.pid == os.getpid() or not status.t < self.made_at:
            return
        for name in self.names & {status.node, *status.detail.split()}:
            self.older[name] = status.pid

    def __call__(self) -> str | None:
        if self.sub is None:
            return None
        if time.monotonic() > self.until and not self.older:
            self.node.destroy_subscription(self.sub)
            self.sub = None
            return None
        if not self.older:
            return None
        twice = sorted(self.older)
        pids = ', '.join(str(self.older[n]) for n in twice)
        return (f'{", ".join(twice)} already run{"s" if len(twice) == 1 else ""} on this ROS '
                f'graph (same domain, process {pids}): a second agent with the same id? Stop '
                'the other one, or start this one with another id or namespace')


def now_seconds(node: Node) -> float:
    """The node's ROS time [s] (what every stamp in the graph is compared with): the
    system clock, read directly (rclpy's ``Clock.now()`` costs about 20 us, a 500 Hz
    agent reads it several times a tick), unless the node runs on simulated time
    (``use_sim_time`` and a /clock)."""
    clock = node.get_clock()
    if clock.clock_type == ClockType.ROS_TIME and clock.ros_time_is_active:
        return clock.now().nanoseconds * 1e-9
    return time.time()


def unmatched_after(publishers: dict[Any, Any], *, timeout: float,
                    stop: StopRequest | None = None) -> list[Any]:
    """Wait until every publisher (key -> rclpy publisher) has a matched reader, for at most
    ``timeout`` [s] or until a stop signal; returns the keys of those still unmatched."""
    end = time.monotonic() + timeout
    missing = list(publishers)
    while missing and time.monotonic() < end and (stop is None or stop.signum is None):
        missing = [k for k in missing if publishers[k].get_subscription_count() == 0]
        if missing:
            time.sleep(0.05)
    return missing


def init_ros(argv: list[str] | None, stop: StopRequest | None = None) -> StopRequest:
    """rclpy.init without rclpy's signal handlers, and a :class:`StopRequest` taking SIGINT
    and SIGTERM instead (rclpy's would shut the context down under a running callback or
    publish, then raise KeyboardInterrupt wherever the main thread was). ``stop``: one the
    caller installed earlier (before a slow start-up), kept with any signal it took."""
    from rclpy.signals import SignalHandlerOptions
    # a node stuck in C (the GIL held, or the main thread never back to its Python signal
    # handler) still prints every thread's stack on SIGUSR1: derg_run sends it before SIGKILL
    faulthandler.register(STACKS_SIGNAL, all_threads=True)
    rclpy.init(args=argv if argv is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    return stop if stop is not None else StopRequest().install()


def spin(executor: Any, stop: StopRequest | None = None,
         ticking: threading.Thread | None = None, *,
         watch: Callable[[], str | None] | None = None) -> str | None:
    """Spin until the context shuts down, ``stop`` is set, the tick thread ``ticking``
    ended (an exception in the tick) or ``watch()``, called between slices, returns a
    refusal (returned: :class:`DuplicateWatch`). rclpy 7.1's EventsExecutor.spin() does not
    return on SIGINT, so it is spun in short slices that check all of them."""
    while (rclpy.ok() and (stop is None or stop.signum is None)
           and (ticking is None or ticking.is_alive())):
        try:
            executor.spin_once(timeout_sec=0.1)
        except RuntimeError:
            if rclpy.ok():    # a callback torn down by the shutdown itself is not an error
                raise
        refusal = watch() if watch is not None else None
        if refusal:
            return refusal
    return None


def run_node(make: Callable[[], GraphNode], argv: list[str] | None = None) -> int:
    """The Jazzy main pattern on rclpy's EventsExecutor; a refused start exits 2.

    ``make`` builds the node and raises ConfigError, ValueError or ParameterException
    with a message naming the field when the configuration is wrong. The steps: start
    ROS (:func:`started_ros`), make and check the node (:func:`made_node`), get it ready
    (:func:`get_ready`: compiled, its priority, ready said), spin it with its tick thread
    (:func:`serve`), and stop it within bounds (:func:`stop_node`).
    """
    stop = started_ros(argv)
    if isinstance(stop, int):
        return stop
    life = NodeLife(stop)
    try:
        life.node, made_at = made_node(make)
        if life.node is None:
            return 2
        executor = get_ready(life, made_at)
        return serve(life, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        stop_node(life)


class NodeLife:
    """What :func:`run_node`'s steps share, filled in as they go: the stop request, the
    node, its status publisher, its duplicate watch and its tick thread."""

    def __init__(self, stop: StopRequest) -> None:
        self.stop = stop
        self.node: GraphNode | None = None
        self.status: StatusPublisher | None = None
        self.duplicate: DuplicateWatch | None = None
        self.ticking: Any = None


def started_ros(argv: list[str] | None) -> StopRequest | int:
    """ROS started with the process's arguments (a signal lets the running callback finish:
    :class:`StopRequest`), or 2 when a params file or rcl refused them (said on stderr)."""
    try:
        check_params_files(sys.argv if argv is None else argv)
        return init_ros(argv)
    except ConfigError as exc:
        print(f'[FATAL] refusing to start: {exc}', file=sys.stderr)
        return 2
    except RuntimeError as exc:  # rcl refused the arguments (rclpy's RCLError)
        reason = re.sub(r', at [^,]*', '', str(exc).splitlines()[0])
        print(f'[FATAL] refusing to start: {reason}', file=sys.stderr)
        return 2


def made_node(make: Callable[[], GraphNode]) -> tuple[GraphNode | None, float]:
    """The node made, its parameters checked (a misspelt one refuses the start), and the
    wall time [s] it was made at; None when its configuration is refused (said)."""
    made_at = time.time()
    try:
        node = make()
        refuse_unknown_parameters(node)
        for each in (node, *node.hosted_nodes):
            fix_ros_own_parameters(each)
    except (ConfigError, ValueError, ParameterException) as exc:
        print(f'[FATAL] refusing to start: {exc}', file=sys.stderr)
        return None, made_at
    return node, made_at


def get_ready(life: NodeLife, made_at: float) -> Any:
    """The node (and those it hosts) on an EventsExecutor, its status publisher, its
    duplicate watch, its tick compiled (at normal priority: a cold compile under SCHED_RR
    would starve the rest), then its real-time priority and :data:`READY`; returns the
    executor."""
    from rclpy.experimental import EventsExecutor

    node = life.node
    executor = EventsExecutor()
    executor.add_node(node)
    for hosted in node.hosted_nodes:                    # derg_swarm's agents
        executor.add_node(hosted)
    life.status = status = StatusPublisher(node)
    life.duplicate = (DuplicateWatch(node, made_at)       # hears older nodes meanwhile
                      if node.refuses_duplicates else None)
    compile_before_ready(node, status, stop=life.stop)
    if node.has_parameter('realtime_priority'):
        priority = node.get_parameter('realtime_priority').value
        if priority:
            applied, message = set_realtime_priority(priority)
            (node.get_logger().info if applied else node.get_logger().warning)(message)
            status.say('realtime', 'granted' if applied else 'refused: ' + message)
    node.get_logger().info(READY)
    status.say('ready')
    node.status_publisher = status              # the recorder's progress lines
    return executor


def serve(life: NodeLife, executor: Any) -> int:
    """Spin the node with its tick thread until it is stopped; 2 when it must not run (an
    older node of its name), else 0 (the tick's own exception is raised again)."""
    # what exists now (modules, the node, its parameters) lives as long as the process:
    # moved out of the collector's generations, a full collection no longer walks it
    # (the 500 Hz loop stalled up to 35-47 ms without this, 6-7 ms with it)
    gc.freeze()
    life.stop.limit = life.node.teardown_limit               # the recorder: None
    life.ticking = start_tick_thread(life.node)   # after the priority: the thread inherits it
    refusal = spin(executor, life.stop, life.ticking, watch=life.duplicate)
    if refusal:
        print(f'[FATAL] refusing to run: {refusal}', file=sys.stderr, flush=True)
        return 2
    if life.ticking is not None:
        life.ticking.join_and_raise()          # the tick's own exception, if it ended so
    return 0


def stop_node(life: NodeLife) -> None:
    """The stop, within :data:`~derg_ros.nodes.graph_node.TEARDOWN_LIMIT`: signals ignored
    (a second Ctrl-C must not cut the cleanup), the tick thread joined, then the order
    rclpy's own handler had: the context first (no more deliveries to the executor's
    listeners), then the nodes (the recorder's final drain still reads)."""
    node, stop = life.node, life.stop
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    watchdog = arm_teardown_watchdog(node, stop)   # the whole stop fits derg_run's grace
    if life.ticking is not None:                # no tick may run into the teardown
        life.ticking.stop()
        life.ticking.join(2.0)
    if node is not None and stop.signum is not None:
        print(f'[INFO] {signal.Signals(stop.signum).name}: tearing down', file=sys.stderr,
              flush=True)
        if life.status is not None:
            life.status.say('stopping', signal.Signals(stop.signum).name)
    rclpy.try_shutdown()
    if node is not None:
        node.destroy_node()
    if watchdog is not None:
        watchdog.cancel()
        faulthandler.cancel_dump_traceback_later()
