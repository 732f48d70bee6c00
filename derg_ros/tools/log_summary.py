"""From the MCAP log of a graph run to the same SimResult, summary.json and plots as derg_sim.

Time base: sim_world's odometry stamps (500 Hz). Scenario time 0 is the start of the goal
schedule (first goal stamp minus its scenario time) or of the wand path (first wand pose).
p^v, goals, wand poses, motor voltages and diagnostics are held (zero-order) onto that base.
The agents' pair distance is taken only between states of one stamp
(:func:`same_stamp_pair_distances`), and sim_world's own minima over every physics step
(``/sim_world/clearance``) are read beside it (:func:`~derg_ros.tools.log_figures.flight_minima`).
"""

from __future__ import annotations

import numpy as np

from derg_ros.config.scenario import Scenario
from derg_ros.core.instability import unstable_along
from derg_ros.core.model import mixer_matrix, wrench_from_voltages
from derg_ros.core.teleop import formation_references
from derg_ros.core.world import agent_distance
from derg_ros.sim.simulator import SimResult
from derg_ros.tools.log_buffers import return_free_memory
from derg_ros.tools.log_figures import (
    first_step_after_goal,
    first_step_figures,
    flight_minima,
    long_holds,
)
from derg_ros.tools.log_streams import SUMMARY_DIAGNOSTICS, SUMMARY_MARGINS, LogStreams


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
def summary_period(scenario: Scenario) -> float:
    """The summary's time step [s]: 0 (every recorded state) for a run of at most
    :data:`SUMMARY_AGENT_SAMPLES` governor steps of all its agents, else the step that
    many agent-instants allow (a long run of many agents). sim_world's clearance windows,
    which give the collision verdicts, cover every physics step whatever the period."""
    step = scenario.duration * scenario.n_agents / SUMMARY_AGENT_SAMPLES
    return step if step > scenario.erg.dt else 0.0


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
    period = summary_period(scenario) if period is None else period
    streams = LogStreams(scenario, period)
    streams.read(path)
    states = []
    for series in streams.odometry:
        t_arr, x_arr = series.arrays()
        t_arr, first = np.unique(t_arr, return_index=True)   # sorted, one state a stamp
        states.append((t_arr, x_arr[first]))
        series.stamps, series.rows = [], []                    # one copy is enough
    if all(len(t) == 0 for t, _ in states):
        raise ValueError(f'{path}: no odometry of any agent could be read from the log')
    base = np.unique(np.concatenate([t for t, _ in states]))
    goals = [g.arrays() for g in streams.goals]
    t0 = scenario_start(scenario, base, goals, streams.wand.arrays()[0]) if t0 is None else t0
    keep = (base >= t0) & (base <= t0 + scenario.duration)
    if not keep.any():
        raise ValueError(f'{path}: no odometry stamped within the scenario window '
                         f'[{t0:.3f}, {t0 + scenario.duration:.3f}] s ({len(base)} states '
                         f'outside it, from {base[0]:.3f} to {base[-1]:.3f} s)')
    stale = keep & ~fresh_everywhere(base, [t for t, _ in states],
                                     max_age=state_max_age(period))
    times = base[keep & ~stale]
    return_free_memory()
    x, v, first_steps = held_states(times, states, streams, goals)
    pair_distance = same_stamp_pair_distances(times, states,
                                              cylinder=scenario.agents_are_cylinders)
    del states
    return_free_memory()
    motors_t, motors_v = streams.motors.arrays()
    n = scenario.n_agents
    voltages = _hold(times, motors_t, motors_v.reshape(-1, n, 4), np.full((n, 4), np.nan))
    delta, held, series = held_diagnostics(times, t0, scenario, streams)
    result = SimResult(
        t=times - t0, x=x, v=v, r=desired_references(times, scenario, streams, goals),
        voltages=voltages,
        thrust=wrench_from_voltages(voltages, mixer_matrix(scenario.vehicle))[..., 0],
        delta=delta, unstable=unstable_along(times, x)[-1] if len(times) else np.zeros(n, bool),
        crashed=np.zeros(n, bool), pair_distance=pair_distance, held=held)
    ages = streams.ages
    age = ({'rows': int(ages.count), 'p50_ms': ages.quantile(0.5) * 1e3,
            'p99_ms': ages.quantile(0.99) * 1e3, 'max_ms': ages.largest * 1e3}
           if ages.count else {})
    skipped = streams.skipped
    report = {'skipped': dict(skipped), 'skipped_total': int(sum(skipped.values())),
              'holds_over_1s': long_holds(series, streams.ids),
              'flight': flight_minima(streams.clearance.arrays()[1], scenario.vehicle.radius),
              'arrival': {topic: e.gaps.figures() for topic, e in sorted(streams.topics.items())},
              'neighbour_age': age, 'period': period, 'stale_rows': int(stale.sum()),
              'first_step_after_goal': first_step_figures(first_steps, period)}
    return result, streams.counts(), report


