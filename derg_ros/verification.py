"""Simulation checks of the offline design: start on a level set's boundary, hold v.

Used by the tests and by ``derg_design --verify``: a threshold is only trusted if the full
12-state model, started on the boundary of its certified set with the reference held,
keeps the commanded thrust within [T_min, T_max].
"""

from __future__ import annotations

import numpy as np

from derg_ros.control import (
    Controller,
    desired_attitude,
    desired_thrust_vector,
    pre_stabilizing_control,
)
from derg_ros.design import ErgDesign
from derg_ros.model import ATT, STATE_DIM, euler_from_rotation, rk4_step
from derg_ros.safety_margin import block_quadratic


def boundary_states(block: np.ndarray, gamma: float, n: int, rng: np.random.Generator,
                    ctrl: Controller, *, thrust_cap: float | None = None) -> np.ndarray:
    """States with V = [e; e_dot]^T (block kron I) [e; e_dot] = gamma around p^v = 0.

    The attitude is the PSC's target R^d and omega = 0 (the ideal inner loop that the
    outer-loop design assumes). With ``thrust_cap``, points with a commanded thrust above it
    are dropped (the invariant set (54) excludes them). Returns (n', 12).
    """
    w = rng.normal(size=(n, 6))
    level = block_quadratic(block, w[:, :3], w[:, 3:])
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
