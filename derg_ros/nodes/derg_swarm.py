"""``derg_swarm``: every agent of a scenario in one process (the layout for small machines).

``ros2 run derg_ros derg_swarm --ros-args -p scenario:=scenarios/fig13.yaml [-p ids:=[1,2]]``

One :class:`~derg_ros.nodes.derg_agent.AgentNode` per agent (its own name, topics and
parameters, as in the one-process-per-agent layout), all on one EventsExecutor. A single
500 Hz timer reads every agent's odometry, runs Algorithm 1 for all agents in one vectorised
governor call (the same core function) and publishes every p^v. A late tick makes up the
ticks it missed with one longer governor step (``max_catch_up``, :mod:`derg_ros.runtime.pacing`).
With ``ids`` it hosts only those agents (a swarm spread over several computers, one
``derg_swarm`` each, under node names of their own: ``-r __node:=derg_swarm_2``).
"""

from __future__ import annotations

import sys

from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

from derg_msgs_py import agent_namespace
from derg_ros.config.scenario import load_scenario, scenario_with_filter
from derg_ros.core.params import FILTERS
from derg_ros.design.store import designed_governor
from derg_ros.nodes.agent_tick import compile_tick, tick_agents
from derg_ros.nodes.derg_agent import (
    AGENT_CATCH_UP,
    AGENT_CATCH_UP_MOST,
    AgentNode,
    warn_outside_certificate,
)
from derg_ros.nodes.fused_tick import FusedTick
from derg_ros.nodes.graph_node import GraphNode
from derg_ros.nodes.lifecycle import now_seconds, run_node
from derg_ros.nodes.parameters import (
    SCENARIO_PATH,
    declare_pacing,
    describe,
    report_pacing,
    resolve_config,
)
from derg_ros.radio.link import POLICIES
from derg_ros.runtime.agent_step import PaddedTables


class SwarmHost(GraphNode):
    """Owns the agents and their shared 500 Hz tick."""

    refuses_duplicates = True
    """A hosted agent whose name already runs on the graph: the host refuses to start."""

    def __init__(self) -> None:
        super().__init__('derg_swarm')
        self.declare_parameter('scenario', 'scenarios/fig13.yaml', describe(
            'scenario YAML', constraints=SCENARIO_PATH))
        path = self.get_parameter('scenario').value
        scenario = load_scenario(resolve_config(path))
        # the defaults are the scenario's, as derg_agent's are
        self.declare_parameter('filter', scenario.reference_filter.name, describe(
            "reference filter of every hosted agent (default: the scenario's)",
            choices=FILTERS))
        scenario = scenario_with_filter(scenario, self.get_parameter('filter').value,
                                        what='filter')
        self.declare_parameter('policy', scenario.radio.policy, describe(
            "neighbour policy of every hosted agent (default: the scenario's)",
            choices=POLICIES))
        policy = self.get_parameter('policy').value
        self.declare_parameter('ids', Parameter.Type.INTEGER_ARRAY, describe(
            "the agents this process hosts (unset: all of the scenario's)",
            constraints='distinct agent ids of the scenario'))
        try:
            ids = self.get_parameter('ids').value
        except ParameterUninitializedException:
            ids = None
        known = [a.id for a in scenario.agents]
        if ids is not None and (not len(ids) or any(i not in known for i in ids)
                                or len(set(ids)) != len(ids)):
            raise ValueError(f'ids {list(ids)}: expected distinct agent ids of the scenario '
                             f'{known}')
        hosted = [a for a in scenario.agents if ids is None or a.id in ids]
        overrides = [Parameter('scenario', value=path),
                     Parameter('filter', value=scenario.reference_filter.name),
                     Parameter('policy', value=policy)]
        governor = designed_governor(scenario.vehicle, scenario.gains, scenario.erg,
                            agent_constraints=scenario.n_agents > 1,
                            agents_are_cylinders=scenario.agents_are_cylinders,
                            reference_filter=scenario.reference_filter)
        # each agent is <this node's namespace>/cf{i}/derg_agent: remaps of this process
        # (__ns, __node, -p) are the host's, so two hosted agents never share a name
        base = self.get_namespace().rstrip('/')
        self.agents = [AgentNode(agent_id=a.id, scenario=scenario, governor=governor,
                                 own_timer=False, parameter_overrides=overrides,
                                 namespace=base + agent_namespace(a.id),
                                 use_global_arguments=False)
                       for a in hosted]
        self.hosted_nodes = self.agents
        warn_outside_certificate(self, governor)
        self.clock = declare_pacing(self, scenario.erg.dt, AGENT_CATCH_UP,
                                    AGENT_CATCH_UP_MOST)
        self.padding = PaddedTables()     # the agents' neighbour arrays, kept between ticks
        self.fused = FusedTick([a.runtime for a in self.agents],
                               odom_codecs=[a.odom_codec for a in self.agents],
                               pv_codec=self.agents[0].pv_codec, padding=self.padding)
        """The agents' common tick in one compiled call (the Python path for the rest)."""
        self.tick_timer = self.create_timer(scenario.erg.dt, self.tick)
        self.get_logger().info(f'{len(self.agents)} agents in one process')

    def compile_tick(self) -> None:
        """The hosted agents' :func:`~derg_ros.nodes.agent_tick.compile_tick`, batched as
        their tick is (before ready)."""
        compile_tick(self.agents)

    def tick(self) -> None:
        """Every agent's tick at once (:func:`~derg_ros.nodes.agent_tick.tick_agents`)."""
        tick_agents(self.agents, self.clock, now_seconds(self), padding=self.padding,
                    fused=self.fused)

    def destroy_node(self) -> None:
        """Report the tick statistics; destroy the agents too."""
        report_pacing(self, self.clock)
        for agent in self.agents:
            agent.destroy_node()
        super().destroy_node()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_swarm``."""
    return run_node(SwarmHost, argv)


if __name__ == '__main__':
    sys.exit(main())
