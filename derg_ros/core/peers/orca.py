"""ORCA, optimal reciprocal collision avoidance, as a reference filter (``orca``; planar).

van den Berg, Guy, Lin and Manocha 2011, "Reciprocal n-body collision avoidance", Robotics
Research (ISRR 2009), STAR 70, section 5: each agent picks the velocity nearest its
preferred one in the intersection of the half-planes ORCA^tau_(i|k) (take half the
avoidance of each neighbour k over the time horizon tau) and of the obstacles'
half-planes (horizon tau_o), by a 2-D linear program. We call the authors' RVO2 library
through its Python bindings, pyrvo (installed ``--no-deps``: requirements-nodeps.txt).

RVO2 is 2-D, so this peer flies only planar scenarios: cylinder agents, cylinder obstacles
and vertical walls (:func:`planar_problem` says what is not). It is not in the 3-D Table 2
campaign (:data:`~derg_ros.campaign.paper.FILTER_SETTINGS`).

As the second-order CBF does (:mod:`derg_ros.core.peers.cbf_di`), ORCA works on the vehicles
themselves: positions and velocities from the odometry, the neighbours' over the radio
(the radio shares velocities). Its output velocity v* is handed to the PSC as the
reference p^v = p + (K_D / K_P) v*, under which the outer loop (12) commands
a = K_D (v* - dp/dt): velocity tracking. In the plane:

- preferred velocity: the peers' nominal velocity u_nom(p) of
  :func:`~derg_ros.core.peers.cbf.nominal_velocity_into` with the smoothing radius
  s K_D / K_P (near the goal, the PSC's own law), its xy part;
- agents: radius R_a for this agent and R_a + delta_a + m_k for neighbour k (RVO2 keeps
  the sum of the two radii, 2 R_a + delta_a + m_k with m_k the stale-data margin);
- walls: the slab beyond each vertical wall moved in by delta_w, a long rectangle (RVO2
  keeps R_a from it); obstacles: the regular polygon of :data:`POLYGON_SIDES` sides around
  the circle of radius R_o + delta_o;
- tau = :data:`TIME_HORIZON`, tau_o = :data:`TIME_HORIZON_OBSTACLES`, speed cap: the D-ERG's
  reference speed bound.

The vertical reference follows u_nom's z part. ORCA runs in Python around RVO2's C++ (no
compiled kernel can call it), once per agent step; its cost is in bench_peers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from derg_ros.core.control import PSC_KD, PSC_KP
from derg_ros.core.navigation import NEIGHBOUR_VELOCITY, TUNING_DELTA
from derg_ros.core.peers.cbf import nominal_velocity_into

TIME_HORIZON = 2.0
"""tau [s] of the agents' velocity obstacles (van den Berg et al.'s examples use 5-15 s in
open spaces; 2 s lets agents pass at the Figs. 12-13 spacing)."""
TIME_HORIZON_OBSTACLES = 1.0
"""tau_o [s] of the walls and obstacles."""
POLYGON_SIDES = 16
"""Sides of the polygon that stands for a cylinder obstacle (circumscribed)."""
WALL_LENGTH = 100.0
"""[m] Half-length of the rectangle that stands for a wall (longer than any room)."""
WALL_DEPTH = 1.0
"""[m] Its depth beyond the wall."""
NEIGHBOUR_DISTANCE = 1e3
"""[m] RVO2's neighbour range of this agent (every neighbour on the radio counts)."""
PARKING = 1e6
"""[m] Where unused neighbour slots wait, beyond :data:`NEIGHBOUR_DISTANCE` of any room."""


def planar_problem(*, walls: np.ndarray, obstacles: np.ndarray, cylinder: bool) -> str | None:
    """Why ORCA cannot fly this world (None: it can): agents must be cylinders, every
    obstacle a cylinder and every wall vertical, except a floor or ceiling (|c_z| = 1),
    which the planar filter ignores. ``walls`` (W, 4), ``obstacles`` (O, 5) packed rows."""
    if not cylinder:
        return 'ORCA (RVO2) is planar: it needs cylinder agents (agent_shape: cylinder)'
    if obstacles.shape[0] and not np.all(obstacles[:, 4] > 0.5):
        return 'ORCA (RVO2) is planar: every obstacle must be a vertical cylinder'
    c_z = np.abs(walls[:, 2]) if walls.shape[0] else np.zeros(0)
    if np.any((c_z > 1e-9) & (c_z < 1.0 - 1e-9)):
        return 'ORCA (RVO2) is planar: walls must be vertical (or a floor or ceiling)'
    return None


