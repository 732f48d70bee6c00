"""Real Crazyflies: the CRTP constants against cflib's, the compressed state against its
inverse, Crazyswarm2's crazyflies.yaml, the supervisor's rules, and the virtual Crazyflie
driven through real cflib over UDP on loopback (connect, log, parameters, setpoints, link
loss, emergency stop, battery)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from derg_ros.config.files import resolve_config
from derg_ros.config.scenario import load_scenario
from derg_ros.core.checks import ConfigError
from derg_ros.core.model import hover_state
from derg_ros.core.rotation import quaternion_from_euler
from derg_ros.crazyflie import crtp
from derg_ros.crazyflie.onboard import (
    PSC_PARAMS,
    STATE_LOG,
    STATUS_LOG,
    gain_mismatches,
    log_values,
    psc_parameters,
    state_of_log,
)
from derg_ros.crazyflie.supervision import BATTERY_WINDOW, FleetSupervisor, close_start_pairs
from derg_ros.crazyflie.swarm_config import Drone, load_swarm
from derg_ros.crazyflie.virtual import VirtualFleet

cflib = pytest.importorskip('cflib')

FIG13 = load_scenario(resolve_config('scenarios/fig13.yaml'))


# ------------------------------------------------------------------ the wire format
def test_the_protocol_numbers_are_cflibs():
    from cflib.crazyflie import commander, log, param, platformservice, supervisor, toc
    from cflib.crazyflie.log import LogTocElement
    from cflib.crazyflie.param import ParamTocElement
    from cflib.crtp.crtpstack import CRTPPacket, CRTPPort

    assert (crtp.PARAM, crtp.COMMANDER, crtp.MEM, crtp.LOGGING, crtp.LOCALIZATION,
            crtp.COMMANDER_GENERIC, crtp.SUPERVISOR, crtp.PLATFORM, crtp.LINKCTRL) == (
        CRTPPort.PARAM, CRTPPort.COMMANDER, CRTPPort.MEM, CRTPPort.LOGGING,
        CRTPPort.LOCALIZATION, CRTPPort.COMMANDER_GENERIC, CRTPPort.SUPERVISOR,
        CRTPPort.PLATFORM, CRTPPort.LINKCTRL)
    assert {code: fmt for code, fmt in crtp.LOG_TYPES.values()} == {
        code: fmt for code, (_, fmt, _) in LogTocElement.types.items()}
    assert all(ParamTocElement.types[code] == (name, fmt)
               for name, (code, fmt) in crtp.PARAM_TYPES.items())
    assert (crtp.TOC_ITEM_V2, crtp.TOC_INFO_V2) == (toc.CMD_TOC_ITEM_V2, toc.CMD_TOC_INFO_V2)
    assert (crtp.LOG_CREATE_V2, crtp.LOG_APPEND_V2, crtp.LOG_DELETE, crtp.LOG_START,
            crtp.LOG_STOP, crtp.LOG_RESET) == (log.CMD_CREATE_BLOCK_V2,
                                               log.CMD_APPEND_BLOCK_V2, log.CMD_DELETE_BLOCK,
                                               log.CMD_START_LOGGING, log.CMD_STOP_LOGGING,
                                               log.CMD_RESET_LOGGING)
    assert (crtp.PARAM_READ, crtp.PARAM_WRITE) == (param.READ_CHANNEL, param.WRITE_CHANNEL)
    assert (crtp.TYPE_STOP, crtp.TYPE_POSITION) == (commander.TYPE_STOP,
                                                    commander.TYPE_POSITION)
    assert (crtp.GET_STATE_BITFIELD, crtp.ARM_SYSTEM, crtp.EMERGENCY_STOP) == (
        supervisor.CMD_GET_STATE_BITFIELD, supervisor.CMD_ARM_SYSTEM,
        supervisor.CMD_EMERGENCY_STOP)
    assert (crtp.IS_ARMED, crtp.IS_FLYING, crtp.IS_LOCKED) == (
        supervisor.BIT_IS_ARMED, supervisor.BIT_IS_FLYING, supervisor.BIT_IS_LOCKED)
    assert crtp.VERSION_COMMAND == platformservice.VERSION_COMMAND
    pk = CRTPPacket()
    pk.set_header(CRTPPort.LOGGING, 2)
    assert crtp.header(CRTPPort.LOGGING, 2) == pk.header
    assert crtp.port_channel(pk.header) == (CRTPPort.LOGGING, 2)


def test_the_identity_quaternion_compresses_to_its_largest_index_alone():
    assert crtp.quat_compress((0.0, 0.0, 0.0, 1.0)) == 3 << 30    # the rest: zeros
    assert crtp.quat_decompress(3 << 30) == (0.0, 0.0, 0.0, 1.0)
    # -q is the same rotation: the largest is made positive (the zeros keep a sign bit, as
    # the firmware's do)
    assert crtp.quat_decompress(crtp.quat_compress((0.0, 0.0, 0.0, -1.0))) == (0, 0, 0, 1)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda q: sum(c * c for c in q) > 1e-3))
def test_a_compressed_quaternion_is_the_same_rotation_to_nine_bits(q):
    q = np.array(q) / np.linalg.norm(q)
    back = np.array(crtp.quat_decompress(crtp.quat_compress(tuple(q))))
    # the same rotation, to the resolution of 9 bits over 1/sqrt(2) (half a step each)
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 2.5e-3


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-20.0, 20.0), min_size=3, max_size=3),
       st.lists(st.floats(-1.3, 1.3), min_size=2, max_size=2), st.floats(-3.1, 3.1),
       st.lists(st.floats(-20.0, 20.0), min_size=6, max_size=6))
def test_the_state_block_gives_back_the_state_to_its_resolution(p, tilt, yaw, rates):
    x = hover_state(np.array(p), yaw)
    x[3:5], x[6:9], x[9:12] = tilt, rates[:3], rates[3:]
    back = state_of_log(log_values(x))
    np.testing.assert_allclose(back[:3], x[:3], atol=0.5e-3 + 1e-9)        # mm
    np.testing.assert_allclose(back[6:12], x[6:12], atol=0.5e-3 + 1e-9)    # mm/s, mrad/s
    q, q_back = (np.array(quaternion_from_euler(*v[3:6])) for v in (x, back))
    assert min(np.abs(q - q_back).max(), np.abs(q + q_back).max()) < 2.5e-3


def test_the_state_block_fits_one_packet_and_refuses_what_is_missing():
    sizes = {name: __import__('struct').calcsize(fmt) for name, (_, fmt) in
             crtp.LOG_TYPES.items()}
    assert sum(sizes[kind] for _, kind in STATE_LOG) == 22
    assert 4 + sum(sizes[kind] for _, kind in STATE_LOG) <= crtp.MAX_DATA
    assert 4 + sum(sizes[kind] for _, kind in STATUS_LOG) <= crtp.MAX_DATA
    values = log_values(hover_state(np.zeros(3)))
    del values['stateEstimateZ.quat']
    with pytest.raises(ValueError, match='stateEstimateZ.quat'):
        state_of_log(values)


def test_the_gains_on_board_are_checked_one_by_one():
    want = psc_parameters(FIG13.vehicle, FIG13.gains)
    assert tuple(want) == PSC_PARAMS
    assert want['dergPsc.kp'] == FIG13.gains.k_p
    assert want['dergPsc.mass'] == FIG13.vehicle.mass
    on_board = {k: str(np.float32(v)) for k, v in want.items()}    # as cflib reads them
    assert gain_mismatches(on_board, FIG13.vehicle, FIG13.gains) == []
    on_board['dergPsc.kd'] = str(2 * want['dergPsc.kd'])
    del on_board['dergPsc.kT']
    lines = gain_mismatches(on_board, FIG13.vehicle, FIG13.gains)
    assert len(lines) == 2
    assert lines[0].startswith('dergPsc.kd: ') and 'in the design' in lines[0]
    assert lines[1].startswith('dergPsc.kT: not on the drone')


# ------------------------------------------------------------------ crazyflies.yaml
SWARM = """
robots:
  cf1:
    enabled: true
    uri: {uri1}
    initial_position: [-1.2, -0.9, 0.0]
    type: cf21
    firmware_params:
      stabilizer: {{controller: 2}}
  cf2:
    enabled: true
    uri: {uri2}
    initial_position: [0.0, -0.9, 0.0]
    type: cf21
  C23:
    enabled: false
    uri: radio://0/80/2M/E7E7E7E717
    initial_position: [0.0, 0.0, 0.0]
    type: cf21
