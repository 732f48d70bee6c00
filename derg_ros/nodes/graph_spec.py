"""The nodes of a swarm graph for a scenario: one list, which ``derg_run`` starts as child
processes and ``launch/swarm.launch.py`` hands to ``ros2 launch`` (no rclpy here).

:func:`graph_nodes` says, for a scenario and a layout, which executables run, under which
names, with which ``-p`` parameters and command-line arguments; :meth:`NodeSpec.command`
is the ``python -m`` command derg_run runs, and :meth:`NodeSpec.launch_arguments` the
keyword arguments of a ``launch_ros.actions.Node``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from derg_ros.config.plant import PAPER_PLANT
from derg_ros.config.scenario import Scenario

LAYOUTS = ('single', 'process')
"""One process hosting every agent (derg_swarm), or one derg_agent process per agent."""

EXECUTABLES = {'recorder': 'derg_recorder', 'sim_world': 'sim_world',
               'radio_bridge': 'radio_bridge', 'derg_swarm': 'derg_swarm',
               'derg_agent': 'derg_agent', 'derg_goal': 'derg_goal',
               'wand_teleop': 'wand_teleop', 'crazyflie_bridge': 'crazyflie_bridge'}
"""Module of :mod:`derg_ros.nodes` -> its executable in lib/derg_ros (setup.py)."""


@dataclass(frozen=True)
class NodeSpec:
    """One process of the graph."""

    name: str
    """Its name in derg_run's logs and statistics (``derg_agent_3``, ``derg_swarm_h2``)."""
    module: str
    """Its module in :mod:`derg_ros.nodes` (a key of :data:`EXECUTABLES`)."""
    parameters: dict[str, Any] = field(default_factory=dict)
    """ROS parameters, typed (``-p key:=value``)."""
    arguments: tuple[str, ...] = ()
    """Command-line arguments before ``--ros-args`` (the players')."""
    remaps: tuple[tuple[str, str], ...] = ()
    """ROS remaps (``-r from:=to``)."""
    block: int | None = None
    """Which block of agents it hosts (derg_run's ``--agent-netns`` host), None if none."""
    player: bool = False
    """The goal player or scripted wand: derg_run starts it once every node is ready."""

    @property
    def executable(self) -> str:
        """Its executable in lib/derg_ros (``ros2 run derg_ros <executable>``)."""
        return EXECUTABLES[self.module]

    def command(self, python: str) -> list[str]:
        """``python -m derg_ros.nodes.<module> [arguments] --ros-args -p ... -r ...``."""
        cmd = [python, '-m', f'derg_ros.nodes.{self.module}', *self.arguments]
        if self.parameters or self.remaps:
            cmd.append('--ros-args')
            for key, value in self.parameters.items():
                cmd += ['-p', f'{key}:={parameter_text(value)}']
            for old, new in self.remaps:
                cmd += ['-r', f'{old}:={new}']
        return cmd

    def launch_arguments(self) -> dict[str, Any]:
        """Keyword arguments of ``launch_ros.actions.Node`` for this process."""
        ros_arguments = [a for old, new in self.remaps for a in ('-r', f'{old}:={new}')]
        out: dict[str, Any] = {'package': 'derg_ros', 'executable': self.executable,
                               'output': 'screen'}
        if self.parameters:
            out['parameters'] = [dict(self.parameters)]
        if self.arguments:
            out['arguments'] = list(self.arguments)
        if ros_arguments:
            out['ros_arguments'] = ros_arguments
        return out


