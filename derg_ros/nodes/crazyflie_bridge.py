"""``crazyflie_bridge``: real Crazyflies in sim_world's place, through cflib.

``ros2 run derg_ros crazyflie_bridge --ros-args -p config:=crazyflies.yaml``

Before it says ready it connects to each enabled robot ``cf{i}`` of Crazyswarm2's
``crazyflies.yaml`` (:mod:`~derg_ros.crazyflie.swarm_config`), refuses one that does not
connect (``require_all:=false``: flies the others, naming the missing), writes the file's
``firmware_params``, refuses a drone whose ``dergPsc`` parameters are not the design's
(naming each), starts the log blocks, arms, and takes every drone off to its agent's start
pose. Then, at the radio's rate on a thread of its own, it applies the rules of
:mod:`~derg_ros.crazyflie.supervision`; publishes ``/cf{i}/odom`` and ``/cf{i}/radio/odom``
(sim_world's topics and frames) from each state block, while the rules allow; and sends
each agent's newest ``/cf{i}/pv``, through sim_world's plausibility guard, as the drone's
position setpoint (the last accepted one again when none came).

``~/emergency_stop`` and ``~/land`` (std_srvs/Trigger) stop or land every drone; Ctrl-C
and SIGTERM stop every drone. Events go to ``/derg/status`` (state ``crazyflie``); each
drone's state, battery, round trip and rates to ``/diagnostics`` once a second.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from std_srvs.srv import Trigger

from derg_msgs_py import body_frame, mocap_pose_topic, odom_topic, pv_topic, radio_odom_topic
from derg_msgs_py.fixed_layout import odometry_codec, pose_codec
from derg_msgs_py.qos import STATE_QOS
from derg_msgs_py.stream_codecs import decode_reference, odometry_values
from derg_ros.config.scenario import load_scenario
from derg_ros.core.checks import ConfigError
from derg_ros.crazyflie.link import close_all, connect_links, on_board_problems
from derg_ros.crazyflie.supervision import FleetSupervisor
from derg_ros.crazyflie.swarm_config import load_swarm
from derg_ros.design.store import designed_governor
from derg_ros.nodes.crazyflie_io import DIAGNOSTICS_PERIOD, BridgeIO
from derg_ros.nodes.lifecycle import now_seconds, run_node
from derg_ros.nodes.parameters import BOOLEAN, SCENARIO_PATH, describe, resolve_config
from derg_ros.nodes.streams import (
    CauseLog,
    PolledStream,
    PollingNode,
    guarded_newest,
    reference_guard,
)
from derg_ros.nodes.tick_thread import TICK_SWITCH_INTERVAL, TickThread
from derg_ros.radio.link import RadioParams
from derg_ros.runtime.agent import ODOM_TIMEOUT

TAKEOFF_MARGIN = 10.0
"""[s] Added to the take-off's distance over its speed before a take-off is refused."""
PV_AGES = 200_000
"""p^v ages kept for the teardown's figures (the most recent ones)."""
LINK_TIMEOUT = round(RadioParams().timeout - ODOM_TIMEOUT - 1.0 / RadioParams().rate, 6)
"""[s] The default ``link_timeout`` (0.04 s): the radio timeout (0.1 s) less an agent's
odometry timeout (0.05 s) and one radio period (0.01 s), so that every agent holds within
one radio timeout of a drone's last state."""
RADIO_CHASE = 3
"""Radio periods a late tick still sends its setpoints for (late) before it skips."""
PARAM_SETTLE = 2.0
"""[s] How long a written parameter may take to read back before the gains are checked."""


