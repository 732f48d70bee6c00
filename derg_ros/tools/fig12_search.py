"""Fig. 12: search for a five-agent line formation in which sharing p^v beats sharing p.

Section 8.4.2 reports that sharing the applied references p^v (distributed policy)
instead of the positions p (decentralized policy, Remark 1) halves the worst settling time
of five agents going to a line formation and back. The paper prints no coordinates;
``config/scenarios/fig12.yaml`` holds ours, whose ratio is about 1.3.

``python -m derg_ros.tools.fig12_search --trials 40 --out DIR [--seed 0]`` draws layouts within
the paper's walls (Fig. 12's four walls, its ERG parameters), each a line of five goals
and five starts off the line, simulates each under both policies, and writes
``DIR/trials.jsonl`` (one row per layout: starts, goals, both worst settling times and
their ratio, or why it was refused), ``DIR/search.json`` (the best ratio and the command)
and ``DIR/best.yaml``, a scenario of the best layout.

The family of layouts (our reading of "a line formation"):

- the goals: a line parallel to the x walls at height y_line (0.5 m or more from the y
  walls), five points 2.15-2.2 m apart (fig12.yaml's reason: a denser line is not
  admissible when sharing p), centred on x = 0, so the line's ends are 0.4-0.5 m from the
  x walls;
- the starts: five points drawn in the room, at least the decentralized start spacing
  2 R_a + 3 S_a (+ 5 cm) apart, at least 0.5 m from every wall and 0.3 m off the line;
  the scenario's own checks refuse the rest;
- the assignment of starts to goals: by x order (no crossing) or a random permutation.

A layout in which either policy leaves an agent short of its goal (a deadlock or a
non-settling agent) has no finite ratio and is kept with ``ratio: null``.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from derg_ros.config.files import config_dir, load_yaml
from derg_ros.config.scenario import parse_scenario, start_spacing
from derg_ros.core.checks import ConfigError
from derg_ros.sim.metrics import summarize
from derg_ros.sim.simulator import simulate

BASE = 'scenarios/fig12.yaml'
"""Fig. 12's scenario (walls, ERG parameters, goal times), relative to the config dir."""
AGENTS = 5
ROOM_X, ROOM_Y = (-4.8, 4.8), (-2.0, 1.5)
"""The paper's walls [m] (Fig. 12: x in [-4.8, 4.8], y in [-2.0, 1.5])."""
WALL_CLEARANCE = 0.5
"""Starts and goals at least this far from every wall [m], as in fig12.yaml."""


def layout_scenario(base: dict, starts: np.ndarray, goals: np.ndarray) -> dict:
    """Fig. 12's scenario mapping with these starts and line goals (5, 3) [m]: each agent
    goes to its goal at t = 1 s and back to its start at 26 s, as in fig12.yaml."""
    data = copy.deepcopy(base)
    data['name'] = 'fig12_layout'
    data['agents'] = [{'id': k + 1, 'start': [float(v) for v in starts[k]],
                       'goals': [{'t': 1.0, 'position': [float(v) for v in goals[k]]},
                                 {'t': 26.0, 'position': [float(v) for v in starts[k]]}]}
                      for k in range(len(starts))]
    return data


