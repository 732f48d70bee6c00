"""Fixed-rate pacing against the wall clock, and the tick statistics the nodes report.

Algorithm 1 and the physics are discrete at a fixed step dt (2 ms). A timer callback on a
loaded 2-core machine comes late or not at all, so a node that ran one step per callback
would let its simulated (or governed) time fall behind the wall clock: the governor's
reference would move slower than the offline simulator predicts, and sim_world's vehicles
would live in slow motion. :class:`FixedRateClock` says how many steps are due at each
callback so that step k runs for the interval [t0 + (k-1) dt, t0 + k dt], catching up at most
``max_catch_up`` steps; steps beyond that are skipped (the clock's origin moves), counted,
and reported. A callback belongs to the nominal tick nearest to it, so one that fires a
little early (timer jitter) is not taken for an early one.

It also records every callback's time, so a node can report, from the inside, the share of
the nominal ticks it served, the share of steps it ran, and the p50 / p99 of the callback
period (the figures the graph benchmark asks for), and the CPU time of each callback that
stepped (:meth:`FixedRateClock.done`): what one tick costs against its 2 ms budget,
whatever else the machine is doing.
"""

from __future__ import annotations

import math
import time

import numpy as np

from derg_ros.core.compiled import inline_kernel, kernel

CLOCK_T0, CLOCK_STEPS, CLOCK_SKIPPED, CLOCK_CALLBACKS, CLOCK_DT, CLOCK_CATCH_UP = range(6)
"""Slots of :attr:`FixedRateClock.state`: the time of step 0 [s] (NaN before the first
callback; moved forward by skipped steps), the steps run, the steps skipped, the callbacks,
dt [s] and the catch-up cap."""
CLOCK_SLOTS = 6


@inline_kernel
def clock_due(state: np.ndarray, times: np.ndarray, dues: np.ndarray, skips: np.ndarray,
              now: float) -> int:
    """Steps due at a callback at ``now`` [s] (:meth:`FixedRateClock.due`'s rule, in
    compiled code too: derg_agent's compiled tick loop runs it): the callback belongs to
    the nominal tick nearest to it; at most ``state[CLOCK_CATCH_UP]`` steps, the rest
    skipped (the origin moves). Records the callback in ``times``, ``dues`` and ``skips``
    while they have room, and updates ``state`` (:data:`CLOCK_T0` ...)."""
    k = int(state[CLOCK_CALLBACKS])
    recorded = k < times.size
    if recorded:
        times[k] = now
    state[CLOCK_CALLBACKS] = k + 1
    if math.isnan(state[CLOCK_T0]):
        state[CLOCK_T0] = now
    due = int((now - state[CLOCK_T0]) / state[CLOCK_DT] + 0.5) + 1 - int(state[CLOCK_STEPS])
    if due <= 0:
        return 0
    cap = int(state[CLOCK_CATCH_UP])
    if due > cap:
        state[CLOCK_SKIPPED] += due - cap
        state[CLOCK_T0] += (due - cap) * state[CLOCK_DT]
        if recorded:
            skips[k] = due - cap
        due = cap
    if recorded:
        dues[k] = due
    state[CLOCK_STEPS] += due
    return due


@inline_kernel
def clock_done(state: np.ndarray, busy: np.ndarray, cpu: float) -> None:
    """Record ``cpu`` [s], the CPU time of the callback :func:`clock_due` saw last, in
    ``busy`` while it has room (:meth:`FixedRateClock.done`'s rule, in compiled code too)."""
    k = int(state[CLOCK_CALLBACKS]) - 1
    if 0 <= k < busy.size:
        busy[k] = cpu


@kernel
def next_deadline(deadline: float, period: float, now: float, chase: int) -> float:
    """The deadline [s] of the tick after the one due at ``deadline``, the previous tick
    having ended at ``now`` (same clock): the next period, or, when that is already past,
    the next one still in the future: up to ``chase`` past deadlines keep their tick (late)
    before the rest are skipped (:class:`~derg_ros.nodes.tick_thread.TickThread`'s rule,
    in compiled code too)."""
    deadline += period
    late = now - deadline
    if late > 0:
        missed = int(late / period) + 1
        if missed > chase:
            deadline += (missed - chase) * period
    return deadline