robot_types:
  cf21:
    motion_capture:
      enabled: true
      marker: default_single_marker
      dynamics: default
    big_quad: false
    battery:
      voltage_warning: 3.8
      voltage_critical: 3.7
    firmware_params:
      stabilizer: {{estimator: 2, controller: 1}}
all:
  firmware_logging:
    enabled: true
    default_topics:
      pose: {{frequency: 10}}
  firmware_params:
    commander: {{enHighLevel: 1}}
    stabilizer: {{estimator: 1}}
  broadcasts: {{num_repeats: 15, delay_between_repeats_ms: 1}}
"""


def write_swarm(tmp_path: Path, uri1: str = 'udp://127.0.0.1:19850',
                uri2: str = 'udp://127.0.0.1:19851', text: str = SWARM) -> Path:
    path = tmp_path / 'crazyflies.yaml'
    path.write_text(text.format(uri1=uri1, uri2=uri2))
    return path


def test_crazyswarm2s_file_reads_with_its_battery_mocap_and_layered_params(tmp_path):
    drones = load_swarm(write_swarm(tmp_path))
    assert [d.name for d in drones] == ['cf1', 'cf2']          # C23 is disabled
    cf1 = drones[0]
    assert cf1.agent_id == 1 and cf1.mocap
    assert (cf1.voltage_warning, cf1.voltage_critical) == (3.8, 3.7)
    np.testing.assert_array_equal(cf1.initial_position, [-1.2, -0.9, 0.0])
    # all < type < robot
    assert cf1.firmware_params == {'commander.enHighLevel': 1.0, 'stabilizer.estimator': 2.0,
                                   'stabilizer.controller': 2.0}
    assert drones[1].firmware_params['stabilizer.controller'] == 1.0


@pytest.mark.parametrize('edit, message', [
    (('cf2:', 'drone2:'), 'an agent is named cf<id>'),
    (('uri: {uri2}', 'uri: bluetooth://x'), 'expected a cflib URI'),
    (('uri: {uri2}', 'uri: {uri1}'), 'used by more than one robot'),
    (('    type: cf21\n  C23', '    type: cf22\n  C23'), "'cf22' is not in robot_types"),
    (('voltage_critical: 3.7', 'voltage_critical: 3.9'), 'voltage_warning: must be >= 3.9'),
    (('initial_position: [0.0, -0.9, 0.0]', 'initial_position: [0.0, .nan, 0.0]'),
     'must be finite'),
])
def test_a_swarm_file_the_bridge_cannot_fly_is_refused_by_its_field(tmp_path, edit, message):
    with pytest.raises(ConfigError, match=message.replace('[', r'\[')):
        load_swarm(write_swarm(tmp_path, text=SWARM.replace(*edit)))


def test_the_shipped_virtual_fig13_swarm_is_the_scenarios_agents():
    drones = load_swarm(resolve_config('crazyflies/virtual_fig13.yaml'))
    assert [d.agent_id for d in drones] == [a.id for a in FIG13.agents]
    for d, a in zip(drones, FIG13.agents):
        np.testing.assert_allclose(d.initial_position[:2], a.start[:2])
        assert d.initial_position[2] == 0.0


# ------------------------------------------------------------------ the supervisor's rules
def supervisor(n: int = 2, **kwargs) -> FleetSupervisor:
    starts = np.array([[a.start[0], a.start[1], a.start[2], 0.0] for a in FIG13.agents[:n]])
    return FleetSupervisor(starts, warnings=[3.4] * n, criticals=[3.2] * n,
                           **{'takeoff_speed': 0.5, 'land_speed': 0.25, 'link_timeout': 0.1,
                              'radio_period': 0.01, **kwargs})


def fly_to_starts(sv: FleetSupervisor, t: float = 0.0) -> float:
    """States at rest on the floor beneath each start, then at each setpoint, until the
    flight starts; returns the time."""
    for k, d in enumerate(sv.drones):
        sv.on_state(k, hover_state(np.array([*d.start[:2], 0.0])), t)
    for _ in range(1000):
        commands = sv.commands(t)
        for k, _, v in commands:
            sv.on_state(k, hover_state(v[:3], v[3]), t)
        if sv.phase == 'flying':
            return t
        t += sv.period
    raise AssertionError('never took off')


def test_the_takeoff_flies_at_its_speed_and_gives_no_odometry_before_all_arrive():
    sv = supervisor()
    for k, d in enumerate(sv.drones):
        assert not sv.on_state(k, hover_state(np.array([*d.start[:2], 0.0])), 0.0)
    first = dict((k, v) for k, _, v in sv.commands(0.0))
    for k, d in enumerate(sv.drones):                  # still on the floor, link alive
        sv.on_state(k, hover_state(np.array([*d.start[:2], 0.0])), 0.4)
    later = dict((k, v) for k, _, v in sv.commands(0.4))
    assert sv.phase == 'takeoff'
    assert later[0][2] - first[0][2] == pytest.approx(0.5 * 0.4)       # z at 0.5 m/s
    t = fly_to_starts(sv, 0.5)
    assert t == pytest.approx(1.0, abs=0.02)          # 0.5 m at 0.5 m/s, from t = 0
    assert all(d.state == 'flying' for d in sv.drones)
    assert sv.on_state(0, hover_state(sv.drones[0].start[:3]), t)      # now it may


def test_a_lost_link_holds_every_agent_and_a_long_loss_marks_the_drone_lost():
    sv = supervisor()
    t = fly_to_starts(sv)
    for k, d in enumerate(sv.drones):
        sv.on_state(k, hover_state(d.start[:3]), t)
    sv.on_state(1, hover_state(sv.drones[1].start[:3]), t + 0.2)       # drone 0 silent
    sv.commands(t + 0.2)
    assert sv.phase == 'holding'
    assert not sv.odometry_allowed(0) and not sv.odometry_allowed(1)
    held = dict((k, v) for k, _, v in sv.commands(t + 0.2))
    assert 0 not in held and 1 in held                  # the connected one keeps its setpoint
    sv.on_state(0, hover_state(sv.drones[0].start[:3]), t + 0.3)       # back within 0.5 s
    sv.on_state(1, hover_state(sv.drones[1].start[:3]), t + 0.3)
    sv.commands(t + 0.3)
    assert sv.phase == 'flying'
    sv.on_state(1, hover_state(sv.drones[1].start[:3]), t + 1.0)       # drone 0 gone 0.7 s
    sv.commands(t + 1.0)
    assert sv.drones[0].state == 'lost' and sv.phase == 'holding'
    sv.on_state(0, hover_state(sv.drones[0].start[:3]), t + 1.1)
    sv.commands(t + 1.1)
    assert sv.phase == 'holding'                        # a lost drone is not trusted again


def settle(sv: FleetSupervisor, t: float, ticks: int) -> float:
    """``ticks`` radio ticks of drones that track their setpoints at once; the time."""
    for _ in range(ticks):
        for k, what, v in sv.commands(t):
            if what == 'position':
                sv.on_state(k, hover_state(v[:3], v[3]), t)
        t += sv.period
    return t


def test_a_low_battery_lands_that_drone_alone_and_a_critical_one_stops_it():
    sv = supervisor(3)
    t = fly_to_starts(sv)
    away = sv.drones[0].start + np.array([0.4, 0.3, 0.7, 0.0])    # where its agent flew it
    sv.on_reference(0, away)
    sv.on_state(0, hover_state(away[:3]), t)
    for _ in range(BATTERY_WINDOW):
        sv.on_battery(0, 3.35, t)
        sv.on_battery(1, 3.1, t)
        sv.on_battery(2, 3.9, t)
    assert [d.state for d in sv.drones] == ['returning', 'stopped', 'flying']
    assert sv.phase == 'flying' and sv.odometry_allowed(2)
    assert sv.odometry_allowed(0)                  # governed on its way back
    commands = {(k, what): v for k, what, v in sv.commands(t)}
    assert commands[(1, 'emergency')] is None
    np.testing.assert_array_equal(commands[(0, 'goal')], sv.drones[0].start)
    np.testing.assert_array_equal(commands[(0, 'position')], away)   # its agent's p^v
    assert (1, 'emergency') not in {(k, w) for k, w, _ in sv.commands(t)}    # sent once
    assert (0, 'goal') not in {(k, w) for k, w, _ in sv.commands(t)}         # told once
    sv.on_reference(0, sv.drones[0].start)         # its agent brings it back
    sv.on_state(0, hover_state(sv.drones[0].start[:3]), t)
    sv.commands(t)
    assert sv.drones[0].state == 'landing' and not sv.odometry_allowed(0)
    z0 = sv.drones[0].setpoint[2]
    t = settle(sv, t, int(z0 / (0.25 * 0.01)) + 2)
    assert sv.drones[0].state == 'stopped' and sv.drones[0].x[2] < 0.05
    np.testing.assert_allclose(sv.drones[0].x[:2], sv.drones[0].start[:2])   # straight down


def test_the_operators_land_governs_every_drone_back_then_all_descend_together():
    sv = supervisor(3)
    t = fly_to_starts(sv)
    for k, d in enumerate(sv.drones):              # flown elsewhere by their agents
        elsewhere = d.start + np.array([0.3 * k, -0.2, 1.0, 0.0])
        sv.on_reference(k, elsewhere)
        sv.on_state(k, hover_state(elsewhere[:3]), t)
    sv.land_all('operator')
    assert sv.phase == 'returning' and all(d.state == 'returning' for d in sv.drones)
    goals = {k: v for k, what, v in sv.commands(t) if what == 'goal'}
    assert sorted(goals) == [0, 1, 2]
    assert all(sv.odometry_allowed(k) for k in range(3))
    for k in (0, 1):                               # two back, the third still on its way
        sv.on_reference(k, sv.drones[k].start)
        sv.on_state(k, hover_state(sv.drones[k].start[:3]), t)
    sv.commands(t)
    assert sv.phase == 'returning' and [d.state for d in sv.drones] == ['returning'] * 3
    sv.on_reference(2, sv.drones[2].start)
    sv.on_state(2, hover_state(sv.drones[2].start[:3]), t)
    sv.commands(t)
    assert sv.phase == 'landing' and all(d.state == 'landing' for d in sv.drones)
    assert not any(sv.odometry_allowed(k) for k in range(3))
    t = settle(sv, t, int(0.5 / (0.25 * 0.01)) + 2)
    assert sv.landed
    for d in sv.drones:
        np.testing.assert_allclose(d.x[:2], d.start[:2])


def test_a_drone_not_back_in_time_descends_where_it_is():
    sv = supervisor(2, return_timeout=2.0)
    t = fly_to_starts(sv)
    stuck = sv.drones[1].start + np.array([0.5, 0.0, 0.5, 0.0])
    sv.on_reference(1, stuck)
    sv.on_state(1, hover_state(stuck[:3]), t)
    sv.land_all('operator')
    sv.commands(t)
    for at in (t + 1.0, t + 2.5):                  # drone 0 back, drone 1 stuck (linked)
        sv.on_state(0, hover_state(sv.drones[0].start[:3]), at)
        sv.on_state(1, hover_state(stuck[:3]), at)
        if at == t + 1.0:
            sv.commands(at)
            assert sv.phase == 'returning'
            sv.events.clear()
    sv.commands(t + 2.5)
    assert sv.phase == 'landing'
    assert any('not back at its start pose after 2 s' in e for _, e in sv.events)
    np.testing.assert_allclose(sv.drones[1].setpoint[:2], stuck[:2])   # from where it is


def test_a_land_during_a_hold_waits_for_the_links_then_returns_governed():
    sv = supervisor(2, return_timeout=2.0)
    t = fly_to_starts(sv)
    starts = [d.start[:3] for d in sv.drones]
    sv.on_state(1, hover_state(starts[1]), t + 0.2)            # drone 0 silent: a hold
    sv.commands(t + 0.2)
    assert sv.phase == 'holding'
    sv.land_all('operator')
    assert sv.phase == 'holding' and all(d.state == 'returning' for d in sv.drones)
    assert 'goal' not in {w for _, w, _ in sv.commands(t + 0.25)}    # no agent governs yet
    for k in (0, 1):                                           # the link is back
        sv.on_state(k, hover_state(starts[k] + [0.3, 0.0, 0.5]), t + 0.3)
    goals = {k for k, w, _ in sv.commands(t + 0.3) if w == 'goal'}
    assert sv.phase == 'returning' and goals == {0, 1}
    assert sv.odometry_allowed(0) and sv.odometry_allowed(1)


def test_a_land_during_a_hold_that_never_ends_descends_after_the_timeout():
    sv = supervisor(2, return_timeout=2.0)
    t = fly_to_starts(sv)
    for at in (t + 0.2, t + 1.0, t + 3.5):                     # drone 0 silent for good
        sv.on_state(1, hover_state(sv.drones[1].start[:3]), at)
        sv.commands(at)
        if at == t + 0.2:
            sv.land_all('operator')
    assert sv.phase == 'landing'
    assert any('links not back 2 s after the land' in e for _, e in sv.events)


def test_a_land_during_the_take_off_descends_at_once():
    sv = supervisor()
    for k, d in enumerate(sv.drones):
        sv.on_state(k, hover_state(np.array([*d.start[:2], 0.0])), 0.0)
    sv.commands(0.0)
    sv.land_all('operator')
    assert sv.phase == 'landing' and all(d.state == 'landing' for d in sv.drones)
    assert 'goal' not in {what for _, what, _ in sv.commands(0.01)}


def test_start_poses_closer_than_two_radii_are_named():
    starts = np.array([[0.0, 0.0, 0.5], [0.25, 0.0, 1.5], [1.0, 0.0, 0.5]])
    assert close_start_pairs(starts, 0.15) == [(0, 1, pytest.approx(0.25))]
    fig13 = np.array([a.start for a in FIG13.agents])
    assert close_start_pairs(fig13, FIG13.vehicle.radius) == []


def test_the_operator_lands_or_stops_every_drone():
    sv = supervisor()
    fly_to_starts(sv)
    sv.land_all('operator')
    assert sv.phase == 'returning' and all(d.state == 'returning' for d in sv.drones)
    sv.stop_all('emergency')
    assert {what for _, what, _ in sv.commands(10.0)} == {'emergency'}


# ------------------------------------------------------------------ the virtual Crazyflie
@pytest.fixture
def fleet(tmp_path, request):
    """Two virtual drones on loopback ports the system chose, flying in a thread; the
    swarm file naming them is ``fleet.swarm_file``."""
    options = getattr(request, 'param', {})
    drones = [Drone(agent_id=i, name=f'cf{i}', uri='udp://127.0.0.1:0',
                    initial_position=np.array([a.start[0], a.start[1], 0.0]), type='cf21',
                    mocap=False, voltage_warning=3.4, voltage_critical=3.2)
              for i, a in zip((1, 2), FIG13.agents)]
    f = VirtualFleet(drones, vehicle=FIG13.vehicle, gains=FIG13.gains, world=FIG13.world,
                     **options)
    f.compile()
    uris = f.bind()
    f.swarm_file = write_swarm(tmp_path, *uris, text=SWARM.replace(
        'voltage_warning: 3.8', 'voltage_warning: 3.4').replace('voltage_critical: 3.7',
                                                                'voltage_critical: 3.2'))
    f.uris = uris
    thread = threading.Thread(target=f.run, daemon=True)
    thread.start()
    yield f
    f.stop_event.set()
    thread.join(2.0)
    f.close()


def connected(uri: str):
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    cflib.crtp.init_drivers()
    return SyncCrazyflie(uri, cf=Crazyflie(rw_cache=None))


def start_log(cf, name: str, variables, period_ms: int, sink) -> None:
    """A cflib log block of ``variables`` at ``period_ms``, each packet's values to
    ``sink``."""
    from cflib.crazyflie.log import LogConfig

    config = LogConfig(name, period_in_ms=period_ms)
    for var, kind in variables:
        config.add_variable(var, kind)
    config.data_received_cb.add_callback(lambda ts, data, c: sink(data))
    cf.log.add_config(config)
    config.start()


def wait_for(condition, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def test_cflib_connects_and_reads_the_tocs_and_the_on_board_gains(fleet):
    with connected(fleet.uris[0]) as scf:
        cf = scf.cf
        assert cf.platform.get_protocol_version() == crtp.PROTOCOL_VERSION
        names = {f'{g}.{n}' for g, group in cf.log.toc.toc.items() for n in group}
        assert names == {name for name, _ in STATE_LOG + STATUS_LOG}
        for name, value in psc_parameters(FIG13.vehicle, FIG13.gains).items():
            assert float(cf.param.get_value(name)) == pytest.approx(value, rel=1e-6)


def test_logged_state_and_position_setpoints_fly_the_virtual_drone(fleet):
    got: list[dict] = []
    with connected(fleet.uris[0]) as scf:
        cf = scf.cf
        start_log(cf, 'state', STATE_LOG, 10, got.append)
        assert wait_for(lambda: len(got) > 5)
        assert state_of_log(got[-1])[2] == 0.0                 # on the floor, not armed
        target = [-1.2, -0.9, 0.6]
        for _ in range(50):                                    # unarmed: nothing moves
            cf.commander.send_position_setpoint(*target, 0.0)
            time.sleep(0.01)
        assert state_of_log(got[-1])[2] == 0.0
        cf.supervisor.send_arming_request(True)
        for _ in range(400):
            cf.commander.send_position_setpoint(*target, 0.0)
            time.sleep(0.01)
        x = state_of_log(got[-1])
        np.testing.assert_allclose(x[:3], target, atol=0.02)
        n = len(got)
        time.sleep(1.0)
        assert 60 <= len(got) - n <= 110                       # 100 Hz, on a loaded machine
        cf.supervisor.send_emergency_stop()
        assert wait_for(lambda: fleet.firmware[0].locked and not fleet.firmware[0].motors_on)
        assert wait_for(lambda: state_of_log(got[-1])[2] == 0.0, 2.0)   # it fell
        cf.supervisor.send_arming_request(True)                # locked: no re-arm
        time.sleep(0.1)
        assert not fleet.firmware[0].armed


def test_the_commander_watchdog_stops_the_motors_after_its_timeout(fleet):
    with connected(fleet.uris[1]) as scf:
        cf = scf.cf
        cf.supervisor.send_arming_request(True)
        for _ in range(100):
            cf.commander.send_position_setpoint(0.0, -0.9, 0.5, 0.0)
            time.sleep(0.01)
        assert fleet.firmware[1].motors_on
        stopped = time.monotonic()
        assert wait_for(lambda: not fleet.firmware[1].motors_on, 4.0)
        assert time.monotonic() - stopped >= crtp.COMMANDER_WDT_SHUTDOWN - 0.3


@pytest.mark.parametrize('fleet', [{'cuts': {'cf1': (0.0, 1e9)}}], indirect=True)
def test_a_cut_link_answers_nothing(fleet):
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    cflib.crtp.init_drivers()
    cf = Crazyflie(rw_cache=None)
    done = threading.Event()
    cf.fully_connected.add_callback(lambda uri: done.set())
    cf.open_link(fleet.uris[0])
    try:
        assert not done.wait(2.0)
    finally:
        cf.close_link()
    assert fleet.packets_in[0] == 0


@pytest.mark.parametrize('fleet', [{'battery': 3.6, 'drain': 0.5}], indirect=True)
def test_the_battery_drains_in_flight_only(fleet):
    got: list[float] = []
    with connected(fleet.uris[0]) as scf:
        cf = scf.cf
        start_log(cf, 'status', STATUS_LOG, 100, lambda data: got.append(data['pm.vbat']))
        time.sleep(0.5)
        assert got and got[-1] == pytest.approx(3.6)           # on the floor: no drain
        cf.supervisor.send_arming_request(True)
        for _ in range(100):
            cf.commander.send_position_setpoint(-1.2, -0.9, 0.5, 0.0)
            time.sleep(0.01)
        assert got[-1] == pytest.approx(3.6 - 0.5 * fleet.firmware[0].flight_time, abs=0.06)
        assert got[-1] < 3.56


def test_the_fleet_reports_what_it_flew():
    drones = load_swarm(resolve_config('crazyflies/virtual_fig13.yaml'))
    f = VirtualFleet(drones, vehicle=FIG13.vehicle, gains=FIG13.gains, world=FIG13.world)
    f.step()
    report = f.report()
    assert report['min_pair_distance'] == pytest.approx(1.0, abs=1e-9)    # the floor spacing
    assert not report['collision'] and set(report['drones']) == {d.name for d in drones}
    f.x[1, :3] = f.x[0, :3] + [0.1, 0.0, 0.0]           # closer than 2 R_a = 0.16 m
    f.step()
    report = f.report()
    assert report['min_pair_distance'] == pytest.approx(0.1, abs=1e-6)
    assert report['collision'] and not report['wall_hit']


# ------------------------------------------------------------------ crazyflie_bridge
def make_bridge(swarm_file: Path, **params):
    """crazyflie_bridge in-process on fig13 (it connects, checks and takes off in its
    constructor), its odometry captured and its p^v readers handed in."""
    from harness import Capture, FakeStream
    from rclpy.parameter import Parameter

    from derg_ros.nodes.crazyflie_bridge import CrazyflieBridge
    node = CrazyflieBridge([Parameter('config', value=str(swarm_file)),
                            Parameter('scenario', value=str(resolve_config(
                                'scenarios/fig13.yaml')))]
                           + [Parameter(k, value=v) for k, v in params.items()])
    node.odom_pub = [Capture() for _ in node.ids]
    node.pv_in = [FakeStream() for _ in node.ids]
    node.mocap_in = {k: FakeStream() for k in node.mocap_in}
    return node


def odometry_state(data: bytes) -> np.ndarray:
    from derg_msgs_py.fixed_layout import odometry_codec
    from derg_msgs_py.stream_codecs import decode_odometry
    return decode_odometry(data, odometry_codec('cf1'))[0]


@pytest.mark.ros
@pytest.mark.slow
def test_the_bridge_takes_off_then_flies_each_agents_pv_and_stops_on_the_service(ros,
                                                                                   fleet):
    from std_srvs.srv import Trigger

    from derg_msgs_py.stream_codecs import reference_values

    bridge = make_bridge(fleet.swarm_file)
    try:
        assert bridge.supervisor.phase == 'flying'         # the take-off ends before ready
        for k, a in enumerate(FIG13.agents[:2]):
            np.testing.assert_allclose(fleet.x[k, :3], a.start, atol=0.03)
        assert wait_for(lambda: all(len(c.sent) > 20 for c in bridge.odom_pub), 3.0)
        n = [len(c.sent) for c in bridge.odom_pub]
        time.sleep(1.0)
        rates = [len(c.sent) - m for c, m in zip(bridge.odom_pub, n)]
        assert all(60 <= r <= 110 for r in rates), rates        # the state block's 100 Hz
        x = odometry_state(bridge.odom_pub[0].sent[-1])
        np.testing.assert_allclose(x[:3], fleet.x[0, :3], atol=0.01)
        # the agent's p^v, moved within the speed bound, is flown
        start = np.array([*FIG13.agents[0].start, 0.0])
        for j in range(150):
            v = start + [0.0, 0.0, 0.1 * min(1.0, j / 100), 0.0]
            bridge.pv_in[0].put(bridge.pv_codec.encode(reference_values(v),
                                                        bridge.now_s()))
            time.sleep(0.01)
        assert wait_for(lambda: abs(fleet.x[0, 2] - (start[2] + 0.1)) < 0.02, 3.0)
        # a p^v inside a wall's margin (or any implausible one) is refused, the last held
        bridge.pv_in[0].put(bridge.pv_codec.encode(reference_values(
            np.array([9.0, 0.0, 0.6, 0.0])), bridge.now_s()))
        time.sleep(0.3)
        assert fleet.x[0, 0] == pytest.approx(start[0], abs=0.02)
        assert bridge.setpoint_rates()[0] > 60
        # a motion-capture pose goes to the drone's estimator; a non-finite one does not
        assert sorted(bridge.mocap_in) == [0, 1]          # the type has motion_capture
        before = fleet.firmware[0].ext_poses
        bridge.mocap_in[0].put(bridge.pv_codec.encode(reference_values(start), 0.0))
        assert wait_for(lambda: fleet.firmware[0].ext_poses == before + 1, 1.0)
        bridge.mocap_in[0].put(bridge.pv_codec.encode(np.array(
            [np.nan, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0]), 0.0))
        time.sleep(0.1)
        assert fleet.firmware[0].ext_poses == before + 1
        response = bridge.on_emergency_stop(Trigger.Request(), Trigger.Response())
        assert response.success
        assert wait_for(lambda: all(f.locked and not f.motors_on for f in fleet.firmware))
    finally:
        bridge.destroy_node()


@pytest.mark.ros
@pytest.mark.slow
def test_a_cut_link_stops_every_drones_odometry_so_every_agent_holds(ros, fleet):
    """Every agent holds within one radio timeout of the cut: an agent holds once its
    odometry is ``odom_timeout`` old (derg_agent's rule), so the bound is met when the last
    odometry the bridge publishes for any drone comes within the radio timeout less
    ``odom_timeout`` of the cut (the default link timeout is chosen for it)."""
    from derg_ros.runtime.agent import ODOM_TIMEOUT

    class Timed:
        def __init__(self):
            self.sent, self.at = [], []

        def publish(self, data):
            self.sent.append(data)
            self.at.append(time.monotonic())

    bridge = make_bridge(fleet.swarm_file)
    bridge.odom_pub = [Timed() for _ in bridge.ids]
    try:
        assert wait_for(lambda: all(len(c.sent) > 5 for c in bridge.odom_pub), 3.0)
        fleet.cuts['cf1'] = (fleet.t, 0.3)                 # back within the 0.5 s
        cut = time.monotonic()
        assert wait_for(lambda: bridge.supervisor.phase == 'holding', 1.0)
        counts = [len(c.sent) for c in bridge.odom_pub]
        time.sleep(0.1)
        assert [len(c.sent) for c in bridge.odom_pub] == counts   # no odometry to any agent
        holds = [max([t for t in c.at if t <= cut + 0.25], default=cut) - cut + ODOM_TIMEOUT
                 for c in bridge.odom_pub]
        print('hold starts after the cut [s]:', [round(h, 4) for h in holds])
        assert max(holds) <= FIG13.radio.timeout + 0.02, holds   # 20 ms: this machine
        assert fleet.firmware[1].motors_on                  # cf2 keeps its setpoint
        assert wait_for(lambda: bridge.supervisor.phase == 'flying', 2.0)     # link back
        assert wait_for(lambda: len(bridge.odom_pub[1].sent) > counts[1], 1.0)
        fleet.cuts['cf1'] = (fleet.t, 1e9)                 # now for good
        assert wait_for(lambda: bridge.supervisor.drones[0].state == 'lost', 2.0)
        time.sleep(0.2)
        assert bridge.supervisor.phase == 'holding'
    finally:
        bridge.destroy_node()


@pytest.mark.ros
@pytest.mark.slow
def test_the_bridge_refuses_a_drone_whose_gains_are_not_the_designs(ros, fleet):
    fleet.firmware[1].params['dergPsc.kd'] = ('float', 1.5 * FIG13.gains.k_d)
    with pytest.raises(ConfigError, match=r'cf2 dergPsc\.kd: .* on the drone, .* in the '
                       'design.*not flying'):
        make_bridge(fleet.swarm_file)
    assert not any(f.motors_on for f in fleet.firmware)


@pytest.mark.ros
@pytest.mark.slow
def test_a_drone_that_does_not_connect_is_named_and_the_swarm_waits_unless_told(
        ros, fleet, tmp_path):
    import socket
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(('127.0.0.1', 0))                          # a port nobody answers on
    swarm = write_swarm(tmp_path, fleet.uris[0], f'udp://127.0.0.1:{silent.getsockname()[1]}')
    try:
        with pytest.raises(ConfigError, match=r'not taking off: cf2 \(udp://.*\): no answer'):
            make_bridge(swarm, connect_timeout=2.0)
        assert not fleet.firmware[0].motors_on
        bridge = make_bridge(swarm, connect_timeout=2.0, require_all=False)
        try:
            assert bridge.names == ['cf1'] and bridge.supervisor.phase == 'flying'
        finally:
            bridge.destroy_node()
    finally:
        silent.close()


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('fleet', [{'battery': 3.5, 'drain': 0.04}], indirect=True)
def test_a_low_battery_lands_its_drone_and_holds_its_agent(ros, fleet):
    from harness import Capture

    from derg_msgs_py.codecs import reference_from_pose
    bridge = make_bridge(fleet.swarm_file)
    bridge.goal_pub = [Capture() for _ in bridge.ids]
    try:
        assert wait_for(lambda: bridge.supervisor.drones[0].state == 'landing', 10.0)
        assert len(bridge.goal_pub[0].sent) == 1              # its agent told its start pose
        np.testing.assert_allclose(reference_from_pose(bridge.goal_pub[0].sent[0])[0],
                                   bridge.supervisor.drones[0].start)
        assert bridge.supervisor.phase == 'flying'          # the other agent flies on
        n = len(bridge.odom_pub[0].sent)
        time.sleep(0.2)
        assert len(bridge.odom_pub[0].sent) == n            # its agent sees no odometry
        assert wait_for(lambda: bridge.supervisor.drones[0].state == 'stopped', 10.0)
        assert fleet.x[0, 2] < 0.05 and not fleet.firmware[0].motors_on
    finally:
        bridge.destroy_node()


@pytest.mark.ros
@pytest.mark.slow
def test_the_land_service_brings_every_drone_down_vertically_and_stops_it(ros, fleet):
    from harness import Capture
    from std_srvs.srv import Trigger

    from derg_msgs_py.codecs import reference_from_pose
    bridge = make_bridge(fleet.swarm_file, land_speed=0.5)
    bridge.goal_pub = [Capture() for _ in bridge.ids]
    try:
        above = fleet.x[:, :2].copy()
        assert bridge.on_land(Trigger.Request(), Trigger.Response()).success
        assert bridge.supervisor.phase == 'returning'       # governed back to the starts
        assert wait_for(lambda: all(d.state == 'stopped' for d in bridge.supervisor.drones),
                        6.0)
        for pub, d in zip(bridge.goal_pub, bridge.supervisor.drones):   # each agent told
            assert len(pub.sent) == 1
            np.testing.assert_allclose(reference_from_pose(pub.sent[0])[0], d.start)
        assert np.all(fleet.x[:, 2] < 0.05) and not any(f.motors_on for f in fleet.firmware)
        np.testing.assert_allclose(fleet.x[:, :2], above, atol=0.02)       # straight down
        assert not any(f.locked for f in fleet.firmware)   # stopped, not emergency-stopped
    finally:
        bridge.destroy_node()
