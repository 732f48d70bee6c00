"""``derg_agent``: one agent's D-ERG at 500 Hz (Algorithm 1).

``ros2 run derg_ros derg_agent --ros-args -p id:=3 [--params-file config/derg_agent.yaml]``

The node is ``/cf{id}/derg_agent``: in the namespace ``/cf{id}`` of the ``id`` given on
the command line or in a params file (a ``-r __ns:=...`` remap wins), so that agents
started the same way never share a name. Its topics are relative to that namespace:
it subscribes to ``odom`` (polled each tick), ``neighbours`` (radio_bridge) and ``goal``
or, in teleop mode, ``/wand/pose``, and publishes ``pv`` at 1 / ``erg.dt`` and
``derg_diagnostics`` at ``diagnostics_rate``. Before the first odometry it publishes
nothing and says it is waiting.

The goal and wand callbacks only keep the newest message; it is decoded and applied on the
next tick, so a flood of goals costs one decode per tick, not one per message. Warnings are
rate-limited per cause (:class:`~derg_ros.nodes.streams.CauseLog`).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from derg_msgs_py import (
    AGENT_NODE,
    DIAGNOSTICS,
    GOAL,
    NEIGHBOURS,
    ODOM,
    PV,
    RADIO_PV,
    ROS_DIAGNOSTICS_TOPIC,
    WAND_TOPIC,
    agent_namespace,
    body_frame,
)
from derg_msgs_py.fixed_layout import diagnostics_codec, odometry_codec, pose_codec
from derg_msgs_py.qos import (
    DIAGNOSTICS_QOS,
    GOAL_SUB_QOS,
    ROS_DIAGNOSTICS_QOS,
    STATE_QOS,
    WAND_QOS,
)
from derg_msgs_py.stream_codecs import encode_reference
from derg_ros.config.scenario import Scenario, check_scenario_admissible
from derg_ros.core.checks import ConfigError
from derg_ros.core.governor_constants import Governor, certificate_warning
from derg_ros.design.store import designed_governor
from derg_ros.nodes.agent_identity import (
    declare_agent_parameters,
    load_agent_scenario,
    requested_agent_id,
)
from derg_ros.nodes.agent_io import STATUS_PERIOD, AgentIO, silent_neighbour
from derg_ros.nodes.agent_tick import DirectLoop, compile_tick, tick_agents, tick_direct
from derg_ros.nodes.fused_tick import FusedTick
from derg_ros.nodes.lifecycle import run_node
from derg_ros.nodes.parameters import (
    declare_pacing,
    read_erg_parameters,
    refuse_unknown_parameters,
    report_pacing,
)
from derg_ros.nodes.rcl_direct import DirectIO, DirectUser
from derg_ros.nodes.streams import CauseLog, PolledStream, PollingNode
from derg_ros.radio.link import RadioParams, ticks_per_packet
from derg_ros.runtime.agent import HOLD_REASONS, AgentRuntime, AgentSettings
from derg_ros.runtime.agent_step import PaddedTables

AGENT_CATCH_UP = 2
"""Governor steps a late tick makes up at most (one Euler step of 2 dt): a tick up to 2 ms
late loses no governed time; a later one holds v for the rest (counted as skipped)."""
HOLD_LOG_PERIOD = 1.0
"""Seconds between two hold / resumed lines at the most."""
AGENT_CATCH_UP_MOST = 5
"""Largest ``max_catch_up`` an agent accepts (an Euler step of at most 10 ms)."""


def warn_outside_certificate(node: Node, governor: Governor) -> None:
    """Log one warning line when the governor runs outside the certificate
    (:func:`~derg_ros.core.governor_constants.certificate_warning`)."""
    warning = certificate_warning(node.get_fully_qualified_name(), erg=governor.erg,
                                  reference_filter=governor.reference_filter)
    if warning:
        node.get_logger().warning(warning)


class AgentNode(AgentIO, DirectUser, PollingNode):
    """One agent. With ``own_timer`` False a host (derg_swarm) drives :meth:`publish_tick`."""

    refuses_duplicates = True
    """A second agent of the same name on the graph refuses to start (``run_node``)."""
    loop: DirectLoop | None = None
    """The compiled tick loop of the direct path (None: every tick is :meth:`tick`)."""

    def __init__(self, *, agent_id: int | None = None, scenario: Scenario | None = None,
                 governor: Governor | None = None, own_timer: bool = True,
                 parameter_overrides=None,
                 namespace: str | None = None, use_global_arguments: bool = True) -> None:
        """``namespace``: ``/cf{agent_id}`` when ``agent_id`` is given (derg_swarm's
        agents), else the one :func:`main` found for the id (none: the root).
        ``use_global_arguments`` False: the process's remaps and ``-p`` are not this
        node's (derg_swarm's agents, which would otherwise all take its ``__node``)."""
        if namespace is None:
            namespace = agent_namespace(agent_id) if agent_id is not None else ''
        super().__init__(AGENT_NODE, namespace=namespace,
                         parameter_overrides=parameter_overrides or [],
                         use_global_arguments=use_global_arguments)
        own_scenario = scenario is None or agent_id is None
        if own_scenario:
            scenario, agent_id = load_agent_scenario(self)
        self.agent_id = agent_id
        spec = next(a for a in scenario.agents if a.id == agent_id)
        self.starts = {a.id: np.asarray(a.start, dtype=float) for a in scenario.agents}
        """Every agent's start [m; world] by id (what :func:`compile_tick` flies)."""
        scenario, mode, policy, offset = declare_agent_parameters(self, scenario, spec)
        reference_filter = scenario.reference_filter
        erg = read_erg_parameters(self)
        rate = 1.0 / erg.dt               # Algorithm 1's period: erg.dt sets the tick rate
        self.clock = None
        if own_timer:
            self.clock = declare_pacing(self, erg.dt, AGENT_CATCH_UP, AGENT_CATCH_UP_MOST)
        if own_scenario:   # every parameter is declared: a misspelt one, a bad scenario,
            refuse_unknown_parameters(self)       # then the kernels (a host's agents: the
            check_scenario_admissible(scenario)   # host has done both)
        if governor is None or governor.reference_filter != reference_filter:
            governor = designed_governor(scenario.vehicle, scenario.gains, erg,
                                agent_constraints=scenario.n_agents > 1,
                                agents_are_cylinders=scenario.agents_are_cylinders,
                                reference_filter=reference_filter)
        radio = RadioParams(policy=policy, rate=scenario.radio.rate,
                            radius=scenario.radio.radius,
                            timeout=self.get_parameter('neighbour_timeout').value)
        settings = AgentSettings(agent_id, scenario.world, radio,
                                 self.get_parameter('odom_timeout').value,
                                 offset if mode == 'teleop' else None, scenario.face_wand,
                                 tuple(a.id for a in scenario.agents),
                                 self.get_parameter('clock_tolerance').value)
        self.runtime = AgentRuntime(settings, governor)
        self.make_streams(agent_id, mode, rate, scenario.radio.rate)
        self.ticks = agent_id     # the agents of derg_swarm take turns at their diagnostics
        self.last_hold = 0
        """The hold reason the log last told."""
        self.hold_logged_at = -math.inf
        self.log = CauseLog(self.get_logger(), clock=lambda: self.now_s())
        self.command_taken_at = -math.inf
        """Clock time [s] the goal or wand reader was last taken from."""
        self.pending_goal: PoseStamped | None = None
        self.pending_wand: PoseStamped | None = None
        self.waiting_logged = False
        self.get_logger().info(
            f'agent {agent_id}: {mode} mode, {policy} policy, {erg.dsm}, {rate:g} Hz; '
            f'odometry on {self.odom.topic}')
        if own_timer:             # a host (derg_swarm) warns once for all its agents
            warn_outside_certificate(self, governor)
        self.padding = PaddedTables()     # this agent's neighbour arrays, kept between ticks
        self.fused: FusedTick | None = FusedTick(
            [self.runtime], odom_codecs=[self.odom_codec], pv_codec=self.pv_codec,
            padding=self.padding) if own_timer else None
        """derg_agent's tick in one compiled call (None: a host's agent; its host fuses)."""
        if own_timer:
            self.tick_timer = self.create_timer(erg.dt, self.tick)

    def make_streams(self, agent_id: int, mode: str, rate: float, radio_rate: float) -> None:
        """The agent's codecs, polled inputs, publishers and status timer: the odometry, goal
        or wand and neighbour readers the tick takes from, and the p^v (also at the radio's
        rate), diagnostics and status it publishes."""
        self.odom_codec = odometry_codec(body_frame(agent_id))
        self.pv_codec = pose_codec()
        # the 500 Hz odometry is taken by the tick, not called back
        self.odom = PolledStream(self, Odometry, ODOM, STATE_QOS)
        self.pv_pub = self.create_publisher(PoseStamped, PV, STATE_QOS)
        self.radio_pv_pub = self.create_publisher(PoseStamped, RADIO_PV, STATE_QOS)
        self.radio_every = ticks_per_packet(tick_rate=rate, radio_rate=radio_rate)
        self.diag_pub = self.create_publisher(Float64MultiArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        # every input is taken by the tick, never called back: a flood on any of them costs
        # the tick at most one reader's depth of takes, and no executor time
        self.neighbours_in = PolledStream(self, Float64MultiArray, NEIGHBOURS, STATE_QOS)
        self.command_in = (PolledStream(self, PoseStamped, WAND_TOPIC, WAND_QOS)
                           if mode == 'teleop' else
                           PolledStream(self, PoseStamped, GOAL, GOAL_SUB_QOS))
        self.status_pub = self.create_publisher(DiagnosticArray, ROS_DIAGNOSTICS_TOPIC,
                                                ROS_DIAGNOSTICS_QOS)
        self.status_timer = self.create_timer(STATUS_PERIOD, self.publish_status)
        self.diag_every = max(1, round(rate / self.get_parameter('diagnostics_rate').value))
        self.diag_codec = diagnostics_codec()

    def destroy_node(self) -> None:
        """Report the tick statistics."""
        if self.clock is not None:
            report_pacing(self, self.clock)
        super().destroy_node()


    # --- the 500 Hz tick: read, govern, publish ---------------------------------------
    def compile_tick(self) -> None:
        """This agent's :func:`compile_tick` (before ready)."""
        compile_tick([self])

    def tick(self) -> None:
        """Own-timer tick: :func:`tick_direct` on the tick thread, else :func:`tick_agents`."""
        if self.direct_clock:
            tick_direct(self, time.time())
        else:
            tick_agents([self], self.clock, self.now_s(), padding=self.padding,
                        fused=self.fused)

    def make_direct(self) -> DirectIO | None:
        """derg_agent's take and publish in its compiled tick (:func:`tick_direct`), unless
        the tick cannot be fused (ORCA)."""
        fused = self.fused
        if fused is None or not fused.compiled or not self.odom.keep_one:
            return None
        direct = fused.direct_io(self.odom.sub, self.pv_pub, self.radio_pv_pub)
        if self.neighbours_in.keep_one:     # the ticks of no news in one compiled loop
            try:
                self.loop = DirectLoop(self, self.clock.dt, hold_log_period=HOLD_LOG_PERIOD)
            except BaseException:
                direct.close()              # its handles back: the tick keeps rclpy's calls
                raise
        return direct

    def burst(self, deadline: float) -> float:
        """The tick thread's ``burst``: :meth:`DirectLoop.burst` on the direct path."""
        return deadline if self.loop is None else self.loop.burst(deadline)

    def leave_direct(self) -> None:
        """Back to rclpy's calls; the loop's and the tick's rcl objects given back."""
        loop, self.loop = self.loop, None
        if loop is not None:
            loop.close()
            self.get_logger().info(f'compiled tick loop: {loop.summary()}')
        super().leave_direct()

    def publish_tick(self, now: float, data: bytes | None = None, *,
                     sent: bool = False) -> None:
        """Publish p^v (``data``: its message, already encoded by the fused tick; ``sent``:
        already published by the compiled tick, with its radio copy) and the
        diagnostics; say so when waiting or holding."""
        rt = self.runtime
        if rt.v is None:
            if not self.waiting_logged:
                self.get_logger().info(f'waiting for odometry on {self.odom.topic}')
                self.waiting_logged = True
            return
        if not sent:
            if data is None:
                data = encode_reference(self.pv_codec, rt.v, now)
            self.pv_pub.publish(data)
            if self.ticks % self.radio_every == 0:       # the same bytes, for the radio
                self.radio_pv_pub.publish(data)
        if rt.hold_reason != self.last_hold:
            # a hold that flaps is logged at most once a second, but the last line logged
            # always tells the state it settled in
            if now - self.hold_logged_at >= HOLD_LOG_PERIOD:
                if rt.hold_reason:
                    who, silent_for = silent_neighbour(rt, now)
                    waiting = (f'; neighbour {int(who)} silent for {silent_for:.2f} s'
                               if who else '')
                    self.get_logger().warning(
                        f'holding p^v (Delta = 0): {HOLD_REASONS[rt.hold_reason]}{waiting} '
                        f'(odometry age {now - rt.odom_stamp:.3f} s)')
                else:
                    self.get_logger().info('resumed')
                self.last_hold, self.hold_logged_at = rt.hold_reason, now
        self.ticks += 1
        if self.ticks % self.diag_every == 0:
            self.publish_diagnostics(now)

    def publish_diagnostics(self, now: float) -> None:
        """The diagnostics row at ``now`` [s] on derg_diagnostics (every ``diag_every``
        ticks), once there is a governor output."""
        if self.runtime.last_output is not None:
            self.diag_pub.publish(self.diag_codec.encode(self.diagnostics_values(now)))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_agent``: the node ``/cf{id}/derg_agent``."""
    args = sys.argv if argv is None else argv
    try:
        agent_id = requested_agent_id(args)
    except ConfigError as exc:
        print(f'[FATAL] refusing to start: {exc}', file=sys.stderr)
        return 2
    namespace = agent_namespace(agent_id) if agent_id is not None else ''
    return run_node(lambda: AgentNode(namespace=namespace), argv)


if __name__ == '__main__':
    sys.exit(main())