def _counter_clockwise(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    area = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(points, points[1:] + points[:1]))
    return points if area > 0.0 else points[::-1]


def obstacle_polygons(*, walls: np.ndarray, obstacles: np.ndarray, c: np.ndarray
                      ) -> list[list[tuple[float, float]]]:
    """The RVO2 obstacles (counter-clockwise polygons [m; world xy]) of packed walls and
    obstacles, grown by the static margins delta_w and delta_o (RVO2 adds R_a)."""
    polygons = []
    for c_x, c_y, c_z, d in walls:
        if abs(c_z) > 0.5:                           # a floor or ceiling: not in the plane
            continue
        q_x, q_y = c_x * (d - c[0]['walls'][TUNING_DELTA]), c_y * (d - c[0]['walls'][TUNING_DELTA])
        t_x, t_y = -c_y * WALL_LENGTH, c_x * WALL_LENGTH
        o_x, o_y = c_x * WALL_DEPTH, c_y * WALL_DEPTH
        polygons.append(_counter_clockwise([
            (q_x - t_x, q_y - t_y), (q_x + t_x, q_y + t_y),
            (q_x + t_x + o_x, q_y + t_y + o_y), (q_x - t_x + o_x, q_y - t_y + o_y)]))
    for o_x, o_y, _o_z, r_o, _cylinder in obstacles:
        reach = (r_o + c[0]['obstacles'][TUNING_DELTA]) / math.cos(math.pi / POLYGON_SIDES)
        polygons.append([(o_x + reach * math.cos(2 * math.pi * k / POLYGON_SIDES),
                          o_y + reach * math.sin(2 * math.pi * k / POLYGON_SIDES))
                         for k in range(POLYGON_SIDES)])
    return polygons


