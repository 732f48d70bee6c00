"""The (distributed) explicit reference governor step, Algorithm 1 lines 6-37.

:func:`governor_step` maps (state, applied reference, desired reference, world,
neighbours) to the next applied reference by forward Euler on dv/dt = Delta(x, v) rho(v_N, r)
(20)-(21). It is pure and deterministic and takes any leading axes (agents, worlds); each
agent's step is the compiled :func:`governor_step_into`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from derg_ros.core.admissible import admissible_reference
from derg_ros.core.compiled import kernel, lead_of, rows
from derg_ros.core.control import (
    PSC_OUT,
    PSC_OUT_THRUST_VECTOR,
    PSC_OUT_VOLTAGES,
    PSC_WORK,
    pre_stabilizing_control_into,
)
from derg_ros.core.governor_constants import DSM_OPT_LYAP, DSM_TRAD_LYAP, Governor
from derg_ros.core.navigation import (
    NEIGHBOUR_COLUMNS,
    TUNING_KAPPA,
    NeighbourSet,
    navigation_field_into,
    pack_neighbours,
    smoothing,
)
from derg_ros.core.peers.bvc import bvc_reference_into
from derg_ros.core.peers.cbf import cbf_si_velocity_into
from derg_ros.core.peers.cbf_di import BOX_ROWS, cbf_di_reference_into
from derg_ros.core.projection import PROJECTION_HELD, project_step_into
from derg_ros.core.safety_margin import (
    attitude_margin,
    block_quadratic,
    dsm_agent,
    dsm_position_constraints,
    dsm_saturation_invariant,
    dsm_saturation_lyapunov,
    dsm_yaw,
    inner_loop_errors,
    inner_loop_margin,
    motor_margin,
    total_dsm,
)
from derg_ros.core.world import PackedWorld, World, pack_world, world_index

OUT_V, OUT_DELTA, OUT_DSM_S, OUT_DSM_W, OUT_DSM_O, OUT_DSM_A, OUT_DSM_YAW = \
    0, 4, 5, 6, 7, 8, 9
OUT_RHO, OUT_VOLTAGES, OUT_PROJECTION, OUT_SIZE = 10, 14, 18, 19
"""Layout of one agent's row written by :func:`governor_step_into` (``OUT_PROJECTION``:
the ``PROJECTION_*`` code of the step's projection, :func:`project_step_into`)."""


class _Column:
    """A field of :class:`GovernorOutput`: the view ``rows[..., index]``, made when read."""

    def __init__(self, index: int | slice, doc: str) -> None:
        self.index, self.__doc__ = index, doc

    def __get__(self, output: GovernorOutput | None, owner: type) -> np.ndarray:
        return self if output is None else output.rows[..., self.index]


class GovernorOutput:
    """The new applied reference and every term that produced it, leading shape (...):
    views of the step's ``OUT_*`` rows (..., OUT_SIZE), each made when it is read (a node
    reads v every tick and the rest only for its diagnostics). Iterates over
    :attr:`_fields` in order, as a named tuple would."""

    __slots__ = ('rows',)
    _fields = ('v', 'delta', 'dsm_s', 'dsm_w', 'dsm_o', 'dsm_a', 'dsm_yaw', 'rho', 'voltages')

    v = _Column(slice(OUT_V, OUT_V + 4),
                'New applied reference [p^v (m, world), psi^v (rad)], (..., 4).')
    delta = _Column(OUT_DELTA, 'Delta of (39), (...).')
    dsm_s = _Column(OUT_DSM_S, 'Saturation DSM (47), (53) or (55), (...).')
    dsm_w = _Column(OUT_DSM_W, 'Wall DSM (58), +inf without walls, (...).')
    dsm_o = _Column(OUT_DSM_O, 'Obstacle DSM (61), +inf without obstacles, (...).')
    dsm_a = _Column(OUT_DSM_A, 'Agent DSM (64), +inf when agent constraints are off, (...).')
    dsm_yaw = _Column(OUT_DSM_YAW, 'Yaw DSM (56), (...).')
    rho = _Column(slice(OUT_RHO, OUT_RHO + 4),
                  'Navigation field (25) before the projection, (rho_p, rho_psi), (..., 4).')
    voltages = _Column(slice(OUT_VOLTAGES, OUT_VOLTAGES + 4),
                       'PSC motor voltages U_j for the current (x, v) [V], (..., 4).')

    def __init__(self, rows: np.ndarray) -> None:
        self.rows = rows
        """The ``OUT_*`` rows (..., OUT_SIZE) the fields are views of."""

    def __iter__(self) -> Iterator[np.ndarray]:
        return (getattr(self, name) for name in self._fields)


