"""A node's stop: the signals that ask for it (:class:`StopRequest`, and
:data:`STACKS_SIGNAL` for every thread's stack), and its bounds: the teardown watchdog (a
timer and faulthandler's thread) that ends a process whose rclpy / Fast DDS teardown hangs
past :data:`TEARDOWN_LIMIT`, and a player's bounded end."""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
import time
from typing import Any

import rclpy

from derg_ros.nodes.graph_node import TEARDOWN_LIMIT, GraphNode


def bounded_teardown(node: GraphNode, stop: StopRequest) -> None:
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


def arm_teardown_watchdog(node: GraphNode | None, stop: StopRequest) -> threading.Timer | None:
    """Bound the teardown to :data:`TEARDOWN_LIMIT` seconds from the first signal (from now
    when the spin ended otherwise): a timer that ends the process with a warning, and
    faulthandler's thread, which needs no GIL, :data:`TEARDOWN_STACKS_AFTER` later for a
    teardown stuck in C with the GIL held (it prints every thread's stack and exits 1).
    None for a node whose teardown writes (``teardown_limit = None``: the recorder)."""
    limit = node.teardown_limit if node is not None else TEARDOWN_LIMIT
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


TEARDOWN_MIN = 1.0
"""Seconds the teardown always gets, however long the stop took to reach it."""


TEARDOWN_STACKS_AFTER = 1.5
"""Seconds past :data:`TEARDOWN_LIMIT` after which a stop that also starved the watchdog
thread (the GIL held in C), or never left the spin loop, prints every thread's stack and
exits 1."""


def _teardown_hung(node: GraphNode | None, limit: float) -> None:
    """The stop of :func:`run_node` did not end in :data:`TEARDOWN_LIMIT` seconds (seen in
    full suite runs: sim_world, until SIGKILL): say so and end the process. Exit 0 when its
    outputs are written; exit 1, saying so, when the node was given a ``tick_stats`` file
    and :func:`~derg_ros.nodes.parameters.report_pacing` has not written it."""
    lost = (node is not None and not node.pacing_reported
            and node.has_parameter('tick_stats') and bool(node.get_parameter('tick_stats').value))
    print(f'[WARN] rclpy / Fast DDS teardown still running {limit:g} s after the stop '
          f'signal; exiting without it{" (tick statistics not written)" if lost else ""}',
          file=sys.stderr, flush=True)
    os._exit(1 if lost else 0)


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
        self._lock = threading.RLock()      # re-entrant: a second signal can come inside

    def __call__(self, signum: int, _frame: Any) -> None:
        self._first(signum)
        self.signum = signum

    def _first(self, signum: int) -> None:
        """The first stop signal: note its time, and bound the stop (once, from whichever
        of the handler and :func:`_hear` sees it first)."""
        with self._lock:
            if self.at is None:
                self.at = time.monotonic()
                if self.limit is not None:     # even a spin loop that never returns ends
                    faulthandler.dump_traceback_later(self.limit + TEARDOWN_STACKS_AFTER,
                                                      exit=True)
            if self.signum is None:
                self.signum = signum

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds``, or less when a stop signal comes first."""
        end = time.monotonic() + seconds
        while self.signum is None and time.monotonic() < end:
            time.sleep(min(0.05, max(0.0, end - time.monotonic())))

    def install(self) -> StopRequest:
        """Take SIGINT and SIGTERM (main thread only), and hear them through the wakeup
        fd too (:func:`_hear_stop_signals`); returns itself."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self)
        _hear_stop_signals(self)
        return self


_WAKEUP: dict[str, Any] = {}
"""The process's one wakeup pipe (``fd``: its write end) and the StopRequest installed last
(``stop``), which :func:`_hear` tells."""


def _hear_stop_signals(stop: StopRequest) -> None:
    """Make ``stop`` the one told of SIGINT and SIGTERM by :func:`_hear`, started once a
    process, through the interpreter's wakeup fd (main thread only)."""
    if not _WAKEUP:
        read, write = os.pipe()
        os.set_blocking(write, False)         # the C handler never blocks on a full pipe
        _WAKEUP['fd'] = write
        threading.Thread(target=_hear, args=(read,), name='stop_signal', daemon=True).start()
    _WAKEUP['stop'] = stop
    signal.set_wakeup_fd(_WAKEUP['fd'], warn_on_full_buffer=False)


def _hear(fd: int) -> None:
    """The signals' numbers as the interpreter's wakeup fd writes them, in a thread of their
    own: Python runs a handler in the main thread between two bytecodes only, so a signal
    that came just as the main thread entered a blocking call (a callback that sleeps or
    waits in C) would not bound the stop until that call returned (seen in the
    stuck-callback test, about one run in five). This thread tells the installed
    :class:`StopRequest` at once, whatever the main thread is doing, while the GIL is free."""
    while data := os.read(fd, 64):
        for signum in data:
            if signum in (signal.SIGINT, signal.SIGTERM):
                _WAKEUP['stop']._first(signum)
