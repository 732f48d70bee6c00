"""Benchmark: what sim_world's 500 Hz tick costs in-process, per piece.

Run: .venv/bin/python benchmarks/bench_sim_tick.py [--scenario fig13] [--ticks 3000]
     [--repeats 5] [--baseline DIR] [--cold-mb 64] [--domain-id N]

sim_world is built as the node builds it (real publishers on a domain of their own with no
subscriber) and ticked on a simulated clock. Each tick its p^v readers are handed what the
agents would send (each agent's p^v at its held reference, serialized, stamped with the
tick's time), in-process slots instead of DDS readers (the take is rclpy's, not
sim_world's). Prints, per tick, the whole tick, the p^v intake (``read_references``),
rclpy's ``publish`` of odometry, radio copies, motors and clearance, and the rest (the
physics, the encodes, the pacing). Medians over repeats, every repeat printed. With
``--baseline DIR`` (a git worktree of another commit) the same ticks run with that code in
a subprocess of the same run, repeat by repeat alternated, and the ratios are printed.
``--cold-mb``: read a buffer that large before each tick (untimed), so that every tick
starts with cold caches, as one process among many on a busy machine.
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
PARTS = ('tick', 'intake', 'publish', 'rest')


def run(scenario_path: Path, ticks: int, cold_mb: float) -> dict[str, float]:
    """One run of ``ticks`` sim_world ticks; microseconds per tick of each of :data:`PARTS`."""
    import numpy as np
    from rclpy.parameter import Parameter

    from derg_msgs_py.stream_codecs import reference_values
    from derg_ros.nodes import sim_world
    from derg_ros.nodes.streams import HandedStream

    clock = [100.0]
    sim_world.now_seconds = lambda _node: clock[0]
    sim = sim_world.SimWorld([Parameter('scenario', value=str(scenario_path))])
    sim.now_s = lambda: clock[0]
    sim.guard.stamp[:] = clock[0]
    sim.pv_in = [HandedStream() for _ in sim.ids]
    spent = dict.fromkeys(PARTS, 0.0)
    publishers = [*sim.odom_pub, *sim.radio_odom_pub, sim.motors_pub, sim.clearance_pub]
    for pub in publishers:
        if pub is not None:
            pub.publish = timed(pub.publish, spent, 'publish')
    sim.read_references = timed(sim.read_references, spent, 'intake')
    sim.compile_tick()
    scratch = np.ones(int(cold_mb * 2 ** 20 / 8)) if cold_mb > 0 else None
    codec = sim.pv_codec
    for k in range(ticks + 50):
        if k == 50:                              # the first ticks warm up, untimed
            spent.update(dict.fromkeys(PARTS, 0.0))
        clock[0] += sim.dt
        for j, stream in enumerate(sim.pv_in):
            stream.put(codec.encode(reference_values(sim.v[j]), clock[0]))
        if scratch is not None:
            scratch.sum()
        begin = time.perf_counter()
        sim.tick()
        spent['tick'] += time.perf_counter() - begin
    sim.destroy_node()
    out = {part: spent[part] * 1e6 / ticks for part in ('tick', 'intake', 'publish')}
    out['rest'] = out['tick'] - out['intake'] - out['publish']
    return out


def timed(fn, spent: dict[str, float], key: str):
    """``fn`` with its wall time added to ``spent[key]``."""
    def call(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[key] += time.perf_counter() - start
    return call


def child(args: argparse.Namespace) -> None:
    """One repeat in this process (this checkout's or --baseline's code)."""
    run_in_child(args.domain_id, lambda: run(Path(args.scenario_path), args.ticks, args.cold_mb))


def run_child(code_dir: Path, args: argparse.Namespace) -> dict:
    """:func:`child` in a fresh interpreter importing the package from ``code_dir``."""
    return child_result(__file__, code_dir, [
        '--scenario-path', str(args.scenario_path), '--ticks', str(args.ticks),
        '--domain-id', str(args.domain_id), '--cold-mb', str(args.cold_mb)], what='the run')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--ticks', type=int, default=3000, help='timed ticks a repeat')
    add_side_by_side_arguments(parser, default_domain=78)
    args = parse_side_by_side(parser, ROOT, child)
    if args is None:
        return
    trees = args.trees
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    print(f'bench_sim_tick: {args.scenario}, {args.ticks} ticks a repeat, {args.repeats} '
          'repeats; us per tick' + (f'; caches cold ({args.cold_mb:g} MB read before each '
                                    'tick)' if args.cold_mb else ''))
    for repeat in range(args.repeats):
        for name, tree in trees.items():
            row = run_child(tree, args)
            runs[name].append(row)
            print(f'  {name:8s} run {repeat}: ' + ', '.join(
                f'{part} {row[part]:.1f}' for part in PARTS))
    medians = {name: {part: statistics.median(r[part] for r in rows) for part in PARTS}
               for name, rows in runs.items()}
    for name, med in medians.items():
        print(f'{name}: median ' + ', '.join(f'{part} {med[part]:.1f} us' for part in PARTS)
              + ' a tick')
    if 'baseline' in medians:
        print('this / baseline: ' + ', '.join(
            f'{part} {medians["this"][part] / medians["baseline"][part]:.2f}'
            for part in PARTS))


if __name__ == '__main__':
    main()
