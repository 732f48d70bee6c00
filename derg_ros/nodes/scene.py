"""The live 3-D scene of a swarm run, as Foxglove ``SceneUpdate`` messages and RViz markers.

Each drone is drawn where its odometry puts it, coloured by its Delta of (39): red at 0 (the
reference holds), green from 1 up. Its applied reference p^v is a small sphere of the same
colour, and its goal a small grey cube. The world is drawn too: obstacles (cylinders 3 m
tall, or spheres), their influence margins zeta_o (translucent, radius R_o + R_a + zeta_o)
and walls (translucent 6 m plates on their planes). Frame: ``world``.

:class:`SceneRecorder` publishes the scene on a Foxglove WebSocket server on localhost when
asked (``derg_run --live``), records it into ``scene.mcap`` beside the run's log (Foxglove's 3-D
panel replays it next to ``run.mcap``), and can publish ``visualization_msgs/MarkerArray``
on ``/derg/markers`` for RViz. foxglove-sdk is imported only here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from derg_ros.config.scenario import Scenario

SCENE_TOPIC = '/derg/scene'
"""Foxglove channel of the SceneUpdate messages."""
MARKERS_TOPIC = '/derg/markers'
"""visualization_msgs/MarkerArray for RViz."""
OBSTACLE_HEIGHT = 3.0
"""Height [m] a vertical cylinder obstacle is drawn with (from z = 0)."""
WALL_SIZE = 6.0
"""Side [m] of the plate that stands for a wall (a plane)."""


def delta_color(delta: float) -> tuple[float, float, float]:
    """(r, g, b) of a Delta: red at 0, green from 1 up (NaN: grey)."""
    if not math.isfinite(delta):
        return (0.5, 0.5, 0.5) if math.isnan(delta) else (0.0, 0.8, 0.2)
    share = min(max(delta, 0.0), 1.0)
    return (1.0 - share, 0.8 * share, 0.2 * share)


def quaternion_from_z(normal: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the shortest rotation taking e_z to the unit vector ``normal``."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    c = float(n[2])
    if c < -1.0 + 1e-12:
        return (1.0, 0.0, 0.0, 0.0)                          # half turn about x
    axis = np.cross([0.0, 0.0, 1.0], n)
    w = math.sqrt(0.5 * (1.0 + c))
    s = 0.5 / w
    return (float(axis[0] * s), float(axis[1] * s), float(axis[2] * s), w)


@dataclass(frozen=True)
class Shape:
    """One primitive of the scene, in plain numbers (what both outputs are built from)."""

    entity: str
    """Entity id, e.g. ``cf3``, ``cf3/pv``, ``obstacle/2``, ``wall/0``."""
    kind: str
    """``sphere``, ``cylinder`` or ``cube``."""
    position: tuple[float, float, float]
    """Centre [m; world]."""
    size: tuple[float, float, float]
    """Extent along the shape's own axes [m]."""
    color: tuple[float, float, float, float]
    """(r, g, b, alpha)."""
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """(x, y, z, w)."""


def world_shapes(scenario: Scenario) -> list[Shape]:
    """Obstacles, their influence margins and walls."""
    world, radius = scenario.world, scenario.vehicle.radius
    zeta = scenario.erg.obstacles.zeta
    out = []
    for k in range(world.n_obstacles):
        c = tuple(float(v) for v in world.obstacle_centers[k])
        r = float(world.obstacle_radii[k])
        m = 2 * (r + radius + zeta)                  # the margin's diameter
        if world.obstacle_is_cylinder[k]:
            kind, centre = 'cylinder', (c[0], c[1], 0.5 * OBSTACLE_HEIGHT)
            body, margin = (2 * r, 2 * r, OBSTACLE_HEIGHT), (m, m, OBSTACLE_HEIGHT)
        else:
            kind, centre, body, margin = 'sphere', c, (2 * r,) * 3, (m,) * 3
        out.append(Shape(f'obstacle/{k}', kind, centre, body, (0.45, 0.45, 0.5, 1.0)))
        out.append(Shape(f'obstacle/{k}/zeta', kind, centre, margin, (1.0, 0.6, 0.0, 0.15)))
    for k in range(world.n_walls):
        n = np.asarray(world.wall_normals[k], dtype=float)
        centre = tuple(float(v) for v in n * float(world.wall_offsets[k]))
        out.append(Shape(f'wall/{k}', 'cube', centre, (WALL_SIZE, WALL_SIZE, 0.01),
                         (0.3, 0.5, 1.0, 0.12), quaternion_from_z(n)))
    return out