class CrazyflieBridge(BridgeIO, PollingNode):
    """The drones of a ``crazyflies.yaml`` as the agents' vehicles."""

    def __init__(self, parameter_overrides: list | None = None) -> None:
        super().__init__('crazyflie_bridge', parameter_overrides=parameter_overrides or [])
        self.declare_bridge_parameters()
        self.scenario, drones = self.load_configuration()
        scenario = self.scenario
        self.log = CauseLog(self.get_logger())
        self.radio_period = 1.0 / scenario.radio.rate
        self.governor = designed_governor(scenario.vehicle, scenario.gains, scenario.erg)
        self.links = self.connect(drones)
        self.drones = [link.drone for link in self.links]
        self.ids = [d.agent_id for d in self.drones]
        self.names = [d.name for d in self.drones]
        agents = {a.id: a for a in scenario.agents}
        starts = np.array([[*agents[i].start, agents[i].start_yaw] for i in self.ids])
        self.supervisor = FleetSupervisor(
            starts, warnings=[d.voltage_warning for d in self.drones],
            criticals=[d.voltage_critical for d in self.drones],
            takeoff_speed=self.get_parameter('takeoff_speed').value,
            land_speed=self.get_parameter('land_speed').value,
            link_timeout=self.get_parameter('link_timeout').value,
            radio_period=self.radio_period,
            return_timeout=self.get_parameter('return_timeout').value)
        self.warn_close_starts(starts, scenario.vehicle.radius)
        self.lock = threading.Lock()
        """Held by cflib's threads (states, batteries) and the tick (commands)."""
        self.guard = reference_guard(starts[:, :3], self.now_s(), scenario,
                                     self.governor, self.supervisor.states)
        self.make_streams()
        self.counted = ([0] * len(self.drones), [0] * len(self.drones), time.monotonic())
        self.flying_since: float | None = None
        self.said_landed = False
        self.flying_sent = [0] * len(self.drones)
        self.pv_ages: deque[float] = deque(maxlen=PV_AGES)
        """[s] How old each accepted p^v was when the tick took it (its stamp to the take)."""
        self.compile_kernels()
        for k, link in enumerate(self.links):
            link.start_logs(rate=scenario.radio.rate,
                            on_state=lambda x, at, k=k: self.on_state(k, x, at),
                            on_status=lambda values, at, k=k: self.on_status(k, values, at))
            link.arm()
        self.get_logger().info(f'{len(self.links)} Crazyflies {self.names} connected and '
                               'armed; taking off to their start poses')
        sys.setswitchinterval(TICK_SWITCH_INTERVAL)    # cflib's threads yield the GIL soon
        self.radio = TickThread(self.tick, self.radio_period, chase=RADIO_CHASE)
        """The radio-rate loop, from the take-off to the teardown (never a gap in the
        setpoints: the firmware levels out after half a second without one)."""
        self.radio.start()
        self.create_timer(DIAGNOSTICS_PERIOD, self.check_radio)
        self.take_off(max(float(np.linalg.norm(s[:3] - d.initial_position))
                          for s, d in zip(starts, self.drones)))

    def declare_bridge_parameters(self) -> None:
        """The node's parameters (``ros2 param describe`` shows each one's range)."""
        self.declare_parameter('config', '', describe(
            "Crazyswarm2's crazyflies.yaml: the robots cf{i} flown",
            constraints='a YAML file, absolute or relative to share/derg_ros/config'))
        self.declare_parameter('scenario', 'scenarios/fig13.yaml', describe(
            'scenario YAML: the agents, their start poses and the design',
            constraints=SCENARIO_PATH))
        self.declare_parameter('require_all', True, describe(
            'refuse to take off unless every enabled robot connects', constraints=BOOLEAN))
        self.declare_parameter('connect_timeout', 10.0, describe(
            'seconds a drone may take to connect (TOCs and parameters read)', 0.5, 120.0))
        self.declare_parameter('takeoff_speed', 0.3, describe(
            'take-off speed to the start poses [m/s]', 0.05, 1.0))
        self.declare_parameter('land_speed', 0.3, describe('landing speed [m/s]', 0.05, 1.0))
        self.declare_parameter('return_timeout', 30.0, describe(
            'seconds a landing drone may take back to its start pose [s]', 1.0, 300.0))
        self.declare_parameter('link_timeout', LINK_TIMEOUT, describe(
            'seconds without a state packet after which a link is lost and every agent '
            'holds', 0.02, 0.5))

    def load_configuration(self) -> tuple:
        """(the scenario, the enabled drones of the config), each drone an agent of it."""
        config = self.get_parameter('config').value
        if not config:
            raise ConfigError('config: give the crazyflies.yaml to fly (-p config:=FILE)')
        scenario = load_scenario(resolve_config(self.get_parameter('scenario').value))
        drones = load_swarm(resolve_config(config))
        ids = sorted(a.id for a in scenario.agents)
        unknown = [d.name for d in drones if d.agent_id not in ids]
        if unknown:
            raise ConfigError(f'{config}: {", ".join(unknown)} not an agent of scenario '
                              f'{scenario.name} (agents {ids})')
        if not drones:
            raise ConfigError(f'{config}: no enabled robot cf{{i}} to fly')
        return scenario, drones

    def connect(self, drones: list) -> list:
        """The links of the drones that connected and hold the design on board; refused
        (every link closed) when one did not connect and ``require_all``, or when a drone's
        ``dergPsc`` parameters are not the design's."""
        links, failed = connect_links(
            drones, timeout=self.get_parameter('connect_timeout').value,
            on_lost=lambda d, msg: self.log.warning(f'lost {d.name}',
                                                    f'{d.name}: cflib lost the link ({msg})'))
        if failed:
            detail = '; '.join(f'{d.name} ({d.uri}): {why}' for d, why in failed)
            if self.get_parameter('require_all').value or not links:
                close_all(links)
                raise ConfigError(f'not taking off: {detail} (require_all:=false flies the '
                                  'others)')
            self.get_logger().warning(f'flying without {detail}')
        warnings, problems = on_board_problems(links, vehicle=self.scenario.vehicle,
                                               gains=self.scenario.gains, settle=PARAM_SETTLE)
        for line in warnings:
            self.get_logger().warning(line)
        if problems:
            close_all(links)
            raise ConfigError('the on-board controller does not hold the design ('
                              + '; '.join(problems) + '): not flying')
        return links

    def make_streams(self) -> None:
        """Odometry out (and its radio copy), p^v in, /diagnostics and the services."""
        self.odom_codec = [odometry_codec(body_frame(i)) for i in self.ids]
        self.odom_pub = [self.create_publisher(Odometry, odom_topic(i), STATE_QOS)
                         for i in self.ids]
        self.radio_odom_pub = [self.create_publisher(Odometry, radio_odom_topic(i), STATE_QOS)
                               for i in self.ids]
        self.pv_in = [PolledStream(self, PoseStamped, pv_topic(i), STATE_QOS) for i in self.ids]
        self.make_goal_publishers()
        self.mocap_in = {k: PolledStream(self, PoseStamped, mocap_pose_topic(d.agent_id),
                                         STATE_QOS)
                         for k, d in enumerate(self.drones) if d.mocap}
        """The motion-capture pose of each drone whose type has ``motion_capture``."""
        self.pv_codec = pose_codec()
        self.states_in = [0] * len(self.drones)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_service(Trigger, '~/emergency_stop', self.on_emergency_stop)
        self.create_service(Trigger, '~/land', self.on_land)
        self.create_timer(DIAGNOSTICS_PERIOD, self.publish_diagnostics)

    def now_s(self) -> float:
        """ROS time [s]."""
        return now_seconds(self)

    def take_off(self, distance: float) -> None:
        """Fly every drone to its start pose (``distance`` [m]: the longest way), before the
        node says ready: the agents' first odometry is then their hover at the start, and
        derg_run starts the scenario's clock with every drone in place. Refused (every drone
        landed) when they are not all there within the take-off's time and
        :data:`TAKEOFF_MARGIN`."""
        allowed = distance / self.get_parameter('takeoff_speed').value + TAKEOFF_MARGIN
        deadline = time.monotonic() + allowed
        while True:
            time.sleep(self.radio_period)
            if self.radio.error is not None:
                self.radio.stop()
                self.stop_all('the radio loop failed')
                self.close_links()
                raise self.radio.error
            if self.supervisor.phase == 'flying':
                return
            failed = any(d.state in ('landing', 'lost', 'stopped')
                         for d in self.supervisor.drones)
            if time.monotonic() > deadline or failed or self.supervisor.phase != 'takeoff':
                late = [d.name for d, s in zip(self.drones, self.supervisor.drones)
                        if s.state != 'flying']
                self.radio.stop()
                self.stop_all('take-off failed')
                self.close_links()
                raise ConfigError(f'take-off: {", ".join(late)} not at the start pose within '
                                  f'{allowed:.0f} s; stopped every drone')

    def check_radio(self) -> None:
        """Raise the radio loop's exception in the executor (the node then exits 1)."""
        if self.radio.error is not None:
            raise self.radio.error

    # --------------------------------------------------------------- cflib's threads
    def on_state(self, k: int, x: np.ndarray, at: float) -> None:
        """A state block of drone k: kept, and published as odometry when allowed."""
        with self.lock:
            self.states_in[k] += 1
            allowed = self.supervisor.on_state(k, x, at)
        if allowed and self.context.ok():         # none after the shutdown began
            data = self.odom_codec[k].encode(odometry_values(x), self.now_s())
            try:
                self.odom_pub[k].publish(data)
                self.radio_odom_pub[k].publish(data)
            except Exception:  # noqa: BLE001 - the context ended between the check and here
                if self.context.ok():
                    raise

    def on_status(self, k: int, values: dict, at: float) -> None:
        with self.lock:
            self.supervisor.on_battery(k, float(values.get('pm.vbat', np.nan)), at)

    # --------------------------------------------------------------- the radio tick
    def tick(self) -> None:
        """Forward the motion-capture poses, take p^v (guarded), then :meth:`radio_tick`."""
        self.forward_mocap()
        taken = [stream.take() for stream in self.pv_in]
        now = self.now_s()
        ks, refs, stamps = guarded_newest(taken, lambda _k, data: decode_reference(
            data, self.pv_codec), self.guard, now, self.log, 'p^v', self.names)
        self.pv_ages.extend((now - stamps).tolist())
        with self.lock:
            for k, v in zip(ks, refs):
                self.supervisor.on_reference(int(k), v)
        self.radio_tick(time.monotonic())

    def radio_tick(self, now: float) -> None:
        """Apply the rules at ``now`` [s; monotonic] and send each drone its command."""
        with self.lock:
            commands = self.supervisor.commands(now)
            events, self.supervisor.events = self.supervisor.events, []
            flying = self.supervisor.phase == 'flying'
            landed = self.supervisor.landed
        if flying and self.flying_since is None:
            self.flying_since = time.monotonic()
            self.flying_sent = [link.sent for link in self.links]
        for k, what, v in commands:
            link = self.links[k]
            if what == 'position':
                link.send_position(v)
            elif what == 'goal':
                self.send_goal(k, v)
            elif what == 'stop':
                link.stop_motors()
            else:
                link.emergency_stop()
        for k, event in events:
            self.report(k, event)
        if landed and not self.said_landed and self.status_publisher is not None:
            self.said_landed = True
            self.status_publisher.say('landed', ', '.join(self.names))

    # --------------------------------------------------------------- services
    def on_emergency_stop(self, request: Trigger.Request, response: Trigger.Response
                          ) -> Trigger.Response:
        self.stop_all('emergency stop service')
        response.success, response.message = True, f'stopped {", ".join(self.names)}'
        return response

    def on_land(self, request: Trigger.Request, response: Trigger.Response
                ) -> Trigger.Response:
        with self.lock:
            self.supervisor.land_all('land service')
        response.success, response.message = True, f'landing {", ".join(self.names)}'
        return response

    def stop_all(self, reason: str) -> None:
        """Every drone's emergency stop, now (three times: a radio packet can be lost)."""
        with self.lock:
            self.supervisor.stop_all(reason)
        for _ in range(3):
            for link in self.links:
                link.emergency_stop()

    # --------------------------------------------------------------- teardown
    def close_links(self) -> None:
        close_all(self.links)

    def destroy_node(self) -> None:
        """Stop every drone (Ctrl-C is an emergency stop), report the setpoint rates, close
        the links."""
        self.radio.stop()
        self.radio.join(2.0)
        self.stop_all('node stopping')
        self.report_rates()
        self.close_links()
        super().destroy_node()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``crazyflie_bridge``."""
    return run_node(CrazyflieBridge, argv)


if __name__ == '__main__':
    sys.exit(main())
