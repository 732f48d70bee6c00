"""Table 2 campaign: a reduced run (CI), resuming, and the section 8.5 hover DSM."""

import json
from dataclasses import replace

import numpy as np
import pytest

from derg_ros.campaign import CELLS as PAPER_CELLS
from derg_ros.campaign import PAPER_TABLE2, SETTINGS, CampaignParams, cached_governor, main
from derg_ros.core.governor import governor_step
from derg_ros.core.model import hover_state
from derg_ros.core.world import World

CELLS = '0,1;5,5;13,13'


@pytest.mark.unit
def test_hover_far_from_everything_gives_delta_2_9():
    """Section 8.5: kappa_s = 6, hover far from every constraint, Delta ~ 2.9 with the
    paper's DSM (55) alone: 6 x the hover motor margin (3.5 - 2.66) / 1.75 = 0.48. With
    the certified set's motor reserve of 0.05, Delta = 6 x 0.43 ~ 2.6."""
    gov = cached_governor('2a', CampaignParams())
    x = hover_state(np.array([0.0, 0.0, 1.0]))
    v = np.array([0.0, 0.0, 1.0, 0.0])
    out = governor_step(x, v, v + [1.0, 0, 0, 0], World.empty(), gov)
    reserve = gov.erg.attitude_set.motor_reserve
    paper = governor_step(x, v, v + [1.0, 0, 0, 0], World.empty(),
                          replace(gov, erg=replace(gov.erg, attitude_set=None)))
    assert paper.delta == pytest.approx(2.9, abs=0.05)
    assert out.delta == pytest.approx(paper.delta - 6.0 * reserve, abs=1e-9)
    assert out.dsm_s == out.delta


@pytest.mark.unit
def test_verdicts_follow_the_criteria_and_tell_static_deadlocks():
    """Hand-made statistics of 4 worlds x 2 agents (R_a = 0.08): I; C from pairs, obstacles
    and walls, with its wall part; D (an agent at rest short of its goal) apart from
    D_moving (short of it, still moving), and the speeds of the agents short of their
    goals, which leave out unstable agents and arrived ones."""
    from derg_ros.campaign import run_verdicts
    from derg_ros.core.verdicts import AT_REST_SPEED, DEADLOCK_ERROR
    from derg_ros.sim.stats import BatchStats

    stats = BatchStats(
        min_pair_distance=np.array([0.15, 3.0, 3.0, 3.0]),        # world 0: closer than 2 R_a
        min_obstacle_clearance=np.array([1.0, -0.01, 1.0, 1.0]),  # world 1: into an obstacle
        min_wall_clearance=np.array([1.0, 1.0, 1.0, -0.02]),      # world 3: past a wall
        unstable=np.array([[False, False], [False, True], [False, False], [False, False]]),
        crashed=np.zeros((4, 2), bool),
        final_error=np.array([[0.0, 0.0], [0.5 * DEADLOCK_ERROR, 5.0],
                              [2 * DEADLOCK_ERROR, 4.0], [0.0, 3.0]]),
        final_speed=np.zeros((4, 2)),
        u_min=np.array([0.1, 0.2, 0.3, 0.4]), u_max=np.array([3.0, 3.1, 3.2, 3.3]),
        tilted_time=np.zeros((4, 2)),
        projection_holds=np.array([0, 0, 3, 0]),
        late_speed=np.array([[0.0, 0.0], [0.0, 3.0], [0.5 * AT_REST_SPEED, 0.2],
                             [0.0, 0.5]]),
        saturated_steps=np.array([0, 5, 0, 0]), agent_steps=np.array([100, 20, 40, 40]),
        arrival_time=np.array([[1.5, 7.0], [2.0, np.nan], [np.nan, np.nan], [3.0, np.nan]]))
    rows = run_verdicts(stats, [7, 8, 9, 10], 0.08)
    assert [(r['C_pair'], r['C_obstacle']) for r in rows] == [
        (True, False), (False, True), (False, False), (False, False)]
    assert [r['saturated_share'] for r in rows] == [0.0, 0.25, 0.0, 0.0]
    assert [r['time_to_goal'] for r in rows] == [7.0, None, None, None]
    assert [r['agent_steps'] for r in rows] == [100, 20, 40, 40]
    assert [(r['u_min'], r['u_max']) for r in rows] == [(0.1, 3.0), (0.2, 3.1), (0.3, 3.2),
                                                        (0.4, 3.3)]
    assert [(r['seed'], r['I'], r['C'], r['C_wall'], r['D'], r['D_moving']) for r in rows] == [
        (7, False, True, False, False, False), (8, True, True, False, False, False),
        (9, False, False, False, True, False), (10, False, True, True, False, True)]
    assert [r['stuck_speeds'] for r in rows] == [[], [], [0.5 * AT_REST_SPEED, 0.2], [0.5]]
    assert [r['projection_holds'] for r in rows] == [0, 0, 3, 0]
    stats.late_speed[2, 0] = AT_REST_SPEED                  # not slower than the bound
    assert run_verdicts(stats, [7, 8, 9, 10], 0.08)[2]['D_moving']


