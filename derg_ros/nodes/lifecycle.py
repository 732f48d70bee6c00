"""A node's life: ROS start-up without rclpy's signal handlers, the spin loop, the refused start
(exit 2), real-time scheduling, and a teardown that always ends (a watchdog, stacks on
SIGUSR1)."""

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
from pathlib import Path
from typing import Any

import rclpy
from rclpy.clock_type import ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from derg_ros.core.checks import ConfigError
from derg_ros.core.compiled import COMPILE_SECONDS_EACH, compiled_signatures, uncached_functions
from derg_ros.nodes.parameters import (
    check_params_files,
    fix_ros_own_parameters,
    refuse_unknown_parameters,
)
from derg_ros.nodes.status import StatusPublisher, parse_status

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


def hosted_names(node: Node) -> list[str]:
    """The full names of ``node`` and of the nodes it hosts (derg_swarm's agents)."""
    return [n.get_fully_qualified_name() for n in (node, *getattr(node, 'hosted_nodes', ()))]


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

    def __init__(self, node: Node, made_at: float) -> None:
        """``made_at``: ``time.time()`` before the node was made."""
        from diagnostic_msgs.msg import DiagnosticStatus

        from derg_msgs_py import STATUS_TOPIC
        from derg_msgs_py.qos import STATUS_QOS
        self.node, self.made_at = node, made_at
        self.names = set(hosted_names(node))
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


def set_realtime_priority(priority: int) -> tuple[bool, str]:
    """Put every thread of this process (the DDS ones too) under SCHED_RR at ``priority``.

    A fixed-rate loop that shares two cores with other processes is woken late by the
    normal scheduler; under SCHED_RR its timer runs as soon as it is due. Linux keeps 5% of
    each period for normal processes (``sched_rt_runtime_us``), so a node that cannot keep
    up does not freeze the machine. Returns (applied, message for the log).
    """
    if not hasattr(os, 'sched_setscheduler') or not Path('/proc/self/task').is_dir():
        return False, 'real-time scheduling is not available on this OS; normal priority'
    tids = [int(t) for t in os.listdir('/proc/self/task')]
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(priority))
    except PermissionError:
        return False, (f'realtime_priority {priority} refused: it needs CAP_SYS_NICE or an '
                       'rtprio limit (ulimit -r, /etc/security/limits.conf); running at '
                       'normal priority')
    except OSError as exc:
        return False, f'realtime_priority {priority} refused ({exc}); running at normal priority'
    return True, f'real-time scheduling: SCHED_RR priority {priority} for {len(tids)} threads'


STACKS_SIGNAL = signal.SIGUSR1
"""The signal on which a node prints every thread's stack to stderr (its log) and runs on."""


class StopRequest:
    """SIGINT / SIGTERM as a flag that the spin loop reads between callbacks.

    Python's default SIGINT handler raises KeyboardInterrupt at whatever bytecode the main
    thread is running, so a Ctrl-C could cut a callback in half: the recorder's MCAP chunk
    then held a half-written record and the log could not be read back. Here a signal only
    sets :attr:`signum`; the callback that is running finishes, and the node is destroyed
    (recorder: final drain, summary section) after :func:`spin` returns.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.at: float | None = None
        """When the first signal came [s, monotonic]: the stop's deadline counts from it."""
        self.limit: float | None = None
        """Once set (:func:`run_node`, as the node starts spinning): the seconds from the
        first signal within which the process ends, stuck or not (:data:`TEARDOWN_LIMIT`;
        None for a node whose teardown writes, the recorder)."""

    def __call__(self, signum: int, _frame: Any) -> None:
        if self.signum is None:
            self.at = time.monotonic()
            if self.limit is not None:     # even a spin loop that never returns ends
                faulthandler.dump_traceback_later(self.limit + TEARDOWN_STACKS_AFTER,
                                                  exit=True)
        self.signum = signum

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds``, or less when a stop signal comes first."""
        end = time.monotonic() + seconds
        while self.signum is None and time.monotonic() < end:
            time.sleep(min(0.05, max(0.0, end - time.monotonic())))

    def install(self) -> StopRequest:
        """Take SIGINT and SIGTERM (main thread only); returns itself."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self)
        return self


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


