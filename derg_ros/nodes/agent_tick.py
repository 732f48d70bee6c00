"""The 500 Hz tick of derg_agent (one agent) and derg_swarm (a batch): read each odometry,
one governor step covering the ticks due, publish each p^v (:func:`tick_agents`); on
derg_agent's tick thread the same with rcl's take and publish inside the compiled call
(:func:`tick_direct`); and every compiled function of both called once before a node says
ready (:func:`compile_tick`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from rclpy.serialization import serialize_message

from derg_msgs_py.codecs import (
    DIAGNOSTIC_FIELDS,
    neighbours_from_message,
    neighbours_message,
    pose_from_reference,
    reference_from_pose,
)
from derg_msgs_py.stream_codecs import decode_odometry, encode_reference, odometry_values
from derg_ros.core.model import hover_state
from derg_ros.nodes.agent_io import AgentIO
from derg_ros.nodes.fused_tick import FusedTick, compile_fused_tick
from derg_ros.runtime.agent_step import PaddedTables, compile_step, step_agents
from derg_ros.runtime.pacing import FixedRateClock


def tick_agents(agents: Sequence[AgentIO], clock: FixedRateClock, now: float, *,
                padding: PaddedTables | None = None, fused: FusedTick | None = None) -> None:
    """The 500 Hz tick of one agent (derg_agent) or all of them (derg_swarm): read each
    odometry, one batched governor step covering the ticks due, publish each p^v.
    ``padding``: the group's neighbour arrays, kept between ticks (:class:`PaddedTables`).
    ``fused``: the group's :class:`~derg_ros.nodes.fused_tick.FusedTick`, which runs a
    common tick in one compiled call (None, or an unusual tick: the Python path)."""
    due = clock.due(now)
    if due == 0:
        return
    for agent in agents:
        agent.poll_inputs(now)
        agent.apply_inputs(now)
    if len(agents) == 1:                         # derg_agent: no lists built per agent
        data = agents[0].odom.take()
        datas, take_nows = [data], [agents[0].now_s() if data is not None else now]
    else:
        datas = [agent.odom.take() for agent in agents]
        take_nows = [agent.now_s() if data is not None else now    # read after each take
                     for agent, data in zip(agents, datas)]
    if fused is not None and fused.step(datas, take_nows, now, due):
        for i, agent in enumerate(agents):
            agent.publish_tick(now, fused.message(i))
        clock.done()
        return
    python_tick(agents, datas, take_nows, now, due, padding)
    clock.done()


def python_tick(agents: Sequence[AgentIO], datas: Sequence[bytes | None],
                take_nows: Sequence[float], now: float, due: int,
                padding: PaddedTables | None) -> None:
    """The tick's Python path on the odometry taken (``datas``, at ``take_nows`` [s]):
    each judged, one batched governor step of ``due`` ticks, each p^v published."""
    for agent, data, take_now in zip(agents, datas, take_nows):
        agent.poll_odometry(data, take_now)
    step_agents([agent.runtime for agent in agents], now, due, padding=padding)
    for agent in agents:
        agent.publish_tick(now)


def tick_direct(agent: AgentIO, now: float) -> None:
    """derg_agent's tick on its tick thread: :func:`tick_agents` for one agent, with the
    odometry's take, the fused step and p^v's publish in one compiled call
    (:meth:`~derg_ros.nodes.fused_tick.FusedTick.step_direct`); a tick the fused step
    cannot run takes the Python path on the same message."""
    clock = agent.clock
    due = clock.due(now)
    if due == 0:
        return
    agent.poll_inputs(now)
    agent.apply_inputs(now)
    handed = agent.fused.step_direct(agent.direct, agent.ticks % agent.radio_every == 0,
                                     now, due)
    if handed is True:
        agent.publish_tick(now, sent=True)
    else:
        if handed is None:                     # not taken yet: the Python path takes
            data = agent.odom.take()
            take_now = agent.now_s() if data is not None else now
        else:
            data, take_now = handed
        python_tick([agent], [data], [take_now], now, due, agent.padding)
    clock.done()


def compile_tick(agents: Sequence[AgentIO]) -> None:
    """Every compiled function of :func:`tick_agents` called once before the node says
    ready (:func:`~derg_ros.nodes.lifecycle.run_node`): each agent's codecs on a message at
    rest at its start, then the core's calls (:func:`~derg_ros.runtime.agent_step.compile_step`) on
    fresh runtimes; the agents themselves are untouched and nothing is published."""
    for agent in agents:
        x = hover_state(agent.starts[agent.agent_id])
        decode_odometry(agent.odom_codec.encode(odometry_values(x), 0.0), agent.odom_codec)
        others = [i for i in agent.starts if i != agent.agent_id]
        width = 6 if agent.runtime.governor.reference_filter.shares_velocities else 3
        points = np.zeros((len(others), width))
        neighbours_from_message(serialize_message(neighbours_message(
            np.array(others), np.zeros(len(others)), points)), velocities=width == 6)
        v = np.array([*x[:3], 0.0])
        reference_from_pose(pose_from_reference(v, 0.0))
        encode_reference(agent.pv_codec, v, 0.0)
        agent.diag_codec.encode(np.zeros(len(DIAGNOSTIC_FIELDS)))
    compile_fused_tick([a.runtime for a in agents], odom_codecs=[a.odom_codec for a in agents],
                       pv_codec=agents[0].pv_codec, positions=agents[0].starts)
    compile_step([a.runtime for a in agents], positions=agents[0].starts)


