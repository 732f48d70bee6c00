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

Fast codecs for the 500 Hz streams (:class:`FixedLayoutCodec`): the serialized CDR bytes of
a message whose strings keep their length have every float at a fixed offset. The codec
finds those offsets once, from rclpy's own serializer, and then reads and writes the floats
with numpy, for publishing and subscribing with ``raw=True``. A message whose layout differs
(another frame name, say) falls back to rclpy's deserializer, so nothing is misread.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from derg_msgs_py import WORLD_FRAME
from derg_ros.core.compiled import kernel, writable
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


def _labelled_array(data: np.ndarray, labels: Sequence[str]) -> Float64MultiArray:
    msg = Float64MultiArray()
    size = int(np.prod(data.shape))
    stride = size
    for label, n in zip(labels, data.shape):
        msg.layout.dim.append(MultiArrayDimension(label=label, size=int(n), stride=int(stride)))
        stride = stride // max(int(n), 1)
    msg.data = np.ascontiguousarray(data, dtype=float).ravel()
    return msg


def multiarray_batches(datas: Sequence[bytes]
                       ) -> Iterator[tuple[np.ndarray, np.ndarray | None, tuple[int, ...]]]:
    """Many serialized Float64MultiArrays read at once: (indices into ``datas``, their
    data (M, count), or None where they do not decode, and their dims' sizes).

    Messages of one byte size whose bytes before the data equal those of the first of that
    size (:func:`multiarray_layout` read it) share its layout: their data, the last
    8 count bytes, are read together as one (M, count) array. Any other message is read on
    its own (:func:`multiarray_layout`)."""
    sizes = np.fromiter(map(len, datas), dtype=np.int64, count=len(datas))
    for size in np.unique(sizes):
        group = np.flatnonzero(sizes == size)
        try:
            dims, data = multiarray_layout(datas[group[0]])
        except ValueError:
            dims, data = (), None
        start = int(size) - 8 * len(data) if data is not None else -1
        if data is None or start < 0 or datas[group[0]][start:] != data.tobytes():
            for j in group:                     # no shared layout: one at a time
                try:
                    one_dims, one = multiarray_layout(datas[j])
                    yield np.array([j]), one[None], one_dims
                except ValueError:
                    yield np.array([j]), None, ()
            continue
        raw = np.frombuffer(b''.join(datas[j] for j in group), np.uint8).reshape(
            len(group), int(size))
        same = (raw[:, :start] == raw[0, :start]).all(axis=1)
        yield group[same], raw[same, start:].copy().view('<f8'), dims
        for j in group[~same]:
            try:
                one_dims, one = multiarray_layout(datas[j])
                yield np.array([j]), one[None], one_dims
            except ValueError:
                yield np.array([j]), None, ()


def neighbours_message(ids: np.ndarray, stamps: np.ndarray, points: np.ndarray
                       ) -> Float64MultiArray:
    """Neighbour-data container: rows (id, stamp [s], x, y, z) of :data:`NEIGHBOUR_FIELDS`,
    or with points (K, 6) rows of :data:`NEIGHBOUR_VELOCITY_FIELDS`; dims ('neighbour',
    'field'), so that a receiver can tell the two apart."""
    points = np.asarray(points, float)
    width = 6 if points.ndim == 2 and points.shape[1] == 6 else 3
    rows = np.column_stack([np.asarray(ids, float), np.asarray(stamps, float),
                            points.reshape(-1, width)])
    return _labelled_array(rows.reshape(-1, 2 + width), ('neighbour', 'field'))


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
    agents take it raw: :func:`multiarray_data`).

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


_U32 = struct.Struct('<I')


def multiarray_data(raw: bytes) -> np.ndarray:
    """The ``data`` of a serialized std_msgs/Float64MultiArray, read from the CDR bytes
    (:func:`multiarray_layout`)."""
    return multiarray_layout(raw)[1]