def compile_pacing() -> None:
    """:func:`clock_due`, :func:`clock_done` and :func:`next_deadline` compiled (or loaded
    from numba's cache) before a node says ready."""
    clock = FixedRateClock(1.0, history=1)
    clock.due(0.0)
    clock.done()
    next_deadline(0.0, 1.0, 0.5, 0)


class FixedRateClock:
    """Steps due per callback for a fixed-rate loop, and callback-period statistics.

    ``due(now)`` is called once per timer callback with the wall (ROS) time in seconds.
    Its counters live in :attr:`state` (:data:`CLOCK_T0` ...), which derg_agent's compiled
    tick loop advances too.
    """

    def __init__(self, dt: float, max_catch_up: int = 5, history: int = 1 << 20) -> None:
        if not dt > 0:
            raise ValueError(f'dt must be > 0, got {dt}')
        if max_catch_up < 1:
            raise ValueError(f'max_catch_up must be >= 1, got {max_catch_up}')
        self.dt = float(dt)
        self.max_catch_up = int(max_catch_up)
        self.state = np.zeros(CLOCK_SLOTS)
        self.state[CLOCK_T0] = np.nan
        self.state[CLOCK_DT], self.state[CLOCK_CATCH_UP] = self.dt, self.max_catch_up
        self._times = np.empty(history)
        self._due = np.zeros(history, dtype=np.int32)
        self._skipped = np.zeros(history, dtype=np.int32)
        self._busy = np.full(history, np.nan)
        self._cpu0 = 0.0

    @property
    def t0(self) -> float | None:
        """Time of step 0 [s] (moved forward by skipped steps); None before the first
        callback."""
        t0 = float(self.state[CLOCK_T0])
        return None if math.isnan(t0) else t0

    @property
    def steps(self) -> int:
        """Steps run (returned by :meth:`due`)."""
        return int(self.state[CLOCK_STEPS])

    @property
    def skipped(self) -> int:
        """Steps that were due but beyond ``max_catch_up``."""
        return int(self.state[CLOCK_SKIPPED])

    @property
    def callbacks(self) -> int:
        """Callbacks seen."""
        return int(self.state[CLOCK_CALLBACKS])

    def due(self, now: float) -> int:
        """Steps to run at this callback (0 when early, at most ``max_catch_up``;
        :func:`clock_due`).

        When steps are due it also starts the CPU clock of the callback; :meth:`done`
        stops it."""
        due = clock_due(self.state, self._times, self._due, self._skipped, now)
        if due:
            self._cpu0 = time.thread_time()
        return due

    def done(self) -> None:
        """End of a callback's work: record the CPU time it took (thread time: time the
        thread spent preempted by other processes does not count; time a hypervisor stole
        from the running vCPU does, the guest cannot tell it apart)."""
        clock_done(self.state, self._busy, time.thread_time() - self._cpu0)

    @property
    def time(self) -> float:
        """The time the last step ran up to (t0 + steps dt); nan before the first callback."""
        return float('nan') if self.t0 is None else self.t0 + self.steps * self.dt

    def elapsed(self) -> float:
        """Wall time between the first and the last callback [s]."""
        n = min(self.callbacks, len(self._times))
        return float(self._times[n - 1] - self._times[0]) if n > 1 else 0.0

    def real_time_factor(self) -> float:
        """Stepped time over wall time (1 when no step was skipped)."""
        span = self.elapsed()
        return float('nan') if span <= 0 else (self.steps - 1) * self.dt / span

    def record(self) -> dict[str, np.ndarray]:
        """Every recorded callback: time [s], steps run, steps skipped, CPU time [s] (nan
        where nothing was due). What :func:`tick_statistics` reads."""
        n = min(self.callbacks, len(self._times))
        return {'times': self._times[:n].copy(), 'due': self._due[:n].copy(),
                'skipped': self._skipped[:n].copy(), 'busy': self._busy[:n].copy()}

    def stats(self, since: float = -np.inf) -> dict[str, float]:
        """:func:`tick_statistics` of the callbacks at or after ``since`` [s]."""
        return tick_statistics(self.record(), self.dt, since)

    def summary(self) -> str:
        """One log line of :meth:`stats`."""
        s = self.stats()
        return (f"{s['callbacks']} callbacks for {s['nominal_ticks']:.0f} nominal ticks "
                f"({100 * s['tick_share']:.1f}%), {s['steps']} steps "
                f"({100 * s['step_share']:.1f}%), {s['skipped']} skipped; period p50 "
                f"{s['period_p50_ms']:.2f} ms, p99 {s['period_p99_ms']:.2f} ms, max "
                f"{s['period_max_ms']:.2f} ms; real-time factor "
                f"{s['real_time_factor']:.3f}; work per stepping callback p50 "
                f"{s['work_p50_ms']:.2f} ms, p99 {s['work_p99_ms']:.2f} ms")