def parameter_text(value: Any) -> str:
    """A parameter value as ``-p key:=value`` takes it (YAML: true, 3, 0.5, [1,2], text)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(parameter_text(v) for v in value) + ']'
    return str(value)


def agent_blocks(ids: Sequence[int], hosts: int) -> list[list[int]]:
    """The agents in ``hosts`` contiguous blocks (9 over 2: 5 and 4)."""
    return [b.tolist() for b in np.array_split(np.asarray(ids), hosts)]


def graph_nodes(scenario: Scenario, scenario_path: Path, *, layout: str = 'single',
                record: Path, record_states: str = 'full', live_port: int = 0,
                jitter: float = 0.0, delay: float | None = None, loss: float | None = None,
                tick_stats: Path | None = None, max_catch_up: int | None = None,
                realtime: int = 0, hosts: int = 0, plant: str = PAPER_PLANT,
                crazyflies: Path | None = None) -> list[NodeSpec]:
    """Every process of the graph for ``scenario`` (read from ``scenario_path``), in the
    order derg_run starts them: the recorder (its MCAP ``record``), sim_world, the radio
    (swarms), the agents (``layout``; in ``hosts`` blocks, each of which derg_run puts in
    a network namespace of its own; 0: all where derg_run runs) and the player. ``tick_stats``:
    a folder for each 500 Hz node's tick statistics (``<name>.ticks.json``);
    ``realtime``: their SCHED_RR priority (0: none); the radio's ``jitter``, ``delay`` and
    ``loss`` (None: the scenario's); ``plant``: sim_world's vehicles; ``crazyflies``: a
    ``crazyflies.yaml`` whose drones crazyflie_bridge flies in sim_world's place."""
    if layout not in LAYOUTS:
        raise ValueError(f'layout: expected one of {list(LAYOUTS)}, got {layout!r}')
    scen = {'scenario': str(scenario_path)}

    def ticks(name: str) -> dict[str, Any]:
        """The pacing parameters of a 500 Hz node."""
        out: dict[str, Any] = {}
        if tick_stats is not None:
            out['tick_stats'] = str(tick_stats / f'{name}.ticks.json')
        if max_catch_up is not None:
            out['max_catch_up'] = max_catch_up
        if realtime:
            out['realtime_priority'] = realtime
        return out

    recorder: dict[str, Any] = {**scen, 'output': str(record), 'states': record_states}
    if live_port:
        recorder.update(live=True, live_port=live_port)
    vehicles = (NodeSpec('sim_world', 'sim_world', {**scen, **ticks('sim_world'),
                                                    **({} if plant == PAPER_PLANT
                                                       else {'plant': plant})})
                if crazyflies is None else
                NodeSpec('crazyflie_bridge', 'crazyflie_bridge', {**scen,
                                                                  'config': str(crazyflies)}))
    nodes = [NodeSpec('recorder', 'recorder', recorder), vehicles]
    if scenario.n_agents > 1:
        radio: dict[str, Any] = {**scen, 'policy': scenario.radio.policy, 'jitter': jitter}
        if scenario.reference_filter.shares_velocities:
            radio['velocities'] = True
        if delay is not None:
            radio['delay'] = delay
        if loss is not None:
            radio['loss'] = loss
        if realtime:            # a starved radio is a quiet one: every agent holds
            radio['realtime_priority'] = realtime
        nodes.append(NodeSpec('radio_bridge', 'radio_bridge', radio))
    policy = {'policy': scenario.radio.policy, 'filter': scenario.reference_filter.name}
    ids = [a.id for a in scenario.agents]
    blocks = agent_blocks(ids, hosts) if hosts else [ids]
    for k, hosted in enumerate(blocks):
        block = k if hosts else None
        if layout == 'single':                      # one derg_swarm a block
            name = 'derg_swarm' if not hosts else f'derg_swarm_h{k + 1}'
            spread = {'ids': hosted} if hosts else {}
            remaps = (('__node', name),) if hosts else ()
            nodes.append(NodeSpec(name, 'derg_swarm', {**scen, **policy, **spread,
                                                       **ticks(name)}, remaps=remaps,
                                  block=block))
        else:
            for i in hosted:
                name = f'derg_agent_{i}'
                nodes.append(NodeSpec(name, 'derg_agent', {**scen, **policy, 'id': i,
                                                           **ticks(name)}, block=block))
    if scenario.wand is not None:
        nodes.append(NodeSpec('wand_teleop', 'wand_teleop', arguments=(
            '--scenario', str(scenario_path), '--duration', str(scenario.duration)),
            player=True))
    else:
        nodes.append(NodeSpec('derg_goal', 'derg_goal', arguments=('--play',
                                                                   str(scenario_path)),
                              player=True))
    return nodes
