"""The running statistics of a batch of M worlds of N agents: what a Monte Carlo campaign
keeps of each run (clearances (8)-(9), voltages, verdicts, arrival)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np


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
    """(M, N) time [s] each agent has been tilted past ``verdicts.UNSTABLE_TILT`` without
    a break, up to now."""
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
    its goal to the end, checked every :data:`~derg_ros.sim.batch.ARRIVAL_EVERY` steps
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

    def rows(self, keep: np.ndarray) -> BatchStats:
        """The worlds ``keep`` (an (M,) mask or indices)."""
        return BatchStats(**{f.name: getattr(self, f.name)[keep] for f in fields(self)})

    @classmethod
    def in_order(cls, parts: Sequence[tuple[np.ndarray, BatchStats]]) -> BatchStats:
        """One BatchStats from ``parts`` of (the original world indices, their
        statistics), back in the order of the original worlds."""
        order = np.argsort(np.concatenate([idx for idx, _ in parts]))
        return cls(**{f.name: np.concatenate([getattr(st, f.name) for _, st in parts])[order]
                      for f in fields(cls)})