def multiarray_layout(raw: bytes) -> tuple[tuple[int, ...], np.ndarray]:
    """(the layout's dim sizes, the ``data``) of a serialized std_msgs/Float64MultiArray,
    read from the CDR bytes.

    Layout (little-endian CDR, alignment counted from the end of the 4-byte encapsulation
    header): dim count, then per dim a string (length with its NUL, characters, padding to
    4), size and stride (uint32); data_offset (uint32); the data count (uint32), padding to
    8, the float64 values. Anything else (big-endian, truncated) goes to rclpy's
    deserializer, which raises on what it cannot read either.
    """
    try:
        if len(raw) < 16 or raw[1] != 1:            # CDR_LE (0x0001) is all this reads
            raise ValueError('not little-endian CDR')
        pos = 4
        (dims,) = _U32.unpack_from(raw, pos)
        pos += 4
        if 12 * dims > len(raw):                     # each dim takes at least 12 bytes
            raise ValueError('dim count beyond the message')
        sizes = []
        for _ in range(dims):
            (length,) = _U32.unpack_from(raw, pos)
            pos += 4 + length
            pos += -(pos - 4) % 4
            sizes.append(_U32.unpack_from(raw, pos)[0])
            pos += 8                                 # size, stride
        pos += 4                                     # data_offset
        (count,) = _U32.unpack_from(raw, pos)
        pos += 4
        if count:
            pos += -(pos - 4) % 8
        if pos + 8 * count > len(raw):
            raise ValueError('truncated')
        return tuple(sizes), np.frombuffer(raw, '<f8', count, pos).copy()
    except (ValueError, struct.error):
        try:
            msg = deserialize_message(raw, Float64MultiArray)
        except Exception as exc:                     # rclpy raises its own error types
            raise ValueError(f'not a serialized Float64MultiArray ({exc})') from None
        return (tuple(int(d.size) for d in msg.layout.dim),
                np.asarray(msg.data, dtype=float))


def fields_label(fields: Sequence[str]) -> str:
    """The label of a one-row array's dimension: its fields' names, so that ``ros2 topic
    echo`` shows what each entry is (``field: delta, dsm_s, ...``)."""
    return 'field: ' + ', '.join(fields)


def diagnostics_message(values: dict[str, float]) -> Float64MultiArray:
    """Diagnostics array in :data:`DIAGNOSTIC_FIELDS` order (missing entries are NaN), its
    dimension labelled with the fields' names (:func:`fields_label`)."""
    data = np.array([float(values.get(k, math.nan)) for k in DIAGNOSTIC_FIELDS])
    return _labelled_array(data, (fields_label(DIAGNOSTIC_FIELDS),))


def clearance_message(values: np.ndarray) -> Float64MultiArray:
    """A :data:`CLEARANCE_FIELDS` row as an array labelled with the fields' names."""
    data = np.asarray(values, dtype=float).reshape(-1)
    if data.size != len(CLEARANCE_FIELDS):
        raise ValueError(f'clearance row of {data.size} values, expected '
                         f'{len(CLEARANCE_FIELDS)}')
    return _labelled_array(data, (fields_label(CLEARANCE_FIELDS),))


def diagnostics_from_message(msg: Float64MultiArray) -> dict[str, float]:
    """Inverse of :func:`diagnostics_message`."""
    data = np.asarray(msg.data, dtype=float)
    if data.size != len(DIAGNOSTIC_FIELDS):
        raise ValueError(f'diagnostics of {data.size} values, expected '
                         f'{len(DIAGNOSTIC_FIELDS)}')
    return dict(zip(DIAGNOSTIC_FIELDS, data.tolist()))


def motors_message(voltages: np.ndarray) -> Float64MultiArray:
    """(N, 4) commanded voltages [V] as a labelled array ('agent', 'motor')."""
    return _labelled_array(np.asarray(voltages, float).reshape(-1, 4), ('agent', 'motor'))