class OrcaFilter:
    """One agent's ORCA filter: an RVO2 simulator holding the world's obstacles (built
    once), into which each step puts this agent and its neighbours."""

    def __init__(self, *, walls: np.ndarray, obstacles: np.ndarray, c: np.ndarray,
                 dt: float) -> None:
        try:
            import pyrvo
        except ImportError as exc:                   # an optional dependency
            raise ImportError('filter orca needs pyrvo: pip install --no-deps '
                              'pyrvo==0.4.3 (requirements-nodeps.txt)') from exc
        problem = planar_problem(walls=walls, obstacles=obstacles, cylinder=c[0]['cylinder'])
        if problem is not None:
            raise ValueError(problem)
        self.c, self.dt = c, dt
        self.sim = pyrvo.RVOSimulator()
        self.sim.set_time_step(float(dt))
        for polygon in obstacle_polygons(walls=walls, obstacles=obstacles, c=c):
            self.sim.add_obstacle(polygon)
        self.sim.process_obstacles()
        self.slots = 0
        """RVO2 agents added so far: slot 0 is this agent, slots 1.. its neighbours. They
        are never removed (see :meth:`_ensure_slots`)."""
        self.nominal = np.empty(3)
        self.planned = (0.0, 0.0)
        """The velocity ORCA chose last [m/s; world xy]: this agent's velocity in its own
        velocity obstacles (RVO2's agents move at the velocity they chose)."""

    def _park(self, slot: int) -> None:
        """Put an unused neighbour slot out of every agent's reach, at rest."""
        self.sim.set_agent_position(slot, (PARKING + NEIGHBOUR_DISTANCE * slot, PARKING))
        self.sim.set_agent_velocity(slot, (0.0, 0.0))

    def _ensure_slots(self, count: int) -> None:
        """At least ``count`` RVO2 agents. Agents are added, never cleared: RVO2's kd-tree
        keeps the agents it was built from and only appends new ones, so after pyrvo's
        ``clear_agents`` it reads freed memory (the runs were not reproducible). The
        neighbours' slots plan nothing (no neighbours of their own); only slot 0's
        velocity is read."""
        cap = float(min(self.c[0]['speed_max'], 1e3))
        while self.slots < count:               # slot 0: R_a and the speed cap, for good
            self.sim.add_agent((0.0, 0.0), NEIGHBOUR_DISTANCE, 0 if self.slots else 1,
                               TIME_HORIZON, TIME_HORIZON_OBSTACLES, float(self.c[0]['radius']),
                               0.0 if self.slots else cap, (0.0, 0.0))
            if self.slots:
                self._park(self.slots)
            self.slots += 1

    def reference_into(self, *, p: np.ndarray, goal: np.ndarray, neighbours: np.ndarray,
                       out: np.ndarray) -> None:
        """The applied reference p + (K_D / K_P) v* of ORCA's velocity v* for the agent
        at ``p`` (world frame; its own velocity is the one it planned, :attr:`planned`)
        towards ``goal``, into ``out`` (3,) [m; world]; ``neighbours`` packed rows (K, 8)
        with the shared velocities."""
        c, sim = self.c, self.sim
        k_p, k_d, speed = c[0]['psc'][PSC_KP], c[0]['psc'][PSC_KD], c[0]['nominal_speed']
        nominal_velocity_into(p, goal, speed, speed * k_d / k_p, self.nominal)
        used = [q for q in range(neighbours.shape[0]) if neighbours[q, 3] > 0.5]
        radius = float(c[0]['radius'])
        self._ensure_slots(1 + len(used))
        sim.set_agent_position(0, (float(p[0]), float(p[1])))
        sim.set_agent_velocity(0, self.planned)
        sim.set_agent_max_neighbors(0, len(used))
        for slot, q in enumerate(used, start=1):
            row = neighbours[q]
            sim.set_agent_position(slot, (float(row[0]), float(row[1])))
            sim.set_agent_velocity(slot, (float(row[NEIGHBOUR_VELOCITY]),
                                          float(row[NEIGHBOUR_VELOCITY + 1])))
            sim.set_agent_radius(slot, float(radius + c[0]['agents'][TUNING_DELTA] + row[4]))
        for slot in range(1 + len(used), self.slots):
            self._park(slot)
        sim.set_agent_pref_velocity(0, (float(self.nominal[0]), float(self.nominal[1])))
        sim.do_step()
        new = sim.get_agent_velocity(0)
        step = c[0]['accel_box'] * self.dt                 # the acceleration box of cbf_di
        v_x = self.planned[0] + min(max(new.x - self.planned[0], -step), step)
        v_y = self.planned[1] + min(max(new.y - self.planned[1], -step), step)
        self.planned = (v_x, v_y)
        gain = k_d / k_p
        out[0] = p[0] + gain * v_x
        out[1] = p[1] + gain * v_y
        out[2] = p[2] + gain * self.nominal[2]


def orca_references(filters: Sequence[OrcaFilter], *, x: np.ndarray, v: np.ndarray,
                    goal: np.ndarray, neighbours: np.ndarray, hold: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The next applied references (N, 4) of N agents, one :class:`OrcaFilter` each, and
    where ORCA ran (N,) bool: states ``x`` (N, 12), applied references ``v`` (N, 4), goals
    (N, 4), packed neighbour rows (N, K, 8), and ``hold`` (N,): an agent that must hold
    (stale neighbour data), or whose state or goal is not finite, keeps its v, as every
    filter does. The yaw reference is the goal's."""
    out = np.array(v, dtype=float, copy=True)
    ran = ~np.asarray(hold, dtype=bool) & np.all(np.isfinite(x), axis=1) & np.all(
        np.isfinite(goal), axis=1)
    for i in np.flatnonzero(ran):
        filters[i].reference_into(p=x[i, 0:3], goal=goal[i, 0:3], neighbours=neighbours[i],
                                  out=out[i, 0:3])
        out[i, 3] = goal[i, 3]
    return out, ran

