"""Table 2 Monte Carlo campaign: D-ERG against the Navigation-Field-only baseline (8.5).

``derg_campaign --sims 500 --out DIR [--jobs N] [--horizon S] [--cells ...]``

A 16 m cube centred on the origin holds N_o spherical obstacles (R_o = 0.8 m) and N_a
spherical agents doing 3-D point-to-point transitions, placed at random (seeded) so that no
influence margin overlaps at the start or at the goal. Settings:

- 1a / 1b: the NF of section 7.2 with a constant Delta of 2.8 / 3.2;
- 2a / 2b: the D-ERG (Opt Inv, kappa_s = 6, hover Delta 2.9) with alpha_{o,a} = 0 / 0.05.

Counts per cell: I (runs with an instability), C (with a collision) and D (with a deadlock).
Finished simulations are appended to ``DIR/runs/*.jsonl`` as they complete, so a killed
campaign resumes where it stopped.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from derg_ros.config import (
    ConfigError,
    ConstraintTuning,
    ErgParams,
    load_vehicle_config,
    parse_tuning,
)
from derg_ros.governor import Governor, admissible_reference, designed_governor
from derg_ros.model import ATT, VEL, hover_state
from derg_ros.navigation import NeighbourSet, navigation_terms, norm
from derg_ros.radio import RadioParams, default_radius
from derg_ros.rotation import tilt_angle
from derg_ros.simulator import BatchStats, simulate_batch
from derg_ros.verdicts import (
    AT_REST_SPEED,
    CRASH_TILT,
    CRITERIA,
    DEADLOCK_ERROR,
    INSTABILITY_RULE,
    collided,
    deadlocked,
    unstable_along,
)
from derg_ros.world import World

CELLS = ((0, 1), (5, 5), (13, 13), (21, 21), (28, 28), (32, 32), (34, 34))
SETTINGS = ('1a', '1b', '2a', '2b')
SETTING_LABELS = {'1a': 'NF: Delta = 2.8', '1b': 'NF: Delta = 3.2',
                  '2a': 'D-ERG: alpha = 0', '2b': 'D-ERG: alpha = 0.05'}
PAPER_TABLE2 = {
    '1a': {'I': [0, 0, 0, 2, 2, 2, 1], 'C': [0, 1, 7, 33, 63, 89, 89], 'D': [0, 0, 0, 0, 1, 0, 0]},
    '1b': {'I': [0, 0, 3, 7, 29, 44, 47], 'C': [0, 2, 23, 60, 137, 162, 176],
           'D': [0, 0, 0, 0, 1, 0, 0]},
    '2a': {'I': [0] * 7, 'C': [0] * 7, 'D': [0, 0, 0, 0, 1, 0, 0]},
    '2b': {'I': [0] * 7, 'C': [0] * 7, 'D': [0, 0, 0, 0, 0, 2, 1]},
}
HALF_SIDE = 8.0
"""Half the side of the cube [m]."""
SPACINGS = {
    'margins': 'agents at least 2 R_a + 2 S_a + zeta_a apart (C_ik >= zeta_a: no repulsion '
               'active at the start or the goal)',
    'spheres': "agents at least 2 (R_a + S_a + zeta_a) apart (each agent's ball of radius "
               "R_a + S_a + zeta_a disjoint from every other's)"}
"""Readings of section 8.5's "none of the influence margins are overlapping" for the
agent-agent spacing at the start and the goal (``--spacing``). The obstacle spacings are
the same in both."""
ROOT = Path(__file__).resolve().parent.parent
AGENTS_PER_BATCH = 400
"""Small cells batch at least this many agents (M x N) per step: numpy's per-call overhead
is then spread over enough work (see benchmarks/bench_campaign.py)."""


class PlacementError(RuntimeError):
    """The random placement cannot satisfy the spacing rules (too dense)."""


@dataclass(frozen=True)
class CampaignParams:
    """Section 8.5's parameters and our horizon."""

    obstacle_radius: float = 0.8
    obstacles: ConstraintTuning = ConstraintTuning(20.0, 1.0, 0.01, 0.0)
    """kappa_o, zeta_o of 8.5; the static margin delta_o (the paper gives none for Table 2)
    is that of the walls in Fig. 10 (``--delta-o``)."""
    agents: ConstraintTuning = ConstraintTuning(20.0, 1.0, 0.01, 0.0)
    walls: ConstraintTuning = ConstraintTuning(1.5, 1.0, 0.01, 0.0)
    s_a: float = 1.2
    kappa_s: float = 6.0
    horizon: float = 30.0
    """Simulated time [s]: the longest start-goal distance (about 20 m) at the hover
    reference speed of 2.9 m/s takes 7 s; 30 s leaves room for detours."""
    delay: float = 0.0
    """Radio delay [s] of the shared p^v (100 Hz delivery either way)."""
    retire: bool = True
    """Worlds whose agents have all arrived leave their batch early (same verdicts)."""
    attempts: int = 4000
    """Rejection-sampling draws per placed point before the placement restarts."""
    restarts: int = 200
    """Placement restarts before "too dense". The spheres spacing needs more than 20 at
    (32, 32) and (34, 34). A restart continues the same seeded stream, so a layout that
    placed within fewer restarts is unchanged."""
    spacing: str = 'margins'
    """Agent-agent spacing rule at the start and the goal, a key of :data:`SPACINGS`."""


