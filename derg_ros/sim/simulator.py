"""Offline closed-loop simulator: governor (Algorithm 1) -> PSC (12)-(15) -> physics (3).

Batched over M independent worlds of N agents: the state is one (M, N, 12) array. Per
period dt (500 Hz): read r(t); the radio model delivers neighbour data (100 Hz, delayed,
lossy, range-limited); one governor step per agent gives v; the PSC turns (x, v) into motor
voltages; RK4 integrates the clamped-voltage physics over dt. The same core functions run
in the ROS nodes, and the governor is not rewritten here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from derg_ros.config.scenario import Scenario
from derg_ros.core.admissible import admissible_reference
from derg_ros.core.compiled import kernel, rows
from derg_ros.core.control import PSC_OUT_THRUST, PSC_OUT_VOLTAGES
from derg_ros.core.governor import (
    OUT_DELTA,
    OUT_DSM_A,
    OUT_DSM_O,
    OUT_DSM_S,
    OUT_DSM_W,
    OUT_DSM_YAW,
)
from derg_ros.core.governor_constants import Governor
from derg_ros.core.model import POS, VEL, hover_state
from derg_ros.core.navigation import NEIGHBOUR_COLUMNS
from derg_ros.core.peers.orca import OrcaFilter, orca_references
from derg_ros.core.reanchor import BatchReanchor
from derg_ros.core.verdicts import DEADLOCK_ERROR, REST_WINDOW
from derg_ros.core.world import PackedWorld, World, norm, pack_world, smallest_pair_distance
from derg_ros.design.store import designed_governor
from derg_ros.radio.channel import RadioState
from derg_ros.radio.link import RadioParams, default_radius
from derg_ros.radio.receiver import HOLD_FLAG
from derg_ros.sim.closed_loop import ClosedLoop
from derg_ros.sim.stats import BatchStats

if TYPE_CHECKING:
    from derg_ros.sim.faults import FaultInjection

DSM_COLUMNS = {'delta': OUT_DELTA, 'dsm_s': OUT_DSM_S, 'dsm_w': OUT_DSM_W, 'dsm_o': OUT_DSM_O,
               'dsm_a': OUT_DSM_A, 'dsm_yaw': OUT_DSM_YAW}
"""The recorded DSM terms and their columns in the governor's rows."""
DSM_KEYS = tuple(DSM_COLUMNS)


@dataclass
class SimResult:
    """Recorded trajectories of one world, every governor period. T steps, N agents."""

    t: np.ndarray
    """Time [s], (T,)."""
    x: np.ndarray
    """State at t, (T, N, 12)."""
    v: np.ndarray
    """Applied reference used over [t, t + dt), (T, N, 4)."""
    r: np.ndarray
    """Desired reference at t, (T, N, 4)."""
    voltages: np.ndarray
    """Commanded (unclamped) motor voltages [V], (T, N, 4)."""
    thrust: np.ndarray
    """Commanded total thrust [N], (T, N)."""
    delta: dict[str, np.ndarray]
    """DSM terms delta, dsm_s, dsm_w, dsm_o, dsm_a, dsm_yaw, each (T, N)."""
    unstable: np.ndarray
    """Per agent, ever unstable (:func:`~derg_ros.core.instability.unstable_now`), (N,)."""
    crashed: np.ndarray
    """Per agent, frozen after flipping, (N,)."""
    pair_distance: np.ndarray
    """Smallest distance between two agents' positions at each step [m] (xy for
    cylindrical agents), (T,); +inf with one agent."""
    held: np.ndarray
    """Steps where an agent held v because of stale neighbour data, (T, N)."""


@dataclass(frozen=True)
class Teleport:
    """Vehicles moved by hand at time ``t`` [s]: every state's position shifted by
    ``offset`` [m; world], broadcast to (M, N, 3); velocity and attitude kept."""

    t: float
    offset: np.ndarray


ARRIVED_ERROR = 0.01
"""A world whose every agent is this close to its goal [m] ... """
ARRIVED_SPEED = 0.01
"""... and slower than this [m/s], after the last reference switch, has arrived: at rest at
admissible, well-separated goals nothing about it changes any more (see
:func:`simulate_batch`, ``retire_arrived``)."""
RETIRE_EVERY = 250
"""Steps between the arrival checks (0.5 s at 500 Hz)."""
ARRIVAL_EVERY = 50
"""Steps between the checks of ``BatchStats.arrival_time`` (0.1 s at 500 Hz)."""


