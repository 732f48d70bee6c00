"""derg_fuzz's random scenarios: walls, obstacles, agents and goals drawn from one seed (goals
free, inside obstacles, beyond the walls, swapped or far), each a scenario file's data."""

from __future__ import annotations

from typing import Any

import numpy as np

from derg_ros.config.files import config_dir
from derg_ros.core.params import DSM_STRATEGIES
from derg_ros.radio.link import POLICIES

CRAZYFLIE = config_dir() / 'crazyflie.yaml'


KAPPA_S = {'trad_lyap': 2.5, 'opt_lyap': 9.45, 'opt_inv': 5.4}
"""The shipped saturation gains (config/scenarios/fig8.yaml)."""


R_A = 0.08
"""Vehicle radius of config/crazyflie.yaml [m] (used for placement only; the verdicts read
the loaded scenario's)."""


GENERATOR = 1
"""Version of :func:`random_scenario`: a run's seed gives the same scenario only within one
version (stamped in ``DIR/params.json``; a resume with another is refused)."""


GOAL_KINDS = ('free', 'obstacle', 'beyond', 'swap', 'reverse', 'far')


def _box_point(rng: np.random.Generator, half: np.ndarray, margin: float) -> np.ndarray:
    return rng.uniform(-half + margin, half - margin)


def random_scenario(rng: np.random.Generator, *, yaw_range: float = np.pi,
                    max_agents: int = 8, max_obstacles: int = 6,
                    duration: float = 8.0, certificate: str = 'sampled') -> dict[str, Any]:
    """An admissible random scenario with adversarial goals, as a YAML mapping, its DSMs
    on ``certificate`` (``erg.certificate``; the draw is the same for both)."""
    shape = str(rng.choice(['cylinder', 'sphere']))
    policy = str(rng.choice(POLICIES))
    dsm = str(rng.choice(DSM_STRATEGIES))
    s_a = float(rng.uniform(0.25, 0.8))
    half = np.array([rng.uniform(3.0, 6.0), rng.uniform(3.0, 6.0), 1.5])
    walls = [{'normal': list(n), 'offset': float(d)} for n, d in (
        ((1.0, 0.0, 0.0), half[0]), ((-1.0, 0.0, 0.0), half[0]),
        ((0.0, 1.0, 0.0), half[1]), ((0.0, -1.0, 0.0), half[1]))]
    if rng.random() < 0.3:                        # a tilted wall cutting a corner
        walls.append({'normal': [0.7071067811865476, 0.7071067811865476, 0.0],
                      'offset': float(0.8 * (half[0] + half[1]) / np.sqrt(2.0))})
    world: dict[str, Any] = {'walls': walls}
    if rng.random() < 0.3:
        world.update(floor=0.0, ceiling=3.0)
    z = (0.6, 2.4)
    obstacles = []
    for _ in range(int(rng.integers(0, max_obstacles + 1))):
        obstacles.append({'center': [*_box_point(rng, half[:2], 1.0).tolist(), 1.5],
                          'radius': float(rng.uniform(0.2, 0.7)),
                          'shape': str(rng.choice(['cylinder', 'sphere']))})
    world['obstacles'] = obstacles
    spacing = 2 * R_A + (3 if policy == 'decentralized' else 2) * s_a + 0.05
    starts: list[np.ndarray] = []
    for _ in range(int(rng.integers(1, max_agents + 1))):
        for _ in range(200):
            p = np.array([*_box_point(rng, half[:2], 1.2), rng.uniform(*z)])
            if (_clear_of_obstacles(p, obstacles, 0.4 + R_A)
                    and _corner_clear(p, walls) and all(
                        _gap(p, q, shape) >= spacing for q in starts)):
                starts.append(p)
                break
    agents = []
    for i, start in enumerate(starts):
        goals, yaw, t = [], 0.0, 0.0
        for _ in range(int(rng.integers(1, 4))):
            t += float(rng.uniform(0.2, 2.5))
            kind = str(rng.choice(GOAL_KINDS))
            if kind == 'obstacle' and obstacles:
                target = np.array(obstacles[int(rng.integers(len(obstacles)))]['center'])
            elif kind == 'beyond':
                target = np.array([*(np.sign(rng.uniform(-1, 1, 2)) * (half[:2] + 1.0)),
                                   rng.uniform(*z)])
            elif kind == 'swap' and len(starts) > 1:
                target = starts[(i + int(rng.integers(1, len(starts)))) % len(starts)]
            elif kind == 'reverse':
                target = start
            elif kind == 'far':
                target = np.array([50.0, -50.0, 1.5])
            else:
                target = np.array([*_box_point(rng, half[:2], 0.5), rng.uniform(*z)])
            yaw += float(rng.uniform(-yaw_range, yaw_range))
            goals.append({'t': round(t, 4), 'position': [float(c) for c in target],
                          'yaw': yaw, 'admissible': False})
        agents.append({'id': i + 1, 'start': [float(c) for c in start], 'goals': goals})
    delay = round(float(rng.uniform(0.0, 0.04)), 3)
    return {
        'name': 'fuzz', 'vehicle_config': str(CRAZYFLIE), 'agent_shape': shape,
        'duration': float(min(duration, (max(g['t'] for a in agents for g in a['goals'])
                                         if agents else 0.0) + 3.0)),
        'erg': {'dsm': dsm, 'kappa_s': dict(KAPPA_S), 'yaw_erg': True, 's_a': s_a,
                'certificate': certificate,
                'walls': {'kappa': 1.5, 'zeta': 1.0, 'delta': 0.01},
                'obstacles': {'kappa': 20.0, 'zeta': 1.0, 'delta': 0.05},
                'agents': {'kappa': 50.0, 'zeta': 1.5, 'delta': 0.1, 'alpha': 0.1}},
        'radio': {'policy': policy, 'rate': 100.0, 'delay': delay,
                  'loss': round(float(rng.uniform(0.0, 0.3)), 3), 'timeout': 0.1,
                  'seed': int(rng.integers(0, 2**31 - 1))},
        'world': world, 'agents': agents}


def _gap(p: np.ndarray, q: np.ndarray, shape: str) -> float:
    d = p - q
    return float(np.linalg.norm(d[:2] if shape == 'cylinder' else d))


def _clear_of_obstacles(p: np.ndarray, obstacles: list[dict], clearance: float) -> bool:
    for o in obstacles:
        d = p - np.array(o['center'])
        if o['shape'] == 'cylinder':
            d = d[:2]
        if np.linalg.norm(d) < o['radius'] + clearance:
            return False
    return True


def _corner_clear(p: np.ndarray, walls: list[dict]) -> bool:
    return all(float(np.dot(w['normal'], p)) <= w['offset'] - 1.2 for w in walls)
