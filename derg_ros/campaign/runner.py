"""Running the campaign: each setting's governor (designed once per process), batches of
worlds through the simulator, the verdict row of each run, and the parallel, resumable
loop over every setting and cell."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from derg_ros.campaign.engine import run_campaign_batches
from derg_ros.campaign.paper import PEER_SETTINGS, SETTINGS, CampaignParams, campaign_stamp
from derg_ros.campaign.placement import PlacementError, cube_world, place_cell
from derg_ros.campaign.report import write_table2
from derg_ros.campaign.store import (
    append_rows,
    load_finished,
    runs_file,
    start_session,
    write_params,
)
from derg_ros.config.files import config_dir
from derg_ros.config.plant import flown_plant
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.core.governor_constants import Governor
from derg_ros.core.model import hover_state
from derg_ros.core.params import ErgParams, FilterParams
from derg_ros.core.verdicts import (
    at_rest,
    collided,
    deadlocked,
    obstacle_collided,
    pair_collided,
    stuck,
    wall_violated,
)
from derg_ros.core.world import World
from derg_ros.design.store import designed_governor
from derg_ros.radio.link import RadioParams
from derg_ros.sim.simulator import simulate_batch
from derg_ros.sim.stats import BatchStats

if TYPE_CHECKING:
    from derg_ros.sim.faults import FaultInjection

AGENTS_PER_BATCH = 400
"""Small cells batch at least this many agents (M x N) per step: numpy's per-call overhead
is then spread over enough work (see benchmarks/bench_campaign.py)."""


def worlds_per_batch(chunk: int, n_agents: int) -> int:
    """Worlds simulated in one batch of a cell of ``n_agents``: ``chunk``, or more in small
    cells (:data:`AGENTS_PER_BATCH`)."""
    return max(chunk, AGENTS_PER_BATCH // n_agents)


def setting_governor(setting: str, vehicle, gains, params: CampaignParams) -> Governor:
    """The governor of one Table 2 setting; a peer's (:data:`PEER_SETTINGS`) is the filter
    of that name on 2a's tuning."""
    alpha = 0.05 if setting == '2b' else 0.0
    erg = ErgParams(
        dsm='opt_inv', kappa_s=params.kappa_s, walls=params.walls,
        obstacles=replace(params.obstacles, alpha=alpha),
        agents=replace(params.agents, alpha=alpha), s_a=params.s_a,
        constant_delta={'1a': 2.8, '1b': 3.2}.get(setting))
    peer = (FilterParams(setting, cbf_gain=params.cbf_gain, cbf_lag=params.cbf_lag)
            if setting in PEER_SETTINGS else None)
    return designed_governor(vehicle, gains, erg, agent_constraints=True,
                             agents_are_cylinders=False, reference_filter=peer)


_GOVERNORS: dict[tuple[str, CampaignParams], Governor] = {}


def cached_governor(setting: str, params: CampaignParams) -> Governor:
    """:func:`setting_governor` for the Crazyflie, designed once per process (the offline
    design of Algorithm 1 lines 1-4 takes about a second; a campaign needs it 4 times)."""
    key = (setting, replace(params, horizon=0.0, delay=0.0, retire=False, attempts=0,
                            restarts=0, spacing=''))        # what the design depends on
    if key not in _GOVERNORS:
        vehicle, gains = load_vehicle_config(config_dir() / params.vehicle)
        _GOVERNORS[key] = setting_governor(setting, vehicle, gains, params)
    return _GOVERNORS[key]


def prepare_chunk(setting: str, cell: tuple[int, int], seeds: list[int],
                  params: CampaignParams, placed: dict | None = None) -> dict:
    """Governor, per-world layouts and initial conditions of one batch of worlds.
    ``placed`` keeps the layouts by seed for the other settings of the same cell (a layout
    depends on the cell, the seed and the spacing rules only, never on the setting)."""
    gov = cached_governor(setting, params)
    n_o, n_a = cell
    placed = {} if placed is None else placed
    layouts = []
    for s in seeds:
        if s not in placed:
            try:
                placed[s] = place_cell(np.random.default_rng([n_o, n_a, s]), n_o, n_a,
                                       params, gov.vehicle.radius)
            except PlacementError as exc:
                raise PlacementError(f'run {s} of cell ({n_o}, {n_a}), spacing '
                                     f'{params.spacing!r}: {exc}') from None
        layouts.append(placed[s])
    m = len(seeds)
    cube = cube_world()
    world = World(cube.wall_normals, cube.wall_offsets,
                  np.stack([lay[0] for lay in layouts])[:, None],
                  np.full((m, 1, n_o), params.obstacle_radius),
                  np.zeros((m, 1, n_o), dtype=bool))
    starts = np.stack([lay[1] for lay in layouts])
    goals = np.stack([lay[2] for lay in layouts])
    v0 = np.concatenate([starts, np.zeros((m, n_a, 1))], axis=-1)
    r = np.concatenate([goals, np.zeros((m, n_a, 1))], axis=-1)
    return {'gov': gov, 'world': world, 'x0': hover_state(starts), 'v0': v0, 'r': r,
            'plant': flown_plant(params.plant)}


