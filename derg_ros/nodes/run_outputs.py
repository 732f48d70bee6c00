"""What ``derg_run`` writes after a run: ``graph.json`` (the graph's own figures) and the
``derg_sim`` outputs summarised from the recorded log (:mod:`derg_ros.nodes.derg_run`).

graph.json holds the exit codes, the CPU shares, the arrival rates at the recorder, the
neighbour data's age and each 500 Hz node's tick statistics (:mod:`derg_ros.runtime.pacing`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from derg_msgs_py.mcap_read import recover_log, write_bag_metadata
from derg_ros.config.scenario import Scenario
from derg_ros.nodes.parameters import tick_record_path
from derg_ros.runtime.pacing import TICK_GAP_LIMIT, tick_gaps, tick_statistics


def tick_windows(logs: Path, playing: float | None, duration: float = np.inf
                 ) -> dict[str, dict]:
    """graph.json's tick figures of each 500 Hz node: ``ticks`` from the moment the
    scenario started playing (the window of the CPU shares; start-up and DDS discovery
    excluded) and ``ticks_whole_run`` from the node's first callback; and ``tick_gaps``,
    per node, the stretches of the scenario ([playing, playing + ``duration``] [s])
    longer than :data:`~derg_ros.runtime.pacing.TICK_GAP_LIMIT` without a tick
    (:func:`~derg_ros.runtime.pacing.tick_gaps`)."""
    whole, window, gaps = {}, {}, {}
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
                found = tick_gaps(rec['times'], since=playing, until=playing + duration)
                if found:
                    gaps[name] = found
    return {'ticks': window, 'ticks_whole_run': whole, 'tick_gaps': gaps}


def tick_gap_causes(gaps: dict[str, list[dict]]) -> list[str]:
    """One error cause per stretch of :func:`tick_windows`' ``tick_gaps``."""
    return [f'{name} did not tick for {g["duration"]:.1f} s from t = {g["start"]:.1f} s'
            f'{" to the end" if g["until_end"] else ""} (limit {TICK_GAP_LIMIT:g} s)'
            for name, found in gaps.items() for g in found]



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



def rosbag_causes(mcap: Path) -> list[str]:
    """Make the run folder a rosbag2 bag (metadata.yaml beside the log), also when the
    recorder was killed: a cut log gets its end again (the cut one kept as ``.cut``).
    Returns what went wrong, for the run's incomplete causes."""
    causes = []
    try:
        recovered = recover_log(mcap)
        if recovered:
            causes.append(f'the recorder did not finish {mcap.name}: {recovered} messages '
                          f'recovered into a complete log, the cut one kept as '
                          f'{mcap.name}.cut')
        write_bag_metadata(mcap)
    except Exception as exc:                   # noqa: BLE001 - reported, never a traceback
        causes.append(f'no rosbag2 metadata.yaml: {exc}')
    return causes


def print_run_report(summary: dict, report: dict, causes: list[str],
                     duplicates: dict[str, str]) -> None:
    """What derg_run prints when a run is summarised: the swarm's and the flight's
    minima, each agent's end, and on stderr the doubled sources, skipped messages, long
    holds and every cause that makes the run incomplete."""
    print(f"swarm: min pair distance {summary['min_pair_distance']}, collisions "
          f"{summary['collisions']}, deadlocks {summary['deadlocks']}")
    for name, detail in duplicates.items():
        print(f'derg_run: {name} found several sources for one agent id: {detail}',
              file=sys.stderr)
    flight = report['flight']
    if flight['windows']:
        print(f"flight (sim_world, every step): min pair distance "
              f"{flight['min_pair_distance']}, min obstacle clearance "
              f"{flight['min_obstacle_clearance']}, min wall clearance "
              f"{flight['min_wall_clearance']}, collision {flight['collision']}, wall "
              f"violation {flight['wall_violation']}")
    else:
        print('derg_run: sim_world published no /sim_world/clearance: the flight minima are '
              'unknown', file=sys.stderr)
    for agent in summary['agents']:
        print(f"agent {agent['id']}: final error {agent['final_error']:.3f} m, peak speed "
              f"{agent['peak_speed']:.2f} m/s, U in [{agent['u_min']:.2f}, "
              f"{agent['u_max']:.2f}] V")
    if report['skipped_total']:
        print(f"derg_run: {report['skipped_total']} malformed or implausible messages in the "
              f"log were skipped: {report['skipped']}", file=sys.stderr)
    for hold in report['holds_over_1s']:
        silent = hold.get('silent_neighbours')
        print(f"derg_run: agent {hold['agent']} held p^v for {hold['duration']:.1f} s from "
              f"t = {hold['start']:.1f} s ({hold['reason']}"
              f"{f'; waiting for silent neighbours {silent}' if silent else ''})",
              file=sys.stderr)
    for cause in causes:
        print(f'derg_run: ERROR: {cause}', file=sys.stderr)


