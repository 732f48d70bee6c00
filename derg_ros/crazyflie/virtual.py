"""A virtual Crazyflie: answers cflib over UDP as a Crazyflie's firmware does, and flies the
project's physics, for tests and for users without hardware.

``derg_virtual_cf --swarm crazyflies.yaml [--scenario scenarios/fig13.yaml] [--plant ...]``
serves every enabled robot of the file whose URI is ``udp://HOST:PORT`` on that port, one
process for the whole fleet.

What it answers (:class:`~derg_ros.crazyflie.virtual_firmware.VirtualFirmware`, one
drone): the link service (the source string, echo for cflib's latency pings, the null
packet of a scan), the platform's protocol version
(:data:`~derg_ros.crazyflie.crtp.PROTOCOL_VERSION`), the memory count (none), the log TOC
and log blocks (create, append, start at a period, stop, delete, reset) of the variables
of :data:`~derg_ros.crazyflie.onboard.STATE_LOG` and
:data:`~derg_ros.crazyflie.onboard.STATUS_LOG`, the param TOC, reads and writes (the
``dergPsc`` group of :mod:`~derg_ros.crazyflie.onboard` and a few firmware parameters),
the generic commander's position and stop setpoints, the legacy commander (a zero thrust
stops the motors), the supervisor's arming, state bits and emergency stop, and external
poses (counted, unused).

What it flies (:class:`VirtualFleet`): the PSC (12)-(15) with the gains and model its
``dergPsc`` parameters hold (the design's unless written) on the paper's plant or an
identified one, RK4 at 500 Hz, on a floor at z = 0; motors off until armed and flying a
setpoint; the commander watchdog: the last setpoint is held, and
:data:`~derg_ros.crazyflie.crtp.COMMANDER_WDT_SHUTDOWN` after it the motors stop; the
battery drains linearly in flight. What it does not model: the firmware's estimator (the
state logged is the true state, to the log's resolution), its own controllers (PID,
Mellinger), the level-out after :data:`~derg_ros.crazyflie.crtp.COMMANDER_WDT_STABILIZE`,
the radio's packet loss and acks (UDP is lossless here, except a cut link:
``--cut``), tumble detection and the high-level commander.
"""

from __future__ import annotations

import argparse
import json
import math
import selectors
import signal
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np

from derg_ros.config.files import resolve_config
from derg_ros.config.plant import (
    PAPER_PLANT,
    PLANT_HELP,
    flown_rk4_step,
    parse_plant,
    rotor_start,
)
from derg_ros.config.scenario import load_scenario
from derg_ros.core.checks import ConfigError
from derg_ros.core.control import pre_stabilizing_control
from derg_ros.core.model import ATT, OMEGA, VEL, hover_state
from derg_ros.core.params import ControlGains, VehicleParams
from derg_ros.core.verdicts import collided
from derg_ros.core.world import World, clearance_minima_into, pack_world
from derg_ros.crazyflie.swarm_config import Drone, load_swarm
from derg_ros.crazyflie.virtual_firmware import VirtualFirmware

