"""Codecs between numpy arrays and common_interfaces messages.

Typed codecs (message objects):

- :func:`odometry_from_state` / :func:`state_from_odometry`: the 12-state x of eq. (4)
  [p (m, world), (roll, pitch, yaw) (rad, ZYX), p_dot (m/s, world), omega (rad/s, body)]
  <-> nav_msgs/Odometry with the pose in ``world`` and the twist in the body frame
  ``cf{i}`` (REP 105): twist.linear = R^T p_dot, twist.angular = omega.
- :func:`pose_from_reference` / :func:`reference_from_pose`: [p, psi] <-> PoseStamped
  with a yaw quaternion (x, y, z, w).
- :func:`neighbours_message` / :func:`neighbours_from_message`: the neighbour-data container,
  a Float64MultiArray of rows (id, stamp [s], x, y, z) with a labelled layout.
- :func:`diagnostics_message`: Delta, each of its terms, rho and the hold state.

The 500 Hz streams' bytes: :mod:`derg_msgs_py.fixed_layout` (the fixed-offset codec) and
:mod:`derg_msgs_py.stream_codecs` (states and references through it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray

from derg_msgs_py import WORLD_FRAME
from derg_msgs_py.multiarray_cdr import labelled_array, labelled_array_bytes, multiarray_layout
from derg_ros.core.compiled import kernel
from derg_ros.core.rotation import (
    body_from_entries,
    body_from_world,
    euler_from_quaternion,
    euler_of_unit_quaternion,
    quaternion_from_euler,
    rotation_entries,
    unit_quaternion,
    world_from_body,
    world_from_entries,
    yaw_quaternion,
)

NEIGHBOUR_FIELDS = ('id', 'stamp', 'x', 'y', 'z')
"""Columns of a neighbour-data row: agent id, send time [s], shared point [m; world]."""
NEIGHBOUR_VELOCITY_FIELDS = NEIGHBOUR_FIELDS + ('vx', 'vy', 'vz')
"""The row of a radio that also shares the senders' velocities [m/s; world]
(radio_bridge ``velocities:=true``, for the second-order CBF)."""
MAX_AGENT_ID = 10_000
"""Largest agent id (the ``id`` parameter's range): a larger one is refused before any
integer cast."""
DIAGNOSTIC_FIELDS = ('delta', 'dsm_s', 'dsm_w', 'dsm_o', 'dsm_a', 'dsm_yaw',
                     'rho_x', 'rho_y', 'rho_z', 'rho_psi', 'hold', 'odom_age',
                     'neighbours', 'v_x', 'v_y', 'v_z', 'v_psi', 'silent_neighbour',
                     'silent_for')
"""Entries of the diagnostics array. ``hold`` is a :data:`derg_ros.runtime.agent.HOLD_REASONS`
code, ``odom_age`` [s], ``neighbours`` the count in range; inactive DSM terms are +inf;
``silent_neighbour`` the id of the neighbour silent longest (its newest point older than
the timeout; 0 when none) and ``silent_for`` how long [s] (0 when none)."""

CLEARANCE_FIELDS = ('stamp', 'pair', 'obstacle', 'wall')
"""Entries of a ``/sim_world/clearance`` array: the simulated time [s] of the window's last
step, then the window's smallest pair distance, obstacle clearance (9) and wall clearance
(8) [m] (+inf where the world has none; ``derg_ros.core.world.clearance_minima_into``)."""


def stamp_seconds(stamp: Any) -> float:
    """builtin_interfaces/Time -> seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def _set_stamp(header: Any, t: float, frame: str) -> None:
    sec = math.floor(t)
    header.stamp.sec = int(sec)
    header.stamp.nanosec = min(int(round((t - sec) * 1e9)), 999_999_999)
    header.frame_id = frame


def odometry_from_state(x: np.ndarray, t: float, child_frame: str,
                        msg: Odometry | None = None) -> Odometry:
    """nav_msgs/Odometry of a 12-state x (4) at time t [s]; twist in the body frame."""
    msg = msg or Odometry()
    _set_stamp(msg.header, t, WORLD_FRAME)
    msg.child_frame_id = child_frame
    p = msg.pose.pose.position
    p.x, p.y, p.z = (float(v) for v in x[0:3])
    q = msg.pose.pose.orientation
    roll, pitch, yaw = (float(v) for v in x[3:6])
    q.x, q.y, q.z, q.w = (float(v) for v in quaternion_from_euler(roll, pitch, yaw))
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    lin.x, lin.y, lin.z = (float(v) for v in body_from_world(roll, pitch, yaw,
                                                             *(float(v) for v in x[6:9])))
    ang.x, ang.y, ang.z = (float(v) for v in x[9:12])
    return msg


def state_from_odometry(msg: Odometry) -> tuple[np.ndarray, float]:
    """(x (12,), stamp [s]) from nav_msgs/Odometry (pose in world, twist in body).

    Raises ValueError for a frame other than ``world`` or a non-rotation quaternion.
    """
    if msg.header.frame_id != WORLD_FRAME:
        raise ValueError(f"odometry frame_id {msg.header.frame_id!r}, expected '{WORLD_FRAME}'")
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    euler = euler_from_quaternion(q.x, q.y, q.z, q.w)
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    world_v = world_from_body(*euler, lin.x, lin.y, lin.z)
    x = np.array([p.x, p.y, p.z, *euler, *world_v, ang.x, ang.y, ang.z])
    return x, stamp_seconds(msg.header.stamp)


def pose_from_reference(v: np.ndarray, t: float, msg: PoseStamped | None = None,
                        frame: str = WORLD_FRAME) -> PoseStamped:
    """PoseStamped of a reference [p (m, world), psi (rad)] at time t [s]."""
    msg = msg or PoseStamped()
    _set_stamp(msg.header, t, frame)
    p = msg.pose.position
    p.x, p.y, p.z = (float(c) for c in v[0:3])
    q = msg.pose.orientation
    q.x, q.y, q.z, q.w = yaw_quaternion(float(v[3]))
    return msg


def reference_from_pose(msg: PoseStamped) -> tuple[np.ndarray, float]:
    """([p, psi] (4,), stamp [s]) of a PoseStamped in ``world``.

    Raises ValueError naming what is wrong: another frame, a non-finite position, or a
    quaternion that is not a rotation (roll and pitch are dropped: a reference is (p, psi)).
    """
    if msg.header.frame_id != WORLD_FRAME:
        raise ValueError(f"frame_id {msg.header.frame_id!r}, expected '{WORLD_FRAME}'")
    p, q = msg.pose.position, msg.pose.orientation
    position = np.array([p.x, p.y, p.z], dtype=float)
    if not np.all(np.isfinite(position)):
        raise ValueError(f'position {position.tolist()} is not finite')
    _, _, yaw = euler_from_quaternion(q.x, q.y, q.z, q.w)
    return np.array([*position, yaw]), stamp_seconds(msg.header.stamp)


NEIGHBOUR_DIMS = ('neighbour', 'field')
"""The dims' labels of a neighbour-data container."""


def neighbour_rows(ids: np.ndarray, stamps: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The rows (K, 5) (id, stamp [s], x, y, z) of :data:`NEIGHBOUR_FIELDS`, or with points
    (K, 6) the rows (K, 8) of :data:`NEIGHBOUR_VELOCITY_FIELDS`."""
    points = np.asarray(points, float)
    width = 6 if points.ndim == 2 and points.shape[1] == 6 else 3
    rows = np.column_stack([np.asarray(ids, float), np.asarray(stamps, float),
                            points.reshape(-1, width)])
    return rows.reshape(-1, 2 + width)


def neighbours_message(ids: np.ndarray, stamps: np.ndarray, points: np.ndarray
                       ) -> Float64MultiArray:
    """Neighbour-data container: :func:`neighbour_rows` with dims ('neighbour', 'field'),
    so that a receiver can tell the two widths apart."""
    return labelled_array(neighbour_rows(ids, stamps, points), NEIGHBOUR_DIMS)


def neighbours_message_bytes(ids: np.ndarray, stamps: np.ndarray, points: np.ndarray
                             ) -> bytes:
    """:func:`neighbours_message`, serialized byte for byte as rclpy would
    (:func:`~derg_msgs_py.multiarray_cdr.labelled_array_bytes`): radio_bridge's nine
    packets at 100 Hz cost no message objects."""
    return labelled_array_bytes(neighbour_rows(ids, stamps, points), NEIGHBOUR_DIMS)


@kernel
def _not_agent_ids(ids: np.ndarray, most: float, bad: np.ndarray) -> int:
    """How many ids (K,) are not an integer in [0, ``most``] (NaN and inf are not), each
    marked in ``bad`` (K,)."""
    count = 0
    for k in range(ids.shape[0]):
        bad[k] = not (0.0 <= ids[k] <= most) or math.floor(ids[k]) != ids[k]
        count += bad[k]
    return count


def neighbours_from_message(msg: Float64MultiArray | bytes, *, velocities: bool = False
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ids (K,) int, stamps (K,) [s], points (K, 3) [m], or (K, 6) with the velocities
    [m/s] with ``velocities``) of a neighbour-data container, typed or serialized (the
    agents take it raw: :func:`~derg_msgs_py.multiarray_cdr.multiarray_data`).

    The row width is the layout's 'field' size where the message gives one (else that of
    the rows asked for). Raises ValueError when it is not 5 or 8, when ``velocities`` are
    asked of rows without them, when the data are not whole rows, or when an id is not a
    non-negative integer.
    """
    if isinstance(msg, bytes):
        sizes, data = multiarray_layout(msg)
    else:
        sizes = tuple(int(d.size) for d in msg.layout.dim)
        data = np.asarray(msg.data, dtype=float)
    fields = NEIGHBOUR_VELOCITY_FIELDS if velocities else NEIGHBOUR_FIELDS
    width = sizes[1] if len(sizes) == 2 else len(fields)
    if width not in (len(NEIGHBOUR_FIELDS), len(NEIGHBOUR_VELOCITY_FIELDS)):
        raise ValueError(f'neighbour rows of {width} fields, expected {NEIGHBOUR_FIELDS} or '
                         f'{NEIGHBOUR_VELOCITY_FIELDS}')
    if width < len(fields):
        raise ValueError(f'neighbour rows carry no velocities ({NEIGHBOUR_FIELDS}); this '
                         "filter needs the neighbours' velocities: run radio_bridge with "
                         '-p velocities:=true')
    if data.size % width:
        raise ValueError(f'neighbour data of {data.size} values is not rows of '
                         f'{fields}')
    rows = data.reshape(-1, width)
    ids = np.ascontiguousarray(rows[:, 0])
    bad = np.empty(len(ids), dtype=np.bool_)
    if _not_agent_ids(ids, float(MAX_AGENT_ID), bad):
        raise ValueError(f'neighbour ids {ids[bad][:5].tolist()} are not integers in '
                         f'[0, {MAX_AGENT_ID}]')
    return ids.astype(int), rows[:, 1].copy(), rows[:, 2:len(fields)].copy()


def fields_label(fields: Sequence[str]) -> str:
    """The label of a one-row array's dimension: its fields' names, so that ``ros2 topic
    echo`` shows what each entry is (``field: delta, dsm_s, ...``)."""
    return 'field: ' + ', '.join(fields)


def diagnostics_message(values: dict[str, float]) -> Float64MultiArray:
    """Diagnostics array in :data:`DIAGNOSTIC_FIELDS` order (missing entries are NaN), its
    dimension labelled with the fields' names (:func:`fields_label`)."""
    data = np.array([float(values.get(k, math.nan)) for k in DIAGNOSTIC_FIELDS])
    return labelled_array(data, (fields_label(DIAGNOSTIC_FIELDS),))


def clearance_message(values: np.ndarray) -> Float64MultiArray:
    """A :data:`CLEARANCE_FIELDS` row as an array labelled with the fields' names."""
    data = np.asarray(values, dtype=float).reshape(-1)
    if data.size != len(CLEARANCE_FIELDS):
        raise ValueError(f'clearance row of {data.size} values, expected '
                         f'{len(CLEARANCE_FIELDS)}')
    return labelled_array(data, (fields_label(CLEARANCE_FIELDS),))


def diagnostics_from_message(msg: Float64MultiArray) -> dict[str, float]:
    """Inverse of :func:`diagnostics_message`."""
    data = np.asarray(msg.data, dtype=float)
    if data.size != len(DIAGNOSTIC_FIELDS):
        raise ValueError(f'diagnostics of {data.size} values, expected '
                         f'{len(DIAGNOSTIC_FIELDS)}')
    return dict(zip(DIAGNOSTIC_FIELDS, data.tolist()))


def motors_message(voltages: np.ndarray) -> Float64MultiArray:
    """(N, 4) commanded voltages [V] as a labelled array ('agent', 'motor')."""
    return labelled_array(np.asarray(voltages, float).reshape(-1, 4), ('agent', 'motor'))


_entries = kernel(rotation_entries)
_quaternion = kernel(quaternion_from_euler)
_body = kernel(body_from_entries)
_world = kernel(world_from_entries)
""":mod:`derg_ros.core.rotation`'s functions compiled for the 500 Hz codecs: numpy's calls on a
handful of floats cost several times the arithmetic (157 µs a tick for 9 agents)."""


_unit = kernel(unit_quaternion)
_euler_unit = kernel(euler_of_unit_quaternion)


