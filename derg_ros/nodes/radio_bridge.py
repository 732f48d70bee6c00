"""``radio_bridge``: the Crazyflie radio between agents: 100 Hz, range-limited, lossy.

``ros2 run derg_ros radio_bridge --ros-args -p scenario:=scenarios/fig13.yaml
[-p policy:=decentralized] [-p delay:=0.02] [-p jitter:=0.005] [-p loss:=0.1]
[-p velocities:=true]``

Each radio tick it takes (polls; no 500 Hz callback) the newest shared point of every agent,
its p^v (distributed) or its position (decentralized; with ``velocities`` also its
world-frame velocity, for the second-order CBF), and the true positions, from the radio-rate
copies ``/cf{k}/radio/pv`` (each agent's) and ``/cf{k}/radio/odom`` (sim_world's) of
``/cf{k}/pv`` and ``/cf{k}/odom``, and hands them to :class:`~derg_ros.radio.channel.RadioState`,
the radio model the offline simulator uses: a packet is delivered ``delay`` later (whole
radio ticks), or at the first tick at or after t + delay + U(0, jitter) with jitter, unless
lost (probability ``loss`` per receiver); it reaches every agent within ``radius`` of the
sender (true positions at delivery, in the agents' own metric: xy for cylinders). What
reached an agent this tick goes out as rows (id, stamp, x, y, z) on ``/cf{i}/neighbours``.
Every agent gets a message every tick, an empty one when nothing reaches it: the heartbeat
by which an agent tells a sender that left its range from a radio that went quiet
(:func:`~derg_ros.radio.receiver.neighbour_rows_into`).

What it forwards passes :class:`~derg_ros.core.plausibility.ReferenceGuard` first: a p^v (or a
position) stamped in the future, not newer than the last, or moved faster than the speed
bound allows is refused, logged (rate-limited per cause) and never forwarded.
"""

from __future__ import annotations

import copy
import sys
from dataclasses import replace

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray

from derg_msgs_py import body_frame, neighbours_topic, radio_odom_topic, radio_pv_topic
from derg_msgs_py.codecs import neighbours_message_bytes
from derg_msgs_py.fixed_layout import odometry_codec, pose_codec
from derg_msgs_py.qos import STATE_QOS
from derg_msgs_py.stream_codecs import (
    decode_odometry,
    decode_reference,
    odometry_values,
    reference_values,
)
from derg_ros.config.overrides import check_radio_latency
from derg_ros.config.radio_wand import RADIO_RATE_MAX, RADIO_RATE_MIN
from derg_ros.config.scenario import Scenario, load_scenario
from derg_ros.core.checks import ConfigError
from derg_ros.core.model import hover_state
from derg_ros.core.plausibility import ReferenceGuard
from derg_ros.core.verdicts import UNSTABLE_SPEED
from derg_ros.nodes.lifecycle import now_seconds, run_node
from derg_ros.nodes.parameters import (
    BOOLEAN,
    SCENARIO_PATH,
    declare_realtime,
    describe,
    resolve_config,
)
from derg_ros.nodes.streams import (
    CauseLog,
    PolledStream,
    PollingNode,
    guarded_newest,
    watch_sources,
)
from derg_ros.radio.channel import RadioState
from derg_ros.radio.link import POLICIES, RadioParams, default_radius


