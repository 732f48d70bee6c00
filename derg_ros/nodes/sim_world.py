"""``sim_world``: N pre-stabilized Crazyflies in real time (PSC (12)-(15) + 12-state physics).

``ros2 run derg_ros sim_world --ros-args -p scenario:=scenarios/fig13.yaml``

Each 2 ms step takes the newest ``/cf{i}/pv`` of every agent (zero-order hold; an agent with
no p^v yet hovers at its start), runs the core PSC and RK4 step for all agents at once, and
publishes ``/cf{i}/odom`` (pose in world, twist in the body frame) and ``/sim_world/motors``.
After every physics step it lowers the flight's minima (smallest pair distance, obstacle and
wall clearance, ``world.clearance_minima_into``) and publishes each window's minima on
``/sim_world/clearance`` at ``clearance_rate``: what the swarm really flew, step by step,
whatever a starved recorder missed of the 500 Hz odometry.
A late timer is caught up by up to ``max_catch_up`` steps, so simulated time keeps pace with
the wall clock; what cannot be caught up is counted and reported as the real-time factor.

Plausibility guard (not security): a p^v is flown only if it passes
:class:`~derg_ros.core.plausibility.ReferenceGuard` with the scenario's reference speed bound
and world: stamped no later than the clock tolerance ahead, newer than the last, no faster
than the governor can move it, not beyond a wall or inside an obstacle, and with the
vehicle inside the certified set of that p^v (:mod:`derg_ros.core.reanchor`: a restarted
sim_world, or a reset vehicle, never flies a p^v it is far from). Anything else is
refused, logged (rate-limited per cause) and the last accepted p^v is held; where the
vehicle is outside the set of that one too, it is held at its own position instead, as a
firmware's position hold would.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray

from derg_msgs_py import (
    CLEARANCE_TOPIC,
    MOTORS_TOPIC,
    body_frame,
    odom_topic,
    pv_topic,
    radio_odom_topic,
)
from derg_msgs_py.codecs import CLEARANCE_FIELDS, clearance_message, motors_message
from derg_msgs_py.fixed_layout import FixedLayoutCodec, odometry_codec, pose_codec
from derg_msgs_py.qos import CLEARANCE_QOS, STATE_QOS
from derg_msgs_py.stream_codecs import (
    OdometryMessages,
    decode_reference,
    odometry_values,
)
from derg_ros.config.plant import (
    PAPER_PLANT,
    PLANT_HELP,
    flown_rk4_step,
    parse_plant,
    rotor_start,
)
from derg_ros.config.scenario import Scenario, load_scenario
from derg_ros.core.control import Controller, pre_stabilizing_control
from derg_ros.core.model import ATT, POS, hover_state, vehicle_vector
from derg_ros.core.plausibility import STATE_OUTSIDE, ReferenceGuard
from derg_ros.core.reanchor import outside_certified_set
from derg_ros.core.world import clearance_minima_into, pack_world
from derg_ros.design.store import designed_governor
from derg_ros.nodes.fused_world import (
    FusedIntake,
    compile_world_tick,
    world_steps_into,
    world_streams,
)
from derg_ros.nodes.lifecycle import now_seconds, run_node
from derg_ros.nodes.parameters import (
    BOOLEAN,
    SCENARIO_PATH,
    declare_pacing,
    describe,
    report_pacing,
    resolve_config,
)
from derg_ros.nodes.rcl_direct import DirectStreams, DirectUser
from derg_ros.nodes.streams import (
    CauseLog,
    PolledStream,
    PollingNode,
    guarded_newest,
    reference_guard,
    watch_sources,
)
from derg_ros.radio.link import ticks_per_packet

SIM_CATCH_UP = 5
"""Physics steps a late tick runs at most; beyond that simulated time falls behind."""

PV_SILENCE = 0.5
"""[s] An agent whose p^v has not come for this long (after its first) is named in a
warning, once a second while it lasts: its vehicle flies the last p^v taken (the
Crazyflie commander's setpoint timeout, by default 0.5 s, is the same kind of rule)."""


class SimWorld(DirectUser, PollingNode):
    """The simulated swarm."""

    def __init__(self, parameter_overrides: list | None = None) -> None:
        super().__init__('sim_world', parameter_overrides=parameter_overrides or [])
        self.declare_parameter('scenario', 'scenarios/fig13.yaml',
                               describe('scenario YAML: vehicle and agents (start poses)',
                                        constraints=SCENARIO_PATH))
        self.declare_parameter('rate', 500.0, describe('physics and odometry rate [Hz]', 1.0,
                                                       5000.0))
        self.declare_parameter('publish_motors', True, describe('publish /sim_world/motors',
                                                                     constraints=BOOLEAN))
        self.declare_parameter('clearance_rate', 50.0, describe(
            'rate of /sim_world/clearance, the minima of every physics step since the last '
            'message [Hz] (0: none)', 0.0, 1000.0))
        self.declare_parameter('plant', PAPER_PLANT, describe(
            'the vehicles flown, the design unchanged', constraints=PLANT_HELP))
        scenario = self.scenario = load_scenario(
            resolve_config(self.get_parameter('scenario').value))
        self.vehicle = scenario.vehicle
        self.controller = Controller(scenario.vehicle, scenario.gains)
        self.ids = [a.id for a in scenario.agents]
        self.dt = 1.0 / self.get_parameter('rate').value
        self.clock = declare_pacing(self, self.dt, SIM_CATCH_UP, 100)
        self.v = scenario.initial_references()                  # (N, 4) zero-order hold
        self.x = hover_state(self.v[:, :3], self.v[:, 3])       # (N, 12)
        self.plant = parse_plant(self.get_parameter('plant').value)
        """The identified plant flown (None: the paper's model, the agents' design)."""
        self.rotors = np.full((len(self.v), 4), rotor_start(self.plant))
        """Each vehicle's rotor speeds (N, 4) [rpm] (an identified plant's; else unused)."""
        self.names = [f'cf{i}' for i in self.ids]
        # the certified set of a p^v is the agents' design's (a shipped one: no solver)
        self.governor = designed_governor(scenario.vehicle, scenario.gains, scenario.erg)
        self.guard = self.reference_guard(self.v[:, :3], scenario)
        self.log = CauseLog(self.get_logger())
        self.outside_seen = 0
        """Refusals for a vehicle outside its certified set handled so far."""
        self.pv_taken_at = np.full(len(self.ids), np.nan)
        """[s; ROS time] When each agent's last p^v was taken (NaN: none yet)."""
        self.pv_in = [PolledStream(self, PoseStamped, pv_topic(i), STATE_QOS)
                      for i in self.ids]
        self.pv_codec = pose_codec()
        self.intake: FusedIntake | None = FusedIntake(self.guard, codec=self.pv_codec,
                                                      governor=self.governor)
        """The p^v of a clean tick taken in one compiled call (None: the Python path)."""
        self.odom_pub = [self.create_publisher(Odometry, odom_topic(i), STATE_QOS)
                         for i in self.ids]
        self.odom_codec = [odometry_codec(body_frame(i)) for i in self.ids]
        self.odom_messages = OdometryMessages(self.odom_codec)
        self.vehicle_vector = vehicle_vector(self.vehicle)
        self.fused = True
        """The physics steps and the odometry messages of a tick in one compiled call each
        (False: the Python path, one call per piece)."""
        self.radio_odom_pub = [self.create_publisher(Odometry, radio_odom_topic(i), STATE_QOS)
                               for i in self.ids]
        self.radio_every = ticks_per_packet(tick_rate=1.0 / self.dt,
                                            radio_rate=scenario.radio.rate)
        self.ticks = 0
        self.motors_pub = None
        if self.get_parameter('publish_motors').value:
            self.motors_pub = self.create_publisher(Float64MultiArray, MOTORS_TOPIC, STATE_QOS)
            template = motors_message(np.zeros((len(self.ids), 4)))
            self.motors_codec = FixedLayoutCodec(
                template, [f'data[{k}]' for k in range(4 * len(self.ids))], strings=0)
        self.clearance_pub = None
        rate = self.get_parameter('clearance_rate').value
        packed = pack_world(scenario.world)
        self.walls, self.obstacles = packed.walls[0], packed.obstacles[0]
        self.cylinder = scenario.agents_are_cylinders
        self.instant = np.empty(3)
        self.window = np.full(len(CLEARANCE_FIELDS), np.inf)         # stamp, then minima
        if rate > 0:
            self.clearance_every = max(1, round(1.0 / (rate * self.dt)))
            self.ticks_to_clearance = self.clearance_every
            self.clearance_pub = self.create_publisher(Float64MultiArray, CLEARANCE_TOPIC,
                                                       CLEARANCE_QOS)
            self.clearance_codec = FixedLayoutCodec(
                clearance_message(self.window), [f'data[{k}]' for k in
                                                 range(len(CLEARANCE_FIELDS))], strings=0)
        self.sources = watch_sources(self, self.ids, self.log)
        self.tick_timer = self.create_timer(self.dt, self.tick)
        self.get_logger().info(f'{len(self.ids)} agents {self.ids} at {1 / self.dt:g} Hz')

    def make_direct(self) -> DirectStreams | None:
        """The p^v taken and the odometry published from compiled code (the fused tick)."""
        return world_streams(pv_in=self.pv_in, odom_pub=self.odom_pub, width=self.pv_codec.size,
                             radio_odom_pub=self.radio_odom_pub,
                             messages=self.odom_messages) if self.fused else None

    def now_s(self) -> float:
        """ROS time [s]."""
        return now_seconds(self)

    def reference_guard(self, start: np.ndarray, scenario: Scenario) -> ReferenceGuard:
        """The guard of the p^v taken (:func:`~derg_ros.nodes.streams.reference_guard` of
        this node's vehicles)."""
        return reference_guard(start, self.now_s(), scenario, self.governor, lambda: self.x)

    def compile_tick(self) -> None:
        """:func:`~derg_ros.nodes.fused_world.compile_world_tick` (before ready)."""
        compile_world_tick(self)

    def read_references(self) -> None:
        """Zero-order hold of the newest p^v of each agent; malformed and implausible ones
        are refused (the last accepted one is held)."""
        direct = self.direct if self.direct_clock else None   # rcl's takes, system clock
        taken = None
        if direct is not None:
            direct.take()
        else:
            taken = [stream.take() for stream in self.pv_in]
        now = time.time() if direct is not None else self.now_s()   # after the takes
        held = {'x': self.x, 'v': self.v, 'taken_at': self.pv_taken_at}
        intake = self.intake
        if intake is None or not (intake.take_direct(direct, now, **held) if taken is None
                                  else intake.take(taken, now, **held)):
            if taken is None:
                taken = direct.serialized()
            ks, refs, _ = guarded_newest(taken, lambda _k, data: decode_reference(
                data, self.pv_codec), self.guard, now, self.log, 'p^v', self.names)
            if len(ks):
                self.v[ks] = refs
                self.pv_taken_at[ks] = now
        self.warn_silent_references(now)
        if self.guard.refusals.get(STATE_OUTSIDE, 0) > self.outside_seen:
            self.outside_seen = self.guard.refusals[STATE_OUTSIDE]
            self.hold_outside_vehicles()

    def warn_silent_references(self, now: float) -> None:
        """Name each agent whose p^v has been missing for over :data:`PV_SILENCE` since its
        last one (rate-limited per agent)."""
        silent = np.flatnonzero(now - self.pv_taken_at > PV_SILENCE)
        for k in silent:
            self.log.warning(f'silent {k}', f'{self.names[k]}: no p^v taken for '
                             f'{now - self.pv_taken_at[k]:.1f} s; flying the last one, '
                             f'{np.round(self.v[k, :3], 3).tolist()}')

    def hold_outside_vehicles(self) -> None:
        """Each vehicle outside the certified set of the p^v it flies is held at its own
        position and yaw instead (the guard then measures the next p^v's jump from there)."""
        away = np.flatnonzero(outside_certified_set(self.x, self.v, self.governor))
        for k in away:
            self.v[k] = [*self.x[k, POS], self.x[k, ATT][2]]
            self.guard.point[k] = self.v[k, :3]
            self.log.warning(f'hold {k}', f'{self.names[k]}: outside the certified set of '
                             f'the p^v it flew: held at {np.round(self.v[k, :3], 3).tolist()}')

    def plant_arguments(self, rotors: np.ndarray) -> tuple:
        """The plant of :func:`~derg_ros.nodes.fused_world.world_steps_into` (None: the
        paper's model)."""
        plant = self.plant
        return None if plant is None else (plant.constants, bool(plant.rotor_lag), rotors)

    def physics_step(self, x: np.ndarray, v: np.ndarray, instant: np.ndarray,
                     rotors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One PSC + RK4 step of states x (N, 12) under references v (N, 4): (the new
        states, the commanded voltages (N, 4)); with clearances published, this step's
        minima into ``instant`` (3,). An identified plant's rotor speeds ``rotors`` (N, 4)
        [rpm] are updated in place."""
        u = pre_stabilizing_control(x, v, self.controller).voltages
        x = flown_rk4_step(x, u, self.dt, vehicle=self.vehicle, mixer=self.controller.mixer,
                           plant=self.plant, rotors=rotors)
        if self.clearance_pub is not None:
            clearance_minima_into(x, self.walls, self.obstacles, self.vehicle.radius,
                                  self.cylinder, instant)
        return x, u

    def step(self) -> np.ndarray:
        """One :meth:`physics_step` of every agent, the clearance window updated; returns
        the commanded voltages (N, 4)."""
        self.x, u = self.physics_step(self.x, self.v, self.instant if
                                      self.clearance_pub is not None else None, self.rotors)
        if self.clearance_pub is not None:
            np.minimum(self.window[1:], self.instant, out=self.window[1:])
        return u

    def fused_steps(self, due: int) -> np.ndarray:
        """``due`` :meth:`step` s in one compiled call
        (:func:`~derg_ros.nodes.fused_world.world_steps_into`); returns the last step's
        voltages (N, 4)."""
        ctrl, window = self.controller, self.clearance_pub is not None
        x, u = np.empty_like(self.x), np.empty((len(self.x), 4))
        world_steps_into(self.x, self.v, due, ctrl.constants, ctrl.mixer_inverse,
                         self.vehicle_vector, ctrl.mixer, self.dt, window, self.walls,
                         self.obstacles, self.vehicle.radius, self.cylinder, self.instant,
                         self.window, x, u, self.plant_arguments(self.rotors))
        self.x = x
        return u

    def publish_clearance(self, t: float) -> None:
        """Every ``clearance_every`` ticks: the window's minima, stamped with its last
        step's simulated time t [s]; then a new window."""
        self.ticks_to_clearance -= 1
        if self.ticks_to_clearance > 0:
            return
        self.ticks_to_clearance = self.clearance_every
        self.window[0] = t
        self.clearance_pub.publish(self.clearance_codec.encode(self.window, None))
        self.window[1:] = np.inf

    def tick(self) -> None:
        """Read p^v, step the physics as far as the wall clock asks, publish."""
        due = self.clock.due(time.time() if self.direct_clock else now_seconds(self))
        if due == 0:
            return
        self.read_references()
        if self.fused:                  # the steps and the messages: two compiled calls
            u = self.fused_steps(due)
            t = self.clock.time
            self.odom_messages.encode(self.x, t)
        else:
            for _ in range(due):
                u = self.step()
            t = self.clock.time
            values = odometry_values(self.x)             # (N, 13), one call for all agents
        radio = self.ticks % self.radio_every == 0
        self.ticks += 1
        if self.direct_clock and self.fused:             # every message, one compiled call
            self.direct.publish(len(self.odom_pub) * (2 if radio else 1))
        else:
            for k, pub in enumerate(self.odom_pub):
                data = (self.odom_messages.message(k) if self.fused
                        else self.odom_codec[k].encode(values[k], t))
                pub.publish(data)
                if radio:                                # the same bytes, for the radio
                    self.radio_odom_pub[k].publish(data)
        if self.motors_pub is not None:
            self.motors_pub.publish(self.motors_codec.encode(u.ravel(), None))
        if self.clearance_pub is not None:
            self.publish_clearance(t)
        self.clock.done()

    def destroy_node(self) -> None:
        """Report the ticks and the real-time factor, then destroy the helper node too.
        (The last, unfinished clearance window, under 1 / clearance_rate of flight, is not
        sent: by teardown the context that would carry it is gone.)"""
        report_pacing(self, self.clock)
        super().destroy_node()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sim_world``."""
    return run_node(SimWorld, argv)


if __name__ == '__main__':
    sys.exit(main())
