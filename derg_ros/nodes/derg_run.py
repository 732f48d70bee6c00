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
import json
import signal
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from derg_msgs_py import STATE_RATES
from derg_ros.config.files import resolve_config
from derg_ros.config.overrides import add_scenario_overrides, with_overrides
from derg_ros.config.plant import PAPER_PLANT, PLANT_HELP, parse_plant
from derg_ros.config.scenario import Scenario, load_scenario
from derg_ros.core.checks import ConfigError
from derg_ros.nodes.graph_processes import (
    Graph,
    TerminatedError,
    duplicate_sources,
    fresh_domain_id,
    in_netns,
    land_crazyflies,
    node_environment,
    realtime_applied,
    take_stop_signals,
    unclean_stops,
)
from derg_ros.nodes.graph_spec import LAYOUTS, graph_nodes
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


PLAYER_END_SLACK = 0.5
"""The player (wand_teleop) may exit 0 this long before the scenario's end [s]."""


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
    parser.add_argument('--plant', default=PAPER_PLANT, metavar='PLANT',
                        help=f"sim_world's vehicles, the agents' design unchanged: {PLANT_HELP}")
    parser.add_argument('--crazyflies', default=None, metavar='FILE',
                        help='fly the Crazyflies of this Crazyswarm2 crazyflies.yaml through '
                        'crazyflie_bridge (cflib) instead of sim_world: real ones, or the '
                        'virtual ones of derg_virtual_cf (docs/crazyflies.md)')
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


def refused_options(args: argparse.Namespace, scenario: Scenario) -> str | None:
    """What is wrong with the options that the parser cannot see (a domain id DDS cannot
    map, a priority SCHED_RR has not, network namespaces that do not exist or outnumber the
    agents), or None."""
    if args.domain_id is not None and not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        return (f'--domain-id {args.domain_id} is outside [0, {MAX_DOMAIN_ID}] (DDS maps the '
                'domain id to UDP ports; ROS 2 recommends 0-101 on Linux)')
    if not 0 <= args.realtime <= 99:
        return (f'--realtime {args.realtime} is outside [0, 99] (SCHED_RR priorities are '
                '1-99; 0 leaves the normal scheduler)')
    netns = agent_netns(args)
    if args.agent_netns is not None and not netns:
        return '--agent-netns: expected comma-separated network namespaces'
    missing = [n for n in netns if not Path('/run/netns', n).exists()]
    if missing:
        return (f'--agent-netns: no network namespace {", ".join(missing)} (ip netns list; '
                'scripts/multihost.sh creates them)')
    if len(netns) > scenario.n_agents:
        return f'--agent-netns: {len(netns)} hosts for {scenario.n_agents} agents'
    if args.crazyflies is not None and args.plant != PAPER_PLANT:
        return ("--plant chooses sim_world's vehicles; with --crazyflies the drones fly "
                '(give derg_virtual_cf its --plant)')
    return None


def agent_netns(args: argparse.Namespace) -> list[str]:
    """The network namespaces of ``--agent-netns`` (none: every node on this host)."""
    return [n for n in (args.agent_netns or '').split(',') if n]


@dataclass
class Flight:
    """What a run learns while it flies, kept when it is cut short: the player, when it
    started playing (its own ROS-time stamp), the nodes that ended early, and the CPU
    clocks at the start of the measured window."""

    player: str | None = None
    playing: float | None = None
    ended_early: dict[str, dict] = field(default_factory=dict)
    cpu0: dict[str, float] = field(default_factory=dict)
    wall0: float = field(default_factory=time.monotonic)
    machine0: list[float] = field(default_factory=machine_cpu)


def fly(flight: Flight, graph: Graph, listener: StatusListener, nodes: list,
        netns: list[str], duration: float, logs: Path) -> None:
    """Start every node but the player, wait until all are ready, start the player, and
    watch the graph until the scenario's end, noting every node that ends early."""
    for spec in nodes:
        if not spec.player:
            host = netns[spec.block] if spec.block is not None else None
            graph.start(spec.name, in_netns(host, spec.command(sys.executable)))
    listener.wait_for('ready', graph.pids(), STARTUP_TIMEOUT, graph.failed)
    time.sleep(DISCOVERY)
    spec = next(n for n in nodes if n.player)
    flight.player = spec.name
    graph.start(spec.name, spec.command(sys.executable))
    flight.playing = listener.wait_for('playing', {spec.name: graph.pids()[spec.name]},
                                       STARTUP_TIMEOUT, graph.failed)[spec.name].t
    # scenario time runs from the player's own 'playing' stamp (ROS time: the system
    # clock), not from when this process heard it (late on a loaded machine)
    def scenario_time() -> float:
        return time.time() - flight.playing

    end = time.monotonic() + duration + 1.0 - max(scenario_time(), 0.0)
    flight.cpu0, flight.wall0, flight.machine0 = (graph.cpu_seconds(), time.monotonic(),
                                                  machine_cpu())
    while time.monotonic() < end:
        time.sleep(0.2)
        for name, exit_code in graph.exited().items():
            at = scenario_time()
            if name in flight.ended_early or (name == spec.name and exit_code == 0
                                              and at >= duration - PLAYER_END_SLACK):
                continue          # the wand script ends on its own at the scenario's end
            flight.ended_early[name] = {'exit_code': exit_code, 'at': round(at, 3)}
            print(f'derg_run: {name} ended early, exit code {exit_code}, {at:.1f} s into '
                  f'the scenario (see {logs / (name + ".log")}); the rest run on, and the run '
                  'will exit 1', file=sys.stderr)
    if 'crazyflie_bridge' in graph.pids() and 'crazyflie_bridge' not in flight.ended_early:
        land_crazyflies(listener, graph, spec.name)


