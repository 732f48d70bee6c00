"""The fault campaign: each fault enters the plant, the odometry or the radio as specified
(hand-derived values), never the governor's model; no fault gives Table 2's rows bit for
bit; ``derg_faults`` writes, resumes and reports its table."""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from derg_ros.campaign.fault_runs import (
    closed_loop_force_gains,
    fault_radio,
    fault_runs_file,
    hardened_governor,
    pd_loop_gain,
    position_error_bound,
    run_fault_chunk,
    tabulate_faults,
)
from derg_ros.campaign.faults_cli import main, parse_faults
from derg_ros.campaign.paper import CampaignParams
from derg_ros.campaign.placement import HALF_SIDE
from derg_ros.campaign.runner import cached_governor, prepare_chunk, run_chunk
from derg_ros.core.model import POS, VEHICLE_MASS, VEL, hover_state, state_derivative
from derg_ros.core.plausibility import goal_accepted
from derg_ros.core.world import pack_world
from derg_ros.sim.closed_loop import ClosedLoop
from derg_ros.sim.faults import (
    FAULT_LEVELS,
    ISSUE_RANGE,
    ONSET,
    Fault,
    FaultInjection,
    accepted_goals,
    all_faults,
    goal_stream,
)
from derg_ros.sim.simulator import simulate_batch

SHORT = replace(CampaignParams(), horizon=8.0)


@pytest.fixture(scope='module')
def gov():
    return cached_governor('2a', CampaignParams())


def _loop(gov, m, n):
    chunk = prepare_chunk('2a', (2, n), list(range(m)), SHORT)
    return ClosedLoop(gov, pack_world(chunk['world']), m, n, governor_on=True,
                      radio=fault_radio(Fault('none', 0.0), 0))


@pytest.mark.unit
def test_every_class_has_levels_mildest_first_and_unique_labels():
    faults = all_faults()
    assert len({f.label for f in faults}) == len(faults)
    for kind, levels in FAULT_LEVELS.items():
        if all(isinstance(v, float) for v in levels):
            assert list(levels) == sorted(levels), kind
    with pytest.raises(ValueError, match='level'):
        Fault('wind', 0.3)
    with pytest.raises(ValueError, match='expected one of'):
        Fault('winds', 0.1)
    assert [f.label for f in parse_faults('mass,wind_0.2')] == [
        *(f'mass_{v:g}' for v in FAULT_LEVELS['mass']), 'wind_0.2']
    for kind, top in ISSUE_RANGE.items():                  # the issue's levels are all there
        assert top in FAULT_LEVELS[kind] and FAULT_LEVELS[kind][0] <= top, kind
    issue, beyond = parse_faults('issue'), parse_faults('beyond')
    assert sorted(f.label for f in issue + beyond) == sorted(f.label for f in faults)
    assert 'wind_0.2' in {f.label for f in issue} and 'goals_random' in {f.label for f in issue}
    assert {f.label for f in beyond} >= {'wind_0.35', 'mass_0.3', 'radio_delay_0.1'}
    assert all(f.level > ISSUE_RANGE[f.kind] for f in beyond)
    assert len(issue) == 29


@pytest.mark.unit
def test_model_errors_change_the_plant_by_the_level_with_a_sign_per_agent(gov):
    """m and K_T of the plant are off by exactly +-level; the governor's vehicle and the
    PSC's constants stay the datasheet's."""
    m, n = 3, 4
    for kind, row in (('mass', None), ('thrust_constant', slice(0, 3))):
        loop = _loop(gov, m, n)
        fault = FaultInjection(Fault(kind, 0.2), gov.vehicle, [5, 6, 7], n, horizon=8.0)
        psc = gov.controller.constants.copy()
        fault.start(loop, np.zeros((m, n, 12)))
        assert set(np.unique(fault.sign)) <= {-1.0, 1.0} and len(np.unique(fault.sign)) == 2
        if kind == 'mass':
            np.testing.assert_allclose(loop.vehicles[..., VEHICLE_MASS],
                                       gov.vehicle.mass * (1 + 0.2 * fault.sign))
            np.testing.assert_array_equal(loop.mixers, np.broadcast_to(
                gov.controller.mixer, loop.mixers.shape))
        else:
            np.testing.assert_allclose(loop.mixers[..., row, :], gov.controller.mixer[row]
                                       * (1 + 0.2 * fault.sign)[..., None, None])
            np.testing.assert_array_equal(loop.mixers[..., 3, :], np.broadcast_to(
                gov.controller.mixer[3], (m, n, 4)))
        np.testing.assert_array_equal(gov.controller.constants, psc)
        assert gov.vehicle.mass == cached_governor('2a', CampaignParams()).vehicle.mass


