"""The processes of a derg_run graph: their environment (domain, discovery, the Fast DDS
profile), each node started as a child in derg_run's process group that stops with it, the
stop signals, what the status topic says of them once stopped (real-time scheduling,
doubled sources, unclean stops), and the landing of crazyflie_bridge's drones at the
scenario's end.
"""

from __future__ import annotations

import ctypes
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

from derg_ros.config.files import config_dir
from derg_ros.nodes.status import StatusListener
from derg_ros.nodes.teardown import STACKS_SIGNAL

FASTDDS_PROFILE = 'fastdds_shm.xml'
"""The Fast DDS profile of config/ that the nodes of a one-host run get (shared memory with a
30 ms port health check, UDP on loopback; the file says why), unless the variable below is
set already."""


FASTDDS_PROFILE_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def fresh_domain_id() -> int:
    """A domain id in [1, 100] not shared with concurrent runs (by PID and time)."""
    return random.Random(os.getpid() * 1_000_003 + time.time_ns()).randint(1, 100)


def in_netns(netns: str | None, cmd: list[str]) -> list[str]:
    """``cmd`` run in the network namespace ``netns`` (``ip netns exec`` sets the
    namespace and then executes the command: the same process, so signals and the
    status' process id are the node's own)."""
    return cmd if netns is None else ['ip', 'netns', 'exec', netns, *cmd]


PR_SET_PDEATHSIG = 1
"""prctl(2) option: the signal a process gets when the thread that started it ends."""


_prctl = getattr(ctypes.CDLL(None, use_errno=True), 'prctl', None) if sys.platform.startswith(
    'linux') else None                 # resolved here: a forked child only calls it


_DERG_RUN = os.getpid()


