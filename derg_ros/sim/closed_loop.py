"""One period dt of the offline closed loop, compiled, for M worlds of N agents in one call.

Per agent, in the order of :func:`derg_ros.sim.simulator.simulate_batch` (which calls
:func:`closed_loop_step` once per step and keeps the radio's delivery, the goal switches and
the retirements in Python): the receiver's rules on what the radio delivered
(:func:`~derg_ros.radio.receiver.neighbour_rows_into`), one D-ERG step, Algorithm 1
(:func:`~derg_ros.core.derg_step.governor_step_into`), the PSC (12)-(15)
(:func:`~derg_ros.core.control.pre_stabilizing_control_into`), the running statistics (pair
distance, clearances (8)-(9), commanded voltages), RK4 of (3)-(4)
(:func:`~derg_ros.core.model.rk4_into`) and the instability rule of :mod:`derg_ros.core.verdicts`.
Every equation is the core's own kernel; this module only sequences them, so that a step
costs one call instead of some sixty numpy calls on small arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from derg_ros.core.compiled import inline_kernel, kernel
from derg_ros.core.control import PSC_OUT, PSC_OUT_VOLTAGES, PSC_WORK, pre_stabilizing_control_into
from derg_ros.core.derg_step import (
    GOVERNOR_WORK,
    OUT_PROJECTION,
    OUT_SIZE,
    OUT_V,
    PEER_ROWS,
    reference_filter_step_into,
)
from derg_ros.core.governor_constants import Governor
from derg_ros.core.instability import tilted_time_after, unstable_now
from derg_ros.core.model import (
    STATE_DIM,
    VEHICLE_SIZE,
    VEHICLE_U_MAX,
    VEHICLE_U_MIN,
    rk4_into,
    vehicle_vector,
)
from derg_ros.core.navigation import NEIGHBOUR_COLUMNS
from derg_ros.core.projection import PROJECTION_HELD
from derg_ros.core.rotation import tilt_of
from derg_ros.core.verdicts import CRASH_TILT
from derg_ros.core.world import (
    OBSTACLE,
    PAIR,
    WALL,
    PackedWorld,
    clearance_minima_into,
    world_index,
)
from derg_ros.radio.channel import RadioState
from derg_ros.radio.link import RadioParams
from derg_ros.radio.receiver import HOLD_FLAG, neighbour_rows_into
from derg_ros.sim.stats import BatchStats
from derg_ros.sim.step_records import Agents, Governing, Plant, Receivers, Running, StepRows

_tilt = kernel(tilt_of)


@kernel
def running_min(previous: float, value: float) -> float:
    """np.minimum of two scalars: NaN when either is NaN (a NaN statistic stays NaN)."""
    if previous != previous or value != value:
        return np.nan
    return value if value < previous else previous


class Scratch(NamedTuple):
    """Work space of one step, allocated once a step."""

    cons_h: np.ndarray
    cons_n: np.ndarray
    cons_m: np.ndarray
    cons_s: np.ndarray
    work: np.ndarray
    psc_work: np.ndarray
    rk4_work: np.ndarray
    x_next: np.ndarray
    now: np.ndarray


@inline_kernel
def _scratch(size: int) -> Scratch:
    return Scratch(np.empty(size), np.empty((size, 3)), np.empty(size), np.empty(size),
                   np.empty(GOVERNOR_WORK), np.empty(PSC_WORK), np.empty((6, STATE_DIM)),
                   np.empty(STATE_DIM), np.empty(3))


@inline_kernel
def _govern_world(w: int, kept: int, a: Agents, s: Running, g: Governing, radio_on: bool,
                  out: StepRows, tmp: Scratch) -> None:
    """One D-ERG step (Algorithm 1) of every agent of world ``w`` on the receivers' rows
    ``out.nb`` (``kept`` of them): v from the governor, or v = r without it."""
    n = a.x.shape[1]
    for i in range(n):
        row = w * n + i
        if g.on and not a.governing[w, i]:
            continue                          # its governor stopped: v is held
        if g.on:
            hold = out.flags[row, HOLD_FLAG] if radio_on else False
            reference_filter_step_into(
                a.sensed[w, i], a.v[w, i], a.goal[w, i], hold, g.walls[g.index[row]],
                g.obstacles[g.index[row]], out.nb[row, :kept], g.constants, g.dt,
                out.gov_out[row], tmp.cons_h, tmp.cons_n, tmp.cons_m, tmp.cons_s, tmp.work)
            if out.gov_out[row, OUT_PROJECTION] == PROJECTION_HELD:
                s.projection_holds[w] += 1
            if not a.crashed[w, i]:
                for c in range(4):
                    a.v[w, i, c] = out.gov_out[row, OUT_V + c]
        else:
            for c in range(4):
                a.v[w, i, c] = a.r[w, i, c]


@inline_kernel
def _judge_world(w: int, a: Agents, s: Running, g: Governing, p: Plant, out: StepRows,
                 tmp: Scratch) -> None:
    """The running minima of world ``w``: pair distance, clearances (8)-(9)."""
    world = g.index[w * a.x.shape[1]]         # the agents of one world share its walls
    clearance_minima_into(a.x[w], g.walls[world], g.obstacles[world], p.radius,
                          p.cylinder, tmp.now)
    out.pairs[w] = tmp.now[PAIR]
    s.min_pair[w] = running_min(s.min_pair[w], tmp.now[PAIR])
    if g.obstacles.shape[1]:
        s.min_obstacle[w] = running_min(s.min_obstacle[w], tmp.now[OBSTACLE])
    if g.walls.shape[1]:
        s.min_wall[w] = running_min(s.min_wall[w], tmp.now[WALL])


@inline_kernel
def _fly_agent(w: int, i: int, dt: float, a: Agents, s: Running, p: Plant, out: StepRows,
               tmp: Scratch) -> None:
    """The PSC (12)-(15) of agent i of world w, its voltages in the statistics, RK4 of
    (3)-(4) and the verdicts of :mod:`derg_ros.core.verdicts`."""
    row = w * a.x.shape[1] + i
    pre_stabilizing_control_into(a.sensed[w, i], a.v[w, i], p.psc_constants,
                                 p.mixer_inverse, out.psc_out[row], tmp.psc_work)
    plant = p.vehicles[w, i]
    clipped = False
    for c in range(4):
        u = out.psc_out[row, PSC_OUT_VOLTAGES + c]
        s.u_min[w] = running_min(s.u_min[w], u)
        s.u_max[w] = -running_min(-s.u_max[w], -u)
        clipped = clipped or u < plant[VEHICLE_U_MIN] or u > plant[VEHICLE_U_MAX]
    if not a.crashed[w, i]:                   # a crashed agent's motors are off
        s.agent_steps[w] += 1
        if clipped:
            s.saturated[w] += 1
    x_next = tmp.x_next
    rk4_into(a.x[w, i], out.psc_out[row, PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4],
             a.forces[w, i], dt, plant, p.mixers[w, i], x_next, tmp.rk4_work)
    finite = True
    for c in range(STATE_DIM):
        finite = finite and np.isfinite(x_next[c])
    tilt = _tilt(x_next[3], x_next[4])
    a.crashed[w, i] = a.crashed[w, i] or not finite or tilt > CRASH_TILT
    a.tilted[w, i] = tilted_time_after(a.tilted[w, i], tilt, dt)
    speed = np.sqrt(x_next[6] * x_next[6] + x_next[7] * x_next[7] + x_next[8] * x_next[8])
    a.unstable[w, i] = a.unstable[w, i] or unstable_now(a.tilted[w, i], speed, finite,
                                                        a.crashed[w, i])
    if not a.crashed[w, i]:
        for c in range(STATE_DIM):
            a.x[w, i, c] = x_next[c]


@kernel
def _receiver_rows(t: float, own: np.ndarray, radio: Receivers, cylinder: bool,
                   nb: np.ndarray, flags: np.ndarray) -> int:
    """:func:`neighbour_rows_into` of every receiver at its point ``own`` (M, N, >= 3):
    its applied reference, or its sensed state where the filter uses the positions
    themselves (compact rows into ``nb`` (M N, N, 8), flags into ``flags`` (M N, 3));
    returns the most used slots of any receiver."""
    m, n = own.shape[0], own.shape[1]
    age = np.empty(n)
    most = 0
    for w in range(m):
        for i in range(n):
            for q in range(n):
                age[q] = t - radio.delivered[w, i, q]
            most = max(most, neighbour_rows_into(
                t, radio.stamp[w, i], radio.received[w, i], radio.heard[w, i],
                radio.last_distance[w, i], age, np.nan, own[w, i, 0:3], radio.radius,
                radio.timeout, radio.decentralized, radio.s_a, radio.speed_bound, cylinder,
                True, nb[w * n + i], flags[w * n + i]))
    return most


@kernel
def closed_loop_step(t: float, agents: tuple, running: tuple, governing: tuple,
                     receivers: tuple, plant: tuple, rows: tuple) -> None:
    """One step dt at time t of M worlds x N agents, in place: the agents and the running
    statistics, and the rows for recording. Each record of :mod:`derg_ros.sim.step_records`
    (:class:`~derg_ros.sim.step_records.Agents`, ``Running``, ``Governing``, ``Receivers``,
    ``Plant``, ``StepRows``) comes as the plain tuple of its fields (numba dispatches a
    plain tuple in its C fast path, a named tuple through Python: 7 us more a call) and
    is named again here.

    First the receivers' rows of every agent (:func:`_receiver_rows`, with
    ``Receivers.on``); then, world by world, the governors (:func:`_govern_world`), the
    running minima of the clearances (:func:`_judge_world`) and each agent's PSC and RK4
    step (:func:`_fly_agent`). A crashed agent keeps its v and x (it is frozen); its rule
    is still evaluated, as the numpy loop did.
    """
    a, s, g = Agents(*agents), Running(*running), Governing(*governing)
    radio, p, out = Receivers(*receivers), Plant(*plant), StepRows(*rows)
    m, n = a.x.shape[0], a.x.shape[1]
    kept = 0
    if g.on and radio.on:
        most = _receiver_rows(t, a.sensed if radio.own_positions else a.v, radio, p.cylinder,
                              out.nb, out.flags)
        kept = min(n, max(1, most))
    tmp = _scratch(g.walls.shape[1] + g.obstacles.shape[1] + n + PEER_ROWS)
    for w in range(m):
        _govern_world(w, kept, a, s, g, radio.on, out, tmp)
        _judge_world(w, a, s, g, p, out, tmp)
        for i in range(n):
            _fly_agent(w, i, g.dt, a, s, p, out, tmp)


class ClosedLoop:
    """:func:`closed_loop_step` for one batch: the governor's, the PSC's and the plant's
    constants, and the rows it writes, allocated once (again by :meth:`resize` when worlds
    leave the batch)."""

    def __init__(self, gov: Governor, packed: PackedWorld, m: int, n: int, *,
                 governor_on: bool, radio: RadioParams) -> None:
        self.gov, self.governor_on, self.radio = gov, governor_on, radio
        self.n = n
        self.vehicles = np.ascontiguousarray(np.broadcast_to(
            vehicle_vector(gov.vehicle), (m, n, VEHICLE_SIZE)))
        """Each agent's true vehicle vector (M, N, 7) (the governor's model until a fault
        of :mod:`derg_ros.sim.faults` changes it)."""
        self.mixers = np.ascontiguousarray(np.broadcast_to(
            np.asarray(gov.controller.mixer, dtype=np.float64), (m, n, 4, 4)))
        """Each agent's true mixer (6) (M, N, 4, 4)."""
        self.forces = np.zeros((m, n, 3))
        """The external force on each vehicle this step (M, N, 3) [N, world]."""
        self.governing = np.ones((m, n), dtype=np.bool_)
        """Whether each agent's governor runs (M, N); one that stopped holds its v."""
        self.worst_case_s_a = gov.reference_filter.worst_case_s_a(float(gov.erg.s_a))
        """S_a of the receiver's worst-case point (38) of a shared position
        (:meth:`~derg_ros.core.params.FilterParams.worst_case_s_a`)."""
        self.radius = float(gov.vehicle.radius)
        """The agents' true radius R_a [m] that the clearances and pair distances are
        judged with (a hardened governor plans with a larger one)."""
        self.resize(packed, m)

    def keep_worlds(self, packed: PackedWorld, keep: np.ndarray) -> None:
        """Only the worlds of the (M,) mask ``keep``, now packed as ``packed``."""
        self.vehicles, self.mixers = self.vehicles[keep], self.mixers[keep]
        self.forces, self.governing = self.forces[keep], self.governing[keep]
        self.resize(packed, int(np.count_nonzero(keep)))

    def resize(self, packed: PackedWorld, m: int) -> None:
        """Rows for ``m`` worlds of the packed worlds ``packed``."""
        n = self.n
        self.packed = packed
        self.index = world_index(packed, (m, n))
        self.governed = np.full((m, n, OUT_SIZE), np.nan)
        """The governor's ``OUT_*`` rows of the last step (M, N, OUT_SIZE)."""
        self.psc = np.empty((m, n, PSC_OUT))
        """The PSC's rows of the last step (M, N, 11)."""
        self.nb = np.zeros((m * n, max(n, 1), NEIGHBOUR_COLUMNS))
        self.flags = np.zeros((m, n, 3), dtype=np.bool_)
        """The receivers' flags of the last step (M, N, 3) (:data:`HOLD_FLAG` ...)."""
        self.pairs = np.empty(m)
        """The smallest pair distance of the last step (M,) [m]."""
        self.governing_record = tuple(Governing(
            bool(self.governor_on), float(self.gov.erg.dt), self.gov.constants, self.index,
            packed.walls, packed.obstacles))
        """:class:`~derg_ros.sim.step_records.Governing` of this batch, as a plain tuple."""
        self.rows_record = tuple(StepRows(
            self.nb, self.flags.reshape(m * n, 3), self.governed.reshape(m * n, OUT_SIZE),
            self.psc.reshape(m * n, PSC_OUT), self.pairs))
        """:class:`~derg_ros.sim.step_records.StepRows` of this batch, as a plain tuple."""

    def step(self, t: float, x: np.ndarray, v: np.ndarray, goal: np.ndarray, r: np.ndarray,
             stats: BatchStats, state: RadioState | None,
             sensed: np.ndarray | None = None) -> None:
        """One step at t: ``x``, ``v`` and ``stats`` in place (:func:`closed_loop_step`);
        ``state`` has had this step's :meth:`~derg_ros.radio.channel.RadioState.update`;
        ``sensed`` (M, N, 12) is the odometry the governor and the PSC read (None: ``x``)."""
        gov, erg, radio = self.gov, self.gov.erg, self.radio
        r_ = state if state is not None else _NO_RADIO
        closed_loop_step(
            float(t),
            tuple(Agents(x, v, goal, r, x if sensed is None else sensed, self.governing,
                         self.forces, stats.crashed, stats.tilted_time, stats.unstable)),
            tuple(Running(stats.min_pair_distance, stats.min_obstacle_clearance,
                          stats.min_wall_clearance, stats.u_min, stats.u_max,
                          stats.projection_holds, stats.saturated_steps, stats.agent_steps)),
            self.governing_record,
            tuple(Receivers(state is not None, r_.stamp, r_.received, r_.heard,
                            r_.last_distance, r_.delivered, float(r_.radius),
                            float(radio.timeout), radio.policy == 'decentralized',
                            float(self.worst_case_s_a),
                            bool(gov.reference_filter.shares_positions),
                            float(erg.speed_bound))),
            tuple(Plant(gov.controller.constants, gov.controller.mixer_inverse, self.vehicles,
                        self.mixers, self.radius, bool(gov.agents_are_cylinders))),
            self.rows_record)


class _Silent:
    """The receivers' records of no radio (one agent, or the ideal radio is not used)."""

    stamp = np.zeros((1, 1, 1))
    received = np.zeros((1, 1, 1, 3))
    heard = np.zeros((1, 1, 1), dtype=np.bool_)
    last_distance = np.zeros((1, 1, 1))
    delivered = np.zeros((1, 1, 1))
    radius = 0.0


_NO_RADIO = _Silent()
