"""Simulation checks of the offline design: start on a level set's boundary, hold v.

Used by the tests and by ``derg_design --verify``: a threshold is only trusted if the full
12-state model, started on the boundary of its certified set with the reference held,
keeps the commanded thrust within [T_min, T_max].
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from derg_ros.core.control import (
    Controller,
    desired_attitude,
    desired_thrust_vector,
    pre_stabilizing_control,
)
from derg_ros.core.model import ATT, OMEGA, STATE_DIM, rk4_step
from derg_ros.core.params import AttitudeSet, ErgDesign
from derg_ros.core.rotation import euler_from_rotation
from derg_ros.core.safety_margin import block_quadratic_rows, motor_margin_rows


def boundary_states(block: np.ndarray, gamma: float, n: int, rng: np.random.Generator,
                    ctrl: Controller, *, thrust_cap: float | None = None) -> np.ndarray:
    """States with V = [e; e_dot]^T (block kron I) [e; e_dot] = gamma around p^v = 0.

    The attitude is the PSC's target R^d and omega = 0 (the ideal inner loop that the
    outer-loop design assumes). With ``thrust_cap``, points with a commanded thrust above it
    are dropped (the invariant set (54) excludes them). Returns (n', 12).
    """
    w = rng.normal(size=(n, 6))
    level = block_quadratic_rows(block, w[:, :3], w[:, 3:])
    z = w * np.sqrt(gamma / level)[:, None]
    x = np.zeros((n, STATE_DIM))
    x[:, 0:3] = z[:, :3]
    x[:, 6:9] = z[:, 3:]
    td = desired_thrust_vector(x[:, 0:3], x[:, 6:9], np.zeros((n, 3)), ctrl.vehicle,
                               ctrl.gains)
    x[:, ATT] = euler_from_rotation(desired_attitude(td, np.zeros(n)))
    if thrust_cap is not None:
        x = x[np.linalg.norm(td, axis=-1) <= thrust_cap]
    return x


def held_reference_thrust(x0: np.ndarray, ctrl: Controller, *, duration: float = 3.0,
                          dt: float = 0.002) -> tuple[np.ndarray, np.ndarray]:
    """Simulate with v = 0 held; return the (min, max) commanded thrust per start [N]."""
    v = np.zeros(x0.shape[:-1] + (4,))
    x = x0.copy()
    t_min = np.full(x0.shape[:-1], np.inf)
    t_max = np.full(x0.shape[:-1], -np.inf)
    for _ in range(int(round(duration / dt))):
        out = pre_stabilizing_control(x, v, ctrl)
        t_min = np.minimum(t_min, out.thrust)
        t_max = np.maximum(t_max, out.thrust)
        x = rk4_step(x, out.voltages, dt, ctrl.vehicle, ctrl.mixer)
    return t_min, t_max


def verify_design(design: ErgDesign, ctrl: Controller, *, n: int = 200,
                  seed: int = 0) -> dict[str, dict[str, float]]:
    """Boundary simulations for the three saturation sets; worst thrusts per set."""
    rng = np.random.default_rng(seed)
    t_lo, t_hi = design.thrust_limits
    p_block = design.p[::3, ::3]
    sets = {
        'trad_lyap': boundary_states(p_block, min(design.gamma_trad), n, rng, ctrl),
        'opt_lyap': boundary_states(design.p_t, min(design.gamma_opt_lyap), n, rng, ctrl),
        'opt_inv': boundary_states(design.p_t, min(design.gamma_opt_inv), n, rng, ctrl,
                                   thrust_cap=t_hi),
    }
    report = {}
    for name, x0 in sets.items():
        lo, hi = held_reference_thrust(x0, ctrl)
        report[name] = {'starts': int(x0.shape[0]), 'thrust_min': float(lo.min()),
                        'thrust_max': float(hi.max()), 'limit_min': t_lo, 'limit_max': t_hi}
    return report


def certified_set_states(*, block: np.ndarray, gamma: float, bounds: AttitudeSet, n: int,
                         rng: np.random.Generator, ctrl: Controller) -> np.ndarray:
    """States of the certified saturation set around p^v = 0, psi^v = 0, weighted to its
    boundary: V (block) between 0.6 and 1 times ``gamma`` (half of them on V = gamma); a
    tilt from the PSC's R^d about a random horizontal axis, a yaw error, a tilt rate and a
    yaw rate each between 0.6 and 1 times its bound, signs at random. Returns (n, 12)."""
    w = rng.normal(size=(n, 6))
    scale = np.where(rng.random(n) < 0.5, 1.0, rng.uniform(0.6, 1.0, n))
    z = w * np.sqrt(gamma * scale / block_quadratic_rows(block, w[:, :3], w[:, 3:]))[:, None]
    x = np.zeros((n, STATE_DIM))
    x[:, 0:3], x[:, 6:9] = z[:, :3], z[:, 3:]
    td = desired_thrust_vector(x[:, 0:3], x[:, 6:9], np.zeros((n, 3)), ctrl.vehicle,
                               ctrl.gains)

    def part(bound: float) -> np.ndarray:
        return bound * rng.uniform(0.6, 1.0, n) * rng.choice([-1.0, 1.0], n)

    phase = rng.uniform(0.0, 2.0 * np.pi, n)
    tilt_axis = np.stack([np.cos(phase), np.sin(phase), np.zeros(n)], axis=-1)
    yaw_axis = np.tile([0.0, 0.0, 1.0], (n, 1))
    tilt = Rotation.from_rotvec(tilt_axis * part(bounds.tilt_error)[:, None]).as_matrix()
    yaw = Rotation.from_rotvec(yaw_axis * part(bounds.yaw_error)[:, None]).as_matrix()
    r = desired_attitude(td, np.zeros(n)) @ tilt @ yaw
    x[:, ATT] = euler_from_rotation(r)
    phase = rng.uniform(0.0, 2.0 * np.pi, n)
    rate = np.abs(part(bounds.tilt_rate))
    x[:, OMEGA] = np.stack([rate * np.cos(phase), rate * np.sin(phase),
                            part(bounds.yaw_rate)], axis=-1)
    return x


def held_reference_voltages(x0: np.ndarray, ctrl: Controller, *, duration: float = 2.0,
                            dt: float = 0.002) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Simulate the full 12-state loop with v = 0 held: (motor margin at the start (n,),
    lowest and highest commanded U_j along the way (n,) [V])."""
    v = np.zeros(x0.shape[:-1] + (4,))
    x = x0.copy()
    vehicle = ctrl.vehicle
    start = None
    u_lo = np.full(x0.shape[:-1], np.inf)
    u_hi = np.full(x0.shape[:-1], -np.inf)
    for _ in range(int(round(duration / dt))):
        u = pre_stabilizing_control(x, v, ctrl).voltages
        if start is None:
            start = motor_margin_rows(u, vehicle.motor_voltage_min, vehicle.motor_voltage_max)
        u_lo = np.minimum(u_lo, u.min(axis=-1))
        u_hi = np.maximum(u_hi, u.max(axis=-1))
        x = rk4_step(x, u, dt, vehicle, ctrl.mixer)
    return start, u_lo, u_hi


def certify_saturation_set(design: ErgDesign, ctrl: Controller, bounds: AttitudeSet, *,
                           strategy: str, n: int = 2000, seed: int = 0,
                           duration: float = 2.0) -> dict[str, float]:
    """The check behind the saturation DSM with the inner-loop bounds: from states of
    :func:`certified_set_states` (Gamma and P or P_T of ``strategy``), with the reference
    held, the commanded motor voltages must stay in [U_min, U_max] for ``duration`` [s].
    Every strategy's set also asks the motor margin to be positive at the start (as (55)
    does; the saturation DSM takes it for all three), so only those starts count.
    Returns the starts, those in the set, how many left the
    limits and the extreme voltages."""
    block, gamma = {'trad_lyap': (design.p[::3, ::3], design.gamma_trad),
                    'opt_lyap': (design.p_t, design.gamma_opt_lyap),
                    'opt_inv': (design.p_t, design.gamma_opt_inv)}[strategy]
    x0 = certified_set_states(block=block, gamma=min(gamma), bounds=bounds, n=n,
                              rng=np.random.default_rng(seed), ctrl=ctrl)
    start, u_lo, u_hi = held_reference_voltages(x0, ctrl, duration=duration)
    inside = start > 0.0
    vehicle = ctrl.vehicle
    left = inside & ((u_lo < vehicle.motor_voltage_min) | (u_hi > vehicle.motor_voltage_max))
    return {'strategy': strategy, 'starts': n, 'in_set': int(inside.sum()),
            'left_limits': int(left.sum()),
            'u_min': float(u_lo[inside].min()) if inside.any() else float('nan'),
            'u_max': float(u_hi[inside].max()) if inside.any() else float('nan'),
            'limit_min': vehicle.motor_voltage_min, 'limit_max': vehicle.motor_voltage_max}
