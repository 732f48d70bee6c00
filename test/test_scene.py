"""The live 3-D scene (issue 13): what the SceneUpdate messages hold, read back through an
independent protobuf decoder, from scene.mcap and from the Foxglove WebSocket server."""

import json
import struct

import numpy as np
import pytest
from conftest import SCENARIOS

from derg_ros.config.scenario import load_scenario
from derg_ros.nodes.scene import (
    SCENE_TOPIC,
    SceneRecorder,
    agent_shapes,
    decode_scene_updates,
    delta_color,
    draw_top_view,
    marker_array,
    quaternion_from_z,
    read_scene,
    scene_update,
    world_shapes,
)

pytestmark = pytest.mark.unit


def _rotate_z(q):
    x, y, z, w = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


@pytest.mark.parametrize('normal', [[1, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [1, 2, 2]])
def test_the_wall_plate_is_turned_onto_its_normal(normal):
    n = np.array(normal, dtype=float) / np.linalg.norm(normal)
    np.testing.assert_allclose(_rotate_z(quaternion_from_z(n)), n, atol=1e-12)


def test_delta_colours_run_from_red_to_green():
    assert delta_color(0.0) == (1.0, 0.0, 0.0)
    assert delta_color(5.0)[1] == pytest.approx(0.8) and delta_color(5.0)[0] == 0.0
    assert delta_color(float('nan')) == (0.5, 0.5, 0.5)


def _fig13_shapes():
    sc = load_scenario(SCENARIOS / 'fig13.yaml')
    ids = [a.id for a in sc.agents]
    p = sc.initial_references()[:, :3]
    pv = p + 0.01
    goal = np.array([[*g.position] if (g := a.goals[-1] if a.goals else None) else [np.nan] * 3
                     for a in sc.agents])
    delta = np.linspace(0.0, 2.0, len(ids))
    pv[0] = np.nan                                           # nothing heard yet: left out
    return sc, ids, p, world_shapes(sc) + agent_shapes(sc, ids, p, pv, goal, delta)


def test_the_scene_written_to_scene_mcap_holds_the_world_and_every_drone(tmp_path):
    sc, ids, p, shapes = _fig13_shapes()
    rec = SceneRecorder(tmp_path / 'scene.mcap', live=False, port=0)
    rec.log(scene_update(shapes, 1_000), 1_000)
    rec.close()
    updates = read_scene(tmp_path / 'scene.mcap')
    assert len(updates) == 1
    entities = {e.id: e for e in updates[0].entities}
    world = sc.world
    assert {f'obstacle/{k}' for k in range(world.n_obstacles)} <= set(entities)
    assert {f'wall/{k}' for k in range(world.n_walls)} <= set(entities)
    assert {f'cf{i}' for i in ids} <= set(entities)
    assert f'cf{ids[0]}/pv' not in entities and f'cf{ids[1]}/pv' in entities
    for k, i in enumerate(ids):
        body = entities[f'cf{i}']
        prim = (body.cylinders or body.spheres)[0]
        assert [prim.pose.position.x, prim.pose.position.y] == pytest.approx(p[k, :2])
    first, last = entities[f'cf{ids[0]}'], entities[f'cf{ids[-1]}']
    assert (first.cylinders or first.spheres)[0].color.r == pytest.approx(1.0)   # Delta 0
    assert (last.cylinders or last.spheres)[0].color.g == pytest.approx(0.8)     # Delta 2
    for k in range(world.n_obstacles):           # the margin is zeta_o beyond R_o + R_a
        margin = entities[f'obstacle/{k}/zeta']
        prim = (margin.cylinders or margin.spheres)[0]
        assert prim.size.x == pytest.approx(2 * (world.obstacle_radii[k] + sc.vehicle.radius
                                                 + sc.erg.obstacles.zeta))
    png = tmp_path / 'top.png'
    draw_top_view(updates[0], png)
    assert png.stat().st_size > 10_000
    markers = marker_array(shapes, 1_000)
    assert len(markers.markers) == len(shapes)


def test_the_live_websocket_server_sends_the_scene_to_a_real_client(tmp_path):
    """Connect, read the advertisement, subscribe, decode one frame (the Foxglove protocol,
    ``foxglove.sdk.v1``: opcode 1, subscription id, log time, protobuf payload)."""
    from websockets.sync.client import connect

    sc, ids, _, shapes = _fig13_shapes()
    rec = SceneRecorder(tmp_path / 'scene.mcap', live=True, port=0)
    try:
        with connect(f'ws://127.0.0.1:{rec.port}', subprotocols=['foxglove.sdk.v1'],
                     open_timeout=10) as ws:
            channel = None
            for _ in range(10):
                msg = json.loads(ws.recv(timeout=10))
                if msg.get('op') == 'advertise':
                    channel = next(c for c in msg['channels'] if c['topic'] == SCENE_TOPIC)
                    break
            assert channel is not None and channel['schemaName'] == 'foxglove.SceneUpdate'
            ws.send(json.dumps({'op': 'subscribe',
                                'subscriptions': [{'id': 7, 'channelId': channel['id']}]}))
            frame = None
            for _ in range(50):
                rec.log(scene_update(shapes, 2_000), 2_000)
                try:
                    got = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(got, bytes):
                    frame = got
                    break
            assert frame is not None, 'no scene frame arrived'
            opcode, sub, stamp = struct.unpack_from('<BIQ', frame)
            assert (opcode, sub, stamp) == (1, 7, 2_000)
            import base64
            schema = base64.b64decode(channel['schema'])
            update = decode_scene_updates([frame[13:]], schema)[0]
            assert {f'cf{i}' for i in ids} <= {e.id for e in update.entities}
    finally:
        rec.close()
