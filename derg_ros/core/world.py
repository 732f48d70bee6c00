"""The static environment: planar walls (8) and cylindrical or spherical obstacles (9).

Arrays may carry leading world axes, ``(..., W, 3)`` and ``(..., O, 3)``, so that one
:class:`World` describes M independent worlds of a Monte Carlo campaign.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from derg_ros.core.checks import ConfigError, read_choice, read_float, read_vector
from derg_ros.core.compiled import kernel, rows, writable
from derg_ros.core.params import OBSTACLE_SHAPES


@dataclass(frozen=True)
class World:
    """Walls c_hat^T p <= d - R_a and obstacles ||p - o||_(xy) >= R_o + R_a."""

    wall_normals: np.ndarray
    """c_hat_w [unit; world], pointing into the inadmissible side, shape (..., W, 3)."""
    wall_offsets: np.ndarray
    """d_w [m], shape (..., W)."""
    obstacle_centers: np.ndarray
    """o_j [m; world], shape (..., O, 3)."""
    obstacle_radii: np.ndarray
    """R_o [m], shape (..., O)."""
    obstacle_is_cylinder: np.ndarray
    """True for a vertical cylinder (xy distance), False for a sphere, shape (..., O)."""

    @property
    def n_walls(self) -> int:
        """Number of walls W."""
        return self.wall_offsets.shape[-1]

    @property
    def n_obstacles(self) -> int:
        """Number of obstacles O."""
        return self.obstacle_radii.shape[-1]

    @staticmethod
    def empty() -> World:
        """A world with no wall and no obstacle."""
        return World(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0),
                     np.zeros(0, dtype=bool))


def obstacle_offset(p: np.ndarray, world: World) -> np.ndarray:
    """p - o_j with the z component removed for cylinders, shape (..., O, 3) (numpy, for
    the goal's admissible point of section 7.2, computed once per goal)."""
    diff = p[..., None, :] - world.obstacle_centers
    if world.obstacle_is_cylinder.any():
        diff[..., 2] = np.where(world.obstacle_is_cylinder, 0.0, diff[..., 2])
    return diff


WALL_COLUMNS, OBSTACLE_COLUMNS = 4, 5
"""Packed rows the kernels read: a wall (c_hat (3), d [m]); an obstacle (o (3) [m],
R_o [m], 1.0 for a cylinder)."""


def pack_walls(world: World) -> np.ndarray:
    """The walls of ``world`` as :data:`WALL_COLUMNS` rows, (*lead, W, 4)."""
    lead = np.broadcast_shapes(world.wall_normals.shape[:-2], world.wall_offsets.shape[:-1])
    w = world.n_walls
    return np.concatenate([np.broadcast_to(world.wall_normals, lead + (w, 3)),
                           np.broadcast_to(world.wall_offsets, lead + (w,))[..., None]],
                          axis=-1)


def pack_obstacles(world: World) -> np.ndarray:
    """The obstacles of ``world`` as :data:`OBSTACLE_COLUMNS` rows, (*lead, O, 5)."""
    lead = np.broadcast_shapes(world.obstacle_centers.shape[:-2],
                               world.obstacle_radii.shape[:-1],
                               world.obstacle_is_cylinder.shape[:-1])
    o = world.n_obstacles
    return np.concatenate([
        np.broadcast_to(world.obstacle_centers, lead + (o, 3)),
        np.broadcast_to(world.obstacle_radii, lead + (o,))[..., None],
        np.broadcast_to(world.obstacle_is_cylinder, lead + (o,))[..., None]], axis=-1)


class PackedWorld(NamedTuple):
    """A :class:`World` in the rows the compiled code reads."""

    walls: np.ndarray
    """(worlds, W, 4) :data:`WALL_COLUMNS` rows."""
    obstacles: np.ndarray
    """(worlds, O, 5) :data:`OBSTACLE_COLUMNS` rows."""
    index: np.ndarray
    """(worlds,) as laid out over the world's own leading axes."""


def pack_world(world: World | PackedWorld) -> PackedWorld:
    """Pack ``world`` once (a node or a batch whose world does not change passes the
    result to the governor and the clearances instead of the World)."""
    if isinstance(world, PackedWorld):
        return world
    walls, obstacles = pack_walls(world), pack_obstacles(world)
    lead = np.broadcast_shapes(walls.shape[:-2], obstacles.shape[:-2])
    walls = np.broadcast_to(walls, lead + walls.shape[-2:])
    obstacles = np.broadcast_to(obstacles, lead + obstacles.shape[-2:])
    count = math.prod(lead)
    return PackedWorld(np.ascontiguousarray(walls.reshape((count,) + walls.shape[-2:])),
                       np.ascontiguousarray(obstacles.reshape((count,) + obstacles.shape[-2:])),
                       np.arange(count).reshape(lead))


def world_index(packed: PackedWorld, lead: tuple[int, ...]) -> np.ndarray:
    """The packed world of each of the points or agents of leading shape ``lead``, (rows,)."""
    index = packed.index
    if index.shape != lead:
        index = np.ascontiguousarray(np.broadcast_to(index, lead))
    return index.reshape(-1)


@kernel
def wall_clearance_at(p: np.ndarray, wall: np.ndarray, radius: float) -> float:
    """d_w - R_a - c_hat_w^T p [m] of one wall row, eq. (8); >= 0 is admissible."""
    return wall[3] - radius - (wall[0] * p[0] + wall[1] * p[1] + wall[2] * p[2])


@kernel
def unit_offset(p: np.ndarray, centre: np.ndarray, cylinder: bool
                ) -> tuple[float, float, float, float]:
    """(||p - centre||, n_x, n_y, n_z): the distance from ``centre`` (its first three
    entries [m]) to p, in the xy-plane for a vertical cylinder, and the unit vector n from
    ``centre`` to p (zero when they coincide). The distance is that of (9) for an obstacle,
    of (35) and (37) for a neighbour.

    Scalars in and out, so that the compiled loops over obstacles and neighbours keep
    everything in registers (no array crosses the call; numba's reference counting of
    arrays passed to a function that branches costs more than the arithmetic)."""
    d0, d1 = p[0] - centre[0], p[1] - centre[1]
    d2 = 0.0 if cylinder else p[2] - centre[2]
    dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    scale = 1.0 / max(dist, 1e-12)
    return dist, d0 * scale, d1 * scale, d2 * scale


@kernel
def obstacle_clearance_at(p: np.ndarray, obstacle: np.ndarray, radius: float) -> float:
    """||p - o||_(xy) - R_o - R_a [m] of one obstacle row, eq. (9); >= 0 is admissible."""
    return unit_offset(p, obstacle, obstacle[4] > 0.5)[0] - obstacle[3] - radius


@kernel
def _clearance_rows(p: np.ndarray, index: np.ndarray, walls: np.ndarray,
                    obstacles: np.ndarray, radius: float, wall_out: np.ndarray,
                    obstacle_out: np.ndarray) -> None:
    for i in range(p.shape[0]):
        w = index[i]
        for j in range(walls.shape[1]):
            wall_out[i, j] = wall_clearance_at(p[i], walls[w, j], radius)
        for j in range(obstacles.shape[1]):
            obstacle_out[i, j] = obstacle_clearance_at(p[i], obstacles[w, j], radius)


def clearances(p: np.ndarray, world: World | PackedWorld, radius: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """(:func:`wall_clearance`, :func:`obstacle_clearance`) in one compiled pass."""
    packed = pack_world(world)
    lead = np.shape(p)[:-1]
    flat = rows(p, lead, 3)
    w, o = packed.walls.shape[1], packed.obstacles.shape[1]
    wall_out, obstacle_out = np.empty((flat.shape[0], w)), np.empty((flat.shape[0], o))
    _clearance_rows(flat, writable(world_index(packed, lead)), writable(packed.walls),
                    writable(packed.obstacles), float(radius), wall_out, obstacle_out)
    return wall_out.reshape(lead + (w,)), obstacle_out.reshape(lead + (o,))


def wall_clearance(p: np.ndarray, world: World | PackedWorld, radius: float) -> np.ndarray:
    """d_w - R_a - c_hat^T p [m] for each wall, eq. (8); >= 0 is admissible. (..., W)."""
    return clearances(p, world, radius)[0]


def obstacle_clearance(p: np.ndarray, world: World | PackedWorld, radius: float
                       ) -> np.ndarray:
    """||p - o||_(xy) - R_o - R_a [m] for each obstacle, eq. (9); >= 0 admissible. (..., O)."""
    return clearances(p, world, radius)[1]


def norm(x: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis (cheaper than np.linalg.norm for small arrays)."""
    return np.sqrt(np.einsum('...k,...k->...', x, x))


def agent_distance(gap: np.ndarray, *, cylinder: bool) -> np.ndarray:
    """The agents' own metric over the last axis: ||gap||_(xy) for vertical cylinders,
    ||gap|| for spheres (the distance of (35) and (37)). The radio ranges in it too: a
    cylinder agent must hear every agent whose column it could meet, whatever the heights."""
    if cylinder:
        gap = gap[..., :2]
    return norm(gap)


@kernel
def smallest_pair_distance(p: np.ndarray, cylinder: bool) -> float:
    """Smallest distance between two of the agents of one world, rows (N, >= 3) whose first
    three entries are positions [m] (states (N, 12) too), in the agents' metric; +inf when
    N < 2, NaN where a position is NaN (as numpy's min)."""
    best, undefined = np.inf, False
    for i in range(p.shape[0]):
        for j in range(i + 1, p.shape[0]):
            dx, dy = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1]
            squared = dx * dx + dy * dy
            if not cylinder:
                dz = p[i, 2] - p[j, 2]
                squared = squared + dz * dz
            if squared != squared:
                undefined = True              # a NaN position: NaN, as numpy's min
            elif squared < best:
                best = squared
    return np.nan if undefined else np.sqrt(best)


PAIR, OBSTACLE, WALL = 0, 1, 2
"""Entries of :func:`clearance_minima_into`'s row."""


@kernel
def clearance_minima_into(p: np.ndarray, walls: np.ndarray, obstacles: np.ndarray,
                          radius: float, cylinder: bool, out: np.ndarray) -> None:
    """One instant of one world, into ``out`` (3,) [m]: the smallest pair distance of its
    agents (rows (N, >= 3) whose first three entries are positions [m]; in the agents'
    metric), their smallest obstacle clearance (9) and wall clearance (8) over the packed
    ``walls`` (W, 4) and ``obstacles`` (O, 5); +inf where there is none, NaN where a
    position is NaN. What the simulator's running statistics and sim_world's flight
    minima both lower (``closed_loop_step``, ``/sim_world/clearance``)."""
    out[PAIR] = smallest_pair_distance(p, cylinder)
    nearest_obstacle, nearest_wall, undefined = np.inf, np.inf, False
    for i in range(p.shape[0]):
        for j in range(obstacles.shape[0]):
            c = obstacle_clearance_at(p[i], obstacles[j], radius)
            undefined = undefined or c != c
            nearest_obstacle = min(nearest_obstacle, c)
        for j in range(walls.shape[0]):
            c = wall_clearance_at(p[i], walls[j], radius)
            undefined = undefined or c != c
            nearest_wall = min(nearest_wall, c)
    out[OBSTACLE] = np.nan if undefined and obstacles.shape[0] else nearest_obstacle
    out[WALL] = np.nan if undefined and walls.shape[0] else nearest_wall


GROUND = 0.0
"""[m] The height of the ground: the floor of a scenario that declares none."""
NO_FLOOR = (None, 'none')
"""``world.floor`` values that say a scenario has no floor at all."""


def parse_world(data: Any, path: str = 'world') -> World:
    """Validate a ``world`` mapping with optional ``walls`` and ``obstacles`` lists, and an
    optional ``floor`` and ``ceiling`` [m]: the heights of the walls with normals
    (0, 0, -1) and (0, 0, 1), appended after ``walls`` (the floor first). A goal below the
    floor is then clamped, with a warning, like one beyond any wall.

    The ground is the default floor: a world that gives no ``floor`` and no wall facing
    down gets one at :data:`GROUND`; ``floor: none`` says it has none (the paper's
    figures, flown without a floor constraint)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping')
    walls = data.get('walls', []) or []
    obstacles = data.get('obstacles', []) or []
    if not isinstance(walls, list):
        raise ConfigError(f'{path}.walls: expected a list')
    if not isinstance(obstacles, list):
        raise ConfigError(f'{path}.obstacles: expected a list')
    normals, offsets = [], []
    for i, wall in enumerate(walls):
        wp = f'{path}.walls[{i}]'
        normal = read_vector(wall, 'normal', wp)
        norm = float(np.linalg.norm(normal))
        if norm < 1e-9:
            raise ConfigError(f'{wp}.normal: must be non-zero')
        normals.append(normal / norm)
        offsets.append(read_float(wall, 'offset', wp))
    facing_down = any(n[2] < -0.5 for n in normals)
    floor_node = data.get('floor', None if facing_down else GROUND)
    floor = None if floor_node in NO_FLOOR else read_float({'floor': floor_node}, 'floor', path)
    ceiling = read_float(data, 'ceiling', path) if 'ceiling' in data else None
    if floor is not None and ceiling is not None and not ceiling > floor:
        raise ConfigError(f'{path}.ceiling: must be above the floor ({floor}), got {ceiling}')
    if floor is not None:                     # -z <= -floor
        normals.append(np.array([0.0, 0.0, -1.0]))
        offsets.append(-floor)
    if ceiling is not None:                   # z <= ceiling
        normals.append(np.array([0.0, 0.0, 1.0]))
        offsets.append(ceiling)
    centers, radii, cyl = [], [], []
    for i, obs in enumerate(obstacles):
        op = f'{path}.obstacles[{i}]'
        centers.append(read_vector(obs, 'center', op))
        radii.append(read_float(obs, 'radius', op, gt=0.0))
        cyl.append(read_choice(obs, 'shape', OBSTACLE_SHAPES, op, default='sphere') == 'cylinder')
    return World(np.array(normals).reshape(-1, 3), np.array(offsets, dtype=float),
                 np.array(centers).reshape(-1, 3), np.array(radii, dtype=float),
                 np.array(cyl, dtype=bool))

