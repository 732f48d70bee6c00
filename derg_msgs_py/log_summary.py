"""From the MCAP log of a graph run to the same SimResult, summary.json and plots as derg_sim.

Time base: sim_world's odometry stamps (500 Hz). Scenario time 0 is the start of the goal
schedule (first goal stamp minus its scenario time) or of the wand path (first wand pose).
p^v, goals, wand poses, motor voltages and diagnostics are held (zero-order) onto that base.
The agents' pair distance is taken only between states of one stamp
(:func:`same_stamp_pair_distances`), and sim_world's own minima over every physics step
(``/sim_world/clearance``) are read beside it (:func:`flight_minima`).
"""

from __future__ import annotations

import numpy as np
from rclpy.serialization import deserialize_message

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
)
from derg_msgs_py.codecs import (
    CLEARANCE_FIELDS,
    DIAGNOSTIC_FIELDS,
    decode_odometry,
    decode_reference,
    neighbours_from_message,
    odometry_codec,
    pose_codec,
)
from derg_msgs_py.mcap_log import message_class, read_log
from derg_ros.model import POS, VEL, mixer_matrix, wrench_from_voltages
from derg_ros.plausibility import ABSURD_POSITION, one_vehicle_track
from derg_ros.scenario import Scenario
from derg_ros.simulator import SimResult
from derg_ros.teleop import formation_references
from derg_ros.verdicts import collided, unstable_along, wall_violated
from derg_ros.world import agent_distance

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


def _array_rows(payloads: list, width: int, stream: str, skipped: SkipCounter
                ) -> tuple[list[int], np.ndarray]:
    """The Float64MultiArray payloads of a stream that hold exactly ``width`` values, as
    rows (kept indices, (K, width)); the others are skipped and counted."""
    kept, rows = [], []
    for k, (schema, data) in enumerate(payloads):
        try:
            row = np.asarray(deserialize_message(data, message_class(schema)).data, float)
        except Exception:                                   # noqa: BLE001
            skipped.skip(stream, 'not decodable')
            continue
        if row.size != width:
            skipped.skip(stream, f'{row.size} values, expected {width}')
            continue
        kept.append(k)
        rows.append(row)
    return kept, np.array(rows).reshape(-1, width)


