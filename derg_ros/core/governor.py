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
from derg_ros.core.compiled import lead_of, rows
from derg_ros.core.derg_step import (
    OUT_DELTA,
    OUT_DSM_A,
    OUT_DSM_O,
    OUT_DSM_S,
    OUT_DSM_W,
    OUT_DSM_YAW,
    OUT_RHO,
    OUT_SIZE,
    OUT_V,
    OUT_VOLTAGES,
    governor_rows,
)
from derg_ros.core.governor_constants import Governor
from derg_ros.core.navigation import (
    NEIGHBOUR_COLUMNS,
    NeighbourSet,
    pack_neighbours,
)
from derg_ros.core.world import PackedWorld, World, pack_world, world_index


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