@pytest.mark.integration
@pytest.mark.slow
def test_reduced_campaign_writes_table_and_resumes(tmp_path, capsys):
    """CI's reduced campaign: 2 runs a cell, a 4 s horizon (too short to judge deadlocks)."""
    out = tmp_path / 'c'
    args = ['--sims', '2', '--horizon', '4', '--out', str(out), '--jobs', '2',
            '--cells', CELLS, '--no-progress']
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert '2a) D-ERG: alpha = 0' in printed
    result = json.loads((out / 'table2.json').read_text())
    for setting in SETTINGS:              # each printed count is table2.json's, / the paper's
        for key in ('I', 'C', 'D'):
            entries = []
            for cell in CELLS.split(';'):
                o, a = map(int, cell.split(','))
                paper = (PAPER_TABLE2[setting][key][PAPER_CELLS.index((o, a))]
                         if (o, a) in PAPER_CELLS else '-')
                entries.append(f"{result['table'][setting][cell][key]}/{paper}")
            assert any(line.split()[-4:] == [f'#{key}', *entries]
                       for line in printed.splitlines()), (setting, key, entries, printed)
    assert '#D_moving' in printed and '#C_wall' in printed
    result = json.loads((out / 'table2.json').read_text())
    table = result['table']
    assert set(table) == set(SETTINGS)
    for setting in SETTINGS:
        for cell in CELLS.split(';'):
            entry = table[setting][cell]
            assert entry['runs'] == 2 and set(entry) >= {'I', 'C', 'C_wall', 'D', 'D_moving'}
            assert entry['C'] >= entry['C_wall'] and entry['projection_holds'] == 0
    for setting in ('2a', '2b'):
        assert all(table[setting][c]['I'] == 0 and table[setting][c]['C'] == 0
                   for c in CELLS.split(';'))
    # resume: nothing is simulated again, and a torn last line (a killed writer) is ignored
    files = sorted((out / 'runs').glob('*.jsonl'))
    before = {f: f.read_text() for f in files}
    with files[0].open('a') as fh:
        fh.write('{"seed": 1, "I"')
    assert main(args) == 0
    assert json.loads((out / 'table2.json').read_text())['table'] == table
    assert all(f.read_text() == before[f] for f in files)
    assert sum(f.read_text().count('\n') for f in files) == sum(
        t.count('\n') for t in before.values())
    assert result['complete'] and result['finished_runs'] == 2 * len(SETTINGS) * 3
    # report tabulates what is there, simulating nothing: here one setting's file is cut
    first = out / 'runs' / f"1a_{CELLS.split(';')[0].replace(',', '_')}.jsonl"
    first.write_text(first.read_text().splitlines(keepends=True)[0])
    capsys.readouterr()
    assert main(['report', '--sims', '2', '--out', str(out), '--cells', CELLS]) == 0
    printed = capsys.readouterr().out
    assert 'runs 1a' in printed and 'in progress' in printed
    partial = json.loads((out / 'table2.json').read_text())
    assert not partial['complete'] and partial['finished_runs'] == 2 * len(SETTINGS) * 3 - 1
    # --markdown: one table row per setting and cell, with the counts of table2.json
    assert main(['report', '--sims', '2', '--out', str(out), '--cells', CELLS,
                 '--markdown']) == 0
    rows = [r for r in capsys.readouterr().out.splitlines() if r.startswith('| ')][1:]
    assert len(rows) == len(SETTINGS) * 3
    o, a = CELLS.split(';')[0].split(',')
    first_row = next(r for r in rows if r.startswith('| 1a)') and f'| ({o}, {a}) |' in r)
    e = partial['table']['1a'][f'{o},{a}']
    assert first_row.split(' | ')[2:6] == [str(e['runs']), str(e['I']),
                                          f"{e['C']} ({e['C_wall']})", str(e['D'])]
    with pytest.raises(SystemExit):
        main(['--sims', '2', '--out', str(out), '--markdown'])
    assert main(['report', '--out', str(tmp_path / 'none')]) == 2


