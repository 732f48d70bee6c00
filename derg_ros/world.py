"""The static environment: planar walls (8) and cylindrical or spherical obstacles (9).

Arrays may carry leading world axes, ``(..., W, 3)`` and ``(..., O, 3)``, so that one
:class:`World` describes M independent worlds of a Monte Carlo campaign.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from derg_ros.config import (
    OBSTACLE_SHAPES,
    ConfigError,
    read_choice,
    read_float,
    read_vector,
)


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
    """p - o_j with the z component removed for cylinders, shape (..., O, 3)."""
    diff = p[..., None, :] - world.obstacle_centers
    if world.obstacle_is_cylinder.any():
        diff[..., 2] = np.where(world.obstacle_is_cylinder, 0.0, diff[..., 2])
    return diff


def wall_clearance(p: np.ndarray, world: World, radius: float) -> np.ndarray:
    """d_w - R_a - c_hat^T p [m] for each wall, eq. (8); >= 0 is admissible. (..., W)."""
    return world.wall_offsets - radius - np.einsum('...wk,...k->...w', world.wall_normals, p)


def obstacle_clearance(p: np.ndarray, world: World, radius: float) -> np.ndarray:
    """||p - o||_(xy) - R_o - R_a [m] for each obstacle, eq. (9); >= 0 admissible. (..., O)."""
    d = obstacle_offset(p, world)
    return np.sqrt(np.einsum('...k,...k->...', d, d)) - world.obstacle_radii - radius


def parse_world(data: Any, path: str = 'world') -> World:
    """Validate a ``world`` mapping with optional ``walls`` and ``obstacles`` lists, and an
    optional ``floor`` and ``ceiling`` [m]: the heights of the walls with normals
    (0, 0, -1) and (0, 0, 1), appended after ``walls`` (the floor first). A goal below the
    floor is then clamped, with a warning, like one beyond any wall."""
    if data is None:
        return World.empty()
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
    floor = read_float(data, 'floor', path) if 'floor' in data else None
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