def tick_statistics(record: dict[str, np.ndarray], dt: float,
                    since: float = -np.inf) -> dict[str, float]:
    """Tick figures of a :meth:`FixedRateClock.record`, over the callbacks at or after
    ``since`` [s] (derg_run passes the time its scenario started playing, so that the
    figures cover the same window as its CPU shares; the default is the whole run).

    Callbacks, nominal ticks in the window (span / dt + 1), the tick share (callbacks per
    nominal tick), the step share (steps run per nominal tick), steps skipped, the callback
    period's p50 / p99 / max [ms] (when the longest one ended, seconds after the window's
    first callback; how many exceeded 10 ms), the real-time factor (steps run after the
    first callback, times dt, over the span) and the CPU time of the stepping callbacks
    (p50 / p99 [ms], and in cores).
    """
    keep = record['times'] >= since
    times, due = record['times'][keep], record['due'][keep]
    busy = record['busy'][keep]
    busy = busy[np.isfinite(busy)] * 1e3
    n = len(times)
    span = float(times[-1] - times[0]) if n > 1 else 0.0
    nominal = span / dt + 1 if n > 1 else float(n)
    periods = np.diff(times) * 1e3
    pct = np.percentile(periods, [50, 99]) if periods.size else np.full(2, np.nan)
    work = np.percentile(busy, [50, 99]) if busy.size else np.full(2, np.nan)
    steps = int(due.sum())
    return {
        'callbacks': n, 'steps': steps, 'skipped': int(record['skipped'][keep].sum()),
        'nominal_ticks': nominal,
        'tick_share': n / nominal if nominal else float('nan'),
        'step_share': steps / nominal if nominal else float('nan'),
        'period_p50_ms': float(pct[0]), 'period_p99_ms': float(pct[1]),
        'period_max_ms': float(periods.max()) if periods.size else float('nan'),
        'period_max_at_s': (float(times[int(np.argmax(periods)) + 1] - times[0])
                            if periods.size else float('nan')),
        'periods_over_10ms': int(np.count_nonzero(periods > 10.0)),
        'real_time_factor': (float(due[1:].sum()) * dt / span if span > 0
                             else float('nan')),
        'work_p50_ms': float(work[0]), 'work_p99_ms': float(work[1]),
        'work_cores': float(busy.sum() * 1e-3 / span) if span > 0 else float('nan'),
    }


TICK_GAP_LIMIT = 1.0
"""[s] A node whose ticks stop for longer than this within the scenario (the last tick
before the end counted to the end) has frozen: an error of the run (:func:`tick_gaps`),
whatever the agents held meanwhile."""


def tick_gaps(times: np.ndarray, *, since: float, until: float,
              limit: float = TICK_GAP_LIMIT) -> list[dict[str, float]]:
    """The stretches of [since, until] [s] longer than ``limit`` [s] without a callback of
    a :meth:`FixedRateClock.record`'s ``times``: from the window's start to the first
    callback, between callbacks, and from the last one to ``until``. Each as {'start':
    seconds after ``since``, 'duration': [s], 'until_end': whether it lasted to
    ``until``}."""
    t = np.asarray(times, dtype=float)
    t = t[(t >= since) & (t <= until)]
    edges = np.concatenate([[since], t, [until]])
    lengths = np.diff(edges)
    out = []
    for j in np.flatnonzero(lengths > limit):
        out.append({'start': float(edges[j] - since), 'duration': float(lengths[j]),
                    'until_end': bool(j == len(lengths) - 1)})
    return out
