"""In-process harness for attacking the nodes: agents on a fake clock, flown by the core
physics, with a radio that passes p^v between them and a hook for an attacker."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from conftest import ROOT
from rclpy.parameter import Parameter

from derg_msgs_py.codecs import neighbours_message, pose_from_reference
from derg_msgs_py.stream_codecs import odometry_values
from derg_ros.nodes.streams import HandedStream

CRAZYFLIE = ROOT / 'config' / 'crazyflie.yaml'
SWAP_SCENARIO = """
name: {name}
vehicle_config: {crazyflie}
duration: 8.0
agent_shape: {shape}
erg:
  dsm: opt_inv
  kappa_s: 5.4
  yaw_erg: true
  walls: {{kappa: 1.5, zeta: 1.0, delta: 0.01}}
  s_a: 0.55
  agents: {{kappa: 50.0, zeta: 1.5, delta: 0.1, alpha: 0.1}}
radio: {{policy: distributed, rate: 100.0, timeout: 0.1}}
world:
  walls:
    - {{normal: [-1.0, 0.0, 0.0], offset: 4.8}}
    - {{normal: [1.0, 0.0, 0.0], offset: 4.8}}
    - {{normal: [0.0, -1.0, 0.0], offset: 2.0}}
    - {{normal: [0.0, 1.0, 0.0], offset: 2.0}}
{extra}
agents:
  - {{id: 1, start: [-2.0, 0.0, 1.0], goals: [{{t: 0.0, position: [2.0, 0.0, 1.0]}}]}}
  - {{id: 2, start: [2.0, 0.0, {z2}], goals: [{{t: 0.0, position: [-2.0, 0.0, {z2}]}}]}}
