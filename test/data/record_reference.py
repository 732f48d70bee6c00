"""Record the reference outputs that the compiled kernel must reproduce (issue 12).

``python test/data/record_reference.py [figures|campaign]`` writes, next to this file:

- ``figures.npz`` / ``figures.json``: Figs. 8-13 (Fig. 8 with every DSM strategy) through
  :func:`derg_ros.sim.simulator.simulate`: 200 evenly sampled steps of the state x and the
  applied reference v of every agent, and each run's summary;
- ``campaign.json``: 200 Table 2 runs, 7 seeds of every setting and cell plus seed 7 of
  the four settings at (34, 34), with their verdicts and minima.

It was run once on the numpy code (the commit is stamped in the files); the tests in
``test/test_kernel_reference.py`` compare today's code with it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(ROOT))

FIGURES = [('fig8', dsm) for dsm in ('trad_lyap', 'opt_lyap', 'opt_inv')] + [
    (name, None) for name in ('fig9', 'fig10', 'fig11', 'fig12', 'fig13')]
SAMPLES = 200


def figure_run(name: str, dsm: str | None) -> tuple[str, dict, np.ndarray, np.ndarray]:
    """One figure: its key, summary and the sampled (x, v) rows."""
    from derg_ros.config.scenario import load_scenario
    from derg_ros.sim.metrics import summarize
    from derg_ros.sim.simulator import simulate
    path = ROOT / 'config' / 'scenarios' / f'{name}.yaml'
    scenario = load_scenario(path, dsm=dsm) if dsm else load_scenario(path)
    result = simulate(scenario)
    rows = np.linspace(0, result.t.shape[0] - 1, SAMPLES).astype(int)
    key = name if dsm is None else f'{name}_{dsm}'
    return key, summarize(result, scenario), result.x[rows], result.v[rows]


def campaign_jobs() -> list[tuple[str, tuple[int, int], list[int]]]:
    """The 200 runs, as (setting, cell, seeds)."""
    from derg_ros.campaign import CELLS, SETTINGS
    jobs = [(s, cell, list(range(7))) for s in SETTINGS for cell in CELLS]
    return jobs + [(s, (34, 34), [7]) for s in SETTINGS]


def campaign_run(setting: str, cell: tuple[int, int], seeds: list[int]) -> list[dict]:
    from derg_ros.campaign import CampaignParams, run_chunk
    rows = run_chunk(setting, cell, seeds, CampaignParams())
    return [{'setting': setting, 'cell': list(cell), **row} for row in rows]


def main() -> int:
    only = sys.argv[1] if len(sys.argv) > 1 else None      # 'figures' or 'campaign'
    commit = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    changed = subprocess.run(['git', 'diff', '--name-only', 'HEAD'], cwd=ROOT,
                             capture_output=True, text=True).stdout.split()
    if changed:                                 # say what the recorded code had on top
        commit += ' with ' + ', '.join(changed) + ' of a later commit'
    with ProcessPoolExecutor(max_workers=2) as pool:
        if only != 'campaign':
            record_figures(pool, commit)
        if only == 'figures':
            return 0
        runs = [row for rows in pool.map(campaign_run, *zip(*campaign_jobs()))
                for row in rows]
    (HERE / 'campaign.json').write_text(json.dumps({'commit': commit, 'runs': runs},
                                                   indent=0))
    print(f'{len(runs)} campaign runs written')
    return 0


def record_figures(pool: ProcessPoolExecutor, commit: str) -> None:
    """figures.npz and figures.json."""
    figs = list(pool.map(figure_run, *zip(*FIGURES)))
    np.savez_compressed(HERE / 'figures.npz', **{f'{k}_x': x for k, _, x, _ in figs},
                        **{f'{k}_v': v for k, _, _, v in figs})
    (HERE / 'figures.json').write_text(json.dumps(
        {'commit': commit, 'samples': SAMPLES,
         'summaries': {k: s for k, s, _, _ in figs}}, indent=1))
    print('figures written', flush=True)


if __name__ == '__main__':
    sys.exit(main())
