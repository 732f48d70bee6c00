"""One batched step of agents' runtimes (:class:`~derg_ros.runtime.agent.AgentRuntime`): the
receivers' rules on each agent's neighbour table and the governor's rows in one compiled
call (:func:`step_agents`), the neighbour arrays kept between ticks (:class:`PaddedTables`),
and the compilation of every signature a node's tick uses before it says ready
(:func:`compile_step`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from derg_ros.core.compiled import kernel
from derg_ros.core.derg_step import OUT_DELTA, OUT_PROJECTION, OUT_V, governor_rows
from derg_ros.core.governor import GovernorKernel, output_of
from derg_ros.core.governor_constants import Governor
from derg_ros.core.model import hover_state
from derg_ros.core.peers.orca import OrcaFilter, orca_references
from derg_ros.core.projection import PROJECTION_FREE
from derg_ros.radio.neighbour_table import NeighbourTable
from derg_ros.radio.receiver import HOLD_FLAG, QUIET_FLAG, TOO_CLOSE_FLAG, neighbour_rows_into
from derg_ros.runtime.agent import (
    HOLD_NEIGHBOUR_WITHIN_S_A,
    HOLD_NEIGHBOURS,
    HOLD_NONE,
    HOLD_RADIO_QUIET,
    AgentRuntime,
)


class PaddedTables:
    """The neighbour tables of one group of runtimes stepped together (derg_agent's one,
    derg_swarm's N), padded to one (N, K) array and kept: packets arrive at 100 Hz, ticks
    come at 500 Hz, so the arrays are rebuilt only when a table received a packet since
    the last step. The group's owner keeps one (:func:`step_agents`' ``padding``)."""

    def __init__(self) -> None:
        self.tables: tuple[NeighbourTable, ...] = ()
        self.versions: tuple[int, ...] = ()
        self.arrays: tuple[np.ndarray, ...] = ()
        self.flags = np.empty((0, 3), dtype=np.bool_)
        """Each receiver's hold, too-close and quiet flags (N, 3) of the last step."""
        self._rules: tuple = ()

    def rules_of(self, gov: Governor, table: NeighbourTable) -> tuple:
        """The receivers' rules of :func:`neighbour_and_governor_rows` (own_position,
        radius, timeout, decentralized, s_a, speed_bound, cylinder): the group's governor
        and the settings its tables share, taken once."""
        if not self._rules or self._rules[0] is not gov or self._rules[1] is not table:
            erg = gov.erg
            self._rules = (gov, table, (
                bool(gov.reference_filter.shares_positions), float(table.radius),
                float(table.params.timeout), table.params.policy == 'decentralized',
                float(gov.reference_filter.worst_case_s_a(erg.s_a)), float(erg.speed_bound),
                bool(table.cylinder)))
        return self._rules[2]

    def arrays_of(self, tables: Sequence[NeighbourTable]) -> tuple[np.ndarray, ...]:
        """(stamp, points, heard, last distance, delivered) of ``tables``, padded."""
        versions = tuple([t.version for t in tables])
        key = tuple(tables)         # tables compare by identity
        if self.arrays and versions == self.versions and key == self.tables:
            return self.arrays
        n, k = len(tables), max(1, max(len(t.stamp) for t in tables))
        stamp = np.zeros((n, k))
        points = np.zeros((n, k, tables[0].points.shape[1]))
        last = np.full((n, k), np.inf)
        delivered = np.full((n, k), -np.inf)
        heard = np.zeros((n, k), dtype=bool)
        for i, t in enumerate(tables):
            m = len(t.stamp)
            if m:
                ok = np.isfinite(t.stamp)
                stamp[i, :m] = np.where(ok, t.stamp, 0.0)
                points[i, :m], last[i, :m], heard[i, :m] = t.points, t.last_distance, ok
                delivered[i, :m] = t.delivered
        self.tables, self.versions = key, versions
        self.arrays = stamp, points, heard, last, delivered
        if self.flags.shape[0] != n:
            self.flags = np.empty((n, 3), dtype=np.bool_)
        return self.arrays


@kernel
def neighbour_reason(hold: bool, too_close: bool, quiet: bool) -> int:
    """The hold code of a receiver's neighbour flags (:func:`neighbour_rows_into`): a
    neighbour within S_a before a quiet radio before stale data; HOLD_NONE without a hold."""
    if too_close:
        return HOLD_NEIGHBOUR_WITHIN_S_A
    if quiet:
        return HOLD_RADIO_QUIET
    return HOLD_NEIGHBOURS if hold else HOLD_NONE