class RadioBridge(PollingNode):
    """Forwards shared points between agents in range."""

    def __init__(self, parameter_overrides: list | None = None) -> None:
        super().__init__('radio_bridge', parameter_overrides=parameter_overrides or [])
        self.declare_parameter('scenario', 'scenarios/fig13.yaml',
                               describe('scenario YAML: agent ids, radio and ERG defaults',
                                        constraints=SCENARIO_PATH))
        scenario = load_scenario(resolve_config(self.get_parameter('scenario').value))
        erg = scenario.erg
        declare_realtime(self)     # the agents hold when the radio goes quiet
        params = self.declare_radio(scenario)
        self.ids = [a.id for a in scenario.agents]
        self.names = [f'cf{i}' for i in self.ids]
        n = len(self.ids)
        # the radio-rate copies of the odometry and p^v: a 500 Hz stream would cost this
        # node every message, though it takes one a radio tick (benchmarks/bench_readers.py)
        self.odom_in = [PolledStream(self, Odometry, radio_odom_topic(i), STATE_QOS)
                        for i in self.ids]
        self.odom_codecs = [odometry_codec(body_frame(i)) for i in self.ids]
        self.pv_in = ([PolledStream(self, PoseStamped, radio_pv_topic(i), STATE_QOS)
                       for i in self.ids] if self.policy == 'distributed' else [])
        self.pv_codec = pose_codec()
        self.pubs = [self.create_publisher(Float64MultiArray, neighbours_topic(i), STATE_QOS)
                     for i in self.ids]
        self.cylinder = scenario.agents_are_cylinders
        self.position = np.full((n, 3), np.nan)     # true positions [m; world]
        width = 6 if self.velocities else 3         # p, or p and dp/dt [m/s; world]
        self.shared = np.full((n, width), np.nan)   # newest shared points
        self.shared_stamp = np.full(n, np.nan)
        start, now = scenario.initial_references()[:, :3], self.now_s()
        self.start = start
        """Every agent's start [m; world], (N, 3)."""
        self.odom_guard = ReferenceGuard(start, now, UNSTABLE_SPEED)
        self.pv_guard = ReferenceGuard(start, now, erg.speed_bound)
        self.log = CauseLog(self.get_logger())
        shared0 = np.concatenate([start, np.zeros((n, width - 3))], axis=1)
        self.radio = RadioState(params, shared0[None], 1.0 / self.rate, self.radius,
                                cylinder=self.cylinder)
        self.sources = watch_sources(self, self.ids, self.log)
        self.tick_timer = self.create_timer(1.0 / self.rate, self.tick)
        self.get_logger().info(
            f'{n} agents, {self.policy}{" with velocities" if self.velocities else ""}, '
            f'{self.rate:g} Hz, delay {self.delay:g} s, jitter '
            f'{self.jitter:g} s, loss {self.loss:g}, radius {self.radius:.2f} m')

    def declare_radio(self, scenario: Scenario) -> RadioParams:
        """Declare the radio's parameters, each by default the scenario's value, check them
        as the scenario file's radio is checked, and return the radio they give (also as
        this node's ``policy``, ``velocities``, ``rate``, ``delay``, ``jitter``, ``loss``
        and ``radius``)."""
        radio, erg = scenario.radio, scenario.erg
        # every radio parameter defaults to the scenario's value, so `ros2 param get` shows
        # what the node flies with; setting one overrides the file
        self.declare_parameter('policy', radio.policy, describe(
            "neighbour policy (default: the scenario's radio.policy)", choices=POLICIES))
        self.declare_parameter('rate', radio.rate, describe(
            "packet rate [Hz] (default: the scenario's radio.rate)", 0.0, RADIO_RATE_MAX))
        self.declare_parameter('delay', radio.delay, describe(
            "latency [s] (default: the scenario's radio.delay)", 0.0, 10.0))
        self.declare_parameter('jitter', radio.jitter, describe(
            'extra latency of each packet, uniform in [0, jitter] [s] (default: none)', 0.0,
            10.0))
        self.declare_parameter('loss', radio.loss, describe(
            "packet loss probability (default: the scenario's radio.loss)", 0.0, 0.999))
        self.declare_parameter('radius', radio.radius or default_radius(
            erg.agents.zeta, scenario.vehicle.radius, erg.s_a), describe(
            "range [m] (default: the scenario's radio.radius, else zeta_a + 2R_a + 4S_a)",
            0.0, 1000.0))
        self.declare_parameter('seed', 0, describe('loss and jitter seed', 0, 2**31 - 1,
                                                   integer=True))
        self.declare_parameter('velocities', False, describe(
            "also share each agent's velocity from its odometry (decentralized; the "
            "second-order CBF, filter cbf_di; default: the scenario filter's need)",
            constraints=BOOLEAN))
        value = self.get_parameter
        self.policy = value('policy').value
        if self.policy not in POLICIES:
            raise ConfigError(f'policy: expected one of {list(POLICIES)}, got {self.policy!r}')
        self.velocities = (value('velocities').value
                           or scenario.reference_filter.shares_velocities)
        if self.velocities and self.policy != 'decentralized':
            raise ConfigError('velocities: the velocities are shared with the positions: '
                              'run with policy:=decentralized')
        self.rate = value('rate').value
        if not RADIO_RATE_MIN <= self.rate <= RADIO_RATE_MAX:
            raise ConfigError(f'rate: must be in [{RADIO_RATE_MIN:g}, {RADIO_RATE_MAX:g}] Hz, '
                              f'got {self.rate}')
        self.delay = value('delay').value
        self.jitter = value('jitter').value
        check_radio_latency(delay=self.delay, jitter=self.jitter, rate=self.rate,
                            timeout=radio.timeout)
        self.loss = value('loss').value
        self.radius = value('radius').value
        if not self.radius > 0.0:
            raise ConfigError(f'radius: must be > 0 m, got {self.radius}')
        return replace(radio, policy=self.policy, rate=self.rate, delay=self.delay,
                       jitter=self.jitter, loss=self.loss, radius=self.radius,
                       seed=self.get_parameter('seed').value)

    def now_s(self) -> float:
        """ROS time [s]."""
        return now_seconds(self)

    def compile_tick(self) -> None:
        """Every compiled function of :meth:`tick` called once before the node says ready
        (:func:`~derg_ros.nodes.lifecycle.run_node`): :meth:`guarded_streams` on messages
        at the starts, through guards of its own, and one update of a copy of the radio
        model; nothing is published and no state changes."""
        start, now = self.start, self.now_s()
        values = odometry_values(hover_state(start))
        refs = np.hstack([start, np.zeros((len(start), 1))])
        self.guarded_streams(
            [codec.encode(values[k], now) for k, codec in enumerate(self.odom_codecs)],
            [self.pv_codec.encode(reference_values(r), now) for r in refs], now,
            ReferenceGuard(start, now, UNSTABLE_SPEED), ReferenceGuard(start, now,
                                                                       UNSTABLE_SPEED))
        shared = np.zeros_like(self.shared)
        shared[:, :3] = start
        copy.deepcopy(self.radio).update(now, shared[None], start[None],
                                         stamps=np.full(len(start), now)[None])

    def guarded_streams(self, odom: list[bytes | None], pv: list[bytes | None], now: float,
                        odom_guard: ReferenceGuard, pv_guard: ReferenceGuard
                        ) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
        """The taken odometry and p^v messages of every agent decoded and through the
        guards: (ks, states, stamps) and (ks, references, stamps) of those that pass."""
        return (guarded_newest(odom, lambda k, data: decode_odometry(
                    data, self.odom_codecs[k]), odom_guard, now, self.log, 'odometry',
                    self.names, log_malformed=False),    # the agent warns of its odometry
                guarded_newest(pv, lambda _k, data: decode_reference(
                    data, self.pv_codec), pv_guard, now, self.log, 'p^v', self.names,
                    log_malformed=False))                # sim_world warns of a bad p^v

    def read_streams(self) -> None:
        """Newest odometry and p^v of every agent (one take each, at the radio rate),
        through the guards; what does not pass is not forwarded."""
        odom = [stream.take() for stream in self.odom_in]
        pv = [stream.take() for stream in self.pv_in]
        now = self.now_s()                       # after the takes: no stamp is from later
        (ks, xs, stamps), (kv, vs, v_stamps) = self.guarded_streams(
            odom, pv, now, self.odom_guard, self.pv_guard)
        if len(ks):
            self.position[ks] = xs[:, :3]
            if self.policy == 'decentralized':
                self.shared[ks, :3], self.shared_stamp[ks] = xs[:, :3], stamps
                if self.velocities:
                    self.shared[ks, 3:] = xs[:, 6:9]
        if len(kv) and self.policy == 'distributed':
            self.shared[kv], self.shared_stamp[kv] = vs[:, :3], v_stamps

    def tick(self) -> None:
        """Hand this tick's shared points to the radio model; send what reached each agent."""
        now = self.now_s()
        self.read_streams()
        radio = self.radio
        radio.update(now, self.shared[None], self.position[None], stamps=self.shared_stamp[None])
        ids = np.asarray(self.ids, dtype=float)
        for i, arrived in enumerate(radio.delivered[0] == now):   # every agent, every tick:
            self.pubs[i].publish(neighbours_message_bytes(         # an empty message is the
                ids[arrived], radio.stamp[0, i, arrived],          # radio's heartbeat
                radio.received[0, i, arrived]))

    def destroy_node(self) -> None:
        """Report the packet counts, then destroy the helper node."""
        sent, delivered, lost = (int(c) for c in self.radio.counts)
        self.get_logger().info(f'packets: {sent} sent, {delivered} delivered, {lost} lost')
        super().destroy_node()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``radio_bridge``."""
    return run_node(RadioBridge, argv)


if __name__ == '__main__':
    sys.exit(main())