TICK_SWITCH_INTERVAL = 0.0005
"""[s] The interpreter's thread switch interval in a process with a :class:`TickThread`
(Python's default is 5 ms: a callback of the executor thread holding the GIL could then
delay a 2 ms tick by more than two periods)."""


class TickThread(threading.Thread):
    """A node's tick out of rclpy's executor: a thread of its own that sleeps to absolute
    deadlines on the steady clock and calls ``tick`` at each (ros2_control_node's loop:
    read, update, write on ``sleep_until`` deadlines; the executor serves the rest on the
    main thread). The tick itself counts steps, catch-ups and misses
    (:class:`~derg_ros.runtime.pacing.FixedRateClock`), as it did under a timer. A deadline
    already past when the previous tick ends is not chased: the next one is the next in
    the future. An exception in the tick ends the loop and :meth:`join_and_raise` raises
    it in the main thread (the node then exits 1, as from a timer callback)."""

    def __init__(self, tick: Callable[[], None], period: float) -> None:
        super().__init__(name='tick', daemon=True)
        self.tick, self.period = tick, float(period)
        self.stopping = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        period, monotonic, sleep = self.period, time.monotonic, time.sleep
        deadline = monotonic() + period
        try:
            while not self.stopping.is_set():
                delay = deadline - monotonic()
                if delay > 0:
                    sleep(delay)
                self.tick()
                deadline += period
                late = monotonic() - deadline
                if late > 0:                   # past deadlines are the clock's to catch up
                    deadline += (int(late / period) + 1) * period
        except BaseException as exc:           # noqa: BLE001 - handed to the main thread
            self.error = exc

    def stop(self) -> None:
        """Ask the loop to end after the tick it is in."""
        self.stopping.set()

    def join_and_raise(self, timeout: float = 2.0) -> None:
        """Stop, wait for the loop to end, and raise its exception if it had one."""
        self.stop()
        self.join(timeout)
        if self.error is not None:
            raise self.error


def start_tick_thread(node: Node) -> TickThread | None:
    """Move the node's ``tick_timer`` (the 500 Hz nodes' and the radio's) out of the
    executor into a :class:`TickThread` of the same period. Under ``use_sim_time`` the
    timer stays (it follows /clock, which a steady-clock loop cannot)."""
    timer = getattr(node, 'tick_timer', None)
    if timer is None or node.get_parameter('use_sim_time').value:
        return None
    period = timer.timer_period_ns * 1e-9
    node.destroy_timer(timer)
    node.tick_timer = None
    sys.setswitchinterval(TICK_SWITCH_INTERVAL)
    thread = TickThread(node.tick, period)
    thread.start()
    return thread


COMPILE_NOTICE_AFTER = 1.0
"""[s] A tick still compiling after this long is said to be compiling (loading it all from
numba's cache takes well under it)."""


def compile_before_ready(node: Node, status: StatusPublisher | None = None) -> None:
    """Ready means compiled: a node with a ``compile_tick`` method (the 500 Hz nodes and
    the radio) calls every compiled function of its tick once here, before it says ready,
    so that numba compiles them (or loads them from its cache) now and never in flight.
    When that is still going after :data:`COMPILE_NOTICE_AFTER` (a first start: nothing
    in the cache), it logs that it is compiling, for about how long, and that
    ``derg_warm`` does it ahead; at the end, how long it took and how many functions were
    compiled or loaded."""
    compile_tick = getattr(node, 'compile_tick', None)
    if compile_tick is None:
        return
    if status is not None:       # naming what it hosts: an older node of one name wins
        status.say('compiling', ' '.join(hosted_names(node)))      # (DuplicateWatch)
    missing = uncached_functions()
    before, start = compiled_signatures(), time.perf_counter()
    failed: list[BaseException] = []

    def run() -> None:
        try:
            compile_tick()
        except BaseException as exc:     # noqa: BLE001 - raised again in this thread
            failed.append(exc)
    worker = threading.Thread(target=run, name='compile_tick', daemon=True)
    worker.start()
    worker.join(COMPILE_NOTICE_AFTER)
    if worker.is_alive():
        about = max(COMPILE_NOTICE_AFTER, missing * COMPILE_SECONDS_EACH)
        node.get_logger().info(
            f"compiling the kernels (first start: numba's cache lacks {missing} of them; "
            f'about {about:.0f} s on two cores, once; `derg_warm` compiles them ahead)')
        worker.join()
    if failed:
        raise failed[0]
    seconds = time.perf_counter() - start
    after = compiled_signatures()
    loaded = sum(n - before.get(name, 0) for name, n in after.items())
    node.get_logger().info(f'tick compiled: {loaded} compiled functions loaded from '
                           f"numba's cache or compiled in {seconds:.2f} s")


