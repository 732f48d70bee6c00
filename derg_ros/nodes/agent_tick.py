"""The 500 Hz tick of derg_agent (one agent) and derg_swarm (a batch): read each odometry,
one governor step covering the ticks due, publish each p^v (:func:`tick_agents`); on
derg_agent's tick thread the same with rcl's take and publish inside the compiled call
(:func:`tick_direct`); and every compiled function of both called once before a node says
ready (:func:`compile_tick`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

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
from derg_ros.nodes import direct_loop as loop
from derg_ros.nodes.agent_io import COMMAND_PERIOD, AgentIO
from derg_ros.nodes.fused_kernels import TAKEN_NONE, TAKEN_STORED
from derg_ros.nodes.fused_tick import FusedTick, compile_fused_tick, direct_failure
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


class DirectLoop:
    """derg_agent's side of :func:`direct_agent_run` (``agent``: its
    :class:`~derg_ros.nodes.derg_agent.AgentNode`, on the direct path; ``period`` [s];
    ``hold_log_period`` [s], the rate limit of its hold log): :meth:`burst` is its tick
    thread's ``burst``."""

    def __init__(self, agent: Any, period: float, *, hold_log_period: float) -> None:
        self.agent, self.hold_log_period = agent, hold_log_period
        self.io = loop.LoopIO(agent.neighbours_in.sub, agent.command_in.sub)
        state = self.io.state
        state[loop.AT_RADIO_EVERY] = agent.radio_every
        state[loop.AT_DIAG_EVERY] = agent.diag_every
        state[loop.AT_COMMAND_PERIOD], state[loop.AT_PERIOD] = COMMAND_PERIOD, period
        self.x_new, self.v_new = np.empty(12), np.empty(4)
        self.ran = 0
        """Ticks run inside the loop (the rest were the tick thread's)."""
        self.exits = [0] * 6
        """Returns by cause (``EXIT_*``)."""

    def burst(self, deadline: float) -> float:
        """The ticks from the one due at ``deadline`` [s; steady clock] on, in the loop,
        with what it hands back done here (the module docstring of
        :mod:`~derg_ros.nodes.direct_loop`); returns the deadline of the next tick, the
        tick thread's."""
        agent, state = self.agent, self.io.state
        news_at = None                      # one packet a deadline; a flood waits for the tick
        state[loop.AT_BUDGET] = loop.BURST_TICKS
        while agent.direct is not None and agent.direct_clock and agent.fused.one_ready():
            how, deadline = self.run(deadline)
            if how == loop.EXIT_NEWS:
                self.take_news()
                if news_at == deadline:
                    return deadline
                news_at = deadline
                agent.apply_inputs(float(state[loop.AT_NOW]))
            elif how == loop.EXIT_DIAGNOSTICS:
                agent.publish_diagnostics(float(state[loop.AT_NOW]))
            elif how == loop.EXIT_PYTHON:
                return deadline
            else:
                self.finish(how, float(state[loop.AT_NOW]))
                return deadline
            if state[loop.AT_BUDGET] <= 0:
                return deadline
        return deadline

    def run(self, deadline: float) -> tuple[int, float]:
        """One call of the loop from ``deadline`` on; the runtime left as
        :meth:`FusedTick.keep` leaves it after the ticks it ran. Returns (``EXIT_*``, the
        deadline it returned)."""
        agent = self.agent
        direct, fused, rt, clock = agent.direct, agent.fused, agent.runtime, agent.clock
        state, table = self.io.state, rt.neighbours
        state[loop.AT_TICKS] = agent.ticks
        state[loop.AT_COMMAND_AT] = agent.command_taken_at
        state[loop.AT_ODOM_STAMP] = rt.odom_stamp
        state[loop.AT_ODOM_REFUSED_AT] = rt.odom_refused_at
        state[loop.AT_NEIGHBOURS_REFUSED_AT] = table.refused_at
        state[loop.AT_RADIO_AT] = table.radio_at
        state[loop.AT_LAST_HOLD], state[loop.AT_HOLD] = agent.last_hold, rt.hold_reason
        state[loop.AT_HOLD_LOG_FROM] = agent.hold_logged_at + self.hold_log_period
        state[loop.AT_RAN] = state[loop.AT_STORED] = state[loop.AT_COMMAND_SIZE] = 0.0
        rt.x, rt.v = rt.x.copy(), rt.v.copy()         # rewritten in place by the loop
        how, deadline, ret = loop.direct_agent_run(
            deadline, self.io.io, self.io.timespecs, self.io.taken[0], self.io.taken[1], state,
            clock.state, clock._times, clock._due, clock._skipped, clock._busy, direct.io,
            direct.taken_row, direct.raw, direct.timespec, rt.x, rt.v, rt.goal, self.x_new,
            self.v_new, fused.fixed)
        ran = int(state[loop.AT_RAN])
        self.ran += ran
        self.exits[how] += 1
        if ran:                 # the loop kept x and v in place (the next call copies them)
            agent.ticks, fused.fused = int(state[loop.AT_TICKS]), fused.fused + ran
            fused.keep(rt, 0, TAKEN_STORED if state[loop.AT_STORED] else TAKEN_NONE, rt.x,
                       float(state[loop.AT_ODOM_STAMP]), rt.v, int(state[loop.AT_HOLD]))
        agent.command_taken_at = float(state[loop.AT_COMMAND_AT])
        if how == loop.EXIT_FAILED:
            raise direct_failure(int(state[loop.AT_REASON]), ret)
        return how, deadline

    def take_news(self) -> None:
        """The neighbour packet and the goal or wand pose the loop took, to the runtime's
        rules (:meth:`AgentIO.on_neighbours`, :meth:`AgentIO.on_command`)."""
        agent, state = self.agent, self.io.state
        if state[loop.AT_PACKET_SIZE] > 0:
            agent.on_neighbours(self.io.taken_bytes(0))
        if state[loop.AT_COMMAND_SIZE] > 0:          # the oldest goal (or wand pose) waiting:
            newest = agent.command_in.take()         # the newest is the one (KEEP_LAST 10)
            agent.on_command(self.io.taken_bytes(1) if newest is None else newest)

    def finish(self, how: int, now: float) -> None:
        """The tick the loop ran and handed back (``EXIT_RAN``: the hold reason changed),
        or could not run (``EXIT_FALLBACK``: the Python path on the message taken)."""
        agent, state = self.agent, self.io.state
        fused, rt, clock = agent.fused, agent.runtime, agent.clock
        clock._cpu0 = float(state[loop.AT_CPU0])
        if how == loop.EXIT_RAN:
            fused.keep(rt, 0, int(state[loop.AT_HANDED_STORED]), self.x_new.copy(),
                       float(state[loop.AT_T_ODOM]), self.v_new.copy(),
                       int(state[loop.AT_REASON]))
            fused.fused += 1
            agent.publish_tick(now, sent=True)
        else:
            data = agent.direct.taken_bytes() if state[loop.AT_SIZE] else None
            python_tick([agent], [data], [float(state[loop.AT_TAKE_NOW])], now,
                        int(state[loop.AT_DUE]), agent.padding)
        clock.done()

    def summary(self) -> str:
        """One log line: the ticks run inside the loop and its returns by cause."""
        names = ('ticks', 'news', 'diagnostics', 'hold changes', 'fallbacks', 'failures')
        returns = ', '.join(f'{n} {name}' for n, name in zip(self.exits, names))
        return f'{self.ran} ticks inside it; returns: {returns}'

    def close(self) -> None:
        """Give the readers' handles back."""
        self.io.close()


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


