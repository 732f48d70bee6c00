"""One drone's link through cflib, without ROS: connect, read and write parameters, the state
and status log blocks, setpoints, arming and the emergency stop. The only module of the
package that imports cflib (``pip install 'derg_ros[crazyflie]'``), and only when a
:class:`DroneLink` is made.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from derg_ros.core.params import ControlGains, VehicleParams
from derg_ros.crazyflie.onboard import (
    PSC_PARAMS,
    STATE_LOG,
    STATUS_LOG,
    STATUS_RATE,
    gain_mismatches,
    state_of_log,
)
from derg_ros.crazyflie.swarm_config import Drone

StateCallback = Callable[[np.ndarray, float], None]
"""Called from cflib's thread with a 12-state x and its receive time [s; time.monotonic]."""
StatusCallback = Callable[[dict[str, float], float], None]
"""Called with the status block's values (:data:`~derg_ros.crazyflie.onboard.STATUS_LOG`)."""


def import_cflib() -> Any:
    """cflib with its drivers initialised; ImportError naming the extra to install."""
    try:
        import cflib.crtp
    except ImportError as exc:
        raise ImportError("crazyflie_bridge needs cflib: pip install 'derg_ros[crazyflie]' "
                          f'({exc})') from None
    cflib.crtp.init_drivers()
    # the bridge keeps no TOC cache (rw_cache=None: each connect reads the TOCs anew), which
    # cflib's cache warns about at every connect
    logging.getLogger('cflib.crazyflie.toccache').setLevel(logging.ERROR)
    return cflib


class DroneLink:
    """One :class:`~derg_ros.crazyflie.swarm_config.Drone` through cflib."""

    def __init__(self, drone: Drone, *, on_lost: Callable[[str], None]) -> None:
        import_cflib()
        from cflib.crazyflie import Crazyflie

        self.drone = drone
        self.cf = Crazyflie(rw_cache=None)
        self.on_lost = on_lost
        self.on_state: StateCallback | None = None
        self.on_status: StatusCallback | None = None
        """Set by :meth:`start_logs`."""
        self.connected = threading.Event()
        self.failure: str | None = None
        self.latency_ms = math.nan
        """cflib's 95th-percentile round trip of its link pings [ms]."""
        self.sent = 0
        """Setpoints sent."""
        self.cf.fully_connected.add_callback(lambda uri: self.connected.set())
        self.cf.connection_failed.add_callback(self._failed)
        self.cf.connection_lost.add_callback(lambda uri, msg: self.on_lost(str(msg)))
        self.cf.link_statistics.latency_updated.add_callback(self._latency)
        self.logs: list[Any] = []

    def _failed(self, uri: str, message: str) -> None:
        self.failure = str(message).splitlines()[0] if message else 'connection failed'
        self.connected.set()

    def _latency(self, latency: float) -> None:
        self.latency_ms = float(latency)

    def connect(self, timeout: float) -> str | None:
        """Open the link and wait for cflib's full connection (TOCs and parameters read);
        None, or why it failed."""
        self.cf.open_link(self.drone.uri)
        if not self.connected.wait(timeout):
            self.close()
            return f'no answer within {timeout:g} s'
        if self.failure is not None:
            self.close()
            return self.failure
        return None

    def read_params(self, names: tuple[str, ...] | list[str]) -> dict[str, str | None]:
        """Each parameter's value as cflib read it on connect (None: not in the drone's
        TOC)."""
        out: dict[str, str | None] = {}
        for name in names:
            group, _, short = name.partition('.')
            out[name] = self.cf.param.values.get(group, {}).get(short)
        return out

    def write_params(self, params: dict[str, float]) -> list[str]:
        """Write ``params`` (name -> value); the names the drone does not have."""
        missing = []
        for name, value in params.items():
            if self.cf.param.toc.get_element_by_complete_name(name) is None:
                missing.append(name)
                continue
            self.cf.param.set_value(name, value)
        return missing

    def start_logs(self, *, rate: float, on_state: StateCallback,
                   on_status: StatusCallback) -> None:
        """The state block at ``rate`` [Hz], each to ``on_state``, and the status block at
        :data:`~derg_ros.crazyflie.onboard.STATUS_RATE`, each to ``on_status``."""
        self.on_state, self.on_status = on_state, on_status
        from cflib.crazyflie.log import LogConfig

        for name, variables, hz, callback in (('derg_state', STATE_LOG, rate, self._state),
                                              ('derg_status', STATUS_LOG, STATUS_RATE,
                                               self._status)):
            config = LogConfig(name=name, period_in_ms=int(round(1000.0 / hz)))
            for var, kind in variables:
                config.add_variable(var, kind)
            config.data_received_cb.add_callback(callback)
            self.cf.log.add_config(config)
            config.start()
            self.logs.append(config)

    def _state(self, timestamp: int, data: dict, config: Any) -> None:
        received = time.monotonic()
        try:
            x = state_of_log(data)
        except ValueError:
            return
        self.on_state(x, received)

    def _status(self, timestamp: int, data: dict, config: Any) -> None:
        self.on_status(data, time.monotonic())

    def arm(self) -> None:
        self.cf.supervisor.send_arming_request(True)

    def send_position(self, v: np.ndarray) -> None:
        """A position setpoint: v = (x, y, z [m], yaw [rad]), world frame."""
        self.cf.commander.send_position_setpoint(float(v[0]), float(v[1]), float(v[2]),
                                                 math.degrees(float(v[3])))
        self.sent += 1

    def send_external_pose(self, values: np.ndarray) -> None:
        """A motion-capture pose for the drone's estimator: values = (x, y, z [m], qx, qy,
        qz, qw), world frame."""
        self.cf.extpos.send_extpose(*(float(v) for v in values))

    def stop_motors(self) -> None:
        """The generic commander's stop: motors off now (the drone falls if airborne)."""
        self.cf.commander.send_stop_setpoint()

    def emergency_stop(self) -> None:
        """The supervisor's emergency stop: motors off and locked until a reboot."""
        self.cf.supervisor.send_emergency_stop()

    def close(self) -> None:
        try:
            self.cf.close_link()
        except Exception:  # noqa: BLE001 - closing a half-open link must not raise
            pass