def _cube() -> World:
    normals = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0],
                        [0, 0, -1.0]])
    return World(normals, np.full(6, HALF_SIDE), np.zeros((0, 3)), np.zeros(0),
                 np.zeros(0, dtype=bool))


def place_cell(rng: np.random.Generator, n_obstacles: int, n_agents: int,
               params: CampaignParams, radius: float) -> tuple[np.ndarray, np.ndarray,
                                                               np.ndarray]:
    """Random obstacles, starts and goals with no influence margins overlapping.

    Spacing rules (all steady-state, so the swarm's start and goal are admissible):
    agent-agent ||p_i - p_k|| >= 2 R_a + 2 S_a + zeta_a (C_ik >= zeta_a; with
    ``params.spacing == 'spheres'``, 2 (R_a + S_a + zeta_a)), agent-obstacle
    ||p - o|| >= R_o + R_a + zeta_o, obstacle-obstacle ||o_1 - o_2|| >= 2 (R_o + R_a +
    zeta_o), and every start and goal at least zeta_w inside the walls. Raises
    :class:`PlacementError` after a bounded number of draws.
    """
    if params.spacing not in SPACINGS:
        raise ValueError(f'spacing {params.spacing!r}: expected one of {", ".join(SPACINGS)}')
    agent_gap = 2 * radius + 2 * params.s_a + params.agents.zeta * (
        2 if params.spacing == 'spheres' else 1)
    obstacle_reach = params.obstacle_radius + radius + params.obstacles.zeta
    agent_box = HALF_SIDE - radius - params.walls.zeta
    obstacle_box = HALF_SIDE - obstacle_reach

    def draw(count, box, existing, gap, others, other_gap):
        points = []
        for _ in range(count):
            for _ in range(params.attempts):
                q = rng.uniform(-box, box, size=3)
                if points and np.min(np.linalg.norm(np.array(points) - q, axis=1)) < gap:
                    continue
                if len(others) and np.min(np.linalg.norm(others - q, axis=1)) < other_gap:
                    continue
                points.append(q)
                break
            else:
                return None
        return np.array(points).reshape(-1, 3)

    for _ in range(params.restarts):
        obstacles = draw(n_obstacles, obstacle_box, None, 2 * obstacle_reach, np.zeros((0, 3)),
                         0.0)
        if obstacles is None:
            continue
        starts = draw(n_agents, agent_box, None, agent_gap, obstacles, obstacle_reach)
        goals = None if starts is None else draw(n_agents, agent_box, None, agent_gap,
                                                 obstacles, obstacle_reach)
        if goals is not None:
            return obstacles, starts, goals
    raise PlacementError(
        f'cannot place {n_obstacles} obstacles and {n_agents} agents in the '
        f'{2 * HALF_SIDE:g} m cube without overlapping influence margins '
        f'({params.restarts} restarts of {params.attempts} draws per point): too dense')


def setting_governor(setting: str, vehicle, gains, params: CampaignParams) -> Governor:
    """The governor of one Table 2 setting."""
    alpha = 0.05 if setting == '2b' else 0.0
    erg = ErgParams(
        dsm='opt_inv', kappa_s=params.kappa_s, walls=params.walls,
        obstacles=replace(params.obstacles, alpha=alpha),
        agents=replace(params.agents, alpha=alpha), s_a=params.s_a,
        constant_delta={'1a': 2.8, '1b': 3.2}.get(setting))
    return designed_governor(vehicle, gains, erg, agent_constraints=True,
                             agents_are_cylinders=False)


_GOVERNORS: dict[tuple[str, CampaignParams], Governor] = {}