def _world_rows(world: World, keep: np.ndarray) -> World:
    """The worlds ``keep`` of a World whose obstacle arrays may lead with (M, 1)."""
    base = {'wall_normals': 2, 'wall_offsets': 1, 'obstacle_centers': 2, 'obstacle_radii': 1,
            'obstacle_is_cylinder': 1}
    return World(**{name: (a[keep] if a.ndim > base[name] else a)
                    for name, a in ((n, getattr(world, n)) for n in base)})


def _stats_rows(stats: BatchStats, keep: np.ndarray) -> BatchStats:
    """The worlds ``keep`` of a BatchStats."""
    return BatchStats(**{f: getattr(stats, f)[keep] for f in BatchStats.__dataclass_fields__})


@kernel
def _smallest_pair_rows(p: np.ndarray, cylinder: bool, out: np.ndarray) -> None:
    for w in range(p.shape[0]):
        out[w] = smallest_pair_distance(p[w], cylinder)


def pair_distances(p: np.ndarray, cylinder: bool) -> np.ndarray:
    """Smallest distance between distinct agents in the agents' metric, (..., N, 3) ->
    (...); +inf when N < 2 (compiled).

    The square root is taken of the smallest squared distance only: sqrt is monotone and
    correctly rounded, so this is bit for bit the smallest of the distances."""
    p = np.asarray(p, dtype=np.float64)
    lead, n = p.shape[:-2], p.shape[-2]
    out = np.empty(math.prod(lead))
    _smallest_pair_rows(rows(p, lead, (n, 3)), bool(cylinder), out)
    return out.reshape(lead)


def first_steps_at_or_after(times: np.ndarray, dt: float) -> np.ndarray:
    """Index of the first step k (at t = k dt) at or after each time [s]: where a goal or
    wand sample that changes r at ``times`` takes effect, so that none is lost between two
    steps (a goal at 0.3027 s acts from 0.304 s). A time within 1e-9 dt past a step counts
    as that step (times written on the grid, 0.3 = 150 dt, are not moved by rounding)."""
    return np.ceil(np.asarray(times, dtype=float) / dt - 1e-9).astype(int)


def orca_filters(gov: Governor, packed: PackedWorld, index: np.ndarray, m: int, n: int,
                 dt: float) -> list[list[OrcaFilter]]:
    """One :class:`~derg_ros.core.peers.orca.OrcaFilter` per agent of M worlds of N (each with
    its world's obstacles; ``index`` (M N,) the agents' packed world rows); ValueError for
    a world ORCA cannot fly (not planar)."""
    return [[OrcaFilter(walls=packed.walls[index[w * n]], obstacles=packed.obstacles[index[w * n]],
                        c=gov.constants, dt=dt) for _ in range(n)] for w in range(m)]


def orca_step(filters: list[list[OrcaFilter]], x: np.ndarray, v: np.ndarray, goal: np.ndarray,
              state: RadioState | None, t: float, gov: Governor) -> np.ndarray:
    """ORCA's next applied references (M, N, 4) from the sensed states ``x`` (M, N, 12):
    each agent's neighbour rows are the radio's at its own position (shared positions and
    velocities, stale margins; a receiver with stale data holds)."""
    m, n = v.shape[:2]
    if state is not None:
        rows_, hold = state.neighbour_rows(
            t, x[..., POS], gov.reference_filter.worst_case_s_a(gov.erg.s_a),
            gov.erg.speed_bound)
    else:
        rows_, hold = np.zeros((m, n, 0, NEIGHBOUR_COLUMNS)), np.zeros((m, n), dtype=bool)
    return np.stack([orca_references(filters[w], x=x[w], v=v[w], goal=goal[w],
                                     neighbours=rows_[w], hold=hold[w])[0]
                     for w in range(m)])


PROGRESS_EVERY = 500
"""Steps between two calls of :func:`simulate_batch`'s ``progress`` (1 s at 500 Hz)."""