@pytest.mark.unit
def test_a_gust_is_one_minus_cosine_peaking_at_level_times_weight(gov):
    n = 2
    fault = FaultInjection(Fault('wind', 0.2), gov.vehicle, [1], n, horizon=30.0)
    starts, lengths, directions = fault.gusts
    np.testing.assert_allclose(np.linalg.norm(directions, axis=-1), 1.0)
    assert (starts[..., 1:] >= starts[..., :-1] + lengths[..., :-1] - 1e-12).all()  # apart
    mass = np.full((1, n), gov.vehicle.mass)
    weight = gov.vehicle.mass * gov.vehicle.gravity
    t0, length = starts[0, 0, 2], lengths[0, 0, 2]
    for t in np.arange(0.0, t0, 0.01):               # walk up to it, as the simulator does
        fault.gust_force(float(t), mass)
    for frac in (0.1, 0.25, 0.5, 0.8):
        f = fault.gust_force(float(t0 + frac * length), mass)[0, 0]
        expected = 0.2 * weight * 0.5 * (1 - np.cos(2 * np.pi * frac))
        np.testing.assert_allclose(f, expected * directions[0, 0, 2], rtol=1e-12)
    calm_end = starts[0, 0, 3]
    if calm_end - (t0 + length) > 0.02:
        mid_calm = 0.5 * (t0 + length + calm_end)
        np.testing.assert_array_equal(fault.gust_force(float(mid_calm), mass)[0, 0], 0.0)


@pytest.mark.unit
def test_an_external_force_adds_f_over_m_to_the_acceleration(gov):
    """Eq. (3) with wind: m p_ddot = T R e3 - m g e3 + F (hand value at hover)."""
    from derg_ros.core.model import _derivative_rows, vehicle_vector

    x = hover_state(np.zeros(3))[None]
    u = np.full((1, 4), gov.vehicle.hover_voltage)
    calm = state_derivative(x, u, gov.vehicle, gov.controller.mixer)[0]
    np.testing.assert_allclose(calm[VEL], 0.0, atol=1e-12)
    from derg_ros.core.model import rk4_into
    force = np.array([0.01, -0.02, 0.005])
    out, scratch = np.empty(12), np.empty((6, 12))
    dt = 0.002
    rk4_into(x[0], u[0], force, dt, vehicle_vector(gov.vehicle), gov.controller.mixer,
             out, scratch)
    np.testing.assert_allclose(out[VEL], force / gov.vehicle.mass * dt, rtol=1e-9)
    np.testing.assert_allclose(out[POS], 0.5 * force / gov.vehicle.mass * dt**2, rtol=1e-6)
    assert _derivative_rows is not None


