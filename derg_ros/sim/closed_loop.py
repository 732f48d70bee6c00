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

import numpy as np

from derg_ros.config.plant import IdentifiedPlant, rotor_start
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
from derg_ros.core.identified_plant import PLANT_SIZE, identified_rk4_into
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
from derg_ros.sim.step_records import Flown, Governing, Plant, Receivers, StepRows

_tilt = kernel(tilt_of)


@kernel
def running_min(previous: float, value: float) -> float:
    """np.minimum of two scalars: NaN when either is NaN (a NaN statistic stays NaN)."""
    if previous != previous or value != value:
        return np.nan
    return value if value < previous else previous


@kernel
def _receiver_rows(t: float, own: np.ndarray, receivers: tuple, cylinder: bool,
                   nb: np.ndarray, flags: np.ndarray) -> int:
    """:func:`neighbour_rows_into` of every receiver at its point ``own`` (M, N, >= 3):
    its applied reference, or its sensed state where the filter uses the positions
    themselves (compact rows into ``nb`` (M N, N, 8), flags into ``flags`` (M N, 3));
    ``receivers``: :class:`~derg_ros.sim.step_records.Receivers` as a plain tuple. Returns
    the most used slots of any receiver."""
    (_, stamp, received, heard, last_distance, delivered, radius, timeout, decentralized,
     s_a, _, speed_bound) = receivers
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


@inline_kernel
def judged_step(x_next: np.ndarray, dt: float, crashed: bool, tilted: float,
                unstable: bool) -> tuple[bool, float, bool]:
    """The verdicts of :mod:`derg_ros.core.verdicts` after a step to ``x_next``: crashed
    (not finite, or tilted past the crash tilt), the time tilted [s] and unstable."""
    finite = True
    for c in range(STATE_DIM):
        finite = finite and np.isfinite(x_next[c])
    tilt = _tilt(x_next[3], x_next[4])
    crashed = crashed or not finite or tilt > CRASH_TILT
    tilted = tilted_time_after(tilted, tilt, dt)
    speed = np.sqrt(x_next[6] * x_next[6] + x_next[7] * x_next[7] + x_next[8] * x_next[8])
    return crashed, tilted, unstable or unstable_now(tilted, speed, finite, crashed)


