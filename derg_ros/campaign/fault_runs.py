"""The fault campaign (``derg_faults``): Table 2 worlds flown under each fault of
:mod:`derg_ros.sim.faults`, judged by Table 2's verdicts, tabulated per class and level with
the robustness margin (the first level with a collision).

The worlds are Table 2's (the same placement, seeds and parameters, :mod:`.placement`), so a
fault's row and the no-fault row of the same seed differ by the fault alone. The store is
Table 2's: one JSONL file of finished runs per setting, fault and cell, appended as jobs
finish, resumable, with a ``params.json`` of the choices and the provenance.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from derg_ros.campaign.engine import run_campaign_batches
from derg_ros.campaign.paper import CampaignParams, campaign_stamp
from derg_ros.campaign.placement import HALF_SIDE
from derg_ros.campaign.runner import (
    closed_loop,
    prepare_chunk,
    run_verdicts,
    worlds_per_batch,
)
from derg_ros.campaign.store import append_rows, load_finished, start_session, write_params
from derg_ros.core.control import Controller, pre_stabilizing_control
from derg_ros.core.governor_constants import Governor
from derg_ros.core.model import hover_state, rk4_into, vehicle_vector
from derg_ros.core.params import ControlGains, VehicleParams
from derg_ros.core.verdicts import CRITERIA
from derg_ros.radio.link import RadioParams
from derg_ros.sim.batch import first_steps_at_or_after
from derg_ros.sim.faults import (
    FAULT_LEVELS,
    FAULT_UNITS,
    Fault,
    FaultInjection,
    accepted_goals,
    goal_stream,
)

FAULT_CELLS = ((21, 21), (28, 28))
"""The cells of the fault table (the issue's)."""
FAULT_SETTINGS = ('2a', '1a')
"""The D-ERG (alpha = 0) and its baseline, the NF alone with Delta = 2.8."""
COUNTS = ('I', 'C', 'C_pair', 'C_obstacle', 'C_wall', 'D', 'D_moving')
"""The verdicts counted per class, level and cell."""
HARDENING = {
    'none': 'the governor as designed',
    'margin': 'R_a inflated, in every constraint of the governor, by a bound on the position '
              'error the fault causes (position_error_bound)',
    'METRES': 'R_a inflated by that fixed margin [m] whatever the fault (a number, e.g. '
              '0.02: the margin a plant the design does not model needs)'}
"""``--harden`` options: how the governor is made robust to a fault class."""


def parse_harden(text: str) -> str:
    """A ``--harden`` value: ``none``, ``margin`` or a fixed margin in metres, finite and
    >= 0, kept as its canonical text (``'0.02'``; ``'0'`` is ``none``'s governor under its
    own name, so that the stamp says which was asked for). Raises ValueError naming the
    choices."""
    if text in ('none', 'margin'):
        return text
    try:
        metres = float(text)
    except ValueError:
        metres = float('nan')
    if not np.isfinite(metres) or metres < 0.0:
        raise ValueError(f'--harden: {text!r} is none of none, margin or a margin in metres '
                         '(a finite number >= 0)')
    return repr(metres)


def harden_bound(fault: Fault, gov: Governor, harden: str) -> float:
    """The radius [m] that ``harden`` adds to R_a under ``fault``: 0 for ``none``,
    :func:`position_error_bound` for ``margin``, the number itself for a fixed margin."""
    if harden == 'none':
        return 0.0
    if harden == 'margin':
        return position_error_bound(fault, gov)
    return float(harden)                          # parse_harden's canonical number


def fault_runs_file(out: Path, setting: str, fault: Fault, cell: tuple[int, int]) -> Path:
    return out / 'runs' / f'{setting}_{fault.label}_{cell[0]}_{cell[1]}.jsonl'


def fault_radio(fault: Fault, seed: int, delay: float = 0.0) -> RadioParams:
    """Table 2's radio (p^v shared at 100 Hz, ``delay`` [s]: the campaign's) with the
    fault's loss, delay (instead of ``delay``) or jitter."""
    level = fault.level
    return RadioParams(policy='distributed', seed=seed,
                       loss=level if fault.kind == 'radio_loss' else 0.0,
                       delay=level if fault.kind == 'radio_delay' else delay,
                       jitter=level if fault.kind == 'radio_jitter' else 0.0)


def position_error_bound(fault: Fault, gov: Governor) -> float:
    """A bound [m] on how far the fault puts a vehicle from where the governor takes it
    to be, at steady state: the odometry's bias, or three sigma of its noise; for a model
    error e of m or K_T, the PSC's (12) hover offset g e / ((1 - e) k_p) (its thrust is
    designed for the nominal m and K_T and it has no integral action); for wind, any
    force up to level m g moves the vehicle at most level g ||h||_1, with h the impulse
    response of the whole closed loop, PSC (12)-(15) on model (3), from an external
    acceleration to the position, on its worst axis (:func:`closed_loop_force_gains`).
    0 for the other classes."""
    kind, level = fault.kind, fault.level
    k_p, g = gov.gains.k_p, gov.vehicle.gravity
    if kind == 'odometry_bias':
        return float(level)
    if kind == 'odometry_noise':
        return 3.0 * float(level)
    if kind in ('mass', 'thrust_constant'):
        return g * level / ((1.0 - level) * k_p)
    if kind == 'wind':
        return level * g * float(closed_loop_force_gains(gov.vehicle, gov.gains,
                                                         dt=gov.erg.dt).max())
    return 0.0


def hover_response(ctrl: Controller, force: np.ndarray, *, dt: float,
                   horizon: float) -> np.ndarray:
    """The positions (K + 1, 3) [m, world] of one vehicle that starts at rest at the origin
    with its reference held there, under a constant external force (3,) [N, world]: the
    PSC (12)-(15) held over each step of ``dt`` [s] on model (3) with its RK4, K steps
    over ``horizon`` [s]."""
    vv = vehicle_vector(ctrl.vehicle)
    x, v = hover_state(np.zeros(3)), np.zeros(4)
    out, scratch = np.empty(12), np.empty((6, 12))
    path = np.zeros((int(round(horizon / dt)) + 1, 3))
    for k in range(1, path.shape[0]):
        rk4_into(x, pre_stabilizing_control(x, v, ctrl).voltages, np.asarray(force, float),
                 dt, vv, ctrl.mixer, out, scratch)
        x[:] = out
        path[k] = x[:3]
    return path


_FORCE_GAINS: dict[bytes, np.ndarray] = {}


def closed_loop_force_gains(vehicle: VehicleParams, gains: ControlGains, *, dt: float,
                            horizon: float = 20.0) -> np.ndarray:
    """||h||_1 [s^2] per world axis (x, y, z), (3,), of h, the impulse response from an
    external acceleration [m/s^2] along that axis to the position [m] along it, of one
    vehicle hovering under the PSC (12)-(15), on model (3) with its RK4 and the PSC held
    over each step of ``dt`` [s]: the largest displacement per unit of bounded
    acceleration. Each is the total variation of the response to a small step (1e-3 g,
    linear at hover) over ``horizon`` [s]. The vertical one is the PD loop's
    (:func:`pd_loop_gain`); the horizontal ones go through the attitude loop, whose lag
    makes their response ring (about 2.8 times the PD loop's gain for the Crazyflie).
    Cached per vehicle, gains, dt and horizon."""
    ctrl = Controller(vehicle, gains)
    key = b''.join((vehicle_vector(vehicle).tobytes(), ctrl.constants.tobytes(),
                    np.float64(dt).tobytes(), np.float64(horizon).tobytes()))
    if key not in _FORCE_GAINS:
        accel = 1e-3 * vehicle.gravity
        _FORCE_GAINS[key] = np.array([
            np.abs(np.diff(hover_response(ctrl, accel * vehicle.mass * np.eye(3)[axis],
                                          dt=dt, horizon=horizon)[:, axis])).sum() / accel
            for axis in range(3)])
    return _FORCE_GAINS[key].copy()


def pd_loop_gain(k_p: float, k_d: float) -> float:
    """||h||_1 [s^2] of h, the impulse response of 1 / (s^2 + k_d s + k_p): the largest
    displacement [m] per unit of bounded acceleration [m/s^2] the PSC's outer loop (12)
    lets through, if the attitude loop were instant (:func:`closed_loop_force_gains` has
    it). Overdamped, h >= 0 and ||h||_1 = 1 / k_p. Underdamped, with a = k_d / 2
    and w = sqrt(k_p - a^2), int_0^inf e^(-a t) |sin(w t)| / w dt = coth(pi a / (2 w)) / k_p
    (1.102 / k_p for the Crazyflie's k_p = 13, k_d = 5)."""
    a = 0.5 * k_d
    if a * a >= k_p:
        return 1.0 / k_p
    w = np.sqrt(k_p - a * a)
    return float(1.0 / np.tanh(np.pi * a / (2.0 * w)) / k_p)


def hardened_governor(gov: Governor, fault: Fault, harden: str) -> Governor:
    """The governor of one setting, made robust to ``fault`` by ``harden``
    (:data:`HARDENING`): designed for agents of radius R_a + :func:`harden_bound` (with
    ``margin``, :func:`position_error_bound`; with a number, that many metres), so that
    every agent, obstacle and wall constraint keeps that much more room (its offline design
    does not depend on R_a)."""
    bound = harden_bound(fault, gov, harden)
    if bound == 0.0:
        return gov
    vehicle = replace(gov.vehicle, radius=gov.vehicle.radius + bound)
    return Governor(vehicle, gov.gains, gov.erg, design=gov.design,
                    agent_constraints=gov.agent_constraints,
                    agents_are_cylinders=gov.agents_are_cylinders,
                    reference_filter=gov.reference_filter)


def run_fault_chunk(setting: str, fault: Fault, cell: tuple[int, int], seeds: list[int],
                    params: CampaignParams, harden: str = 'none') -> list[dict]:
    """One batch of Table 2 worlds of one setting and cell, flown under ``fault``: the
    verdict rows (:func:`~derg_ros.campaign.runner.run_verdicts`, judged with the true
    R_a). Worlds retire once all their agents have arrived, except under the faults that
    go on acting on a swarm at rest (wind, odometry noise)."""
    chunk = prepare_chunk(setting, cell, seeds, params)
    true_gov = chunk['gov']
    gov = hardened_governor(true_gov, fault, harden)
    references = None
    if fault.kind == 'goals':
        v0, dt = chunk['v0'], gov.erg.dt
        rng = np.random.default_rng([0x60A1, *seeds])
        times, messages = goal_stream(str(fault.level), rng, chunk['r'],
                                      chunk['world'].obstacle_centers[:, 0], HALF_SIDE)
        table = np.concatenate([v0[None], accepted_goals(messages, v0)])
        steps = first_steps_at_or_after(times, dt)

        def reference_at(t: float) -> np.ndarray:
            return table[int(np.searchsorted(steps, int(round(t / dt)), side='right'))]
        references = (reference_at, times)
    injection = FaultInjection(fault, true_gov.vehicle, seeds, cell[1],
                               horizon=params.horizon)
    stats, _ = closed_loop(chunk, params.horizon, 0.0,
                           retire=params.retire and not fault.acts_at_rest, gov=gov,
                           radio=fault_radio(fault, seeds[0], params.delay),
                           references=references,
                           faults=injection)
    return run_verdicts(stats, seeds, true_gov.vehicle.radius)


def fault_stamp(params: CampaignParams, harden: str) -> dict:
    """What makes two fault runs of one seed comparable (a resume must match it)."""
    return {**campaign_stamp(params), 'harden': harden}


def tabulate_faults(out: Path, sims: int, cells, settings, faults: list[Fault]) -> dict:
    """Per setting, fault and cell: the runs, the counts of :data:`COUNTS`, the smallest
    pair distance and obstacle clearance [m], the mean share of saturated agent-steps and
    the median time to goal [s] of the runs whose agents all arrived; per setting, class
    and cell the robustness margin (the first level with C > 0, None if none) and the
    fewest runs of any level of the class behind it (a margin of None says "no collision
    in that many runs a level", and 0 runs say nothing); per setting and cell the C of the
    no-fault row, when it was run: a setting that collides with no fault (the NF alone)
    has no margin to speak of."""
    table: dict = {}
    for setting in settings:
        table[setting] = {}
        for fault in faults:
            entry = table[setting].setdefault(fault.label, {
                'kind': fault.kind, 'level': fault.level, 'cells': {}})
            for cell in cells:
                rows = [row for s, row in load_finished(
                    fault_runs_file(out, setting, fault, cell)).items() if s < sims]
                times = [row['time_to_goal'] for row in rows
                         if row.get('time_to_goal') is not None]
                entry['cells'][f'{cell[0]},{cell[1]}'] = {
                    'runs': len(rows), **{k: sum(bool(row.get(k)) for row in rows)
                                          for k in COUNTS},
                    'min_pair_distance': min((row['min_pair_distance'] for row in rows),
                                             default=None),
                    'min_obstacle_clearance': min(
                        (row['min_obstacle_clearance'] for row in rows), default=None),
                    'saturated_share': (float(np.mean([row['saturated_share']
                                                       for row in rows])) if rows else None),
                    'median_time_to_goal': float(np.median(times)) if times else None,
                    'arrived': len(times)}
    margins: dict = {}
    margin_runs: dict = {}
    baseline: dict = {}
    for setting in settings:
        margins[setting], margin_runs[setting] = {}, {}
        none = table[setting].get(Fault('none', 0.0).label)
        baseline[setting] = {key: none['cells'][key]['C'] for key in none['cells']} \
            if none is not None else {}
        for kind in dict.fromkeys(f.kind for f in faults):
            margins[setting][kind], margin_runs[setting][kind] = {}, {}
            levels = [f for f in faults if f.kind == kind]
            for cell in cells:
                key = f'{cell[0]},{cell[1]}'
                entries = [table[setting][f.label]['cells'][key] for f in levels]
                margins[setting][kind][key] = next(
                    (f.level for f, e in zip(levels, entries) if e['C'] > 0), None)
                margin_runs[setting][kind][key] = min(e['runs'] for e in entries)
    return {'table': table, 'robustness_margin': margins,
            'robustness_margin_runs': margin_runs, 'no_fault_collisions': baseline}


def run_faults(out: Path, sims: int, jobs: int, cells, settings, faults: list[Fault],
               params: CampaignParams, *, harden: str = 'none', chunk: int = 25,
               progress: bool = True, argv: list[str] | None = None,
               scheduler: str | None = None, dashboard: str | None = None,
               seeds: tuple[int, ...] | None = None) -> dict:
    """Run (or resume) the fault campaign and write ``faults.json``; the batches run as
    :func:`~derg_ros.campaign.runner.run_campaign`'s do (``scheduler``, ``jobs``).
    ``seeds``: only these runs of each setting, fault and cell (None: all ``sims``)."""
    stamp_path = out / 'params.json'
    wanted = fault_stamp(params, harden)
    sessions = start_session(out, wanted, sims=sims, jobs=jobs, argv=argv,
                             scheduler=scheduler, hint='use another --out')
    todo = []
    for setting in settings:
        for fault in faults:
            for cell in cells:
                done = load_finished(fault_runs_file(out, setting, fault, cell), repair=True)
                missing = [s for s in range(sims)
                           if s not in done and (seeds is None or s in seeds)]
                size = worlds_per_batch(chunk, cell[1])
                todo += [(setting, fault, cell, missing[i:i + size], params, harden)
                         for i in range(0, len(missing), size)]
    # seed blocks in order (every class and level has its first runs before any has
    # more), the bigger cell first in each block: a stopped table is a smaller table
    todo.sort(key=lambda job: (job[3][0] // worlds_per_batch(chunk, job[2][1]),
                               -job[2][1] * len(job[3])))
    def store(job: tuple, rows: list[dict]) -> int:
        append_rows(fault_runs_file(out, *job[:3]), rows)
        return len(rows)

    failures, sessions[-1]['wall_time_s'] = run_campaign_batches(
        run_fault_chunk, todo, total=sum(len(job[3]) for job in todo), desc='faults',
        progress=progress, store=store, scheduler=scheduler, jobs=jobs, dashboard=dashboard)
    write_params(stamp_path, wanted, sessions)
    result = {'sims': sims, **wanted, 'sessions': sessions,
              **tabulate_faults(out, sims, cells, settings, faults),
              'criteria': CRITERIA, 'units': FAULT_UNITS, 'levels': {
                  k: list(v) for k, v in FAULT_LEVELS.items()}}
    (out / 'faults.json').write_text(json.dumps(result, indent=2))
    result['failed_batches'] = [
        {'setting': job[0], 'fault': job[1].label, 'cell': list(job[2]), 'seeds': job[3],
         'error': error} for job, error in failures.failed]
    return result