def scenario_start(scenario: Scenario, base: np.ndarray,
                   goals: list[tuple[np.ndarray, np.ndarray]], wand_t: np.ndarray) -> float:
    """The ROS time [s] of scenario time 0 when derg_run did not give it: the first wand
    pose, or the first goal's stamp less its scenario time, or the first state."""
    if scenario.wand is not None and len(wand_t):
        return float(wand_t.min())
    firsts = [g_t.min() - min(g.t for g in a.goals)
              for (g_t, _), a in zip(goals, scenario.agents) if len(g_t) and a.goals]
    return min(firsts) if firsts else base[0]


def held_states(times: np.ndarray, states: list[tuple[np.ndarray, np.ndarray]],
                streams: LogStreams, goals: list[tuple[np.ndarray, np.ndarray]]
                ) -> tuple[np.ndarray, np.ndarray, dict[str, float | None]]:
    """Each agent's state x (T, N, 12) and p^v (T, N, 4) held onto ``times``, and its
    :func:`first_step_after_goal` (by id)."""
    n = len(states)
    x, v = np.empty((len(times), n, 12)), np.empty((len(times), n, 4))
    first_steps = {}
    for k, (t, xs) in enumerate(states):
        x[:, k] = _hold(times, t, xs, np.full(12, np.nan))
        pv_t, pv_v = streams.pv[k].arrays()
        v[:, k] = _hold(times, pv_t, pv_v, streams.starts[k])
        first_steps[str(streams.ids[k])] = first_step_after_goal(goals[k][0], pv_t, pv_v)
        streams.pv[k] = None                                   # held: not needed again
    return x, v, first_steps


def desired_references(times: np.ndarray, scenario: Scenario, streams: LogStreams,
                       goals: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The desired references r (T, N, 4) held onto ``times``: the formation about the
    recorded wand poses, or each agent's recorded goals."""
    starts, n = streams.starts, scenario.n_agents
    if scenario.wand is None:
        return np.stack([_hold(times, g_t, g_v, starts[k])
                         for k, (g_t, g_v) in enumerate(goals)], axis=1)
    wand_t, wand_v = streams.wand.arrays()
    offsets = np.array([a.offset for a in scenario.agents])
    r_all = (formation_references(wand_v[:, :3], offsets, scenario.face_wand)
             if len(wand_t) else None)
    return np.stack([_hold(times, wand_t, r_all[:, k] if r_all is not None else [],
                           starts[k]) for k in range(n)], axis=1)


def held_diagnostics(times: np.ndarray, t0: float, scenario: Scenario, streams: LogStreams
                     ) -> tuple[dict[str, np.ndarray], np.ndarray, list[tuple]]:
    """The margins (each (T, N)) and holds (T, N) of the agents' diagnostics held onto
    ``times``, and each agent's (times from t0, hold, silent neighbour) within the
    scenario window for :func:`long_holds`."""
    n = scenario.n_agents
    delta = {k: np.full((len(times), n), np.nan) for k in SUMMARY_MARGINS}
    codes = np.zeros((len(times), n))
    series = []
    for k in range(n):
        stamps, rows = streams.diagnostics[k].arrays()
        streams.diagnostics[k] = None                          # held below: not needed again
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
    return delta, codes > 0, series