def simulate_chunk(chunk: dict, horizon: float, delay: float = 0.0, retire: bool = True):
    """Closed loop of one prepared batch (BatchStats); p^v shared at 100 Hz, delayed.

    With ``retire``, worlds whose agents have all arrived leave the batch early
    (``simulate_batch(retire_arrived=True)``): the I / C / D verdicts are those of the full
    horizon, and the campaign does not pay for worlds that sit at their goals."""
    return closed_loop(chunk, horizon, delay, retire=retire)[0]


def closed_loop(chunk: dict, horizon: float, delay: float, *, retire: bool = False,
                record: bool = False, gov: Governor | None = None,
                radio: RadioParams | None = None,
                references: tuple[Callable[[float], np.ndarray], np.ndarray] | None = None,
                faults: FaultInjection | None = None) -> tuple[BatchStats, dict | None]:
    """:func:`~derg_ros.sim.simulator.simulate_batch` of a prepared batch: from hover at the
    starts, the goals from t > 0, p^v shared at 100 Hz with ``delay``. The fault campaign
    replaces the governor (``gov``, hardened), the radio, the references
    (``(reference_at, switch_times)``) and injects ``faults``."""
    v0, r = chunk['v0'], chunk['r']
    gov = gov or chunk['gov']
    reference_at, switches = references or (lambda t: r if t > 0 else v0,
                                            np.array([gov.erg.dt]))
    return simulate_batch(chunk['x0'], v0, reference_at, switches, chunk['world'], gov,
                          horizon, radio=radio or RadioParams(policy='distributed',
                                                              delay=delay),
                          retire_arrived=retire, record=record, faults=faults,
                          plant=chunk.get('plant'))


def run_chunk(setting: str, cell: tuple[int, int], seeds: list[int],
              params: CampaignParams) -> list[dict]:
    """Simulate the worlds of ``seeds`` for one setting and cell in one batch."""
    return _run_prepared(prepare_chunk(setting, cell, seeds, params), seeds, params)


def _run_prepared(chunk: dict, seeds: list[int], params: CampaignParams) -> list[dict]:
    stats = simulate_chunk(chunk, params.horizon, params.delay, params.retire)
    return run_verdicts(stats, seeds, chunk['gov'].vehicle.radius)


def run_settings_chunk(cell: tuple[int, int], seeds: dict[str, list[int]],
                       params: CampaignParams) -> dict[str, list[dict]]:
    """:func:`run_chunk` of several settings of one cell (``seeds``: setting -> its seeds),
    placing each layout once for all of them. The worlds of a batch are independent, so
    every row is the one :func:`run_chunk` gives."""
    placed: dict = {}
    return {setting: _run_prepared(prepare_chunk(setting, cell, part, params, placed), part,
                                   params)
            for setting, part in seeds.items()}


def stuck_agents(stats: BatchStats) -> np.ndarray:
    """(M, N): the agents of each world short of their goals at the horizon, at rest or
    not (:func:`~derg_ros.core.verdicts.stuck`)."""
    return stuck(stats.final_error, stats.unstable)


