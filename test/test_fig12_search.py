"""``python -m derg_ros.tools.fig12_search``: the layouts it flies are Fig. 12's scenario
with other coordinates, and its output files (issue 15)."""

import json

import numpy as np
import pytest

from derg_ros.config.files import config_dir, load_yaml

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_fig12s_own_layout_gives_fig12s_ratio():
    """layout_scenario rebuilds fig12.yaml from its starts and goals, so evaluating that
    layout gives fig12.yaml's own ratio (about 1.28: sharing p^v against sharing p)."""
    from derg_ros.tools.fig12_search import BASE, evaluate, load_scenario_data_ratio
    base = load_yaml(config_dir() / BASE)
    starts = np.array([a['start'] for a in base['agents']])
    goals = np.array([a['goals'][0]['position'] for a in base['agents']])
    row = evaluate(base, starts, goals)
    assert row['ratio'] == pytest.approx(load_scenario_data_ratio(base), rel=1e-12)
    assert 1.2 < row['ratio'] < 1.4 and row['collisions'] == 0
    assert row['settling_sharing_p'] > row['settling_sharing_pv'] > 0


def test_the_search_writes_its_trials_and_the_best_layout(tmp_path, capsys):
    from derg_ros.tools.fig12_search import ROOM_X, ROOM_Y, WALL_CLEARANCE, draw_layout, main
    rng = np.random.default_rng(3)
    starts, goals = draw_layout(rng, clearance=WALL_CLEARANCE, spacing=1.86)
    assert starts.shape == goals.shape == (5, 3)
    assert np.all(np.diff(goals[:, 0]) >= 2.15 - 1e-12) and np.ptp(goals[:, 1]) == 0.0
    d = np.linalg.norm(starts[:, None, :2] - starts[None, :, :2], axis=-1)
    assert d[np.triu_indices(5, 1)].min() >= 1.86
    assert np.all((starts[:, 0] > ROOM_X[0]) & (starts[:, 0] < ROOM_X[1]))
    assert np.all((starts[:, 1] > ROOM_Y[0]) & (starts[:, 1] < ROOM_Y[1]))
    out = tmp_path / 's'
    assert main(['--trials', '2', '--seed', '1', '--out', str(out)]) == 0
    rows = [json.loads(line) for line in (out / 'trials.jsonl').read_text().splitlines()]
    assert [r['trial'] for r in rows] == [0, 1]
    result = json.loads((out / 'search.json').read_text())
    assert result['trials'] == 2 and result['target'] == 1.8
    finite = [r['ratio'] for r in rows if r['ratio'] is not None and r['collisions'] == 0]
    if finite:
        assert result['best']['ratio'] == max(finite) and (out / 'best.yaml').exists()
    else:
        assert result['best'] is None
    assert 'search.json' in capsys.readouterr().out
