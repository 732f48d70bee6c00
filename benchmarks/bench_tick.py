"""Benchmark: what an agent's 500 Hz tick costs in Python around the compiled step.

Run: .venv/bin/python benchmarks/bench_tick.py [--scenario fig13] [--seconds 8]
     [--repeats 5] [--baseline DIR] [--cold-mb 64] [--domain-id N]

The agents of a scenario (Fig. 13: nine) are built as the nodes build them (``AgentNode``,
rclpy, real publishers on a domain of their own with no subscriber) and flown in-process on
a simulated clock by the core's PSC and RK4 at 500 Hz (Fig. 13's first goals come at 3 s).
Each tick they get what the graph hands them: their odometry, serialized as sim_world
sends it, neighbour rows at the radio's 100 Hz, serialized as radio_bridge sends them, and
the scenario's goals at their times. The odometry and neighbour readers are replaced by
in-process slots (the DDS take is rclpy's, not the agent's), the clock by the simulated
one, and nothing else.

Two layouts: ``swarm``, every agent in one :func:`tick_agents` call (derg_swarm), and
``agent``, one call an agent (derg_agent, each with its own pacing and tables). For each it
prints, per agent and tick, the whole tick, the compiled governor step inside it
(``GovernorKernel.step``, or the one call of the neighbour rules and the step,
``agent.neighbour_and_governor_rows``, or derg_agent's whole tick in one compiled call,
``fused_kernels.fused_agent_tick``, where the code has them), rclpy's ``publish`` of
p^v and diagnostics, and the rest: the Python glue that the target (20 us an agent) is
about. Medians over repeats of whole flights, every repeat printed. With ``--baseline
DIR`` (a git worktree of another commit) the same flights run with that code in a
subprocess of the same run, repeat by repeat alternated, and the ratios are printed.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from side_by_side import (  # benchmarks/ is on the path
    add_side_by_side_arguments,
    child_result,
    parse_side_by_side,
    run_in_child,
)

ROOT = Path(__file__).resolve().parent.parent
LAYOUTS = ('swarm', 'agent')
PARTS = ('tick', 'kernel', 'publish', 'glue')


class Timed:
    """Wraps a callable and adds its wall time to ``spent[key]`` while ``on[0]``."""

    def __init__(self, fn, spent: dict[str, float], key: str, on: list[bool]) -> None:
        self.fn, self.spent, self.key, self.on = fn, spent, key, on

    def __call__(self, *args, **kwargs):
        if not self.on[0]:
            return self.fn(*args, **kwargs)
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.spent[self.key] += time.perf_counter() - start


def fly(scenario_path: Path, seconds: float, layout: str, cold_mb: float = 0.0
        ) -> dict[str, float]:
    """One in-process flight; microseconds per agent and tick of each of :data:`PARTS`.
    ``cold_mb`` > 0: before each tick, untimed, read a buffer of that many MB, so that
    each tick starts with cold caches, as one among many processes on a busy machine."""
    import numpy as np
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from derg_msgs_py import agent_namespace
    from derg_msgs_py.codecs import neighbours_message, pose_from_reference
    from derg_msgs_py.stream_codecs import odometry_values
    from derg_ros.config.scenario import load_scenario
    from derg_ros.core import governor
    from derg_ros.core.control import Controller, pre_stabilizing_control
    from derg_ros.core.model import hover_state, rk4_step
    from derg_ros.nodes.derg_agent import AgentNode
    try:                              # where the tick lives (older code: derg_agent)
        from derg_ros.nodes.agent_tick import compile_tick, tick_agents
    except ImportError:
        from derg_ros.nodes.derg_agent import compile_tick, tick_agents
    from derg_ros.nodes.streams import HandedStream
    from derg_ros.runtime.agent_step import PaddedTables
    from derg_ros.runtime.pacing import FixedRateClock

    scenario = load_scenario(scenario_path)
    clock = [100.0]
    spent = dict.fromkeys(PARTS, 0.0)
    on = [False]
    nodes = []
    for spec in scenario.agents:
        node = AgentNode(namespace=agent_namespace(spec.id), parameter_overrides=[
            Parameter('id', value=spec.id), Parameter('scenario', value=str(scenario_path))])
        node.now_s = lambda: clock[0]
        node.odom, node.neighbours_in = HandedStream(), HandedStream()
        node.pv_pub.publish = Timed(node.pv_pub.publish, spent, 'publish', on)
        node.diag_pub.publish = Timed(node.diag_pub.publish, spent, 'publish', on)
        node.radio_pv_pub.publish = Timed(node.radio_pv_pub.publish, spent, 'publish', on)
        nodes.append(node)
    compile_tick(nodes)
    step = governor.GovernorKernel.step
    timed = Timed(step, spent, 'kernel', on)
    governor.GovernorKernel.step = lambda self, steps=1: timed(self, steps)   # a method again
    try:                              # where the batched step lives (older code: agent)
        from derg_ros.runtime import agent_step as agent_module
    except ImportError:
        from derg_ros.runtime import agent as agent_module
    fused = getattr(agent_module, 'neighbour_and_governor_rows', None)
    if fused is not None:       # the neighbour rules and the step in one compiled call
        agent_module.neighbour_and_governor_rows = Timed(fused, spent, 'kernel', on)
    try:                        # the whole tick in one compiled call, where the code has it
        from derg_ros.nodes import fused_tick
    except ImportError:
        fused_tick = None
    whole = {name: getattr(fused_tick, name) for name in ('fused_agent_tick',
                                                          'fused_agents_tick')
             if hasattr(fused_tick, name)}
    for name, fn in whole.items():
        setattr(fused_tick, name, Timed(fn, spent, 'kernel', on))
    dt = scenario.erg.dt
    groups = [nodes] if layout == 'swarm' else [[n] for n in nodes]
    pacing = [FixedRateClock(dt, 5) for _ in groups]
    padding = [PaddedTables() for _ in groups]
    fusing = fused_tick is not None and 'fused' in tick_agents.__code__.co_varnames
    group_fused = [None] * len(groups)
    if fusing:                  # as derg_swarm and derg_agent fuse their groups' ticks
        group_fused = [fused_tick.FusedTick([n.runtime for n in group],
                                            odom_codecs=[n.odom_codec for n in group],
                                            pv_codec=group[0].pv_codec, padding=pad)
                       for group, pad in zip(groups, padding)]
    controller = Controller(scenario.vehicle, scenario.gains)
    v = scenario.initial_references()
    x = hover_state(v[:, :3], v[:, 3])
    ids = [a.id for a in scenario.agents]
    goals = sorted(((g.t, k, np.array([*g.position, g.yaw]))
                    for k, a in enumerate(scenario.agents) for g in a.goals),
                   key=lambda e: e[0])
    radio_every = max(1, round(1.0 / (scenario.radio.rate * dt)))
    ticks = int(round(seconds / dt))
    start = clock[0]
    scratch = np.ones(int(cold_mb * 2 ** 20 / 8)) if cold_mb > 0 else None
    for tick in range(ticks):
        clock[0] += dt
        t = clock[0]
        values = odometry_values(x)
        for k, node in enumerate(nodes):
            node.odom.put(node.odom_codec.encode(values[k], t))
        if tick % radio_every == 0 and len(nodes) > 1:
            for k, node in enumerate(nodes):
                others = [j for j in range(len(nodes)) if j != k]
                node.neighbours_in.put(serialize_message(neighbours_message(
                    np.array([ids[j] for j in others], float), np.full(len(others), t),
                    v[others, :3])))
        while goals and goals[0][0] <= t - start:
            _, k, r = goals.pop(0)
            nodes[k].on_goal(pose_from_reference(r, t))
        for group, pace, pad, fuse in zip(groups, pacing, padding, group_fused):
            if scratch is not None:                # each process's tick starts cold
                scratch.sum()
            on[0] = True
            begin = time.perf_counter()
            if fusing:
                tick_agents(group, pace, t, padding=pad, fused=fuse)
            else:
                tick_agents(group, pace, t, padding=pad)
            spent['tick'] += time.perf_counter() - begin
            on[0] = False
        for k, node in enumerate(nodes):            # sim_world's zero-order hold of p^v
            if node.runtime.v is not None:
                v[k] = node.runtime.v
        u = pre_stabilizing_control(x, v, controller).voltages
        x = rk4_step(x, u, dt, scenario.vehicle, controller.mixer)
    governor.GovernorKernel.step = step
    if fused is not None:
        agent_module.neighbour_and_governor_rows = fused
    for name, fn in whole.items():
        setattr(fused_tick, name, fn)
    for node in nodes:
        node.destroy_node()
    per = 1e6 / (ticks * len(nodes))
    out = {part: spent[part] * per for part in ('tick', 'kernel', 'publish')}
    out['glue'] = out['tick'] - out['kernel'] - out['publish']
    out['moved'] = float(np.max(np.linalg.norm(x[:, :3] - np.array(
        [a.start for a in scenario.agents]), axis=-1)))
    return out


def child(args: argparse.Namespace) -> None:
    """One repeat of each layout in this process (this checkout's or --baseline's code)."""
    path = Path(args.scenario_path)
    run_in_child(args.domain_id, lambda: {
        layout: fly(path, args.seconds, layout, args.cold_mb) for layout in LAYOUTS})


def run_child(code_dir: Path, args: argparse.Namespace) -> dict:
    """:func:`child` in a fresh interpreter importing the package from ``code_dir``."""
    return child_result(__file__, code_dir, [
        '--scenario-path', str(args.scenario_path), '--seconds', str(args.seconds),
        '--domain-id', str(args.domain_id), '--cold-mb', str(args.cold_mb)], what='the flight')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=8.0, help='flight seconds a repeat')
    add_side_by_side_arguments(parser, default_domain=77)
    args = parse_side_by_side(parser, ROOT, child)
    if args is None:
        return
    trees = args.trees
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    print(f'bench_tick: {args.scenario}, {args.seconds:g} s of flight a repeat, '
          f'{args.repeats} repeats; us per agent and tick'
          + (f'; caches cold ({args.cold_mb:g} MB read before each tick)' if args.cold_mb
             else ''))
    for repeat in range(args.repeats):
        for name, tree in trees.items():
            rows = run_child(tree, args)
            runs[name].append(rows)
            for layout in LAYOUTS:
                row = rows[layout]
                print(f'  {name:8s} run {repeat} {layout:5s}: ' + ', '.join(
                    f'{part} {row[part]:.1f}' for part in PARTS)
                    + f' (flown up to {row["moved"]:.2f} m)')
    for layout in LAYOUTS:
        medians = {name: {part: statistics.median(r[layout][part] for r in rows)
                          for part in PARTS} for name, rows in runs.items()}
        for name, med in medians.items():
            print(f'{layout} {name}: median ' + ', '.join(
                f'{part} {med[part]:.1f} us' for part in PARTS)
                + f' an agent a tick; glue without publish {med["glue"]:.1f} us '
                f'(target 20), with it {med["glue"] + med["publish"]:.1f} us')
        if 'baseline' in medians:
            print(f'{layout} this / baseline: ' + ', '.join(
                f'{part} {medians["this"][part] / medians["baseline"][part]:.2f}'
                for part in PARTS))


if __name__ == '__main__':
    main()