def draw_layout(rng: np.random.Generator, *, clearance: float, spacing: float
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """One layout of the family (module docstring): (starts, goals) (5, 3) [m], or None
    when the starts could not be spaced in 2,000 draws."""
    y_line = rng.uniform(ROOM_Y[0] + clearance, ROOM_Y[1] - clearance)
    gap = rng.uniform(2.15, 2.2)
    goals = np.array([[gap * (k - (AGENTS - 1) / 2), y_line, 1.0] for k in range(AGENTS)])
    starts: list[np.ndarray] = []
    for _ in range(2000):
        p = np.array([rng.uniform(ROOM_X[0] + clearance, ROOM_X[1] - clearance),
                      rng.uniform(ROOM_Y[0] + clearance, ROOM_Y[1] - clearance), 1.0])
        if all(np.linalg.norm((p - q)[:2]) >= spacing for q in starts) and \
                abs(p[1] - y_line) > 0.3:
            starts.append(p)
            if len(starts) == AGENTS:
                break
    if len(starts) < AGENTS:
        return None
    starts_arr = np.array(starts)
    if rng.random() < 0.5:                                    # no crossing: by x order
        starts_arr = starts_arr[np.argsort(starts_arr[:, 0])]
    else:
        starts_arr = starts_arr[rng.permutation(AGENTS)]
    return starts_arr, goals


def worst_settling(data: dict, policy: str) -> tuple[float | None, dict]:
    """The worst settling time [s] of a scenario mapping under one policy (None when an
    agent deadlocks or never settles), and its summary."""
    scenario = parse_scenario(data, config_dir() / 'scenarios', policy=policy)
    summary = summarize(simulate(scenario), scenario)
    worst = summary['max_settling_time']
    settled = summary['deadlocks'] == 0 and not summary.get('moving_short_of_goal') and all(
        a['final_error'] < 0.05 for a in summary['agents'])
    return (worst if settled and np.isfinite(worst) else None), summary


def evaluate(base: dict, starts: np.ndarray, goals: np.ndarray) -> dict:
    """Both policies on one layout: the row of ``trials.jsonl``."""
    data = layout_scenario(base, starts, goals)
    row = {'starts': starts.round(4).tolist(), 'goals': goals.round(4).tolist()}
    try:
        t_p, s_p = worst_settling(data, 'decentralized')
        t_v, s_v = worst_settling(data, 'distributed')
    except ConfigError as exc:
        return {**row, 'refused': str(exc), 'ratio': None}
    row.update({'settling_sharing_p': t_p, 'settling_sharing_pv': t_v,
                'collisions': s_p['collisions'] + s_v['collisions'],
                'ratio': (t_p / t_v) if t_p is not None and t_v else None})
    return row


def search(out: Path, *, trials: int, seed: int) -> dict:
    """Run ``trials`` layouts (module docstring); returns ``search.json``'s content."""
    out.mkdir(parents=True, exist_ok=True)
    base = load_yaml(config_dir() / BASE)
    ref = load_scenario_data_ratio(base)
    # the decentralized start spacing 2 R_a + 3 S_a (the stricter policy), with 5 cm to spare
    spacing = start_spacing(parse_scenario(base, config_dir() / 'scenarios',
                                           policy='decentralized'))[0] + 0.05
    rng = np.random.default_rng(seed)
    best: dict | None = None
    start = time.perf_counter()
    with (out / 'trials.jsonl').open('w') as fh:
        for k in range(trials):
            drawn = draw_layout(rng, clearance=WALL_CLEARANCE, spacing=spacing)
            row = ({'trial': k, 'refused': 'starts could not be spaced', 'ratio': None}
                   if drawn is None else {'trial': k, **evaluate(base, *drawn)})
            fh.write(json.dumps(row) + '\n')
            fh.flush()
            if row['ratio'] is not None and row['collisions'] == 0 and (
                    best is None or row['ratio'] > best['ratio']):
                best = row
                (out / 'best.yaml').write_text(yaml.safe_dump(layout_scenario(
                    base, np.array(row['starts']), np.array(row['goals'])), sort_keys=False))
            print(f"trial {k}: ratio {row['ratio']}, best "
                  f"{None if best is None else round(best['ratio'], 3)}", flush=True)
    result = {'trials': trials, 'seed': seed, 'fig12_yaml_ratio': ref,
              'best': best, 'target': 1.8, 'paper': 2.0,
              'wall_time_s': time.perf_counter() - start,
              'command': ['python', '-m', 'derg_ros.tools.fig12_search', *sys.argv[1:]]}
    (out / 'search.json').write_text(json.dumps(result, indent=2))
    return result


def load_scenario_data_ratio(base: dict) -> float | None:
    """fig12.yaml's own ratio (worst settling time sharing p over sharing p^v)."""
    t_p, _ = worst_settling(base, 'decentralized')
    t_v, _ = worst_settling(base, 'distributed')
    return t_p / t_v if t_p is not None and t_v else None


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m derg_ros.tools.fig12_search``: every option with its default
    and help (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='python -m derg_ros.tools.fig12_search',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('--trials', type=int, default=40)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--out', required=True)
    parser.epilog = (
        "Fig. 12: draws five-agent line formations within the paper's walls, flies each "
        'sharing p and sharing p^v, and writes `trials.jsonl`, `search.json` (the best '
        'worst-settling-time ratio) and `best.yaml` (`results/fig12_search`).')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``python -m derg_ros.tools.fig12_search``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error('--trials must be >= 1')
    result = search(Path(args.out), trials=args.trials, seed=args.seed)
    best = result['best']
    print(f"fig12.yaml: ratio {result['fig12_yaml_ratio']}; best of {args.trials}: "
          f"{None if best is None else round(best['ratio'], 3)} (target 1.8); "
          f"{args.out}/search.json")
    return 0


if __name__ == '__main__':
    sys.exit(main())