def connect_links(drones: list[Drone], *, timeout: float,
                  on_lost: Callable[[Drone, str], None]) -> tuple[list[DroneLink],
                                                                  list[tuple[Drone, str]]]:
    """Each drone's :class:`DroneLink`, connected in parallel (cflib's set-up of one takes
    about two seconds): (the links that connected, [(drone, why) of each that did not])."""
    links = [DroneLink(d, on_lost=lambda msg, d=d: on_lost(d, msg)) for d in drones]
    results: dict[int, str | None] = {}

    def connect(k: int) -> None:
        results[k] = links[k].connect(timeout)

    threads = [threading.Thread(target=connect, args=(k,), daemon=True)
               for k in range(len(links))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout + 5.0)
    ok = [link for k, link in enumerate(links) if k in results and results[k] is None]
    failed = [(link.drone, results.get(k) or 'no answer') for k, link in enumerate(links)
              if results.get(k, 'no answer') is not None]
    return ok, failed


def on_board_problems(links: list[DroneLink], *, vehicle: VehicleParams,
                      gains: ControlGains, settle: float) -> tuple[list[str], list[str]]:
    """Write each drone's ``firmware_params``, then read back its ``dergPsc`` parameters
    (waiting up to ``settle`` [s] for writes to land): (warnings: parameters a drone does
    not have, problems: every ``dergPsc`` value that is not the design's, by drone)."""
    warnings = []
    for link in links:
        missing = link.write_params(link.drone.firmware_params)
        if missing:
            warnings.append(f'{link.drone.name}: no parameter {missing} on the drone; not '
                            'written')
    deadline = time.monotonic() + settle
    while True:
        problems = [f'{link.drone.name} {line}' for link in links
                    for line in gain_mismatches(link.read_params(PSC_PARAMS), vehicle, gains)]
        if not problems or time.monotonic() > deadline:
            return warnings, problems
        time.sleep(0.05)


def close_all(links: list[DroneLink]) -> None:
    """Close every link (what was sent stays sent)."""
    for link in links:
        link.close()
