"""What a derg_agent reads and reports, as the mixin :class:`AgentIO` of
:class:`~derg_ros.nodes.derg_agent.AgentNode`: the inputs its tick takes (odometry,
neighbour data, goals and wand poses; decoded, judged by the runtime, refused with a
rate-limited warning) and its status (ROS's /diagnostics and its diagnostics row)."""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from derg_msgs_py import (
    body_frame,
)
from derg_msgs_py.codecs import (
    DIAGNOSTIC_FIELDS,
    neighbours_from_message,
    reference_from_pose,
)
from derg_msgs_py.stream_codecs import decode_odometry
from derg_ros.core.derg_step import DSM_COLUMNS, OUT_RHO
from derg_ros.nodes.lifecycle import now_seconds
from derg_ros.runtime.agent import (
    HOLD_NEIGHBOURS,
    HOLD_REASONS,
    AgentRuntime,
)

DIAGNOSTIC_OUTPUTS = (*DSM_COLUMNS.values(), *range(OUT_RHO, OUT_RHO + 4))
"""The columns of a governor output row that open the diagnostics (:data:`DIAGNOSTIC_FIELDS`
delta ... rho_psi), in that order."""


STATUS_PERIOD = 1.0
"""[s] Between two of an agent's /diagnostics messages (executor thread, not the tick)."""


COMMAND_PERIOD = 0.01
"""[s] Goals and wand poses are taken at most this often (100 Hz: a motion-capture wand's
rate; the newest one waits in its reader meanwhile)."""


def silent_neighbour(rt: AgentRuntime, now: float) -> tuple[float, float]:
    """(id, seconds) of the neighbour silent longest that the agent holds for (stale
    neighbour data); (0, 0) when it does not hold for one."""
    if rt.hold_reason != HOLD_NEIGHBOURS:
        return 0.0, 0.0
    silent = rt.neighbours.silent(now)
    return (float(silent[0][0]), now - silent[0][1]) if silent else (0.0, 0.0)