def simulate_batch(x0: np.ndarray, v0: np.ndarray,
                   reference_at: Callable[[float], np.ndarray], switch_times: np.ndarray,
                   world: World, gov: Governor, duration: float, *,
                   radio: RadioParams | None = None, governor_on: bool = True,
                   record: bool = False,
                   retire_arrived: bool = False,
                   progress: Callable[[int, int], None] | None = None,
                   faults: FaultInjection | None = None,
                   teleports: Sequence[Teleport] = (),
                   reanchor: bool = False
                   ) -> tuple[BatchStats, dict | None]:
    """Closed loop of M worlds x N agents from hover; returns running stats (+ records).

    Parameters
    ----------
    x0, v0 : (M, N, 12) initial states and (M, N, 4) initial references.
    reference_at : t -> (M, N, 4) desired references; evaluated at 0 and at switch times.
    switch_times : times [s] at which the references change.
    world : walls and obstacles; obstacle arrays may lead with (M, 1) for per-world layouts.
    gov : governor constants (``agent_constraints`` decides whether (37)-(38) apply).
    radio : neighbour data delivery; None is the ideal, fresh, unlimited radio.
    governor_on : False applies v = r (no ERG).
    record : keep every step of every quantity (for plots and summaries).
    retire_arrived : every :data:`RETIRE_EVERY` steps after the last switch, worlds whose
        agents have all arrived (within :data:`ARRIVED_ERROR` of their goals, slower than
        :data:`ARRIVED_SPEED`) leave the batch with their statistics as they stand, and
        the rest run on without them (a campaign's worlds are independent, so the others'
        results do not change; only the random packet-loss draws, if any, are reassigned).
    progress : called as ``progress(steps_done, steps)`` every :data:`PROGRESS_EVERY` steps
        and at the end (a progress bar; never changes the run).
        Their final error and speed are those at the check, within the arrival tolerances
        of their values at the horizon. Not with ``record``.
    faults : model errors, odometry faults, wind and stopped governors injected into the
        plant and the sensors (:class:`derg_ros.sim.faults.FaultInjection`); None: the paper's
        perfect model.
    teleports : vehicles moved by hand (a reset, a restarted simulator): each
        :class:`Teleport` shifts the states at its time, v untouched.
    reanchor : derg_agent's re-anchor of v at a state confirmed outside the certified set
        of v (:class:`~derg_ros.core.reanchor.BatchReanchor`); governed flight never leaves the
        set, so only runs with teleports or faults can differ.
    """
    if record and retire_arrived:
        raise ValueError('retire_arrived needs record=False: retired worlds stop recording')
    m, n, _ = x0.shape
    erg, vehicle = gov.erg, gov.vehicle
    dt = erg.dt
    steps = int(round(duration / dt))
    x, v = x0.copy(), v0.copy()
    r = np.ascontiguousarray(reference_at(0.0), dtype=np.float64)
    goal = admissible_reference(r, world, gov)    # once per reference change, not per step
    packed = pack_world(world)                    # once per change of the worlds
    radio = radio or RadioParams(rate=1.0 / dt, radius=np.inf)
    if gov.reference_filter.shares_positions:     # BVC shares p, as the firmware does
        radio = replace(radio, policy='decentralized')
    radius = radio.radius if radio.radius is not None else default_radius(
        erg.agents.zeta, vehicle.radius, erg.s_a)

    with_velocity = gov.reference_filter.shares_velocities

    def shared_points() -> np.ndarray:
        if with_velocity:                          # cbf_di: positions and velocities
            return np.concatenate((x[..., POS], x[..., VEL]), axis=-1)
        return x[..., POS] if radio.policy == 'decentralized' else v[..., :3]

    cylinder = gov.agents_are_cylinders
    state = (RadioState(radio, shared_points(), dt, radius, cylinder=cylinder) if n > 1
             else None)
    python_filter = governor_on and not gov.reference_filter.compiled   # ORCA
    # ORCA's references come from Python; the compiled step then applies them as given
    loop = ClosedLoop(gov, packed, m, n, governor_on=governor_on and not python_filter,
                      radio=radio)
    orca = orca_filters(gov, packed, loop.index, m, n, dt) if python_filter else None
    stats = BatchStats.start(m, n)
    if faults is not None:
        faults.start(loop, x)
    anchor = BatchReanchor((m, n)) if reanchor and governor_on else None
    teleport_steps = {int(round(j.t / dt)): j for j in teleports}
    rest_from = steps - int(round(REST_WINDOW / dt))   # the steps that end in the last second
    rec = None
    if record:
        rec = {k: np.empty((steps, m, n) + s) for k, s in
               (('x', (12,)), ('v', (4,)), ('r', (4,)), ('u', (4,)), ('thrust', ()))}
        rec.update({k: np.full((steps, m, n), np.nan) for k in DSM_KEYS})
        rec['pair_distance'] = np.empty((steps, m))
        rec['held'] = np.zeros((steps, m, n), bool)
    alive = np.arange(m)                     # original index of each world still running
    retired: list[tuple[np.ndarray, BatchStats]] = []
    last_switch = float(np.max(switch_times)) if len(switch_times) else 0.0
    switch_steps = set(first_steps_at_or_after(switch_times, dt).tolist())
    for k in range(steps):
        t = k * dt
        if progress is not None and k % PROGRESS_EVERY == 0:
            progress(k, steps)
        if k in switch_steps:
            r = reference_at(t)[alive] if len(alive) < m else reference_at(t)
            r = np.ascontiguousarray(r, dtype=np.float64)
            goal = admissible_reference(r, world, gov)
        if retire_arrived and k % RETIRE_EVERY == 0 and t > last_switch:
            error = norm(x[..., POS] - r[..., :3])
            arrived = np.all((error < ARRIVED_ERROR) & (norm(x[..., VEL]) < ARRIVED_SPEED)
                             & ~stats.crashed, axis=-1)
            if arrived.any():
                done = _stats_rows(stats, arrived)
                done.final_error, done.final_speed = error[arrived], norm(x[arrived][..., VEL])
                done.late_speed = done.final_speed
                retired.append((alive[arrived], done))
                keep = ~arrived
                alive, x, v, r, goal = alive[keep], x[keep], v[keep], r[keep], goal[keep]
                stats, world = _stats_rows(stats, keep), _world_rows(world, keep)
                packed = pack_world(world)
                loop.keep_worlds(packed, keep)
                if orca is not None:
                    orca = [f for f, k in zip(orca, keep) if k]
                if state is not None:
                    state.keep_worlds(keep)
                if faults is not None:
                    faults.keep_worlds(keep)
                if anchor is not None:
                    anchor.keep_worlds(keep)
                if not len(alive):
                    break
        if k % ARRIVAL_EVERY == 0 and t > last_switch:
            there = norm(x[..., POS] - r[..., :3]) <= DEADLOCK_ERROR
            stats.arrival_time = np.where(there, np.fmin(stats.arrival_time, t), np.nan)
        if governor_on and state is not None:
            state.update(t, shared_points(), x[..., POS],
                         0.0 if radio.policy == 'decentralized' else erg.s_a)
        if record:
            rec['x'][k], rec['r'][k] = x, r
        if k in teleport_steps:
            x[..., POS] += teleport_steps[k].offset
        sensed = None if faults is None else faults.apply(t, x, loop)
        if anchor is not None:
            anchor.apply(x if sensed is None else sensed, v, gov)
        if orca is not None:
            v[:] = orca_step(orca, x if sensed is None else sensed, v, goal, state, t, gov)
        loop.step(t, x, v, goal, v if orca is not None else r, stats, state, sensed)
        if k >= rest_from:
            np.maximum(stats.late_speed, norm(x[..., VEL]), out=stats.late_speed)
        if record:
            rec['v'][k] = v
            rec['u'][k] = loop.psc[..., PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4]
            rec['thrust'][k] = loop.psc[..., PSC_OUT_THRUST]
            rec['pair_distance'][k] = loop.pairs
            if governor_on:
                for key, column in DSM_COLUMNS.items():
                    rec[key][k] = loop.governed[..., column]
                if state is not None:
                    rec['held'][k] = loop.flags[..., HOLD_FLAG]
    stats.final_error = norm(x[..., POS] - r[..., :3])
    stats.final_speed = norm(x[..., VEL])
    if progress is not None:
        progress(steps, steps)
    if retired:                                   # back in the order of the worlds given
        retired.append((alive, stats))
        order = np.argsort(np.concatenate([idx for idx, _ in retired]))
        stats = BatchStats(**{f: np.concatenate([getattr(st, f) for _, st in retired])[order]
                              for f in BatchStats.__dataclass_fields__})
    return stats, rec


