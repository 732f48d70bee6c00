"""derg_agent's tick loop in compiled code: between two ticks that need Python, the tick
thread sleeps to each deadline, takes, governs and publishes without returning to the
interpreter (:func:`direct_agent_run`, which releases the GIL), so that a tick of no news
costs the compiled tick alone.

The loop hands back what needs Python
(:meth:`~derg_ros.nodes.agent_tick.DirectLoop.burst`): before a tick, a neighbour packet, a
goal or a wand pose it took (it takes both readers, the goal's at most every
:data:`~derg_ros.nodes.agent_io.COMMAND_PERIOD`; the runtime's rules judge what came, and
the loop goes on with that tick); after a tick, the diagnostics when due (published, and
the loop goes on), a change of the hold reason that the log may tell (its rate limit), or
a tick the fused step could not run (the Python path runs it on the same message); and
after :data:`BURST_TICKS` ticks, a tick of the tick thread. Every tick the loop
runs is the tick :func:`~derg_ros.nodes.agent_tick.tick_direct` would run: the same pacing
(:func:`~derg_ros.runtime.pacing.clock_due`, :func:`~derg_ros.runtime.pacing.next_deadline`,
on the node's :class:`~derg_ros.runtime.pacing.FixedRateClock`), the same compiled tick
(:func:`~derg_ros.nodes.fused_kernels.direct_agent_tick`) and the radio copy every
``radio_every`` ticks.

While the loop runs, the executor thread runs too: the status timer may then read an
agent's v or last output row while the loop rewrites it (a diagnostics message at 1 Hz,
never the tick's own state).
"""

from __future__ import annotations

import ctypes
from typing import Any

import numba
import numpy as np

from derg_ros.core.compiled import inline_kernel, loop_kernel
from derg_ros.nodes.fused_kernels import FUSED_FALLBACK, TAKEN_STORED, direct_agent_tick
from derg_ros.nodes.rcl_direct import (
    CLOCK_REALTIME,
    IO_CLOCK,
    IO_SLOTS,
    IO_SUB,
    IO_TAKEN,
    IO_TIMESPEC,
    RclUse,
    c_call3,
    c_call4,
    rcl_libraries,
    take_into,
)
from derg_ros.runtime.pacing import FixedRateClock, clock_done, clock_due, next_deadline

BURST_TICKS = 50
"""Deadlines the loop serves at most before it hands one back to the tick thread (100 ms at
500 Hz, the calls between its returns counted together): the tick thread then sees a stop,
and the node a ``use_sim_time`` switch, within it."""

CLOCK_MONOTONIC, CLOCK_THREAD_CPUTIME_ID, TIMER_ABSTIME, EINTR = 1, 3, 1, 4
"""Linux's clock ids of the steady clock (Python's ``time.monotonic``) and of the thread's
CPU time (``time.thread_time``), ``clock_nanosleep``'s absolute-deadline flag, and the
error of a sleep a signal interrupted."""

LOOP_SLEEP, LOOP_SLEEP_AT, LOOP_COMMAND_SUB, LOOP_COMMAND_TAKEN = range(IO_SLOTS, IO_SLOTS + 4)
"""Slots of :attr:`LoopIO.io` beyond an rcl I/O array's (whose ``IO_TAKE``, ``IO_COPY``,
``IO_CLOCK`` and ``IO_INFO`` it has, and in ``IO_SUB``, ``IO_TAKEN`` and ``IO_TIMESPEC``
the neighbour reader's rcl subscription, its taken message's struct and the clock's
timespec): ``clock_nanosleep``'s address, the deadline's timespec, and the goal (or wand)
reader's rcl subscription and its taken message's struct."""

(AT_TICKS, AT_RADIO_EVERY, AT_DIAG_EVERY, AT_COMMAND_AT, AT_COMMAND_PERIOD, AT_ODOM_STAMP,
 AT_ODOM_REFUSED_AT, AT_NEIGHBOURS_REFUSED_AT, AT_RADIO_AT, AT_LAST_HOLD, AT_HOLD,
 AT_PERIOD, AT_RAN, AT_STORED, AT_SIZE, AT_TAKE_NOW, AT_NOW, AT_CPU0, AT_T_ODOM,
 AT_REASON, AT_HANDED_STORED, AT_DUE, AT_COMMAND_SIZE, AT_HOLD_LOG_FROM, AT_PACKET_SIZE,
 AT_BUDGET) = range(26)
