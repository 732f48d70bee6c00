"""Random adversarial scenarios against the governor's guarantees, and ``derg_fuzz``.

``derg_fuzz --runs 2000 --out DIR [--seed S] [--jobs 2] [--yaw-range RAD]``

Each run draws an admissible scenario: 1-8 agents (cylinders or spheres), a box of walls
(sometimes a tilted wall, a floor and a ceiling), up to 6 obstacles, starts that keep every
margin and the chosen policy's start spacing (:func:`~derg_ros.config.scenario.start_spacing`),
one of the three DSMs and either policy, radio delay up to 40 ms and loss up to 30%. Each
agent gets up to three goals, mostly adversarial: inside an obstacle, beyond a wall, onto
another agent's start (swaps), back to its own start, or 50 m away, with yaw steps up to
``--yaw-range``. The closed loop (:func:`~derg_ros.sim.simulator.simulate`) must keep, at every
step (:func:`judge`): every pair at least 2 R_a apart, every wall and obstacle
clearance >= 0, every commanded motor voltage within [U_min, U_max], and no agent unstable.
With ``--certificate proven`` (the DSMs on the proven 12-state set) the state must also stay
in the set of its reference: Delta^s >= -:data:`INVARIANCE_TOLERANCE` at every step.

For a run that violates one, ``DIR/reproducers/run{K}.yaml`` is written: the scenario,
shrunk greedily (goals, obstacles, then agents removed while the same kind of violation
remains), loadable by ``derg_sim``. ``DIR/runs.jsonl`` holds one line per run (resumable:
runs already there are skipped; ``DIR/params.json`` stamps the generator, the yaw range and
the gains, and a resume with others is refused), ``DIR/fuzz.json`` the totals.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from derg_ros.config.plant import PAPER_PLANT, PLANT_HELP, flown_plant
from derg_ros.core.checks import ConfigError
from derg_ros.core.params import CERTIFICATES, DSM_STRATEGIES
from derg_ros.radio.link import POLICIES
from derg_ros.tools.fuzz_scenarios import CRAZYFLIE, GENERATOR, KAPPA_S, random_scenario

RENAMED = {'min_dsm_s': 'min_delta_s'}
INVARIANCE_TOLERANCE = 1e-9
"""How far below 0 Delta^s may go on the proven set (rounding) before it is a violation."""
"""Run-row keys under their names before Delta's terms became ``dsm_*``: rows written then
(results/fuzz*/runs.jsonl) are still read."""


def judge(data: dict[str, Any], plant: str = PAPER_PLANT
          ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Simulate a scenario mapping once, its vehicles those of ``plant`` (``--plant``; the
    design unchanged). Returns its margins (smallest pair distance, wall and obstacle
    clearances, the voltage range, the worst Delta^s, unstable agents) and every guarantee
    it breaks, as {'kind', 'agent', 'value', 'bound'} (kind: pair, wall, obstacle, voltage
    (against the flown plant's limits), unstable, and on the proven set invariance)."""
    from derg_ros.config.scenario import parse_scenario
    from derg_ros.sim.metrics import summarize, voltage_limits
    from derg_ros.sim.simulator import simulate

    scenario = parse_scenario(copy.deepcopy(data), CRAZYFLIE.parent)
    result = simulate(scenario, plant=flown_plant(plant))
    summary = summarize(result, scenario)
    agents, vehicle = summary['agents'], scenario.vehicle
    u_low, u_high = voltage_limits(result, scenario)

    def smallest(key: str) -> float | None:
        values = [a[key] for a in agents if a[key] is not None]
        return min(values) if values else None

    margins = {'min_pair_distance': summary.get('min_pair_distance'),
               'min_wall_clearance': smallest('min_wall_clearance'),
               'min_obstacle_clearance': smallest('min_obstacle_clearance'),
               'u_min': smallest('u_min'), 'u_max': max(a['u_max'] for a in agents),
               'min_dsm_s': float(np.nanmin(result.delta['dsm_s'])),
               'unstable': sum(a['unstable'] for a in agents)}
    found = []
    if (scenario.erg.certificate == 'proven' and scenario.governor
            and margins['min_dsm_s'] < -INVARIANCE_TOLERANCE):
        worst = np.nanmin(result.delta['dsm_s'], axis=0)
        agent = int(np.argmin(worst)) if worst.ndim else 0
        found.append({'kind': 'invariance', 'agent': scenario.agents[agent].id,
                      'value': margins['min_dsm_s'], 'bound': -INVARIANCE_TOLERANCE})
    pair = margins['min_pair_distance']
    if pair is not None and pair < 2 * vehicle.radius - 1e-9:
        found.append({'kind': 'pair', 'agent': None, 'value': pair,
                      'bound': 2 * vehicle.radius})
    for a in agents:
        for key, kind in (('min_wall_clearance', 'wall'),
                          ('min_obstacle_clearance', 'obstacle')):
            if a[key] is not None and a[key] < 0.0:
                found.append({'kind': kind, 'agent': a['id'], 'value': a[key], 'bound': 0.0})
        if a['u_max'] > u_high + 1e-9:
            found.append({'kind': 'voltage', 'agent': a['id'], 'value': a['u_max'],
                          'bound': u_high})
        if a['u_min'] < u_low - 1e-9:
            found.append({'kind': 'voltage', 'agent': a['id'], 'value': a['u_min'],
                          'bound': u_low})
        if a['unstable']:
            found.append({'kind': 'unstable', 'agent': a['id'], 'value': 1.0, 'bound': 0.0})
    return margins, found


