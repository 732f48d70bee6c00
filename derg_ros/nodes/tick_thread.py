"""The 500 Hz tick of a node outside rclpy's executor: compiled before the node says ready
(:func:`compile_before_ready`), under SCHED_RR where asked (:func:`set_realtime_priority`),
and run in its own thread paced on absolute deadlines (:class:`TickThread`)."""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from derg_ros.core.compiled import COMPILE_SECONDS_EACH, compiled_signatures, uncached_functions
from derg_ros.nodes.graph_node import GraphNode
from derg_ros.nodes.status import StatusPublisher
from derg_ros.runtime.pacing import compile_pacing, next_deadline


def set_realtime_priority(priority: int) -> tuple[bool, str]:
    """Put every thread of this process (the DDS ones too) under SCHED_RR at ``priority``.

    A fixed-rate loop that shares two cores with other processes is woken late by the
    normal scheduler; under SCHED_RR its timer runs as soon as it is due. Linux by default
    keeps 5% of each period for normal processes (``sched_rt_runtime_us`` of
    ``sched_rt_period_us``), so a node that cannot keep up does not freeze the machine; a
    host that keeps nothing (:func:`rt_throttling_warning`) is named in the message.
    Returns (applied, message for the log).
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
    return True, (f'real-time scheduling: SCHED_RR priority {priority} for {len(tids)} '
                  f'threads{rt_throttling_warning()}')


RT_LIMITS = (Path('/proc/sys/kernel/sched_rt_runtime_us'),
             Path('/proc/sys/kernel/sched_rt_period_us'))
"""Linux's budget of real-time tasks: this much of each period (-1: all of it)."""


def rt_throttling_warning(limits: tuple[Path, Path] = RT_LIMITS) -> str:
    """'' where Linux keeps part of each period for normal tasks; else a warning clause:
    real-time threads may then starve the normal ones, which stalled ticks for about 2 s
    at a time in the graph benchmark of such a host (a thread spinning on a lock that a
    starved one holds); '' where the limits cannot be read."""
    try:
        runtime, period = (int(p.read_text()) for p in limits)
    except (OSError, ValueError):
        return ''
    if 0 <= runtime < period:
        return ''
    return (f'; WARNING: real-time tasks are not throttled on this host '
            f'(sched_rt_runtime_us {runtime} of sched_rt_period_us {period}): a busy '
            'real-time thread can starve every normal one; set sched_rt_runtime_us '
            'below the period (950000 is the default) or run at normal priority')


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
    the future (``chase`` > 0: up to that many past deadlines still get their tick, late,
    before the rest are skipped: a radio loop whose every setpoint counts). An exception in
    the tick ends the loop and :meth:`join_and_raise` raises it in the main thread (the
    node then exits 1, as from a timer callback)."""

    def __init__(self, tick: Callable[[], None], period: float, *, chase: int = 0,
                 on_exit: Callable[[], None] | None = None,
                 burst: Callable[[float], float] | None = None) -> None:
        super().__init__(name='tick', daemon=True)
        self.tick, self.period, self.chase = tick, float(period), int(chase)
        self.burst = burst
        """After each tick, given the next deadline [s; monotonic]: runs the ticks it can
        itself (sleeping to their deadlines) and returns the deadline of the first one it
        left to ``tick`` (derg_agent's compiled tick loop)."""
        self.on_exit = on_exit
        """Called by the thread after its last tick (derg_agent gives its rcl objects back)."""
        self.stopping = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        period, monotonic, sleep, burst = self.period, time.monotonic, time.sleep, self.burst
        deadline = monotonic() + period
        try:
            while not self.stopping.is_set():
                delay = deadline - monotonic()
                if delay > 0:
                    sleep(delay)
                self.tick()
                # past deadlines are the clock's to catch up; beyond the chase: skipped
                deadline = next_deadline(deadline, period, monotonic(), self.chase)
                if burst is not None and not self.stopping.is_set():
                    deadline = burst(deadline)
        except BaseException as exc:           # noqa: BLE001 - handed to the main thread
            self.error = exc
        finally:
            if self.on_exit is not None:
                self.on_exit()

    def stop(self) -> None:
        """Ask the loop to end after the tick it is in."""
        self.stopping.set()

    def join_and_raise(self, timeout: float = 2.0) -> None:
        """Stop, wait for the loop to end, and raise its exception if it had one."""
        self.stop()
        self.join(timeout)
        if self.error is not None:
            raise self.error


def start_tick_thread(node: GraphNode) -> TickThread | None:
    """Move the node's ``tick_timer`` (the 500 Hz nodes' and the radio's) out of the
    executor into a :class:`TickThread` of the same period (a node with ``go_direct``,
    derg_agent, is told first, and its ``leave_direct`` is the thread's ``on_exit``).
    Under ``use_sim_time`` the timer stays (it follows /clock, which a steady-clock loop
    cannot)."""
    timer = node.tick_timer
    if timer is None or node.get_parameter('use_sim_time').value:
        return None
    period = timer.timer_period_ns * 1e-9
    node.destroy_timer(timer)
    node.tick_timer = None
    sys.setswitchinterval(TICK_SWITCH_INTERVAL)
    go_direct = getattr(node, 'go_direct', None)      # derg_agent: rcl's take and publish
    if go_direct is not None:                         # in its compiled tick
        go_direct()
    thread = TickThread(node.tick, period, on_exit=getattr(node, 'leave_direct', None),
                        burst=getattr(node, 'burst', None))
    thread.start()
    return thread


COMPILE_NOTICE_AFTER = 1.0
"""[s] A tick still compiling after this long is said to be compiling (loading it all from
numba's cache takes well under it)."""


COMPILE_STOP_POLL = 0.1
"""[s] How often a node still compiling looks for a stop signal."""


def compile_before_ready(node: GraphNode, status: StatusPublisher | None = None, *,
                         stop: Any = None) -> None:
    """Ready means compiled: a node with a ``compile_tick`` method (the 500 Hz nodes and
    the radio) calls every compiled function of its tick once here, before it says ready,
    so that numba compiles them (or loads them from its cache) now and never in flight.
    When that is still going after :data:`COMPILE_NOTICE_AFTER` (a first start: nothing
    in the cache), it logs that it is compiling, for about how long, and that
    ``derg_warm`` does it ahead; at the end, how long it took and how many functions were
    compiled or loaded. A stop signal meanwhile (``stop``, the node's
    :class:`~derg_ros.nodes.teardown.StopRequest`) ends the start within
    :data:`COMPILE_STOP_POLL` (KeyboardInterrupt), rather than after the compile."""
    compile_tick = node.compile_tick
    if compile_tick is None:
        return
    if status is not None:       # naming what it hosts: an older node of one name wins
        status.say('compiling', ' '.join(node.hosted_names()))      # (DuplicateWatch)
    missing = uncached_functions()
    before, start = compiled_signatures(), time.perf_counter()
    failed: list[BaseException] = []

    def run() -> None:
        try:
            compile_pacing()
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
        while worker.is_alive():
            worker.join(COMPILE_STOP_POLL)
            if stop is not None and stop.signum is not None:
                node.get_logger().info('stopped while compiling: not starting')
                raise KeyboardInterrupt          # run_node's clean exit; the worker is a daemon
    if failed:
        raise failed[0]
    seconds = time.perf_counter() - start
    after = compiled_signatures()
    loaded = sum(n - before.get(name, 0) for name, n in after.items())
    node.get_logger().info(f'tick compiled: {loaded} compiled functions loaded from '
                           f"numba's cache or compiled in {seconds:.2f} s")