def _resolve(msg: Any, path: str) -> tuple[Any, str | int]:
    """(container, attribute or index) of a dotted field path such as 'pose.position.x'."""
    parts = path.split('.')
    obj = msg
    for part in parts[:-1]:
        obj = getattr(obj, part)
    last = parts[-1]
    if last.endswith(']'):
        name, index = last[:-1].split('[')
        return getattr(obj, name), int(index)
    return obj, last


def _set_field(msg: Any, path: str, value: float) -> None:
    obj, key = _resolve(msg, path)
    if isinstance(key, int):
        obj[key] = value
    else:
        setattr(obj, key, value)


@kernel
def _put_float(buf: np.ndarray, at: int, value: float, scratch: np.ndarray) -> None:
    """The 8 little-endian bytes of ``value`` into ``buf`` (uint8) at byte ``at``."""
    scratch[0] = value
    raw = scratch.view(np.uint8)
    for k in range(8):
        buf[at + k] = raw[k]


@kernel
def _get_float(data: Any, at: int, scratch: np.ndarray) -> float:
    """The float64 at byte ``at`` of ``data`` (bytes or uint8)."""
    raw = scratch.view(np.uint8)
    for k in range(8):
        raw[k] = data[at + k]
    return scratch[0]


@kernel
def _put_word(buf: np.ndarray, at: int, value: int) -> None:
    """The 4 little-endian bytes of ``value`` (two's complement for a negative int32)."""
    word = value & 0xFFFFFFFF
    for k in range(4):
        buf[at + k] = (word >> (8 * k)) & 0xFF


@kernel
def _get_word(data: Any, at: int, signed: bool) -> int:
    """The little-endian uint32 (or int32) at byte ``at`` of ``data``."""
    word = 0
    for k in range(4):
        word |= np.int64(data[at + k]) << (8 * k)
    if signed and word >= 1 << 31:
        word -= 1 << 32
    return word


@kernel
def _encode_into(buf: np.ndarray, offsets: np.ndarray, values: np.ndarray,
                 stamp_at: np.ndarray, t: float, scratch: np.ndarray) -> None:
    """Field f's value into ``buf`` (the serialized template, uint8) at ``offsets[f]``,
    and the header stamp of ``t`` [s] at ``stamp_at`` (sec, nanosec byte offsets; -1:
    none), NaN ``t``: the stamp left as it is. The nanoseconds round half to even and stop
    at 999,999,999."""
    for f in range(offsets.shape[0]):
        _put_float(buf, offsets[f], values[f], scratch)
    if stamp_at[0] >= 0 and not np.isnan(t):
        sec = math.floor(t)
        nsec = min(np.int64(np.rint((t - sec) * 1e9)), 999_999_999)
        _put_word(buf, stamp_at[0], np.int64(sec))
        _put_word(buf, stamp_at[1], nsec)


@kernel
def _decode_into(data: Any, size: int, checks: np.ndarray, offsets: np.ndarray,
                 stamp_at: np.ndarray, values: np.ndarray, scratch: np.ndarray
                 ) -> tuple[bool, float]:
    """(matched, stamp [s]) of a serialized message ``data``: matched when it has ``size``
    bytes and the template's strings (``checks`` (M, 2): each significant byte's offset
    and value); then field f's value from ``offsets[f]`` into ``values`` and the stamp from
    ``stamp_at`` (NaN without one)."""
    if len(data) != size:
        return False, math.nan
    for j in range(checks.shape[0]):
        if data[checks[j, 0]] != checks[j, 1]:
            return False, math.nan
    for f in range(offsets.shape[0]):
        values[f] = _get_float(data, offsets[f], scratch)
    if stamp_at[0] < 0:
        return True, math.nan
    sec = _get_word(data, stamp_at[0], True)
    nsec = _get_word(data, stamp_at[1], False)
    return True, sec + 1e-9 * nsec