W_E, W_E_DOT, W_PSC, W_PARTS = 0, 3, 6, 6 + PSC_OUT
W_STEP, W_PSC_WORK = W_PARTS + 12, W_PARTS + 15
GOVERNOR_WORK = W_PSC_WORK + PSC_WORK
"""Layout of :func:`governor_step_into`'s ``work``: e and e_dot of (16), the PSC's output,
the navigation field's parts, the reference step and the PSC's own scratch."""


@kernel
def governor_step_into(x: np.ndarray, v: np.ndarray, r: np.ndarray, hold: bool,
                       walls: np.ndarray, obstacles: np.ndarray, neighbours: np.ndarray,
                       c: np.ndarray, h: float, out: np.ndarray, cons_h: np.ndarray,
                       cons_n: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray,
                       work: np.ndarray) -> None:
    """One D-ERG step of one agent, Algorithm 1 lines 6-37 (:func:`governor_step`).

    x (12,) state; v (4,) applied reference; r (4,) admissible desired reference; walls,
    obstacles and neighbours in the packed rows of :mod:`derg_ros.core.navigation`; ``c``
    the record of :func:`~derg_ros.core.governor_constants.governor_record`; h the Euler step
    [s]. Writes the ``OUT_*`` row ``out`` (18,);
    the constraint arrays are scratch of at least W + O + K rows, ``work``
    (:data:`GOVERNOR_WORK`,) the rest of the scratch (no call allocates).
    """
    finite = not hold
    for k in range(12):
        finite = finite and np.isfinite(x[k])
    for k in range(4):
        finite = finite and np.isfinite(r[k])
    goal = r if finite else v                       # bad input: hold (Delta = 0 below)
    e, e_dot = work[W_E:W_E + 3], work[W_E_DOT:W_E_DOT + 3]
    for k in range(3):
        e[k] = x[k] - v[k]
        e_dot[k] = x[6 + k]
    p_block = c[0]['p_block']
    v_level = block_quadratic(p_block, e, e_dot)                            # (16)

    # Dynamic safety margin, lines 23-32.
    psc = work[W_PSC:W_PSC + PSC_OUT]
    voltages = out[OUT_VOLTAGES:OUT_VOLTAGES + 4]
    margin = np.nan
    if c[0]['need_u']:
        pre_stabilizing_control_into(x, v, c[0]['psc'],
                                     c[0]['mixer_inverse'],
                                     psc, work[W_PSC_WORK:W_PSC_WORK + PSC_WORK])
        voltages[:] = psc[PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4]
        margin = motor_margin(voltages, c[0]['u_min'], c[0]['u_max'])
    else:
        voltages[:] = np.nan
    dsm, kappa_s = c[0]['dsm'], c[0]['kappa_s']
    if dsm == DSM_TRAD_LYAP:
        dsm_s = dsm_saturation_lyapunov(v_level, c[0]['gamma_min'], kappa_s)     # (47)
    else:
        v_t = block_quadratic(c[0]['p_t'], e, e_dot)                            # (48)
        if dsm == DSM_OPT_LYAP:
            dsm_s = dsm_saturation_lyapunov(v_t, c[0]['gamma_min'], kappa_s)     # (53)
        else:                                                  # DSM_OPT_INV
            dsm_s = dsm_saturation_invariant(v_t, c[0]['gamma_min'], c[0]['gamma_mean'],
                                               margin, kappa_s)                     # (55)
    inner = margin
    if c[0]['bounds_on']:     # the inner loop's bounds and motor reserve, every strategy
        tilt, tilt_rate, yaw_error, yaw_rate = inner_loop_errors(
            x, v, psc[PSC_OUT_THRUST_VECTOR:PSC_OUT_THRUST_VECTOR + 3])
        inner = inner_loop_margin(margin, attitude_margin(
            tilt, tilt_rate, yaw_error, yaw_rate, c[0]['bounds']), c[0]['reserve'])
        dsm_s = min(dsm_s, kappa_s * inner)

    # Navigation field, lines 10-19.
    parts = work[W_PARTS:W_PARTS + 12].reshape(4, 3)
    agents_on = c[0]['agent_constraints']
    count = navigation_field_into(
        v[0:3], goal[0:3], walls, obstacles, neighbours if agents_on else neighbours[:0],
        c[0]['radius'], c[0]['eta'], c[0]['walls'], c[0]['obstacles'],
        c[0]['agents'], c[0]['s_a'], c[0]['cylinder'], parts, cons_h, cons_n,
        cons_m, cons_s)
    n_walls, n_obstacles = walls.shape[0], obstacles.shape[0]
    gain = c[0]['position_gain']
    dsm_w = dsm_position_constraints(cons_h[:n_walls], v_level, gain,
                                       c[0]['walls'][TUNING_KAPPA])                   # (58)
    dsm_o = dsm_position_constraints(cons_h[n_walls:n_walls + n_obstacles], v_level, gain,
                                       c[0]['obstacles'][TUNING_KAPPA])               # (61)
    dsm_a = np.inf
    if agents_on:
        dsm_a = dsm_agent(c[0]['gamma_agent'], v_level, c[0]['agents'][TUNING_KAPPA])  # (64)
    delta = total_dsm(dsm_s, dsm_w, dsm_o, dsm_a)                           # (39)
    if c[0]['constant_delta_on']:                   # NF-only baseline, section 8.5
        delta = c[0]['constant_delta']
    rho = out[OUT_RHO:OUT_RHO + 4]
    for k in range(3):
        rho[k] = parts[0, k] + parts[1, k] + parts[2, k] + parts[3, k]
    if not finite:
        delta = 0.0
        rho[:3] = 0.0

    # Lines 20-21 (projection at the static margins) and 34-36 (scale and integrate).
    step = work[W_STEP:W_STEP + 3]
    for k in range(3):
        step[k] = delta * rho[k] * h
    out[OUT_PROJECTION] = project_step_into(step, cons_h, cons_n, cons_m, cons_s, count)
    # Scaling a step down keeps every projected half-space n^T s >= -b (b >= 0) satisfied.
    length = np.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
    scale = min(1.0, c[0]['speed_max'] * h / max(length, 1e-300))
    for k in range(3):
        out[OUT_V + k] = v[k] + step[k] * scale
    if c[0]['yaw_erg']:
        yaw_term = dsm_yaw(inner, c[0]['kappa_yaw']) if finite else 0.0               # (56)
        d = goal[3] - v[3]
        rho[3] = d * smoothing(np.abs(d), c[0]['eta_psi']) if finite else 0.0
        out[OUT_V + 3] = v[3] + yaw_term * rho[3] * h
    else:
        yaw_term = np.inf
        rho[3] = 0.0
        out[OUT_V + 3] = goal[3]
    out[OUT_DELTA], out[OUT_DSM_S], out[OUT_DSM_W] = delta, dsm_s, dsm_w
    out[OUT_DSM_O], out[OUT_DSM_A], out[OUT_DSM_YAW] = dsm_o, dsm_a, yaw_term