@kernel
def closed_loop_step(t: float, agents: tuple, running: tuple, governing: tuple,
                     receivers: tuple, plant: tuple, rows: tuple, flown: tuple | None) -> None:
    """One step dt at time t of M worlds x N agents, in place: the receivers' rows, then per
    world each agent's D-ERG step (Algorithm 1; v = r without the governor), the world's
    pair distance and clearances (8)-(9), and each agent's PSC (12)-(15), voltages, RK4 of
    (3)-(4) (``flown`` None) or of an identified plant (``flown``) and verdicts. The records
    of :mod:`derg_ros.sim.step_records` come as plain tuples unpacked once
    (results/house_structure). A crashed agent is frozen."""
    x, v, goal, r, sensed, governs, forces, crashed, tilted, unstable = agents
    min_pair, min_obstacle, min_wall, u_min, u_max, holds, saturated, agent_steps = running
    governor_on, dt, constants, index, walls, obstacles = governing
    psc_constants, mixer_inverse, vehicles, mixers, radius, cylinder = plant
    nb, flags, gov_out, psc_out, pairs = rows
    radio_on, own_positions = receivers[0], receivers[10]
    m, n = x.shape[0], x.shape[1]
    kept = 0
    if governor_on and radio_on:
        kept = min(n, max(1, _receiver_rows(t, sensed if own_positions else v, receivers,
                                            cylinder, nb, flags)))
    size = walls.shape[1] + obstacles.shape[1] + n + PEER_ROWS
    cons_h, cons_n = np.empty(size), np.empty((size, 3))
    cons_m, cons_s = np.empty(size), np.empty(size)
    work, psc_work = np.empty(GOVERNOR_WORK), np.empty(PSC_WORK)
    rk4_work, x_next, now = np.empty((6, STATE_DIM + 4)), np.empty(STATE_DIM), np.empty(3)
    for w in range(m):
        for i in range(n):
            row = w * n + i
            if governor_on and not governs[w, i]:
                continue                      # its governor stopped: v is held
            if not governor_on:
                for c in range(4):
                    v[w, i, c] = r[w, i, c]
                continue
            hold = flags[row, HOLD_FLAG] if radio_on else False
            reference_filter_step_into(
                sensed[w, i], v[w, i], goal[w, i], hold, walls[index[row]],
                obstacles[index[row]], nb[row, :kept], constants, dt, gov_out[row],
                cons_h, cons_n, cons_m, cons_s, work)
            if gov_out[row, OUT_PROJECTION] == PROJECTION_HELD:
                holds[w] += 1
            if not crashed[w, i]:
                for c in range(4):
                    v[w, i, c] = gov_out[row, OUT_V + c]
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
            vehicle, clipped = vehicles[w, i], False
            for c in range(4):
                u = psc_out[row, PSC_OUT_VOLTAGES + c]
                u_min[w] = running_min(u_min[w], u)
                u_max[w] = -running_min(-u_max[w], -u)
                clipped = clipped or u < vehicle[VEHICLE_U_MIN] or u > vehicle[VEHICLE_U_MAX]
            if not crashed[w, i]:             # a crashed agent's motors are off
                agent_steps[w] += 1
                if clipped:
                    saturated[w] += 1
            voltages = psc_out[row, PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4]
            if flown is None:                 # the paper's model (compiled without the other)
                rk4_into(x[w, i], voltages, forces[w, i], dt, vehicle, mixers[w, i], x_next,
                         rk4_work)
            else:                             # an identified plant, its rotors in place
                identified_rk4_into(x[w, i], flown[2][w, i], voltages, forces[w, i], dt,
                                    flown[0][w, i], flown[1], x_next, flown[2][w, i], rk4_work)
            crashed[w, i], tilted[w, i], unstable[w, i] = judged_step(
                x_next, dt, crashed[w, i], tilted[w, i], unstable[w, i])
            if not crashed[w, i]:
                for c in range(STATE_DIM):
                    x[w, i, c] = x_next[c]