def cached_governor(setting: str, params: CampaignParams) -> Governor:
    """:func:`setting_governor` for the Crazyflie, designed once per process (the offline
    design of Algorithm 1 lines 1-4 takes about a second; a campaign needs it 4 times)."""
    key = (setting, params)
    if key not in _GOVERNORS:
        vehicle, gains = load_vehicle_config(ROOT / 'config' / 'crazyflie.yaml')
        _GOVERNORS[key] = setting_governor(setting, vehicle, gains, params)
    return _GOVERNORS[key]


def prepare_chunk(setting: str, cell: tuple[int, int], seeds: list[int],
                  params: CampaignParams) -> dict:
    """Governor, per-world layouts and initial conditions of one batch of worlds."""
    gov = cached_governor(setting, params)
    n_o, n_a = cell
    layouts = []
    for s in seeds:
        try:
            layouts.append(place_cell(np.random.default_rng([n_o, n_a, s]), n_o, n_a, params,
                                      gov.vehicle.radius))
        except PlacementError as exc:
            raise PlacementError(f'run {s} of cell ({n_o}, {n_a}), spacing '
                                 f'{params.spacing!r}: {exc}') from None
    m = len(seeds)
    cube = _cube()
    world = World(cube.wall_normals, cube.wall_offsets,
                  np.stack([lay[0] for lay in layouts])[:, None],
                  np.full((m, 1, n_o), params.obstacle_radius),
                  np.zeros((m, 1, n_o), dtype=bool))
    starts = np.stack([lay[1] for lay in layouts])
    goals = np.stack([lay[2] for lay in layouts])
    v0 = np.concatenate([starts, np.zeros((m, n_a, 1))], axis=-1)
    r = np.concatenate([goals, np.zeros((m, n_a, 1))], axis=-1)
    return {'gov': gov, 'world': world, 'x0': hover_state(starts), 'v0': v0, 'r': r}


def simulate_chunk(chunk: dict, horizon: float, delay: float = 0.0, retire: bool = True):
    """Closed loop of one prepared batch (BatchStats); p^v shared at 100 Hz, delayed.

    With ``retire``, worlds whose agents have all arrived leave the batch early
    (``simulate_batch(retire_arrived=True)``): the I / C / D verdicts are those of the full
    horizon, and the campaign does not pay for worlds that sit at their goals."""
    return closed_loop(chunk, horizon, delay, retire=retire)[0]


def closed_loop(chunk: dict, horizon: float, delay: float, *, retire: bool = False,
                record: bool = False) -> tuple[BatchStats, dict | None]:
    """:func:`~derg_ros.simulator.simulate_batch` of a prepared batch: from hover at the
    starts, the goals from t > 0, p^v shared at 100 Hz with ``delay``."""
    v0, r, gov = chunk['v0'], chunk['r'], chunk['gov']
    return simulate_batch(chunk['x0'], v0, lambda t: r if t > 0 else v0,
                          np.array([gov.erg.dt]), chunk['world'], gov, horizon,
                          radio=RadioParams(policy='distributed', delay=delay),
                          retire_arrived=retire, record=record)


def run_chunk(setting: str, cell: tuple[int, int], seeds: list[int],
              params: CampaignParams) -> list[dict]:
    """Simulate the worlds of ``seeds`` for one setting and cell in one batch."""
    chunk = prepare_chunk(setting, cell, seeds, params)
    stats = simulate_chunk(chunk, params.horizon, params.delay, params.retire)
    return run_verdicts(stats, seeds, chunk['gov'].vehicle.radius)


def deadlocked_agents(stats: BatchStats) -> np.ndarray:
    """(M, N): the deadlocked agents of each world at the horizon (:func:`deadlocked`)."""
    return deadlocked(stats.final_error, stats.unstable)


def run_verdicts(stats: BatchStats, seeds: list[int], radius: float) -> list[dict]:
    """One row per world of a BatchStats: the I / C / D verdicts of :data:`CRITERIA` and
    the figures behind them. ``max_stuck_speed`` is the fastest deadlocked agent's speed at
    the horizon (0 without a deadlock): below :data:`AT_REST_SPEED` the deadlock is static."""
    unstable = stats.unstable.any(axis=-1)
    collision = collided(stats.min_pair_distance, stats.min_obstacle_clearance, radius)
    stuck_agents = deadlocked_agents(stats)
    stuck = stuck_agents.any(axis=-1)
    return [{'seed': int(s), 'I': bool(unstable[j]), 'C': bool(collision[j]),
             'D': bool(stuck[j]), 'min_pair_distance': float(stats.min_pair_distance[j]),
             'min_obstacle_clearance': float(stats.min_obstacle_clearance[j]),
             'max_final_error': float(stats.final_error[j].max()),
             'max_stuck_speed': float(np.max(stats.final_speed[j][stuck_agents[j]],
                                             initial=0.0))}
            for j, s in enumerate(seeds)]


