"""One batch of M worlds of N agents in flight, step by step: what
:func:`derg_ros.sim.simulator.simulate_batch` runs. The radio's delivery, ORCA's Python
filter, the goal switches, the faults, the re-anchor, the teleports and the retirement of
arrived worlds live here, around the compiled step of :mod:`derg_ros.sim.closed_loop`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from derg_ros.config.plant import IdentifiedPlant
from derg_ros.core.admissible import admissible_reference
from derg_ros.core.compiled import kernel, rows
from derg_ros.core.control import PSC_OUT_THRUST, PSC_OUT_VOLTAGES
from derg_ros.core.derg_step import DSM_COLUMNS
from derg_ros.core.governor_constants import Governor
from derg_ros.core.model import POS, VEL
from derg_ros.core.navigation import NEIGHBOUR_COLUMNS
from derg_ros.core.peers.orca import OrcaFilter, orca_references
from derg_ros.core.reanchor import BatchReanchor
from derg_ros.core.verdicts import DEADLOCK_ERROR
from derg_ros.core.world import PackedWorld, World, norm, pack_world, smallest_pair_distance
from derg_ros.radio.channel import RadioState
from derg_ros.radio.link import RadioParams, default_radius
from derg_ros.radio.receiver import HOLD_FLAG
from derg_ros.sim.closed_loop import ClosedLoop
from derg_ros.sim.stats import BatchStats

if TYPE_CHECKING:
    from derg_ros.sim.faults import FaultInjection

DSM_KEYS = tuple(DSM_COLUMNS)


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
:func:`~derg_ros.sim.simulator.simulate_batch`, ``retire_arrived``)."""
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
"""Steps between two calls of ``progress`` of
:func:`~derg_ros.sim.simulator.simulate_batch` (1 s at 500 Hz)."""


class Recording:
    """Every step of every quantity of M worlds of N agents (for plots and summaries):
    ``arrays`` of (T, M, N, ...)."""

    def __init__(self, steps: int, m: int, n: int) -> None:
        rec = {k: np.empty((steps, m, n) + s) for k, s in
               (('x', (12,)), ('v', (4,)), ('r', (4,)), ('u', (4,)), ('thrust', ()))}
        rec.update({k: np.full((steps, m, n), np.nan) for k in DSM_KEYS})
        rec['pair_distance'] = np.empty((steps, m))
        rec['held'] = np.zeros((steps, m, n), bool)
        self.arrays = rec

    def before(self, k: int, x: np.ndarray, r: np.ndarray) -> None:
        """Step k's state and desired reference, before the step."""
        self.arrays['x'][k], self.arrays['r'][k] = x, r

    def after(self, k: int, v: np.ndarray, loop: ClosedLoop, *, governed: bool,
              radio: bool) -> None:
        """Step k's applied reference and the rows the compiled step wrote."""
        rec = self.arrays
        rec['v'][k] = v
        rec['u'][k] = loop.psc[..., PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4]
        rec['thrust'][k] = loop.psc[..., PSC_OUT_THRUST]
        rec['pair_distance'][k] = loop.pairs
        if governed:
            for key, column in DSM_COLUMNS.items():
                rec[key][k] = loop.governed[..., column]
            if radio:
                rec['held'][k] = loop.flags[..., HOLD_FLAG]