def _ignore_sigint() -> None:
    """In a child, before it executes: SIGINT ignored (Python then installs no
    KeyboardInterrupt handler of its own), and, on Linux, SIGTERM when derg_run itself ends
    without stopping it (kill -9, a crash): the node then stops cleanly (the recorder
    closes its log) instead of running on as an orphan."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if _prctl is not None:
        _prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != _DERG_RUN:    # derg_run ended before the request was made
            os._exit(1)


def node_environment(domain: int, *, across_hosts: bool) -> dict[str, str]:
    """The environment of a run's nodes on ``domain``; derg_run's own (its listener) is set
    to match. One host: discovery on LOCALHOST and :data:`FASTDDS_PROFILE` unless a profile
    is set already. Across (namespace) hosts: discovery on SUBNET, UDP only (no shared
    memory between "hosts": every sample crosses the network)."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET' if across_hosts
               else 'LOCALHOST', ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1')
    if across_hosts:
        env['FASTDDS_BUILTIN_TRANSPORTS'] = os.environ['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'
    else:
        env[FASTDDS_PROFILE_VARIABLE] = os.environ.setdefault(
            FASTDDS_PROFILE_VARIABLE, str(config_dir() / FASTDDS_PROFILE))
    return env


class Graph:
    """Child processes of one run."""

    def __init__(self, logs: Path, env: dict[str, str]) -> None:
        self.logs = logs
        self.env = env
        self.children: list[tuple[str, subprocess.Popen, object]] = []

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        """Start one child with its output in logs/<name>.log.

        The child starts with SIGINT ignored, so that a Ctrl-C during its imports (a player
        started late, on a loaded machine) does not end it with a KeyboardInterrupt
        traceback; every node takes SIGINT and SIGTERM as soon as it has started
        (``teardown.StopRequest``), and :meth:`stop` signals again and then escalates."""
        log = open(self.logs / f'{name}.log', 'w')  # noqa: SIM115
        proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                preexec_fn=_ignore_sigint)
        self.children.append((name, proc, log))
        return proc

    def pids(self) -> dict[str, int]:
        """Each child's process id by name (how /derg/status names it)."""
        return {name: proc.pid for name, proc, _ in self.children}

    def failed(self) -> list[str]:
        """Children that already exited with an error."""
        return [n for n, p, _ in self.children if p.poll() not in (None, 0)]

    def exited(self) -> dict[str, int]:
        """Children that already exited, for whatever reason, with their exit codes
        (negative: the signal that ended them)."""
        return {n: p.returncode for n, p, _ in self.children if p.poll() is not None}

    def cpu_seconds(self) -> dict[str, float]:
        """CPU time [s] (user + system) each running child has used (Linux /proc)."""
        out = {}
        tick = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100
        for name, proc, _ in self.children:
            try:
                fields = Path(f'/proc/{proc.pid}/stat').read_text().rsplit(')', 1)[1].split()
                out[name] = (int(fields[11]) + int(fields[12])) / tick
            except (OSError, IndexError, ValueError):
                continue
        return out

    def stop_child(self, name: str, grace: float = 5.0) -> None:
        """SIGINT the child ``name`` by PID and wait up to ``grace`` [s] (then SIGTERM);
        :meth:`stop` still collects its exit code."""
        for child, proc, _ in self.children:
            if child == name and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=grace)
                except subprocess.TimeoutExpired:
                    proc.send_signal(signal.SIGTERM)

    def stop(self, grace: float = 8.0) -> dict[str, int]:
        """SIGINT each child by PID, wait, then SIGTERM/SIGKILL the stragglers."""
        for _, proc, _ in self.children:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        end = time.monotonic() + grace
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for name, proc, _ in self.children:
                try:
                    proc.wait(timeout=max(0.1, end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    if sig == signal.SIGKILL:     # where it hangs goes into its log first
                        print(f'derg_run: {name} still running {grace + 2:g} s after SIGINT; '
                              'its stacks are in its log', file=sys.stderr)
                        proc.send_signal(STACKS_SIGNAL)
                        time.sleep(0.5)
                    proc.send_signal(sig)
            end = time.monotonic() + 2.0
        codes = {}
        for name, proc, log in self.children:
            proc.wait()
            log.close()
            codes[name] = proc.returncode
        return codes


def unclean_stops(codes: dict[str, int], ended_early: dict[str, dict],
                  player: str | None = None) -> list[str]:
    """One error cause per node that did not end with exit code 0 when the graph was
    stopped (killed after the grace, or failing in its teardown: its log and tick record
    may be cut); the nodes that ended early are told apart already. The ``player``
    (derg_goal, wand_teleop) has played its part: the stop signal itself ending it is
    not an error."""
    stop_signals = (-signal.SIGINT, -signal.SIGTERM)
    return [f'{name} did not stop cleanly (exit code {code}'
            f'{": killed after the grace" if code == -signal.SIGKILL else ""}; its tick '
            'statistics and the end of its log may be missing)'
            for name, code in codes.items() if code != 0 and name not in ended_early
            and not (name == player and code in stop_signals)]


def realtime_applied(listener: StatusListener | None, pids: dict[str, int]
                     ) -> dict[str, bool]:
    """Per node given ``realtime_priority``: whether it runs under SCHED_RR (its
    ``realtime`` status on ``/derg/status``)."""
    out = {}
    for name, pid in pids.items():
        said = listener.get(pid, 'realtime') if listener is not None else None
        if said is not None:
            out[name] = said.detail == 'granted'
    return out


def duplicate_sources(listener: StatusListener | None, pids: dict[str, int]
                      ) -> dict[str, str]:
    """Per node that found several sources for one agent id (sim_world, radio_bridge):
    its last ``duplicate`` status's detail (every duplicate it saw)."""
    out = {}
    for name, pid in pids.items():
        said = listener.get(pid, 'duplicate') if listener is not None else None
        if said is not None and said.detail:
            out[name] = said.detail
    return out


class TerminatedError(Exception):
    """derg_run got SIGTERM."""


def _terminated(_signum: int, _frame: object) -> None:
    raise TerminatedError


def take_stop_signals() -> None:
    """Ctrl-C raises KeyboardInterrupt and SIGTERM :class:`TerminatedError`, even where the
    parent left SIGINT ignored (a shell's background job): either one stops the graph."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _terminated)


LAND_TIMEOUT = 60.0
"""Seconds derg_run waits for crazyflie_bridge's drones to land at the scenario's end: the
governed way back to the start poses (at most the bridge's default ``return_timeout``,
30 s) and the descent (from 2.5 m at its default 0.3 m/s: 8.3 s)."""


def land_crazyflies(listener: StatusListener, graph: Graph, player: str) -> None:
    """At the scenario's end, land every drone of crazyflie_bridge (its ``~/land``) and wait
    until it says ``landed`` (:data:`LAND_TIMEOUT`), so that the stop that follows (an
    emergency stop) finds them on the floor. The ``player`` is stopped first: a goal of a
    scenario cut short would otherwise send an agent elsewhere on its way back to its start
    pose (the bridge's governed landing)."""
    from std_srvs.srv import Trigger

    graph.stop_child(player)

    client = listener.node.create_client(Trigger, '/crazyflie_bridge/land')
    try:
        if not client.wait_for_service(timeout_sec=5.0):
            print('derg_run: crazyflie_bridge offers no land service; stopping the drones '
                  'where they are', file=sys.stderr)
            return
        client.call_async(Trigger.Request())
        print('derg_run: landing the Crazyflies', flush=True)
        listener.wait_for('landed', {'crazyflie_bridge': graph.pids()['crazyflie_bridge']},
                          LAND_TIMEOUT, graph.failed)
        print('derg_run: every Crazyflie landed', flush=True)
    except RuntimeError as exc:
        print(f'derg_run: {exc}; stopping the drones where they are', file=sys.stderr)
    finally:
        listener.node.destroy_client(client)
