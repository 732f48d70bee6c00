"""One agent's navigation layer as the ROS node runs it, without ROS.

:class:`AgentRuntime` keeps what ``derg_agent`` knows (its odometry, its goal or wand
formation slot, its neighbours' packets) and validates every input. :func:`step_agents`
runs Algorithm 1 for one or several runtimes in a single compiled
:func:`~derg_ros.core.governor.governor_step` (the one-process layout batches all agents).

Safe actions: before the first odometry there is no v and nothing is published; odometry
older than ``odom_timeout`` holds v (Delta = 0); a goal or wand pose that is not finite is
refused and the last valid one kept; stale neighbour data holds v (see radio.py).

Plausibility (:mod:`derg_ros.core.plausibility`): odometry that is not finite or is stamped
beyond the clock tolerance in the future is refused, never stored as the newest, and holds v
for ``odom_timeout``; neighbour data refused by the
:class:`~derg_ros.radio.neighbour_table.NeighbourTable`
(an id outside the scenario, too many rows, a future stamp, an impossible jump) holds v for
the neighbour timeout. A hold ends by itself when good data returns.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from derg_ros.core.admissible import admissible_reference
from derg_ros.core.compiled import kernel
from derg_ros.core.governor import GovernorKernel
from derg_ros.core.governor_constants import Governor
from derg_ros.core.model import ATT, POS
from derg_ros.core.peers.orca import OrcaFilter
from derg_ros.core.plausibility import CLOCK_TOLERANCE, goal_accepted, stamp_in_future
from derg_ros.core.reanchor import MISMATCH_LEVEL, Reanchor, certified_level
from derg_ros.core.teleop import formation_references
from derg_ros.core.verdicts import UNSTABLE_SPEED
from derg_ros.core.world import PackedWorld, World, obstacle_clearance, pack_world, wall_clearance
from derg_ros.radio.link import RadioParams, default_radius
from derg_ros.radio.neighbour_table import NeighbourTable

HOLD_NONE, HOLD_ODOMETRY, HOLD_NEIGHBOURS = 0, 1, 2
# code 3 ('non-finite state') is retired: a non-finite odometry is refused (code 4), so it
# was never set; the codes in recorded logs keep their meaning
HOLD_ODOMETRY_REFUSED, HOLD_NEIGHBOURS_REFUSED, HOLD_NEIGHBOUR_WITHIN_S_A = 4, 5, 6
HOLD_RADIO_QUIET, HOLD_STATE_OUTSIDE_SET = 7, 8
HOLD_REASONS = {HOLD_NONE: 'none', HOLD_ODOMETRY: 'stale or missing odometry',
                HOLD_NEIGHBOURS: 'stale neighbour data',
                HOLD_ODOMETRY_REFUSED: 'odometry refused (implausible)',
                HOLD_NEIGHBOURS_REFUSED: 'neighbour data refused (implausible)',
                HOLD_NEIGHBOUR_WITHIN_S_A: "a neighbour's position within S_a of p^v "
                                           '(decentralized worst case)',
                HOLD_RADIO_QUIET: 'radio quiet (no neighbour message within the timeout)',
                HOLD_STATE_OUTSIDE_SET: 'state outside the certified set of p^v (confirming '
                                        'before re-anchoring p^v at it)'}
"""Why an agent holds v (Delta = 0): the ``hold`` code of the diagnostics."""


ODOMETRY_ACCEPTED, ODOMETRY_NOT_FINITE, ODOMETRY_FUTURE_STAMP = 0, 1, 2
"""Codes of :func:`odometry_refusal`."""


@kernel
def odometry_refusal(x: np.ndarray, stamp: float, now: float, tolerance: float) -> int:
    """Why a measured state x (12,) stamped ``stamp`` [s] is refused at ``now`` [s]:
    :data:`ODOMETRY_NOT_FINITE` (an entry or the stamp not finite),
    :data:`ODOMETRY_FUTURE_STAMP` (more than ``tolerance`` ahead,
    :func:`~derg_ros.core.plausibility.stamp_in_future`), else :data:`ODOMETRY_ACCEPTED`."""
    if not np.isfinite(stamp):
        return ODOMETRY_NOT_FINITE
    for k in range(x.shape[0]):
        if not np.isfinite(x[k]):
            return ODOMETRY_NOT_FINITE
    if stamp_in_future(stamp, now, tolerance):
        return ODOMETRY_FUTURE_STAMP
    return ODOMETRY_ACCEPTED


ODOM_TIMEOUT = 0.05
"""[s] Odometry older than this holds v: derg_agent's ``odom_timeout`` by default."""


