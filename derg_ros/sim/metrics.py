"""Summary figures of a simulated run: what ``summary.json`` reports per agent."""

from __future__ import annotations

import math

import numpy as np

from derg_ros.config.scenario import Scenario
from derg_ros.core.model import ATT, POS, VEL
from derg_ros.core.rotation import tilt_angle
from derg_ros.core.verdicts import CRITERIA, REST_WINDOW, at_rest, collided, stuck
from derg_ros.core.world import obstacle_clearance, wall_clearance
from derg_ros.sim.simulator import SimResult

SETTLING_BAND = 0.02
SETTLING_MIN_STEP = 1e-6
"""A segment whose step is shorter than this [m] is a zero step: its settling and reach
times are 0 (a band of 2% of a step of rounding noise would make them rounding noise)."""
"""Settling band: 2% of the step size."""


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def settling_times(t: np.ndarray, p: np.ndarray, scenario: Scenario, agent: int,
                   first_entry: bool = False) -> list[float]:
    """2% settling time after each goal switch of one agent [s].

    For the segment [t_s, t_e) between switches, the final value is the goal when it is
    admissible, p(t_e) otherwise, and also p(t_e) when p(t_e) rests within eta of an admissible
    goal (the NF's rest tolerance: near a wall or a neighbour the repulsion balances the
    smoothed attraction (27) up to eta away from the goal; an agent that ends farther away
    never settles). The step size is ||final - p(t_s)||. The settling time is
    the last instant the error exceeds 2% of the step, minus t_s (0 for a step shorter than
    :data:`SETTLING_MIN_STEP`, as for an agent that is already at its goal).
    With ``first_entry`` it is instead the first instant the error is inside the band (the
    time to reach the goal, blind to a later overshoot).
    """
    spec = scenario.agents[agent]
    out = []
    for j, goal in enumerate(spec.goals):
        t_end = spec.goals[j + 1].t if j + 1 < len(spec.goals) else t[-1] + (t[1] - t[0])
        seg = (t >= goal.t) & (t < t_end)
        if not np.any(seg):
            continue
        ps = p[seg]
        rests_near = float(np.linalg.norm(ps[-1] - goal.position)) <= scenario.erg.eta
        final = goal.position if goal.admissible and not rests_near else ps[-1]
        step = float(np.linalg.norm(final - ps[0]))
        if step < SETTLING_MIN_STEP:
            out.append(0.0)
            continue
        band = SETTLING_BAND * step
        err = np.linalg.norm(ps - final, axis=-1)
        if first_entry:
            inside = np.nonzero(err <= band)[0]
            out.append(float(t[seg][inside[0]] - goal.t) if inside.size else math.inf)
            continue
        outside = np.nonzero(err > band)[0]
        if outside.size == 0:
            out.append(0.0)
        else:
            out.append(float(t[seg][outside[-1]] - goal.t + (t[1] - t[0])))
    return out


def voltage_limits(result: SimResult, scenario: Scenario) -> tuple[float, float]:
    """[U_min, U_max] [V] of the vehicles flown: the plant's (``result.u_limits``) or the
    scenario's vehicle."""
    if result.u_limits is not None:
        return result.u_limits
    return (scenario.vehicle.motor_voltage_min, scenario.vehicle.motor_voltage_max)


