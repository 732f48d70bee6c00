"""The figures a graph run's summary reports beside its SimResult: sim_world's own clearance
minima and the collision verdicts taken from them (:func:`flight_minima`,
:func:`verdicts_from_flight`), the holds longer than a second (:func:`long_holds`) and how
long each agent's first goal waited for a step (:func:`first_step_after_goal`)."""

from __future__ import annotations

import numpy as np

from derg_ros.core.verdicts import collided, wall_violated

LONG_HOLD = 1.0
"""Holds longer than this [s] are listed in the summary (``holds_over_1s``)."""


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