@pytest.mark.unit
def test_adversarial_streams_are_what_they_say_and_non_finite_goals_never_pass():
    rng = np.random.default_rng(3)
    m, n = 2, 3
    goals = np.concatenate([rng.uniform(-5, 5, (m, n, 3)), np.zeros((m, n, 1))], axis=-1)
    obstacles = rng.uniform(-5, 5, (m, 4, 3))
    for kind in ('random', 'inadmissible', 'non_finite'):
        times, msgs = goal_stream(kind, np.random.default_rng(1), goals, obstacles, HALF_SIDE)
        assert len(times) == len(msgs) and np.all(np.diff(times) > 0)
        np.testing.assert_array_equal(msgs[-1], goals)
        accepted = accepted_goals(msgs, goals * 0)
        assert goal_accepted(accepted).all()
        if kind == 'non_finite':
            bad = ~goal_accepted(msgs[:-1])
            assert 0.2 < bad.mean() < 0.4
            k, w, i = np.argwhere(bad & np.roll(~bad, 1, axis=0))[0]  # refused after one passed
            if k:
                np.testing.assert_array_equal(accepted[k, w, i], accepted[k - 1, w, i])
        if kind == 'inadmissible':
            p = msgs[:-1, ..., :3]
            beyond = (np.abs(p) > HALF_SIDE).any(axis=-1)
            at_centre = (np.linalg.norm(p[..., None, :] - obstacles[None, :, None], axis=-1)
                         < 1e-12).any(axis=-1)
            assert (beyond | at_centre).all() and beyond.any() and at_centre.any()


@pytest.mark.integration
def test_no_fault_gives_table2s_rows_and_radio_faults_set_the_radio():
    seeds = [0, 1, 2]
    ours = run_fault_chunk('2a', Fault('none', 0.0), (5, 5), seeds, SHORT)
    table2 = run_chunk('2a', (5, 5), seeds, SHORT)
    assert ours == table2
    assert fault_radio(Fault('radio_loss', 0.3), 4).loss == 0.3
    assert fault_radio(Fault('radio_delay', 0.05), 4).delay == 0.05
    assert fault_radio(Fault('radio_jitter', 0.01), 4).jitter == 0.01
    # the campaign's --delay is every fault's radio delay, but a radio_delay fault's own
    assert fault_radio(Fault('radio_loss', 0.3), 4, 0.02).delay == 0.02
    assert fault_radio(Fault('radio_delay', 0.05), 4, 0.02).delay == 0.05


@pytest.mark.integration
def test_sensor_and_governor_faults_act_as_specified(gov):
    """From hover at the starts with no goal change: a biased odometry leaves each vehicle
    off its reference by minus the bias (the PSC drives the estimate onto v); a stopped
    governor freezes agent 0's v from the onset; a frozen odometry leaves agent 0's drone
    to drift while the governor reads the frozen state."""
    n = 3
    chunk = prepare_chunk('2a', (2, n), [0, 1], SHORT)
    x0, v0, r = chunk['x0'], chunk['v0'], chunk['r']

    def fly(fault, duration=5.0, goals=r):
        inj = FaultInjection(fault, gov.vehicle, [0, 1], n, horizon=duration)
        stats, rec = simulate_batch(x0, v0, lambda t: goals if t > 0 else v0,
                                    np.array([0.002]), chunk['world'], gov, duration,
                                    record=True, faults=inj)
        return inj, stats, rec

    inj, _, rec = fly(Fault('odometry_bias', 0.05), duration=4.0, goals=v0)   # hover
    np.testing.assert_allclose(np.linalg.norm(inj.bias, axis=-1), 0.05)
    np.testing.assert_allclose(rec['v'][-1], v0, atol=1e-3)
    np.testing.assert_allclose(rec['x'][-1][..., POS], v0[..., :3] - inj.bias, atol=2e-3)

    _, _, rec = fly(Fault('stopped_governor', 1.0))
    k = int(np.argmax(np.arange(rec['v'].shape[0]) * 0.002 >= ONSET)) + 1
    np.testing.assert_array_equal(rec['v'][k:, :, 0], np.broadcast_to(rec['v'][k, :, 0],
                                                                       rec['v'][k:, :, 0].shape))
    assert np.abs(np.diff(rec['v'][k:, :, 1:], axis=0)).max() > 0     # the others fly on

    inj, stats, rec = fly(Fault('frozen_odometry', 1.0))
    np.testing.assert_array_equal(inj.frozen[:, :3], rec['x'][k - 1, :, 0, POS])