"""
"""Two agents swapping head-on (the attack scenario of the safety-holes issue)."""


def swap_scenario(directory: Path, *, shape: str = 'cylinder', z2: float = 1.0,
                  extra: str = '', name: str = 'swap') -> Path:
    """Write the head-on swap scenario; returns its path."""
    path = directory / f'{name}.yaml'
    path.write_text(SWAP_SCENARIO.format(name=name, crazyflie=CRAZYFLIE, shape=shape, z2=z2,
                                         extra=extra))
    return path


FakeStream = HandedStream
"""Stands in for a PolledStream (:class:`~derg_ros.nodes.streams.HandedStream`)."""


class Capture:
    """Stands in for a publisher: keeps what would have been published."""

    def __init__(self) -> None:
        self.sent: list = []

    def publish(self, msg) -> None:
        self.sent.append(msg)


class FakeClock:
    """The scenario clock [s] that every harness node reads."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def make_agent(scenario: Path, agent_id: int, clock: FakeClock, **params):
    """An AgentNode on the fake clock with fake odometry and captured outputs."""
    from derg_msgs_py import agent_namespace
    from derg_ros.nodes.derg_agent import AgentNode
    overrides = [Parameter('id', value=agent_id), Parameter('scenario', value=str(scenario))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    node = AgentNode(parameter_overrides=overrides, namespace=agent_namespace(agent_id))
    node.now_s = clock
    node.pv_pub, node.diag_pub = Capture(), Capture()
    node.odom = FakeStream()
    return node


def apply(node, now: float) -> None:
    """Apply pending inputs where the node defers them to its tick."""
    if hasattr(node, 'apply_inputs'):
        node.apply_inputs(now)


class SwarmLoop:
    """Agents flown by the core's PSC and RK4 at 500 Hz on a fake clock, with a 100 Hz
    radio that hands each agent the other agents' newest p^v (no loss), and the scenario's
    goals played at their times.

    ``radius`` [m] limits the radio as radio_bridge does (true positions, agents' metric;
    None: no limit). ``attack(loop)`` runs every tick before the agents; it may call
    :meth:`send`, set :attr:`radio_on` False (an outage: no message at all) or set
    :attr:`frozen` to (stamps (N,), points (N, 3)), which the radio then forwards instead of
    the newest p^v (the senders' p^v streams stalled on their way to the radio).
    """

    def __init__(self, scenario_path: Path, *, clock: FakeClock | None = None,
                 radius: float | None = None, **params) -> None:
        from derg_ros.config.scenario import load_scenario
        from derg_ros.core.control import Controller
        from derg_ros.core.model import hover_state
        from derg_ros.runtime.agent_step import PaddedTables
        from derg_ros.runtime.pacing import FixedRateClock

        self.scenario = load_scenario(scenario_path)
        self.clock = clock or FakeClock()
        self.ids = [a.id for a in self.scenario.agents]
        self.nodes = [make_agent(scenario_path, i, self.clock, **params) for i in self.ids]
        self.controller = Controller(self.scenario.vehicle, self.scenario.gains)
        v0 = self.scenario.initial_references()
        self.x = hover_state(v0[:, :3], v0[:, 3])
        self.v = v0.copy()
        self.dt = self.scenario.erg.dt
        self.pacing = FixedRateClock(self.dt, 5)
        self.padding = PaddedTables()          # as derg_swarm keeps it
        self.ticks = 0
        self.start = self.clock.t
        self.pending = sorted(((g.t, k, np.array([*g.position, g.yaw]))
                               for k, a in enumerate(self.scenario.agents) for g in a.goals),
                              key=lambda e: e[0])
        self.record: dict[str, list] = {'t': [], 'x': [], 'v': [], 'hold': []}
        self.radius = radius
        self.radio_on = True
        self.frozen: tuple[np.ndarray, np.ndarray] | None = None

    def send(self, node_index: int, ids, stamps, points) -> None:
        """Deliver neighbour rows to one agent, as radio_bridge would."""
        self.nodes[node_index].on_neighbours(neighbours_message(
            np.asarray(ids, float), np.asarray(stamps, float),
            np.asarray(points, float).reshape(-1, 3)))

    def goal(self, node_index: int, r) -> None:
        """A goal for one agent."""
        self.nodes[node_index].on_goal(pose_from_reference(np.asarray(r, float),
                                                           self.clock.t))

    def run(self, seconds: float, attack: Callable[[SwarmLoop], None] | None = None) -> None:
        """Fly ``seconds`` of the scenario."""
        from derg_msgs_py.stream_codecs import decode_reference
        from derg_ros.core.control import pre_stabilizing_control
        from derg_ros.core.model import rk4_step
        from derg_ros.nodes.agent_tick import tick_agents

        for _ in range(int(round(seconds / self.dt))):
            self.clock.t += self.dt
            t = self.clock.t
            values = odometry_values(self.x)
            for k, node in enumerate(self.nodes):
                node.odom.put(node.odom_codec.encode(values[k], t))
            if self.ticks % 5 == 0 and len(self.nodes) > 1 and self.radio_on:  # 100 Hz
                stamps, points = ((np.full(len(self.nodes), t), self.v[:, :3])
                                  if self.frozen is None else self.frozen)
                for k in range(len(self.nodes)):
                    others = [j for j in range(len(self.nodes)) if j != k and (
                        self.radius is None or self.distance(k, j) <= self.radius)]
                    self.send(k, [self.ids[j] for j in others], stamps[others],
                              points[others])
            while self.pending and self.pending[0][0] <= t - self.start:
                _, k, r = self.pending.pop(0)            # the scenario's goals, as played
                self.goal(k, r)
            if attack is not None:
                attack(self)
            tick_agents(self.nodes, self.pacing, t, padding=self.padding)
            for k, node in enumerate(self.nodes):     # sim_world's zero-order hold
                if node.pv_pub.sent:
                    self.v[k], _ = decode_reference(node.pv_pub.sent[-1], node.pv_codec)
                    node.pv_pub.sent.clear()
            u = pre_stabilizing_control(self.x, self.v, self.controller).voltages
            self.x = rk4_step(self.x, u, self.dt, self.scenario.vehicle, self.controller.mixer)
            self.record['t'].append(t)
            self.record['x'].append(self.x.copy())
            self.record['v'].append(self.v.copy())
            self.record['hold'].append([n.runtime.hold_reason for n in self.nodes])
            self.ticks += 1

    def distance(self, k: int, j: int) -> float:
        """Distance of agents k and j now, in the agents' metric [m]."""
        gap = self.x[k, :3] - self.x[j, :3]
        return float(np.linalg.norm(gap[:2] if self.scenario.agents_are_cylinders else gap))

    def pair_distance(self, what: str = 'x') -> np.ndarray:
        """Distance of agents 0 and 1 in the agents' metric at every tick, (T,)."""
        a = np.array(self.record[what])[:, :, :3]
        gap = a[:, 0] - a[:, 1]
        if self.scenario.agents_are_cylinders:
            gap = gap[:, :2]
        return np.linalg.norm(gap, axis=-1)

    def destroy(self) -> None:
        for node in self.nodes:
            node.destroy_node()
