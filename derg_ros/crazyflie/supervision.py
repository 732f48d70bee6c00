"""What the bridge does with real drones, without ROS or cflib: the take-off to the
scenario's start poses, the hold on a lost link, the landing on a low battery, the stops,
and which drones' odometry the agents may see (:class:`FleetSupervisor`).

The rules, each the safe action when in doubt:

- **Take-off.** Every drone flies a straight line from where it first reported itself to
  its agent's start pose at ``takeoff_speed``; no odometry reaches the agents before every
  drone is within :data:`ARRIVED` of its start and slower than :data:`SETTLED`, so the
  agents' first p^v is their hover at the start (the D-ERG governs nothing during the
  take-off: fly it in a clear space).
- **Lost link.** A drone whose state has not come for ``link_timeout`` has a lost link:
  no agent sees odometry any more, so every agent holds its p^v (Delta = 0) within its own
  odometry timeout, and each connected drone keeps getting its last setpoint (it hovers
  there). A link back within the firmware's
  :data:`~derg_ros.crazyflie.crtp.COMMANDER_WDT_STABILIZE` (the drone still held its
  setpoint) resumes the flight; one lost longer marks that drone lost (its firmware may
  have levelled out, and stops its motors after
  :data:`~derg_ros.crazyflie.crtp.COMMANDER_WDT_SHUTDOWN`) and the others hold until the
  operator lands them (:meth:`FleetSupervisor.land_all`).
- **Landing: governed back to the start pose, then straight down.** A drone that lands
  (the operator's land: every drone; a low battery: that one) first flies back to its
  start pose under its agent: the drone keeps its odometry, its agent is sent the start
  pose as its goal (``'goal'``), and the D-ERG keeps the flight back collision-free. Only
  at its start pose (within :data:`ARRIVED`, slower than :data:`SETTLED`) does its agent
  stop seeing odometry (it holds) and the drone descends vertically at ``land_speed``,
  its motors stopped on the floor. The operator's land waits until every drone is at its
  start pose, so the drones descend together; the start poses are the take-off's, and a
  vertical descent from them is clear of every other drone when they are at least two
  radii apart in the horizontal plane (the bridge warns of any pair closer,
  :func:`close_start_pairs`). A drone not back within ``return_timeout`` (an agent that
  holds, a goal refused) descends from where it is, said in the events. A land during a
  hold (a link lost) waits for the links, up to ``return_timeout``; a land during the
  take-off descends at once: no agent governs then.
- **Battery.** The status block's voltage, averaged over :data:`BATTERY_WINDOW` samples:
  below the drone's ``voltage_warning`` it lands as above (the others fly on); below
  ``voltage_critical`` it is stopped where it is.
- **Stops.** The emergency stop and Ctrl-C stop every drone's motors at once (the
  supervisor's emergency stop: locked until a reboot).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from derg_ros.core.model import POS, VEL
from derg_ros.crazyflie.crtp import COMMANDER_WDT_STABILIZE

ARRIVED = 0.03
"""[m] A drone this close to its start pose has taken off."""
SETTLED = 0.1
"""[m/s] ... and no faster than this."""
BATTERY_WINDOW = 10
"""Status samples averaged (one second at 10 Hz): a motor's load sags the voltage."""
FLOOR = 0.05
"""[m] A landing drone this low has its motors stopped."""

STATES = ('connected', 'takeoff', 'flying', 'returning', 'landing', 'lost', 'stopped')
"""A drone's state: connected (not yet taking off), takeoff, flying (its agent governs
it), returning (its agent governs it back to its start pose, to land), landing (straight
down), lost (its link gone for longer than the firmware's stabilize timeout), stopped
(motors off)."""

GOVERNED = ('flying', 'returning')
"""The states in which a drone's agent sees its odometry and its p^v is the setpoint."""