@kernel
def neighbour_and_governor_rows(t: float, stamp: np.ndarray, received: np.ndarray,
                                heard: np.ndarray, last_distance: np.ndarray,
                                delivered: np.ndarray, radio_at: np.ndarray,
                                own_position: bool, radius: float, timeout: float,
                                decentralized: bool, s_a: float, speed_bound: float,
                                cylinder: bool, x: np.ndarray, v: np.ndarray, r: np.ndarray,
                                hold: np.ndarray, world_index: np.ndarray, walls: np.ndarray,
                                obstacles: np.ndarray, neighbours: np.ndarray, c: np.ndarray,
                                h: float, out: np.ndarray, flags: np.ndarray) -> None:
    """One batched step of N receivers in one compiled call: each receiver's neighbour rules
    (:func:`~derg_ros.radio.receiver.neighbour_rows_into`, compact, into ``neighbours`` (N, K, 8)
    and ``flags`` (N, 3)) at ``t`` [s] from its padded table (``stamp``, ``received``,
    ``heard``, ``last_distance``, ``delivered`` (N, K), ``radio_at`` (N,); ranged from its
    position x when ``own_position``, else from p^v), its hold (``hold`` (N,), its own
    reasons on entry) joined by the neighbour hold, then :func:`governor_rows`. An unused
    slot adds nothing to the step, so the K slots give the step of the used ones."""
    age = np.empty(stamp.shape[1])
    for i in range(stamp.shape[0]):
        for q in range(stamp.shape[1]):
            age[q] = t - delivered[i, q]
        p = x[i, :3] if own_position else v[i, :3]
        neighbour_rows_into(t, stamp[i], received[i], heard[i], last_distance[i], age,
                            t - radio_at[i], p, radius, timeout, decentralized, s_a,
                            speed_bound, cylinder, True, neighbours[i], flags[i])
        hold[i] = hold[i] or flags[i, HOLD_FLAG]
    governor_rows(x, v, r, hold, world_index, walls, obstacles, neighbours, c, h, out)


def step_with_neighbours(tables: Sequence[NeighbourTable], arrays: tuple[np.ndarray, ...],
                         gov: Governor, now: float, steps: int, padding: PaddedTables,
                         kernel: GovernorKernel) -> list[list[bool]]:
    """:func:`neighbour_and_governor_rows` on ``kernel``'s rows (the receivers' x, v, goal
    and own holds already written) and the group's padded ``arrays`` of ``tables``
    (:meth:`PaddedTables.arrays_of`); returns each receiver's [hold, too close, quiet]
    neighbour flags."""
    stamp, points, heard, last, delivered = arrays
    radio_at = np.array([t.radio_at for t in tables])
    world = kernel.world
    neighbour_and_governor_rows(
        now, stamp, points, heard, last, delivered, radio_at, *padding.rules_of(gov, tables[0]),
        kernel.x, kernel.v, kernel.r, kernel.hold, kernel.index, world.walls, world.obstacles,
        kernel.neighbours, gov.constants, steps * gov.erg.dt, kernel.out, padding.flags)
    return padding.flags.tolist()


def orca_rows_into(rows_out: np.ndarray, filters: list[OrcaFilter], kernel: GovernorKernel,
                   hold: np.ndarray) -> None:
    """ORCA's references (:func:`~derg_ros.core.peers.orca.orca_references`) into the ``OUT_*``
    rows of a step whose kernel held v (its code for ORCA): ``OUT_DELTA`` 1 where ORCA ran,
    0 where the agent held."""
    refs, ran = orca_references(filters, x=kernel.x, v=kernel.v, goal=kernel.r,
                                neighbours=kernel.neighbours, hold=hold)
    rows_out[:, OUT_V:OUT_V + 4] = refs
    rows_out[:, OUT_DELTA] = np.where(ran, 1.0, 0.0)
    rows_out[:, OUT_PROJECTION] = PROJECTION_FREE