class BatchRun:
    """The state of M worlds of N agents in flight and what each step does around the
    compiled step; the arguments are those of :func:`~derg_ros.sim.simulator.simulate_batch`."""

    def __init__(self, x0: np.ndarray, v0: np.ndarray,
                 reference_at: Callable[[float], np.ndarray], world: World, gov: Governor, *,
                 radio: RadioParams | None, governor_on: bool,
                 faults: FaultInjection | None, reanchor: bool,
                 plant: IdentifiedPlant | None = None) -> None:
        m, n, _ = x0.shape
        erg = gov.erg
        self.gov, self.world, self.reference_at, self.m = gov, world, reference_at, m
        self.governor_on, self.faults = governor_on, faults
        self.x, self.v = x0.copy(), v0.copy()
        self.r = np.ascontiguousarray(reference_at(0.0), dtype=np.float64)
        self.goal = admissible_reference(self.r, world, gov)   # once per reference change
        self.packed = pack_world(world)                        # once per change of the worlds
        radio = radio or RadioParams(rate=1.0 / erg.dt, radius=np.inf)
        if gov.reference_filter.shares_positions:     # BVC shares p, as the firmware does
            radio = replace(radio, policy='decentralized')
        self.radio = radio
        radius = radio.radius if radio.radius is not None else default_radius(
            erg.agents.zeta, gov.vehicle.radius, erg.s_a)
        self.state = (RadioState(radio, self.shared_points(), erg.dt, radius,
                                 cylinder=gov.agents_are_cylinders) if n > 1 else None)
        python_filter = governor_on and not gov.reference_filter.compiled   # ORCA
        # ORCA's references come from Python; the compiled step then applies them as given
        self.loop = ClosedLoop(gov, self.packed, m, n, radio=radio,
                               governor_on=governor_on and not python_filter, plant=plant)
        self.orca = (orca_filters(gov, self.packed, self.loop.index, m, n, erg.dt)
                     if python_filter else None)
        self.stats = BatchStats.start(m, n)
        if faults is not None:
            faults.start(self.loop, self.x)
        self.anchor = BatchReanchor((m, n)) if reanchor and governor_on else None
        self.alive = np.arange(m)            # original index of each world still running
        self.retired: list[tuple[np.ndarray, BatchStats]] = []

    def shared_points(self) -> np.ndarray:
        """What each agent shares over the radio: its position and velocity (cbf_di), its
        position (a decentralized policy) or its applied reference's position."""
        x, v = self.x, self.v
        if self.gov.reference_filter.shares_velocities:
            return np.concatenate((x[..., POS], x[..., VEL]), axis=-1)
        return x[..., POS] if self.radio.policy == 'decentralized' else v[..., :3]

    def switch_references(self, t: float) -> None:
        """The desired references change at t (and so the admissible goals)."""
        r = self.reference_at(t)
        r = r[self.alive] if len(self.alive) < self.m else r
        self.r = np.ascontiguousarray(r, dtype=np.float64)
        self.goal = admissible_reference(self.r, self.world, self.gov)

    def retire_arrived(self) -> bool:
        """The worlds whose agents have all arrived leave the batch with their statistics
        as they stand; False when no world is left."""
        x, stats = self.x, self.stats
        error = norm(x[..., POS] - self.r[..., :3])
        arrived = np.all((error < ARRIVED_ERROR) & (norm(x[..., VEL]) < ARRIVED_SPEED)
                         & ~stats.crashed, axis=-1)
        if not arrived.any():
            return True
        done = stats.rows(arrived)
        done.final_error, done.final_speed = error[arrived], norm(x[arrived][..., VEL])
        done.late_speed = done.final_speed
        self.retired.append((self.alive[arrived], done))
        keep = ~arrived
        self.alive, self.x, self.v = self.alive[keep], x[keep], self.v[keep]
        self.r, self.goal = self.r[keep], self.goal[keep]
        self.stats, self.world = stats.rows(keep), _world_rows(self.world, keep)
        self.packed = pack_world(self.world)
        self.loop.keep_worlds(self.packed, keep)
        if self.orca is not None:
            self.orca = [f for f, k in zip(self.orca, keep) if k]
        for part in (self.state, self.faults, self.anchor):
            if part is not None:
                part.keep_worlds(keep)
        return bool(len(self.alive))

    def note_arrivals(self, t: float) -> None:
        """``BatchStats.arrival_time``: from when each agent has been at its goal."""
        there = norm(self.x[..., POS] - self.r[..., :3]) <= DEADLOCK_ERROR
        stats = self.stats
        stats.arrival_time = np.where(there, np.fmin(stats.arrival_time, t), np.nan)

    def step(self, k: int, t: float, rec: Recording | None, teleport: Teleport | None, *,
             late: bool) -> None:
        """Step k at t: the radio's delivery, the faults, the re-anchor, ORCA, then the
        compiled step; ``late``: a step of the last second (``BatchStats.late_speed``)."""
        x, v, state, gov = self.x, self.v, self.state, self.gov
        if self.governor_on and state is not None:
            state.update(t, self.shared_points(), x[..., POS],
                         0.0 if self.radio.policy == 'decentralized' else gov.erg.s_a)
        if rec is not None:
            rec.before(k, x, self.r)
        if teleport is not None:
            x[..., POS] += teleport.offset
        sensed = None if self.faults is None else self.faults.apply(t, x, self.loop)
        if self.anchor is not None:
            self.anchor.apply(x if sensed is None else sensed, v, gov)
        if self.orca is not None:
            v[:] = orca_step(self.orca, x if sensed is None else sensed, v, self.goal, state,
                             t, gov)
        self.loop.step(t, x, v, self.goal, v if self.orca is not None else self.r,
                       self.stats, state, sensed)
        if late:
            np.maximum(self.stats.late_speed, norm(x[..., VEL]), out=self.stats.late_speed)
        if rec is not None:
            rec.after(k, v, self.loop, governed=self.governor_on, radio=state is not None)

    def final_stats(self) -> BatchStats:
        """The statistics of every world given, in their order, with the final error and
        speed of those still flying."""
        stats = self.stats
        stats.final_error = norm(self.x[..., POS] - self.r[..., :3])
        stats.final_speed = norm(self.x[..., VEL])
        if not self.retired:
            return stats
        return BatchStats.in_order([*self.retired, (self.alive, stats)])
