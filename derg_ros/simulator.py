"""Offline closed-loop simulator: governor (Algorithm 1) -> PSC (12)-(15) -> physics (3).

Per period dt (500 Hz): read r(t); one governor step gives v; the PSC turns (x, v) into
motor voltages; RK4 integrates the clamped-voltage physics over dt. The same core functions
run in the ROS nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from derg_ros.control import pre_stabilizing_control
from derg_ros.governor import Governor, governor_step
from derg_ros.model import ATT, hover_state, rk4_step, tilt_angle
from derg_ros.navigation import NeighbourSet
from derg_ros.scenario import Scenario

UNSTABLE_TILT = np.deg2rad(60.0)
"""An agent whose tilt exceeds 60 deg is counted unstable (the Crazyflie firmware's tumble
detector cuts the motors at about this attitude)."""
UNSTABLE_SPEED = 10.0
"""An agent faster than 10 m/s [m/s] is counted unstable: four times the paper's fastest
governed flight (2.4 m/s), reached only by a vehicle that has lost control (for example a
runaway climb with all four motors saturated, which leaves no torque authority)."""
CRASH_TILT = np.deg2rad(85.0)
"""Past 85 deg the agent is frozen: it has flipped, and ZYX Euler angles near 90 deg pitch
are singular."""


@dataclass
class SimResult:
    """Recorded trajectories, every governor period. Shapes: T steps, N agents."""

    t: np.ndarray
    """Time [s], (T,)."""
    x: np.ndarray
    """State at t, (T, N, 12)."""
    v: np.ndarray
    """Applied reference used over [t, t + dt), (T, N, 4)."""
    r: np.ndarray
    """Desired reference at t, (T, N, 4)."""
    voltages: np.ndarray
    """Commanded (unclamped) motor voltages [V], (T, N, 4)."""
    thrust: np.ndarray
    """Commanded total thrust [N], (T, N)."""
    delta: dict[str, np.ndarray]
    """DSM terms delta, delta_s, delta_w, delta_o, delta_a, delta_yaw, each (T, N)."""
    unstable: np.ndarray
    """Per agent, tilt ever above :data:`UNSTABLE_TILT`, speed above :data:`UNSTABLE_SPEED`
    or a non-finite state, (N,)."""
    crashed: np.ndarray
    """Per agent, frozen after flipping, (N,)."""


def distributed_neighbours(p_v: np.ndarray, radius: float) -> NeighbourSet:
    """Every other agent's p^v, fresh (the distributed policy with an ideal radio).

    p_v is (N, 3); returns points (N, N-1, 3). The communication radius is applied by the
    caller through the valid mask; here every agent is a neighbour.
    """
    n = p_v.shape[0]
    if n < 2:
        return NeighbourSet(np.zeros((n, 0, 3)), np.zeros((n, 0), dtype=bool))
    idx = np.array([[k for k in range(n) if k != i] for i in range(n)])
    return NeighbourSet(p_v[idx], np.ones(idx.shape, dtype=bool))


def simulate(scenario: Scenario, governor: Governor | None = None) -> SimResult:
    """Run a scenario in closed loop; ``scenario.governor = False`` applies v = r."""
    n = scenario.n_agents
    gov = governor or Governor(scenario.vehicle, scenario.gains, scenario.erg,
                               agent_constraints=n > 1)
    dt = scenario.erg.dt
    steps = int(round(scenario.duration / dt))
    v = scenario.initial_references()
    x = hover_state(v[:, :3], v[:, 3])
    rec = {k: np.empty((steps, n) + s) for k, s in
           (('x', (12,)), ('v', (4,)), ('r', (4,)), ('u', (4,)), ('thrust', ()))}
    keys = ('delta', 'delta_s', 'delta_w', 'delta_o', 'delta_a', 'delta_yaw')
    deltas = {k: np.full((steps, n), np.nan) for k in keys}
    switch_times = scenario.goal_times()
    r = scenario.reference_at(0.0)
    unstable = np.zeros(n, dtype=bool)
    crashed = np.zeros(n, dtype=bool)
    for k in range(steps):
        t = k * dt
        if np.any(np.abs(switch_times - t) < 0.5 * dt):
            r = scenario.reference_at(t)
        if scenario.governor:
            neighbours = distributed_neighbours(v[:, :3], scenario.vehicle.radius)
            out = governor_step(x, v, r, scenario.world, gov, neighbours)
            v = np.where(crashed[:, None], v, out.v)
            for key in keys:
                deltas[key][k] = getattr(out, key)
        else:
            v = r.copy()
        ctrl = pre_stabilizing_control(x, v, gov.controller)
        rec['x'][k], rec['v'][k], rec['r'][k] = x, v, r
        rec['u'][k], rec['thrust'][k] = ctrl.voltages, ctrl.thrust
        x_next = rk4_step(x, ctrl.voltages, dt, scenario.vehicle, gov.controller.mixer)
        tilt = tilt_angle(x_next[:, ATT])
        bad = ~np.all(np.isfinite(x_next), axis=-1)
        speed = np.linalg.norm(x_next[:, 6:9], axis=-1)
        unstable |= bad | (tilt > UNSTABLE_TILT) | (speed > UNSTABLE_SPEED)
        crashed |= bad | (tilt > CRASH_TILT)
        x = np.where(crashed[:, None], x, x_next)
    return SimResult(np.arange(steps) * dt, rec['x'], rec['v'], rec['r'], rec['u'],
                     rec['thrust'], deltas, unstable, crashed)