def explain_run(setting: str, cell: tuple[int, int], seed: int,
                params: CampaignParams) -> dict:
    """Replay one campaign run with every step recorded and say why each stuck agent is
    stuck: its error, speed and motion over the last second, the NF terms (26)-(36) at its
    final p^v (neighbours' final p^v, fresh), the DSM Delta of its last step, whether it
    holds p^v for stale neighbour data (:mod:`derg_ros.radio`), and the
    agents and obstacles whose influence margins it is in; and when and how each unstable
    agent became unstable.

    A static deadlock shows as a speed and a last-second motion of ~0 with a Delta > 0: the
    attraction (26) and the repulsions (29)-(35) cancel (up to the stale-data margins the
    agent saw, which this fresh view leaves out), an equilibrium of the NF.
    """
    result = explain_chunk(prepare_chunk(setting, cell, [seed], params), params)
    return {'setting': setting, 'cell': list(cell), 'seed': seed, **result}


def explain_chunk(chunk: dict, params: CampaignParams) -> dict:
    """:func:`explain_run` of a prepared batch of one world (any layout)."""
    gov, world = chunk['gov'], chunk['world']
    stats, rec = closed_loop(chunk, params.horizon, params.delay, record=True)
    radius, erg = gov.vehicle.radius, gov.erg
    row = run_verdicts(stats, [0], radius)[0]
    del row['seed']
    p_v = rec['v'][-1, 0, :, :3]
    second = max(0, rec['v'].shape[0] - 1 - int(round(1.0 / erg.dt)))
    goal = admissible_reference(chunk['r'], world, gov)[0, :, :3]
    error, speed = stats.final_error[0], stats.final_speed[0]
    one = World(world.wall_normals, world.wall_offsets, world.obstacle_centers[0, 0],
                world.obstacle_radii[0, 0], world.obstacle_is_cylinder[0, 0])
    reach = default_radius(erg.agents.zeta, radius, erg.s_a)
    stuck = []
    for i in np.flatnonzero(deadlocked_agents(stats)[0]):
        others = np.delete(np.arange(len(p_v)), i)
        in_range = norm(p_v[others] - p_v[i]) <= reach
        terms = navigation_terms(p_v[i], goal[i], one, NeighbourSet(p_v[others], in_range),
                                 radius=radius, eta=erg.eta, walls=erg.walls,
                                 obstacles=erg.obstacles, agents=erg.agents, s_a=erg.s_a,
                                 cylinder=False)
        total = terms.total
        near_a = np.flatnonzero(terms.agent_clearance <= erg.agents.zeta)
        near_o = np.flatnonzero(terms.obstacle_clearance <= erg.obstacles.zeta)
        stuck.append({
            'agent': int(i), 'error': float(error[i]),
            'speed': float(speed[i]),
            'moved_last_second': float(norm(p_v[i] - rec['v'][second, 0, i, :3])),
            'delta': float(rec['delta'][-1, 0, i]),
            'held': bool(rec['held'][-1, 0, i]),
            'rho': {'attraction': terms.attraction.tolist(), 'walls': terms.walls.tolist(),
                    'obstacles': terms.obstacles.tolist(), 'agents': terms.agents.tolist(),
                    'total': total.tolist(), 'total_norm': float(norm(total))},
            'near_agents': [{'agent': int(others[k]), 'C_ik': float(terms.agent_clearance[k]),
                             'at_goal': bool(error[others[k]] <= DEADLOCK_ERROR)}
                            for k in near_a],
            'near_obstacles': [{'obstacle': int(k), 'C_j': float(terms.obstacle_clearance[k])}
                               for k in near_o]})
    return {'horizon': params.horizon, 'delay': params.delay, 'verdicts': row,
            'stuck': stuck, 'unstable': _unstable_agents(rec, stats.unstable[0], gov)}


