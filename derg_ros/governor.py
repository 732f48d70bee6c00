"""The (distributed) explicit reference governor step, Algorithm 1 lines 6-37.

:func:`governor_step` maps (state, applied reference, desired reference, world,
neighbours) to the next applied reference by forward Euler on dv/dt = Delta(x, v) rho(v_N, r)
(20)-(21). It is pure and deterministic and broadcasts over leading axes (agents, worlds).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from derg_ros.config import ControlGains, ErgParams, VehicleParams
from derg_ros.control import Controller, pre_stabilizing_control
from derg_ros.design import ErgDesign, design_erg
from derg_ros.model import POS, VEL
from derg_ros.navigation import (
    NeighbourSet,
    admissible_goal,
    agent_constraints,
    obstacle_constraints,
    project_step,
    smoothed_direction,
    stack_constraints,
    wall_constraints,
)
from derg_ros.safety_margin import (
    attitude_margin,
    block_quadratic,
    dsm_agent,
    dsm_position_constraints,
    dsm_saturation_invariant,
    dsm_saturation_lyapunov,
    dsm_yaw,
    inner_loop_errors,
    inner_loop_margin,
    motor_margin,
    total_dsm,
)
from derg_ros.world import World


@dataclass(frozen=True)
class Governor:
    """Constants of one agent's governor: vehicle, PSC, tuning and the offline design."""

    vehicle: VehicleParams
    gains: ControlGains
    erg: ErgParams
    agent_constraints: bool = False
    """Enforce (37)-(38) and (64); true in swarm scenarios."""
    agents_are_cylinders: bool = True
    """Agents as vertical cylinders (Figs. 11-13) or spheres (Table 2)."""
    design: ErgDesign = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.design is None:
            object.__setattr__(self, 'design', design_erg(self.vehicle, self.gains, self.erg))
        object.__setattr__(self, 'controller', Controller(self.vehicle, self.gains))
        object.__setattr__(self, 'p_block', self.design.p[::3, ::3].copy())


class GovernorOutput(NamedTuple):
    """The new applied reference and every term that produced it, leading shape (...)."""

    v: np.ndarray
    """New applied reference [p^v (m, world), psi^v (rad)], (..., 4)."""
    delta: np.ndarray
    """Delta of (39), (...)."""
    delta_s: np.ndarray
    """Saturation DSM (47), (53) or (55), (...)."""
    delta_w: np.ndarray
    """Wall DSM (58), +inf without walls, (...)."""
    delta_o: np.ndarray
    """Obstacle DSM (61), +inf without obstacles, (...)."""
    delta_a: np.ndarray
    """Agent DSM (64), +inf when agent constraints are off, (...)."""
    delta_yaw: np.ndarray
    """Yaw DSM (56), (...)."""
    rho: np.ndarray
    """Navigation field (25) before the projection, (rho_p, rho_psi), (..., 4)."""
    voltages: np.ndarray
    """PSC motor voltages U_j for the current (x, v) [V], (..., 4)."""


def admissible_reference(r: np.ndarray, world: World, gov: Governor) -> np.ndarray:
    """r with its position replaced by :func:`admissible_goal` (the steady-state admissible
    point the NF attracts to, section 7.2); the yaw is kept. (..., 4)."""
    erg = gov.erg
    out = np.array(r, dtype=float, copy=True)
    out[..., :3] = admissible_goal(out[..., :3], world, gov.vehicle.radius, erg.walls,
                                   erg.obstacles)
    return out