def run_node(make: Callable[[], Node], argv: list[str] | None = None) -> int:
    """The Jazzy main pattern on rclpy's EventsExecutor; a refused start exits 2.

    ``make`` builds the node and raises ConfigError, ValueError or ParameterException
    with a message naming the field when the configuration is wrong.
    """
    from rclpy.experimental import EventsExecutor

    try:
        check_params_files(sys.argv if argv is None else argv)
        stop = init_ros(argv)  # a signal lets the running callback finish (StopRequest)
    except ConfigError as exc:
        print(f'[FATAL] refusing to start: {exc}', file=sys.stderr)
        return 2
    except RuntimeError as exc:  # rcl refused the arguments (rclpy's RCLError)
        reason = re.sub(r', at [^,]*', '', str(exc).splitlines()[0])
        print(f'[FATAL] refusing to start: {reason}', file=sys.stderr)
        return 2
    node, status, ticking, code = None, None, None, 0
    try:
        try:
            made_at = time.time()
            node = make()
            refuse_unknown_parameters(node)
            for each in (node, *getattr(node, 'hosted_nodes', ())):
                fix_ros_own_parameters(each)
        except (ConfigError, ValueError, ParameterException) as exc:
            print(f'[FATAL] refusing to start: {exc}', file=sys.stderr)
            return 2
        executor = EventsExecutor()
        executor.add_node(node)
        for hosted in getattr(node, 'hosted_nodes', ()):   # derg_swarm's agents
            executor.add_node(hosted)
        status = StatusPublisher(node)
        duplicate = (DuplicateWatch(node, made_at)        # hears older nodes meanwhile
                     if getattr(node, 'refuses_duplicates', False) else None)
        compile_before_ready(node, status)     # at normal priority: a cold compile under
        if node.has_parameter('realtime_priority'):      # SCHED_RR would starve the rest
            priority = node.get_parameter('realtime_priority').value
            if priority:
                applied, message = set_realtime_priority(priority)
                (node.get_logger().info if applied else node.get_logger().warning)(message)
                status.say('realtime', 'granted' if applied else 'refused: ' + message)
        node.get_logger().info(READY)
        status.say('ready')
        if hasattr(node, 'status_publisher'):      # the recorder's progress lines
            node.status_publisher = status
        # what exists now (modules, the node, its parameters) lives as long as the process:
        # moved out of the collector's generations, a full collection no longer walks it
        # (the 500 Hz loop stalled up to 35-47 ms without this, 6-7 ms with it)
        gc.freeze()
        stop.limit = getattr(node, 'teardown_limit', TEARDOWN_LIMIT)    # the recorder: None
        ticking = start_tick_thread(node)     # after the priority: the thread inherits it
        refusal = spin(executor, stop, ticking, watch=duplicate)
        if refusal:
            print(f'[FATAL] refusing to run: {refusal}', file=sys.stderr, flush=True)
            code = 2
        elif ticking is not None:
            ticking.join_and_raise()          # the tick's own exception, if it ended so
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):     # a second Ctrl-C must not cut cleanup
            signal.signal(sig, signal.SIG_IGN)
        watchdog = arm_teardown_watchdog(node, stop)   # the whole stop fits derg_run's grace
        if ticking is not None:                # no tick may run into the teardown
            ticking.stop()
            ticking.join(2.0)
        # the order rclpy's own handler had: the context first (no more deliveries to the
        # executor's listeners), then the nodes (the recorder's final drain still reads)
        if node is not None and stop.signum is not None:
            print(f'[INFO] {signal.Signals(stop.signum).name}: tearing down', file=sys.stderr,
                  flush=True)
            if status is not None:
                status.say('stopping', signal.Signals(stop.signum).name)
        rclpy.try_shutdown()
        if node is not None:
            node.destroy_node()
        if watchdog is not None:
            watchdog.cancel()
            faulthandler.cancel_dump_traceback_later()
    return code