@pytest.mark.unit
def test_hardening_inflates_the_radius_by_the_faults_bound_and_keeps_the_design(gov):
    """Hand values with k_p = 13, g = 9.81: 3 sigma of the noise, the bias, the PSC's
    hover offset g e / ((1 - e) k_p) and the gust's level g / k_p."""
    assert gov.gains.k_p == 13.0
    assert position_error_bound(Fault('odometry_noise', 0.05), gov) == pytest.approx(0.15)
    assert position_error_bound(Fault('odometry_bias', 0.025), gov) == pytest.approx(0.025)
    assert position_error_bound(Fault('mass', 0.2), gov) == pytest.approx(9.81 * 0.25 / 13)
    axes = closed_loop_force_gains(gov.vehicle, gov.gains, dt=gov.erg.dt)
    assert position_error_bound(Fault('wind', 0.1), gov) == pytest.approx(0.981 * axes.max())
    # vertically the closed loop is the PD loop; horizontally the attitude loop's lag
    # makes it ring, well past the PD loop's gain; 20 s is long enough
    assert axes[2] == pytest.approx(pd_loop_gain(13.0, 5.0), rel=1e-3)
    assert axes[0] == pytest.approx(axes[1], rel=0.01) and axes[0] > 2.0 * axes[2]
    assert closed_loop_force_gains(gov.vehicle, gov.gains, dt=gov.erg.dt,
                                   horizon=40.0) == pytest.approx(axes, rel=1e-6)
    t = np.linspace(0.0, 12.0, 240001)                    # ||h||_1 by quadrature
    h = np.exp(-2.5 * t) * np.sin(np.sqrt(6.75) * t) / np.sqrt(6.75)
    assert pd_loop_gain(13.0, 5.0) == pytest.approx(np.trapezoid(np.abs(h), t), rel=1e-6)
    assert pd_loop_gain(4.0, 5.0) == 0.25                 # overdamped: 1 / k_p
    assert position_error_bound(Fault('radio_loss', 0.5), gov) == 0.0
    fault = Fault('odometry_noise', 0.05)
    hard = hardened_governor(gov, fault, 'margin')
    assert hard.vehicle.radius == pytest.approx(gov.vehicle.radius + 0.15)
    assert hard.design is gov.design and hard.constants[0]['radius'] == pytest.approx(0.23)
    assert hardened_governor(gov, Fault('radio_loss', 0.1), 'margin') is gov
    assert hardened_governor(gov, fault, 'none') is gov


@pytest.mark.unit
def test_a_fixed_hardening_margin_inflates_the_radius_whatever_the_fault(gov):
    """``--harden METRES``: R_a + METRES under any fault (no fault included), the design
    kept; 0 is the governor as designed; a negative, NaN or other text is refused, naming
    the choices."""
    from derg_ros.campaign.fault_runs import parse_harden

    for fault in (Fault('none', 0.0), Fault('odometry_noise', 0.05)):
        hard = hardened_governor(gov, fault, parse_harden('0.0125'))
        assert hard.vehicle.radius == pytest.approx(gov.vehicle.radius + 0.0125)
        assert hard.design is gov.design
    assert hardened_governor(gov, Fault('none', 0.0), parse_harden('0')) is gov
    assert parse_harden('2e-2') == '0.02' and parse_harden('margin') == 'margin'
    for bad in ('-0.01', 'nan', 'inf', 'wide'):
        with pytest.raises(ValueError, match='none of none, margin or a margin in metres'):
            parse_harden(bad)
    with pytest.raises(SystemExit) as stop:
        main(['run', '--harden', '-1', '--out', 'unused'])
    assert stop.value.code == 2