def _unstable_agents(rec: dict, unstable: np.ndarray, gov: Governor) -> list[dict]:
    """When and how each unstable agent of a recorded world became unstable: the time the
    instability criterion (:func:`~derg_ros.simulator.unstable_now`) first held, the largest
    tilt and speed, whether it flipped (past :data:`CRASH_TILT`), and the share of steps
    with a commanded motor voltage outside its range in the second before."""
    x, u, dt = rec['x'][:, 0], rec['u'][:, 0], gov.erg.dt
    vehicle = gov.vehicle
    # x[k] is the state after step k - 1: the simulator's running rule on x[1:]
    fallen = unstable_along(dt * np.arange(1, len(x)), x[1:])
    out = []
    for i in np.flatnonzero(unstable):
        tilt, speed = tilt_angle(x[:, i, ATT]), norm(x[:, i, VEL])
        first = 1 + int(np.argmax(fallen[:, i])) if fallen[:, i].any() else len(x) - 1
        before = u[max(0, first - int(round(1.0 / dt))):first + 1, i]
        saturated = ((before < vehicle.motor_voltage_min)
                     | (before > vehicle.motor_voltage_max)).any(axis=-1)
        out.append({'agent': int(i), 'time': float(first * dt),
                    'max_tilt_deg': float(np.rad2deg(np.nanmax(tilt))),
                    'max_speed': float(np.nanmax(speed)),
                    'flipped': bool(np.nanmax(tilt) > CRASH_TILT),
                    'saturated_share_before': float(saturated.mean())})
    return out


def format_explanation(result: dict) -> str:
    """A few lines per stuck agent of :func:`explain_run`'s result."""
    row = result['verdicts']
    lines = [f"{result['setting']} {result['cell'][0]},{result['cell'][1]} seed "
             f"{result['seed']}: I={row['I']} C={row['C']} D={row['D']}, min pair "
             f"{row['min_pair_distance']:.3f} m, min obstacle clearance "
             f"{row['min_obstacle_clearance']:.4f} m"]
    for a in result['stuck']:
        near = ', '.join(f"agent {n['agent']} (C_ik {n['C_ik']:.2f} m"
                         f"{', at its goal' if n['at_goal'] else ''})"
                         for n in a['near_agents'])
        near_o = ', '.join(f"obstacle {n['obstacle']} (C {n['C_j']:.2f} m)"
                           for n in a['near_obstacles'])
        lines.append(
            f"  agent {a['agent']}: {a['error']:.3f} m from its goal, speed "
            f"{a['speed']:.2g} m/s, p^v moved {a['moved_last_second']:.2g} m in the last "
            f"second, Delta {a['delta']:.3f}, |rho| {a['rho']['total_norm']:.3f} "
            f"(attraction 1)"
            f"{'; holding p^v (stale neighbour data)' if a['held'] else ''}")
        lines.append(f"    in the influence of: {near or 'no agent'}; {near_o or 'no obstacle'}")
    if not result['stuck']:
        lines.append('  no agent is stuck')
    for a in result['unstable']:
        lines.append(
            f"  agent {a['agent']} unstable from t = {a['time']:.2f} s: tilt up to "
            f"{a['max_tilt_deg']:.0f} deg, speed up to {a['max_speed']:.1f} m/s"
            f"{', flipped' if a['flipped'] else ''}; a motor command out of range in "
            f"{100 * a['saturated_share_before']:.0f}% of the steps of the second before")
    return '\n'.join(lines)


def _runs_file(out: Path, setting: str, cell: tuple[int, int]) -> Path:
    return out / 'runs' / f'{setting}_{cell[0]}_{cell[1]}.jsonl'


def load_finished(path: Path) -> dict[int, dict]:
    """Finished runs of one setting and cell, by seed. A torn last line (a writer killed
    mid-line) is cut off, so that rows appended later start on a line of their own."""
    done = {}
    if path.exists():
        text = path.read_text()
        if text and not text.endswith('\n'):
            text = text[:text.rfind('\n') + 1]
            path.write_text(text)
        for line in text.splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            done[row['seed']] = row
    return done


def tabulate(out: Path, sims: int, cells: tuple[tuple[int, int], ...],
             settings: tuple[str, ...] = SETTINGS) -> dict:
    """table2.json content from the finished runs."""
    table = {}
    for setting in settings:
        table[setting] = {}
        for cell in cells:
            rows = [r for s, r in load_finished(_runs_file(out, setting, cell)).items()
                    if s < sims]
            # rows written before max_stuck_speed was recorded say nothing about rest
            known = [r for r in rows if r['D'] and 'max_stuck_speed' in r]
            table[setting][f'{cell[0]},{cell[1]}'] = {
                'N_o': cell[0], 'N_a': cell[1], 'runs': len(rows),
                'I': sum(r['I'] for r in rows), 'C': sum(r['C'] for r in rows),
                'D': sum(r['D'] for r in rows), 'D_speed_known': len(known),
                'D_at_rest': sum(r['max_stuck_speed'] < AT_REST_SPEED for r in known)}
    return table


