"""The compiled kernel against the numpy code it replaced (issue 12).

``test/data/record_reference.py`` recorded, on the last numpy commit (stamped in the files):
Figs. 8-13 (200 sampled steps of x and v, and the summaries) and 200 Table 2 runs. The
single-agent figures must agree to 1e-6 m, the swarm figures' summaries to 1e-3, and the
campaign verdicts in at least 98% of the runs, with C = I = 0 for the D-ERG. Since issue 15
the campaign runs are not the reference's runs step for step (the exact projection, the
NF-only steps no longer capped at 3 m/s), so their minima are no longer compared; the
verdicts are, in the reference's terms (C without walls, D moving or not).
``DERG_REFERENCE_RUNS=all`` replays all 200 runs; the default replays the first run of
every setting and cell, leaving out the NF-only runs at (32, 32) and (34, 34), which fly
the whole horizon (24 runs).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np
import pytest
from conftest import ROOT

pytestmark = [pytest.mark.integration, pytest.mark.slow]
DATA = ROOT / 'test' / 'data'
FIGURES = json.loads((DATA / 'figures.json').read_text())
CAMPAIGN = json.loads((DATA / 'campaign.json').read_text())


def numbers(tree, path: str = '') -> Iterator[tuple[str, float]]:
    """Every float of a summary, with its path."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from numbers(v, f'{path}.{k}')
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from numbers(v, f'{path}[{i}]')
    elif isinstance(tree, float):
        yield path, tree


@pytest.mark.parametrize('key', sorted(FIGURES['summaries']))
def test_figures_agree_with_the_numpy_reference(key):
    from derg_ros.config.scenario import load_scenario
    from derg_ros.sim.metrics import summarize
    from derg_ros.sim.simulator import simulate
    name, _, dsm = key.partition('_')
    path = ROOT / 'config' / 'scenarios' / f'{name}.yaml'
    scenario = load_scenario(path, dsm=dsm) if dsm else load_scenario(path)
    result = simulate(scenario)
    ref = np.load(DATA / 'figures.npz')
    steps = np.linspace(0, result.t.shape[0] - 1, FIGURES['samples']).astype(int)
    want = FIGURES['summaries'][key]
    got = summarize(result, scenario)
    if scenario.n_agents == 1:                     # the trajectory itself, to 1e-6 m
        np.testing.assert_allclose(result.x[steps], ref[f'{key}_x'], rtol=0, atol=1e-6)
        np.testing.assert_allclose(result.v[steps], ref[f'{key}_v'], rtol=0, atol=1e-6)
        tolerance = 1e-6
    else:
        tolerance = 1e-3
    want_numbers, got_numbers = dict(numbers(want)), dict(numbers(got))
    assert want_numbers.keys() <= got_numbers.keys()          # new figures may be added
    for field, value in want_numbers.items():
        assert got_numbers[field] == pytest.approx(value, abs=tolerance), field


def test_campaign_verdicts_agree_with_the_numpy_reference():
    from derg_ros.campaign import CampaignParams, run_chunk
    from derg_ros.core.verdicts import collided
    runs = CAMPAIGN['runs']
    if os.environ.get('DERG_REFERENCE_RUNS') != 'all':
        seen, subset = set(), []
        for run in runs:
            cell = (run['setting'], tuple(run['cell']))
            if run['setting'] in ('1a', '1b') and cell[1][1] >= 32:
                continue
            if cell not in seen:
                seen.add(cell)
                subset.append(run)
        runs = subset
    groups: dict[tuple, list[dict]] = {}
    for run in runs:
        groups.setdefault((run['setting'], tuple(run['cell'])), []).append(run)
    differ = []
    jobs = [(setting, cell, [r['seed'] for r in want], CampaignParams())
            for (setting, cell), want in groups.items()]
    # two fresh interpreters (spawn: the suite's process may hold DDS threads); the suite
    # runs one test at a time, so the second core is free
    with ProcessPoolExecutor(max_workers=2, mp_context=get_context('spawn')) as pool:
        results = list(pool.map(run_chunk, *zip(*jobs)))
    for ((setting, cell), want), got in zip(groups.items(), results):
        for w, g in zip(want, got):
            if setting.startswith('2'):
                assert not g['C'] and not g['I'], (setting, cell, g)
            # the reference's verdicts in today's terms (issue 15): its C left walls out,
            # its D counted agents still moving (today's D_moving) as well
            g = dict(g, C=bool(collided(pair=g['min_pair_distance'],
                                        obstacle=g['min_obstacle_clearance'], wall=np.inf,
                                        radius=0.08)), D=g['D'] or g['D_moving'])
            if any(w[k] != g[k] for k in ('I', 'C', 'D')):
                differ.append((setting, cell, w, g))
    print(f'campaign reference: {len(differ)} of {len(runs)} runs differ in I, C or D',
          *differ, sep='\n')
    assert len(differ) <= 0.02 * len(runs), differ
