"""Benchmark: microseconds per agent step of each reference filter (the D-ERG, NF-only and
the peers of docs/peers.md), and the peers' QP through a real QP solver.

Run: .venv/bin/python benchmarks/bench_peers.py [--repeats 7] [--agents 28]

1. The filter alone, through the rows a node keeps (``GovernorKernel.step``: one compiled
   call), on the issue-14 case (one agent, 4 walls, 5 obstacles, 8 neighbours) and on a
   batch of ``--agents`` agents in one world (6 walls, as many obstacles as agents, every
   other agent a neighbour), per agent step. ORCA (RVO2 from Python) on the planar version
   of each case (cylinder agents and obstacles, 4 vertical walls).
2. The closed loop of a campaign (``simulate_batch``: radio, filter, PSC, RK4, statistics)
   on Table 2 worlds of the cell (21, 21), per agent step.
3. The same CBF-QPs solved through ``qpsolvers`` by Clarabel, OSQP and ProxQP: one QP per
   call (what a node would do per tick) and all agents of the batch stacked into one sparse
   block-diagonal QP per step (what a campaign could batch), against the compiled exact
   projection (:func:`derg_ros.core.projection.project_step_into`) of the same rows.

4. The exact projection's two methods on k rows that are all candidates (random unit
   normals, bounds in [-0.5, 0] m/s, a point 2 m/s outside): the face enumeration and the
   dual active-set method (:mod:`derg_ros.core.projection`), per projection; where the dual
   method wins sets ``ENUMERATION_LIMIT``.

Each figure is the median over repeats of a mean over many calls; every repeat is printed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import warnings

import numpy as np
from bench_governor import samples_us as governor_samples_us

QP_SOLVERS = ('clarabel', 'osqp', 'proxqp')


def samples_us(fn, calls: int, repeats: int, per: int = 1) -> list[float]:
    """bench_governor's timing (``repeats`` means of ``calls`` calls, after a warm-up), per
    ``per`` units [us]."""
    return [t / per for t in governor_samples_us(fn, calls, repeats)]


def governor(name: str, s_a: float = 1.2, cylinders: bool = False):
    from derg_ros.config.files import config_dir
    from derg_ros.config.vehicle import load_vehicle_config
    from derg_ros.core.params import ErgParams, FilterParams
    from derg_ros.design.store import designed_governor

    vehicle, gains = load_vehicle_config(config_dir() / 'crazyflie.yaml')
    return designed_governor(vehicle, gains, ErgParams(dsm='opt_inv', kappa_s=6.0, s_a=s_a),
                             agent_constraints=True, agents_are_cylinders=cylinders,
                             reference_filter=FilterParams(name))


def case(agents: int, walls: int, obstacles: int, neighbours: int, seed: int = 0,
         cylinders: bool = False):
    """States near the constraints of one world and the packed neighbour rows."""
    from derg_ros.core.model import hover_state
    from derg_ros.core.navigation import NEIGHBOUR_COLUMNS, NEIGHBOUR_VELOCITY
    from derg_ros.core.world import World, pack_world

    rng = np.random.default_rng(seed)
    normals = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1],
                        [0, 0, -1]])[:walls]
    world = World(normals, np.full(walls, 4.0), rng.uniform(-3, 3, (obstacles, 3)),
                  np.full(obstacles, 0.5), np.full(obstacles, cylinders))
    p = rng.uniform(-3, 3, (agents, 3))
    x = hover_state(p)
    x[:, 6:9] = rng.normal(0, 0.5, (agents, 3))
    v = np.concatenate([p + rng.normal(0, 0.1, (agents, 3)), np.zeros((agents, 1))], axis=1)
    r = np.concatenate([rng.uniform(-3, 3, (agents, 3)), np.zeros((agents, 1))], axis=1)
    nb = np.zeros((agents, neighbours, NEIGHBOUR_COLUMNS))
    for i in range(agents):
        nb[i, :, :3] = v[i, :3] + rng.normal(0, 2.0, (neighbours, 3))
        nb[i, :, 3] = 1.0
    # the neighbours' velocities (cbf_di, orca) from their own stream, so that the rest
    # of the case is the one of the earlier runs
    nb[..., NEIGHBOUR_VELOCITY:] = np.random.default_rng(seed + 1).normal(
        0, 0.5, (agents, neighbours, 3))
    return pack_world(world), x, v, r, nb


def filter_alone(repeats: int, agents: int) -> dict:
    from derg_ros.core.governor import GovernorKernel
    from derg_ros.core.params import FILTERS, FilterParams

    out = {}
    for label, (m, w, o, k) in (('1 agent, 4 walls, 5 obstacles, 8 neighbours', (1, 4, 5, 8)),
                                (f'{agents} agents, 6 walls, {agents} obstacles, '
                                 f'{agents - 1} neighbours each', (agents, 6, agents,
                                                                   agents - 1))):
        packed, x, v, r, nb = case(m, w, o, k)
        out[label] = {'orca': orca_alone(m, w, o, k, repeats)}
        for name in (f for f in FILTERS if FilterParams(f).compiled):
            kernel = GovernorKernel(governor(name), packed, agents=m, slots=k)
            kernel.x[:], kernel.v[:], kernel.r[:], kernel.neighbours[:] = x, v, r, nb
            kernel.step()
            out[label][name] = samples_us(kernel.step, max(200, 20000 // m), repeats, per=m)
    return out


def closed_loop(repeats: int, seconds: float) -> dict:
    from derg_ros.campaign.paper import FILTER_SETTINGS, CampaignParams
    from derg_ros.campaign.runner import closed_loop as run_closed_loop
    from derg_ros.campaign.runner import prepare_chunk

    params = CampaignParams()
    out = {}
    placed: dict = {}
    for name, (setting, *_) in FILTER_SETTINGS.items():
        chunk = prepare_chunk(setting, (21, 21), list(range(4)), params, placed)
        run_closed_loop(chunk, 0.02, 0.0)                 # compile and warm
        runs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            stats, _ = run_closed_loop(chunk, seconds, 0.0)
            runs.append((time.perf_counter() - t0) / int(stats.agent_steps.sum()) * 1e6)
        out[name] = runs
    return out


def orca_alone(agents: int, walls: int, obstacles: int, neighbours: int,
               repeats: int) -> list[float]:
    """ORCA (RVO2 from Python, :mod:`derg_ros.core.peers.orca`) on the planar version of the
    same case (cylinder agents and obstacles, vertical walls) [us per agent step]."""
    from derg_ros.core.peers.orca import OrcaFilter

    gov = governor('orca', cylinders=True)
    packed, x, v, r, nb = case(agents, min(walls, 4), obstacles, neighbours, cylinders=True)
    filters = [OrcaFilter(walls=packed.walls[0], obstacles=packed.obstacles[0],
                          c=gov.constants, dt=gov.erg.dt) for _ in range(agents)]
    out = np.empty(3)

    def step() -> None:
        for i, flt in enumerate(filters):
            flt.reference_into(p=x[i, :3], goal=r[i, :3],
                               neighbours=nb[i], out=out)

    return samples_us(step, max(20, 2000 // agents), repeats, per=agents)


def qp_solvers(repeats: int, agents: int) -> dict:
    """The CBF-QPs of the batch case, solved one by one and stacked, by each backend."""
    import qpsolvers
    from scipy import sparse

    from derg_ros.core.peers.cbf import cbf_si_rows_into, nominal_velocity_into
    from derg_ros.core.projection import project_step_into

    gov = governor('cbf_si')
    packed, _, v, r, nb = case(agents, 6, agents, agents - 1)
    size = 6 + agents + agents - 1
    qps = []
    for i in range(agents):
        h, n, m, s = np.empty(size), np.empty((size, 3)), np.empty(size), np.empty(size)
        u = np.empty(3)
        nominal_velocity_into(v[i, :3], r[i, :3], 2.8, 0.05, u)
        count = cbf_si_rows_into(v[i, :3], packed.walls[0], packed.obstacles[0], nb[i],
                                 gov.constants, h, n, m, s)
        qps.append((u, h[:count], n[:count], m[:count], s[:count], count))

    def compiled() -> None:
        for u, h, n, m, s, count in qps:
            project_step_into(u.copy(), h, n, m, s, count)

    exact = []
    for u, h, n, m, s, count in qps:
        w = u.copy()
        project_step_into(w, h, n, m, s, count)
        exact.append(w)
    out = {'compiled exact projection': {'one QP': samples_us(compiled, 200, repeats,
                                                               per=agents)}}
    available = [s for s in QP_SOLVERS if s in qpsolvers.available_solvers]
    eye = sparse.eye(3, format='csc')
    singles = [(sparse.csc_matrix(-n), np.maximum(h, 0.0), -u) for u, h, n, *_ in qps]
    p_all = sparse.eye(3 * agents, format='csc')
    g_all = sparse.block_diag([g for g, _, _ in singles], format='csc')
    h_all = np.concatenate([b for _, b, _ in singles])
    q_all = np.concatenate([q for _, _, q in singles])
    for solver in available:
        def one(solver: str = solver) -> None:
            for g, b, q in singles:
                qpsolvers.solve_qp(eye, q, g, b, solver=solver)

        def stacked(solver: str = solver) -> None:
            qpsolvers.solve_qp(p_all, q_all, g_all, h_all, solver=solver)

        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            got = [qpsolvers.solve_qp(eye, q, g, b, solver=solver) for g, b, q in singles]
            solved = [k for k, u in enumerate(got) if u is not None]
            error = (float(np.max(np.abs(np.concatenate([got[k] for k in solved])
                                         - np.concatenate([exact[k] for k in solved]))))
                     if solved else float('nan'))
            out[solver] = {'one QP': samples_us(one, 3, repeats, per=agents),
                           'stacked, per agent': samples_us(stacked, 5, repeats, per=agents),
                           'largest difference from the compiled projection [m/s]': error,
                           'QPs it failed to solve': float(len(got) - len(solved))}
    return out


def projection_methods(repeats: int, sizes: tuple[int, ...] = (2, 4, 6, 8, 10, 12, 16, 24)
                       ) -> dict:
    """us per projection of the face enumeration and the dual method, on ``sizes`` rows."""
    from derg_ros.core.projection import dual_projection_into, enumerated_projection_into

    rng = np.random.default_rng(3)
    out = {}
    for k in sizes:
        cases = []
        for _ in range(50):
            normals = rng.normal(size=(k, 3))
            normals /= np.linalg.norm(normals, axis=1, keepdims=True)
            cases.append((normals, -rng.uniform(0.0, 0.5, k), 2.0 * rng.normal(size=3)))
        picked = np.arange(k, dtype=np.int64)

        def faces(k: int = k, cases: list = cases, picked: np.ndarray = picked) -> None:
            for normals, bounds, s in cases:
                enumerated_projection_into(s.copy(), bounds, normals, k, picked, k)

        def dual(k: int = k, cases: list = cases) -> None:
            for normals, bounds, s in cases:
                dual_projection_into(s.copy(), bounds, normals, k)

        calls = max(2, 2000 // k ** 2)
        out[f'{k} rows'] = {'face enumeration': samples_us(faces, calls, repeats, per=50),
                            'dual active set': samples_us(dual, calls, repeats, per=50)}
    return out


def show(title: str, table: dict) -> None:
    print(title)
    for key, runs in table.items():
        if isinstance(runs, dict):
            for sub, values in runs.items():
                if isinstance(values, list):
                    print(f'  {key:<28} {sub:<22} median {statistics.median(values):9.3f} us '
                          f"(runs: {', '.join(f'{r:.3f}' for r in values)})")
                else:
                    print(f'  {key:<28} {sub:<22} {values:.2e}')
        else:
            print(f'  {key:<28} median {statistics.median(runs):9.3f} us '
                  f"(runs: {', '.join(f'{r:.3f}' for r in runs)})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=7)
    parser.add_argument('--agents', type=int, default=28)
    parser.add_argument('--seconds', type=float, default=2.0,
                        help='simulated seconds of the closed-loop case per repeat')
    parser.add_argument('--sizes', type=lambda text: tuple(int(k) for k in text.split(',')),
                        default=(2, 4, 6, 8, 10, 12, 16, 24),
                        help='row counts of the projection methods case, e.g. 2,8,24')
    parser.add_argument('--json', help='also write the figures to this file')
    args = parser.parse_args()
    result = {'filter alone [us per agent step]': filter_alone(args.repeats, args.agents),
              'closed loop, cell (21, 21), 4 worlds [us per agent step]':
                  closed_loop(args.repeats, args.seconds),
              'CBF-QP solvers [us per QP]': qp_solvers(args.repeats, args.agents),
              'exact projection methods [us per projection]': projection_methods(
                  args.repeats, args.sizes)}
    for title, table in result.items():
        if title.startswith('filter alone'):
            for label, sub in table.items():
                show(f'{title}: {label}', sub)
        else:
            show(title, table)
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(result, fh, indent=2)


if __name__ == '__main__':
    main()
