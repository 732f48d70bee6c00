"""``derg_run``: start a whole swarm graph for a scenario, record it, then summarise it.

``derg_run SCENARIO --out DIR [--layout single|process] [--policy P] [--delay S]
[--jitter S] [--loss P] [--duration S] [--domain-id N] [--no-plots]``

No launch package is needed. The script sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
and a fresh ``ROS_DOMAIN_ID``, then starts, as child processes in its own process group:
``derg_recorder`` (MCAP), ``sim_world``, ``radio_bridge`` (swarms), the agents (one
``derg_agent`` process each, or one ``derg_swarm`` process) and the goal player (``derg_goal
--play``) or the scripted wand (``wand_teleop``). Ctrl-C reaches every child (same process
group); each is then waited for, and killed by PID only if it does not exit. Afterwards it
writes ``DIR/run.mcap``, ``DIR/summary.json``, ``DIR/trajectory.csv``, the figures of
``derg_sim`` and ``DIR/graph.json`` (arrival rates at the recorder; each 500 Hz node's own
tick statistics and real-time factor, :mod:`derg_ros.pacing`), and ``DIR/logs/``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from derg_msgs_py.mcap_log import recover_log, write_bag_metadata
from derg_ros.config import ConfigError
from derg_ros.nodes.lifecycle import STACKS_SIGNAL
from derg_ros.nodes.parameters import resolve_config, tick_record_path
from derg_ros.nodes.status import StatusListener
from derg_ros.pacing import tick_statistics
from derg_ros.scenario import Scenario, load_scenario

LAYOUTS = ('single', 'process')
MAX_DOMAIN_ID = 232
"""Largest ROS_DOMAIN_ID whose DDS ports fit in 16 bits."""
STARTUP_TIMEOUT = 120.0
"""Seconds a node may take to log that it is ready (or the player that it is playing)."""
DISCOVERY = 1.0
"""Seconds given to the ready nodes to discover each other before the player starts."""
PLAYER_END_SLACK = 0.5
"""The player (wand_teleop) may exit 0 this long before the scenario's end [s]."""


def fresh_domain_id() -> int:
    """A domain id in [1, 100] not shared with concurrent runs (by PID and time)."""
    return random.Random(os.getpid() * 1_000_003 + time.time_ns()).randint(1, 100)


def node_command(module: str, *params: str, args: tuple[str, ...] = ()) -> list[str]:
    """``python -m derg_ros.nodes.<module> [args] --ros-args -p ...``."""
    cmd = [sys.executable, '-m', f'derg_ros.nodes.{module}', *args]
    if params:
        cmd.append('--ros-args')
        for p in params:
            cmd += ['-p', p]
    return cmd


def _ignore_sigint() -> None:
    """In a child, before it executes: SIGINT ignored (Python then installs no
    KeyboardInterrupt handler of its own)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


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


def tick_windows(logs: Path, playing: float | None) -> dict[str, dict]:
    """graph.json's tick figures of each 500 Hz node: ``ticks`` from the moment the
    scenario started playing (the window of the CPU shares; start-up and DDS discovery
    excluded) and ``ticks_whole_run`` from the node's first callback."""
    whole, window = {}, {}
    for f in sorted(logs.glob('*.ticks.json')):
        name = f.name.removesuffix('.ticks.json')
        whole[name] = json.loads(f.read_text())
        window[name] = dict(whole[name], window='whole run')
        record = tick_record_path(f)
        if playing is not None and record.exists():
            with np.load(record) as data:
                rec = {k: data[k] for k in ('times', 'due', 'skipped', 'busy')}
                window[name] = {'node': name, 'window': 'from scenario start',
                                'since': playing,
                                **tick_statistics(rec, float(data['dt']), playing)}
    return {'ticks': window, 'ticks_whole_run': whole}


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