class FixedLayoutCodec:
    """Read and write the float64 fields of serialized (CDR) messages at fixed offsets.

    Parameters
    ----------
    template : a message whose strings (frame ids) and sequence lengths are those of every
        message this codec handles.
    fields : dotted paths of its float64 fields, in the order of the value vector.
    strings : how many strings lie between the header stamp and the first float (the
        frame ids); they are compared on decode.
    """

    def __init__(self, template: Any, fields: Sequence[str], strings: int) -> None:
        self.msg_type = type(template)
        self.fields = tuple(fields)
        probe = deserialize_message(serialize_message(template), self.msg_type)
        sentinels = [1.2345678901234567e-300 * (k + 1) for k in range(len(self.fields))]
        for path, value in zip(self.fields, sentinels):
            _set_field(probe, path, value)
        stamped = hasattr(probe, 'header')
        if stamped:
            probe.header.stamp.sec, probe.header.stamp.nanosec = 1234567891, 987654321
        raw = serialize_message(probe)
        self.offsets = np.array([raw.index(np.float64(v).tobytes()) for v in sentinels])
        self._buf = bytearray(serialize_message(template))
        self._stamp = None
        if stamped:
            self._stamp = (raw.index(np.int32(1234567891).tobytes()),
                           raw.index(np.uint32(987654321).tobytes()))
        # the significant bytes before the floats: string lengths and characters (CDR
        # padding is not initialised by the serializer and is not compared)
        self._strings: list[tuple[int, bytes]] = []
        pos = 12 if stamped else 4
        first = int(self.offsets.min())
        for _ in range(strings):
            pos += (-(pos - 4)) % 4
            length = int.from_bytes(self._buf[pos:pos + 4], 'little')
            self._strings.append((pos, bytes(self._buf[pos:pos + 4 + length])))
            pos += 4 + length
        if pos > first:
            raise ValueError(f'{self.msg_type.__name__}: {strings} strings overlap the floats')
        self.size = len(self._buf)
        # what the compiled encode and decode read (_encode_into, _decode_into)
        self.raw = np.frombuffer(self._buf, dtype=np.uint8)
        """The message's bytes (a view of a bytearray: the encode writes into it)."""
        self.stamp_at = np.array(self._stamp if stamped else (-1, -1), dtype=np.int64)
        self.checks = np.array([(pos + k, byte) for pos, text in self._strings
                                 for k, byte in enumerate(text)],
                                dtype=np.int64).reshape(-1, 2)
        self.scratch = np.zeros(1)
        self.work = np.empty(len(self.offsets))
        """The field values of a decode whose caller keeps only what is made of them
        (:func:`decode_odometry`): no array made a message."""

    def encode(self, values: np.ndarray, t: float | None = None) -> bytes:
        """Serialized message with the field values (and header stamp t [s]): one compiled
        call (:func:`_encode_into`)."""
        if t is not None and not math.isfinite(t):
            raise ValueError(f'stamp {t} is not finite')
        _encode_into(self.raw, self.offsets, writable(np.ascontiguousarray(
            values, dtype=np.float64)), self.stamp_at, math.nan if t is None else t,
            self.scratch)
        return bytes(self._buf)

    def decode(self, data: bytes) -> tuple[np.ndarray | None, float | None]:
        """(field values, stamp [s]) of a serialized message; (None, None) when its layout
        differs (the caller then deserializes it with rclpy). One compiled call
        (:func:`_decode_into`)."""
        values = np.empty(len(self.offsets))
        matched, t = _decode_into(data if isinstance(data, bytes) else bytes(data),
                                  self.size, self.checks, self.offsets, self.stamp_at,
                                  values, self.scratch)
        if not matched:
            return None, None
        return values, (t if self._stamp is not None else None)


    def decode_batch(self, datas: Sequence[bytes]
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`decode` of many messages at once: (values (K, F), stamps (K,) [s], NaN
        without a header, matched (K,) bool). Rows of messages whose layout differs are
        NaN and unmatched (the caller decodes those one by one)."""
        k = len(datas)
        values = np.full((k, len(self.fields)), np.nan)
        stamps = np.full(k, np.nan)
        sizes = np.fromiter(map(len, datas), dtype=np.int64, count=k)
        matched = sizes == self.size
        rows = np.flatnonzero(matched)
        if not len(rows):
            return values, stamps, matched
        raw = np.frombuffer(b''.join(datas[j] for j in rows), dtype=np.uint8).reshape(
            len(rows), self.size)
        same = np.ones(len(rows), dtype=bool)
        for pos, text in self._strings:
            same &= (raw[:, pos:pos + len(text)] == np.frombuffer(text, np.uint8)).all(axis=1)
        for f, off in enumerate(self.offsets):
            values[rows, f] = raw[:, off:off + 8].copy().view('<f8')[:, 0]
        if self._stamp is not None:
            sec = raw[:, self._stamp[0]:self._stamp[0] + 4].copy().view('<i4')[:, 0]
            nsec = raw[:, self._stamp[1]:self._stamp[1] + 4].copy().view('<u4')[:, 0]
            stamps[rows] = sec + 1e-9 * nsec
        values[rows[~same]] = np.nan
        stamps[rows[~same]] = np.nan
        matched[rows[~same]] = False
        return values, stamps, matched



POSE_FIELDS = ('pose.position.x', 'pose.position.y', 'pose.position.z', 'pose.orientation.x',
               'pose.orientation.y', 'pose.orientation.z', 'pose.orientation.w')
ODOM_FIELDS = tuple(f'pose.{f}' for f in POSE_FIELDS) + tuple(
    f'twist.twist.{a}.{c}' for a in ('linear', 'angular') for c in 'xyz')


def pose_codec(frame: str = WORLD_FRAME) -> FixedLayoutCodec:
    """Fast codec of a PoseStamped in ``frame``: values = (x, y, z, qx, qy, qz, qw)."""
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.orientation.w = 1.0
    return FixedLayoutCodec(msg, POSE_FIELDS, strings=1)


def diagnostics_codec() -> FixedLayoutCodec:
    """Fast codec of the diagnostics array: values in :data:`DIAGNOSTIC_FIELDS` order (the
    bytes :func:`diagnostics_message` serializes to, without building the message)."""
    return FixedLayoutCodec(diagnostics_message({}),
                            [f'data[{k}]' for k in range(len(DIAGNOSTIC_FIELDS))], strings=0)


def odometry_codec(child_frame: str) -> FixedLayoutCodec:
    """Fast codec of an Odometry (world -> child_frame): values = position (3), quaternion
    (x, y, z, w), body linear velocity (3), body angular velocity (3)."""
    msg = Odometry()
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = child_frame
    msg.pose.pose.orientation.w = 1.0
    return FixedLayoutCodec(msg, ODOM_FIELDS, strings=2)


_entries = kernel(rotation_entries)
_quaternion = kernel(quaternion_from_euler)
_body = kernel(body_from_entries)
_world = kernel(world_from_entries)
""":mod:`derg_ros.core.rotation`'s functions compiled for the 500 Hz codecs: numpy's calls on a
handful of floats cost several times the arithmetic (157 µs a tick for 9 agents)."""


@kernel
def _odometry_rows(x: np.ndarray, out: np.ndarray) -> None:
    for i in range(x.shape[0]):
        for c in range(3):
            out[i, c] = x[i, c]
            out[i, 10 + c] = x[i, 9 + c]
        q = _quaternion(x[i, 3], x[i, 4], x[i, 5])
        out[i, 3], out[i, 4], out[i, 5], out[i, 6] = q[0], q[1], q[2], q[3]
        b = _body(_entries(x[i, 3], x[i, 4], x[i, 5]), x[i, 6], x[i, 7], x[i, 8])
        out[i, 7], out[i, 8], out[i, 9] = b[0], b[1], b[2]


@kernel
def odometry_messages_into(x: np.ndarray, t: float, raws: np.ndarray, offsets: np.ndarray,
                           stamp_at: np.ndarray, values: np.ndarray,
                           scratch: np.ndarray) -> None:
    """The Odometry messages of N states x (N, 12) stamped ``t`` [s], one compiled call:
    :func:`odometry_values` into ``values`` (N, 13), then :func:`_encode_into` of row k into
    ``raws[k]`` (the serialized template of agent k's :func:`odometry_codec`, padded to
    the longest) at its ``offsets[k]`` (13,) and ``stamp_at[k]`` (2,)."""
    _odometry_rows(x, values)
    for k in range(x.shape[0]):
        _encode_into(raws[k], offsets[k], values[k], stamp_at[k], t, scratch)


class OdometryMessages:
    """The N agents' :func:`odometry_codec` buffers stacked for
    :func:`odometry_messages_into`: one compiled call encodes every agent's message, and
    :meth:`message` gives agent k's bytes."""

    def __init__(self, codecs: Sequence[FixedLayoutCodec]) -> None:
        self.sizes = [c.size for c in codecs]
        self.raws = np.zeros((len(codecs), max(self.sizes, default=0)), dtype=np.uint8)
        for k, c in enumerate(codecs):
            self.raws[k, :c.size] = c.raw
        self.offsets = np.ascontiguousarray([c.offsets for c in codecs], dtype=np.int64)
        self.stamp_at = np.ascontiguousarray([c.stamp_at for c in codecs], dtype=np.int64)
        self.values = np.empty((len(codecs), len(ODOM_FIELDS)))
        self.scratch = np.zeros(1)

    def encode(self, x: np.ndarray, t: float) -> None:
        """Every agent's message of states x (N, 12) stamped ``t`` [s]."""
        if not math.isfinite(t):
            raise ValueError(f'stamp {t} is not finite')
        odometry_messages_into(x, t, self.raws, self.offsets, self.stamp_at, self.values,
                               self.scratch)

    def message(self, k: int) -> bytes:
        """Agent k's serialized Odometry of the last :meth:`encode`."""
        return self.raws[k, :self.sizes[k]].tobytes()


def odometry_values(x: np.ndarray) -> np.ndarray:
    """The 13 :data:`ODOM_FIELDS` values of 12-states x, (..., 12) -> (..., 13): the
    quaternion and body-frame twist of :mod:`derg_ros.core.rotation`, compiled; one call for a
    whole swarm."""
    x = np.asarray(x, dtype=np.float64)
    flat = np.ascontiguousarray(x.reshape(-1, 12))
    out = np.empty((flat.shape[0], 13))
    _odometry_rows(flat, out)
    return out.reshape(x.shape[:-1] + (13,))


_unit = kernel(unit_quaternion)
_euler_unit = kernel(euler_of_unit_quaternion)


@kernel
def _euler_rows(q: np.ndarray, out: np.ndarray, ok: np.ndarray) -> None:
    """(roll, pitch, yaw) of quaternions q (K, 4) (x, y, z, w) into out (K, 3), as
    :func:`~derg_ros.core.rotation.euler_from_quaternion`; ok False (and NaN) for a zero or
    non-finite one."""
    for i in range(q.shape[0]):
        x, y, z, w = _unit(q[i, 0], q[i, 1], q[i, 2], q[i, 3])
        ok[i] = not np.isnan(w)
        if not ok[i]:
            out[i, 0] = out[i, 1] = out[i, 2] = np.nan
            continue
        out[i, 0], out[i, 1], out[i, 2] = _euler_unit(x, y, z, w)


@kernel
def _state_into(values: np.ndarray, out: np.ndarray) -> bool:
    """The 12-state of the 13 :data:`ODOM_FIELDS` ``values`` into ``out`` (12,); False (out
    untouched) when the quaternion is not a rotation."""
    x, y, z, w = _unit(values[3], values[4], values[5], values[6])
    if np.isnan(w):
        return False
    roll, pitch, yaw = _euler_unit(x, y, z, w)
    v = _world(_entries(roll, pitch, yaw), values[7], values[8], values[9])
    for c in range(3):
        out[c] = values[c]
        out[9 + c] = values[10 + c]
    out[3], out[4], out[5] = roll, pitch, yaw
    out[6], out[7], out[8] = v[0], v[1], v[2]
    return True


@kernel
def _state_rows(values: np.ndarray, euler: np.ndarray, out: np.ndarray) -> None:
    for i in range(values.shape[0]):
        for c in range(3):
            out[i, c] = values[i, c]
            out[i, 3 + c] = euler[i, c]
            out[i, 9 + c] = values[i, 10 + c]
        v = _world(_entries(euler[i, 0], euler[i, 1], euler[i, 2]), values[i, 7],
                   values[i, 8], values[i, 9])
        out[i, 6], out[i, 7], out[i, 8] = v[0], v[1], v[2]


def states_from_odometry_rows(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`state_from_odometry_values` of many rows (K, 13) at once: (x (K, 12), ok
    (K,)), ok False where the quaternion is not a rotation (those rows NaN)."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    euler = np.empty((len(values), 3))
    ok = np.empty(len(values), dtype=np.bool_)
    _euler_rows(np.ascontiguousarray(values[:, 3:7]), euler, ok)
    out = np.empty((len(values), 12))
    _state_rows(values, euler, out)
    out[~ok] = np.nan
    return out, ok


def references_from_pose_rows(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`reference_from_pose_values` of many rows (K, 7) at once: ([p, psi] (K, 4),
    ok (K,)), ok False where the position is not finite or the quaternion no rotation."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    euler = np.empty((len(values), 3))
    ok = np.empty(len(values), dtype=np.bool_)
    _euler_rows(np.ascontiguousarray(values[:, 3:7]), euler, ok)
    ok &= np.isfinite(values[:, :3]).all(axis=1)
    out = np.concatenate([values[:, :3], euler[:, 2:3]], axis=1)
    out[~ok] = np.nan
    return out, ok


def state_from_odometry_values(values: np.ndarray) -> np.ndarray:
    """The 12-state x of the 13 :data:`ODOM_FIELDS` values (raises ValueError on a bad
    quaternion); one compiled call."""
    x = np.empty(12)
    if not _state_into(writable(np.ascontiguousarray(values, dtype=np.float64)), x):
        qx, qy, qz, qw = np.asarray(values, dtype=float)[3:7].tolist()
        euler_from_quaternion(qx, qy, qz, qw)      # raises, naming the quaternion
    return x


@kernel
def encode_reference_into(buf: np.ndarray, offsets: np.ndarray, v: np.ndarray,
                           stamp_at: np.ndarray, t: float, scratch: np.ndarray) -> None:
    """:func:`_encode_into` of a reference [p, psi] ``v`` as the 7 :data:`POSE_FIELDS`
    values (:func:`reference_values`: the yaw's quaternion about z)."""
    values = np.empty(7)
    values[0], values[1], values[2] = v[0], v[1], v[2]
    values[3], values[4] = 0.0, 0.0
    values[5], values[6] = math.sin(0.5 * v[3]), math.cos(0.5 * v[3])
    _encode_into(buf, offsets, values, stamp_at, t, scratch)


def encode_reference(codec: FixedLayoutCodec, v: np.ndarray, t: float) -> bytes:
    """The serialized PoseStamped of a reference [p, psi] ``v`` (4,) stamped ``t`` [s]:
    ``codec.encode(reference_values(v), t)`` (a :func:`pose_codec`) in one compiled call."""
    if not math.isfinite(t):
        raise ValueError(f'stamp {t} is not finite')
    encode_reference_into(codec.raw, codec.offsets,
                           writable(np.ascontiguousarray(v, dtype=np.float64)),
                           codec.stamp_at, t, codec.scratch)
    return codec.raw.tobytes()


@kernel
def odometry_state_into(data: Any, size: int, checks: np.ndarray, offsets: np.ndarray,
                   stamp_at: np.ndarray, values: np.ndarray, scratch: np.ndarray,
                   x: np.ndarray) -> tuple[int, float]:
    """(code, stamp [s]) of a serialized Odometry: :func:`_decode_into` into ``values``
    (13,) then :func:`_state_into` into ``x`` (12,). Code 0: another layout; 1: decoded;
    2: its quaternion is not a rotation."""
    matched, t = _decode_into(data, size, checks, offsets, stamp_at, values, scratch)
    if not matched:
        return 0, t
    return (1 if _state_into(values, x) else 2), t


@kernel
def reference_state_into(data: Any, size: int, checks: np.ndarray, offsets: np.ndarray,
                         stamp_at: np.ndarray, values: np.ndarray, scratch: np.ndarray,
                         out: np.ndarray) -> tuple[int, float]:
    """(code, stamp [s]) of a serialized PoseStamped (bytes, or a uint8 row): the
    :func:`_decode_into` of a :func:`pose_codec` into ``values`` (7,), then the reference
    [p, psi] of :func:`reference_from_pose_values` into ``out`` (4,). Code 0: another
    layout; 1: decoded; 2: the position is not finite or the quaternion no rotation (the
    caller names which with :func:`reference_from_pose_values`)."""
    matched, t = _decode_into(data, size, checks, offsets, stamp_at, values, scratch)
    if not matched:
        return 0, t
    if not (np.isfinite(values[0]) and np.isfinite(values[1]) and np.isfinite(values[2])):
        return 2, t
    x, y, z, w = _unit(values[3], values[4], values[5], values[6])
    if np.isnan(w):
        return 2, t
    out[0], out[1], out[2] = values[0], values[1], values[2]
    out[3] = _euler_unit(x, y, z, w)[2]
    return 1, t


def reference_values(v: np.ndarray) -> np.ndarray:
    """The 7 :data:`POSE_FIELDS` values of a reference [p, psi]."""
    x, y, z, yaw = v.tolist() if isinstance(v, np.ndarray) else v
    return np.array((x, y, z, *yaw_quaternion(float(yaw))))


def reference_from_pose_values(values: np.ndarray) -> np.ndarray:
    """[p, psi] of the 7 :data:`POSE_FIELDS` values (raises ValueError when not finite)."""
    px, py, pz, qx, qy, qz, qw = values.tolist()
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
        raise ValueError(f'position {[px, py, pz]} is not finite')
    _, _, yaw = euler_from_quaternion(qx, qy, qz, qw)
    return np.array([px, py, pz, yaw])


def decode_odometry(data: bytes, codec: FixedLayoutCodec) -> tuple[np.ndarray, float]:
    """(x (12,), stamp [s]) of a serialized Odometry: the fast codec, or rclpy's
    deserializer for another layout. Raises ValueError for a bad frame or quaternion."""
    x, values = np.empty(12), codec.work
    code, stamp = odometry_state_into(data if isinstance(data, bytes) else bytes(data), codec.size,
                                 codec.checks, codec.offsets, codec.stamp_at,
                                 values, codec.scratch, x)
    if code == 1:
        return x, stamp
    if code == 2:
        return state_from_odometry_values(values), stamp      # raises, naming the quaternion
    return state_from_odometry(deserialize_message(data, Odometry))


def decode_reference(data: bytes, codec: FixedLayoutCodec) -> tuple[np.ndarray, float]:
    """([p, psi] (4,), stamp [s]) of a serialized PoseStamped (fast codec or rclpy).
    Raises ValueError for another frame, a non-finite position or a bad quaternion."""
    values, stamp = codec.decode(data)
    if values is not None:
        return reference_from_pose_values(values), stamp
    return reference_from_pose(deserialize_message(data, PoseStamped))