def flight_minima(rows: np.ndarray, radius: float) -> dict:
    """sim_world's own minima over every physics step it published a window of
    (``/sim_world/clearance`` rows of :data:`CLEARANCE_FIELDS`), for the whole run:
    ``windows``, their simulated time span [s], the smallest pair distance, obstacle
    clearance (9) and wall clearance (8) [m] (None where the world has none, or where a
    state was not finite), and the verdicts from them: ``collision`` (as the
    simulator's, :func:`~derg_ros.verdicts.collided`, walls included) and its wall part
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
    from derg_ros.agent import HOLD_REASONS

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


def result_from_log(path: str, scenario: Scenario, *, t0: float | None = None
                    ) -> tuple[SimResult, dict, dict]:
    """SimResult of a recorded graph run, counts of what the log held, and what was
    skipped (``skipped``: '<stream>: <cause>' counts; ``holds_over_1s``: :func:`long_holds`).

    Read defensively: anyone on the domain may have published on the recorded topics, so
    a message that does not decode, has the wrong size, is not finite, or carries a stamp
    far from its receive time is skipped and counted, never fatal. ``t0`` is the ROS time
    [s] of scenario time 0 (derg_run passes the moment the player started); without it,
    the first goal of the schedule (or the first wand pose) dates it. Raises ValueError
    only when no agent's odometry could be read at all.
    """
    ids = [a.id for a in scenario.agents]
    n = len(ids)
    skipped = SkipCounter()
    streams: dict[str, tuple[list, list]] = {}
    for topic, schema, log_time, data in read_log(path):
        stamps, payloads = streams.setdefault(topic, ([], []))
        stamps.append(log_time * 1e-9)
        payloads.append((schema, data))
    odom_codecs = [odometry_codec(body_frame(i)) for i in ids]
    starts = scenario.initial_references()[:, :3]
    pv_c = pose_codec()

    def entries(topic: str) -> list[tuple[float, bytes]]:
        received, payloads = streams.get(topic, ([], []))
        return [(t, data) for t, (_, data) in zip(received, payloads)]

    def decode_states(k: int) -> tuple[np.ndarray, np.ndarray]:
        topic = odom_topic(ids[k])
        t, xs = [], []
        for received, data in entries(topic):
            try:
                x, stamp = decode_odometry(data, odom_codecs[k])
            except Exception:                               # noqa: BLE001
                skipped.skip(topic, 'not decodable (frame, quaternion or layout)')
                continue
            if not np.isfinite(x).all():
                skipped.skip(topic, 'not finite')
                continue
            if not np.abs(x[POS]).max() <= ABSURD_POSITION:
                skipped.skip(topic, f'absurd (|x| > {ABSURD_POSITION:g} m)')
                continue
            if not abs(stamp - received) <= LOG_STAMP_TOLERANCE:
                skipped.skip(topic, 'stamp far from its receive time')
                continue
            t.append(stamp)
            xs.append(x)
        t_arr, x_arr = np.array(t), np.array(xs).reshape(-1, 12)
        order = np.argsort(t_arr, kind='stable')
        t_arr, x_arr = t_arr[order], x_arr[order]
        # sim_world's flight is one continuous track from the spawn point: what leaves it
        # (a spoofed jump, a second source) disagrees with the flight
        flown = one_vehicle_track(t_arr, x_arr[:, POS], np.linalg.norm(x_arr[:, VEL], axis=-1),
                                  start=starts[k])
        for _ in range(int((~flown).sum())):
            skipped.skip(topic, 'spoofed (leaves the one track sim_world flew)')
        t_arr, x_arr = t_arr[flown], x_arr[flown]
        t_arr, first = np.unique(t_arr, return_index=True)   # sorted, one state a stamp
        return t_arr, x_arr[first]

    def decode_poses(topic: str, restamp: bool) -> tuple[np.ndarray, np.ndarray]:
        """References of a topic; a stamp far from its receive time is skipped, or, for
        commands (``restamp``: goals, wand poses), replaced by the receive time."""
        t, v = [], []
        for received, data in entries(topic):
            try:
                ref, stamp = decode_reference(data, pv_c)
            except Exception:                               # noqa: BLE001
                skipped.skip(topic, 'not decodable (frame, position or quaternion)')
                continue          # refused by the agent too (logged there)
            if not abs(stamp - received) <= LOG_STAMP_TOLERANCE:
                if not restamp:
                    skipped.skip(topic, 'stamp far from its receive time')
                    continue
                skipped.skip(topic, 'restamped with its receive time')
                stamp = received
            t.append(stamp)
            v.append(ref)
        return np.array(t), np.array(v).reshape(-1, 4)

    states = [decode_states(k) for k in range(n)]
    if all(len(t) == 0 for t, _ in states):
        raise ValueError(f'{path}: no odometry of any agent could be read from the log')
    base = np.unique(np.concatenate([t for t, _ in states]))
    goals = [decode_poses(goal_topic(i), restamp=True) for i in ids]
    wand_t, wand_v = decode_poses(WAND_TOPIC, restamp=True)
    if t0 is None:
        if scenario.wand is not None and len(wand_t):
            t0 = wand_t.min()
        else:
            firsts = [g_t.min() - min(g.t for g in a.goals)
                      for (g_t, _), a in zip(goals, scenario.agents) if len(g_t) and a.goals]
            t0 = min(firsts) if firsts else base[0]
    keep = (base >= t0) & (base <= t0 + scenario.duration)
    times = base[keep]
    if not len(times):
        raise ValueError(f'{path}: no odometry stamped within the scenario window '
                         f'[{t0:.3f}, {t0 + scenario.duration:.3f}] s ({len(base)} states '
                         f'outside it, from {base[0]:.3f} to {base[-1]:.3f} s)')
    x = np.stack([_hold(times, t, xs, np.full(12, np.nan)) for t, xs in states], axis=1)
    start = scenario.initial_references()
    v = np.stack([_hold(times, *decode_poses(pv_topic(i), restamp=False), start[k])
                  for k, i in enumerate(ids)], axis=1)
    if scenario.wand is not None:
        offsets = np.array([a.offset for a in scenario.agents])
        r_all = (formation_references(wand_v[:, :3], offsets, scenario.face_wand)
                 if len(wand_t) else None)
        r = np.stack([_hold(times, wand_t, r_all[:, k] if r_all is not None else [],
                            start[k]) for k in range(n)], axis=1)
    else:
        r = np.stack([_hold(times, g_t, g_v, start[k]) for k, (g_t, g_v) in enumerate(goals)],
                     axis=1)
    motors_t, motors_payloads = streams.get(MOTORS_TOPIC, ([], []))
    kept, motors_v = _array_rows(motors_payloads, 4 * n, MOTORS_TOPIC, skipped)
    voltages = _hold(times, np.array(motors_t)[kept], motors_v.reshape(-1, n, 4),
                     np.full((n, 4), np.nan))
    thrust = wrench_from_voltages(voltages, mixer_matrix(scenario.vehicle))[..., 0]
    delta = {k: np.full((len(times), n), np.nan) for k in
             ('delta', 'dsm_s', 'dsm_w', 'dsm_o', 'dsm_a', 'dsm_yaw')}
    codes = np.zeros((len(times), n))
    series = []
    for k, i in enumerate(ids):
        topic = diagnostics_topic(i)
        topic_t, payloads = streams.get(topic, ([], []))
        kept, rows = _array_rows(payloads, len(DIAGNOSTIC_FIELDS), topic, skipped)
        stamps = np.array(topic_t)[kept]
        hold = rows[:, DIAGNOSTIC_FIELDS.index('hold')]
        hold = np.where(np.isfinite(hold), hold, 0.0)
        silent = rows[:, DIAGNOSTIC_FIELDS.index('silent_neighbour')]
        order = np.argsort(stamps, kind='stable')
        window = (stamps[order] >= t0) & (stamps[order] <= t0 + scenario.duration)
        series.append((stamps[order][window] - t0, hold[order][window],
                       silent[order][window]))
        if not kept:
            continue
        for key in delta:
            delta[key][:, k] = _hold(times, stamps, rows[:, DIAGNOSTIC_FIELDS.index(key)],
                                     np.nan)
        codes[:, k] = _hold(times, stamps, hold, 0.0)
    held = codes > 0
    unstable = unstable_along(times, x)[-1] if len(times) else np.zeros(n, bool)
    result = SimResult(t=times - t0, x=x, v=v, r=r, voltages=voltages, thrust=thrust,
                       delta=delta, unstable=unstable, crashed=np.zeros(n, bool),
                       pair_distance=same_stamp_pair_distances(
                           times, states, cylinder=scenario.agents_are_cylinders),
                       held=held)
    _, windows = _array_rows(streams.get(CLEARANCE_TOPIC, ([], []))[1],
                             len(CLEARANCE_FIELDS), CLEARANCE_TOPIC, skipped)
    counts = {topic: len(s[0]) for topic, s in streams.items()}
    report = {'skipped': dict(skipped), 'skipped_total': int(sum(skipped.values())),
              'holds_over_1s': long_holds(series, ids),
              'flight': flight_minima(windows, scenario.vehicle.radius)}
    return result, counts, report


def neighbour_data_age(path: str, ids: list[int]) -> dict[str, float]:
    """How old the neighbour data was when it reached the recorder: receive time minus the
    stamp of each shared point [ms], p50 / p99 / max over every row of every
    ``/cf{i}/neighbours`` message. This is the graph's effective radio delay (the radio's
    own delay plus DDS and scheduling latency), the figure to give the offline twin."""
    topics = {neighbours_topic(i) for i in ids}
    ages = []
    for topic, schema, log_time, data in read_log(path):
        if topic not in topics:
            continue
        try:
            _, stamps, _ = neighbours_from_message(deserialize_message(data,
                                                                       message_class(schema)))
        except Exception:                                   # noqa: BLE001 - skipped
            continue
        age = log_time * 1e-9 - stamps
        ages.extend(age[np.isfinite(age)])
    if not ages:
        return {}
    a = np.array(ages) * 1e3
    return {'rows': int(a.size), 'p50_ms': float(np.percentile(a, 50)),
            'p99_ms': float(np.percentile(a, 99)), 'max_ms': float(a.max())}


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
