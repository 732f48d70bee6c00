"""``derg_run``: start a whole swarm graph for a scenario, record it, then summarise it.

``derg_run SCENARIO --out DIR [--layout single|process] [--policy P] [--delay S]
[--jitter S] [--loss P] [--duration S] [--domain-id N] [--agent-netns NS,...] [--no-plots]``

No launch package is needed. The script sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
and a fresh ``ROS_DOMAIN_ID``, then starts, as child processes in its own process group:
``derg_recorder`` (MCAP), ``sim_world``, ``radio_bridge`` (swarms), the agents (one
``derg_agent`` process each, or one ``derg_swarm`` process) and the goal player (``derg_goal
--play``) or the scripted wand (``wand_teleop``). Ctrl-C reaches every child (same process
group); each is then waited for, and killed by PID only if it does not exit. Afterwards it
writes ``DIR/run.mcap``, ``DIR/summary.json``, ``DIR/trajectory.csv``, the figures of
``derg_sim`` and ``DIR/graph.json`` (arrival rates at the recorder; each 500 Hz node's own
tick statistics and real-time factor, :mod:`derg_ros.runtime.pacing`), and ``DIR/logs/``.

With ``--agent-netns`` the agents run in other network namespaces, "hosts" joined by a
real (virtual) network that ``scripts/multihost.sh`` builds, one ``derg_swarm`` (or one
``derg_agent`` per agent) in each; every node then discovers its peers over that subnet.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

from derg_msgs_py import STATE_RATES
from derg_ros.config.files import config_dir
from derg_ros.config.scenario import add_scenario_overrides, load_scenario, with_overrides
from derg_ros.core.checks import ConfigError
from derg_ros.nodes.graph_spec import LAYOUTS, graph_nodes
from derg_ros.nodes.lifecycle import STACKS_SIGNAL
from derg_ros.nodes.parameters import resolve_config
from derg_ros.nodes.run_outputs import machine_cpu, write_run_outputs
from derg_ros.nodes.status import StatusListener

MAX_DOMAIN_ID = 232
"""Largest ROS_DOMAIN_ID whose DDS ports fit in 16 bits."""
STARTUP_TIMEOUT = 300.0
"""Seconds a node may take to log that it is ready (or the player that it is playing): a
first start without numba's cache compiles its tick before ready, up to a minute a node
on two busy cores."""
DISCOVERY = 1.0
"""Seconds given to the ready nodes to discover each other before the player starts."""
FASTDDS_PROFILE = 'fastdds_shm.xml'
"""The Fast DDS profile of config/ that the nodes of a one-host run get (shared memory with a
30 ms port health check, UDP on loopback; the file says why), unless the variable below is
set already."""
FASTDDS_PROFILE_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
PLAYER_END_SLACK = 0.5
"""The player (wand_teleop) may exit 0 this long before the scenario's end [s]."""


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
        (``lifecycle.StopRequest``), and :meth:`stop` signals again and then escalates."""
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


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``derg_run``: every option with its default and help
    (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='derg_run', description=__doc__.splitlines()[0])
    parser.add_argument('scenario', help='scenario YAML (path or relative to config/)')
    parser.add_argument('--out', required=True)
    parser.add_argument('--layout', choices=LAYOUTS, default='single')
    parser.add_argument('--duration', type=float, default=None,
                        help='scenario seconds to run (default: the scenario duration)')
    parser.add_argument('--domain-id', type=int, default=None)
    parser.add_argument('--max-catch-up', type=int, default=None,
                        help='missed 2 ms steps a late tick runs at most (agents, sim_world)')
    parser.add_argument('--realtime', type=int, default=0, metavar='PRIO',
                        help='run sim_world, radio_bridge and the agents under SCHED_RR at '
                             'this priority (1-99; needs CAP_SYS_NICE or ulimit -r; '
                             'default 0: off)')
    parser.add_argument('--record-states', choices=STATE_RATES, default='full',
                        help="log the odometry and p^v at 500 Hz (full, default) or at the "
                             "radio's rate (radio: their /cf{i}/radio/* copies; the recorder "
                             'then reads no 500 Hz stream of them)')
    parser.add_argument('--live', type=int, nargs='?', const=8765, default=0, metavar='PORT',
                        help='serve the 3-D scene live to Foxglove (WebSocket on '
                             '127.0.0.1:PORT, default 8765) and RViz markers on /derg/markers '
                             '(default: off; scene.mcap is written either way)')
    parser.add_argument('--agent-netns', default=None, metavar='NS,NS,...',
                        help='spread the agents over these network namespaces (contiguous '
                             'blocks, one derg_swarm each with --layout single); sim_world, '
                             'radio_bridge, the recorder and the player stay where derg_run '
                             'runs. Discovery is then SUBNET, over UDP only, so that all '
                             'traffic between hosts crosses their network (needs root; '
                             'scripts/multihost.sh builds the namespaces)')
    parser.add_argument('--no-plots', action='store_true')
    add_scenario_overrides(parser)
    parser.epilog = (
        'The whole ROS graph for a scenario (`--agent-netns`: the agents spread over '
        'network namespaces, one `derg_swarm -p ids:=[...]` each, discovery over their '
        'subnet; `scripts/multihost.sh` builds them, `docs/scaling_out.md`), recorded to '
        '`DIR/run.mcap` (the odometry and p^v at 500 Hz, or with `--record-states radio` '
        'their radio-rate copies; `DIR` is a rosbag2 folder: `metadata.yaml` beside it, '
        'so `ros2 bag info DIR` and rosbags open it; a log cut by a killed recorder is '
        'recovered into a complete one, the cut file kept as `run.mcap.cut`), then the '
        "`derg_sim` outputs from the log and `DIR/graph.json` (each node's tick "
        'statistics, arrival rates, neighbour-data age, CPU per node, VM steal). While it '
        "runs it prints a status line every 5 s (the recorder's `status_period`): seconds "
        "since the first goal, the odometry's arrival share of 500 Hz, agents within 0.1 "
        "m of their goal, the smallest pair distance so far (sim_world's minimum over "
        "every physics step, from `/sim_world/clearance`; `(sampled)` at the recorder's "
        "drains when no sim_world runs), agents holding. `summary.json`'s `flight` holds "
        "sim_world's minima over the whole run (pair distance, obstacle and wall "
        'clearance, `collision`, `wall_violation`); its `min_pair_distance` compares only '
        'states of one stamp. `DIR/scene.mcap` holds the 3-D scene as '
        'foxglove.SceneUpdate at 10 Hz: drones coloured by Δ (red 0, green ≥ 1), their '
        "p^v and goals, obstacles with their ζ_o margins, walls. Open it in Foxglove's "
        '3-D panel beside `run.mcap`. `--live` also serves it on a Foxglove WebSocket '
        '(`ws://127.0.0.1:8765`) and publishes `visualization_msgs/MarkerArray` on '
        '`/derg/markers` for RViz. `python -m derg_ros.nodes.scene DIR/scene.mcap --png '
        'top.png` draws a top view from the messages '
        '(`docs/figures/scene_fig13_top.png`).')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_run``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    path = resolve_config(args.scenario)
    try:
        scenario = load_scenario(path, policy=args.policy, reference_filter=args.filter)
        # checked here, before any node starts; radio_bridge applies them (its parameters)
        with_overrides(scenario, delay=args.delay, jitter=args.jitter, loss=args.loss)
    except ConfigError as exc:
        print(f'derg_run: {exc}', file=sys.stderr)
        return 2
    if args.domain_id is not None and not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        print(f'derg_run: --domain-id {args.domain_id} is outside [0, {MAX_DOMAIN_ID}] (DDS '
              'maps the domain id to UDP ports; ROS 2 recommends 0-101 on Linux)',
              file=sys.stderr)
        return 2
    if not 0 <= args.realtime <= 99:
        print(f'derg_run: --realtime {args.realtime} is outside [0, 99] (SCHED_RR priorities '
              'are 1-99; 0 leaves the normal scheduler)', file=sys.stderr)
        return 2
    netns = [n for n in (args.agent_netns or '').split(',') if n]
    if args.agent_netns is not None and not netns:
        print('derg_run: --agent-netns: expected comma-separated network namespaces',
              file=sys.stderr)
        return 2
    missing = [n for n in netns if not Path('/run/netns', n).exists()]
    if missing:
        print(f'derg_run: --agent-netns: no network namespace {", ".join(missing)} (ip netns '
              'list; scripts/multihost.sh creates them)', file=sys.stderr)
        return 2
    if len(netns) > scenario.n_agents:
        print(f'derg_run: --agent-netns: {len(netns)} hosts for {scenario.n_agents} agents',
              file=sys.stderr)
        return 2
    duration = args.duration or scenario.duration
    scenario = replace(scenario, duration=duration)   # the summary covers the run's window
    out = Path(args.out)
    logs = out / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    domain = args.domain_id if args.domain_id is not None else fresh_domain_id()
    env = node_environment(domain, across_hosts=bool(netns))
    take_stop_signals()
    graph = Graph(logs, env)
    listener = None             # derg_run's ear on /derg/status, on the run's domain
    mcap = out / 'run.mcap'

    spread = f', agents over network namespaces {",".join(netns)}' if netns else ''
    print(f'derg_run: {scenario.name}, {scenario.n_agents} agents, layout {args.layout}, '
          f'ROS_DOMAIN_ID={domain}, {duration:g} s{spread}')
    code = 0
    ended_early: dict[str, dict] = {}
    playing: float | None = None
    player: str | None = None
    cpu0: dict[str, float] = {}
    wall0, machine0 = time.monotonic(), machine_cpu()
    try:
        listener = StatusListener(domain_id=domain, on_progress=lambda status: print(
            'derg_run: ' + status.detail, flush=True),        # the recorder's status lines
            discovery=env['ROS_AUTOMATIC_DISCOVERY_RANGE'])
        nodes = graph_nodes(scenario, path.resolve(), layout=args.layout,
                            record=mcap.resolve(), record_states=args.record_states,
                            live_port=args.live, jitter=args.jitter or 0.0, delay=args.delay,
                            loss=args.loss, tick_stats=logs.resolve(),
                            max_catch_up=args.max_catch_up, realtime=args.realtime,
                            hosts=len(netns))
        for spec in nodes:
            if not spec.player:
                host = netns[spec.block] if spec.block is not None else None
                graph.start(spec.name, in_netns(host, spec.command(sys.executable)))
        listener.wait_for('ready', graph.pids(), STARTUP_TIMEOUT, graph.failed)
        time.sleep(DISCOVERY)
        spec = next(n for n in nodes if n.player)
        player = spec.name
        graph.start(player, spec.command(sys.executable))
        playing = listener.wait_for('playing', {player: graph.pids()[player]},
                                    STARTUP_TIMEOUT, graph.failed)[player].t
        # scenario time runs from the player's own 'playing' stamp (ROS time: the system
        # clock), not from when this process heard it (late on a loaded machine)
        def scenario_time() -> float:
            return time.time() - playing

        end = time.monotonic() + duration + 1.0 - max(scenario_time(), 0.0)
        cpu0, wall0, machine0 = graph.cpu_seconds(), time.monotonic(), machine_cpu()
        while time.monotonic() < end:
            time.sleep(0.2)
            for name, exit_code in graph.exited().items():
                at = scenario_time()
                if name in ended_early or (name == player and exit_code == 0
                                           and at >= duration - PLAYER_END_SLACK):
                    continue      # the wand script ends on its own at the scenario's end
                ended_early[name] = {'exit_code': exit_code, 'at': round(at, 3)}
                print(f'derg_run: {name} ended early, exit code {exit_code}, {at:.1f} s '
                      f'into the scenario (see {logs / (name + ".log")}); the rest run on, '
                      'and the run will exit 1', file=sys.stderr)
    except KeyboardInterrupt:
        print('derg_run: interrupted; stopping the graph', file=sys.stderr)
        code = 130
    except TerminatedError:
        print('derg_run: terminated; stopping the graph', file=sys.stderr)
        code = 143
    except RuntimeError as exc:
        print(f'derg_run: {exc}', file=sys.stderr)
        code = 1
    finally:
        cpu1, span = graph.cpu_seconds(), time.monotonic() - wall0
        busy = {n: (cpu1[n] - cpu0[n]) / span for n in cpu1 if n in cpu0}
        machine = [(b - a) / span for a, b in zip(machine0, machine_cpu())]
        for sig in (signal.SIGINT, signal.SIGTERM):   # nothing may cut the stop short
            signal.signal(sig, signal.SIG_IGN)
        # SIGINT to every child, also after a Ctrl-C to the whole group: a node that has it
        # already only sees its stop flag set again
        codes = graph.stop()
        realtime = realtime_applied(listener, graph.pids())
        duplicates = duplicate_sources(listener, graph.pids())
        if listener is not None:
            listener.close()
    print(f'derg_run: exit codes {codes}')
    causes = [f'{name} ended early (exit code {e["exit_code"]}, {e["at"]:g} s into the '
              'scenario)' for name, e in ended_early.items()]
    if code == 1:
        causes.append('the graph did not start')
    elif code in (130, 143):
        causes.append('stopped by ' + ('Ctrl-C' if code == 130 else 'SIGTERM') +
                      ' before the scenario ended')
    if code != 1:                 # a graph that did not start has its refusals in its logs
        causes += unclean_stops(codes, ended_early, player)
    if (ended_early or causes) and code == 0:
        code = 1
    if not mcap.exists():
        print(f'derg_run: no {mcap}: nothing to summarise', file=sys.stderr)
        (out / 'graph.json').write_text(json.dumps(
            {'layout': args.layout, 'domain_id': domain, 'exit_codes': codes,
             'incomplete': True, 'incomplete_causes': causes + ['no log'],
             'ended_early': ended_early}, indent=2))
        return code or 1
    return write_run_outputs(out, mcap, logs, scenario, args, playing, codes, causes,
                             ended_early, domain, busy, machine, code, realtime,
                             duplicates=duplicates)


if __name__ == '__main__':
    sys.exit(main())