def close_start_pairs(starts: np.ndarray, radius: float) -> list[tuple[int, int, float]]:
    """(k, j, horizontal distance [m]) of the start poses (N, >= 2) closer than two
    ``radius`` [m] in the horizontal plane: pairs whose vertical landings are not clear
    of each other."""
    xy = np.asarray(starts, dtype=float)[:, :2]
    out = []
    for k in range(len(xy)):
        for j in range(k + 1, len(xy)):
            d = float(np.linalg.norm(xy[k] - xy[j]))
            if d < 2.0 * radius:
                out.append((k, j, d))
    return out


@dataclass
class DroneState:
    """What the supervisor keeps of one drone."""

    start: np.ndarray
    """[m; rad] Its agent's start pose (x, y, z, yaw), world frame."""
    warning: float
    critical: float
    state: str = 'connected'
    x: np.ndarray | None = None
    """Its last 12-state (None: none yet)."""
    x_at: float = -math.inf
    """[s; monotonic] When that state came."""
    lost_at: float | None = None
    """[s] When its link was found lost (None: it is not)."""
    setpoint: np.ndarray | None = None
    """(x, y, z [m], yaw [rad]) The last setpoint sent."""
    takeoff_from: np.ndarray | None = None
    takeoff_at: float = 0.0
    return_at: float | None = None
    """[s] When its return to the start pose began (None: not returning or not yet told)."""
    back: bool = False
    """Its return is over (at its start pose, or out of time): it waits for the others."""
    vbat: deque = field(default_factory=lambda: deque(maxlen=BATTERY_WINDOW))
    reason: str = ''
    """Why it is landing, lost or stopped."""

    def battery(self) -> float:
        """[V] The averaged battery voltage (NaN: none yet)."""
        return float(np.mean(self.vbat)) if self.vbat else math.nan


