"""Which agent a ``derg_agent`` process is: its ``id``, read before the node exists (the
namespace ``/cf{id}`` must be chosen when the node is made), its scenario, and the
parameters that say how it flies (mode, offset, filter, policy, timeouts, the ERG's).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from rclpy.node import Node

from derg_msgs_py import AGENT_NODE
from derg_msgs_py.codecs import MAX_AGENT_ID
from derg_ros.config.files import load_yaml
from derg_ros.config.scenario import AgentSpec, Scenario, load_scenario, scenario_with_filter
from derg_ros.core.checks import ConfigError
from derg_ros.core.params import FILTERS
from derg_ros.core.plausibility import CLOCK_TOLERANCE
from derg_ros.nodes.parameters import (
    SCENARIO_PATH,
    check_params_files,
    declare_erg_parameters,
    describe,
    resolve_config,
)
from derg_ros.radio.link import POLICIES
from derg_ros.runtime.agent import ODOM_TIMEOUT

MODES = ('goal', 'teleop')
"""derg_agent's ``mode``: follow /cf{i}/goal, or the wand in formation."""


def load_agent_scenario(node: Node) -> tuple[Scenario, int]:
    """Declare ``id`` and ``scenario``, load the scenario and check the id is in it. The
    scenario's starts and goals are not checked yet
    (:func:`~derg_ros.config.scenario.check_scenario_admissible`, compiled): the node checks its
    parameters first, so that a misconfigured start is refused at once."""
    node.declare_parameter('id', -1, describe('agent id i (namespace /cf{i}); required', -1,
                                              MAX_AGENT_ID, integer=True))
    node.declare_parameter('scenario', 'scenarios/fig13.yaml',
                           describe('scenario YAML (world, agents, radio, ERG defaults)',
                                    constraints=SCENARIO_PATH))
    agent_id = node.get_parameter('id').value
    if agent_id < 0:
        raise ConfigError("parameter 'id' is required: the agent id i >= 0 (-p id:=3)")
    path = resolve_config(node.get_parameter('scenario').value)
    scenario = load_scenario(path, admissibility=False)
    ids = [a.id for a in scenario.agents]
    if agent_id not in ids:
        raise ConfigError(f'id: agent {agent_id} is not in scenario {scenario.name} ({path}); '
                          f'its agents are {ids}')
    return scenario, agent_id



def requested_agent_id(argv: Sequence[str]) -> int | None:
    """The ``id`` a command line gives this node, before any node exists (the namespace
    must be chosen when the node is made): ``-p id:=N`` / ``--param id:=N``, else ``id``
    under ``/**``, ``derg_agent`` or ``/**/derg_agent`` in a ``--params-file``; None
    when there is none (the node then refuses to start for want of ``id``)."""
    args = list(argv)
    ros = args[args.index('--ros-args') + 1:] if '--ros-args' in args else []
    if '--' in ros:
        ros = ros[:ros.index('--')]
    found = None
    for flag, value in zip(ros, ros[1:]):
        if flag in ('-p', '--param') and value.startswith('id:='):
            found = value[len('id:='):]
    if found is None:
        check_params_files(args)             # a bad file is refused in one line first
        for flag, value in zip(ros, ros[1:]):
            if flag != '--params-file':
                continue
            data = load_yaml(value)
            for key in ('/**', AGENT_NODE, f'/{AGENT_NODE}', f'/**/{AGENT_NODE}'):
                section = data.get(key) if isinstance(data, dict) else None
                params = section.get('ros__parameters') if isinstance(section, dict) else None
                if isinstance(params, dict) and 'id' in params:
                    found = params['id']
    try:
        agent_id = int(found) if found is not None else None
    except (TypeError, ValueError):
        return None                          # the node's own check names the bad value
    return agent_id if agent_id is not None and 0 <= agent_id <= MAX_AGENT_ID else None


def declare_agent_parameters(node: Node, scenario: Scenario, spec: AgentSpec
                             ) -> tuple[Scenario, str, str, np.ndarray]:
    """Declare derg_agent's parameters (each by default the scenario's or the agent's
    own value, and the ERG's) and check them: returns the scenario flown by the
    ``filter`` parameter, the mode, the policy and the teleop offset [m; world]."""
    node.declare_parameter('mode', 'teleop' if scenario.wand is not None else 'goal',
                           describe('goal: follow /cf{i}/goal; teleop: follow /wand/pose',
                                    choices=MODES))
    node.declare_parameter('offset', list(spec.offset) if spec.offset is not None
                           else [0.0, 0.0, 0.0],
                           describe('teleop formation offset from the wand [m; world]',
                                    constraints='three finite numbers [x, y, z]'))
    node.declare_parameter('filter', scenario.reference_filter.name, describe(
        'reference filter (docs/peers.md)', choices=FILTERS))
    name = node.get_parameter('filter').value
    scenario = scenario_with_filter(scenario, name, what='filter')
    reference_filter = scenario.reference_filter
    node.declare_parameter('policy', scenario.radio.policy,
                           describe('distributed (share p^v) | decentralized (share p)',
                                    choices=POLICIES))
    node.declare_parameter('odom_timeout', ODOM_TIMEOUT,
                           describe('odometry older than this holds p^v [s]', 0.001, 10.0))
    node.declare_parameter('neighbour_timeout', scenario.radio.timeout,
                           describe('silent neighbour in range: hold after [s]', 0.001,
                                    10.0))
    node.declare_parameter('clock_tolerance', CLOCK_TOLERANCE, describe(
        'stamps further ahead of this clock are refused [s]; hosts must be synced closer',
        0.0, 1.0))
    node.declare_parameter('diagnostics_rate', 50.0,
                           describe('diagnostics rate [Hz]', 0.1, 1000.0))
    declare_erg_parameters(node, scenario.erg)
    mode = node.get_parameter('mode').value
    policy = node.get_parameter('policy').value
    if mode not in MODES:
        raise ConfigError(f'mode: expected one of {list(MODES)}, got {mode!r}')
    if policy not in POLICIES:
        raise ConfigError(f'policy: expected one of {list(POLICIES)}, got {policy!r}')
    if reference_filter.shares_positions and policy != 'decentralized':
        raise ConfigError(f"filter {name} uses the neighbours' positions: run it with "
                          f'policy:=decentralized (the radio_bridge too)')
    offset = np.array(node.get_parameter('offset').value, dtype=float)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ConfigError(f'offset: expected 3 finite numbers, got {offset.tolist()}')
    return scenario, mode, policy, offset