class ClosedLoop:
    """:func:`closed_loop_step` for one batch: the governor's, the PSC's and the plant's
    constants, and the rows it writes, allocated once (again by :meth:`resize` when worlds
    leave the batch)."""

    def __init__(self, gov: Governor, packed: PackedWorld, m: int, n: int, *,
                 governor_on: bool, radio: RadioParams,
                 plant: IdentifiedPlant | None = None) -> None:
        self.gov, self.governor_on, self.radio = gov, governor_on, radio
        self.n = n
        self.plant = plant
        """The identified plant flown (None: the paper's model, the governor's own)."""
        self.vehicles = np.ascontiguousarray(np.broadcast_to(
            vehicle_vector(gov.vehicle), (m, n, VEHICLE_SIZE)))
        """Each agent's true vehicle vector (M, N, 7) (the governor's model until a fault
        of :mod:`derg_ros.sim.faults` changes it). With an identified plant only its
        voltage limits are read (the plant's, for the saturated-step count)."""
        self.rotors = np.full((m, n, 4), rotor_start(plant))
        """Each vehicle's rotor speeds (M, N, 4) [rpm] (an identified plant's, from its
        hover speed; unused with the paper's model)."""
        self.plant_constants = np.zeros((m, n, PLANT_SIZE))
        """Each vehicle's identified constants (M, N, PLANT_SIZE) (the plant's, until a
        fault of :mod:`derg_ros.sim.faults` changes them; unused with the paper's model)."""
        if plant is not None:
            self.vehicles = self.vehicles.copy()      # a broadcast view may be read-only
            self.vehicles[..., VEHICLE_U_MIN], self.vehicles[..., VEHICLE_U_MAX] = (
                plant.u_limits)
            self.plant_constants[...] = plant.constants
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
        self.resize(packed, m)

    @property
    def radius(self) -> float:
        """The agents' true radius R_a [m] that the clearances and pair distances are
        judged with (a hardened governor plans with a larger one; a fault of
        :mod:`derg_ros.sim.faults` sets the true vehicle's)."""
        return self._radius

    @radius.setter
    def radius(self, value: float) -> None:
        self._radius = float(value)
        self.plant_record, self.flown_record = self.plant_of(), self.flown_of()

    def plant_of(self) -> tuple:
        """:class:`~derg_ros.sim.step_records.Plant` of this batch, as a plain tuple."""
        gov = self.gov
        return tuple(Plant(gov.controller.constants, gov.controller.mixer_inverse,
                           self.vehicles, self.mixers, self._radius,
                           bool(gov.agents_are_cylinders)))

    def flown_of(self) -> tuple | None:
        """:class:`~derg_ros.sim.step_records.Flown` of this batch as a plain tuple (None:
        the paper's model)."""
        plant = self.plant
        return None if plant is None else tuple(
            Flown(self.plant_constants, bool(plant.rotor_lag), self.rotors))

    def keep_worlds(self, packed: PackedWorld, keep: np.ndarray) -> None:
        """Only the worlds of the (M,) mask ``keep``, now packed as ``packed``."""
        self.vehicles, self.mixers = self.vehicles[keep], self.mixers[keep]
        self.rotors, self.plant_constants = self.rotors[keep], self.plant_constants[keep]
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
        self.plant_record, self.flown_record = self.plant_of(), self.flown_of()
        self._receivers_of: RadioState | None = None
        self._receivers_stamp: np.ndarray | None = None
        self._receivers = self.receivers_record(None)

    def step(self, t: float, x: np.ndarray, v: np.ndarray, goal: np.ndarray, r: np.ndarray,
             stats: BatchStats, state: RadioState | None,
             sensed: np.ndarray | None = None) -> None:
        """One step at t: ``x``, ``v`` and ``stats`` in place (:func:`closed_loop_step`);
        ``state`` has had this step's :meth:`~derg_ros.radio.channel.RadioState.update`;
        ``sensed`` (M, N, 12) is the odometry the governor and the PSC read (None: ``x``)."""
        if state is not self._receivers_of or (state is not None
                                               and state.stamp is not self._receivers_stamp):
            self._receivers = self.receivers_record(state)
        # Agents and Running as plain tuples in their records' field order (built each
        # step: a retirement or a fault hands new arrays)
        closed_loop_step(
            float(t),
            (x, v, goal, r, x if sensed is None else sensed, self.governing, self.forces,
             stats.crashed, stats.tilted_time, stats.unstable),
            (stats.min_pair_distance, stats.min_obstacle_clearance, stats.min_wall_clearance,
             stats.u_min, stats.u_max, stats.projection_holds, stats.saturated_steps,
             stats.agent_steps),
            self.governing_record, self._receivers, self.plant_record, self.rows_record,
            self.flown_record)

    def receivers_record(self, state: RadioState | None) -> tuple:
        """:class:`~derg_ros.sim.step_records.Receivers` of ``state`` (None: no radio), as a
        plain tuple; kept until the radio's arrays change (a retirement)."""
        gov, erg, radio = self.gov, self.gov.erg, self.radio
        r_ = state if state is not None else _NO_RADIO
        self._receivers_of, self._receivers_stamp = state, r_.stamp
        return tuple(Receivers(
            state is not None, r_.stamp, r_.received, r_.heard, r_.last_distance,
            r_.delivered, float(r_.radius), float(radio.timeout),
            radio.policy == 'decentralized', float(self.worst_case_s_a),
            bool(gov.reference_filter.shares_positions), float(erg.speed_bound)))


class _Silent:
    """The receivers' records of no radio (one agent, or the ideal radio is not used)."""

    stamp = np.zeros((1, 1, 1))
    received = np.zeros((1, 1, 1, 3))
    heard = np.zeros((1, 1, 1), dtype=np.bool_)
    last_distance = np.zeros((1, 1, 1))
    delivered = np.zeros((1, 1, 1))
    radius = 0.0


_NO_RADIO = _Silent()
