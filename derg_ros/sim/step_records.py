"""The records the compiled closed-loop step (:func:`derg_ros.sim.closed_loop.closed_loop_step`)
reads and writes: named tuples of arrays and scalars, which numba passes into compiled code
and reads by field name."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Agents(NamedTuple):
    """The agents of M worlds of N, (M, N, ...), changed in place by a step."""

    x: np.ndarray
    """(M, N, 12) the true states (4)."""
    v: np.ndarray
    """(M, N, 4) the applied references."""
    goal: np.ndarray
    """(M, N, 4) the admissible desired references the governor attracts to."""
    r: np.ndarray
    """(M, N, 4) the desired references (applied as they are without the governor)."""
    sensed: np.ndarray
    """(M, N, 12) the odometry the governor and the PSC read (``x`` without a sensor
    fault of :mod:`derg_ros.sim.faults`)."""
    governing: np.ndarray
    """(M, N) bool: whether each agent's governor runs (one that stopped holds its v)."""
    forces: np.ndarray
    """(M, N, 3) the external force on each vehicle [N, world]."""
    crashed: np.ndarray
    """(M, N) bool, of :mod:`derg_ros.core.verdicts` (a crashed agent is frozen)."""
    tilted: np.ndarray
    """(M, N) [s] tilted past ``verdicts.UNSTABLE_TILT`` without a break."""
    unstable: np.ndarray
    """(M, N) bool, of :func:`~derg_ros.core.instability.unstable_now`."""


class Running(NamedTuple):
    """The running statistics (M,) of :class:`~derg_ros.sim.stats.BatchStats` a step
    updates."""

    min_pair: np.ndarray
    """Smallest pair distance [m]."""
    min_obstacle: np.ndarray
    """Smallest obstacle clearance (9) [m]."""
    min_wall: np.ndarray
    """Smallest wall clearance (8) [m]."""
    u_min: np.ndarray
    """Smallest commanded voltage [V]."""
    u_max: np.ndarray
    """Largest commanded voltage [V]."""
    projection_holds: np.ndarray
    """Agent-steps whose projection found no face and held (``PROJECTION_HELD``)."""
    saturated: np.ndarray
    """Agent-steps with a motor command outside [U_min, U_max] ..."""
    agent_steps: np.ndarray
    """... of all agent-steps, both of agents not crashed."""


class Governing(NamedTuple):
    """What the governors of a batch run with."""

    on: bool
    """False applies v = r (no ERG)."""
    dt: float
    """The governor's period [s]."""
    constants: np.ndarray
    """:func:`~derg_ros.core.governor_constants.governor_record`."""
    index: np.ndarray
    """(M N,) each agent's row of the packed worlds."""
    walls: np.ndarray
    """The packed walls of :class:`~derg_ros.core.world.PackedWorld`."""
    obstacles: np.ndarray
    """The packed obstacles."""


class Receivers(NamedTuple):
    """The receivers' records of :class:`~derg_ros.radio.channel.RadioState`
    ((M, N, N, ...)) and the parameters of the receiver's rules."""

    on: bool
    """Whether a radio delivers (more than one agent)."""
    stamp: np.ndarray
    received: np.ndarray
    heard: np.ndarray
    last_distance: np.ndarray
    delivered: np.ndarray
    radius: float
    """The radio's range [m]."""
    timeout: float
    """[s] after which a neighbour's data is stale."""
    decentralized: bool
    """Whether the receivers range from the shared positions."""
    s_a: float
    """S_a of the receiver's worst-case point (38)."""
    own_positions: bool
    """The receivers range from their sensed positions, not their references (a filter
    that shares positions)."""
    speed_bound: float
    """[m/s] of (37)."""


class Plant(NamedTuple):
    """The PSC's model and the vehicles that are flown."""

    psc_constants: np.ndarray
    """The PSC's constants (the governor's model)."""
    mixer_inverse: np.ndarray
    """The PSC's inverse mixer."""
    vehicles: np.ndarray
    """(M, N, 7) each agent's true vehicle vector of :mod:`derg_ros.core.model`."""
    mixers: np.ndarray
    """(M, N, 4, 4) each agent's true mixer (6)."""
    radius: float
    """The agents' true radius R_a [m] the clearances are judged with."""
    cylinder: bool
    """Whether the agents are cylinders (xy pair distances)."""


class Flown(NamedTuple):
    """An identified plant flown instead of the paper's model (3)-(6)
    (:mod:`derg_ros.core.identified_plant`). The step takes None for the paper's model,
    so that its compiled code for the paper's model has no branch of the other."""

    constants: np.ndarray
    """(M, N, PLANT_SIZE) each vehicle's identified constants."""
    rotor_lag: bool
    """Whether the rotors lag their commands."""
    rotors: np.ndarray
    """(M, N, 4) each vehicle's rotor speeds [rpm], stepped in place."""


class StepRows(NamedTuple):
    """What a step writes for recording."""

    nb: np.ndarray
    """(M N, N, 8) the receivers' compact neighbour rows."""
    flags: np.ndarray
    """(M N, 3) the receivers' flags (:data:`HOLD_FLAG` ...)."""
    gov_out: np.ndarray
    """(M N, OUT_SIZE) the governor's rows."""
    psc_out: np.ndarray
    """(M N, 11) the PSC's rows."""
    pairs: np.ndarray
    """(M,) this step's smallest pair distance [m]."""
