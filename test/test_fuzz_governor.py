"""Random adversarial scenarios through the governor (issue 19): the fuzz harness and
``derg_fuzz``. CI runs a few dozen small examples; ``derg_fuzz --runs N`` runs it at scale."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml
from conftest import ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from derg_ros.config.scenario import parse_scenario, start_spacing
from derg_ros.tools import fuzz, fuzz_scenarios

pytestmark = pytest.mark.integration
EXAMPLES = int(os.environ.get('DERG_FUZZ_EXAMPLES', '24'))


@settings(max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES <= 24,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1))
def test_random_adversarial_scenarios_keep_every_guarantee(seed):
    """Pairs >= 2 R_a, walls and obstacles >= 0, U_j within [U_min, U_max], no
    instability, for all three DSMs and both policies, yaw steps up to pi. The voltage
    guarantee rests on the inner-loop bounds of the saturation set (config.AttitudeSet,
    docs/certificate_holes.md)."""
    data = fuzz_scenarios.random_scenario(np.random.default_rng(seed), max_agents=4,
                                          max_obstacles=4, duration=5.0)
    margins, found = fuzz.judge(data)
    assert found == [], (seed, found, margins)


def test_random_scenarios_are_admissible_and_adversarial():
    kinds = {'beyond': 0, 'far': 0}
    for seed in range(40):
        data = fuzz_scenarios.random_scenario(np.random.default_rng(seed))
        scenario = parse_scenario(data, ROOT / 'config')        # admissible: it loads
        bound, _ = start_spacing(scenario)
        assert bound > 2 * scenario.vehicle.radius
        for agent in data['agents']:
            for goal in agent['goals']:
                x, y = goal['position'][:2]
                kinds['far'] += goal['position'] == [50.0, -50.0, 1.5]
                kinds['beyond'] += any(w['normal'][0] * x + w['normal'][1] * y > w['offset']
                                       for w in data['world']['walls'])
    assert kinds['far'] > 5 and kinds['beyond'] > 5


def test_shrink_keeps_the_violation_and_drops_the_rest(monkeypatch):
    """A stand-in verdict (a violation while some agent still has the 50 m goal): shrink
    removes every other goal, obstacle and agent."""
    data = fuzz_scenarios.random_scenario(np.random.default_rng(3))
    far = [50.0, -50.0, 1.5]
    data['agents'][0]['goals'].append({'t': 9.0, 'position': far, 'yaw': 0.0,
                                       'admissible': False})

    def verdict(candidate, plant=None):
        hit = any(g['position'] == far for a in candidate['agents'] for g in a['goals'])
        return {}, [{'kind': 'voltage', 'agent': 1, 'value': 9.0, 'bound': 3.5}] if hit else []

    monkeypatch.setattr(fuzz, 'judge', verdict)
    small = fuzz.shrink(data, {'voltage'}, budget=200)
    assert len(small['agents']) == 1 and small['world']['obstacles'] == []
    assert all(g['position'] == far for g in small['agents'][0]['goals'])


def test_derg_fuzz_writes_its_store_and_totals_and_resumes(tmp_path):
    cmd = [sys.executable, '-m', 'derg_ros.tools.fuzz', '--runs', '2', '--out', str(tmp_path),
           '--seed', '7', '--no-shrink']
    first = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert first.returncode in (0, 1), first.stderr
    rows = [json.loads(s) for s in (tmp_path / 'runs.jsonl').read_text().splitlines()]
    assert [r['run'] for r in rows] == [7, 8]
    totals = json.loads((tmp_path / 'fuzz.json').read_text())
    assert totals['runs'] + totals['refused_draws'] == 2
    assert (totals['runs_with_violations'] > 0) == (first.returncode == 1)
    for r in rows:
        if r['violations']:
            yaml.safe_load((tmp_path / 'reproducers' / f"run{r['run']}.yaml").read_text())
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert len((tmp_path / 'runs.jsonl').read_text().splitlines()) == 2   # resumed
    assert again.returncode == first.returncode
    other = subprocess.run(cmd + ['--yaw-range', '1.0'], cwd=ROOT, capture_output=True,
                           text=True, timeout=600)
    assert other.returncode == 2 and "'yaw_range': 1.0" in other.stderr, other.stderr


@settings(max_examples=max(EXAMPLES // 6, 3), deadline=None, derandomize=EXAMPLES <= 24,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1))
def test_on_the_proven_set_the_state_never_leaves_the_set_of_its_reference(seed):
    """With ``erg.certificate: proven`` every guarantee above holds and so does
    invariance itself: Delta^s >= -1e-9 at every step of every agent, whatever the goals,
    the policy, the delay and the loss (design/proven_set.py)."""
    data = fuzz_scenarios.random_scenario(np.random.default_rng(seed), max_agents=3,
                                          max_obstacles=4, duration=4.0,
                                          certificate='proven')
    margins, found = fuzz.judge(data)
    assert found == [], (seed, found, margins)
    assert margins['min_dsm_s'] >= -fuzz.INVARIANCE_TOLERANCE