def shrink(data: dict[str, Any], kinds: set[str], budget: int = 24,
           plant: str = PAPER_PLANT) -> dict[str, Any]:
    """Greedily remove goals, obstacles and agents while a violation of one of ``kinds``
    remains on ``plant`` (at most ``budget`` simulations); the smallest scenario found."""
    best = copy.deepcopy(data)

    def still(candidate: dict[str, Any]) -> bool:
        try:
            return any(v['kind'] in kinds for v in judge(candidate, plant)[1])
        except ConfigError:
            return False

    def attempts(current: dict[str, Any]):
        for i, agent in enumerate(current['agents']):
            for j in range(len(agent['goals']) - 1, -1, -1):
                c = copy.deepcopy(current)
                del c['agents'][i]['goals'][j]
                if c['agents'][i]['goals']:
                    yield c
        for j in range(len(current['world'].get('obstacles', [])) - 1, -1, -1):
            c = copy.deepcopy(current)
            del c['world']['obstacles'][j]
            yield c
        for i in range(len(current['agents']) - 1, -1, -1):
            if len(current['agents']) > 1:
                c = copy.deepcopy(current)
                del c['agents'][i]
                yield c

    changed = True
    while changed and budget > 0:
        changed = False
        for candidate in attempts(best):
            if budget <= 0:
                break
            budget -= 1
            if still(candidate):
                best, changed = candidate, True
                break
    return best