def run_verdicts(stats: BatchStats, seeds: list[int], radius: float) -> list[dict]:
    """One row per world of a BatchStats: the verdicts of :data:`CRITERIA` and the figures
    behind them. I; C (pairs, obstacles, walls) and its wall part C_wall; D, an agent at
    rest short of its goal (the paper's static final error), and D_moving, no D but an
    agent short of its goal still moving. ``stuck_speeds`` are the largest speeds [m/s]
    over the last second of the agents short of their goals; ``projection_holds`` the
    agent-steps whose projection held. C_pair and C_obstacle are the agent and obstacle
    parts of C; ``saturated_share`` the share of agent-steps with a motor command outside
    [U_min, U_max], of ``agent_steps`` (the steps flown by agents not crashed, until the
    world retired: what the run cost); ``u_min`` / ``u_max`` [V] the smallest and
    largest motor voltage the PSC commanded (before the plant's clamp; a crashed agent's
    too) until the world retired; ``time_to_goal`` [s] when the last agent reached
    its goal to stay (``BatchStats.arrival_time``; None when one never did)."""
    unstable = stats.unstable.any(axis=-1)
    wall = wall_violated(stats.min_wall_clearance)
    pair = pair_collided(stats.min_pair_distance, radius)
    obstacle = obstacle_collided(stats.min_obstacle_clearance)
    arrival = stats.arrival_time.max(axis=-1)       # NaN when an agent never arrived
    collision = collided(pair=stats.min_pair_distance, obstacle=stats.min_obstacle_clearance,
                         wall=stats.min_wall_clearance, radius=radius)
    short = stuck_agents(stats)
    static = deadlocked(stats.final_error, stats.unstable, stats.late_speed).any(axis=-1)
    moving = (short & ~at_rest(stats.late_speed)).any(axis=-1) & ~static
    return [{'seed': int(s), 'I': bool(unstable[j]), 'C': bool(collision[j]),
             'C_wall': bool(wall[j]), 'C_pair': bool(pair[j]),
             'C_obstacle': bool(obstacle[j]), 'D': bool(static[j]),
             'D_moving': bool(moving[j]),
             'min_pair_distance': float(stats.min_pair_distance[j]),
             'min_obstacle_clearance': float(stats.min_obstacle_clearance[j]),
             'min_wall_clearance': float(stats.min_wall_clearance[j]),
             'max_final_error': float(stats.final_error[j].max()),
             'stuck_speeds': [float(v) for v in stats.late_speed[j][short[j]]],
             'projection_holds': int(stats.projection_holds[j]),
             'saturated_share': float(stats.saturated_steps[j]
                                      / max(int(stats.agent_steps[j]), 1)),
             'agent_steps': int(stats.agent_steps[j]),
             'u_min': float(stats.u_min[j]), 'u_max': float(stats.u_max[j]),
             'time_to_goal': None if np.isnan(arrival[j]) else float(arrival[j])}
            for j, s in enumerate(seeds)]


def run_campaign(out: Path, sims: int, jobs: int, cells: tuple[tuple[int, int], ...],
                 params: CampaignParams, chunk: int = 25, progress: bool = True,
                 settings: tuple[str, ...] = SETTINGS,
                 seeds: tuple[int, ...] | None = None, argv: list[str] | None = None,
                 scheduler: str | None = None, dashboard: str | None = None) -> dict:
    """Run (or resume) the campaign and write table2.json; ``seeds`` restricts it to
    those runs of each setting and cell (for example to replay some with another
    horizon). The batches run on the Dask scheduler at ``scheduler``, or on a local
    cluster of ``jobs`` workers (:func:`~derg_ros.campaign.engine.run_batches`); batches
    that failed on every try are listed in the result's ``failed_batches``."""
    stamp = out / 'params.json'
    wanted = campaign_stamp(params)
    sessions = start_session(
        out, wanted, sims=sims, jobs=jobs, argv=argv, scheduler=scheduler,
        hint='use another --out to change the horizon, the delay, the spacing or an open '
             'parameter (runs of older verdicts or instability rules must be simulated '
             'again)')
    todo = []               # (cell, {setting: seeds}): each layout is placed once a job
    for cell in cells:
        missing = {}
        for setting in settings:
            done = load_finished(runs_file(out, setting, cell), repair=True)
            missing[setting] = {s for s in (range(sims) if seeds is None else seeds)
                                if s not in done}
        union = sorted(set().union(*missing.values()))
        size = worlds_per_batch(chunk, cell[1])
        for i in range(0, len(union), size):
            part = union[i:i + size]
            job = {setting: [s for s in part if s in missing[setting]]
                   for setting in settings}
            todo.append((cell, {k: v for k, v in job.items() if v}, params))
    # biggest cells first, so the pool ends with small chunks
    todo.sort(key=lambda job: -job[0][1] * sum(len(v) for v in job[1].values()))
    total = sum(len(v) for job in todo for v in job[1].values())

    def store(job: tuple, result: dict[str, list[dict]]) -> int:
        for setting, rows in result.items():
            append_rows(runs_file(out, setting, job[0]), rows)
        return sum(len(rows) for rows in result.values())

    failures, sessions[-1]['wall_time_s'] = run_campaign_batches(
        run_settings_chunk, todo, total=total, desc='campaign', progress=progress,
        store=store, scheduler=scheduler, jobs=jobs, dashboard=dashboard)
    write_params(stamp, wanted, sessions)
    result = write_table2(out, sims, cells, settings, {
        **wanted, 'wall_time_s': sessions[-1]['wall_time_s'], 'jobs': jobs,
        'sessions': sessions})
    result['failed_batches'] = [
        {'cell': list(job[0]), 'seeds': job[1], 'error': error}
        for job, error in failures.failed]
    return result