def stop_graph(graph: Graph, listener: StatusListener | None, flight: Flight) -> dict:
    """Stop every node (nothing may cut the stop short) and return what the outputs need:
    the exit codes, each node's and the machine's CPU share over the flight, and whether
    each node ran under SCHED_RR and which topics had two sources."""
    cpu1, span = graph.cpu_seconds(), time.monotonic() - flight.wall0
    stopped = {'busy': {n: (cpu1[n] - flight.cpu0[n]) / span for n in cpu1 if n in flight.cpu0},
               'machine': [(b - a) / span for a, b in zip(flight.machine0, machine_cpu())]}
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    # SIGINT to every child, also after a Ctrl-C to the whole group: a node that has it
    # already only sees its stop flag set again
    stopped['codes'] = graph.stop()
    stopped['realtime'] = realtime_applied(listener, graph.pids())
    stopped['duplicates'] = duplicate_sources(listener, graph.pids())
    if listener is not None:
        listener.close()
    return stopped


def run_causes(code: int, codes: dict[str, int], flight: Flight) -> tuple[int, list[str]]:
    """The run's exit code and why it is incomplete (nodes that ended early, a graph that
    did not start, a stop signal, a node that did not stop cleanly)."""
    causes = [f'{name} ended early (exit code {e["exit_code"]}, {e["at"]:g} s into the '
              'scenario)' for name, e in flight.ended_early.items()]
    if code == 1:
        causes.append('the graph did not start')
    elif code in (130, 143):
        causes.append('stopped by ' + ('Ctrl-C' if code == 130 else 'SIGTERM') +
                      ' before the scenario ended')
    if code != 1:                 # a graph that did not start has its refusals in its logs
        causes += unclean_stops(codes, flight.ended_early, flight.player)
    if (flight.ended_early or causes) and code == 0:
        code = 1
    return code, causes


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_run``: check the options, start the graph and fly the
    scenario, stop it, and write the outputs from the log."""
    parser = build_parser()
    args = parser.parse_args(argv)
    path = resolve_config(args.scenario)
    try:
        scenario = load_scenario(path, policy=args.policy, reference_filter=args.filter)
        # checked here, before any node starts; radio_bridge applies them (its parameters)
        with_overrides(scenario, delay=args.delay, jitter=args.jitter, loss=args.loss)
        parse_plant(args.plant)                         # sim_world applies it
    except ConfigError as exc:
        print(f'derg_run: {exc}', file=sys.stderr)
        return 2
    refused = refused_options(args, scenario)
    if refused:
        print(f'derg_run: {refused}', file=sys.stderr)
        return 2
    netns = agent_netns(args)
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
    code, flight = 0, Flight()
    try:
        listener = StatusListener(domain_id=domain, on_progress=lambda status: print(
            'derg_run: ' + status.detail, flush=True),        # the recorder's status lines
            discovery=env['ROS_AUTOMATIC_DISCOVERY_RANGE'])
        nodes = graph_nodes(scenario, path.resolve(), layout=args.layout,
                            record=mcap.resolve(), record_states=args.record_states,
                            live_port=args.live, jitter=args.jitter or 0.0, delay=args.delay,
                            loss=args.loss, tick_stats=logs.resolve(),
                            max_catch_up=args.max_catch_up, realtime=args.realtime,
                            hosts=len(netns), plant=args.plant,
                            crazyflies=(None if args.crazyflies is None
                                        else resolve_config(args.crazyflies).resolve()))
        fly(flight, graph, listener, nodes, netns, duration, logs)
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
        stopped = stop_graph(graph, listener, flight)
    codes = stopped['codes']
    print(f'derg_run: exit codes {codes}')
    code, causes = run_causes(code, codes, flight)
    if not mcap.exists():
        print(f'derg_run: no {mcap}: nothing to summarise', file=sys.stderr)
        (out / 'graph.json').write_text(json.dumps(
            {'layout': args.layout, 'domain_id': domain, 'exit_codes': codes,
             'incomplete': True, 'incomplete_causes': causes + ['no log'],
             'ended_early': flight.ended_early}, indent=2))
        return code or 1
    return write_run_outputs(out, mcap, logs, scenario, args, flight.playing, codes, causes,
                             flight.ended_early, domain, stopped['busy'], stopped['machine'],
                             code, stopped['realtime'], duplicates=stopped['duplicates'])


if __name__ == '__main__':
    sys.exit(main())