def bounded_teardown(node: Node, stop: StopRequest) -> None:
    """A player's end (derg_goal, wand_teleop): its node destroyed and rclpy shut down,
    within :data:`TEARDOWN_LIMIT` of the stop (:func:`arm_teardown_watchdog`): a Fast DDS
    participant whose deletion hangs (seen in a full suite run: derg_goal in
    ``destroy_node`` until derg_run's SIGKILL) no longer outlives derg_run's grace."""
    watchdog = arm_teardown_watchdog(node, stop)
    node.destroy_node()
    rclpy.try_shutdown()
    if watchdog is not None:
        watchdog.cancel()
        faulthandler.cancel_dump_traceback_later()


def arm_teardown_watchdog(node: Node | None, stop: StopRequest) -> threading.Timer | None:
    """Bound the teardown to :data:`TEARDOWN_LIMIT` seconds from the first signal (from now
    when the spin ended otherwise): a timer that ends the process with a warning, and
    faulthandler's thread, which needs no GIL, :data:`TEARDOWN_STACKS_AFTER` later for a
    teardown stuck in C with the GIL held (it prints every thread's stack and exits 1).
    None for a node whose teardown writes (``teardown_limit = None``: the recorder)."""
    limit = getattr(node, 'teardown_limit', TEARDOWN_LIMIT)
    if limit is None:
        faulthandler.cancel_dump_traceback_later()     # armed by a signal before the node
        return None
    spent = time.monotonic() - stop.at if stop.at is not None else 0.0
    left = max(limit - spent, TEARDOWN_MIN)
    watchdog = threading.Timer(left, _teardown_hung, args=(node, limit))
    watchdog.daemon = True
    watchdog.start()
    faulthandler.dump_traceback_later(left + TEARDOWN_STACKS_AFTER, exit=True)
    return watchdog


TEARDOWN_LIMIT = 5.0
"""Seconds from the stop signal (SIGINT / SIGTERM) within which a node's stop ends: the tick
thread joined, the last status, the rclpy / Fast DDS teardown; past it the process ends
without the rest. With :data:`TEARDOWN_STACKS_AFTER` less than derg_run's 8 s grace,
after which it would be killed. A node whose teardown writes (the recorder's final drain)
sets ``teardown_limit = None``."""

TEARDOWN_MIN = 1.0
"""Seconds the teardown always gets, however long the stop took to reach it."""

TEARDOWN_STACKS_AFTER = 1.5
"""Seconds past :data:`TEARDOWN_LIMIT` after which a stop that also starved the watchdog
thread (the GIL held in C), or never left the spin loop, prints every thread's stack and
exits 1."""


def _teardown_hung(node: Node | None, limit: float) -> None:
    """The stop of :func:`run_node` did not end in :data:`TEARDOWN_LIMIT` seconds (seen in
    full suite runs: sim_world, until SIGKILL): say so and end the process. Exit 0 when its
    outputs are written; exit 1, saying so, when the node was given a ``tick_stats`` file
    and :func:`~derg_ros.nodes.parameters.report_pacing` has not written it."""
    lost = (node is not None and not getattr(node, 'pacing_reported', False)
            and node.has_parameter('tick_stats') and bool(node.get_parameter('tick_stats').value))
    print(f'[WARN] rclpy / Fast DDS teardown still running {limit:g} s after the stop '
          f'signal; exiting without it{" (tick statistics not written)" if lost else ""}',
          file=sys.stderr, flush=True)
    os._exit(1 if lost else 0)