"""Slots of the loop's state (float64): in, the agent's tick count, radio and diagnostics
periods [ticks], when the goal reader was last taken and how often [s], the runtime's
odometry stamp and refusal times [s], the hold reason the log told and the runtime's;
the period [s]; out, the ticks run, whether one stored odometry, the clock at the last
deadline served or at the news [s], and of the tick handed back: the bytes taken, the
clock after the take [s], its CPU clock at the start [s], the stored stamp [s], the fused
step's reason, ``TAKEN_*`` and its steps; the bytes of a goal (or wand pose) it took (0:
none came); in, when the log may next tell a change of the hold reason [s] (its rate
limit); out, the bytes of a neighbour packet it took (0: none came); in, the deadlines it
may still serve (at most :data:`BURST_TICKS`)."""
LOOP_STATE = 26

EXIT_PYTHON, EXIT_NEWS, EXIT_DIAGNOSTICS, EXIT_RAN, EXIT_FALLBACK, EXIT_FAILED = range(6)
"""Why the loop returned: the tick at the returned deadline is Python's (after
:data:`BURST_TICKS`); a neighbour packet (``AT_PACKET_SIZE`` > 0) or a goal or wand pose
(``AT_COMMAND_SIZE`` > 0) came and waits in the loop's taken structs, the tick at the
returned deadline not run yet; it ran a tick whose diagnostics are due; it ran a tick
Python finishes (the hold reason changed); the fused step could not run it (the Python
path runs it on the message taken); an rcl call failed."""


class LoopIO(RclUse):
    """What the loop needs beyond derg_agent's :class:`~derg_ros.nodes.rcl_direct.DirectIO`:
    the sleep and the clocks, the neighbour reader (``subscription``) and the goal or wand
    reader (``command``), rclpy's and raw, held in use until :meth:`close`; :attr:`state`,
    the loop's (``AT_*``). ``placeholder``: the arrays only."""

    def __init__(self, subscription: Any = None, command: Any = None, *,
                 placeholder: bool = False) -> None:
        super().__init__([] if placeholder else [subscription.handle, command.handle], 2)
        self.io = np.concatenate([self.io, np.zeros(4, dtype=np.int64)])
        self.timespecs = np.zeros((2, 2), dtype=np.int64)
        """The deadline's and the clock's timespec (seconds, nanoseconds)."""
        self.state = np.zeros(LOOP_STATE)
        if placeholder:
            return
        io = self.io
        io[LOOP_SLEEP] = ctypes.cast(rcl_libraries()[2].clock_nanosleep, ctypes.c_void_p).value
        io[IO_SUB] = subscription.handle.pointer
        io[IO_TAKEN] = self.taken[0].ctypes.data
        io[LOOP_SLEEP_AT] = self.timespecs[0].ctypes.data
        io[LOOP_COMMAND_SUB] = command.handle.pointer
        io[LOOP_COMMAND_TAKEN] = self.taken[1].ctypes.data
        io[IO_TIMESPEC] = self.timespecs[1].ctypes.data


@inline_kernel
def read_clock(io: np.ndarray, timespecs: np.ndarray, clock: int) -> float:
    """[s] ``clock_gettime(clock)`` into the second timespec."""
    c_call3(io[IO_CLOCK], clock, io[IO_TIMESPEC], 0)     # 2 arguments; the 3rd unread
    return timespecs[1, 0] + 1e-9 * timespecs[1, 1]