def simulate(scenario: Scenario, governor: Governor | None = None,
             radio: RadioParams | None = None, *,
             progress: Callable[[int, int], None] | None = None) -> SimResult:
    """Run one scenario in closed loop; ``scenario.governor = False`` applies v = r.
    ``progress``: as for :func:`simulate_batch`."""
    n = scenario.n_agents
    gov = governor or designed_governor(scenario.vehicle, scenario.gains, scenario.erg,
                               agent_constraints=n > 1,
                               agents_are_cylinders=scenario.agents_are_cylinders,
                               reference_filter=scenario.reference_filter)
    v0 = scenario.initial_references()[None]
    x0 = hover_state(v0[..., :3], v0[..., 3])
    stats, rec = simulate_batch(
        x0, v0, lambda t: scenario.reference_at(t)[None], scenario.goal_times(),
        scenario.world, gov, scenario.duration, radio=radio or scenario.radio,
        governor_on=scenario.governor, record=True, progress=progress)
    steps = rec['x'].shape[0]
    return SimResult(
        t=np.arange(steps) * scenario.erg.dt, x=rec['x'][:, 0], v=rec['v'][:, 0],
        r=rec['r'][:, 0], voltages=rec['u'][:, 0], thrust=rec['thrust'][:, 0],
        delta={k: rec[k][:, 0] for k in DSM_KEYS}, unstable=stats.unstable[0],
        crashed=stats.crashed[0], pair_distance=rec['pair_distance'][:, 0],
        held=rec['held'][:, 0])