FILTER_DERG, FILTER_NF, FILTER_CBF_SI, FILTER_BVC, FILTER_CBF_DI, FILTER_ORCA = range(6)
"""The kernel's codes of :data:`~derg_ros.core.params.FILTERS` (``FILTER_CODES``). ORCA's
references are computed in Python (:mod:`derg_ros.core.peers.orca`); in the kernel its code
holds v."""
PEER_ROWS = BOX_ROWS
"""Constraint rows a peer writes beyond one per wall, obstacle and neighbour slot (the
second-order CBF's acceleration box): the scratch of a step has this many more."""


@kernel
def peer_step_into(x: np.ndarray, v: np.ndarray, r: np.ndarray, hold: bool,
                   walls: np.ndarray, obstacles: np.ndarray, neighbours: np.ndarray,
                   c: np.ndarray, h: float, out: np.ndarray, cons_h: np.ndarray,
                   cons_n: np.ndarray, cons_m: np.ndarray, cons_s: np.ndarray) -> None:
    """One step of a peer filter of :mod:`derg_ros.core.peers` with the governor's interface
    and ``OUT_*`` row: ``OUT_V`` the next applied reference, ``OUT_RHO`` its velocity
    [m/s], ``OUT_PROJECTION`` the QP's code, the DSM columns NaN (a peer has none) and
    ``OUT_DELTA`` 1 (0 where it held). Bad input (non-finite state or goal) or ``hold``
    (stale neighbour data) holds v, as the D-ERG does. The yaw reference is the goal's.
    An unknown code holds v and reports ``PROJECTION_HELD``."""
    code = c[0]['filter']
    out[:] = np.nan
    finite = not hold
    for k in range(12):
        finite = finite and np.isfinite(x[k])
    for k in range(4):
        finite = finite and np.isfinite(r[k])
    for k in range(4):
        out[OUT_V + k] = v[k]
    out[OUT_RHO:OUT_RHO + 4] = 0.0
    out[OUT_DELTA] = 0.0
    out[OUT_PROJECTION] = 0.0
    if not finite:
        return
    velocity = out[OUT_RHO:OUT_RHO + 3]
    if code == FILTER_CBF_SI:
        out[OUT_PROJECTION] = cbf_si_velocity_into(v[0:3], r[0:3], walls, obstacles,
                                                   neighbours, c, velocity, cons_h,
                                                   cons_n, cons_m, cons_s)
        for k in range(3):
            out[OUT_V + k] = v[k] + velocity[k] * h
    elif code == FILTER_BVC:
        nxt = out[OUT_V:OUT_V + 3]
        out[OUT_PROJECTION] = bvc_reference_into(x[0:3], v[0:3], r[0:3], walls, obstacles,
                                                 neighbours, c, h, nxt, cons_h, cons_n,
                                                 cons_m, cons_s)
        for k in range(3):
            velocity[k] = (nxt[k] - v[k]) / h
    elif code == FILTER_CBF_DI:
        nxt = out[OUT_V:OUT_V + 3]
        out[OUT_PROJECTION] = cbf_di_reference_into(x[0:3], x[6:9], r[0:3], walls,
                                                    obstacles, neighbours, c, nxt, cons_h,
                                                    cons_n)
        for k in range(3):
            velocity[k] = (nxt[k] - v[k]) / h
    else:
        out[OUT_PROJECTION] = PROJECTION_HELD
        return
    out[OUT_DELTA] = 1.0
    out[OUT_V + 3] = r[3]