@loop_kernel
def direct_agent_run(deadline: float, loop_io: np.ndarray, timespecs: np.ndarray,
                     nb_taken: np.ndarray, command_taken: np.ndarray, at: np.ndarray,
                     clock: np.ndarray, times: np.ndarray, dues: np.ndarray, skips: np.ndarray,
                     busy: np.ndarray, io: np.ndarray, taken_message: np.ndarray,
                     raw: np.ndarray, timespec: np.ndarray, x_old: np.ndarray,
                     v: np.ndarray, goal: np.ndarray, x_new: np.ndarray, v_new: np.ndarray,
                     fixed: tuple) -> tuple[int, float, int]:
    """Run derg_agent's ticks from the one due at ``deadline`` [s; steady clock] on, each
    after a sleep to its deadline, until one needs Python (the module docstring). ``at``:
    the loop's state (:data:`AT_TICKS` ...); ``clock`` and ``times`` ... ``busy``: the
    node's :class:`~derg_ros.runtime.pacing.FixedRateClock` (its state and records);
    ``io`` ... ``fixed``: :func:`~derg_ros.nodes.fused_kernels.direct_agent_tick`'s, x_old
    and v (the runtime's) kept in place. Returns (``EXIT_*``, the deadline of the next tick
    [s], rcl's code of a call that failed or 0)."""
    period = at[AT_PERIOD]
    while at[AT_BUDGET] > 0:
        seconds = int(deadline)
        timespecs[0, 0], timespecs[0, 1] = seconds, int((deadline - seconds) * 1e9)
        while c_call4(loop_io[LOOP_SLEEP], CLOCK_MONOTONIC, TIMER_ABSTIME,
                      loop_io[LOOP_SLEEP_AT], 0) == EINTR:
            pass
        ret, size = take_into(loop_io, loop_io[IO_SUB], loop_io[IO_TAKEN], nb_taken, 0, 0)
        at[AT_PACKET_SIZE] = size
        if ret:
            at[AT_REASON] = FUSED_FALLBACK               # a take failed
            return EXIT_FAILED, deadline, ret
        now = read_clock(loop_io, timespecs, CLOCK_REALTIME)
        at[AT_NOW] = now
        ticks = int(at[AT_TICKS])
        if size > 0:
            return EXIT_NEWS, deadline, 0
        if now - at[AT_COMMAND_AT] >= at[AT_COMMAND_PERIOD]:     # the goal reader is due
            ret, size = take_into(loop_io, loop_io[LOOP_COMMAND_SUB],
                                  loop_io[LOOP_COMMAND_TAKEN], command_taken, 0, 0)
            if ret:
                at[AT_REASON] = FUSED_FALLBACK
                return EXIT_FAILED, deadline, ret
            at[AT_COMMAND_AT], at[AT_COMMAND_SIZE] = now, size
            if size > 0:
                return EXIT_NEWS, deadline, 0
        due = clock_due(clock, times, dues, skips, now)
        at[AT_BUDGET] -= 1                                   # a deadline served
        if due == 0:                                         # early: nothing due
            deadline = next_deadline(deadline, period, read_clock(
                loop_io, timespecs, CLOCK_MONOTONIC), 0)
            continue
        cpu0 = read_clock(loop_io, timespecs, CLOCK_THREAD_CPUTIME_ID)
        reason, stored, t_odom, size, take_now, ret = direct_agent_tick(
            io, taken_message, raw, timespec, ticks % int(at[AT_RADIO_EVERY]) == 0, now,
            due, at[AT_ODOM_STAMP], at[AT_ODOM_REFUSED_AT], at[AT_NEIGHBOURS_REFUSED_AT],
            at[AT_RADIO_AT], x_old, v, goal, x_new, v_new, fixed)
        if ret:
            at[AT_REASON] = reason
            return EXIT_FAILED, deadline, ret
        deadline = next_deadline(deadline, period, read_clock(
            loop_io, timespecs, CLOCK_MONOTONIC), 0)
        at[AT_SIZE], at[AT_TAKE_NOW], at[AT_CPU0] = size, take_now, cpu0
        at[AT_T_ODOM], at[AT_REASON], at[AT_HANDED_STORED], at[AT_DUE] = (
            t_odom, reason, stored, due)
        if reason == FUSED_FALLBACK:
            return EXIT_FALLBACK, deadline, 0
        if reason != at[AT_LAST_HOLD] and now >= at[AT_HOLD_LOG_FROM]:
            return EXIT_RAN, deadline, 0                    # the log tells the change
        if stored == TAKEN_STORED:                          # FusedTick.keep, in place
            x_old[:] = x_new
            at[AT_ODOM_STAMP] = t_odom
            at[AT_STORED] = 1.0
        v[:] = v_new
        at[AT_HOLD] = reason
        at[AT_TICKS] = ticks + 1
        at[AT_RAN] += 1.0
        clock_done(clock, busy, read_clock(loop_io, timespecs, CLOCK_THREAD_CPUTIME_ID) - cpu0)
        if (ticks + 1) % int(at[AT_DIAG_EVERY]) == 0:
            return EXIT_DIAGNOSTICS, deadline, 0
    return EXIT_PYTHON, deadline, 0


def compile_direct_loop(arguments: tuple) -> None:
    """:func:`direct_agent_run` compiled (or loaded from numba's cache) before the node
    says ready, for ``arguments``, those of a
    :func:`~derg_ros.nodes.fused_kernels.direct_agent_tick` (placeholders)."""
    loop, clock = LoopIO(placeholder=True), FixedRateClock(1.0, history=1)
    (io, taken, raw, timespec, _radio, _now, _steps, _stamp, _refused, _nb, _radio_at, x, v,
     goal, x_new, v_new, fixed) = arguments
    direct_agent_run.compile(tuple(numba.typeof(a) for a in (
        0.0, loop.io, loop.timespecs, loop.taken[0], loop.taken[1], loop.state, clock.state,
        clock._times, clock._due, clock._skipped, clock._busy, io, taken, raw, timespec, x, v,
        goal, x_new, v_new, fixed)))