DT = 0.002
"""[s] The physics step (the firmware's 500 Hz stabilizer loop)."""
class VirtualFleet:
    """Every virtual drone of a ``crazyflies.yaml``: their firmware, one UDP socket each,
    and the physics of all of them at :data:`DT`, paced on the wall clock (:meth:`run`)."""

    def __init__(self, drones: list[Drone], *, vehicle: VehicleParams, gains: ControlGains,
                 world: World, cylinder: bool = True,
                 plant: str = PAPER_PLANT, battery: float = 4.1, drain: float = 0.0,
                 cuts: dict[str, tuple[float, float]] | None = None) -> None:
        self.drones = drones
        self.vehicle = vehicle
        packed = pack_world(world)
        self.walls, self.obstacles = packed.walls[0], packed.obstacles[0]
        self.cylinder = cylinder
        self.minima = np.full(3, np.inf)
        """[m] The smallest pair distance (agents' metric), obstacle clearance and wall
        clearance of every physics step before the first emergency stop: what the fleet
        really flew."""
        self.after_stop = np.full(3, np.inf)
        """[m] The same after it (stopped drones fall, through each other: the virtual
        fleet has no contact between drones)."""
        self.instant = np.empty(3)
        self.plant = parse_plant(plant)
        self.firmware = [VirtualFirmware(name=d.name, vehicle=vehicle, gains=gains,
                                         battery=battery, drain=drain) for d in drones]
        self.x = hover_state(np.array([d.initial_position for d in drones]))
        for f, x in zip(self.firmware, self.x):
            f.x = x                          # what it logs; each step hands it the new one
        self.rotors = np.full((len(drones), 4), rotor_start(self.plant))
        self.cuts = dict(cuts or {})
        """name -> (start, length) [s; fleet clock] of a cut link (nothing in or out)."""
        self.sockets: list[socket.socket] = []
        self.peers: list[tuple | None] = [None] * len(drones)
        self.t = 0.0
        self.stop_event = threading.Event()
        self.packets_in = [0] * len(drones)

    def bind(self) -> list[str]:
        """One UDP socket per drone, bound to its URI's host and port (0: one the system
        chooses); returns each drone's URI as bound."""
        for d in self.drones:
            host, _, port = d.uri.removeprefix('udp://').partition(':')
            if not d.uri.startswith('udp://') or not port.isdigit():
                raise ConfigError(f'robots.{d.name}.uri: the virtual Crazyflie serves '
                                  f'udp://HOST:PORT, got {d.uri}')
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((host, int(port)))
            sock.setblocking(False)
            self.sockets.append(sock)
        return [f'udp://{s.getsockname()[0]}:{s.getsockname()[1]}' for s in self.sockets]

    def compile(self) -> None:
        """Every compiled function of :meth:`step` and the logs called once on copies (numba
        compiles them, or loads them from its cache, before the first drone is served)."""
        x = self.x.copy()
        u = pre_stabilizing_control(x, np.hstack([x[:, :3], x[:, 5:6]]),
                                    self.firmware[0].controller).voltages
        flown_rk4_step(x, u, DT, vehicle=self.vehicle, mixer=self.firmware[0].controller.mixer,
                       plant=self.plant, rotors=self.rotors.copy())
        floor_contact(x, resting=np.ones(len(x), dtype=bool))
        clearance_minima_into(x, self.walls, self.obstacles, self.vehicle.radius,
                              self.cylinder, np.empty(3))
        self.firmware[0].values()

    def report(self) -> dict:
        """What the fleet flew until the first emergency stop: its minima, the simulator's
        collision verdict of them (:func:`~derg_ros.core.verdicts.collided`: a pair closer
        than 2 R_a, an obstacle or a wall touched); the pair distance after the stop (the
        fall); each drone's packets in, external poses and whether it was stopped."""
        pair, obstacle, wall = (float(m) for m in self.minima)
        return {'t': self.t, 'min_pair_distance': pair, 'min_obstacle_clearance': obstacle,
                'min_wall_clearance': wall,
                'collision': bool(collided(pair=pair, obstacle=obstacle, wall=wall,
                                           radius=self.vehicle.radius)),
                'wall_hit': bool(wall < 0.0),
                'min_pair_distance_after_stop': float(self.after_stop[0]),
                'drones': {d.name: {'packets_in': n, 'ext_poses': f.ext_poses,
                                    'locked': f.locked, 'motors_on': f.motors_on,
                                    'vbat': f.vbat()}
                           for d, f, n in zip(self.drones, self.firmware, self.packets_in)}}

    def cut(self, k: int) -> bool:
        """Whether drone k's link is cut now."""
        window = self.cuts.get(self.drones[k].name)
        return window is not None and window[0] <= self.t < window[0] + window[1]

    def receive(self, k: int) -> None:
        """Answer every datagram waiting on drone k's socket."""
        sock = self.sockets[k]
        while True:
            try:
                data, peer = sock.recvfrom(64)
            except BlockingIOError:
                return
            if self.cut(k):
                continue
            self.peers[k] = peer
            self.packets_in[k] += 1
            for reply in self.firmware[k].answer(data, self.t):
                sock.sendto(reply, peer)

    def step(self) -> None:
        """One physics step of every drone, then each one's logs that fell due."""
        fw = self.firmware
        for f in fw:
            f.watchdog(self.t)
        u = np.zeros((len(fw), 4))
        groups: dict[int, list[int]] = {}
        for k, f in enumerate(fw):
            if f.motors_on and f.setpoint is not None:
                groups.setdefault(id(f.controller), []).append(k)
        for rows in groups.values():
            v = np.array([fw[k].setpoint for k in rows])
            u[rows] = pre_stabilizing_control(self.x[rows], v, fw[rows[0]].controller).voltages
        x = flown_rk4_step(self.x, u, DT, vehicle=self.vehicle, mixer=fw[0].controller.mixer,
                           plant=self.plant, rotors=self.rotors)
        self.x = floor_contact(x, resting=np.array([not f.motors_on for f in fw]))
        clearance_minima_into(self.x, self.walls, self.obstacles, self.vehicle.radius,
                              self.cylinder, self.instant)
        stopped = any(f.locked for f in fw)
        np.fmin(self.after_stop if stopped else self.minima, self.instant,
                out=self.after_stop if stopped else self.minima)
        self.t += DT
        for k, f in enumerate(fw):
            f.x = self.x[k]
            if f.motors_on:
                f.flight_time += DT
            if self.peers[k] is not None and not self.cut(k):
                for pkt in f.log_packets(self.t):
                    self.sockets[k].sendto(pkt, self.peers[k])

    def run(self, *, duration: float = math.inf) -> None:
        """Serve and fly until :attr:`stop_event` or ``duration`` [s]: datagrams answered as
        they come, physics steps on absolute deadlines (a late loop catches up, up to 25
        steps)."""
        selector = selectors.DefaultSelector()
        for k, sock in enumerate(self.sockets):
            selector.register(sock, selectors.EVENT_READ, k)
        start = time.monotonic()
        while not self.stop_event.is_set() and self.t < duration:
            wait = start + self.t + DT - time.monotonic()
            for key, _ in selector.select(max(0.0, wait)):
                self.receive(key.data)
            behind = int((time.monotonic() - start - self.t) / DT)
            for _ in range(min(behind, 25)):
                self.step()
            if behind > 25:
                start += (behind - 25) * DT                # what cannot be caught up
        selector.close()

    def close(self) -> None:
        for sock in self.sockets:
            sock.close()