def governor_step(x: np.ndarray, v: np.ndarray, r: np.ndarray, world: World, gov: Governor,
                  neighbours: NeighbourSet | None = None,
                  hold: np.ndarray | None = None, steps: int = 1,
                  goal_admissible: bool = False) -> GovernorOutput:
    """One D-ERG step, Algorithm 1.

    Parameters
    ----------
    x : (..., 12) measured state, eq. (4).
    v : (..., 4) current applied reference [p^v, psi^v].
    r : (..., 4) desired reference [p^r, psi^r]; a non-finite entry holds v (Delta = 0).
    world : walls and obstacles.
    gov : governor constants.
    neighbours : shared points of agents in range (needed when ``gov.agent_constraints``).
    hold : (...) True where v must be held (stale neighbour data, stale odometry).
    steps : the Euler step is ``steps`` x dt. The nodes pass 2 when their timer came one
        tick late (:mod:`derg_ros.pacing`), so v advances with the wall clock. The speed
        cap scales with it (the reference speed bound per second, which the stale-data
        margins rely on, is kept) and the projection keeps every static margin for any
        step length; Delta is evaluated once for the longer step, i.e. that step runs the
        governor at 250 Hz.
    goal_admissible : True when r already is :func:`admissible_reference` of the desired
        reference (callers whose goal changes rarely compute it once per change instead of
        once per step; the result is the same).

    Returns
    -------
    GovernorOutput.
    """
    erg, design, vehicle = gov.erg, gov.design, gov.vehicle
    finite = np.isfinite(r).all(axis=-1) & np.isfinite(x).all(axis=-1)
    if hold is not None:
        finite = finite & ~hold
    r = np.where(finite[..., None], r, v)  # bad input: hold (Delta = 0 below)
    p_v = v[..., :3]
    e = x[..., POS] - p_v
    e_dot = x[..., VEL]
    v_level = block_quadratic(gov.p_block, e, e_dot)                       # (16)

    # Dynamic safety margin, lines 23-32.
    bounds = erg.attitude_set
    need_u = erg.dsm == 'opt_inv' or erg.yaw_erg or bounds is not None
    psc = pre_stabilizing_control(x, v, gov.controller) if need_u else None
    voltages = psc.voltages if need_u else np.full(x.shape[:-1] + (4,), np.nan)
    u_lo, u_hi = vehicle.motor_voltage_min, vehicle.motor_voltage_max
    margin = motor_margin(voltages, u_lo, u_hi) if need_u else None
    if erg.dsm == 'trad_lyap':
        delta_s = dsm_saturation_lyapunov(v_level, design.gamma_trad, erg.kappa_s)   # (47)
    else:
        v_t = block_quadratic(design.p_t, e, e_dot)                           # (48)
        if erg.dsm == 'opt_lyap':
            delta_s = dsm_saturation_lyapunov(v_t, design.gamma_opt_lyap, erg.kappa_s)  # (53)
        else:
            delta_s = dsm_saturation_invariant(v_t, design.gamma_opt_inv, margin,
                                               erg.kappa_s)                  # (55)
    if bounds is not None:      # the inner loop's bounds and motor reserve, every strategy
        tilt, tilt_rate, yaw_error, yaw_rate = inner_loop_errors(x, v, psc.thrust_vector)
        inner = inner_loop_margin(margin, attitude_margin(
            tilt_error=tilt, tilt_rate=tilt_rate, yaw_error=yaw_error, yaw_rate=yaw_rate,
            bounds=bounds), bounds.motor_reserve)
        delta_s = np.minimum(delta_s, erg.kappa_s * inner)

    # Navigation field, lines 10-19.
    goal = r[..., :3] if goal_admissible else admissible_goal(
        r[..., :3], world, vehicle.radius, erg.walls, erg.obstacles)
    rho = smoothed_direction(goal - p_v, erg.eta)                            # (26)-(27)
    rho_w, cons_w = wall_constraints(p_v, world, vehicle.radius, erg.walls)   # (29)
    rho_o, cons_o = obstacle_constraints(p_v, world, vehicle.radius, erg.obstacles)  # (31)
    rho = rho + rho_w + rho_o
    delta_w = dsm_position_constraints(cons_w.clearance, v_level, design.position_gain,
                                       erg.walls.kappa)                      # (57)-(58)
    delta_o = dsm_position_constraints(cons_o.clearance, v_level, design.position_gain,
                                       erg.obstacles.kappa)                  # (60)-(61)
    parts = [cons_w, cons_o]
    if gov.agent_constraints:
        delta_a = dsm_agent(design.gamma_agent, v_level, erg.agents.kappa)   # (64)
        if neighbours is not None:
            rho_a, cons_a = agent_constraints(p_v, neighbours, vehicle.radius, erg.s_a,
                                              erg.agents, cylinder=gov.agents_are_cylinders)
            rho = rho + rho_a                                                # (34)-(36)
            parts.append(cons_a)
    else:
        delta_a = np.full(v_level.shape, np.inf)
    delta = total_dsm(delta_s, delta_w, delta_o, delta_a)                   # (39)
    if erg.constant_delta is not None:                  # NF-only baseline, section 8.5
        delta = np.full(delta.shape, erg.constant_delta)

    delta = np.where(finite, delta, 0.0)
    rho = np.where(finite[..., None], rho, 0.0)

    # Lines 20-21 (projection at the static margins) and 34-36 (scale and integrate).
    h = steps * erg.dt
    step = project_step(delta[..., None] * rho * h, stack_constraints(parts))
    # Scaling a step down keeps every projected half-space n^T s >= -b (b >= 0) satisfied.
    length = np.sqrt(np.einsum('...k,...k->...', step, step))
    cap = erg.reference_speed_max * h
    step = step * np.minimum(1.0, cap / np.maximum(length, 1e-300))[..., None]
    v_new = np.empty_like(v)
    v_new[..., :3] = p_v + step
    if erg.yaw_erg:
        yaw_margin = margin if bounds is None else inner
        delta_yaw = np.where(finite, dsm_yaw(yaw_margin, erg.kappa_s_yaw), 0.0)
        rho_yaw = smoothed_direction((r[..., 3:] - v[..., 3:]), erg.eta_psi)[..., 0]
        rho_yaw = np.where(finite, rho_yaw, 0.0)
        v_new[..., 3] = v[..., 3] + delta_yaw * rho_yaw * h
    else:
        delta_yaw = np.full(delta.shape, np.inf)
        rho_yaw = np.zeros(delta.shape)
        v_new[..., 3] = np.where(finite, r[..., 3], v[..., 3])
    return GovernorOutput(v_new, delta, delta_s, delta_w, delta_o, delta_a, delta_yaw,
                          np.concatenate([rho, rho_yaw[..., None]], axis=-1), voltages)
