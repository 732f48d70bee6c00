"""Offline design: Lemma 2 (42) against (46), (57), (63); the LMI (50); (54); safety."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

from derg_ros.core.control import Controller
from derg_ros.design.offline import (
    PAPER_P_T,
    design_erg,
    gamma_agent,
    gamma_trad_lyap,
    invariant_threshold,
    lemma2_threshold,
    lyapunov_matrix,
    optimal_aligned_lyapunov,
    position_threshold_gain,
    thrust_direction,
    thrust_thresholds,
    tilted_outer_loop,
)
from derg_ros.design.verification import verify_design

pytestmark = pytest.mark.unit
GAINS = [(13.0, 5.0, 0.5), (8.0, 3.0, 0.3), (20.0, 7.0, 0.7), (2.0, 6.0, 0.1)]
M, G = 0.0346, 9.81


@pytest.fixture(scope='module')
def design(crazyflie, erg_default):
    vehicle, gains = crazyflie
    return design_erg(vehicle, gains, erg_default)


@pytest.mark.parametrize('k_p,k_d,eps', GAINS)
def test_eq46_equals_lemma2_in_every_direction(k_p, k_d, eps, rng):
    p = lyapunov_matrix(k_p, k_d, eps)
    for _ in range(5):
        e_hat = rng.normal(size=3)
        e_hat /= np.linalg.norm(e_hat)
        # (45) on z = [p - p^v; p_dot]: [-k_P e^T, -k_D e^T] z <= (T_max - m g) / m.
        c = np.concatenate([-k_p * e_hat, -k_d * e_hat])
        gamma = lemma2_threshold(c, (0.59 - M * G) / M, p)
        assert gamma == pytest.approx(gamma_trad_lyap(0.59, M, G, k_p, k_d, eps), rel=1e-12)


@pytest.mark.parametrize('k_p,k_d,eps', GAINS)
def test_eq57_and_eq63_equal_lemma2(k_p, k_d, eps, rng):
    p = lyapunov_matrix(k_p, k_d, eps)
    c_hat = rng.normal(size=3)
    c_hat /= np.linalg.norm(c_hat)
    p_v, d_w, r_a = rng.normal(size=3), 3.0, 0.08
    slack = d_w - r_a - c_hat @ p_v
    c = np.concatenate([c_hat, np.zeros(3)])
    gamma_57 = position_threshold_gain(k_p, k_d, eps) * slack ** 2
    assert lemma2_threshold(c, slack, p) == pytest.approx(gamma_57, rel=1e-12)
    s_a = 0.55
    c_a = np.concatenate([c_hat, np.zeros(3)])
    assert lemma2_threshold(c_a, s_a, p) == pytest.approx(gamma_agent(s_a, k_p, k_d, eps),
                                                           rel=1e-12)


def test_gamma_trad_by_hand():
    """(46) at T_max = 0.59 N, m = 0.0346 kg, k_P = 13, k_D = 5, eps = 0.5, worked by hand
    (the paper prints no value of Gamma_trad): the headroom a = (0.59 - 0.0346 * 9.81) /
    0.0346 = 7.2420 m/s^2; k_P + eps (1 - eps) k_D^2 = 13 + 6.25 = 19.25;
    k_P^2 + k_D^2 (k_P + eps k_D^2 - 2 eps k_P) = 169 + 25 * 12.5 = 481.5; so
    Gamma = 1/2 * 7.2420^2 * 19.25 / 481.5 = 1.0484."""
    assert gamma_trad_lyap(0.59, M, G, 13.0, 5.0, 0.5) == pytest.approx(1.0484, abs=5e-5)
    assert gamma_trad_lyap(M * G, M, G, 13.0, 5.0, 0.5) == 0.0        # no headroom, no margin


@pytest.mark.parametrize('k_p,k_d,eps', GAINS)
def test_p17_is_a_lyapunov_matrix(k_p, k_d, eps):
    p = lyapunov_matrix(k_p, k_d, eps)
    a = np.kron(tilted_outer_loop(k_p, k_d, 0.0), np.eye(3))
    assert np.all(np.linalg.eigvalsh(p) > 0)
    assert np.max(np.linalg.eigvalsh(a.T @ p + p @ a)) < 0


def test_opt_lyap_is_certified_and_no_smaller_than_the_paper(design):
    p_t = design.p_t
    for alpha in (0.0, 0.349):
        a = tilted_outer_loop(13.0, 5.0, alpha)
        assert np.max(np.linalg.eigvalsh(a.T @ p_t + p_t @ a)) <= 1e-9
    assert np.all(np.linalg.eigvalsh(p_t) > 0)

    def area(p):
        t_min, t_max = design.thrust_limits
        gamma = min(thrust_thresholds(p, thrust_max=t_max, thrust_min=t_min, mass=M,
                                      gravity=G, k_p=13.0, k_d=5.0))
        return np.pi * gamma / np.sqrt(np.linalg.det(p))

    assert area(p_t) >= area(PAPER_P_T)
    # The scale of P_T is fixed so that Gamma_T is the paper's 0.266.
    assert min(design.gamma_opt_lyap) == pytest.approx(0.266, rel=1e-9)


def test_lmi_solution_is_scale_normalised():
    p_t = optimal_aligned_lyapunov(M, 13.0, 5.0, 0.349)
    c = thrust_direction(M, 13.0, 5.0)
    assert c @ np.linalg.solve(p_t, c) == pytest.approx(1.0, rel=1e-6)


def test_invariant_threshold(design):
    assert min(design.gamma_opt_inv) > min(design.gamma_opt_lyap)
    # Without the flow condition, (54) is Lemma 2 (52): a check of the NLP solver.
    relaxed = invariant_threshold(design.p_t, design.thrust_limits[1], M, G, 13.0, 5.0,
                                  rising_only=False)
    assert relaxed == pytest.approx(design.gamma_opt_lyap[0], rel=1e-6)


@pytest.mark.integration
def test_each_level_set_is_safe_from_its_boundary(design, crazyflie):
    vehicle, gains = crazyflie
    report = verify_design(design, Controller(vehicle, gains), n=120)
    for name, row in report.items():
        assert row['starts'] > 50, name
        assert row['thrust_max'] <= row['limit_max'], (name, row)
        assert row['thrust_min'] >= row['limit_min'], (name, row)


@pytest.mark.integration
def test_derg_design_verify_reports_the_boundary_simulations():
    """``derg_design --verify N`` adds each saturation set's worst thrusts from N boundary
    starts to the JSON, within the limits for the shipped Crazyflie design (exit 0)."""
    out = subprocess.run([sys.executable, '-m', 'derg_ros.tools.derg_design',
                          str(ROOT / 'config' / 'crazyflie.yaml'), '--verify', '40'],
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)['verification']
    assert set(report) == {'trad_lyap', 'opt_lyap', 'opt_inv'}
    for row in report.values():
        assert row['starts'] > 10
        assert row['limit_min'] <= row['thrust_min'] <= row['thrust_max'] <= row['limit_max']


def test_derg_design_cli_prints_json():
    out = subprocess.run([sys.executable, '-m', 'derg_ros.tools.derg_design',
                          str(ROOT / 'config' / 'crazyflie.yaml'), '--json'],
                         capture_output=True, text=True, check=True, cwd=ROOT)
    data = json.loads(out.stdout)
    for key in ('P', 'P_T', 'gamma_trad', 'gamma_opt_lyap', 'gamma_opt_inv', 'gamma_agent'):
        assert key in data
    assert np.array(data['P']).shape == (6, 6)
    assert data['gamma_opt_inv'] > data['gamma_opt_lyap']


# The shipped offline design (issue 13): nodes load it instead of solving at start.

def _configs():
    from derg_ros.config.scenario import load_scenario
    from derg_ros.config.vehicle import load_vehicle_config
    from derg_ros.core.params import ErgParams
    out = [('crazyflie.yaml', *load_vehicle_config(ROOT / 'config' / 'crazyflie.yaml'),
            ErgParams())]
    for path in sorted((ROOT / 'config' / 'scenarios').glob('*.yaml')):
        sc = load_scenario(path)
        out.append((path.name, sc.vehicle, sc.gains, sc.erg))
    return out


def test_every_config_has_a_shipped_design_equal_to_the_solver():
    """A config changed without ``derg_design --write`` fails here, naming it."""
    from derg_ros.design.store import (
        design_from_record,
        design_inputs,
        inputs_hash,
        shipped_designs,
    )
    shipped = shipped_designs(ROOT / 'config' / 'design')
    for name, vehicle, gains, erg in _configs():
        key = inputs_hash(design_inputs(vehicle, gains, erg))
        assert key in shipped, f'{name}: no shipped design; run derg_design {name} --write'
        got, want = design_from_record(shipped[key][1]), design_erg(vehicle, gains, erg)
        np.testing.assert_allclose(got.p, want.p, rtol=1e-9, err_msg=name)
        np.testing.assert_allclose(got.p_t, want.p_t, rtol=1e-7, err_msg=name)
        for field in ('gamma_trad', 'gamma_opt_lyap', 'gamma_opt_inv', 'thrust_limits'):
            np.testing.assert_allclose(getattr(got, field), getattr(want, field), rtol=1e-7,
                                       err_msg=f'{name} {field}')
        assert got.gamma_agent == pytest.approx(want.gamma_agent, rel=1e-12)
        assert got.position_gain == pytest.approx(want.position_gain, rel=1e-12)


def test_a_shipped_design_needs_no_solver_and_a_missing_one_names_derg_design(monkeypatch):
    from dataclasses import replace

    from derg_ros.core.checks import ConfigError
    from derg_ros.design.store import offline_design
    name, vehicle, gains, erg = _configs()[0]
    monkeypatch.setitem(sys.modules, 'cvxpy', None)         # import cvxpy raises ImportError
    with pytest.raises(ImportError):
        design_erg(vehicle, gains, erg)
    shipped = offline_design(vehicle, gains, erg)           # no solver needed
    from derg_ros.design.store import designed_governor
    assert designed_governor(vehicle, gains, erg).design.to_json() == shipped.to_json()  # nodes'
    assert shipped.gamma_agent == pytest.approx(gamma_agent(erg.s_a, gains.k_p, gains.k_d,
                                                            erg.epsilon))
    with pytest.raises(ConfigError, match=r's_a=0\.333.*derg_design CONFIG --write'):
        offline_design(vehicle, gains, replace(erg, s_a=0.333))


def test_a_design_file_edited_by_hand_is_refused(tmp_path, crazyflie, erg_default):
    from derg_ros.core.checks import ConfigError
    from derg_ros.design.store import design_inputs, offline_design, shipped_designs, write_design
    vehicle, gains = crazyflie
    inputs = design_inputs(vehicle, gains, erg_default)
    write_design(tmp_path / 'mine.yaml', design_erg(vehicle, gains, erg_default), inputs,
                 source='test', check={})
    assert offline_design(vehicle, gains, erg_default, folder=tmp_path).p.shape == (6, 6)
    text = (tmp_path / 'mine.yaml').read_text().replace('k_p: 13.0', 'k_p: 14.0')
    (tmp_path / 'mine.yaml').write_text(text)
    with pytest.raises(ConfigError, match=r'mine\.yaml: inputs_hash does not match'):
        shipped_designs(tmp_path)
    (tmp_path / 'mine.yaml').write_text('design: [1, 2]\n')
    with pytest.raises(ConfigError, match=r'mine\.yaml: not a derg_design file'):
        shipped_designs(tmp_path)


def test_derg_design_write_ships_one_file_per_design(tmp_path):
    cmd = [sys.executable, '-m', 'derg_ros.tools.derg_design',
           str(ROOT / 'config' / 'crazyflie.yaml'),
           str(ROOT / 'config' / 'scenarios' / 'fig8.yaml'), '--write', '--out', str(tmp_path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert [p.name for p in tmp_path.iterdir()] == ['crazyflie.yaml']
    assert 'fig8.yaml: its design is shipped as' in proc.stdout
