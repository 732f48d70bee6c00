"""From the MCAP log of a graph run to the same SimResult, summary.json and plots as derg_sim.

Time base: sim_world's odometry stamps (500 Hz). Scenario time 0 is the start of the goal
schedule (first goal stamp minus its scenario time) or of the wand path (first wand pose).
p^v, goals, wand poses, motor voltages and diagnostics are held (zero-order) onto that base.
The agents' pair distance is taken only between states of one stamp
(:func:`same_stamp_pair_distances`), and sim_world's own minima over every physics step
(``/sim_world/clearance``) are read beside it (:func:`flight_minima`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
from collections.abc import Callable

import numpy as np

from derg_msgs_py import (
    CLEARANCE_TOPIC,
    MOTORS_TOPIC,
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
from derg_msgs_py.codecs import (
    CLEARANCE_FIELDS,
    DIAGNOSTIC_FIELDS,
    NEIGHBOUR_FIELDS,
    decode_odometry,
    decode_reference,
    multiarray_batches,
    odometry_codec,
    pose_codec,
    references_from_pose_rows,
    states_from_odometry_rows,
)
from derg_msgs_py.mcap_log import read_log_batches
from derg_ros.config.scenario import Scenario
from derg_ros.core.instability import unstable_along
from derg_ros.core.model import POS, VEL, mixer_matrix, wrench_from_voltages
from derg_ros.core.plausibility import ABSURD_POSITION, VehicleTrack
from derg_ros.core.teleop import formation_references
from derg_ros.core.verdicts import collided, wall_violated
from derg_ros.core.world import agent_distance
from derg_ros.sim.simulator import SimResult

LOG_STAMP_TOLERANCE = 1.0
"""A header stamp more than this [s] from the recorder's receive time is not believed: such
odometry or p^v is skipped (counted), a goal or wand pose is placed at its receive time
(``ros2 topic pub`` stamps 0)."""
LONG_HOLD = 1.0
"""Holds longer than this [s] are listed in the summary (``holds_over_1s``)."""


class SkipCounter(dict):
    """Messages of the log that were skipped, per '<stream>: <cause>'."""

    def skip(self, stream: str, cause: str) -> None:
        """Count one skipped message."""
        key = f'{stream}: {cause}'
        self[key] = self.get(key, 0) + 1


def _hold(times: np.ndarray, stamps: np.ndarray, values: np.ndarray,
          default: np.ndarray) -> np.ndarray:
    """Zero-order hold of (stamps, values) at ``times``; ``default`` before the first."""
    if len(stamps) == 0:
        return np.broadcast_to(default, (len(times),) + np.shape(default)).copy()
    order = np.argsort(stamps, kind='stable')
    stamps, values = np.asarray(stamps)[order], np.asarray(values)[order]
    idx = np.searchsorted(stamps, times, side='right') - 1
    out = values[np.clip(idx, 0, None)].copy()
    out[idx < 0] = default
    return out


STATE_MAX_AGE = 0.1
"""[s] The oldest an agent's recorded state may be and still stand for it at a row of the
time base (at least three summary periods): after an odometry gap (a stalled or
restarted sim_world, a starved recorder) an agent whose state is older is not carried
over; the row is left out and counted (``stale_rows``)."""


def state_max_age(period: float) -> float:
    """[s] :data:`STATE_MAX_AGE`, or three summary periods [s] where those are longer."""
    return max(STATE_MAX_AGE, 3.0 * period)


def fresh_everywhere(times: np.ndarray, stamps: list[np.ndarray], *,
                     max_age: float) -> np.ndarray:
    """Rows of ``times`` (sorted, [s]) at which every agent's newest state (``stamps``, each
    agent's sorted stamps [s]) is at most ``max_age`` old, or at which the agent has no
    state yet (its row is then NaN, as before its first sample): (T,) bool."""
    ok = np.ones(len(times), dtype=bool)
    for t in stamps:
        if not len(t):
            continue
        idx = np.searchsorted(t, times, side='right') - 1
        age = times - t[np.clip(idx, 0, None)]
        ok &= (idx < 0) | (age <= max_age)
    return ok


def flight_minima(rows: np.ndarray, radius: float) -> dict:
    """sim_world's own minima over every physics step it published a window of
    (``/sim_world/clearance`` rows of :data:`CLEARANCE_FIELDS`), for the whole run:
    ``windows``, their simulated time span [s], the smallest pair distance, obstacle
    clearance (9) and wall clearance (8) [m] (None where the world has none, or where a
    state was not finite), and the verdicts from them: ``collision`` (as the
    simulator's, :func:`~derg_ros.core.verdicts.collided`, walls included) and its wall part
    ``wall_violation``, and ``collision_windows``, the windows with a collision. Without any
    window (an older sim_world, or ``clearance_rate`` 0), only
    ``windows: 0``."""
    rows = rows[np.isfinite(rows[:, 0])] if len(rows) else rows
    if not len(rows):
        return {'windows': 0}
    least = rows[:, 1:].min(axis=0)
    pair, obstacle, wall = (float(v) for v in least)
    with np.errstate(invalid='ignore'):
        hit = np.isnan(rows[:, 1:]).any(axis=1) | collided(
            pair=rows[:, 1], obstacle=rows[:, 2], wall=rows[:, 3], radius=radius)

    def number(v: float) -> float | None:
        return v if np.isfinite(v) else None

    return {'windows': len(rows), 'from': float(rows[:, 0].min()),
            'to': float(rows[:, 0].max()), 'min_pair_distance': number(pair),
            'min_obstacle_clearance': number(obstacle), 'min_wall_clearance': number(wall),
            'collision': bool(np.isnan(least).any() or collided(
                pair=pair, obstacle=obstacle, wall=wall, radius=radius)),
            'collision_windows': int(np.sum(hit)),
            'wall_violation': bool(wall_violated(wall))}


def long_holds(series: list[tuple[np.ndarray, ...]], ids: list[int],
               longer_than: float = LONG_HOLD) -> list[dict]:
    """Every hold (diagnostics ``hold`` code > 0 without a break) longer than
    ``longer_than`` [s]: agent id, reason, start [s], duration [s], and whether it lasted
    to the end of the log. ``series`` holds each agent's (stamps (K,), codes (K,)) as its
    diagnostics published them (their own time base: a stalled sim_world leaves a gap in
    the odometry, not in the agents' diagnostics), optionally with the diagnostics'
    ``silent_neighbour`` ids (K,): a hold then also names ``silent_neighbours``, the
    neighbours it waited for."""
    from derg_ros.runtime.agent import HOLD_REASONS

    out = []
    for agent, (times, codes, *silent) in zip(ids, series):
        if len(times) == 0:
            continue
        held = codes > 0
        edges = np.flatnonzero(np.diff(np.concatenate([[False], held, [False]]).astype(int)))
        for a, b in zip(edges[::2], edges[1::2]):
            end = times[b] if b < len(times) else times[-1]
            if end - times[a] > longer_than:
                code = int(np.bincount(codes[a:b].astype(int)).argmax())
                hold = {'agent': agent, 'reason': HOLD_REASONS.get(code, str(code)),
                        'start': float(times[a]), 'duration': float(end - times[a]),
                        'until_end': bool(b >= len(times))}
                if silent:
                    who = silent[0][a:b]
                    hold['silent_neighbours'] = sorted(
                        {int(i) for i in who[np.isfinite(who) & (who > 0)]})
                out.append(hold)
    return out


def same_stamp_pair_distances(times: np.ndarray, states: list[tuple[np.ndarray, np.ndarray]],
                              *, cylinder: bool) -> np.ndarray:
    """Smallest distance [m] between two agents whose recorded states carry the same stamp,
    at each of ``times`` (sorted stamps [s]); +inf where fewer than two agents have a state
    of that stamp. ``states``: each agent's (stamps (K,), states (K, 12)).

    sim_world stamps the odometry of all agents of one step alike, so this compares
    positions of one instant. Holding each agent's last recorded state on the common
    timeline instead sets a stale state against a fresh one whenever the recorder missed
    messages, and reports distances that were never flown (a starved recorder logged
    0.48 m where the states of one stamp were never closer than 0.70 m,
    docs/plausibility.md). Between two stamps both kept, a closer pass can still be
    missed: :func:`flight_minima` holds sim_world's own minimum over every step."""
    p = np.full((len(times), len(states), 3), np.nan)
    for k, (t, xs) in enumerate(states):
        at = np.searchsorted(times, t)
        inside = at < len(times)
        exact = np.zeros(len(t), dtype=bool)
        exact[inside] = times[at[inside]] == t[inside]
        p[at[exact], k] = xs[exact, :3]
    best = np.full(len(times), np.inf)
    for i in range(len(states)):
        for j in range(i + 1, len(states)):
            best = np.fmin(best, agent_distance(p[:, i] - p[:, j], cylinder=cylinder))
    return best


SUMMARY_AGENT_SAMPLES = 200_000
"""Most agent-instants the summary's time base holds: a run longer than this many
governor steps of all its agents is summarised on a coarser base (:func:`summary_period`),
so that the summary of any run fits in bounded memory (about 0.3 kB an agent-instant)."""
BATCH = 1024
"""Messages of one topic decoded at once."""
SUMMARY_MARGINS = ('delta', 'dsm_s', 'dsm_w', 'dsm_o', 'dsm_a', 'dsm_yaw')
"""The margins of the diagnostics the summary plots (SimResult's ``delta``)."""
SUMMARY_DIAGNOSTICS = (*SUMMARY_MARGINS, 'hold', 'silent_neighbour')
"""The diagnostics entries (:data:`~derg_msgs_py.codecs.DIAGNOSTIC_FIELDS`) the summary
keeps: the margins it plots and the holds it lists."""


def summary_period(scenario: Scenario) -> float:
    """The summary's time step [s]: 0 (every recorded state) for a run of at most
    :data:`SUMMARY_AGENT_SAMPLES` governor steps of all its agents, else the step that
    many agent-instants allow (a long run of many agents). sim_world's clearance windows,
    which give the collision verdicts, cover every physics step whatever the period."""
    step = scenario.duration * scenario.n_agents / SUMMARY_AGENT_SAMPLES
    return step if step > scenario.erg.dt else 0.0


SERIES_PIECES = 32
"""Batches a :class:`_Series` keeps apart before it joins them into one array."""


class _Series:
    """Bounded accumulation of one decoded stream: stamps (K,) and rows (K, D), at most
    one row a ``period`` bucket (the first or the last of each, ``keep``)."""

    def __init__(self, width: int, period: float, keep: str) -> None:
        self.width, self.period, self.keep = width, period, keep
        self.stamps: list[np.ndarray] = []
        self.rows: list[np.ndarray] = []
        self.last_bucket = -np.inf

    def add(self, stamps: np.ndarray, rows: np.ndarray) -> None:
        """Rows in arrival order; thinned to one a bucket where ``period`` > 0."""
        if not len(stamps):
            return
        if self.period > 0:
            bucket = np.floor(stamps / self.period)
            if self.keep == 'first':
                new = np.concatenate([[bucket[0] != self.last_bucket], bucket[1:] != bucket[:-1]])
            else:                      # the last of each bucket seen in this batch
                new = np.concatenate([bucket[1:] != bucket[:-1], [True]])
            self.last_bucket = bucket[-1]
            stamps, rows = stamps[new], rows[new]
        self.stamps.append(stamps)
        self.rows.append(rows)
        if len(self.stamps) >= SERIES_PIECES:          # few large arrays, not many small
            self.arrays()

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps (K,), rows (K, D)), in arrival order; the series keeps them as one
        array each from then on (no second copy)."""
        if not self.stamps:
            return np.zeros(0), np.zeros((0, self.width))
        if len(self.stamps) > 1:
            self.stamps = [np.concatenate(self.stamps)]
            self.rows = [np.concatenate(self.rows).reshape(-1, self.width)]
        return self.stamps[0], self.rows[0].reshape(-1, self.width)


class _Gaps:
    """Arrival figures of one topic in bounded memory: count, span, and the gaps between
    arrivals in a histogram of log-spaced bins (1 % wide, 1 us to 1000 s)."""

    EDGES = np.logspace(-6, 3, 9 * 230 + 1)

    def __init__(self) -> None:
        self.count = 0
        self.first = self.last = None
        self.histogram = np.zeros(len(self.EDGES) + 1, dtype=np.int64)
        self.largest = 0.0

    def add_values(self, values: np.ndarray) -> None:
        """Count values [s] (gaps, or ages) into the histogram."""
        if len(values):
            self.largest = max(self.largest, float(values.max()))
            self.histogram += np.bincount(np.searchsorted(self.EDGES, values),
                                          minlength=len(self.histogram))

    def add_arrivals(self, log_times_ns: np.ndarray) -> None:
        """Arrival times [ns] of the next messages, in order."""
        t = np.sort(log_times_ns)
        if self.last is None:
            self.first = int(t[0])
        else:
            t = np.concatenate([[self.last], t])
        self.count += len(log_times_ns)
        self.last = int(t[-1])
        self.add_values(np.diff(t) * 1e-9)

    def quantile(self, q: float) -> float:
        """The value [s] below which a share q of those counted lie (a bin's upper edge)."""
        total = self.histogram.sum()
        if not total:
            return 0.0
        j = int(np.searchsorted(np.cumsum(self.histogram), q * total))
        return float(min(self.EDGES[min(j, len(self.EDGES) - 1)], self.largest))

    def figures(self) -> dict[str, float]:
        """Messages, rate [Hz] over the topic's own span, and the p50 / p99 / max gap
        between arrivals [ms] (graph.json's ``arrival``)."""
        span = (self.last - self.first) * 1e-9 if self.count > 1 else 0.0
        return {'messages': self.count,
                'rate_hz': (self.count - 1) / span if span > 0 else 0.0,
                'gap_p50_ms': self.quantile(0.5) * 1e3, 'gap_p99_ms': self.quantile(0.99) * 1e3,
                'gap_max_ms': self.largest * 1e3}


TRIM_EVERY = 64
"""Chunks of the log read between two :func:`return_free_memory` calls."""


def return_free_memory() -> None:
    """Give the heap's free pages back to the system (glibc's ``malloc_trim``; nothing
    elsewhere). The batches' many short-lived payloads and arrays leave the heap
    fragmented: on a 600 s Fig. 13 log the process held 120 MB more than it used
    (benchmarks/bench_summary.py)."""
    global _MALLOC_TRIM
    if _MALLOC_TRIM is None:
        try:
            _MALLOC_TRIM = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6').malloc_trim
        except (OSError, AttributeError):          # not glibc: nothing to give back
            _MALLOC_TRIM = False
    if _MALLOC_TRIM:
        _MALLOC_TRIM(0)


_MALLOC_TRIM = None


class _Topic:
    """One topic's messages waiting for their batch: arrival times [ns] (counted into
    :class:`_Gaps`) and, where the topic is decoded, the payloads, handed to ``flush(receive
    times [s], payloads)`` once :data:`BATCH` messages (or more: a chunk's) wait."""

    def __init__(self, flush=None) -> None:
        self.times: list[int] = []
        self.data: list[bytes] = []
        self.gaps = _Gaps()
        self.flush_to = flush

    def extend(self, log_times_ns: list[int], datas: list[bytes]) -> None:
        """The next messages of the topic, in arrival order."""
        self.times.extend(log_times_ns)
        if self.flush_to is not None:
            self.data.extend(datas)
        if len(self.times) >= BATCH:
            self.flush()

    def flush(self) -> None:
        if not self.times:
            return
        times = np.array(self.times, dtype=np.int64)
        self.gaps.add_arrivals(times)
        if self.flush_to is not None:
            self.flush_to(times * 1e-9, self.data)
        self.times, self.data = [], []


def result_from_log(path: str, scenario: Scenario, *, t0: float | None = None,
                    period: float | None = None) -> tuple[SimResult, dict, dict]:
    """SimResult of a recorded graph run, counts of what the log held, and what was
    skipped (``skipped``: '<stream>: <cause>' counts; ``holds_over_1s``: :func:`long_holds`),
    with sim_world's flight minima (``flight``), each topic's arrival figures
    (``arrival``) and the neighbour data's age (``neighbour_age``).

    Read in one pass, in bounded memory: each topic's messages are decoded in batches of
    :data:`BATCH` and kept at most once a ``period`` [s] (:func:`summary_period` unless
    given; the governor's dt for the shipped scenarios, so nothing is thinned there).

    Read defensively: anyone on the domain may have published on the recorded topics, so
    a message that does not decode, has the wrong size, is not finite or absurd, carries a
    stamp far from its receive time, or (odometry) leaves the one track sim_world flew is
    skipped and counted, never fatal. ``t0`` is the ROS time [s] of scenario time 0
    (derg_run passes the moment the player started); without it, the first goal of the
    schedule (or the first wand pose) dates it. Raises ValueError only when no agent's
    odometry could be read at all.
    """
    ids = [a.id for a in scenario.agents]
    n = len(ids)
    period = summary_period(scenario) if period is None else period
    skipped = SkipCounter()
    starts = scenario.initial_references()
    pv_c = pose_codec()
    handlers: dict[str, Callable[[np.ndarray, list[bytes]], None]] = {}
    """Per decoded topic, what takes a batch (receive times [s], payloads)."""

    def states_of(k: int) -> tuple[_Series, Callable]:
        topic, codec = odom_topic(ids[k]), odometry_codec(body_frame(ids[k]))
        series, track = _Series(12, period, 'first'), VehicleTrack(starts[k, :3])

        def flush(received: np.ndarray, datas: list[bytes]) -> None:
            values, stamps, matched = codec.decode_batch(datas)
            x, ok = states_from_odometry_rows(values)
            for j in np.flatnonzero(~matched):               # another layout: rclpy
                try:
                    x[j], stamps[j] = decode_odometry(datas[j], codec)
                    ok[j] = True
                except Exception:                           # noqa: BLE001
                    ok[j] = False
            bad = ~ok
            for _ in range(int(bad.sum())):
                skipped.skip(topic, 'not decodable (frame, quaternion or layout)')
            good = ok & np.isfinite(x).all(axis=1) & np.isfinite(stamps)
            for _ in range(int((ok & ~good).sum())):
                skipped.skip(topic, 'not finite')
            sane = good & (np.abs(np.nan_to_num(x[:, POS], nan=np.inf)).max(axis=1)
                           <= ABSURD_POSITION)
            for _ in range(int((good & ~sane).sum())):
                skipped.skip(topic, f'absurd (|x| > {ABSURD_POSITION:g} m)')
            timely = sane & (np.abs(np.nan_to_num(stamps, nan=np.inf) - received)
                             <= LOG_STAMP_TOLERANCE)
            for _ in range(int((sane & ~timely).sum())):
                skipped.skip(topic, 'stamp far from its receive time')
            x, stamps = x[timely], stamps[timely]
            order = np.argsort(stamps, kind='stable')
            x, stamps = x[order], stamps[order]
            # sim_world's flight is one continuous track from the spawn point: what leaves
            # it (a spoofed jump, a second source) disagrees with the flight
            flown = track.keep(stamps, x[:, POS], np.linalg.norm(x[:, VEL], axis=-1))
            for _ in range(int((~flown).sum())):
                skipped.skip(topic, 'spoofed (leaves the one track sim_world flew)')
            series.add(stamps[flown], x[flown])

        return series, flush

    def poses_of(topic: str, restamp: bool) -> _Series:
        """References of a topic; a stamp far from its receive time is skipped, or, for
        commands (``restamp``: goals, wand poses), replaced by the receive time."""
        series = _Series(4, period, 'last')

        def flush(received: np.ndarray, datas: list[bytes]) -> None:
            values, stamps, matched = pv_c.decode_batch(datas)
            refs, ok = references_from_pose_rows(values)
            for j in np.flatnonzero(~matched):
                try:
                    refs[j], stamps[j] = decode_reference(datas[j], pv_c)
                    ok[j] = True
                except Exception:                           # noqa: BLE001
                    ok[j] = False
            for _ in range(int((~ok).sum())):   # refused by the agent too (logged there)
                skipped.skip(topic, 'not decodable (frame, position or quaternion)')
            far = ok & ~(np.abs(np.nan_to_num(stamps, nan=np.inf) - received)
                         <= LOG_STAMP_TOLERANCE)
            if restamp:
                for _ in range(int(far.sum())):
                    skipped.skip(topic, 'restamped with its receive time')
                stamps = np.where(far, received, stamps)
                keep = ok
            else:
                for _ in range(int(far.sum())):
                    skipped.skip(topic, 'stamp far from its receive time')
                keep = ok & ~far
            series.add(stamps[keep], refs[keep])

        handlers[topic] = flush
        return series

    def arrays_of(topic: str, width: int, thin: float,
                  columns: list[int] | None = None) -> _Series:
        """Float64MultiArray rows of exactly ``width`` values, stamped with their receive
        time, of which only ``columns`` are kept (all without it); the others are skipped
        and counted."""
        series = _Series(width if columns is None else len(columns), thin, 'last')

        def flush(received: np.ndarray, datas: list[bytes]) -> None:
            rows = np.full((len(datas), width), np.nan)
            keep = np.zeros(len(datas), dtype=bool)
            for idx, values, _ in multiarray_batches(datas):
                if values is None:
                    skipped.skip(topic, 'not decodable')
                elif values.shape[1] != width:
                    for _ in idx:
                        skipped.skip(topic, f'{values.shape[1]} values, expected {width}')
                else:
                    rows[idx], keep[idx] = values, True
            kept = rows[keep] if columns is None else rows[keep][:, columns]
            series.add(received[keep], kept)

        handlers[topic] = flush
        return series

    ages = _Gaps()                    # the neighbour data's age, in the same histogram

    def neighbours_flush(received: np.ndarray, datas: list[bytes]) -> None:
        for idx, values, dims in multiarray_batches(datas):
            width = dims[1] if len(dims) == 2 else len(NEIGHBOUR_FIELDS)
            if values is None or not width or values.shape[1] % width:
                continue                                    # skipped (not judged here)
            stamps = values.reshape(len(idx), -1, width)[:, :, 1]
            age = (received[idx][:, None] - stamps).ravel()
            age = age[np.isfinite(age) & (age >= 0.0)]
            ages.count += len(age)
            ages.add_values(age)

    odometry = [states_of(k) for k in range(n)]
    for k, i in enumerate(ids):
        handlers[odom_topic(i)] = odometry[k][1]
        handlers[radio_odom_topic(i)] = odometry[k][1]    # a log of the radio-rate copies
        handlers[neighbours_topic(i)] = neighbours_flush
    pv = [poses_of(pv_topic(i), restamp=False) for i in ids]
    for i in ids:
        handlers[radio_pv_topic(i)] = handlers[pv_topic(i)]
    goal_series = [poses_of(goal_topic(i), restamp=True) for i in ids]
    wand_series = poses_of(WAND_TOPIC, restamp=True)
    motors = arrays_of(MOTORS_TOPIC, 4 * n, period)
    diagnostics = [arrays_of(diagnostics_topic(i), len(DIAGNOSTIC_FIELDS), period,
                             [DIAGNOSTIC_FIELDS.index(f) for f in SUMMARY_DIAGNOSTICS])
                   for i in ids]
    clearance = arrays_of(CLEARANCE_TOPIC, len(CLEARANCE_FIELDS), 0.0)
    topics: dict[str, _Topic] = {}
    for chunk, batch in enumerate(read_log_batches(path)):
        if chunk % TRIM_EVERY == TRIM_EVERY - 1:
            return_free_memory()
        for topic, (log_times, datas) in batch.items():
            entry = topics.get(topic)
            if entry is None:
                entry = topics[topic] = _Topic(handlers.get(topic))
            entry.extend(log_times, datas)
    for entry in topics.values():
        entry.flush()
    counts = {topic: entry.gaps.count for topic, entry in topics.items()}

    states = []
    for series, _ in odometry:
        t_arr, x_arr = series.arrays()
        t_arr, first = np.unique(t_arr, return_index=True)   # sorted, one state a stamp
        states.append((t_arr, x_arr[first]))
        series.stamps, series.rows = [], []                    # one copy is enough
    if all(len(t) == 0 for t, _ in states):
        raise ValueError(f'{path}: no odometry of any agent could be read from the log')
    base = np.unique(np.concatenate([t for t, _ in states]))
    goals = [g.arrays() for g in goal_series]
    wand_t, wand_v = wand_series.arrays()
    if t0 is None:
        if scenario.wand is not None and len(wand_t):
            t0 = wand_t.min()
        else:
            firsts = [g_t.min() - min(g.t for g in a.goals)
                      for (g_t, _), a in zip(goals, scenario.agents) if len(g_t) and a.goals]
            t0 = min(firsts) if firsts else base[0]
    keep = (base >= t0) & (base <= t0 + scenario.duration)
    if not keep.any():
        raise ValueError(f'{path}: no odometry stamped within the scenario window '
                         f'[{t0:.3f}, {t0 + scenario.duration:.3f}] s ({len(base)} states '
                         f'outside it, from {base[0]:.3f} to {base[-1]:.3f} s)')
    stale = keep & ~fresh_everywhere(base, [t for t, _ in states],
                                     max_age=state_max_age(period))
    times = base[keep & ~stale]
    return_free_memory()
    x = np.empty((len(times), n, 12))
    v = np.empty((len(times), n, 4))
    first_steps = {}
    for k, (t, xs) in enumerate(states):
        x[:, k] = _hold(times, t, xs, np.full(12, np.nan))
        pv_t, pv_v = pv[k].arrays()
        v[:, k] = _hold(times, pv_t, pv_v, starts[k])
        first_steps[str(ids[k])] = first_step_after_goal(goals[k][0], pv_t, pv_v)
        pv[k] = None                                           # held: not needed again
    pair_distance = same_stamp_pair_distances(times, states,
                                              cylinder=scenario.agents_are_cylinders)
    del states
    return_free_memory()
    if scenario.wand is not None:
        offsets = np.array([a.offset for a in scenario.agents])
        r_all = (formation_references(wand_v[:, :3], offsets, scenario.face_wand)
                 if len(wand_t) else None)
        r = np.stack([_hold(times, wand_t, r_all[:, k] if r_all is not None else [],
                            starts[k]) for k in range(n)], axis=1)
    else:
        r = np.stack([_hold(times, g_t, g_v, starts[k]) for k, (g_t, g_v) in enumerate(goals)],
                     axis=1)
    motors_t, motors_v = motors.arrays()
    voltages = _hold(times, motors_t, motors_v.reshape(-1, n, 4), np.full((n, 4), np.nan))
    thrust = wrench_from_voltages(voltages, mixer_matrix(scenario.vehicle))[..., 0]
    delta = {k: np.full((len(times), n), np.nan) for k in SUMMARY_MARGINS}
    codes = np.zeros((len(times), n))
    series = []
    for k in range(n):
        stamps, rows = diagnostics[k].arrays()
        diagnostics[k] = None                                  # held below: not needed again
        hold = rows[:, SUMMARY_DIAGNOSTICS.index('hold')]
        hold = np.where(np.isfinite(hold), hold, 0.0)
        silent = rows[:, SUMMARY_DIAGNOSTICS.index('silent_neighbour')]
        order = np.argsort(stamps, kind='stable')
        window = (stamps[order] >= t0) & (stamps[order] <= t0 + scenario.duration)
        series.append((stamps[order][window] - t0, hold[order][window],
                       silent[order][window]))
        if not len(stamps):
            continue
        for key in delta:
            delta[key][:, k] = _hold(times, stamps, rows[:, SUMMARY_DIAGNOSTICS.index(key)],
                                     np.nan)
        codes[:, k] = _hold(times, stamps, hold, 0.0)
    held = codes > 0
    unstable = unstable_along(times, x)[-1] if len(times) else np.zeros(n, bool)
    result = SimResult(t=times - t0, x=x, v=v, r=r, voltages=voltages, thrust=thrust,
                       delta=delta, unstable=unstable, crashed=np.zeros(n, bool),
                       pair_distance=pair_distance, held=held)
    _, windows = clearance.arrays()
    age = ({'rows': int(ages.count), 'p50_ms': ages.quantile(0.5) * 1e3,
            'p99_ms': ages.quantile(0.99) * 1e3, 'max_ms': ages.largest * 1e3}
           if ages.count else {})
    report = {'skipped': dict(skipped), 'skipped_total': int(sum(skipped.values())),
              'holds_over_1s': long_holds(series, ids),
              'flight': flight_minima(windows, scenario.vehicle.radius),
              'arrival': {topic: e.gaps.figures() for topic, e in sorted(topics.items())},
              'neighbour_age': age, 'period': period, 'stale_rows': int(stale.sum()),
              'first_step_after_goal': first_step_figures(first_steps, period)}
    return result, counts, report


def first_step_after_goal(goal_stamps: np.ndarray, pv_stamps: np.ndarray,
                          pv: np.ndarray) -> float | None:
    """Seconds from an agent's first goal (its stamp) to the first recorded p^v stamped
    after it that differs from the last one before it: how long the goal waited for a
    governed step that moved p^v. None without a goal or a p^v, or when p^v never moved
    after the goal (held to the end, or the goal was where p^v already was)."""
    if not len(goal_stamps) or not len(pv_stamps):
        return None
    t_goal = float(goal_stamps.min())
    before = np.flatnonzero(pv_stamps <= t_goal)
    base = pv[before[-1]] if before.size else pv[0]
    moved = np.flatnonzero((pv_stamps > t_goal) & (np.abs(pv - base).max(axis=-1) > 0.0))
    return float(pv_stamps[moved[0]] - t_goal) if moved.size else None


def first_step_figures(per_agent: dict[str, float | None], period: float) -> dict:
    """graph.json's ``first_step_after_goal``: each agent's :func:`first_step_after_goal`
    [ms] (None: never moved), the largest, and the resolution [ms] (the summary keeps one
    p^v a ``period``)."""
    known = [s for s in per_agent.values() if s is not None]
    return {'per_agent_ms': {i: (s * 1e3 if s is not None else None)
                             for i, s in per_agent.items()},
            'max_ms': max(known) * 1e3 if known else None,
            'never_moved': [i for i, s in per_agent.items() if s is None],
            'resolution_ms': period * 1e3}


def verdicts_from_flight(summary: dict, flight: dict) -> dict:
    """summary.json's collision verdicts and clearances taken from sim_world's own minima
    (:func:`flight_minima`), not from the recorded odometry (a topic anyone can publish
    on): ``collisions`` becomes the number of sim_world's clearance windows with a
    collision (``collisions_source`` says so), the odometry's count is kept as
    ``collisions_recorded``, and the minima are sim_world's. Without windows, the summary
    is returned as it is, ``collisions_source`` 'recorded odometry'."""
    out = dict(summary)
    if not flight.get('windows'):
        out['collisions_source'] = 'recorded odometry'
        return out
    out.update({'collisions_recorded': summary['collisions'],
                'collisions': flight['collision_windows'],
                'collisions_source': 'sim_world (/sim_world/clearance windows with a '
                                     'collision, every physics step)',
                'min_pair_distance': flight['min_pair_distance'],
                'min_obstacle_clearance': flight['min_obstacle_clearance'],
                'min_wall_clearance': flight['min_wall_clearance']})
    return out