def deadlock_summary(table: dict) -> str:
    """How many deadlocks are static (stuck agents at rest at the horizon), per setting, over
    the deadlocked runs whose stuck agents' speeds were recorded."""
    parts = []
    for setting, cells in table.items():
        known = sum(e['D_speed_known'] for e in cells.values())
        rest = sum(e['D_at_rest'] for e in cells.values())
        parts.append(f'{setting} {rest} of {known}')
    return (f'deadlocks at rest (stuck agents slower than {AT_REST_SPEED:g} m/s at the '
            f'horizon), of the deadlocked runs with recorded speeds: {", ".join(parts)}')


def format_table(table: dict, cells: tuple[tuple[int, int], ...]) -> str:
    """The table laid out like the paper's, ours / paper's in each entry. The runs behind
    each count are one row when every setting has the same, else one row per setting."""
    head = '                           ' + ''.join(f'{f"{o},{a}":>11}' for o, a in cells)
    runs = {setting: [t[f'{o},{a}']['runs'] for o, a in cells] for setting, t in table.items()}
    lines = ['N_o,N_a' + head[7:]]
    if len({tuple(r) for r in runs.values()}) == 1:
        lines.append('runs                       ' + ''.join(
            f'{n:>11}' for n in next(iter(runs.values()))))
    else:
        lines += [f'{f"runs {setting}":<27}' + ''.join(f'{n:>11}' for n in counts)
                  for setting, counts in runs.items()]
    for setting in table:
        for key in ('I', 'C', 'D'):
            cols = []
            for o, a in cells:
                ours = table[setting][f'{o},{a}'][key]
                j = CELLS.index((o, a)) if (o, a) in CELLS else None
                paper = '-' if j is None else PAPER_TABLE2[setting][key][j]
                cols.append(f'{f"{ours}/{paper}":>11}')
            label = f'{setting}) {SETTING_LABELS[setting]}' if key == 'I' else ''
            lines.append(f'{label:<22} #{key}  ' + ''.join(cols))
    return '\n'.join(lines) + '\n(each entry: ours/paper; paper with 500 runs a cell)'


def report(out: Path, sims: int, cells: tuple[tuple[int, int], ...],
           settings: tuple[str, ...] = SETTINGS) -> dict:
    """table2.json of the runs finished so far in ``out``, simulating nothing (where a
    running or killed campaign stands); ``complete`` says whether every run is there."""
    stamp = out / 'params.json'
    if not stamp.exists():
        raise ValueError(f'{out} holds no campaign (no params.json)')
    return _write_table2(out, sims, cells, settings, {
        **json.loads(stamp.read_text()), 'wall_time_s': None, 'jobs': None})


def _write_table2(out: Path, sims: int, cells: tuple[tuple[int, int], ...],
                  settings: tuple[str, ...], run: dict) -> dict:
    """Tabulate the finished runs, write ``out/table2.json`` with ``run`` (the
    :func:`_stamp`, wall time, jobs) and return it."""
    table = tabulate(out, sims, cells, settings)
    finished = sum(e['runs'] for t in table.values() for e in t.values())
    result = {'sims': sims, **run, 'table': table, 'finished_runs': finished,
              'complete': finished == sims * len(cells) * len(settings),
              'criteria': CRITERIA, 'paper': PAPER_TABLE2}
    (out / 'table2.json').write_text(json.dumps(result, indent=2))
    return result


