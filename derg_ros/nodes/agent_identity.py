"""Which agent a ``derg_agent`` process is: its ``id``, read before the node exists (the
namespace ``/cf{id}`` must be chosen when the node is made), and its scenario.
"""

from __future__ import annotations

from collections.abc import Sequence

from rclpy.node import Node

from derg_msgs_py import AGENT_NODE
from derg_msgs_py.codecs import MAX_AGENT_ID
from derg_ros.config.files import load_yaml
from derg_ros.config.scenario import Scenario, load_scenario
from derg_ros.core.checks import ConfigError
from derg_ros.nodes.parameters import (
    SCENARIO_PATH,
    check_params_files,
    describe,
    resolve_config,
)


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
