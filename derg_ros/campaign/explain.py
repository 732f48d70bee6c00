"""``derg_campaign explain``: one run replayed with every step recorded, and why its stuck
agents are stuck and how its unstable ones became unstable."""

from __future__ import annotations

import numpy as np

from derg_ros.campaign.paper import CampaignParams
from derg_ros.campaign.runner import closed_loop, prepare_chunk, run_verdicts, stuck_agents
from derg_ros.core.admissible import admissible_reference
from derg_ros.core.governor_constants import Governor
from derg_ros.core.instability import unstable_along
from derg_ros.core.model import ATT, VEL
from derg_ros.core.navigation import NeighbourSet, navigation_terms
from derg_ros.core.rotation import tilt_angle
from derg_ros.core.verdicts import CRASH_TILT, DEADLOCK_ERROR
from derg_ros.core.world import World, norm
from derg_ros.radio.link import default_radius


def explain_run(setting: str, cell: tuple[int, int], seed: int,
                params: CampaignParams) -> dict:
    """Replay one campaign run with every step recorded and say why each stuck agent is
    stuck: its error, speed and motion over the last second, the NF terms (26)-(36) at its
    final p^v (neighbours' final p^v, fresh), the DSM Delta of its last step, whether it
    holds p^v for stale neighbour data (:mod:`derg_ros.radio.channel`), and the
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
    for i in np.flatnonzero(stuck_agents(stats)[0]):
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
            'speed': float(speed[i]), 'late_speed': float(stats.late_speed[0, i]),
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
    instability criterion (:func:`~derg_ros.core.instability.unstable_now`) first held, the largest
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