def run_campaign(out: Path, sims: int, jobs: int, cells: tuple[tuple[int, int], ...],
                 params: CampaignParams, chunk: int = 25, progress: bool = True,
                 settings: tuple[str, ...] = SETTINGS,
                 seeds: tuple[int, ...] | None = None) -> dict:
    """Run (or resume) the campaign and write table2.json; ``seeds`` restricts it to
    those runs of each setting and cell (for example to replay some with another
    horizon)."""
    from tqdm import tqdm

    (out / 'runs').mkdir(parents=True, exist_ok=True)
    stamp = out / 'params.json'
    wanted = _stamp(params)
    if stamp.exists() and json.loads(stamp.read_text()) != wanted:
        raise ValueError(f'{out} holds runs made with {stamp.read_text()}, not {wanted}; '
                         'use another --out to change the horizon, the delay, the spacing '
                         'or delta_o (runs of an older instability rule must be simulated '
                         'again)')
    stamp.write_text(json.dumps(wanted))
    todo = []
    for setting in settings:
        for cell in cells:
            done = load_finished(_runs_file(out, setting, cell))
            missing = [s for s in (range(sims) if seeds is None else seeds)
                       if s not in done]
            size = max(chunk, AGENTS_PER_BATCH // cell[1])   # small cells: more worlds
            for i in range(0, len(missing), size):
                todo.append((setting, cell, missing[i:i + size]))
    # biggest cells first, so the pool ends with small chunks
    todo.sort(key=lambda job: -job[1][1] * len(job[2]))
    total = sum(len(job[2]) for job in todo)
    start = time.perf_counter()
    bar = tqdm(total=total, unit='run', disable=not progress, desc='campaign')
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(run_chunk, *job, params): job for job in todo}
        for fut in as_completed(futures):
            setting, cell, seeds = futures[fut]
            rows = fut.result()
            with _runs_file(out, setting, cell).open('a') as fh:
                for row in rows:
                    fh.write(json.dumps(row) + '\n')
                fh.flush()
                os.fsync(fh.fileno())
            bar.update(len(seeds))
    bar.close()
    return _write_table2(out, sims, cells, settings, {
        **wanted, 'wall_time_s': time.perf_counter() - start, 'jobs': jobs})


def _stamp(params: CampaignParams) -> dict:
    """``DIR/params.json``: what makes two runs of the same seed comparable."""
    return {'horizon': params.horizon, 'delay': params.delay,
            'instability': INSTABILITY_RULE, 'spacing': params.spacing,
            'delta_o': params.obstacles.delta}


def _with_stamp(params: CampaignParams, stamp: dict) -> CampaignParams:
    """``params`` with the choices of a campaign's :func:`_stamp` (to replay its runs)."""
    return replace(params, horizon=stamp['horizon'], delay=stamp['delay'],
                   spacing=stamp['spacing'],
                   obstacles=replace(params.obstacles, delta=stamp['delta_o']))


def _parse_cells(text: str) -> tuple[tuple[int, int], ...]:
    if text == 'all':
        return CELLS
    cells = []
    for part in text.split(';'):
        try:
            o, a = (int(v) for v in part.split(','))
        except ValueError:
            raise argparse.ArgumentTypeError(f'cell {part!r}: expected N_o,N_a') from None
        if o < 0 or a < 1:
            raise argparse.ArgumentTypeError(f'cell {part!r}: need N_o >= 0 and N_a >= 1')
        cells.append((o, a))
    return tuple(cells)


def _parse_seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(sorted({int(v) for v in text.split(',')}))
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r}: expected seeds like 2,5,12') from None
    if not seeds or seeds[0] < 0:
        raise argparse.ArgumentTypeError(f'{text!r}: seeds must be >= 0')
    return seeds


