"""One period dt of the offline closed loop, compiled, for M worlds of N agents in one call.

Per agent, in the order of :func:`derg_ros.sim.simulator.simulate_batch` (which calls
:func:`closed_loop_step` once per step and keeps the radio's delivery, the goal switches and
the retirements in Python): the receiver's rules on what the radio delivered
(:func:`~derg_ros.radio.receiver.neighbour_rows_into`), one D-ERG step, Algorithm 1
(:func:`~derg_ros.core.governor.governor_step_into`), the PSC (12)-(15)
(:func:`~derg_ros.core.control.pre_stabilizing_control_into`), the running statistics (pair
distance, clearances (8)-(9), commanded voltages), RK4 of (3)-(4)
(:func:`~derg_ros.core.model.rk4_into`) and the instability rule of :mod:`derg_ros.core.verdicts`.
Every equation is the core's own kernel; this module only sequences them, so that a step
costs one call instead of some sixty numpy calls on small arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from derg_ros.core.compiled import kernel
from derg_ros.core.control import PSC_OUT, PSC_OUT_VOLTAGES, PSC_WORK, pre_stabilizing_control_into
from derg_ros.core.governor import (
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

_tilt = kernel(tilt_of)


@dataclass
class BatchStats:
    """Running statistics of M worlds (what a Monte Carlo campaign needs)."""

    min_pair_distance: np.ndarray
    """(M,) [m]."""
    min_obstacle_clearance: np.ndarray
    """(M,) smallest ||p - o|| - R_o - R_a over agents, obstacles and time [m]."""
    min_wall_clearance: np.ndarray
    """(M,) [m]."""
    unstable: np.ndarray
    """(M, N)."""
    crashed: np.ndarray
    """(M, N)."""
    final_error: np.ndarray
    """(M, N) ||p(T) - p^r(T)|| [m]."""
    final_speed: np.ndarray
    """(M, N) [m/s]."""
    u_min: np.ndarray
    """(M,) smallest commanded voltage [V]."""
    u_max: np.ndarray
    """(M,) largest commanded voltage [V]."""
    tilted_time: np.ndarray
    """(M, N) time [s] each agent has been tilted past :data:`UNSTABLE_TILT` without a
    break, up to now."""
    projection_holds: np.ndarray
    """(M,) agent-steps whose projection (Algorithm 1 lines 20-21) found no face within
    its tolerance and held (``projection.PROJECTION_HELD``)."""
    late_speed: np.ndarray
    """(M, N) largest speed [m/s] over the last ``verdicts.REST_WINDOW`` of the horizon (or,
    for a retired world, its speed when it retired): an agent slower than
    ``verdicts.AT_REST_SPEED`` throughout is at rest."""
    saturated_steps: np.ndarray
    """(M,) agent-steps with a motor command outside [U_min, U_max] ..."""
    agent_steps: np.ndarray
    """(M,) ... of all agent-steps simulated, both of agents not crashed (a retired world
    stops counting)."""
    arrival_time: np.ndarray
    """(M, N) time [s] from which each agent stayed within ``verdicts.DEADLOCK_ERROR`` of
    its goal to the end, checked every :data:`~derg_ros.sim.simulator.ARRIVAL_EVERY` steps
    after the last reference switch; NaN for one not there at the end."""

    @classmethod
    def start(cls, m: int, n: int) -> BatchStats:
        """The statistics of M worlds x N agents before the first step."""
        return cls(
            min_pair_distance=np.full(m, np.inf), min_obstacle_clearance=np.full(m, np.inf),
            min_wall_clearance=np.full(m, np.inf), unstable=np.zeros((m, n), bool),
            crashed=np.zeros((m, n), bool), final_error=np.zeros((m, n)),
            final_speed=np.zeros((m, n)), u_min=np.full(m, np.inf),
            u_max=np.full(m, -np.inf), tilted_time=np.zeros((m, n)),
            projection_holds=np.zeros(m, dtype=np.int64), late_speed=np.zeros((m, n)),
            saturated_steps=np.zeros(m, dtype=np.int64),
            agent_steps=np.zeros(m, dtype=np.int64), arrival_time=np.full((m, n), np.nan))

@kernel
def running_min(previous: float, value: float) -> float:
    """np.minimum of two scalars: NaN when either is NaN (a NaN statistic stays NaN)."""
    if previous != previous or value != value:
        return np.nan
    return value if value < previous else previous


@kernel
def _receiver_rows(t: float, own: np.ndarray, stamp: np.ndarray, received: np.ndarray,
                   heard: np.ndarray, last_distance: np.ndarray, delivered: np.ndarray,
                   radius: float, timeout: float, decentralized: bool, s_a: float,
                   speed_bound: float, cylinder: bool, nb: np.ndarray, flags: np.ndarray
                   ) -> int:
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
                age[q] = t - delivered[w, i, q]
            most = max(most, neighbour_rows_into(
                t, stamp[w, i], received[w, i], heard[w, i], last_distance[w, i], age,
                np.nan, own[w, i, 0:3], radius, timeout, decentralized, s_a, speed_bound,
                cylinder, True, nb[w * n + i], flags[w * n + i]))
    return most


@kernel
def closed_loop_step(t: float, dt: float, x: np.ndarray, v: np.ndarray, goal: np.ndarray,
                     r: np.ndarray, crashed: np.ndarray, tilted: np.ndarray,
                     unstable: np.ndarray, min_pair: np.ndarray, min_obstacle: np.ndarray,
                     min_wall: np.ndarray, u_min: np.ndarray, u_max: np.ndarray,
                     projection_holds: np.ndarray, saturated: np.ndarray,
                     agent_steps: np.ndarray, governor_on: bool, sensed: np.ndarray,
                     governing: np.ndarray, forces: np.ndarray,
                     index: np.ndarray, walls: np.ndarray, obstacles: np.ndarray,
                     constants: np.ndarray, radio_on: bool, stamp: np.ndarray,
                     received: np.ndarray, heard: np.ndarray, last_distance: np.ndarray,
                     delivered: np.ndarray, radio_radius: float, timeout: float,
                     decentralized: bool, s_a: float, own_positions: bool,
                     speed_bound: float, cylinder: bool, psc_constants: np.ndarray,
                     mixer_inverse: np.ndarray,
                     vehicles: np.ndarray, mixers: np.ndarray, radius: float,
                     nb: np.ndarray, flags: np.ndarray, gov_out: np.ndarray,
                     psc_out: np.ndarray, pairs: np.ndarray) -> None:
    """One step dt at time t of M worlds x N agents, in place.

    State (M, N, ...): ``x`` (12) [eq. (4)], ``v`` (4) applied references, ``goal`` (4)
    admissible desired references (what the governor attracts to), ``r`` (4) the desired
    ones (applied as they are with ``governor_on`` False), ``crashed`` / ``unstable``
    (bool) and ``tilted`` [s] of :mod:`derg_ros.core.verdicts`. The running statistics (M,) of
    :class:`BatchStats`: smallest pair distance, obstacle clearance (9)
    and wall clearance (8) [m], smallest and largest commanded voltage [V], the agent-steps
    whose projection found no face and held (``PROJECTION_HELD``), the agent-steps with a
    motor command outside [U_min, U_max] (``saturated``) and all agent-steps, both of agents
    not crashed. The faults of
    :mod:`derg_ros.sim.faults` (M, N, ...): ``sensed`` the odometry (12) the governor and the
    PSC read (``x`` itself without a sensor fault), ``governing`` whether each agent's
    governor runs (one that stopped holds its v), ``forces`` (3) the external force on each
    vehicle [N, world]. World: packed
    ``walls`` and ``obstacles`` and each agent's world ``index`` (M N,); ``constants`` of
    :func:`~derg_ros.core.governor_constants.governor_record`. Radio (with ``radio_on``): the
    receivers' records of :class:`~derg_ros.radio.channel.RadioState` (``stamp``, ``received``,
    ``heard``, ``last_distance``, ``delivered``; (M, N, N, ...)) and its rules'
    parameters; ``own_positions``: the receivers range from their sensed positions, not
    their references (a filter that shares positions). Plant: the PSC's constants and
    inverse mixer (the governor's model), each agent's true vehicle vector and mixer of
    :mod:`derg_ros.core.model` (M, N, 7) and (M, N, 4, 4), the agents' radius [m].

    Writes, for recording: ``nb`` / ``flags`` the receivers' rows and flags, ``gov_out``
    (M N, OUT_SIZE) the governor's rows, ``psc_out`` (M N, 11) the PSC's, ``pairs`` (M,) this
    step's smallest pair distance. A crashed agent keeps its v and x (it is frozen); its
    rule is still evaluated, as the numpy loop did.
    """
    m, n = x.shape[0], x.shape[1]
    kept = 0
    hold = False
    if governor_on and radio_on:
        most = _receiver_rows(t, sensed if own_positions else v, stamp,
                              received, heard, last_distance, delivered,
                              radio_radius, timeout, decentralized, s_a, speed_bound,
                              cylinder, nb, flags)
        kept = min(n, max(1, most))
    size = walls.shape[1] + obstacles.shape[1] + n + PEER_ROWS
    cons_h, cons_n = np.empty(size), np.empty((size, 3))
    cons_m, cons_s = np.empty(size), np.empty(size)
    work = np.empty(GOVERNOR_WORK)
    psc_work = np.empty(PSC_WORK)
    rk4_work = np.empty((6, STATE_DIM))
    x_next = np.empty(STATE_DIM)
    now = np.empty(3)
    for w in range(m):
        for i in range(n):
            row = w * n + i
            if governor_on and not governing[w, i]:
                continue                      # its governor stopped: v is held
            if governor_on:
                hold = flags[row, HOLD_FLAG] if radio_on else False
                reference_filter_step_into(
                    sensed[w, i], v[w, i], goal[w, i], hold, walls[index[row]],
                    obstacles[index[row]], nb[row, :kept], constants, dt, gov_out[row],
                    cons_h, cons_n, cons_m, cons_s, work)
                if gov_out[row, OUT_PROJECTION] == PROJECTION_HELD:
                    projection_holds[w] += 1
                if not crashed[w, i]:
                    for c in range(4):
                        v[w, i, c] = gov_out[row, OUT_V + c]
            else:
                for c in range(4):
                    v[w, i, c] = r[w, i, c]
        world = index[w * n]                  # the agents of one world share its walls
        clearance_minima_into(x[w], walls[world], obstacles[world], radius, cylinder, now)
        pairs[w] = now[PAIR]
        min_pair[w] = running_min(min_pair[w], now[PAIR])
        if obstacles.shape[1]:
            min_obstacle[w] = running_min(min_obstacle[w], now[OBSTACLE])
        if walls.shape[1]:
            min_wall[w] = running_min(min_wall[w], now[WALL])
        for i in range(n):
            row = w * n + i
            pre_stabilizing_control_into(sensed[w, i], v[w, i], psc_constants,
                                         mixer_inverse, psc_out[row], psc_work)
            plant = vehicles[w, i]
            clipped = False
            for c in range(4):
                u = psc_out[row, PSC_OUT_VOLTAGES + c]
                u_min[w] = running_min(u_min[w], u)
                u_max[w] = -running_min(-u_max[w], -u)
                clipped = clipped or u < plant[VEHICLE_U_MIN] or u > plant[VEHICLE_U_MAX]
            if not crashed[w, i]:             # a crashed agent's motors are off
                agent_steps[w] += 1
                if clipped:
                    saturated[w] += 1
            rk4_into(x[w, i], psc_out[row, PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4],
                     forces[w, i], dt, plant, mixers[w, i], x_next, rk4_work)
            finite = True
            for c in range(STATE_DIM):
                finite = finite and np.isfinite(x_next[c])
            tilt = _tilt(x_next[3], x_next[4])
            crashed[w, i] = crashed[w, i] or not finite or tilt > CRASH_TILT
            tilted[w, i] = tilted_time_after(tilted[w, i], tilt, dt)
            speed = np.sqrt(x_next[6] * x_next[6] + x_next[7] * x_next[7]
                            + x_next[8] * x_next[8])
            unstable[w, i] = unstable[w, i] or unstable_now(tilted[w, i], speed, finite,
                                                            crashed[w, i])
            if not crashed[w, i]:
                for c in range(STATE_DIM):
                    x[w, i, c] = x_next[c]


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

    def step(self, t: float, x: np.ndarray, v: np.ndarray, goal: np.ndarray, r: np.ndarray,
             stats: BatchStats, state: RadioState | None,
             sensed: np.ndarray | None = None) -> None:
        """One step at t: ``x``, ``v`` and ``stats`` in place (:func:`closed_loop_step`);
        ``state`` has had this step's :meth:`~derg_ros.radio.channel.RadioState.update`;
        ``sensed`` (M, N, 12) is the odometry the governor and the PSC read (None: ``x``)."""
        gov, erg, radio = self.gov, self.gov.erg, self.radio
        m, n = x.shape[0], x.shape[1]
        on = state is not None
        s = state if on else _NO_RADIO
        closed_loop_step(
            float(t), float(erg.dt), x, v, goal, r, stats.crashed, stats.tilted_time,
            stats.unstable, stats.min_pair_distance, stats.min_obstacle_clearance,
            stats.min_wall_clearance, stats.u_min, stats.u_max, stats.projection_holds,
            stats.saturated_steps, stats.agent_steps, self.governor_on,
            x if sensed is None else sensed, self.governing, self.forces,
            self.index, self.packed.walls, self.packed.obstacles, gov.constants, on,
            s.stamp, s.received, s.heard, s.last_distance, s.delivered,
            float(s.radius), float(radio.timeout), radio.policy == 'decentralized',
            self.worst_case_s_a, bool(gov.reference_filter.shares_positions),
            float(erg.speed_bound), bool(gov.agents_are_cylinders),
            gov.controller.constants, gov.controller.mixer_inverse, self.vehicles, self.mixers,
            self.radius, self.nb, self.flags.reshape(m * n, 3),
            self.governed.reshape(m * n, OUT_SIZE), self.psc.reshape(m * n, PSC_OUT),
            self.pairs)


class _Silent:
    """The receivers' records of no radio (one agent, or the ideal radio is not used)."""

    stamp = np.zeros((1, 1, 1))
    received = np.zeros((1, 1, 1, 3))
    heard = np.zeros((1, 1, 1), dtype=np.bool_)
    last_distance = np.zeros((1, 1, 1))
    delivered = np.zeros((1, 1, 1))
    radius = 0.0


_NO_RADIO = _Silent()