def agent_summary(result: SimResult, scenario: Scenario, agent: int) -> dict:
    """Per-agent figures for summary.json."""
    x = result.x[:, agent]
    p = x[:, POS]
    speed = np.linalg.norm(x[:, VEL], axis=-1)
    radius = scenario.vehicle.radius
    wc = wall_clearance(p, scenario.world, radius)
    oc = obstacle_clearance(p, scenario.world, radius)
    terms = np.stack([result.delta[k][:, agent] for k in
                      ('dsm_s', 'dsm_w', 'dsm_o', 'dsm_a')])
    raw_dsm = np.min(terms, axis=0)
    settle = settling_times(result.t, p, scenario, agent)
    z_floor = min(float(p[0, 2]), float(np.min(result.r[:, agent, 2])))
    final_error = float(np.linalg.norm(p[-1] - result.r[-1, agent, :3]))
    u_limits = voltage_limits(result, scenario)
    return {
        'id': scenario.agents[agent].id,
        'peak_speed': float(speed.max()),
        'settling_time': max(settle) if settle else 0.0,
        'settling_times': settle,
        'reach_times': settling_times(result.t, p, scenario, agent, first_entry=True),
        'min_dsm': (_finite_or_none(float(np.nanmin(raw_dsm)))
                    if np.any(np.isfinite(raw_dsm)) else None),
        'u_min': float(result.voltages[:, agent].min()),
        'u_max': float(result.voltages[:, agent].max()),
        'min_wall_clearance': float(wc.min()) if wc.size else None,
        'min_obstacle_clearance': float(oc.min()) if oc.size else None,
        'final_error': final_error,
        'late_speed': (float(np.nanmax(speed[result.t >= result.t[-1] - REST_WINDOW]))
                       if len(speed) else 0.0),
        'unstable': bool(result.unstable[agent]),
        'crashed': bool(result.crashed[agent]),
        'peak_tilt_deg': float(np.rad2deg(tilt_angle(x[:, ATT]).max())),
        'altitude_lost': max(0.0, z_floor - float(p[:, 2].min())),
        'thrust_max': float(result.thrust[:, agent].max()),
        'thrust_min': float(result.thrust[:, agent].min()),
        'saturated_fraction': float(np.mean(np.any(
            (result.voltages[:, agent] > u_limits[1])
            | (result.voltages[:, agent] < u_limits[0]), axis=-1))),
        'recovered': bool(not result.unstable[agent] and final_error < 0.05),
    }


def swarm_summary(result: SimResult, scenario: Scenario, agents: list[dict]) -> dict:
    """Swarm-level keys: min_pair_distance, collisions (steps with a collision, agent pair,
    obstacle or wall: :func:`~derg_ros.core.verdicts.collided`), max_settling_time, deadlocks
    (agents at rest short of their goals) and the agents short of them still moving."""
    radius = scenario.vehicle.radius
    pair = result.pair_distance
    p = result.x[..., POS]

    def nearest(clearance: np.ndarray) -> np.ndarray:             # (T, N, K) -> (T,)
        return (clearance.min(axis=(-1, -2)) if clearance.size
                else np.full(len(result.t), np.inf))

    collision_steps = int(np.sum(collided(
        pair=pair, obstacle=nearest(obstacle_clearance(p, scenario.world, radius)),
        wall=nearest(wall_clearance(p, scenario.world, radius)), radius=radius)))
    last_goals = [a.goals[-1] if a.goals else None for a in scenario.agents]
    short = stuck(np.array([a['final_error'] for a in agents]),
                  np.array([a['unstable'] for a in agents], dtype=bool))
    resting = at_rest(np.array([a['late_speed'] for a in agents]))
    judged = [(a['id'], rest) for a, g, k, rest in zip(agents, last_goals, short, resting)
              if g is not None and g.admissible and k]
    stuck_ids = [i for i, rest in judged if rest]
    return {
        'min_pair_distance': _finite_or_none(float(pair.min())) if pair.size else None,
        'collisions': collision_steps,
        'max_settling_time': max((a['settling_time'] for a in agents), default=0.0),
        'deadlocks': len(stuck_ids),
        'deadlocked_agents': stuck_ids,
        'moving_short_of_goal': [i for i, rest in judged if not rest],
        'held_fraction': float(result.held.mean()),
        'policy': scenario.radio.policy,
        'filter': scenario.reference_filter.name,
    }


def summarize(result: SimResult, scenario: Scenario) -> dict:
    """The content of summary.json."""
    agents = [agent_summary(result, scenario, i) for i in range(scenario.n_agents)]
    return {
        'scenario': scenario.name,
        'plant': result.plant,
        'plant_voltage_limits': list(voltage_limits(result, scenario)),
        'dsm': scenario.erg.dsm if scenario.governor else None,
        'governor': scenario.governor,
        'yaw_erg': scenario.erg.yaw_erg,
        'kappa_s': scenario.erg.kappa_s,
        'duration': scenario.duration,
        'dt': scenario.erg.dt,
        'unstable_criterion': CRITERIA['instability'],
        'collision_criterion': CRITERIA['collision'],
        'deadlock_criterion': CRITERIA['deadlock'] + ' (an admissible last goal)',
        **swarm_summary(result, scenario, agents),
        'agents': agents,
    }