@kernel
def reference_filter_step_into(x: np.ndarray, v: np.ndarray, r: np.ndarray, hold: bool,
                               walls: np.ndarray, obstacles: np.ndarray,
                               neighbours: np.ndarray, c: np.ndarray, h: float,
                               out: np.ndarray, cons_h: np.ndarray, cons_n: np.ndarray,
                               cons_m: np.ndarray, cons_s: np.ndarray, work: np.ndarray
                               ) -> None:
    """One step of the agent's reference filter: the D-ERG or NF-only
    (:func:`governor_step_into`), or a peer (:func:`peer_step_into`), as ``c[0]['filter']``
    says; same arguments and ``OUT_*`` row."""
    if c[0]['filter'] <= FILTER_NF:
        governor_step_into(x, v, r, hold, walls, obstacles, neighbours, c, h, out, cons_h,
                           cons_n, cons_m, cons_s, work)
    else:
        peer_step_into(x, v, r, hold, walls, obstacles, neighbours, c, h, out, cons_h,
                       cons_n, cons_m, cons_s)


@kernel
def governor_rows(x: np.ndarray, v: np.ndarray, r: np.ndarray, hold: np.ndarray,
                   world_index: np.ndarray, walls: np.ndarray, obstacles: np.ndarray,
                   neighbours: np.ndarray, c: np.ndarray, h: float, out: np.ndarray) -> None:
    """:func:`reference_filter_step_into` of every row: states ``x`` (N, 12), references
    ``v`` and goals ``r`` (N, 4), ``hold`` (N,), each row's packed world ``world_index``
    (N,) into ``walls`` and ``obstacles``, packed neighbours (N, K, 8), constants ``c``,
    step ``h`` [s], ``OUT_*`` rows into ``out`` (N, OUT_SIZE)."""
    size = walls.shape[1] + obstacles.shape[1] + neighbours.shape[1] + PEER_ROWS
    cons_h, cons_n = np.empty(size), np.empty((size, 3))
    cons_m, cons_s = np.empty(size), np.empty(size)
    work = np.empty(GOVERNOR_WORK)
    for i in range(x.shape[0]):
        w = world_index[i]
        reference_filter_step_into(x[i], v[i], r[i], hold[i], walls[w], obstacles[w],
                                   neighbours[i], c, h, out[i], cons_h, cons_n, cons_m,
                                   cons_s, work)