@pytest.mark.unit
def test_the_wind_bound_covers_a_steady_push_that_the_pd_loop_bound_does_not(gov):
    """A hovering vehicle under a horizontal step force of 20 % of its weight, flown by the
    same PSC and RK4: it overshoots past the outer PD loop's bound (the attitude loop
    lags), and stays within the whole closed loop's."""
    from derg_ros.campaign.fault_runs import hover_response
    from derg_ros.core.control import Controller

    force = np.array([0.2 * gov.vehicle.mass * gov.vehicle.gravity, 0.0, 0.0])
    path = hover_response(Controller(gov.vehicle, gov.gains), force, dt=gov.erg.dt,
                          horizon=10.0)
    peak = float(np.linalg.norm(path, axis=1).max())
    static = 0.2 * gov.vehicle.gravity / gov.gains.k_p
    assert peak > 0.2 * gov.vehicle.gravity * pd_loop_gain(13.0, 5.0) > static
    assert peak < position_error_bound(Fault('wind', 0.2), gov)


@pytest.mark.integration
def test_a_hardened_run_is_judged_with_the_true_radius(gov):
    """The hardened governor plans with R_a + b; the clearances of the row are the true
    vehicle's (R_a), recomputed here from the recorded trajectory."""
    from derg_ros.campaign.fault_runs import fault_radio
    from derg_ros.core.world import clearances

    fault = Fault('odometry_bias', 0.2)
    chunk = prepare_chunk('2a', (3, 3), [4], SHORT)
    hard = hardened_governor(chunk['gov'], fault, 'margin')
    inj = FaultInjection(fault, chunk['gov'].vehicle, [4], 3, horizon=SHORT.horizon)
    v0, r = chunk['v0'], chunk['r']
    stats, rec = simulate_batch(chunk['x0'], v0, lambda t: r if t > 0 else v0,
                                np.array([0.002]), chunk['world'], hard, SHORT.horizon,
                                radio=fault_radio(fault, 4), record=True, faults=inj)
    _, obstacle = clearances(rec['x'][..., POS], pack_world(chunk['world']),
                             gov.vehicle.radius)
    assert stats.min_obstacle_clearance[0] == pytest.approx(obstacle.min(), abs=1e-12)
    assert hard.vehicle.radius == pytest.approx(gov.vehicle.radius + 0.2)


@pytest.mark.integration
def test_derg_faults_writes_resumes_and_reports(tmp_path, capsys):
    out = tmp_path / 'f'
    args = ['--sims', '2', '--out', str(out), '--jobs', '1', '--cells', '5,5',
            '--faults', 'none,radio_delay_0.05,stopped_governor', '--horizon', '6',
            '--no-progress']
    assert main(args) == 0
    text = capsys.readouterr().out
    assert 'robustness margin' in text and 'radio_delay_0.05' in text
    result = json.loads((out / 'faults.json').read_text())
    cell = result['table']['2a']['none']['cells']['5,5']
    assert cell['runs'] == 2 and cell['C'] == 0
    assert result['sessions'][0]['command'][0] == 'derg_faults'
    rows = (out / 'runs' / '2a_none_5_5.jsonl').read_text().splitlines()
    assert main(args) == 0                                     # resumed: nothing to add
    assert (out / 'runs' / '2a_none_5_5.jsonl').read_text().splitlines() == rows
    assert main(['report', '--sims', '2', '--out', str(out), '--cells', '5,5',
                 '--faults', 'none']) == 0
    capsys.readouterr()
    assert main(['report', '--sims', '2', '--out', str(out), '--markdown', '--cells',
                 '5,5', '--faults', 'none']) == 0
    assert '| none | 2 | 0 (0/0/0) |' in capsys.readouterr().out
    assert main([*args[:-1], '--horizon', '7']) == 2          # another horizon: refused
    with pytest.raises(SystemExit):
        main(['--out', str(out), '--faults', 'hail'])
    table = tabulate_faults(out, 2, ((5, 5),), ('2a',), parse_faults('stopped_governor'))
    assert table['robustness_margin']['2a']['stopped_governor']['5,5'] in (None, 1.0)
    assert table['robustness_margin_runs']['2a']['stopped_governor']['5,5'] == 2
    capsys.readouterr()
    assert main(['report', '--sims', '2', '--out', str(out), '--cells', '5,5',
                 '--faults', 'none,wind_0.05']) == 0              # wind never ran here
    text = capsys.readouterr().out
    assert 'wind not run' in text and 'wind none' not in text, text


