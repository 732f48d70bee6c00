"""Scenario files: vehicle, ERG tuning, world, agents and their timed goals.

See ``config/scenarios/fig8.yaml`` for the annotated format.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from derg_ros.config.files import check_file_version, load_yaml
from derg_ros.config.radio_wand import parse_radio, parse_wand
from derg_ros.config.vehicle import load_vehicle_config
from derg_ros.core.checks import (
    ConfigError,
    check_float,
    check_vector,
    read_bool,
    read_choice,
    read_float,
)
from derg_ros.core.param_parsers import parse_erg
from derg_ros.core.params import FILTERS, ControlGains, ErgParams, FilterParams, VehicleParams
from derg_ros.core.teleop import WandPath, formation_references
from derg_ros.core.world import World, obstacle_clearance, pack_world, parse_world, wall_clearance
from derg_ros.radio.link import RadioParams


@dataclass(frozen=True)
class Goal:
    """Desired reference r = (p^r, psi^r) from time ``t`` on."""

    t: float
    """Time [s] from which the goal applies."""
    position: np.ndarray
    """p^r [m; world], (3,)."""
    yaw: float
    """psi^r [rad]."""
    admissible: bool = True
    """False marks a deliberately steady-state inadmissible goal (Fig. 10's stars)."""


@dataclass(frozen=True)
class AgentSpec:
    """One agent: id, initial hover pose and goal schedule."""

    id: int
    start: np.ndarray
    """Initial hover position [m; world], (3,)."""
    start_yaw: float
    goals: tuple[Goal, ...]
    offset: np.ndarray | None = None
    """Formation offset d_i from the wand [m; world] in teleop mode, (3,)."""


@dataclass(frozen=True)
class Scenario:
    """A whole experiment."""

    name: str
    vehicle: VehicleParams
    gains: ControlGains
    erg: ErgParams
    world: World
    agents: tuple[AgentSpec, ...]
    duration: float
    """Simulated time [s]."""
    governor: bool = True
    """False applies v = r (no ERG): shows what the governor prevents."""
    radio: RadioParams = RadioParams()
    """Neighbour data delivery (policy, rate, delay, loss, radius)."""
    agents_are_cylinders: bool = True
    """Agents as vertical cylinders (xy distance, Figs. 11-12) or spheres."""
    wand: WandPath | None = None
    """Scripted wand (Fig. 11): every agent follows it at its ``offset``; goals are unused."""
    face_wand: bool = True
    """In teleop, each agent yaws towards the wand."""
    reference_filter: FilterParams = FilterParams()
    """The agents' reference filter (``filter:`` in the file, ``--filter``): the D-ERG by
    default; a filter that shares positions (BVC) sets the radio's policy to
    decentralized."""

    @property
    def n_agents(self) -> int:
        """Number of agents N."""
        return len(self.agents)

    def initial_references(self) -> np.ndarray:
        """v(0) = hover pose of each agent, (N, 4)."""
        return np.array([[*a.start, a.start_yaw] for a in self.agents])

    def goal_times(self) -> np.ndarray:
        """Sorted, unique times [s] at which r changes (goal switches, or wand samples)."""
        if self.wand is not None:
            return self.wand.sample_times(self.duration)
        return np.unique([g.t for a in self.agents for g in a.goals])

    def reference_at(self, t: float) -> np.ndarray:
        """r(t) of every agent, (N, 4): the latest goal with goal.t <= t, else the start; in
        teleop, the formation slot around the wand (section 8.4.1)."""
        if self.wand is not None:
            offsets = np.array([a.offset for a in self.agents])
            return formation_references(self.wand.position_at(t), offsets, self.face_wand)
        out = self.initial_references()
        for i, agent in enumerate(self.agents):
            for goal in agent.goals:
                if goal.t <= t + 1e-12:
                    out[i, :3] = goal.position
                    out[i, 3] = goal.yaw
        return out


def _read_yaw(data: dict, key: str, path: str, yaw_erg: bool) -> float:
    """Yaw [rad] from ``key`` or ``key_deg``; ``key_no_erg_deg`` wins when yaw_erg is off."""
    for name, scale in ((f'{key}_no_erg_deg', np.pi / 180.0), (f'{key}_deg', np.pi / 180.0),
                        (key, 1.0)):
        if name in data and (yaw_erg is False or 'no_erg' not in name):
            return check_float(data[name], f'{path}.{name}') * scale
    return 0.0


def _parse_goal(data: Any, path: str, yaw_erg: bool) -> Goal:
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping with t, position and yaw')
    if 'position' not in data:
        raise ConfigError(f'{path}.position: missing required field')
    return Goal(read_float(data, 't', path, ge=0.0),
                check_vector(data['position'], f'{path}.position'),
                _read_yaw(data, 'yaw', path, yaw_erg),
                read_bool(data, 'admissible', path, default=True))


def parse_scenario(data: dict, base_dir: Path, *, dsm: str | None = None,
                   yaw_erg: bool | None = None, governor: bool = True,
                   policy: str | None = None,
                   reference_filter: str | None = None,
                   admissibility: bool = True) -> Scenario:
    """Validate a scenario mapping; vehicle files are resolved relative to ``base_dir``.
    ``reference_filter`` overrides the file's ``filter`` (a name of
    :data:`~derg_ros.core.params.FILTERS`). ``admissibility`` False leaves
    :func:`check_scenario_admissible` (compiled clearances) to the caller: a node refuses
    its parameters first, before any kernel runs."""
    if 'agents' not in data:
        raise ConfigError('agents: missing required field (is this a scenario file?)')
    check_file_version(data, 'scenario')
    vehicle_file = data.get('vehicle_config', '../crazyflie.yaml')
    if not isinstance(vehicle_file, str):
        raise ConfigError(f'vehicle_config: expected a path, got {vehicle_file!r}')
    vehicle, gains = load_vehicle_config(base_dir / vehicle_file)
    erg = parse_erg(data.get('erg', {}) or {}, 'erg', dsm=dsm, yaw_erg=yaw_erg)
    world = parse_world(data.get('world'), 'world')
    wand, face_wand = parse_wand(data.get('wand'))
    agents_node = data.get('agents')
    if not isinstance(agents_node, list) or not agents_node:
        raise ConfigError('agents: expected a non-empty list')
    agents = []
    for i, node in enumerate(agents_node):
        path = f'agents[{i}]'
        if not isinstance(node, dict):
            raise ConfigError(f'{path}: expected a mapping')
        agent_id = node.get('id', i + 1)
        if isinstance(agent_id, bool) or not isinstance(agent_id, int) or agent_id < 0:
            raise ConfigError(f'{path}.id: expected a non-negative integer, got {agent_id!r}')
        goals_node = node.get('goals', []) or []
        if not isinstance(goals_node, list):
            raise ConfigError(f'{path}.goals: expected a list')
        goals = tuple(sorted((_parse_goal(g, f'{path}.goals[{j}]', erg.yaw_erg)
                              for j, g in enumerate(goals_node)), key=lambda g: g.t))
        offset = None
        if wand is not None:
            if 'offset' not in node:
                raise ConfigError(f'{path}.offset: missing (required with a wand)')
            if goals:
                raise ConfigError(f'{path}.goals: a teleop agent follows the wand; remove goals')
            offset = check_vector(node['offset'], f'{path}.offset')
            slot = formation_references(wand.position_at(0.0), offset[None], face_wand)[0]
            node = {'start': slot[:3].tolist(), 'start_yaw': float(slot[3]), **node}
        if 'start' not in node:
            raise ConfigError(f'{path}.start: missing required field')
        agents.append(AgentSpec(agent_id, check_vector(node['start'], f'{path}.start'),
                                _read_yaw(node, 'start_yaw', path, erg.yaw_erg), goals,
                                offset))
    ids = [a.id for a in agents]
    if len(set(ids)) != len(ids):
        raise ConfigError(f'agents: duplicate ids {sorted({i for i in ids if ids.count(i) > 1})}')
    name = reference_filter or read_choice(data, 'filter', FILTERS, '', default='derg')
    scenario = Scenario(
        name=str(data.get('name', 'scenario')), vehicle=vehicle, gains=gains, erg=erg,
        world=world, agents=tuple(agents),
        duration=read_float(data, 'duration', '', gt=0.0), governor=governor,
        radio=parse_radio(data.get('radio'), policy=policy),
        agents_are_cylinders=read_choice(data, 'agent_shape', ('cylinder', 'sphere'), '',
                                         default='cylinder') == 'cylinder',
        wand=wand, face_wand=face_wand)
    scenario = scenario_with_filter(scenario, name)
    if admissibility:
        check_scenario_admissible(scenario)
    return scenario


def scenario_with_filter(scenario: Scenario, name: str, *, what: str = '--filter'
                         ) -> Scenario:
    """``scenario`` flown by the reference filter ``name`` (:data:`FILTERS`): a filter
    that shares positions sets the radio's policy to decentralized, and ORCA needs a
    planar scenario (:func:`~derg_ros.core.peers.orca.planar_problem`). ConfigError, naming
    ``what`` (the option or parameter), for an unknown filter or a world it cannot fly."""
    if name not in FILTERS:
        raise ConfigError(f'{what}: expected one of {list(FILTERS)}, got {name!r}')
    flt = FilterParams(name)
    if not flt.compiled:                             # ORCA: planar scenarios only
        from derg_ros.core.peers.orca import planar_problem
        packed = pack_world(scenario.world)
        problem = planar_problem(walls=packed.walls[0], obstacles=packed.obstacles[0],
                                 cylinder=scenario.agents_are_cylinders)
        if problem is not None:
            raise ConfigError(f'{what} {name}: {problem}; scenario {scenario.name} is not '
                              'planar (docs/peers.md)')
    radio = (replace(scenario.radio, policy='decentralized') if flt.shares_positions
             else scenario.radio)
    return replace(scenario, reference_filter=flt, radio=radio)


def load_scenario(path: str | Path, *, dsm: str | None = None, yaw_erg: bool | None = None,
                  governor: bool = True, policy: str | None = None,
                  reference_filter: str | None = None, admissibility: bool = True
                  ) -> Scenario:
    """Load and validate a scenario YAML file (``admissibility``: :func:`parse_scenario`)."""
    path = Path(path)
    return parse_scenario(load_yaml(path), path.parent, dsm=dsm, yaw_erg=yaw_erg,
                          governor=governor, policy=policy,
                          reference_filter=reference_filter, admissibility=admissibility)


def start_spacing(scenario: Scenario) -> tuple[float, str]:
    """The distance [m] two agents need between their starts, in the agents' metric, for
    (37)-(38) to hold at t = 0 (p = p^v = start, so (38) holds), and its formula:

    - distributed (p^v shared): ||p^v_i - p^v_k|| >= 2 R_a + 2 S_a, (37) itself;
    - decentralized (p shared): agent i assumes the worst-case p^v_k, S_a nearer than p_k
      (Remark 1), so ||p_i - p_k|| >= 2 R_a + 3 S_a;
    - without a governor (v = r): only the vehicles, 2 R_a.
    """
    r_a, s_a = scenario.vehicle.radius, scenario.erg.s_a
    if not scenario.governor:
        return 2.0 * r_a, '2 R_a, no governor'
    if scenario.radio.policy == 'decentralized' and not scenario.reference_filter.shares_positions:
        return 2.0 * r_a + 3.0 * s_a, '2 R_a + 3 S_a, decentralized policy'
    return 2.0 * r_a + 2.0 * s_a, '2 R_a + 2 S_a, distributed policy'


def start_spacing_problems(scenario: Scenario, starts: np.ndarray | None = None
                           ) -> list[str]:
    """A line for each pair of agents that starts closer than :func:`start_spacing`
    (``starts`` (N, 3) default to the scenario's), naming the pair, the distance and the
    bound."""
    from derg_ros.core.world import agent_distance

    if starts is None:
        starts = np.array([a.start for a in scenario.agents])
    bound, rule = start_spacing(scenario)
    metric = 'xy' if scenario.agents_are_cylinders else '3-D'
    gap = agent_distance(starts[:, None, :] - starts[None, :, :],
                         cylinder=scenario.agents_are_cylinders)
    problems = []
    for i, k in zip(*np.triu_indices(len(starts), 1)):
        if gap[i, k] < bound:
            problems.append(f'agents {scenario.agents[i].id} and {scenario.agents[k].id} '
                            f'start {gap[i, k]:.3f} m apart ({metric}), closer than the '
                            f'{bound:.3f} m that (37)-(38) need at t = 0 ({rule})')
    return problems


def check_scenario_admissible(scenario: Scenario) -> None:
    """Refuse starts inside walls or obstacles, agents that start closer than the chosen
    policy's constraints allow (:func:`start_spacing`), or goals marked admissible that are
    not. One line, naming the agents concerned."""
    radius = scenario.vehicle.radius
    problems = []
    for a in scenario.agents:
        points = [('start', a.start)] + [(f'goal at t={g.t:g} s', g.position)
                                         for g in a.goals if g.admissible]
        for label, p in points:
            wc = wall_clearance(p, scenario.world, radius)
            oc = obstacle_clearance(p, scenario.world, radius)
            if wc.size and wc.min() < 0.0:
                problems.append(f'agent {a.id} {label} {p.tolist()} is outside wall '
                                f'{int(np.argmin(wc))} by {-wc.min():.3f} m')
            if oc.size and oc.min() < 0.0:
                problems.append(f'agent {a.id} {label} {p.tolist()} is inside obstacle '
                                f'{int(np.argmin(oc))} by {-oc.min():.3f} m')
    problems += start_spacing_problems(scenario)
    if problems:
        raise ConfigError('scenario not admissible: ' + '; '.join(problems))