def machine_cpu() -> tuple[float, float]:
    """(busy, stolen) CPU seconds of the whole machine so far (Linux /proc/stat; zeros
    elsewhere). Steal is time the hypervisor gave this VM's vCPUs to someone else."""
    try:
        fields = [int(f) for f in Path('/proc/stat').read_text().split('\n', 1)[0].split()[1:]]
    except (OSError, ValueError):
        return 0.0, 0.0
    tick = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100
    busy = sum(fields[:3]) + sum(fields[5:7])          # user nice system irq softirq
    steal = fields[7] if len(fields) > 7 else 0
    return busy / tick, steal / tick


def arrival_stats(path: str) -> dict[str, dict[str, float]]:
    """Per topic, as the recorder received it: messages, rate [Hz] over its own span,
    and the p50 / p99 / max gap between arrivals [ms]."""
    import numpy as np

    from derg_msgs_py.mcap_log import read_log

    times: dict[str, list[int]] = {}
    for topic, _, log_time, _ in read_log(path):
        times.setdefault(topic, []).append(log_time)
    out = {}
    for topic, stamps in times.items():
        t = np.sort(np.array(stamps)) * 1e-9
        gaps = np.diff(t) * 1e3 if len(t) > 1 else np.zeros(1)
        span = t[-1] - t[0]
        out[topic] = {'messages': len(t), 'rate_hz': (len(t) - 1) / span if span > 0 else 0.0,
                      'gap_p50_ms': float(np.percentile(gaps, 50)),
                      'gap_p99_ms': float(np.percentile(gaps, 99)),
                      'gap_max_ms': float(gaps.max())}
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


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_run``."""
    parser = argparse.ArgumentParser(prog='derg_run', description=__doc__.splitlines()[0])
    parser.add_argument('scenario', help='scenario YAML (path or relative to config/)')
    parser.add_argument('--out', required=True)
    parser.add_argument('--layout', choices=LAYOUTS, default='single')
    parser.add_argument('--policy', choices=('distributed', 'decentralized'))
    parser.add_argument('--delay', type=float, default=None, help='radio delay [s]')
    parser.add_argument('--jitter', type=float, default=0.0, help='radio jitter [s]')
    parser.add_argument('--loss', type=float, default=None, help='radio packet loss')
    parser.add_argument('--duration', type=float, default=None,
                        help='scenario seconds to run (default: the scenario duration)')
    parser.add_argument('--domain-id', type=int, default=None)
    parser.add_argument('--max-catch-up', type=int, default=None,
                        help='missed 2 ms steps a late tick runs at most (agents, sim_world)')
    parser.add_argument('--realtime', type=int, default=0, metavar='PRIO',
                        help='run sim_world, radio_bridge and the agents under SCHED_RR at '
                             'this priority (1-99; needs CAP_SYS_NICE or ulimit -r; '
                             'default 0: off)')
    parser.add_argument('--live', type=int, nargs='?', const=8765, default=0, metavar='PORT',
                        help='serve the 3-D scene live to Foxglove (WebSocket on '
                             '127.0.0.1:PORT, default 8765) and RViz markers on /derg/markers '
                             '(default: off; scene.mcap is written either way)')
    parser.add_argument('--no-plots', action='store_true')
    args = parser.parse_args(argv)
    path = resolve_config(args.scenario)
    try:
        scenario = load_scenario(path, policy=args.policy)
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
    duration = args.duration or scenario.duration
    out = Path(args.out)
    logs = out / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    domain = args.domain_id if args.domain_id is not None else fresh_domain_id()
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1')
    take_stop_signals()
    graph = Graph(logs, env)
    listener = None             # derg_run's ear on /derg/status, on the run's domain
    scen = f'scenario:={path.resolve()}'
    mcap = out / 'run.mcap'

    def ticks(name: str) -> list[str]:
        """The pacing parameters of a 500 Hz node."""
        params = [f"tick_stats:={(logs / f'{name}.ticks.json').resolve()}"]
        if args.max_catch_up is not None:
            params.append(f'max_catch_up:={args.max_catch_up}')
        if args.realtime:
            params.append(f'realtime_priority:={args.realtime}')
        return params

    print(f'derg_run: {scenario.name}, {scenario.n_agents} agents, layout {args.layout}, '
          f'ROS_DOMAIN_ID={domain}, {duration:g} s')
    code = 0
    ended_early: dict[str, dict] = {}
    playing: float | None = None
    cpu0: dict[str, float] = {}
    wall0, machine0 = time.monotonic(), machine_cpu()
    try:
        listener = StatusListener(domain_id=domain, on_progress=lambda status: print(
            'derg_run: ' + status.detail, flush=True))       # the recorder's status lines
        recorder = [scen, f'output:={mcap.resolve()}']
        if args.live:
            recorder += ['live:=true', f'live_port:={args.live}']
        graph.start('recorder', node_command('recorder', *recorder))
        graph.start('sim_world', node_command('sim_world', scen, *ticks('sim_world')))
        if scenario.n_agents > 1:
            radio = [scen, f'policy:={scenario.radio.policy}', f'jitter:={args.jitter}']
            if args.delay is not None:
                radio.append(f'delay:={args.delay}')
            if args.loss is not None:
                radio.append(f'loss:={args.loss}')
            if args.realtime:           # a starved radio is a quiet one: every agent holds
                radio.append(f'realtime_priority:={args.realtime}')
            graph.start('radio_bridge', node_command('radio_bridge', *radio))
        policy = f'policy:={scenario.radio.policy}'
        if args.layout == 'single':
            graph.start('derg_swarm', node_command('derg_swarm', scen, policy,
                                                   *ticks('derg_swarm')))
        else:
            for a in scenario.agents:
                name = f'derg_agent_{a.id}'
                graph.start(name, node_command('derg_agent', scen, policy, f'id:={a.id}',
                                               *ticks(name)))
        listener.wait_for('ready', graph.pids(), STARTUP_TIMEOUT, graph.failed)
        time.sleep(DISCOVERY)
        if scenario.wand is not None:
            player = 'wand_teleop'
            graph.start(player, node_command(
                'wand_teleop', args=('--scenario', str(path.resolve()), '--duration',
                                     str(duration))))
        else:
            player = 'derg_goal'
            graph.start(player, node_command('derg_goal',
                                             args=('--play', str(path.resolve()))))
        playing = listener.wait_for('playing', {player: graph.pids()[player]},
                                    STARTUP_TIMEOUT, graph.failed)[player].t
        end = time.monotonic() + duration + 1.0
        cpu0, wall0, machine0 = graph.cpu_seconds(), time.monotonic(), machine_cpu()
        while time.monotonic() < end:
            time.sleep(0.2)
            for name, exit_code in graph.exited().items():
                at = time.monotonic() - wall0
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
    if ended_early and code == 0:
        code = 1
    if not mcap.exists():
        print(f'derg_run: no {mcap}: nothing to summarise', file=sys.stderr)
        (out / 'graph.json').write_text(json.dumps(
            {'layout': args.layout, 'domain_id': domain, 'exit_codes': codes,
             'incomplete': True, 'incomplete_causes': causes + ['no log'],
             'ended_early': ended_early}, indent=2))
        return code or 1
    return write_run_outputs(out, mcap, logs, scenario, args, playing, codes, causes,
                             ended_early, domain, busy, machine, code, realtime)


def write_run_outputs(out: Path, mcap: Path, logs: Path, scenario: Scenario,
                      args: argparse.Namespace, playing: float | None, codes: dict[str, int],
                      causes: list[str], ended_early: dict[str, dict], domain: int,
                      busy: dict[str, float], machine: list[float], code: int,
                      realtime: dict[str, bool]) -> int:
    """graph.json and the derg_sim outputs of a recorded run, whatever happened to it: a
    run cut short (a node that ended early, a graph that did not start, a log that cannot
    be summarised) still gets both files, marked ``incomplete`` with its causes, and the
    exit code 1."""
    from derg_msgs_py.log_summary import neighbour_data_age, result_from_log
    from derg_ros.cli import write_outputs

    incomplete = {'incomplete': bool(causes), 'incomplete_causes': causes,
                  'ended_early': ended_early}
    graph_info = {'layout': args.layout, 'domain_id': domain, 'exit_codes': codes,
                  'realtime_priority': args.realtime, 'realtime': realtime,
                  'cpu_share': busy, 'cpu_total': sum(busy.values()),
                  'machine_busy': machine[0], 'machine_steal': machine[1], **incomplete}
    try:        # the run folder is a rosbag2 bag, also when the recorder was killed
        recovered = recover_log(mcap)          # a cut log gets its end again (.cut kept)
        if recovered:
            causes.append(f'the recorder did not finish {mcap.name}: {recovered} messages '
                          f'recovered into a complete log, the cut one kept as '
                          f'{mcap.name}.cut')
        write_bag_metadata(mcap)
    except Exception as exc:                   # noqa: BLE001 - reported, never a traceback
        causes.append(f'no rosbag2 metadata.yaml: {exc}')
    try:
        result, counts, report = result_from_log(str(mcap), scenario, t0=playing)
    except Exception as exc:                   # noqa: BLE001 - reported, never a traceback
        causes.append(f'the log could not be summarised: {exc}')
        incomplete['incomplete'] = graph_info['incomplete'] = True
        (out / 'graph.json').write_text(json.dumps(graph_info, indent=2))
        (out / 'summary.json').write_text(json.dumps(
            {'scenario': scenario.name, 'source': 'ros_graph', 'layout': args.layout,
             **incomplete}, indent=2))
        print(f'derg_run: {causes[-1]}; wrote {out}/summary.json (incomplete)',
              file=sys.stderr)
        return 1
    graph_info.update({'messages': counts, 'arrival': arrival_stats(str(mcap)),
                       'neighbour_age': neighbour_data_age(str(mcap),
                                                           [a.id for a in scenario.agents]),
                       'skipped_messages': report['skipped'],
                       **tick_windows(logs, playing)})
    (out / 'graph.json').write_text(json.dumps(graph_info, indent=2))
    summary = write_outputs(result, scenario, out, plots=not args.no_plots,
                            extra={'source': 'ros_graph', 'layout': args.layout, **incomplete,
                                   'skipped_messages': report['skipped'],
                                   'skipped_total': report['skipped_total'],
                                   'holds_over_1s': report['holds_over_1s']})
    print(f"swarm: min pair distance {summary['min_pair_distance']}, collisions "
          f"{summary['collisions']}, deadlocks {summary['deadlocks']}")
    for agent in summary['agents']:
        print(f"agent {agent['id']}: final error {agent['final_error']:.3f} m, peak speed "
              f"{agent['peak_speed']:.2f} m/s, U in [{agent['u_min']:.2f}, "
              f"{agent['u_max']:.2f}] V")
    if report['skipped_total']:
        print(f"derg_run: {report['skipped_total']} malformed or implausible messages in the "
              f"log were skipped: {report['skipped']}", file=sys.stderr)
    for hold in report['holds_over_1s']:
        print(f"derg_run: agent {hold['agent']} held p^v for {hold['duration']:.1f} s from "
              f"t = {hold['start']:.1f} s ({hold['reason']})", file=sys.stderr)
    for cause in causes:
        print(f'derg_run: ERROR: {cause}', file=sys.stderr)
    print(f"wrote {out}/summary.json{' (incomplete)' if causes else ''}, run.mcap and figures")
    return code or (1 if causes else 0)


if __name__ == '__main__':
    sys.exit(main())