@pytest.mark.unit
def test_margin_is_the_first_colliding_level_and_undefined_when_the_baseline_collides(
        tmp_path):
    """Hand-made rows: the margin is the first level with C > 0, 'none in R runs' under
    the fewest runs of a level, and no margin at all where the no-fault row collides."""
    from derg_ros.campaign.fault_runs import fault_runs_file
    from derg_ros.campaign.fault_tables import format_fault_markdown, format_fault_table
    from derg_ros.campaign.store import append_rows
    from derg_ros.sim.faults import Fault

    (tmp_path / 'runs').mkdir()
    base = {'I': False, 'C_pair': False, 'C_wall': False, 'D': False, 'D_moving': False,
            'min_pair_distance': 2.0, 'min_obstacle_clearance': 0.01, 'saturated_share': 0.0,
            'time_to_goal': 10.0}

    def put(setting, fault, collide):
        append_rows(fault_runs_file(tmp_path, setting, fault, (5, 5)),
                    [{**base, 'seed': s, 'C': c, 'C_obstacle': c}
                     for s, c in enumerate(collide)])
    faults = [Fault('none', 0.0), Fault('wind', 0.05), Fault('wind', 0.1),
              Fault('radio_loss', 0.1)]
    put('2a', faults[0], [False, False, False])
    put('2a', faults[1], [False, False, False])
    put('2a', faults[2], [False, True, False])
    put('2a', faults[3], [False, False])                  # one run short
    put('1a', faults[0], [True, False, False])
    for f in faults[1:]:
        put('1a', f, [True, True, False])
    result = tabulate_faults(tmp_path, 3, ((5, 5),), ('2a', '1a'), faults)
    assert result['robustness_margin']['2a']['wind']['5,5'] == 0.1
    assert result['robustness_margin']['2a']['radio_loss']['5,5'] is None
    assert result['robustness_margin_runs']['2a']['radio_loss']['5,5'] == 2
    assert result['no_fault_collisions'] == {'2a': {'5,5': 0}, '1a': {'5,5': 1}}
    text = format_fault_table(result, ((5, 5),))
    assert 'wind 0.1, radio_loss none in 2 runs a level' in text, text
    assert 'none to speak of, C = 1 with no fault' in text, text
    md = format_fault_markdown(result, ((5, 5),)).splitlines()
    assert '| wind_0.1 | 3 | 1 (0/1/0) | 0 (0) | 0.010 | 10.0 |' in md, md
    assert '| radio_loss_0.1 | 2 | 0 (0/0/0) | 0 (0) | 0.010 | 10.0 |' in md, md
    assert ('| wind | 0.1 (1 of 3) | none to speak of (C = 1 with no fault) |') in md, md
    assert ('| radio_loss | none in 2 runs a level | none to speak of (C = 1 with no fault) |'
            in md), md