class FleetSupervisor:
    """The rules of the module docstring for N drones; the node feeds it states, battery
    samples and p^v, and sends what :meth:`commands` says."""

    def __init__(self, starts: np.ndarray, *, warnings: list[float], criticals: list[float],
                 takeoff_speed: float, land_speed: float, link_timeout: float,
                 radio_period: float, return_timeout: float = 30.0) -> None:
        self.drones = [DroneState(np.asarray(s, dtype=float), w, c)
                       for s, w, c in zip(starts, warnings, criticals, strict=True)]
        self.takeoff_speed, self.land_speed = takeoff_speed, land_speed
        self.link_timeout, self.period = link_timeout, radio_period
        self.return_timeout = return_timeout
        self.phase = 'takeoff'
        """takeoff, flying (the agents govern), returning (every drone governed back to its
        start pose, the operator's land), holding (a link lost: no odometry to any agent),
        landing (every drone down), stopped."""
        self.resume = 'flying'
        """The phase a hold returns to when every link is back."""
        self.land_at: float | None = None
        """[s] When a land asked during a hold was first seen (it waits for the links)."""
        self.events: list[tuple[int, str]] = []
        """(drone index, what happened) since the node last read them."""

    # ------------------------------------------------------------ inputs
    def on_state(self, k: int, x: np.ndarray, at: float) -> bool:
        """Drone k's state at ``at`` [s]; whether its agent may see it as odometry."""
        d = self.drones[k]
        d.x, d.x_at = x, at
        return self.odometry_allowed(k)

    def on_battery(self, k: int, vbat: float, at: float) -> None:
        """A status sample of drone k: the battery rules."""
        d = self.drones[k]
        if not math.isfinite(vbat):
            return
        d.vbat.append(vbat)
        if d.state in ('stopped', 'lost') or len(d.vbat) < BATTERY_WINDOW:
            return
        level = d.battery()
        if level < d.critical:
            self._set(k, 'stopped', f'battery {level:.2f} V below critical {d.critical:g} V')
        elif level < d.warning and d.state in ('takeoff', 'flying'):
            reason = f'battery {level:.2f} V below warning {d.warning:g} V'
            self._set(k, 'returning' if d.state == 'flying' else 'landing', reason)

    def on_reference(self, k: int, v: np.ndarray) -> None:
        """Drone k's agent's p^v (accepted by the guard): its setpoint while it flies."""
        if self.odometry_allowed(k):
            self.drones[k].setpoint = np.asarray(v, dtype=float)

    def _set(self, k: int, state: str, reason: str) -> None:
        d = self.drones[k]
        if d.state != state:
            d.state, d.reason = state, reason
            self.events.append((k, f'{state}: {reason}' if reason else state))

    # ------------------------------------------------------------ operator
    def land_all(self, reason: str) -> None:
        """Every airborne drone lands (the operator's land): governed back to its start
        pose while the agents govern, or once a hold ends (a link lost for a moment), else
        straight down."""
        holding = self.phase == 'holding' and self.resume in GOVERNED
        governed = self.phase in GOVERNED or holding
        if holding:
            self.resume, self.land_at = 'returning', None     # when the links are back
        else:
            self.phase = 'returning' if governed else 'landing'
        for k, d in enumerate(self.drones):
            if d.state in ('flying', 'returning') and governed:
                self._set(k, 'returning', reason)
            elif d.state in ('takeoff', 'flying', 'connected', 'returning'):
                self._set(k, 'landing', reason)

    def stop_all(self, reason: str) -> None:
        """Every drone stopped (the emergency stop)."""
        self.phase = 'stopped'
        for k in range(len(self.drones)):
            self._set(k, 'stopped', reason)

    # ------------------------------------------------------------ the radio tick
    def check_links(self, now: float) -> None:
        """The lost-link rule at ``now`` [s]."""
        for k, d in enumerate(self.drones):
            if d.state in ('stopped', 'lost') or d.x is None:
                continue
            if now - d.x_at > self.link_timeout:
                if d.lost_at is None:
                    d.lost_at = now
                    self.events.append((k, f'link lost: no state for {now - d.x_at:.2f} s'))
                if now - d.x_at > COMMANDER_WDT_STABILIZE:
                    self._set(k, 'lost', f'no state for {now - d.x_at:.2f} s')
            elif d.lost_at is not None:
                d.lost_at = None
                self.events.append((k, 'link back'))
        lost = any(d.lost_at is not None or d.state == 'lost' for d in self.drones)
        if lost and self.phase in ('flying', 'returning'):
            self.resume, self.phase = self.phase, 'holding'
        elif (not lost and self.phase == 'holding'
              and not any(d.state == 'lost' for d in self.drones)):
            self.phase = self.resume

    def commands(self, now: float) -> list[tuple[int, str, np.ndarray | None]]:
        """What to send each drone this radio tick: (k, 'position', v), (k, 'stop', None)
        or (k, 'emergency', None), and to its agent (k, 'goal', its start pose) when its
        return begins; drones owed nothing are left out."""
        self.check_links(now)
        if self.phase == 'holding' and self.resume == 'returning':
            self._wait_for_links(now)
        out: list[tuple[int, str, np.ndarray | None]] = []
        if self.phase == 'takeoff':
            self._takeoff(now)
        for k, d in enumerate(self.drones):
            if d.state == 'stopped':
                if d.setpoint is not None:               # once, then nothing more
                    out.append((k, 'emergency', None))
                    d.setpoint = None
                continue
            if d.state == 'lost' or d.lost_at is not None or d.setpoint is None:
                continue
            if d.state == 'returning' and self.phase != 'holding':
                if d.return_at is None:                  # its agent is told its start pose
                    d.return_at = now
                    out.append((k, 'goal', d.start.copy()))
                self._return(k, d, now)
            if d.state == 'landing':
                self._descend(k, d)
                if d.state == 'stopped':
                    out.append((k, 'stop', None))
                    d.setpoint = None
                    continue
            out.append((k, 'position', d.setpoint.copy()))
        return out

    def _takeoff(self, now: float) -> None:
        """Each drone's take-off setpoint; the flight starts when all have arrived."""
        ready = True
        for d in self.drones:
            if d.state == 'connected' and d.x is not None:
                d.state, d.takeoff_from, d.takeoff_at = 'takeoff', np.append(
                    d.x[POS], d.start[3]), now
            if d.state != 'takeoff':
                ready = ready and d.state == 'flying'
                continue
            path = d.start - d.takeoff_from
            length = float(np.linalg.norm(path[:3]))
            s = 1.0 if length == 0.0 else min(1.0, self.takeoff_speed * (now - d.takeoff_at)
                                              / length)
            d.setpoint = d.takeoff_from + s * path
            arrived = (s >= 1.0 and d.x is not None
                       and np.linalg.norm(d.x[POS] - d.start[:3]) < ARRIVED
                       and np.linalg.norm(d.x[VEL]) < SETTLED)
            ready = ready and arrived
        if ready:
            self.phase = 'flying'
            for k, d in enumerate(self.drones):
                if d.state == 'takeoff':
                    d.setpoint = d.start.copy()
                    self._set(k, 'flying', 'at its start pose')

    def _wait_for_links(self, now: float) -> None:
        """A land asked during a hold waits for the links; after ``return_timeout`` every
        returning drone descends from where it is."""
        if self.land_at is None:
            self.land_at = now
        elif now - self.land_at > self.return_timeout:
            self._descend_returning(f'links not back {self.return_timeout:g} s after the '
                                    'land: descending where it is')

    def _return(self, k: int, d: DroneState, now: float) -> None:
        """Drone k returning: at its start pose (or after ``return_timeout``) it lands;
        the operator's land waits for every returning drone, so they descend together."""
        if d.back:
            return
        d.back = (d.x is not None and np.linalg.norm(d.x[POS] - d.start[:3]) < ARRIVED
                  and np.linalg.norm(d.x[VEL]) < SETTLED)
        if d.back:
            d.setpoint = d.start.copy()
        elif now - d.return_at > self.return_timeout:
            d.back = True
            self.events.append((k, f'not back at its start pose after '
                                   f'{self.return_timeout:g} s: descending where it is'))
        if not d.back:
            return
        if self.phase != 'returning':                    # a battery landing: this one
            self._set(k, 'landing', d.reason)
            return
        if all(o.state != 'returning' or o.back for o in self.drones):
            self._descend_returning()                    # together

    def _descend_returning(self, event: str = '') -> None:
        """Every returning drone descends from here on (``event``: said of each)."""
        self.phase = 'landing'
        for k, d in enumerate(self.drones):
            if d.state == 'returning':
                if event:
                    self.events.append((k, event))
                self._set(k, 'landing', d.reason)

    def _descend(self, k: int, d: DroneState) -> None:
        """One radio period of a vertical descent at ``land_speed``; stopped on the floor."""
        d.setpoint = d.setpoint.copy()
        d.setpoint[2] = max(0.0, d.setpoint[2] - self.land_speed * self.period)
        if d.setpoint[2] <= 0.0 and d.x is not None and d.x[2] < FLOOR:
            self._set(k, 'stopped', 'landed')

    def states(self) -> np.ndarray:
        """Every drone's last 12-state (N, 12) (NaN rows: none yet)."""
        return np.array([np.full(12, np.nan) if d.x is None else d.x for d in self.drones])

    @property
    def landed(self) -> bool:
        """Every drone down after :meth:`land_all` (stopped, or lost on the way)."""
        return self.phase == 'landing' and all(d.state in ('stopped', 'lost')
                                               for d in self.drones)

    def odometry_allowed(self, k: int) -> bool:
        """Whether drone k's agent may see its odometry now (it governs it)."""
        return self.phase in GOVERNED and self.drones[k].state in GOVERNED