@pytest.mark.integration
def test_retiring_arrived_worlds_changes_no_verdict():
    """Worlds that arrive leave the batch; the others' statistics are unchanged and the
    retired worlds' ones are within the arrival tolerances of the full-horizon run."""
    from derg_ros.campaign import prepare_chunk, simulate_chunk
    from derg_ros.sim.batch import ARRIVED_ERROR, ARRIVED_SPEED
    from derg_ros.sim.simulator import simulate_batch

    params = CampaignParams()
    chunk = prepare_chunk('2a', (0, 2), list(range(6)), params)
    # goals 1-4 m away for some worlds, 0.3 m for others: some arrive long before the end
    chunk['r'][::2, :, :3] = chunk['v0'][::2, :, :3] + 0.3 * np.array([1.0, 0.0, 0.0])
    full = simulate_chunk(chunk, 8.0, retire=False)
    fast = simulate_chunk(chunk, 8.0, retire=True)
    arrived = (full.final_error < ARRIVED_ERROR).all(axis=-1)
    assert arrived[::2].all(), full.final_error
    for f in ('min_pair_distance', 'min_obstacle_clearance', 'min_wall_clearance', 'u_min',
              'u_max'):
        np.testing.assert_allclose(getattr(fast, f), getattr(full, f), atol=1e-3, err_msg=f)
    np.testing.assert_array_equal(fast.unstable, full.unstable)
    np.testing.assert_array_equal(fast.crashed, full.crashed)
    np.testing.assert_allclose(fast.final_error, full.final_error, atol=ARRIVED_ERROR)
    np.testing.assert_allclose(fast.final_speed, full.final_speed, atol=ARRIVED_SPEED)
    # worlds that had not arrived ran the whole horizon: bit for bit the same
    late = ~(fast.final_error < ARRIVED_ERROR).all(axis=-1)
    np.testing.assert_array_equal(fast.final_error[late], full.final_error[late])
    with pytest.raises(ValueError, match='record'):
        simulate_batch(chunk['x0'], chunk['v0'], lambda t: chunk['r'], np.array([0.002]),
                       chunk['world'], chunk['gov'], 0.01, record=True, retire_arrived=True)