@pytest.mark.unit
def test_pack_fault_runs_puts_each_class_in_its_own_archive_and_unpacks_bit_for_bit(
        tmp_path):
    """scripts/pack_fault_runs.sh over files named as the campaign names them: one archive
    per class, checksums that verify, the same bytes back; a file of no class is refused."""
    script = Path(__file__).resolve().parent.parent / 'scripts' / 'pack_fault_runs.sh'
    run_dir, dest = tmp_path / 'run', tmp_path / 'dest'
    faults = [f for f in all_faults() if f.in_issue_range]
    written = {}
    for setting in ('2a', 'cbf_si'):                      # a setting with an underscore
        for fault in faults:
            path = fault_runs_file(run_dir, setting, fault, (21, 21))
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({'seed': 0, 'label': fault.label}) + '\n')
            written[path.name] = path.read_bytes()
    env = {'PATH': '/usr/bin:/bin', 'PYTHON': sys.executable}
    done = subprocess.run(['bash', str(script), str(run_dir), str(dest)], env=env,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    kinds = {f.kind for f in faults}
    assert {p.name for p in dest.glob('runs_*.tar.xz')} == {f'runs_{k}.tar.xz' for k in kinds}
    assert subprocess.run(['sha256sum', '-c', '--quiet', 'SHA256SUMS'], cwd=dest).returncode == 0
    back = tmp_path / 'back'
    back.mkdir()
    for archive in dest.glob('runs_*.tar.xz'):
        subprocess.run(['tar', 'xJf', str(archive), '-C', str(back)], check=True)
    assert {p.name: p.read_bytes() for p in (back / 'runs').iterdir()} == written
    (run_dir / 'runs' / '2a_hail_0.1_21_21.jsonl').write_text('{}\n')
    done = subprocess.run(['bash', str(script), str(run_dir), str(dest)], env=env,
                          capture_output=True, text=True)
    assert done.returncode == 1 and 'matches no class' in done.stderr


@pytest.mark.unit
def test_versus_table_puts_plain_beside_hardened_level_by_level(tmp_path):
    """Hand-made rows in two stores: each cell reads plain -> hardened, and a level that
    only one store ran is left out."""
    from derg_ros.campaign.fault_runs import fault_runs_file
    from derg_ros.campaign.fault_tables import format_versus_markdown
    from derg_ros.campaign.store import append_rows
    from derg_ros.sim.faults import Fault

    base = {'I': False, 'C_pair': False, 'C_wall': False, 'D': False, 'D_moving': False,
            'min_pair_distance': 2.0, 'saturated_share': 0.0}

    def put(root, fault, collide, clearance, t):
        append_rows(fault_runs_file(root, '2a', fault, (5, 5)),
                    [{**base, 'seed': s, 'C': c, 'C_obstacle': c,
                      'min_obstacle_clearance': clearance, 'time_to_goal': t}
                     for s, c in enumerate(collide)])
    plain, hard = tmp_path / 'plain', tmp_path / 'hard'
    for root in (plain, hard):
        (root / 'runs').mkdir(parents=True)
    wind, bias = Fault('wind', 0.05), Fault('odometry_bias', 0.01)
    put(plain, wind, [True, False], -0.03, 14.0)
    put(hard, wind, [False, False], 0.09, 14.5)
    put(plain, bias, [False, False], 0.003, 13.6)         # not run hardened
    faults = [wind, bias]
    md = format_versus_markdown(tabulate_faults(plain, 2, ((5, 5),), ('2a',), faults),
                                tabulate_faults(hard, 2, ((5, 5),), ('2a',), [wind]),
                                ((5, 5),)).splitlines()
    assert md[2] == ('| fault | runs | C plain → hardened (5,5) | D plain → hardened (5,5) '
                     '| min obst [m] plain → hardened (5,5) | t_goal [s] plain → hardened '
                     '(5,5) |'), md
    assert md[4] == '| wind_0.05 | 2 | 1 → 0 | 0 → 0 | -0.030 → 0.090 | 14.0 → 14.5 |', md
    assert not any('odometry_bias' in line for line in md), md


@pytest.mark.unit
def test_derg_faults_and_derg_campaign_share_their_run_options():
    """One declared group of options (campaign.options.add_world_arguments,
    add_batch_arguments, add_selection_arguments): the runs, worlds, filters and cluster
    of ``run`` and the selection of ``report``, the same in both tools but for the tool's
    default cells and settings and what --sims counts."""
    import argparse

    from derg_ros.campaign.cli import build_parser as campaign_parser
    from derg_ros.campaign.faults_cli import build_parser as faults_parser

    def options(parser, command):
        sub = next(a for a in parser._actions  # noqa: SLF001
                   if isinstance(a, argparse._SubParsersAction))  # noqa: SLF001
        return {a.dest: (a.option_strings, a.type, a.choices)
                for a in sub.choices[command]._actions if a.dest != 'help'}  # noqa: SLF001
    ours, theirs = options(faults_parser(), 'run'), options(campaign_parser(), 'run')
    shared = {'sims', 'out', 'jobs', 'chunk', 'seeds', 'no_retire', 'no_progress', 'horizon',
              'cells', 'spacing', 'delay', 'delta_o', 'kappa_o', 'delta_a', 'settings',
              'filter', 'cbf_gain', 'cbf_lag', 'scheduler', 'dashboard', 'plant', 'vehicle'}
    assert {k: ours[k] for k in shared} == {k: theirs[k] for k in shared}
    assert set(ours) - shared == {'faults', 'harden'} and set(theirs) == shared
    ours, theirs = options(faults_parser(), 'report'), options(campaign_parser(), 'report')
    shared = {'sims', 'out', 'cells', 'settings', 'filter', 'markdown'}
    assert set(ours) - shared == {'faults', 'versus'} and set(theirs) == shared


@pytest.mark.unit
def test_a_command_line_of_the_form_before_subcommands_names_its_subcommand():
    """The recorded command lines (results/*/README.md) still run: no subcommand is
    ``run``, ``--report`` is ``report`` and ``--explain SPEC`` is ``explain SPEC``."""
    from derg_ros.campaign.cli import COMMANDS
    from derg_ros.campaign.options import subcommand_argv
    assert subcommand_argv(['--sims', '5', '--out', 'D'], COMMANDS) == [
        'run', '--sims', '5', '--out', 'D']
    assert subcommand_argv(['--out', 'D', '--report', '--markdown'], COMMANDS) == [
        'report', '--out', 'D', '--markdown']
    assert subcommand_argv(['--out', 'D', '--explain', '2a:34,34:2'], COMMANDS) == [
        'explain', '2a:34,34:2', '--out', 'D']
    assert subcommand_argv(['--explain=2a:1,1:0', '--out', 'D'], COMMANDS) == [
        'explain', '2a:1,1:0', '--out', 'D']
    assert subcommand_argv(['report', '--out', 'D'], COMMANDS) == ['report', '--out', 'D']
    assert subcommand_argv(['--out', 'D', '--explain', 'x'], ('run', 'report')) == [
        'run', '--out', 'D', '--explain', 'x']


@pytest.mark.integration
def test_derg_faults_runs_only_the_seeds_asked_for_and_refuses_one_beyond_sims(tmp_path,
                                                                               capsys):
    out = tmp_path / 'f'
    assert main(['--sims', '3', '--seeds', '1', '--out', str(out), '--jobs', '1', '--cells',
                 '5,5', '--faults', 'none', '--horizon', '4', '--no-progress']) == 0
    rows = [json.loads(line) for line in
            (out / 'runs' / '2a_none_5_5.jsonl').read_text().splitlines()]
    assert [r['seed'] for r in rows] == [1]
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(['--sims', '3', '--seeds', '3', '--out', str(out), '--faults', 'none'])
    assert '--seeds: every seed must be < --sims (3), got 3' in capsys.readouterr().err


@pytest.mark.unit
@pytest.mark.parametrize('threshold', [0.0, 0.013, 0.05, 2.0])
def test_the_margin_bisection_finds_the_smallest_passing_margin(monkeypatch, threshold):
    """scripts/studies/identified_harden.py on a stand-in for the runs whose margin passes
    from ``threshold`` [m] on: 0 is tried first, the upper bound doubles until a margin
    passes, and the answer is a passing margin within the resolution above the threshold
    (None past 1 m)."""
    from conftest import load_script

    study = load_script('scripts/studies/identified_harden.py')
    tried = []

    def fake(margin, **_):
        tried.append(margin)
        return {'margin': margin, 'passed': margin >= threshold, 'runs_a_cell': 1, 'cells': {}}
    monkeypatch.setattr(study, 'try_margin', fake)
    result = study.bisect(conf='cf2x_L250', out=Path('unused'), sims=1, block=1, cells='5,5',
                          jobs=1, upper=0.02, resolution=0.0025)
    assert tried[0] == 0.0 and [e['margin'] for e in result['tried']] == tried
    if threshold > 1.0:
        assert result['smallest'] is None
    else:
        assert threshold <= result['smallest'] <= threshold + 0.0025
        assert result['smallest'] in tried
