"""Plausibility checks on what arrives over DDS: stamps, ids, row counts and speeds.

Anyone on a ROS domain can publish on any topic, and a clock can be set wrong. These rules
refuse data that cannot come from a governed agent of the scenario; they are a guard
against faults and careless tools, not security (an attacker who respects them is not
caught). Every refusal is counted by its receiver and, in ``derg_agent``, holds the
applied reference (Delta = 0) for the timeout of the stream it came on.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from derg_ros.core.compiled import kernel
from derg_ros.core.world import (
    World,
    obstacle_clearance,
    obstacle_clearance_at,
    pack_world,
    wall_clearance,
    wall_clearance_at,
)

STATE_OUTSIDE = 'state outside the certified set'
"""The :class:`ReferenceGuard` cause of a p^v whose vehicle is not in its certified set."""

CLOCK_TOLERANCE = 0.01
"""How far [s] a stamp may lie ahead of the receiver's clock (read after the message was
taken) and still be accepted. sim_world stamps a state with the end of the 2 ms step it
ran, up to 1.5 steps (3 ms) ahead of the wall clock; the rest is headroom. Hosts of one
swarm must keep their clocks closer than this (NTP or PTP). A stamp ahead counts as age 0:
the stale-data margin v_max * age can then be short by at most v_max * CLOCK_TOLERANCE
(3 cm at 3 m/s), which the static margin delta_a covers."""
TIMING_SLACK = 0.01
"""Seconds of motion at the speed bound allowed beyond the stamps' difference: the governor
steps on its own tick grid (a catch-up step covers up to 5 ticks) and stamps with the wall
clock, so the two differ by a few ticks."""
RESYNC_AFTER = 1.0
"""[s] A stream silent for longer than this is taken up again wherever it is (no speed
check against its last point): a node restarted mid-flight, or started after the agents,
must not be refused for good because its first points are far from the scenario's starts."""
MAX_ROWS_PER_AGENT = 4
"""A neighbour-data message holds at most this many rows per agent of the scenario (with
delay and jitter the radio can deliver a few packets of one sender in one tick)."""


@kernel
def stamp_in_future(stamp: float | np.ndarray, now: float,
                    tolerance: float = CLOCK_TOLERANCE) -> bool | np.ndarray:
    """True where a stamp [s] lies more than ``tolerance`` ahead of ``now`` [s]. Floats or
    an array of stamps; compiled, so that the receiver's compiled checks apply it too."""
    return stamp > now + tolerance


def motion_is_plausible(previous: np.ndarray, previous_stamp: float | np.ndarray,
                        point: np.ndarray, stamp: float | np.ndarray,
                        speed_bound: float) -> bool | np.ndarray:
    """Whether a shared point can have moved from ``previous`` (sent at ``previous_stamp``)
    to ``point`` (sent at ``stamp``) at no more than ``speed_bound`` [m/s], with
    :data:`TIMING_SLACK` of tolerance. Points [m; world] (..., 3), stamps [s] (...)."""
    step = np.sqrt(np.sum((np.asarray(point) - previous) ** 2, axis=-1))
    return step_is_plausible(step, np.asarray(stamp) - previous_stamp, speed_bound)


@kernel
def step_is_plausible(step: float | np.ndarray, elapsed: float | np.ndarray,
                      speed_bound: float) -> bool | np.ndarray:
    """The rule of :func:`motion_is_plausible` on a distance ``step`` [m] covered in
    ``elapsed`` [s] (negative counts as 0): at most ``speed_bound`` [m/s] with
    :data:`TIMING_SLACK`. Floats or arrays; compiled, so that the receiver's compiled
    checks (:func:`~derg_ros.radio.neighbour_table.receive_rows`) apply it too."""
    return step <= speed_bound * (np.maximum(elapsed, 0.0) + TIMING_SLACK)


GUARD_CAUSES = ('accepted', 'not finite', 'future stamp', 'old stamp', 'implausible jump',
                'beyond a wall', 'inside an obstacle', STATE_OUTSIDE)