def fuzz_run(seed: int, yaw_range: float, certificate: str = 'sampled',
             plant: str = PAPER_PLANT) -> dict[str, Any]:
    """One run: draw, simulate (on ``plant``), judge. Returns the JSONL row (the scenario
    included when it violates something)."""
    data = random_scenario(np.random.default_rng(seed), yaw_range=yaw_range,
                           certificate=certificate)
    row: dict[str, Any] = {'run': seed, 'agents': len(data['agents']),
                           'dsm': data['erg']['dsm'], 'policy': data['radio']['policy'],
                           'shape': data['agent_shape']}
    try:
        margins, found = judge(data, plant)
        row.update(margins, violations=found)
    except ConfigError as exc:           # the draw was not admissible: counted, skipped
        row.update(refused=str(exc), violations=[])
    if row['violations']:
        row['scenario'] = data
    return row


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``derg_fuzz``: every option with its default and help
    (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='derg_fuzz', description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, required=True,
                        help='random scenarios to draw and judge (seeds --seed onwards)')
    parser.add_argument('--out', required=True,
                        help='folder of runs.jsonl (resumable), fuzz.json and the reproducers')
    parser.add_argument('--seed', type=int, default=0, help='first run seed')
    parser.add_argument('--jobs', type=int, default=1, help='worker processes')
    parser.add_argument('--yaw-range', type=float, default=np.pi,
                        help='largest yaw step between two goals [rad]')
    parser.add_argument('--certificate', choices=CERTIFICATES, default='sampled',
                        help='the DSMs on the sampled set or on the proven 12-state set, '
                             'whose invariance is then judged too')
    parser.add_argument('--plant', default=PAPER_PLANT, metavar='PLANT',
                        help=f'the vehicles flown, the design unchanged: {PLANT_HELP}')
    parser.add_argument('--no-shrink', action='store_true',
                        help="write a violation's scenario as drawn, not shrunk to a smaller "
                             'one that still violates')
    parser.epilog = (
        'Random admissible adversarial scenarios (1-8 agents, walls, obstacles, all DSMs, '
        'both policies, delay, loss) judged on every guarantee; writes `runs.jsonl` '
        '(resumable), `fuzz.json` and a shrunk reproducer YAML per violation '
        '(`docs/certificate_holes.md`).')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``derg_fuzz``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.runs < 1 or args.jobs < 1:
        parser.error('--runs and --jobs must be >= 1')
    out = Path(args.out)
    (out / 'reproducers').mkdir(parents=True, exist_ok=True)
    store = out / 'runs.jsonl'
    stamp = {'generator': GENERATOR, 'yaw_range': args.yaw_range, 'kappa_s': KAPPA_S}
    if args.certificate != 'sampled':
        stamp['certificate'] = args.certificate
    if args.plant != PAPER_PLANT:
        try:
            flown_plant(args.plant)
        except ConfigError as exc:
            parser.error(str(exc))
        stamp['plant'] = args.plant
    stamp_path = out / 'params.json'
    if stamp_path.exists() and store.exists():
        stored = json.loads(stamp_path.read_text())
        if stored != stamp:
            print(f'derg_fuzz: {out} holds runs drawn with {stored}, not {stamp}; use '
                  'another --out', file=sys.stderr)
            return 2
    stamp_path.write_text(json.dumps(stamp, indent=2))
    done = set()
    if store.exists():
        for line in store.read_text().splitlines():
            try:
                done.add(json.loads(line)['run'])
            except (ValueError, KeyError):
                continue              # a line cut by a kill: that run is simulated again
    todo = [s for s in range(args.seed, args.seed + args.runs) if s not in done]
    from tqdm import tqdm
    with store.open('a') as sink, tqdm(total=len(todo), desc='derg_fuzz', unit='run',
                                       file=sys.stderr) as bar:
        if args.jobs > 1:
            from concurrent.futures import ProcessPoolExecutor
            with ProcessPoolExecutor(args.jobs) as pool:
                rows = pool.map(fuzz_run, todo, [args.yaw_range] * len(todo),
                                [args.certificate] * len(todo), [args.plant] * len(todo),
                                chunksize=4)
                for row in rows:
                    _store(row, sink, out, not args.no_shrink, args.plant)
                    bar.update()
        else:
            for seed in todo:
                _store(fuzz_run(seed, args.yaw_range, args.certificate, args.plant), sink,
                       out, not args.no_shrink, args.plant)
                bar.update()
    totals = tabulate(store)
    (out / 'fuzz.json').write_text(json.dumps(totals, indent=2))
    print(json.dumps(totals, indent=2))
    return 1 if totals['runs_with_violations'] else 0


def _store(row: dict[str, Any], sink: Any, out: Path, shrink_it: bool,
           plant: str = PAPER_PLANT) -> None:
    if row['violations']:
        data = row.pop('scenario')
        if shrink_it:
            data = shrink(data, {v['kind'] for v in row['violations']}, plant=plant)
        path = out / 'reproducers' / f"run{row['run']}.yaml"
        flown = '' if plant == PAPER_PLANT else f' --plant {plant}'
        path.write_text(f"# derg_fuzz run {row['run']}: {row['violations']}\n"
                        f'# replay: derg_sim {path} --out out/fuzz{row["run"]}{flown}\n'
                        + yaml.safe_dump(data, sort_keys=False))
        row['reproducer'] = str(path)
    sink.write(json.dumps(row) + '\n')
    sink.flush()


def tabulate(store: Path) -> dict[str, Any]:
    """Totals of a runs.jsonl: runs, refused draws, violations by kind, and the margins."""
    rows = [json.loads(s) for s in store.read_text().splitlines() if s.strip()]
    ran = [r for r in rows if 'refused' not in r]

    def extreme(key: str, fn: Any) -> float | None:
        values = [r.get(key, r.get(RENAMED.get(key, ''))) for r in ran]
        values = [v for v in values if v is not None]
        return fn(values) if values else None

    kinds: dict[str, int] = {}
    for r in rows:
        for v in r['violations']:
            kinds[v['kind']] = kinds.get(v['kind'], 0) + 1
    return {'runs': len(ran), 'refused_draws': len(rows) - len(ran),
            'runs_with_violations': sum(bool(r['violations']) for r in rows),
            'violations_by_kind': kinds,
            'min_pair_distance': extreme('min_pair_distance', min),
            'min_wall_clearance': extreme('min_wall_clearance', min),
            'min_obstacle_clearance': extreme('min_obstacle_clearance', min),
            'u_min': extreme('u_min', min), 'u_max': extreme('u_max', max),
            'min_dsm_s': extreme('min_dsm_s', min),
            'by_dsm': {d: sum(r['dsm'] == d for r in ran) for d in DSM_STRATEGIES},
            'by_policy': {p: sum(r['policy'] == p for r in ran) for p in POLICIES}}


if __name__ == '__main__':
    sys.exit(main())