def step_agents(runtimes: Sequence[AgentRuntime], now: float, steps: int = 1, *,
                padding: PaddedTables | None = None) -> list[np.ndarray | None]:
    """One governor step (Algorithm 1) for every runtime that has odometry, batched.

    ``steps`` > 1 catches up ticks a late timer missed (see :mod:`derg_ros.runtime.pacing`): the
    forward-Euler step of v is ``steps`` x dt long
    (:func:`~derg_ros.core.governor.governor_step`), so the applied reference advances with the
    wall clock, as it does offline, at the cost of one call. All runtimes must share one
    :class:`Governor` and world. Returns each agent's new v (None before its first
    odometry) and leaves each runtime's ``hold_reason`` and ``last_output`` / ``last_row``
    (its row of the batched GovernorOutput) set. ``padding``: the group's
    :class:`PaddedTables` (without one, the neighbour arrays are built afresh).
    """
    active = [a for a in runtimes if a.v is not None]
    if not active:
        return [None] * len(runtimes)
    gov = active[0].governor
    padding = padding if padding is not None else PaddedTables()
    slots = 0
    if gov.agent_constraints:
        tables = [a.neighbours for a in active]
        arrays = padding.arrays_of(tables)
        slots = arrays[0].shape[1]
    kernel = active[0].kernel_for(len(active), slots)
    kx, kv, kr, hold = kernel.x, kernel.v, kernel.r, kernel.hold
    reasons = []
    for i, a in enumerate(active):
        reason = a.hold_reason_at(now)
        reasons.append(reason)
        hold[i] = reason != HOLD_NONE
        kx[i], kv[i], kr[i] = a.x, a.v, a.goal
    if slots:
        flags = step_with_neighbours(tables, arrays, gov, now, steps, padding, kernel)
        reasons = [reason or (neighbour_reason(f[HOLD_FLAG], f[TOO_CLOSE_FLAG], f[QUIET_FLAG])
                              if f[HOLD_FLAG] else HOLD_NONE)    # the flag joins the others
                   for reason, f in zip(reasons, flags)]
    else:
        kernel.step(steps)
    rows_out = kernel.out.copy()                    # the kernel's rows are reused next tick
    if not gov.reference_filter.compiled:           # ORCA: RVO2 from Python
        orca_rows_into(rows_out, [a.orca_filter() for a in active], kernel, hold)
    out = output_of(rows_out)
    new_v = out.v
    results: list[np.ndarray | None] = []
    j = 0
    for a in runtimes:
        if a.v is None:
            results.append(None)
            continue
        a.v = new_v[j]
        a.hold_reason = reasons[j]
        a.last_output, a.last_row = out, j       # indexed only when diagnostics publish
        results.append(a.v)
        j += 1
    return results


COMPILE_STEPS = (1, 2)
"""The catch-up counts :func:`compile_step` steps with (a tick and a late one)."""


def primed_copies(runtimes: Sequence[AgentRuntime], *,
                  positions: Mapping[int, np.ndarray]) -> list[AgentRuntime]:
    """Fresh runtimes of ``runtimes``' settings and governor (those given are untouched),
    each as a tick would find it: odometry at rest at its start of ``positions`` [m;
    world] (id -> (3,), the scenario's starts), a second sample (the re-anchor check), a
    goal or wand pose (its admissibility check), and every other agent of ``positions`` as
    a neighbour packet. What the compile-before-ready calls run on."""
    copies = [AgentRuntime(rt.settings, rt.governor) for rt in runtimes]
    dt = copies[0].governor.erg.dt
    for rt in copies:
        p = np.asarray(positions[rt.settings.agent_id], dtype=float)
        for k in range(2):
            rt.on_odometry(hover_state(p), k * dt, k * dt)
        if rt.teleop:
            rt.set_wand(p - rt.settings.offset)
        else:
            rt.set_goal(np.array([*p, 0.0]))
        if rt.governor.agent_constraints:
            others = [i for i in positions if i != rt.settings.agent_id]
            points = np.array([positions[i] for i in others], dtype=float).reshape(-1, 3)
            if rt.neighbours.points.shape[1] == 6:
                points = np.hstack([points, np.zeros_like(points)])
            rt.on_neighbours(np.array(others, dtype=int), np.full(len(others), dt),
                             points, dt)
    return copies


def compile_step(runtimes: Sequence[AgentRuntime], *, positions: Mapping[int, np.ndarray]
                 ) -> None:
    """Every compiled function of the agents' tick called once, before the first odometry,
    so that numba compiles it (or loads it from its cache) while the node is not yet ready
    and never in flight: :func:`step_agents` for each of :data:`COMPILE_STEPS` on
    :func:`primed_copies` of ``runtimes``."""
    copies = primed_copies(runtimes, positions=positions)
    dt = copies[0].governor.erg.dt
    padding = PaddedTables()
    for k, steps in enumerate(COMPILE_STEPS):
        step_agents(copies, (2 + k) * dt, steps, padding=padding)