"""The causes of :func:`guard_cause`, by code (0: accepted), in the order a refusal is named
by: the first rule a point breaks."""


@kernel
def guard_cause(point: np.ndarray, stamp: float, last_point: np.ndarray, last_stamp: float,
                now: float, tolerance: float, speed_bound: float, walls: np.ndarray,
                obstacles: np.ndarray, radius: float, level: float, check_level: bool,
                level_limit: float) -> int:
    """The code in :data:`GUARD_CAUSES` of the first rule of :class:`ReferenceGuard` that a
    shared ``point`` (3,) [m; world] sent at ``stamp`` [s] and received at ``now`` [s]
    breaks, against the stream's last accepted ``last_point`` and ``last_stamp``; 0 when
    it breaks none. ``walls`` (W, 4) and ``obstacles`` (O, 5) are one packed world's rows
    (none: nothing to check), ``radius`` [m] the vehicle's; with ``check_level`` the
    vehicle's certified ``level`` must be at most ``level_limit``."""
    if not (np.isfinite(point[0]) and np.isfinite(point[1]) and np.isfinite(point[2])
            and np.isfinite(stamp)):
        return 1
    if stamp_in_future(stamp, now, tolerance):
        return 2
    if not stamp > last_stamp:
        return 3
    if not now - last_stamp > RESYNC_AFTER:
        d0, d1, d2 = point[0] - last_point[0], point[1] - last_point[1], point[2] - last_point[2]
        if not step_is_plausible(np.sqrt(d0 * d0 + d1 * d1 + d2 * d2), stamp - last_stamp,
                                 speed_bound):
            return 4
    for j in range(walls.shape[0]):
        if not wall_clearance_at(point, walls[j], radius) >= 0.0:
            return 5
    for j in range(obstacles.shape[0]):
        if not obstacle_clearance_at(point, obstacles[j], radius) >= 0.0:
            return 6
    if check_level and not level <= level_limit:
        return 7
    return 0


@kernel
def guard_causes_into(points: np.ndarray, stamps: np.ndarray, last_points: np.ndarray,
                      last_stamps: np.ndarray, now: float, tolerance: float,
                      speed_bound: float, walls: np.ndarray, obstacles: np.ndarray,
                      radius: float, levels: np.ndarray, check_level: bool,
                      level_limit: float, out: np.ndarray) -> None:
    """:func:`guard_cause` of M rows (points (M, 3), stamps (M,), their streams' last
    accepted points and stamps, their levels (M,)) into ``out`` (M,)."""
    for j in range(points.shape[0]):
        out[j] = guard_cause(points[j], stamps[j], last_points[j], last_stamps[j], now,
                             tolerance, speed_bound, walls, obstacles, radius, levels[j],
                             check_level, level_limit)