@pytest.mark.integration
def test_explain_finds_a_head_on_deadlock_at_rest(tmp_path, capsys):
    """Agent 0 flies at agent 1, which sits at its goal on the line to agent 0's goal: with
    alpha = 0 the repulsion (35) cancels the attraction (26) at the margin, and agent 0 stops
    there for good. The explanation shows it at rest, |rho| ~ 0, in agent 1's influence."""
    from derg_ros.campaign import explain_chunk, prepare_chunk
    from derg_ros.core.verdicts import AT_REST_SPEED

    params = CampaignParams(horizon=12.0)
    chunk = prepare_chunk('2a', (0, 2), [0], params)
    starts = np.array([[[-5.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    goals = np.array([[[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    chunk['x0'] = hover_state(starts)
    chunk['v0'] = np.concatenate([starts, np.zeros((1, 2, 1))], axis=-1)
    chunk['r'] = np.concatenate([goals, np.zeros((1, 2, 1))], axis=-1)
    result = explain_chunk(chunk, params)
    assert result['verdicts']['D'] and not result['verdicts']['C']
    (stuck,) = result['stuck']
    gov = chunk['gov']
    gap = 2 * gov.vehicle.radius + 2 * gov.erg.s_a + gov.erg.agents.delta
    # agent 1 yields a little (within DEADLOCK_ERROR of its goal), and the pair rests at the
    # margin delta_a of (37) plus at most the stale-data margin of a 100 Hz packet
    stale = gov.erg.reference_speed_max * 0.01
    assert stuck['agent'] == 0 and 5.0 + gap - 0.1 < stuck['error'] < 5.0 + gap + stale
    assert gov.erg.agents.delta <= stuck['near_agents'][0]['C_ik'] <= (
        gov.erg.agents.delta + stale)
    assert stuck['late_speed'] < AT_REST_SPEED and stuck['moved_last_second'] < 1e-6
    # the fresh view leaves out the stale-data margin, worth at most stale / (zeta - delta)
    # of repulsion
    tuning = gov.erg.agents
    assert stuck['delta'] > 1.0 and not stuck['held']
    assert stuck['rho']['total_norm'] <= stale / (tuning.zeta - tuning.delta)
    assert [n['agent'] for n in stuck['near_agents']] == [1]
    assert stuck['near_agents'][0]['at_goal'] and not stuck['near_obstacles']
    parts = sum(np.array(stuck['rho'][k]) for k in ('attraction', 'walls', 'obstacles',
                                                      'agents'))
    np.testing.assert_allclose(parts, stuck['rho']['total'])


@pytest.mark.unit
def test_explain_refuses_a_malformed_run_name(capsys):
    with pytest.raises(SystemExit) as exc:
        main(['explain', '2a:34:2', '--out', 'x'])
    assert exc.value.code == 2 and 'SETTING:N_o,N_a:SEED' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(['explain', '3c:1,1:0', '--out', 'x'])


@pytest.mark.unit
def test_explain_dates_an_instability_and_its_saturation():
    """A recorded agent that rolls from 0 to 90 deg over 2.4 s, with its motors commanded out
    of range in the 100 steps before it flips: past 60 deg for less than the tumble time, it
    becomes unstable when it flips past 85 deg, and the explanation says when, how far, and
    how much of the second before was saturated."""
    from derg_ros.campaign.explain import _unstable_agents
    from derg_ros.core.verdicts import CRASH_TILT

    gov = cached_governor('1b', CampaignParams())
    dt, steps = gov.erg.dt, 1200
    x = np.zeros((steps, 1, 2, 12))
    roll = np.deg2rad(np.linspace(0.0, 90.0, steps))
    x[:, 0, 1, 3] = roll                                            # agent 1 rolls
    u = np.full((steps, 1, 2, 4), 0.5 * (gov.vehicle.motor_voltage_min
                                         + gov.vehicle.motor_voltage_max))
    first = int(np.argmax(roll > CRASH_TILT))
    u[first - 99:first + 1, 0, 1, 0] = gov.vehicle.motor_voltage_max + 1.0
    (agent,) = _unstable_agents({'x': x, 'u': u}, np.array([False, True]), gov)
    assert agent['agent'] == 1 and agent['time'] == pytest.approx(first * dt)
    assert agent['max_tilt_deg'] == pytest.approx(90.0) and agent['flipped']
    assert agent['max_speed'] == 0.0
    assert agent['saturated_share_before'] == pytest.approx(100 / 501)


@pytest.mark.integration
def test_seeds_restricts_the_runs(tmp_path, capsys):
    out = tmp_path / 'c'
    args = ['--sims', '4', '--horizon', '0.5', '--out', str(out), '--jobs', '1',
            '--cells', '0,1', '--settings', '2a', '--no-progress']
    assert main(args + ['--seeds', '3,1']) == 0
    rows = (out / 'runs' / '2a_0_1.jsonl').read_text().splitlines()
    assert sorted(json.loads(r)['seed'] for r in rows) == [1, 3]
    assert json.loads((out / 'table2.json').read_text())['finished_runs'] == 2
    assert json.loads((out / 'params.json').read_text())['spacing'] == 'margins'
    assert main(args + ['--seeds', '3,1', '--spacing', 'spheres']) == 2   # not mixed in
    assert "'spacing': 'spheres'" in capsys.readouterr().err
    assert main(args + ['--seeds', '3,1', '--delta-o', '0.1']) == 2
    assert "'delta_o': 0.1" in capsys.readouterr().err
    assert main(args + ['--seeds', '3,1', '--kappa-o', '2000']) == 2
    assert "'kappa_o': 2000.0" in capsys.readouterr().err
    assert main(args + ['--seeds', '3,1', '--delta-a', '0.1']) == 2
    assert "'delta_a': 0.1" in capsys.readouterr().err
    stamp = json.loads((out / 'params.json').read_text())
    (session,) = stamp['sessions']                          # the refused ones left no trace
    assert session['command'][:1] == ['derg_campaign'] and '--seeds' in session['command']
    assert session['git_commit'] is None or len(session['git_commit']) == 40
    assert session['versions']['numba'] and session['wall_time_s'] > 0
    with pytest.raises(SystemExit):
        main(args + ['--delta-a', '1.0'])                   # not < zeta_a
    assert '--delta-a' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(args + ['--delta-o', '1.0'])                   # not < zeta_o
    assert '--delta-o' in capsys.readouterr().err
    params = CampaignParams(obstacles=replace(CampaignParams.obstacles, delta=0.1))
    for setting in SETTINGS:
        assert cached_governor(setting, params).erg.obstacles.delta == 0.1
    with pytest.raises(SystemExit):
        main(args + ['--seeds', '4'])                       # not < --sims
    assert '--sims' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(args + ['--seeds', 'x'])


def _one_draw_at_a_time(rng, count, box, gap, others, other_gap, attempts):
    """The placement loop before the batched draws: the reference for rejection_sample."""
    points = []
    for _ in range(count):
        for _ in range(attempts):
            q = rng.uniform(-box, box, size=3)
            if points and np.min(np.linalg.norm(np.array(points) - q, axis=1)) < gap:
                continue
            if len(others) and np.min(np.linalg.norm(others - q, axis=1)) < other_gap:
                continue
            points.append(q)
            break
        else:
            return None
    return np.array(points).reshape(-1, 3)


@pytest.mark.unit
@pytest.mark.parametrize('count, gap, attempts', [(34, 3.56, 4000), (34, 4.56, 4000),
                                                   (12, 6.0, 300), (0, 1.0, 10)])
def test_batched_placement_draws_the_one_at_a_time_layouts(count, gap, attempts):
    """The same points, bit for bit, and the generator left in the same state (so every
    later draw of a layout is the same too), including a failing draw (None)."""
    from derg_ros.campaign.placement import rejection_sample
    for seed in range(6):
        base = np.random.default_rng([seed, count])
        others = base.uniform(-7.0, 7.0, size=(seed * 3, 3))
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        want = _one_draw_at_a_time(a, count, 6.9, gap, others, 1.9, attempts)
        got = rejection_sample(b, count, 6.9, gap, others, 1.9, attempts)
        if want is None:
            assert got is None
        else:
            np.testing.assert_array_equal(got, want)
        assert a.bit_generator.state == b.bit_generator.state


@pytest.mark.integration
def test_a_job_places_each_layout_once_for_all_its_settings(monkeypatch):
    """run_settings_chunk places a seed's layout once and flies it under every setting;
    each setting's rows are those of run_chunk alone."""
    from derg_ros.campaign import runner
    calls = []
    place = runner.place_cell

    def counted(*args, **kwargs):
        calls.append(args[1:3])
        return place(*args, **kwargs)

    monkeypatch.setattr(runner, 'place_cell', counted)
    params = CampaignParams(horizon=0.5)
    got = runner.run_settings_chunk((5, 5), {'1a': [0, 1, 2], '2a': [1, 2]}, params)
    assert len(calls) == 3
    assert got['2a'] == runner.run_chunk('2a', (5, 5), [1, 2], params)
    assert got['1a'] == runner.run_chunk('1a', (5, 5), [0, 1, 2], params)


@pytest.mark.unit
def test_a_torn_last_line_is_no_run_and_only_a_writer_cuts_it(tmp_path):
    """A report reads a store while its campaign appends: it must not cut the line the
    campaign is writing. A campaign about to append cuts it, so its rows start clean."""
    from derg_ros.campaign.store import append_rows, load_finished

    path = tmp_path / 'runs.jsonl'
    append_rows(path, [{'seed': 0, 'C': False}, {'seed': 1, 'C': True}])
    with path.open('a') as fh:
        fh.write('{"seed": 2, "C"')
    text = path.read_text()
    assert sorted(load_finished(path)) == [0, 1]
    assert path.read_text() == text                      # read only
    assert sorted(load_finished(path, repair=True)) == [0, 1]
    assert path.read_text() == text[:text.rfind('\n') + 1]
    append_rows(path, [{'seed': 2, 'C': False}])
    assert sorted(load_finished(path)) == [0, 1, 2]
