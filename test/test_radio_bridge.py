"""radio_bridge is the offline radio model on the wire: the same RadioState delivers, with
the same delay, jitter, loss and range, as a simulation with the same seeded inputs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import rclpy
from conftest import SCENARIOS
from harness import Capture, FakeClock, FakeStream
from rclpy.parameter import Parameter

pytestmark = pytest.mark.ros
RATE = 100.0


@pytest.fixture
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


def _run_bridge(ticks: int, **params):
    """radio_bridge on fig12 with fake streams and clock: every agent moves at 0.2 m/s
    along x and shares its position as p^v, stamped at the tick it is read. Returns the
    bridge, what it sent to each agent per tick [[(ids, stamps, points)]], and the inputs
    it saw per tick [(t, shared, stamps, positions)]."""
    from derg_msgs_py.codecs import neighbours_from_message
    from derg_msgs_py.stream_codecs import odometry_values, reference_values
    from derg_ros.core.model import hover_state
    from derg_ros.nodes.radio_bridge import RadioBridge
    bridge = RadioBridge([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml'))]
                         + [Parameter(k, value=v) for k, v in params.items()])
    clock = FakeClock(bridge.pv_guard.stamp[0] + 1.0)
    bridge.now_s = clock
    bridge.pv_in = [FakeStream() for _ in bridge.ids]
    bridge.odom_in = [FakeStream() for _ in bridge.ids]
    bridge.pubs = [Capture() for _ in bridge.ids]
    start = bridge.pv_guard.point.copy()
    seen = []
    for k in range(ticks):
        clock.t += 1.0 / RATE
        p = start + [0.2 * k / RATE, 0.0, 0.0]
        for j in range(len(bridge.ids)):
            x = hover_state(p[j])
            x[6] = 0.2                                    # the velocity, world x
            bridge.odom_in[j].put(bridge.odom_codecs[j].encode(odometry_values(x), clock.t))
            bridge.pv_in[j].put(bridge.pv_codec.encode(reference_values(
                np.array([*p[j], 0.0])), clock.t))
        bridge.tick()
        seen.append((clock.t, bridge.shared.copy(), bridge.shared_stamp.copy(),
                     bridge.position.copy()))
    sent = [[neighbours_from_message(m, velocities=bridge.velocities) for m in pub.sent]
             for pub in bridge.pubs]
    return bridge, [list(tick) for tick in zip(*sent)], seen


@pytest.mark.parametrize('delay,jitter,loss', [(0.0, 0.0, 0.0), (0.02, 0.0, 0.3),
                                               (0.02, 0.008, 0.2)])
def test_the_bridge_delivers_what_the_offline_model_delivers(ros, delay, jitter, loss):
    """The bridge's messages, tick by tick and agent by agent, equal the deliveries of a
    RadioState fed the same points, stamps and positions with the same seed."""
    from derg_ros.radio.channel import RadioState
    bridge, sent, seen = _run_bridge(60, delay=delay, jitter=jitter, loss=loss, seed=7)
    try:
        params = replace(bridge.radio.params)
        model = RadioState(params, bridge.pv_guard.point[None], 1.0 / RATE, bridge.radius,
                           cylinder=bridge.cylinder)
        ids = np.asarray(bridge.ids, dtype=float)
        for k, (t, shared, stamps, positions) in enumerate(seen):
            model.update(t, shared[None], positions[None], stamps=stamps[None])
            for i in range(len(ids)):
                got_ids, got_stamps, got_points = sent[k][i]
                arrived = model.delivered[0, i] == t
                np.testing.assert_array_equal(got_ids, ids[arrived])
                np.testing.assert_array_equal(got_stamps, model.stamp[0, i, arrived])
                np.testing.assert_array_equal(got_points, model.received[0, i, arrived])
        assert model.counts[0] > 0 and (model.counts[2] > 0) == (loss > 0)
    finally:
        bridge.destroy_node()


def test_delay_and_jitter_on_the_wire(ros):
    """Without jitter a point taken at tick j reaches every agent in range at tick j + 2
    (delay 20 ms at 100 Hz), none out of range. With 25 ms of jitter it arrives after
    20-45 ms, so at the first tick after that: j + 3, j + 4 or j + 5 (a packet overtaken by
    a newer one is dropped: a receiver never gets an older point of a sender after a newer
    one)."""
    from derg_ros.core.world import agent_distance
    for jitter, lags in ((0.0, {2}), (0.025, {3, 4, 5})):
        bridge, sent, seen = _run_bridge(50, delay=0.02, jitter=jitter, loss=0.0, seed=3)
        try:
            tick_of = {round(t, 9): k for k, (t, *_rest) in enumerate(seen)}
            found, latest = set(), {}
            for k, tick in enumerate(sent):
                for i, (ids, stamps, _points) in enumerate(tick):
                    for sender, stamp in zip(ids.astype(int), stamps):
                        found.add(k - tick_of[round(stamp, 9)])
                        assert stamp > latest.get((i, sender), -np.inf)
                        latest[(i, sender)] = stamp
            assert found == lags, (jitter, found)
            positions = seen[-1][3]
            gap = agent_distance(positions[:, None] - positions[None], cylinder=bridge.cylinder)
            in_range = (gap <= bridge.radius) & ~np.eye(len(bridge.ids), dtype=bool)
            last = sent[-1] if jitter == 0.0 else None
            if last is not None:
                for i, (ids, _stamps, _points) in enumerate(last):
                    expect = {bridge.ids[j] for j in np.flatnonzero(in_range[i])}
                    assert set(ids.astype(int)) == expect, (i, ids, expect)
        finally:
            bridge.destroy_node()


def test_the_bridge_shares_velocities_for_the_second_order_cbf(ros):
    """With ``velocities`` (decentralized) each delivered row carries the sender's position
    and its world-frame velocity from the odometry; with policy distributed the bridge
    refuses to start, naming the policy."""
    from derg_ros.core.checks import ConfigError
    from derg_ros.nodes.radio_bridge import RadioBridge
    bridge, sent, _ = _run_bridge(20, policy='decentralized', velocities=True)
    try:
        rows = [points for tick in sent[5:] for _ids, _stamps, points in tick if len(points)]
        assert rows and all(p.shape[1] == 6 for p in rows)
        velocity = np.concatenate(rows)[:, 3:]
        assert np.abs(velocity - [0.2, 0.0, 0.0]).max() < 1e-12
    finally:
        bridge.destroy_node()
    with pytest.raises(ConfigError, match='policy:=decentralized'):
        RadioBridge([Parameter('scenario', value=str(SCENARIOS / 'fig12.yaml')),
                     Parameter('policy', value='distributed'),
                     Parameter('velocities', value=True)])