class AgentIO:
    """The inputs and status of an agent node. The node provides ``runtime``
    (:class:`~derg_ros.runtime.agent.AgentRuntime`), ``log``
    (:class:`~derg_ros.nodes.streams.CauseLog`), ``odom_codec``, ``odom``,
    ``neighbours_in`` and ``command_in`` (polled readers), ``status_pub``, ``agent_id``
    and the pending goal and wand pose with ``command_taken_at``."""

    # --- inputs ---------------------------------------------------------------------
    def now_s(self) -> float:
        """ROS time [s]."""
        return now_seconds(self)

    def poll_odometry(self, data: bytes | None, now: float) -> None:
        """The newest odometry taken, ``data`` (None: none came), decoded (fast codec;
        rclpy's deserializer for other layouts); a refused one holds p^v for
        ``odom_timeout``. Its stamp is judged against ``now`` [s], the clock read after the
        take (a tick preempted between its own clock reading and the take would otherwise
        see a fresh stamp ahead of it)."""
        if data is None:
            return
        try:
            x, stamp = decode_odometry(data, self.odom_codec)
        except Exception as exc:           # noqa: BLE001 - rclpy raises its own types
            self.runtime.refuse_odometry('malformed', now)
            self.log.warning('odometry malformed', f'odometry refused: {exc}')
            return
        problem = self.runtime.on_odometry(x, stamp, now)
        if problem:
            self.log.warning(f'odometry {problem[0]}', problem[1])

    def poll_inputs(self, now: float) -> None:
        """Take the newest neighbour message and goal (or wand pose) from their readers
        (:class:`PolledStream`) and hand them to :meth:`on_neighbours` and
        :meth:`on_goal` / :meth:`on_wand`; a message that does not deserialize is refused
        there like any malformed one. Goals and wand poses are taken at most every
        :data:`COMMAND_PERIOD` (a flood of them then costs the tick at most that rate of
        decoding and admissibility checks)."""
        data = self.neighbours_in.take()
        if data is not None:
            self.on_neighbours(data)
        if now - self.command_taken_at < COMMAND_PERIOD:
            return
        self.command_taken_at = now
        data = self.command_in.take()
        if data is not None:
            self.on_command(data)

    def on_command(self, data: bytes) -> None:
        """A goal or wand pose taken (serialized), handed to :meth:`on_goal` or
        :meth:`on_wand`; refused with a warning when it does not deserialize."""
        try:
            msg = deserialize_message(data, PoseStamped)
        except Exception as exc:           # noqa: BLE001 - rclpy raises its own types
            self.log.warning('command malformed', f'goal or wand pose refused ({exc})')
            return
        (self.on_wand if self.runtime.teleop else self.on_goal)(msg)

    def on_goal(self, msg: PoseStamped) -> None:
        """Keep the newest goal; :meth:`apply_inputs` decodes it on the next tick."""
        self.pending_goal = msg

    def on_wand(self, msg: PoseStamped) -> None:
        """Keep the newest wand pose; :meth:`apply_inputs` applies it on the next tick."""
        self.pending_wand = msg

    def apply_inputs(self, now: float) -> None:
        """Decode and apply the newest goal or wand pose (at most one of each per tick).
        A malformed goal is refused with a warning and the last valid one kept."""
        msg, self.pending_goal = self.pending_goal, None
        if msg is not None:
            try:
                r, _ = reference_from_pose(msg)
            except Exception as exc:       # noqa: BLE001 - a bad message never stops a node
                self.log.warning('goal refused', f'goal refused ({exc}); kept the last '
                                 'valid goal')
            else:
                if self.runtime.r is None or not np.array_equal(r, self.runtime.r):
                    accepted, message = self.runtime.set_goal(r)
                    if message:
                        self.log.warning('goal inadmissible' if accepted else 'goal refused',
                                         message)
                    if accepted:
                        self.log.info('goal', f'goal {np.round(r, 3).tolist()}')
        msg, self.pending_wand = self.pending_wand, None
        if msg is not None:
            try:
                wand, _ = reference_from_pose(msg)
            except Exception as exc:       # noqa: BLE001
                self.log.warning('wand refused', f'wand pose refused ({exc}); kept the last '
                                 'valid one')
                return
            _, message = self.runtime.set_wand(wand[:3])
            if message:
                self.log.warning('wand refused', message)

    def on_neighbours(self, msg: Float64MultiArray | bytes) -> None:
        """Neighbour packets from the radio (serialized: the subscription is raw); a
        refused message or row holds p^v for the neighbour timeout."""
        now = self.now_s()
        try:
            ids, stamps, points = neighbours_from_message(
                msg, velocities=self.runtime.governor.reference_filter.shares_velocities)
        except Exception as exc:           # noqa: BLE001
            self.runtime.neighbours.refuse('malformed', now)
            self.log.warning('neighbours malformed', f'neighbour data refused: {exc}')
            return
        for cause, problem in self.runtime.on_neighbours(ids, stamps, points, now):
            self.log.warning(f'neighbours {cause}', f'neighbour data refused: {problem}')

    def status(self, now: float) -> DiagnosticStatus:
        """This agent on ROS's /diagnostics: OK while it governs, WARN while it waits for
        odometry or holds p^v (with the reason), and the last diagnostics as key/value
        pairs (:data:`DIAGNOSTIC_FIELDS`, the same values as its derg_diagnostics array)."""
        rt = self.runtime
        out = DiagnosticStatus(name=self.get_fully_qualified_name(),
                               hardware_id=body_frame(self.agent_id))
        if rt.v is None:
            out.level, out.message = DiagnosticStatus.WARN, (
                f'waiting for odometry on {self.odom.topic}')
        elif rt.hold_reason:
            out.level, out.message = DiagnosticStatus.WARN, (
                f'holding p^v (Delta = 0): {HOLD_REASONS[rt.hold_reason]}')
        else:
            out.level, out.message = DiagnosticStatus.OK, 'governing'
        if rt.v is not None and rt.last_output is not None:
            out.values = [KeyValue(key=k, value=f'{v:.6g}') for k, v in
                          zip(DIAGNOSTIC_FIELDS, self.diagnostics_values(now).tolist())]
        return out

    def publish_status(self) -> None:
        """Publish :meth:`status` on /diagnostics (every :data:`STATUS_PERIOD`)."""
        now = self.now_s()
        msg = DiagnosticArray(status=[self.status(now)])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.status_pub.publish(msg)

    def diagnostics_values(self, now: float) -> np.ndarray:
        """This agent's row of the last governor output, in DIAGNOSTIC_FIELDS order."""
        rt = self.runtime
        row = rt.last_output.rows[rt.last_row].tolist()
        return np.array([
            *[row[k] for k in DIAGNOSTIC_OUTPUTS], rt.hold_reason,
            now - rt.odom_stamp if math.isfinite(rt.odom_stamp) else math.inf,
            np.count_nonzero(np.isfinite(rt.neighbours.stamp)), *rt.v.tolist(),
            *silent_neighbour(rt, now)], dtype=float)