class ReferenceGuard:
    """The last accepted point and stamp of N streams of shared points (``/cf{k}/pv``, or
    the positions of ``/cf{k}/odom``), and the rule a new one must pass.

    Refused: a stamp beyond the clock tolerance ahead of the receiver, a stamp not newer
    than the last accepted one, a point that moved faster than ``speed_bound`` since the last
    accepted one (since ``start_time`` from ``start`` for the first; not checked once the
    stream has been silent for :data:`RESYNC_AFTER`), and, with a world, a point beyond a
    wall or inside an obstacle (the governor keeps p^v at least delta inside every
    constraint). With ``state_level``, also a p^v whose vehicle is outside its certified
    set (:mod:`derg_ros.core.reanchor`: level above ``level_limit``). Used by ``sim_world``
    and ``radio_bridge``: a plausibility guard, not security.
    """

    def __init__(self, start: np.ndarray, start_time: float, speed_bound: float, *,
                 world: World | None = None, radius: float = 0.0,
                 clock_tolerance: float = CLOCK_TOLERANCE,
                 state_level: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                 level_limit: float = np.inf) -> None:
        """``start`` (N, 3) [m; world] the points before any message, at ``start_time``
        [s]; ``world`` and ``radius`` [m] for the admissible-set check; ``state_level(ks,
        points)`` the certified level (M,) of streams ``ks``' vehicles against ``points``
        (M, 3) (:func:`~derg_ros.core.reanchor.certified_level`), refused above
        ``level_limit``."""
        self.point = np.array(start, dtype=float).reshape(-1, 3)
        self.stamp = np.full(len(self.point), float(start_time))
        self.speed_bound = speed_bound
        self.world = world
        self.packed = None if world is None else pack_world(world)   # packed once
        self.walls = (np.ascontiguousarray(self.packed.walls[0]) if self.packed is not None
                      else np.zeros((0, 4)))
        """The walls (W, 4) a point must be inside of (none without a world)."""
        self.obstacles = (np.ascontiguousarray(self.packed.obstacles[0])
                          if self.packed is not None else np.zeros((0, 5)))
        """The obstacles (O, 5) a point must be outside of."""
        self.radius = radius
        self.clock_tolerance = clock_tolerance
        self.state_level = state_level
        self.level_limit = level_limit
        self._levels = np.zeros(0)
        self.refusals: dict[str, int] = {}
        """Refused messages per cause."""

    def check(self, k: int, point: np.ndarray, stamp: float, now: float
              ) -> tuple[str, str] | None:
        """Accept stream k's ``point`` sent at ``stamp`` (received at ``now``), or return
        (cause, message) and leave the last accepted one in place."""
        problems = self.check_all(np.array([k]), np.asarray(point, float).reshape(1, 3),
                                  np.array([stamp], dtype=float), now)
        return problems[0][1:] if problems else None

    def check_all(self, ks: np.ndarray, points: np.ndarray, stamps: np.ndarray, now: float
                  ) -> list[tuple[int, str, str]]:
        """:meth:`check` for the streams ``ks`` (M,) at once, points (M, 3), stamps (M,):
        one vectorised test for all (the 500 Hz path of sim_world), messages only for the
        refused ones. Returns (k, cause, message) per refusal."""
        if len(ks) == 0:
            return []
        last_point, last_stamp = self.point[ks], self.stamp[ks]
        points = np.ascontiguousarray(points, dtype=float)
        stamps = np.ascontiguousarray(stamps, dtype=float)
        if self.state_level is not None:
            self._levels = np.ascontiguousarray(self.state_level(ks, points), dtype=float)
        else:
            self._levels = np.zeros(len(ks))
        causes = np.empty(len(ks), dtype=np.int64)
        guard_causes_into(points, stamps, last_point, last_stamp, float(now),
                          float(self.clock_tolerance), float(self.speed_bound), self.walls,
                          self.obstacles, float(self.radius), self._levels,
                          self.state_level is not None, float(self.level_limit), causes)
        ok = causes == 0
        problems = []
        for j in np.flatnonzero(~ok):
            cause = GUARD_CAUSES[causes[j]]
            self.refusals[cause] = self.refusals.get(cause, 0) + 1
            problems.append((int(ks[j]), cause, self._describe(
                cause, points[j], float(stamps[j]), last_point[j], float(last_stamp[j]), now,
                j)))
        self.point[ks[ok]], self.stamp[ks[ok]] = points[ok], stamps[ok]
        return problems

    def _describe(self, cause: str, point: np.ndarray, stamp: float, last_point: np.ndarray,
                  last_stamp: float, now: float, j: int) -> str:
        """The log line's words for a refusal of ``cause`` (row ``j`` of the check)."""
        where = np.round(point, 3).tolist()
        if cause == STATE_OUTSIDE:
            return (f'{where}: the vehicle is outside its certified set (V / Gamma = '
                    f'{float(self._levels[j]):.3g} > {self.level_limit:g}); the vehicle is '
                    'held where it is')
        if cause == 'not finite':
            return f'point {point.tolist()} or stamp {stamp} is not finite'
        if cause == 'future stamp':
            return f'stamp {stamp:.3f} s is {stamp - now:.3f} s ahead'
        if cause == 'old stamp':
            return f'stamp {stamp:.3f} s is not newer than the last accepted {last_stamp:.3f} s'
        if cause == 'implausible jump':
            jump = float(np.sqrt(np.sum((point - last_point) ** 2)))
            return (f'{where} is {jump:.3f} m from the last accepted point, '
                    f'{stamp - last_stamp:.3f} s before (bound {self.speed_bound:g} m/s)')
        if cause == 'beyond a wall':
            wc = wall_clearance(point, self.world, self.radius)
            return f'{where} is beyond wall {int(np.argmin(wc))} by {-wc.min():.3f} m'
        oc = obstacle_clearance(point, self.world, self.radius)
        return f'{where} is inside obstacle {int(np.argmin(oc))} by {-oc.min():.3f} m'


