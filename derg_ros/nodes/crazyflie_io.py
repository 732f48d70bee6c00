"""crazyflie_bridge's I/O beside its tick (:class:`BridgeIO`, a part of
:class:`~derg_ros.nodes.crazyflie_bridge.CrazyflieBridge`): the motion-capture poses it
forwards, each drone's events (the log and ``/derg/status``), each drone on
``/diagnostics`` once a second, the setpoint rates and p^v ages at the teardown, and the
kernels of its odometry and p^v compiled before the take-off."""

from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped

from derg_msgs_py import goal_topic
from derg_msgs_py.codecs import pose_from_reference
from derg_msgs_py.qos import GOAL_PUB_QOS
from derg_msgs_py.stream_codecs import decode_reference, odometry_values, reference_values
from derg_ros.core.model import hover_state
from derg_ros.crazyflie.onboard import log_values, state_of_log
from derg_ros.crazyflie.supervision import close_start_pairs
from derg_ros.nodes.streams import guarded_newest, reference_guard

DIAGNOSTICS_PERIOD = 1.0
"""[s] Between two /diagnostics messages."""


class BridgeIO:
    """The bridge's motion-capture poses, ``/diagnostics`` and teardown figures; reads its
    ``mocap_in``, ``pv_codec``, ``log``, ``links``,
    ``supervisor``, ``lock``, ``states_in``, ``counted``, ``flying_since``,
    ``flying_sent``, ``pv_ages`` and ``names``."""

    def make_goal_publishers(self) -> None:
        """Each agent's goal topic (a landing drone's way back, :meth:`send_goal`)."""
        self.goal_pub = [self.create_publisher(PoseStamped, goal_topic(i), GOAL_PUB_QOS)
                         for i in self.ids]

    def send_goal(self, k: int, pose: np.ndarray) -> None:
        """Drone k's agent is given ``pose`` (x, y, z [m], yaw [rad]; world) as its goal: a
        landing drone's governed way back to its start pose."""
        self.goal_pub[k].publish(pose_from_reference(pose, self.now_s()))
        self.log.info(f'{self.names[k]} return', f'{self.names[k]}: back to its start pose '
                      f'{np.round(pose[:3], 3).tolist()} under its agent, then down')

    def warn_close_starts(self, starts: np.ndarray, radius: float) -> None:
        """Warn of start poses closer than two radii in the horizontal plane: their drones'
        vertical landings are not clear of each other."""
        for k, j, d in close_start_pairs(starts, radius):
            self.get_logger().warning(
                f'{self.names[k]} and {self.names[j]} start {d:.3f} m apart in the '
                f'horizontal plane, less than two radii ({2 * radius:g} m): their vertical '
                'landings may meet; space the start poses wider')

    def publish_diagnostics(self) -> None:
        """Each drone on /diagnostics: state, battery, round trip, setpoint and state rates."""
        sent0, states0, at0 = self.counted
        now = time.monotonic()
        sent = [link.sent for link in self.links]
        span = max(now - at0, 1e-9)
        out = DiagnosticArray()
        out.header.stamp = self.get_clock().now().to_msg()
        with self.lock:
            rows = [(d.state, d.reason, d.battery()) for d in self.supervisor.drones]
            states = list(self.states_in)
        for k, link in enumerate(self.links):
            state, reason, vbat = rows[k]
            level = (DiagnosticStatus.OK if state in ('flying', 'takeoff', 'connected')
                     else DiagnosticStatus.WARN if state in ('returning', 'landing')
                     else DiagnosticStatus.ERROR)
            values = {'uri': link.drone.uri, 'battery [V]': f'{vbat:.3f}',
                      'round trip [ms]': f'{link.latency_ms:.1f}',
                      'setpoint rate [Hz]': f'{(sent[k] - sent0[k]) / span:.1f}',
                      'state rate [Hz]': f'{(states[k] - states0[k]) / span:.1f}',
                      'phase': self.supervisor.phase}
            out.status.append(DiagnosticStatus(
                level=level, name=f'{self.get_fully_qualified_name()}: {self.names[k]}',
                message=f'{state}: {reason}' if reason else state,
                hardware_id=link.drone.uri,
                values=[KeyValue(key=key, value=value) for key, value in values.items()]))
        self.counted = (sent, states, now)
        self.diag_pub.publish(out)

    def setpoint_rates(self) -> list[float]:
        """[Hz] Each drone's setpoints per second since the flight started (NaN before)."""
        if self.flying_since is None:
            return [float('nan')] * len(self.links)
        span = max(time.monotonic() - self.flying_since, 1e-9)
        return [(link.sent - s) / span for link, s in zip(self.links, self.flying_sent)]

    def report_rates(self) -> None:
        """The setpoint rate of each drone while flying, cflib's last round trip of each
        link and the p^v ages, in the log."""
        rates = self.setpoint_rates()
        self.get_logger().info('setpoint rate while flying [Hz]: ' + ', '.join(
            f'{n} {r:.1f}' for n, r in zip(self.names, rates)))
        self.get_logger().info('round trip p95 [ms]: ' + ', '.join(
            f'{n} {link.latency_ms:.2f}' for n, link in zip(self.names, self.links)))
        if self.pv_ages:
            ages = np.array(self.pv_ages) * 1e3
            self.get_logger().info(
                f'p^v age when taken [ms]: p50 {np.percentile(ages, 50):.2f}, p99 '
                f'{np.percentile(ages, 99):.2f}, max {ages.max():.2f} ({len(ages)} taken)')

    def report(self, k: int, event: str) -> None:
        """One drone's event in the log and on /derg/status."""
        text = f'{self.names[k]}: {event}'
        warn = not event.startswith(('flying', 'link back'))
        if warn:                        # rclpy wants one severity per call site
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)
        status = getattr(self, 'status_publisher', None)
        if status is not None:
            status.say('crazyflie', text, level=DiagnosticStatus.WARN if warn
                       else DiagnosticStatus.OK)

    def forward_mocap(self) -> None:
        """Each drone's newest motion-capture pose (``/cf{i}/pose``) to its estimator
        (cflib's external pose); a pose that is not a finite world-frame one is refused."""
        for k, stream in self.mocap_in.items():
            data = stream.take()
            if data is None:
                continue
            values, _ = self.pv_codec.decode(data)
            if values is not None and np.all(np.isfinite(values)):
                self.links[k].send_external_pose(values)
            else:
                self.log.warning(f'mocap {k}', f'{self.names[k]}: motion-capture pose refused '
                                 '(not a finite world-frame pose)')

    def compile_kernels(self) -> None:
        """Every compiled function of the odometry and the tick called once before the
        take-off, on copies: a state block decoded, its odometry encoded, a p^v decoded and
        guarded."""
        start = self.supervisor.drones[0].start
        x = state_of_log(log_values(hover_state(start[:3])))
        self.odom_codec[0].encode(odometry_values(x), 0.0)
        taken = [self.pv_codec.encode(reference_values(d.start), 0.0)
                 for d in self.supervisor.drones]
        guard = reference_guard(np.array([d.start[:3] for d in self.supervisor.drones]),
                                self.now_s(), self.scenario, self.governor,
                                self.supervisor.states)
        guarded_newest(taken, lambda _k, data: decode_reference(data, self.pv_codec), guard,
                       self.now_s(), self.log, 'p^v', self.names)