def write_run_outputs(out: Path, mcap: Path, logs: Path, scenario: Scenario,
                      args: argparse.Namespace, playing: float | None, codes: dict[str, int],
                      causes: list[str], ended_early: dict[str, dict], domain: int,
                      busy: dict[str, float], machine: list[float], code: int,
                      realtime: dict[str, bool], *,
                      duplicates: dict[str, str] | None = None) -> int:
    """graph.json and the derg_sim outputs of a recorded run, whatever happened to it: a
    run cut short (a node that ended early, a graph that did not start, a log that cannot
    be summarised) still gets both files, marked ``incomplete`` with its causes, and the
    exit code 1. ``duplicates``: the nodes that found several sources for one agent id
    (:func:`~derg_ros.nodes.graph_processes.duplicate_sources`), listed in both files."""
    from derg_ros.sim.outputs import write_outputs
    from derg_ros.tools.log_figures import verdicts_from_flight
    from derg_ros.tools.log_summary import result_from_log

    incomplete = {'incomplete': bool(causes), 'incomplete_causes': causes,
                  'ended_early': ended_early, 'duplicate_sources': duplicates or {}}
    graph_info = {'layout': args.layout, 'agent_netns': getattr(args, 'agent_netns', None),
                  'domain_id': domain, 'exit_codes': codes,
                  'realtime_priority': args.realtime, 'realtime': realtime,
                  'cpu_share': busy, 'cpu_total': sum(busy.values()),
                  'machine_busy': machine[0], 'machine_steal': machine[1], **incomplete}
    causes.extend(rosbag_causes(mcap))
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
    graph_info.update({'messages': counts, 'arrival': report['arrival'],
                       'neighbour_age': report['neighbour_age'],
                       'summary_period_s': report['period'],
                       'skipped_messages': report['skipped'],
                       'stale_rows': report['stale_rows'],
                       'first_step_after_goal': report['first_step_after_goal'],
                       **tick_windows(logs, playing,
                                      getattr(args, 'duration', None) or scenario.duration)})
    frozen = tick_gap_causes(graph_info['tick_gaps'])
    if frozen:
        causes.extend(frozen)
        incomplete['incomplete'] = graph_info['incomplete'] = True
    (out / 'graph.json').write_text(json.dumps(graph_info, indent=2))
    summary = write_outputs(result, scenario, out, plots=not args.no_plots,
                            extra={'source': 'ros_graph', 'layout': args.layout, **incomplete,
                                   'skipped_messages': report['skipped'],
                                   'skipped_total': report['skipped_total'],
                                   'stale_rows': report['stale_rows'],
                                   'holds_over_1s': report['holds_over_1s'],
                                   'tick_gaps': graph_info['tick_gaps'],
                                   'flight': report['flight']})
    summary = verdicts_from_flight(summary, report['flight'])
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    print_run_report(summary, report, causes, duplicates or {})
    print(f"wrote {out}/summary.json{' (incomplete)' if causes else ''}, run.mcap and figures")
    return code or (1 if causes else 0)