def goal_accepted(r: np.ndarray) -> np.ndarray:
    """Where a desired reference (..., 4) [p (m, world), psi (rad)] is accepted: all four
    entries finite. A refused goal leaves the last accepted one in force (``derg_agent``
    logs it; the fault campaign's adversarial streams go through the same rule)."""
    return np.isfinite(np.asarray(r, dtype=float)).all(axis=-1)


ABSURD_POSITION = 1e6
"""[m] A recorded position farther than this from the origin is not a vehicle's."""
FASTEST_VEHICLE = 340.0
"""[m/s] No nano-quadrotor moves faster than sound, lost or not: the cap on the reported
speed :class:`VehicleTrack` lets explain a step between two samples."""
TRACK_SLACK = 0.05
"""[m] Allowed beyond the motion the reported speeds explain between two samples."""


class VehicleTrack:
    """Which samples of a recorded odometry stream are one vehicle's flight, batch by
    batch (a log read in bounded memory).

    Greedily from the last kept sample (before the first: the spawn point ``start``, taken
    up wherever the first sample is): a sample is kept when the step from the last kept
    one is explained by the larger of their reported speeds (at most
    :data:`FASTEST_VEHICLE`) over the stamps' difference, plus :data:`TRACK_SLACK`, or
    when the stream was silent for ``silent_after`` [s] (a restarted source); the others
    (a spoofed jump, a second source elsewhere) are not. Vectorised where every step of a
    batch is explained (no other source: the usual log)."""

    def __init__(self, start: np.ndarray, *, silent_after: float = RESYNC_AFTER) -> None:
        self.p = np.asarray(start, dtype=float).copy()
        self.t = -np.inf
        self.speed = 0.0
        self.silent_after = silent_after

    def keep(self, t: np.ndarray, p: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """(K,) bool for samples sorted by stamp t (K,) [s], positions p (K, 3) [m;
        world], reported speeds (K,) [m/s]; the last kept one is carried to the next
        batch."""
        k = len(t)
        keep = np.ones(k, dtype=bool)
        if k == 0:
            return keep
        speed = np.minimum(np.nan_to_num(speed, nan=FASTEST_VEHICLE), FASTEST_VEHICLE)
        prev_p = np.vstack([self.p[None], p[:-1]])
        with np.errstate(invalid='ignore'):
            dt = t - np.concatenate([[self.t], t[:-1]])
        reach = np.maximum(speed, np.concatenate([[self.speed], speed[:-1]])) * np.where(
            np.isfinite(dt), np.maximum(dt, 0.0), 0.0) + TRACK_SLACK
        fine = (np.linalg.norm(p - prev_p, axis=-1) <= reach) | (dt >= self.silent_after)
        if fine.all():
            self.p, self.t, self.speed = p[-1].copy(), float(t[-1]), float(speed[-1])
            return keep
        for j in range(k):
            gap = t[j] - self.t
            if gap >= self.silent_after or np.linalg.norm(p[j] - self.p) <= (
                    max(speed[j], self.speed) * max(gap, 0.0) + TRACK_SLACK):
                self.p, self.t, self.speed = p[j].copy(), float(t[j]), float(speed[j])
            else:
                keep[j] = False
        return keep