def floor_contact(x: np.ndarray, *, resting: np.ndarray) -> np.ndarray:
    """States (N, 12) on a floor at z = 0: below it, z = 0 and no downward speed; a drone
    with its motors off (``resting`` (N,)) on the floor lies level and still."""
    below = x[:, 2] <= 0.0
    if not below.any():
        return x
    x = x.copy()
    x[below, 2] = 0.0
    x[below, 8] = np.maximum(x[below, 8], 0.0)
    still = below & resting
    x[still, VEL.start:OMEGA.stop] = 0.0             # velocity and body rates
    x[still, ATT.start:ATT.start + 2] = 0.0          # level: roll and pitch
    return x


def parse_cut(text: str) -> tuple[str, tuple[float, float]]:
    """``NAME:START:LENGTH`` [s] of ``--cut``."""
    try:
        name, start, length = text.split(':')
        window = (float(start), float(length))
    except ValueError:
        raise argparse.ArgumentTypeError(f'--cut {text!r}: expected NAME:START:LENGTH, e.g. '
                                         'cf3:5:2') from None
    if not all(math.isfinite(w) and w >= 0 for w in window):
        raise argparse.ArgumentTypeError(f'--cut {text!r}: START and LENGTH are seconds >= 0')
    return name, window


def build_parser() -> argparse.ArgumentParser:
    """``derg_virtual_cf``'s options (docs/cli.md)."""
    parser = argparse.ArgumentParser(prog='derg_virtual_cf', description=__doc__.split(
        '\n')[0])
    parser.add_argument('--swarm', required=True, help="Crazyswarm2's crazyflies.yaml (path or "
                        'relative to config/)')
    parser.add_argument('--scenario', default='scenarios/fig13.yaml',
                        help='scenario YAML whose vehicle and gains the on-board PSC holds')
    parser.add_argument('--plant', default=PAPER_PLANT, help=PLANT_HELP)
    parser.add_argument('--battery', type=float, default=4.1, help='battery at start [V]')
    parser.add_argument('--drain', type=float, default=0.0,
                        help='battery drain in flight [V/s]')
    parser.add_argument('--cut', type=parse_cut, action='append', default=[],
                        help="cut a drone's link: NAME:START:LENGTH [s] (repeatable)")
    parser.add_argument('--duration', type=float, default=math.inf,
                        help='stop after this long [s]')
    parser.add_argument('--report', help='write what the fleet flew here as JSON at the end '
                        '(minima, collisions, packets)')
    return parser


def main(argv: list[str] | None = None) -> int:
    """``derg_virtual_cf``: serve a ``crazyflies.yaml``'s UDP drones until Ctrl-C."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario(resolve_config(args.scenario))
        drones = load_swarm(resolve_config(args.swarm))
        fleet = VirtualFleet(drones, vehicle=scenario.vehicle, gains=scenario.gains,
                             world=scenario.world, cylinder=scenario.agents_are_cylinders,
                             plant=args.plant, battery=args.battery, drain=args.drain,
                             cuts=dict(args.cut))
        fleet.compile()
        fleet.bind()
    except (ConfigError, ValueError, OSError) as exc:
        print(f'derg_virtual_cf: {exc}', file=sys.stderr)
        return 2
    print(f'derg_virtual_cf: {len(drones)} drones: ' + ', '.join(
        f'{d.name} {d.uri}' for d in drones), flush=True)
    signal.signal(signal.SIGTERM, lambda *_: fleet.stop_event.set())
    try:
        fleet.run(duration=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        fleet.close()
        report = fleet.report()
        print('derg_virtual_cf: ' + json.dumps({k: v for k, v in report.items()
                                                 if k != 'drones'}), flush=True)
        if args.report:
            Path(args.report).write_text(json.dumps(report, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
