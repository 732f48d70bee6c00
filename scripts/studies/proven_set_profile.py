"""Why the proven invariant set of the 12-state loop is small: the largest box scale at
which each variant of the proof holds (results/proven_set).

Rigorous rows: derg_ros.design.proven_set.largest_proven_set with other splits and decays.
Ceiling rows (not proofs): the same LMI with the remainder bound C replaced by the largest
|J(x) - A| seen at random points of the box (central differences), which is what an exact
bound on the remainder could give at best; in the state's own coordinates and in the
PSC's error coordinates (e_R of (14) in place of roll, pitch and yaw). Then the shipped
set's voltages, the intervals' spread against the sampled one, and fuzz scenarios flown
on sets of the shipped shape made larger (P divided by 1e4, 1e5, 1e6), which are not
proven.

    .venv/bin/python scripts/studies/proven_set_profile.py [--points 120] [--structure]

``--structure`` prints only what drives the Jacobian's spread over boxes of the shipped
shape (the share of it left after a least-squares fit on the thrust magnitude, on the
commanded acceleration T^d / (m g) - e3 with its squares and products, and on the state),
and whether one quadratic V holds for a polytope in that acceleration (8 vertices, the
rest of the spread as the sector bound): sampled, not proofs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from derg_ros.config.files import config_dir
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.core.control import (
    attitude_error,
    controller_vector,
    desired_attitude_into,
    desired_thrust_vector_into,
)
from derg_ros.core.model import rotation_into
from derg_ros.design.invariant import (
    closed_loop,
    reach,
)
from derg_ros.design.proven_set import (
    SCALES,
    largest_proven_set,
    linearised_shape,
    proven_ellipsoid,
)

VEHICLE = str(config_dir() / 'crazyflie.yaml')


def jacobian(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    cols = []
    for j in range(12):
        dx = np.zeros(12)
        dx[j] = h
        cols.append((f(x + dx) - f(x - dx)) / (2 * h))
    return np.array(cols).T


def error_coordinates(vehicle, gains, rhs):
    """phi(x) = (p, e_R(R, R^d), p_dot, omega) and the Jacobian of its flow in phi."""
    constants = controller_vector(vehicle, gains)

    def phi(x):
        td, rd, r = np.empty(3), np.empty((3, 3)), np.empty((3, 3))
        desired_thrust_vector_into(x[0:3], x[6:9], np.zeros(3), constants, td)
        desired_attitude_into(td, 0.0, float(np.linalg.norm(td)), rd)
        rotation_into(x[3:6], r)
        return np.concatenate([x[0:3], attitude_error(r, rd), x[6:9], x[9:12]])

    def flow(x, h=1e-6):
        fx = rhs(x)
        return (phi(x + h * fx) - phi(x - h * fx)) / (2 * h)

    def jac_phi(x):
        return jacobian(flow, x, 1e-5) @ np.linalg.inv(jacobian(phi, x))
    return phi, jac_phi


def ceiling(jac, a, shape, shape_x, points, rng) -> tuple[float, np.ndarray | None]:
    best = (0.0, None)
    for scale in SCALES:
        half = scale * shape
        c = np.zeros((12, 12))
        for _ in range(points):
            c = np.maximum(c, np.abs(jac(rng.uniform(-1, 1, 12) * (scale * shape_x)) - a))
        try:
            p, _ = proven_ellipsoid(a, c, half, decay=0.05)
        except RuntimeError:
            break
        best = (scale, reach(np.eye(12), p))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--points', type=int, default=120)
    parser.add_argument('--structure', action='store_true',
                        help='only what drives the spread, and the polytope')
    args = parser.parse_args()
    vehicle, gains = load_vehicle_config(VEHICLE)
    a, shape_x = linearised_shape(vehicle, gains)
    print('linearised set (decay 0.2, tilt 0.3): reach', np.round(shape_x, 3).tolist())
    if args.structure:
        structure(vehicle, gains, a, shape_x, args.points)
        return
    print('| variant | proof | largest scale | |e_p| x, z [m] | |v| x, z [m/s] | '
          'tilt [rad] | time [s] |')
    print('|---|---|---|---|---|---|---|')

    def row(name, proof, scale, semi, seconds):
        cells = ('-',) * 4 if semi is None else (
            f'{semi[0]:.4f}, {semi[2]:.4f}', f'{semi[6]:.4f}, {semi[8]:.4f}', f'{semi[3]:.4f}')
        print(f'| {name} | {proof} | {scale:.4g} | ' + ' | '.join(cells[:3])
              + f' | {seconds:.1f} |')
    for name, options in (('interval, 16 sub-boxes, decay 0.05', {}),
                          ('interval, 128 sub-boxes', {'split': (3, 4, 2, 8, 5, 9, 10)}),
                          ('interval, decay 0.01', {'decay': 0.01})):
        t = time.perf_counter()
        found, _ = largest_proven_set(vehicle, gains, **options)
        semi = None if found is None else reach(np.eye(12), found.p)
        scale = 0.0 if found is None else float((found.half_widths / shape_x).max())
        row(name, 'yes', scale, semi, time.perf_counter() - t)
    rng = np.random.default_rng(0)
    rhs, _ = closed_loop(vehicle, gains, np.zeros(4))
    t = time.perf_counter()
    scale, semi = ceiling(lambda x: jacobian(rhs, x), a, shape_x, shape_x, args.points, rng)
    row('ceiling: exact remainder, state coordinates', 'no', scale, semi,
        time.perf_counter() - t)
    phi, jac_phi = error_coordinates(vehicle, gains, rhs)
    a_err = jac_phi(np.zeros(12))
    shape_err = np.abs(jacobian(phi, np.zeros(12))) @ shape_x
    t = time.perf_counter()
    scale, semi = ceiling(jac_phi, a_err, shape_err, shape_x, args.points, rng)
    row('ceiling: exact remainder, error coordinates', 'no', scale, semi,
        time.perf_counter() - t)
    g = vehicle.gravity
    spread = (gains.k_p * shape_x[2] + gains.k_d * shape_x[8]) / g
    print('\nthrust magnitude |T^d| / (m g) over the box at scale s: 1 +- '
          f'(k_p beta_z + k_d beta_vz) / g = 1 +- {spread:.3f} s')
    shipped, _ = largest_proven_set(vehicle, gains)
    iv = shipped.intervals
    print(f'shipped set: voltages over its box {iv.voltage_low.min():.4f}-'
          f'{iv.voltage_high.max():.4f} V')
    sampled = np.zeros((12, 12))
    for _ in range(args.points):
        x = rng.uniform(-1, 1, 12) * shipped.half_widths
        sampled = np.maximum(sampled, np.abs(jacobian(rhs, x) - a))
    print('roll and pitch acceleration rows, largest spread of J over the shipped box: '
          f'intervals {shipped.c[9:11].max():.4g}, at points {sampled[9:11].max():.4g}; '
          f'largest |A| there {np.abs(a[9:11]).max():.4g}')
    larger_sets(vehicle, gains)


def structure(vehicle, gains, a, shape_x, points) -> None:
    """What drives the spread of J over the box, and the polytope in T^d (module doc)."""
    import itertools

    import cvxpy as cp

    from derg_ros.design.proven_set import robust_lmi_blocks, robust_lmi_matrix

    rhs, _ = closed_loop(vehicle, gains, np.zeros(4))
    g, kp, kd = vehicle.gravity, gains.k_p, gains.k_d
    rng = np.random.default_rng(0)

    def accel(x):
        return np.array([-kp * x[0] - kd * x[6], -kp * x[1] - kd * x[7],
                         -kp * x[2] - kd * x[8]]) / g

    def quadratic(t):
        return np.concatenate([t, t * t, [t[0] * t[1], t[0] * t[2], t[1] * t[2]]])

    def left(features, spread):
        fit, *_ = np.linalg.lstsq(features, spread, rcond=None)
        return np.abs(spread - features @ fit).max() / np.abs(spread).max(), fit
    for scale in (0.04, 0.06, 0.08, 0.11, 0.15):
        half = scale * shape_x
        xs = np.array([rng.uniform(-1, 1, 12) * half for _ in range(points)])
        spread = np.array([jacobian(rhs, x) - a for x in xs]).reshape(points, -1)
        acc = np.array([accel(x) for x in xs])
        thrust = np.linalg.norm(acc + np.array([0.0, 0.0, 1.0]), axis=1) - 1.0
        by_thrust, _ = left(np.stack([thrust, 1.0 / (1.0 + thrust) - 1.0], 1), spread)
        by_accel, fit = left(np.array([quadratic(t) for t in acc]), spread)
        by_state, _ = left(xs, spread)
        rest = np.abs(spread - np.array([quadratic(t) for t in acc]) @ fit).max(0)
        q = cp.Variable((12, 12), symmetric=True)
        constraints = [q >> 1e-9 * np.eye(12), cp.diag(q) <= 1.0]
        for corner in itertools.product(*zip(acc.min(0), acc.max(0))):
            vertex = a + (quadratic(np.array(corner)) @ fit).reshape(12, 12)
            a_s, rows = robust_lmi_blocks(vertex, rest.reshape(12, 12), half)
            sigma = cp.Variable(len(rows), nonneg=True)
            m = robust_lmi_matrix(a_s, rows, q, sigma, decay=0.05, stack=cp.bmat)
            constraints.append(0.5 * (m + m.T) << 0)
        problem = cp.Problem(cp.Maximize(cp.log_det(q)), constraints)
        try:
            problem.solve(solver=cp.CLARABEL)
            feasible = problem.status in ('optimal', 'optimal_inaccurate')
        except cp.SolverError:
            feasible = False
        print(f'scale {scale}: spread of J up to {np.abs(spread).max():.3g}; left after a fit '
              f'on the thrust magnitude {by_thrust:.0%}, on T^d/(m g) - e3 (quadratic) '
              f'{by_accel:.0%}, on the state (linear) {by_state:.0%}; the polytope in '
              f'T^d with one quadratic V: {"feasible" if feasible else "infeasible"}')


def larger_sets(vehicle, gains) -> None:
    """Four fuzz scenarios (seeds 0-3, up to 2 agents) on sets of the shipped shape made
    larger: min Delta^s, the voltage range and the verdicts."""
    from dataclasses import replace

    import derg_ros.design.store as store
    from derg_ros.tools import fuzz, fuzz_scenarios

    solved = store.offline_design
    for divide in (1.0, 1e4, 1e5, 1e6):
        def larger(*a, divide=divide, **k):
            d = solved(*a, **k)
            return replace(d, proven=None if d.proven is None else d.proven / divide)
        store.offline_design = larger
        for seed in range(4):
            data = fuzz_scenarios.random_scenario(np.random.default_rng(seed), max_agents=2,
                                                  max_obstacles=2, duration=5.0,
                                                  certificate='proven')
            margins, found = fuzz.judge(data)
            print(f'P / {divide:g}, seed {seed} ({data["erg"]["dsm"]}): min Delta^s '
                  f'{margins["min_dsm_s"]:.3g}, U {margins["u_min"]:.3f}-'
                  f'{margins["u_max"]:.3f} V, violations {[v["kind"] for v in found]}')
    store.offline_design = solved


if __name__ == '__main__':
    main()