def agent_shapes(scenario: Scenario, ids: list[int], position: np.ndarray, pv: np.ndarray,
                 goal: np.ndarray, delta: np.ndarray) -> list[Shape]:
    """Each drone (at its odometry, coloured by Delta), its p^v and its goal; rows with
    NaN (nothing heard yet) are left out."""
    radius = scenario.vehicle.radius
    cylinder = scenario.agents_are_cylinders
    out = []
    for k, i in enumerate(ids):
        r, g, b = delta_color(float(delta[k]))
        if np.all(np.isfinite(position[k])):
            size = (2 * radius, 2 * radius, 0.05) if cylinder else (2 * radius,) * 3
            out.append(Shape(f'cf{i}', 'cylinder' if cylinder else 'sphere',
                             tuple(float(v) for v in position[k]), size, (r, g, b, 1.0)))
        if np.all(np.isfinite(pv[k])):
            out.append(Shape(f'cf{i}/pv', 'sphere', tuple(float(v) for v in pv[k]),
                             (0.04, 0.04, 0.04), (r, g, b, 0.8)))
        if np.all(np.isfinite(goal[k])):
            out.append(Shape(f'cf{i}/goal', 'cube', tuple(float(v) for v in goal[k]),
                             (0.06, 0.06, 0.06), (0.6, 0.6, 0.6, 0.9)))
    return out


def scene_update(shapes: list[Shape], stamp_ns: int) -> Any:
    """A ``foxglove.messages.SceneUpdate`` with one entity per shape id."""
    from foxglove import messages as m

    entities: dict[str, dict[str, list]] = {}
    for s in shapes:
        prim = {'sphere': m.SpherePrimitive, 'cylinder': m.CylinderPrimitive,
                'cube': m.CubePrimitive}[s.kind]
        args = {'pose': m.Pose(position=m.Vector3(x=s.position[0], y=s.position[1],
                                                  z=s.position[2]),
                               orientation=m.Quaternion(x=s.orientation[0], y=s.orientation[1],
                                                        z=s.orientation[2],
                                                        w=s.orientation[3])),
                'size': m.Vector3(x=s.size[0], y=s.size[1], z=s.size[2]),
                'color': m.Color(r=s.color[0], g=s.color[1], b=s.color[2], a=s.color[3])}
        if s.kind == 'cylinder':
            args.update(bottom_scale=1.0, top_scale=1.0)
        entities.setdefault(s.entity, {}).setdefault(s.kind + 's', []).append(prim(**args))
    stamp = m.Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)
    return m.SceneUpdate(entities=[m.SceneEntity(timestamp=stamp, frame_id='world', id=eid,
                                                 **prims)
                                   for eid, prims in entities.items()])


def marker_array(shapes: list[Shape], stamp_ns: int) -> Any:
    """The same shapes as a ``visualization_msgs/MarkerArray`` (RViz)."""
    from visualization_msgs.msg import Marker, MarkerArray

    types = {'sphere': Marker.SPHERE, 'cylinder': Marker.CYLINDER, 'cube': Marker.CUBE}
    out = MarkerArray()
    for k, s in enumerate(shapes):
        mk = Marker()
        mk.header.frame_id = 'world'
        mk.header.stamp.sec, mk.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        mk.ns, mk.id, mk.type, mk.action = s.entity, k, types[s.kind], Marker.ADD
        mk.pose.position.x, mk.pose.position.y, mk.pose.position.z = s.position
        (mk.pose.orientation.x, mk.pose.orientation.y, mk.pose.orientation.z,
         mk.pose.orientation.w) = s.orientation
        mk.scale.x, mk.scale.y, mk.scale.z = s.size
        mk.color.r, mk.color.g, mk.color.b, mk.color.a = s.color
        out.markers.append(mk)
    return out