def _explain(parser: argparse.ArgumentParser, text: str, out: Path,
             params: CampaignParams) -> int:
    try:
        setting, cell_text, seed_text = text.split(':')
        (cell,), seed = _parse_cells(cell_text), int(seed_text)
    except (ValueError, argparse.ArgumentTypeError):
        parser.error(f'--explain: expected SETTING:N_o,N_a:SEED (e.g. 2a:34,34:2), got {text!r}')
    if setting not in SETTINGS or seed < 0:
        parser.error(f'--explain: setting must be one of {",".join(SETTINGS)} and the seed '
                     f'>= 0, got {text!r}')
    stamp = out / 'params.json'
    if stamp.exists():                    # replay the campaign's run, not a different one
        params = _with_stamp(params, json.loads(stamp.read_text()))
    try:
        result = explain_run(setting, cell, seed, params)
    except PlacementError as exc:
        print(f'derg_campaign: {exc}', file=sys.stderr)
        return 2
    print(format_explanation(result))
    row = load_finished(_runs_file(out, setting, cell)).get(seed)
    if row is not None:
        same = all(row[k] == result['verdicts'][k] for k in ('I', 'C', 'D'))
        print(f"the campaign's row for this run: I={row['I']} C={row['C']} D={row['D']} "
              f"({'the same verdicts' if same else 'DIFFERENT verdicts'})")
    path = out / 'explain' / f'{setting}_{cell[0]}_{cell[1]}_{seed}.json'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_campaign``."""
    parser = argparse.ArgumentParser(prog='derg_campaign', description=__doc__.splitlines()[0])
    parser.add_argument('--sims', type=int, default=500, help='runs per setting and cell')
    parser.add_argument('--out', required=True, help='output directory (resumable)')
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 1)
    parser.add_argument('--horizon', type=float, default=CampaignParams.horizon,
                        help='simulated time per run [s]')
    parser.add_argument('--cells', type=_parse_cells, default=CELLS,
                        help="'all' or 'N_o,N_a;N_o,N_a;...'")
    parser.add_argument('--chunk', type=int, default=25, help='worlds simulated per batch')
    parser.add_argument('--delay', type=float, default=0.0,
                        help='radio delay of the shared p^v [s] (100 Hz delivery)')
    parser.add_argument('--settings', default=','.join(SETTINGS),
                        help='comma-separated subset of 1a,1b,2a,2b')
    parser.add_argument('--no-retire', action='store_true',
                        help='simulate every world to the horizon, even once all its agents '
                             'have arrived (same verdicts, about 2-3x slower)')
    parser.add_argument('--seeds', type=_parse_seeds, default=None,
                        help='comma-separated runs (seeds, each < --sims) to simulate instead '
                             'of all of them')
    parser.add_argument('--explain', metavar='SETTING:N_o,N_a:SEED',
                        help='replay one run, recording every step, and say why its stuck '
                             'agents are stuck (writes DIR/explain/*.json; with the '
                             "horizon, delay, spacing and delta_o of DIR's campaign when it "
                             'has one)')
    parser.add_argument('--spacing', choices=tuple(SPACINGS), default='margins',
                        help='agent-agent spacing at the start and the goal: ' + '; '.join(
                            f'{k}: {v}' for k, v in SPACINGS.items()))
    parser.add_argument('--delta-o', type=float, default=CampaignParams.obstacles.delta,
                        help='static safety margin delta_o of the obstacles [m], in (0, zeta_o)')
    parser.add_argument('--no-progress', action='store_true')
    parser.add_argument('--report', action='store_true',
                        help='simulate nothing: tabulate the runs finished so far in --out '
                             '(a running or killed campaign)')
    args = parser.parse_args(argv)
    if args.sims < 1 or args.jobs < 1 or args.chunk < 1 or not args.horizon > 0:
        parser.error('--sims, --jobs and --chunk must be >= 1 and --horizon > 0')
    if not args.delay >= 0.0:
        parser.error('--delay must be >= 0')
    if args.seeds is not None and max(args.seeds) >= args.sims:
        parser.error(f'--seeds: every seed must be < --sims ({args.sims}), got '
                     f'{max(args.seeds)}')
    settings = tuple(s.strip() for s in args.settings.split(','))
    if not settings or any(s not in SETTINGS for s in settings):
        parser.error(f'--settings: expected a subset of {",".join(SETTINGS)}, '
                     f'got {args.settings!r}')
    try:
        obstacles = parse_tuning({'delta': args.delta_o}, 'obstacles', CampaignParams.obstacles)
    except ConfigError as exc:
        parser.error(f'--delta-o: {exc}')
    params = CampaignParams(horizon=args.horizon, delay=args.delay, retire=not args.no_retire,
                            spacing=args.spacing, obstacles=obstacles)
    if args.explain:
        return _explain(parser, args.explain, Path(args.out), params)
    if args.report:
        try:
            result = report(Path(args.out), args.sims, args.cells, settings)
        except ValueError as exc:
            print(f'derg_campaign: {exc}', file=sys.stderr)
            return 2
        print(format_table(result['table'], args.cells))
        print(deadlock_summary(result['table']))
        print(f"{result['finished_runs']} of {args.sims * len(args.cells) * len(settings)} "
              f"runs finished ({'complete' if result['complete'] else 'in progress'}); "
              f"{args.out}/table2.json")
        return 0
    try:
        result = run_campaign(Path(args.out), args.sims, args.jobs, args.cells, params,
                              chunk=args.chunk, progress=not args.no_progress,
                              settings=settings, seeds=args.seeds)
    except (PlacementError, ValueError) as exc:
        print(f'derg_campaign: {exc}', file=sys.stderr)
        return 2
    print(format_table(result['table'], args.cells))
    print(deadlock_summary(result['table']))
    print(f"wall time {result['wall_time_s']:.1f} s with {args.jobs} jobs; "
          f"{args.out}/table2.json")
    return 0


if __name__ == '__main__':
    sys.exit(main())