@dataclass(frozen=True)
class AgentSettings:
    """What one agent needs besides its governor."""

    agent_id: int
    world: World
    radio: RadioParams = RadioParams()
    odom_timeout: float = ODOM_TIMEOUT
    """Odometry older than this [s] holds v."""
    offset: np.ndarray | None = None
    """Formation offset from the wand [m; world] in teleop mode, (3,); None: goal mode."""
    face_wand: bool = True
    agent_ids: tuple[int, ...] | None = None
    """The scenario's agent ids: neighbour rows of other ids are refused (None: any)."""
    clock_tolerance: float = CLOCK_TOLERANCE
    """How far [s] a stamp may lie ahead of this agent's clock."""

    @cached_property
    def packed_world(self) -> PackedWorld:
        """:attr:`world` as the compiled governor reads it, packed once."""
        return pack_world(self.world)


class AgentRuntime:
    """State of one agent's governor between ticks."""

    def __init__(self, settings: AgentSettings, governor: Governor) -> None:
        self.settings = settings
        self.governor = governor
        erg = governor.erg
        radius = settings.radio.radius
        if radius is None:
            radius = default_radius(erg.agents.zeta, governor.vehicle.radius, erg.s_a)
        decentralized = settings.radio.policy == 'decentralized'
        spread = 0.0 if decentralized else erg.s_a
        # a shared p^v moves at most at the reference speed bound; a shared position p at
        # the speed past which the vehicle counts as unstable
        speed = UNSTABLE_SPEED if decentralized else erg.speed_bound
        self.neighbours = NeighbourTable(
            settings.agent_id, settings.radio, radius, spread, ids=settings.agent_ids,
            speed_bound=speed, cylinder=governor.agents_are_cylinders,
            clock_tolerance=settings.clock_tolerance,
            velocities=governor.reference_filter.shares_velocities)
        self.x: np.ndarray | None = None
        """Last odometry state (12,)."""
        self._orca: OrcaFilter | None = None
        self.odom_stamp = -np.inf
        self.odom_refused_at = -np.inf
        """Clock time [s] of the last refused odometry."""
        self.odom_refusals: dict[str, int] = {}
        """Refused odometry messages per cause."""
        self.reanchor = Reanchor()
        """Confirms a state outside the certified set of v before v is re-anchored at it
        (:mod:`derg_ros.core.reanchor`)."""
        self.v: np.ndarray | None = None
        """Applied reference [p^v, psi^v] (4,); None before the first odometry."""
        self.goal: np.ndarray | None = None
        """admissible_reference(r): what the NF attracts to, computed when r changes."""
        self.r = None
        self.hold_reason = HOLD_NONE
        self.last_output = None
        """The last batched GovernorOutput this agent was part of; row :attr:`last_row`."""
        self.last_row = 0
        self._kernel: GovernorKernel | None = None

    def orca_filter(self) -> OrcaFilter:
        """This agent's ORCA filter (:mod:`derg_ros.core.peers.orca`), built at the first call."""
        if self._orca is None:
            packed = self.settings.packed_world
            self._orca = OrcaFilter(walls=packed.walls[0], obstacles=packed.obstacles[0],
                                    c=self.governor.constants, dt=self.governor.erg.dt)
        return self._orca

    @property
    def kernel(self) -> GovernorKernel | None:
        """The compiled step's rows of the last batch this runtime led (None before)."""
        return self._kernel

    def kernel_for(self, agents: int, slots: int) -> GovernorKernel:
        """The compiled step's rows for a batch this runtime leads (``agents`` agents,
        ``slots`` neighbour slots), allocated again only when the batch's shape changes."""
        k = self._kernel
        if k is None or k.x.shape[0] != agents or k.neighbours.shape[1] != slots:
            k = self._kernel = GovernorKernel(self.governor, self.settings.packed_world,
                                              agents=agents, slots=slots)
        return k

    @property
    def r(self) -> np.ndarray | None:
        """Desired reference (4,); v itself until a goal arrives."""
        return self._r

    @r.setter
    def r(self, value: np.ndarray | None) -> None:
        self._r = value
        self.goal = None if value is None else admissible_reference(
            value, self.settings.world, self.governor)

    @property
    def teleop(self) -> bool:
        """True when the agent follows the wand."""
        return self.settings.offset is not None

    def refuse_odometry(self, cause: str, now: float) -> None:
        """Count a refused odometry message; it holds v for ``odom_timeout``."""
        self.odom_refusals[cause] = self.odom_refusals.get(cause, 0) + 1
        self.odom_refused_at = max(self.odom_refused_at, now)

    def on_odometry(self, x: np.ndarray, stamp: float, now: float
                    ) -> tuple[str, str] | None:
        """Store a measured state received at ``now`` [s]; returns (cause, warning) when
        it is refused: not a finite 12-state, or stamped beyond the clock tolerance ahead
        of ``now`` (it is then never stored as the newest). An older state than the stored
        one is dropped without a word. A state confirmed outside the certified set of v
        re-anchors v at it (:class:`~derg_ros.core.reanchor.Reanchor`); that returns
        ('re-anchored', message) too."""
        aid = self.settings.agent_id
        refusal = (odometry_refusal(x, float(stamp), now, self.settings.clock_tolerance)
                   if x.shape == (12,) else ODOMETRY_NOT_FINITE)
        if refusal == ODOMETRY_NOT_FINITE:
            self.refuse_odometry('not finite', now)
            return 'not finite', f'agent {aid}: odometry is not a finite 12-state'
        if refusal == ODOMETRY_FUTURE_STAMP:
            self.refuse_odometry('future stamp', now)
            return 'future stamp', (f'agent {aid}: odometry stamped {stamp:.3f} s, '
                                    f'{stamp - now:.3f} s ahead of this clock')
        if stamp < self.odom_stamp:
            return None
        self.x, self.odom_stamp = x, stamp
        if self.v is None:           # first odometry: hold where the vehicle is
            self.v = np.array([*x[POS], x[ATT][2]])
            if self.r is None:
                self.r = self.v.copy()
            return None
        anchored = self.reanchor.observe(x, stamp, self.v, self.governor)
        if anchored is None:
            return None
        level = certified_level(x, self.v, self.governor)
        old, self.v = self.v, anchored
        return 're-anchored', (
            f'agent {aid}: state {np.round(x[POS], 3).tolist()} stayed outside the certified '
            f'set of p^v {np.round(old[:3], 3).tolist()} for {self.reanchor.confirmations} '
            f'samples (V / Gamma = {float(level):.3g} > {MISMATCH_LEVEL:g}): p^v re-anchored '
            'at the measured state')

    def set_goal(self, r: np.ndarray) -> tuple[bool, str | None]:
        """Accept a desired reference [p (m, world), psi]; (accepted, message to log).

        A non-finite goal is refused (the last valid one is kept). A goal outside a wall or
        inside an obstacle is accepted with a warning: the governor stops the agent at the
        nearest admissible point (steady-state inadmissible reference).
        """
        aid = self.settings.agent_id
        if r.shape != (4,) or not goal_accepted(r):
            return False, (f'agent {aid}: goal {np.asarray(r).tolist()} is not finite; '
                           'kept the last valid goal')
        self.r = np.asarray(r, dtype=float).copy()
        return True, self.admissibility_warning(self.r[:3], 'goal')

    def set_wand(self, wand: np.ndarray) -> tuple[bool, str | None]:
        """Teleop: r = wand + offset, yaw towards the wand (section 8.4.1)."""
        aid = self.settings.agent_id
        if not self.teleop:
            return False, None
        if wand.shape != (3,) or not np.isfinite(wand).all():
            return False, (f'agent {aid}: wand pose {np.asarray(wand).tolist()} is not '
                           'finite; kept the last valid one')
        self.r = formation_references(wand, self.settings.offset[None],
                                      self.settings.face_wand)[0]
        return True, None

    def admissibility_warning(self, p: np.ndarray, what: str) -> str | None:
        """A message when p is outside a wall or inside an obstacle, else None."""
        world, radius = self.settings.world, self.governor.vehicle.radius
        aid = self.settings.agent_id
        wc = wall_clearance(p, world, radius)
        if wc.size and wc.min() < 0:
            return (f'agent {aid}: {what} {p.tolist()} is outside wall {int(np.argmin(wc))} by '
                    f'{-wc.min():.3f} m; the agent stops at the nearest admissible point')
        oc = obstacle_clearance(p, world, radius)
        if oc.size and oc.min() < 0:
            return (f'agent {aid}: {what} {p.tolist()} is inside obstacle {int(np.argmin(oc))} '
                    f'by {-oc.min():.3f} m; the agent stops at the nearest admissible point')
        has_floor = bool((world.wall_normals[..., 2] < -0.5).any())
        if p[2] < radius and not has_floor:
            return (f'agent {aid}: {what} {p.tolist()} is below the ground (z < R_a = '
                    f'{radius:g} m), and this scenario declares no floor (world.floor) '
                    'to stop it')
        return None

    def on_neighbours(self, ids: np.ndarray, stamps: np.ndarray, points: np.ndarray,
                      now: float) -> list[tuple[str, str]]:
        """Store neighbour packets received at ``now`` [s]; returns (cause, message) for
        refused rows (:meth:`NeighbourTable.receive`)."""
        position = self.x[POS] if self.x is not None else np.full(3, np.nan)
        return self.neighbours.receive(ids, stamps, points, position, now)

    def hold_reason_at(self, now: float) -> int:
        """Why v must be held at ``now`` for this agent's own inputs (HOLD_NONE if not):
        odometry older than ``odom_timeout``, or a refusal within its stream's timeout.
        Stale neighbour data is judged in :func:`step_agents`. (The other bound on the age,
        a stamp no further ahead than the clock tolerance, is enforced when the odometry
        is received: :meth:`on_odometry`.)"""
        return own_hold_reason(now, self.odom_stamp, self.odom_refused_at,
                               self.neighbours.refused_at, self.settings.odom_timeout,
                               self.settings.radio.timeout, self.reanchor.pending)


@kernel
def own_hold_reason(now: float, odom_stamp: float, odom_refused_at: float,
                    neighbours_refused_at: float, odom_timeout: float, radio_timeout: float,
                    pending: bool) -> int:
    """Why an agent holds v at ``now`` [s] for its own inputs (HOLD_NONE if not): its newest
    odometry (stamped ``odom_stamp`` [s]) older than ``odom_timeout`` [s], an odometry
    refused within ``odom_timeout`` (last at ``odom_refused_at``), neighbour data refused
    within ``radio_timeout`` (last at ``neighbours_refused_at``), or samples outside the
    certified set being confirmed (``pending``, :class:`~derg_ros.core.reanchor.Reanchor`)."""
    if now - odom_stamp > odom_timeout:
        return HOLD_ODOMETRY
    if now - odom_refused_at <= odom_timeout:
        return HOLD_ODOMETRY_REFUSED
    if now - neighbours_refused_at <= radio_timeout:
        return HOLD_NEIGHBOURS_REFUSED
    if pending:
        return HOLD_STATE_OUTSIDE_SET
    return HOLD_NONE


