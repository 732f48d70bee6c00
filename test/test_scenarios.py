"""The paper's single-agent experiments, Figs. 8-10, through the offline simulator."""

import numpy as np
import pytest
from conftest import run_scenario

from derg_ros.core.world import wall_clearance

pytestmark = [pytest.mark.integration, pytest.mark.slow]
STRATEGIES = ('trad_lyap', 'opt_lyap', 'opt_inv')


@pytest.mark.parametrize('dsm', STRATEGIES)
def test_fig8_motors_within_limits_and_the_reference_waits_outside_the_set(dsm):
    """U_j within the limits. Delta^s < 0 (the tilt overshooting the inner-loop bound after
    the reference froze, docs/certificate_holes.md) only ever holds the reference, and the
    state is back in the set well before the end."""
    scenario, result, summary = run_scenario('fig8', dsm)
    agent = summary['agents'][0]
    assert agent['u_min'] >= scenario.vehicle.motor_voltage_min
    assert agent['u_max'] <= scenario.vehicle.motor_voltage_max
    dsm_s = result.delta['dsm_s'][:, 0]
    assert np.all(result.delta['delta'][dsm_s < 0, 0] == 0.0)
    assert np.mean(dsm_s < 0) < 0.05, np.mean(dsm_s < 0)
    assert np.all(dsm_s[result.t > result.t[-1] - 5.0] >= 0.0)
    assert np.all(result.delta['delta'] >= 0.0)
    assert not agent['unstable']
    assert agent['final_error'] < 0.01


def test_fig8_strategy_ordering():
    rows = {d: run_scenario('fig8', d)[2]['agents'][0] for d in STRATEGIES}
    peaks = [rows[d]['peak_speed'] for d in STRATEGIES]
    assert peaks[0] < peaks[1] < peaks[2]
    # Paper: Trad Lyap about 0.87 m/s, Opt Inv 2.4 m/s (ratio 2.76).
    assert rows['trad_lyap']['peak_speed'] == pytest.approx(0.87, abs=0.05)
    assert 2.0 < rows['opt_inv']['peak_speed'] / rows['trad_lyap']['peak_speed'] < 3.5
    assert rows['trad_lyap']['settling_time'] > rows['opt_lyap']['settling_time']
    assert rows['trad_lyap']['settling_time'] > rows['opt_inv']['settling_time']
    # Time to reach the 2% band: Trad Lyap is the slowest on every segment. Opt Inv is the
    # fastest on the climb; on the descent its tilt bound (the certified set's inner-loop
    # part) makes it slower than Opt Lyap (4.26 s against 2.83 s; paper's DSMs alone:
    # 2.28 s; docs/certificate_holes.md).
    for seg in range(2):
        reach = [rows[d]['reach_times'][seg] for d in STRATEGIES]
        assert reach[0] > max(reach[1], reach[2])
    assert rows['opt_inv']['reach_times'][0] < rows['opt_lyap']['reach_times'][0]


def test_fig8_without_governor_saturates_and_is_lost():
    scenario, _, summary = run_scenario('fig8', governor=False)
    agent = summary['agents'][0]
    assert agent['u_max'] > scenario.vehicle.motor_voltage_max
    assert agent['saturated_fraction'] > 0.5
    assert agent['unstable'] and not agent['recovered']


def test_fig9_yaw_steps_need_the_yaw_erg():
    scenario, _, without = run_scenario('fig9', yaw_erg=False)
    assert without['agents'][0]['u_max'] > scenario.vehicle.motor_voltage_max
    _, result, with_erg = run_scenario('fig9', yaw_erg=True)
    agent = with_erg['agents'][0]
    assert scenario.vehicle.motor_voltage_min <= agent['u_min']
    assert agent['u_max'] <= scenario.vehicle.motor_voltage_max
    assert not agent['unstable']
    # psi^v turns towards 270 deg at the DSM-limited rate (no wrap: a full turn is asked),
    # then back to -90 deg. The certified set bounds the yaw rate at 0.3 rad/s, so the
    # first leg turns about 74 deg before the goal reverses (the paper's DSM (56) alone:
    # past 120 deg).
    yaw_v = np.rad2deg(result.v[:, 0, 3])
    turning = (result.t > 1.0) & (result.t < 6.0)
    assert np.all(np.diff(yaw_v[turning]) >= -1e-9)
    assert yaw_v.max() > -90.0 + 45.0
    assert np.abs(result.x[:, 0, 11]).max() < 2 * scenario.erg.attitude_set.yaw_rate
    assert yaw_v[-1] == pytest.approx(-90.0, abs=1.0)


def test_fig10_walls_never_touched_and_inadmissible_goal_ends_at_margin():
    scenario, result, summary = run_scenario('fig10')
    agent = summary['agents'][0]
    radius = scenario.vehicle.radius
    clearance = wall_clearance(result.x[:, 0, :3], scenario.world, radius)
    assert clearance.min() >= 0.0
    assert agent['min_wall_clearance'] >= 0.0
    assert agent['u_max'] <= scenario.vehicle.motor_voltage_max
    # The admissible last waypoint [4, 1, 1] is reached (the wall at x = 4.8 lies within
    # the influence margin, which shifts the NF's fixed point by < eta).
    assert agent['final_error'] < scenario.erg.eta
    # Waypoint 1, [1.5, -2.5, 1.5], is beyond the y wall: p^v comes to rest on its margin,
    # at most about eta from the nearest admissible point.
    h_v = wall_clearance(result.v[:, 0, :3], scenario.world, radius)
    assert h_v.min() >= scenario.erg.walls.delta - 1e-9
    end_1 = np.searchsorted(result.t, 10.0) - 1
    assert h_v[end_1, 1] <= scenario.erg.walls.delta + 2 * scenario.erg.eta
    assert abs(result.v[end_1, 0, 0] - 1.5) < 0.1
    # Waypoint 2, [5.5, -2.5, 1.5], is beyond the corner. The paper's linear repulsions (29)
    # balance a diagonal attraction where each equals cos 45 deg: p^v rests inside the room
    # at h = zeta - (zeta - delta) / sqrt(2) from both walls (a limit of the NF; see
    # docs/paper_and_choices.md).
    end_2 = np.searchsorted(result.t, 20.0) - 1
    tuning = scenario.erg.walls
    expected = tuning.zeta - (tuning.zeta - tuning.delta) / np.sqrt(2.0)
    np.testing.assert_allclose(h_v[end_2], expected, atol=0.02)