class GovernorKernel:
    """The compiled governor step for a fixed number of agents and neighbour slots, with
    every row allocated once (the nodes' 500 Hz path): write the states, references, holds
    and packed neighbours into :attr:`x`, :attr:`v`, :attr:`r`, :attr:`hold` and
    :attr:`neighbours` in place, then :meth:`step`. One world for all agents."""

    def __init__(self, gov: Governor, world: PackedWorld, *, agents: int, slots: int) -> None:
        self.gov, self.world = gov, world
        self.x = np.zeros((agents, 12))
        """States (agents, 12), eq. (4)."""
        self.v = np.zeros((agents, 4))
        """Applied references [p^v, psi^v] (agents, 4)."""
        self.r = np.zeros((agents, 4))
        """Admissible desired references (agents, 4)."""
        self.hold = np.zeros(agents, dtype=np.bool_)
        """True where v must be held."""
        self.neighbours = np.zeros((agents, slots, NEIGHBOUR_COLUMNS))
        """Packed neighbour rows (agents, slots, 8) of :mod:`derg_ros.core.navigation`."""
        self.out = np.empty((agents, OUT_SIZE))
        """The ``OUT_*`` rows of the last step."""
        self.index = np.zeros(agents, dtype=np.int64)
        """Each row's world (all 0: one world)."""
        if world.walls.shape[0] != 1:
            raise ValueError('GovernorKernel takes one world')

    def step(self, steps: int = 1) -> np.ndarray:
        """One D-ERG step of every agent (:func:`governor_step_into`); returns :attr:`out`,
        whose columns ``OUT_V:OUT_V + 4`` are the new applied references."""
        governor_rows(self.x, self.v, self.r, self.hold, self.index, self.world.walls,
                       self.world.obstacles, self.neighbours, self.gov.constants,
                       steps * self.gov.erg.dt, self.out)
        return self.out

    def output(self) -> GovernorOutput:
        """The last step as a :class:`GovernorOutput` (views of :attr:`out`)."""
        return output_of(self.out)


def output_of(out: np.ndarray) -> GovernorOutput:
    """``OUT_*`` rows (..., OUT_SIZE) as a :class:`GovernorOutput` (views, made when read)."""
    return GovernorOutput(out)


def governor_step(x: np.ndarray, v: np.ndarray, r: np.ndarray,
                  world: World | PackedWorld, gov: Governor, *,
                  neighbours: NeighbourSet | np.ndarray | None = None,
                  hold: np.ndarray | None = None, steps: int = 1,
                  goal_admissible: bool = False) -> GovernorOutput:
    """One D-ERG step, Algorithm 1, for every agent (compiled: :func:`governor_step_into`).

    Parameters
    ----------
    x : (..., 12) measured state, eq. (4).
    v : (..., 4) current applied reference [p^v, psi^v].
    r : (..., 4) desired reference [p^r, psi^r]; a non-finite entry holds v (Delta = 0).
    world : walls and obstacles, or the same packed once by :func:`pack_world`
        (``goal_admissible`` must then be True).
    gov : governor constants.
    neighbours : shared points of agents in range (needed when ``gov.agent_constraints``):
        a NeighbourSet, or its packed rows (..., K, 8)
        (:func:`~derg_ros.radio.receiver.neighbour_rows`).
    hold : (...) True where v must be held (stale neighbour data, stale odometry).
    steps : the Euler step is ``steps`` x dt. The nodes pass 2 when their timer came one
        tick late (:mod:`derg_ros.runtime.pacing`), so v advances with the wall clock. The speed
        cap scales with it (the reference speed bound per second, which the stale-data
        margins rely on, is kept) and the projection keeps every static margin for any
        step length; Delta is evaluated once for the longer step, i.e. that step runs the
        governor at 250 Hz.
    goal_admissible : True when r already is :func:`admissible_reference` of the desired
        reference (callers whose goal changes rarely compute it once per change instead of
        once per step; the result is the same).

    Returns
    -------
    GovernorOutput.
    """
    lead = lead_of(x, v, r, widths=(12, 4, 4))
    if not goal_admissible:
        r = admissible_reference(r, world, gov)
    packed = pack_world(world)
    count = math.prod(lead)
    hold_rows = (np.zeros(count, dtype=np.bool_) if hold is None
                 else np.ascontiguousarray(np.broadcast_to(hold, lead),
                                           dtype=np.bool_).reshape(-1))
    out = np.empty((count, OUT_SIZE))
    governor_rows(rows(x, lead, 12), rows(v, lead, 4), rows(r, lead, 4), hold_rows,
                   world_index(packed, lead),
                   packed.walls, packed.obstacles, pack_neighbours(neighbours, lead),
                   gov.constants, float(steps * gov.erg.dt), out)
    return output_of(out.reshape(lead + (OUT_SIZE,)))