class SceneRecorder:
    """Logs the scene on a Foxglove channel: into ``scene.mcap`` (always) and, with
    ``live``, to a WebSocket server on ``127.0.0.1:port``."""

    def __init__(self, scene_mcap: Path, *, live: bool, port: int) -> None:
        import foxglove
        from foxglove.channels import SceneUpdateChannel

        self.mcap = foxglove.open_mcap(str(scene_mcap), allow_overwrite=True)
        self.server = foxglove.start_server(name='derg_ros', host='127.0.0.1',
                                            port=port) if live else None
        self.channel = SceneUpdateChannel(SCENE_TOPIC)

    def log(self, update: Any, stamp_ns: int) -> None:
        """Send one SceneUpdate to every sink."""
        self.channel.log(update, log_time=stamp_ns)

    @property
    def port(self) -> int | None:
        """The WebSocket server's port (None when not live)."""
        return None if self.server is None else self.server.port

    def close(self) -> None:
        """Finish scene.mcap and stop the server."""
        self.mcap.close()
        if self.server is not None:
            self.server.stop()


def decode_scene_updates(payloads: list[bytes], schema_data: bytes) -> list[Any]:
    """Protobuf ``foxglove.SceneUpdate`` payloads decoded with the schema they were written
    with (a FileDescriptorSet, as in scene.mcap or a WebSocket advertisement): an
    independent reading of what was sent, through google.protobuf."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema_data).file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName('foxglove.SceneUpdate'))
    return [cls.FromString(p) for p in payloads]


def read_scene(path: Path) -> list[Any]:
    """Every SceneUpdate of a scene.mcap, decoded (:func:`decode_scene_updates`)."""
    from mcap.reader import make_reader

    payloads, schema = [], b''
    with open(path, 'rb') as fh:
        for sch, channel, message in make_reader(fh).iter_messages():
            if channel.topic == SCENE_TOPIC:
                schema = sch.data
                payloads.append(message.data)
    return decode_scene_updates(payloads, schema) if payloads else []


def draw_top_view(update: Any, png: Path, *, title: str = '') -> None:
    """A top view (x right, y up) of one decoded SceneUpdate, drawn from its primitives."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    for e in update.entities:
        for kind in ('spheres', 'cylinders', 'cubes'):
            for prim in getattr(e, kind):
                p, c = prim.pose.position, prim.color
                color = (c.r, c.g, c.b, max(c.a, 0.1))
                if e.id.startswith('wall/'):                # a vertical plane: its trace
                    q = prim.pose.orientation                 # R e_z = the wall's normal
                    n_x = 2 * (q.x * q.z + q.w * q.y)
                    n_y = 2 * (q.y * q.z - q.w * q.x)
                    if abs(n_x) + abs(n_y) > 0.5:
                        h = prim.size.x / 2
                        ax.plot([p.x - h * n_y, p.x + h * n_y], [p.y + h * n_x, p.y - h * n_x],
                                color=(0.3, 0.5, 1.0), lw=2)
                    continue
                if kind == 'cubes':
                    ax.add_patch(plt.Rectangle((p.x - prim.size.x / 2, p.y - prim.size.y / 2),
                                               prim.size.x, prim.size.y, color=color))
                else:
                    ax.add_patch(plt.Circle((p.x, p.y), prim.size.x / 2, color=color))
                if '/' not in e.id:
                    ax.annotate(e.id, (p.x, p.y), fontsize=7, ha='center', va='bottom')
    ax.set_aspect('equal')
    ax.autoscale_view()
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(title or 'scene (top view, from the SceneUpdate messages)')
    fig.savefig(png, dpi=110, bbox_inches='tight')
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """``python -m derg_ros.nodes.scene RUN/scene.mcap --png OUT [--at S]``: a top view
    of the scene at S seconds into the file (default: the last update)."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog='python -m derg_ros.nodes.scene',
                                     description=main.__doc__.splitlines()[0])
    parser.add_argument('scene')
    parser.add_argument('--png', required=True)
    parser.add_argument('--at', type=float, default=None)
    args = parser.parse_args(argv)
    updates = read_scene(Path(args.scene))
    if not updates:
        print(f'{args.scene}: no {SCENE_TOPIC} messages', file=sys.stderr)
        return 1
    pick = updates[-1]
    if args.at is not None:
        stamp = [e.entities[0].timestamp.seconds + 1e-9 * e.entities[0].timestamp.nanos
                 for e in updates]
        pick = updates[min(range(len(updates)), key=lambda k: abs(stamp[k] - stamp[0]
                                                                  - args.at))]
    draw_top_view(pick, Path(args.png), title=f'{Path(args.scene).parent.name}: scene top '
                                              f'view, from its SceneUpdate messages')
    print(f'wrote {args.png}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
