"""The 500 Hz streams' codecs, compiled: the states of eq. (4) and the applied references
[p, psi] to and from the value rows and serialized bytes of nav_msgs/Odometry and
geometry_msgs/PoseStamped, through the fixed offsets of
:class:`~derg_msgs_py.fixed_layout.FixedLayoutCodec` (world pose, body twist, yaw
quaternion; the frames of :mod:`derg_msgs_py.codecs`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message

from derg_msgs_py.codecs import (
    _body,
    _entries,
    _euler_unit,
    _quaternion,
    _unit,
    _world,
    reference_from_pose,
    state_from_odometry,
)
from derg_msgs_py.fixed_layout import (
    ODOM_FIELDS,
    FixedLayoutCodec,
    decode_values_into,
    encode_values_into,
)
from derg_ros.core.compiled import kernel, writable
from derg_ros.core.rotation import (
    euler_from_quaternion,
    yaw_quaternion,
)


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
    :func:`odometry_values` into ``values`` (N, 13), then :func:`encode_values_into` of row k into
    ``raws[k]`` (the serialized template of agent k's :func:`odometry_codec`, padded to
    the longest) at its ``offsets[k]`` (13,) and ``stamp_at[k]`` (2,)."""
    _odometry_rows(x, values)
    for k in range(x.shape[0]):
        encode_values_into(raws[k], offsets[k], values[k], stamp_at[k], t, scratch)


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
    """:func:`encode_values_into` of a reference [p, psi] ``v`` as the 7 :data:`POSE_FIELDS`
    values (:func:`reference_values`: the yaw's quaternion about z)."""
    values = np.empty(7)
    values[0], values[1], values[2] = v[0], v[1], v[2]
    values[3], values[4] = 0.0, 0.0
    values[5], values[6] = math.sin(0.5 * v[3]), math.cos(0.5 * v[3])
    encode_values_into(buf, offsets, values, stamp_at, t, scratch)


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
    """(code, stamp [s]) of a serialized Odometry: :func:`decode_values_into` into ``values``
    (13,) then :func:`_state_into` into ``x`` (12,). Code 0: another layout; 1: decoded;
    2: its quaternion is not a rotation."""
    matched, t = decode_values_into(data, size, checks, offsets, stamp_at, values, scratch)
    if not matched:
        return 0, t
    return (1 if _state_into(values, x) else 2), t


@kernel
def reference_state_into(data: Any, size: int, checks: np.ndarray, offsets: np.ndarray,
                         stamp_at: np.ndarray, values: np.ndarray, scratch: np.ndarray,
                         out: np.ndarray) -> tuple[int, float]:
    """(code, stamp [s]) of a serialized PoseStamped (bytes, or a uint8 row): the
    :func:`decode_values_into` of a :func:`pose_codec` into ``values`` (7,), then the reference
    [p, psi] of :func:`reference_from_pose_values` into ``out`` (4,). Code 0: another
    layout; 1: decoded; 2: the position is not finite or the quaternion no rotation (the
    caller names which with :func:`reference_from_pose_values`)."""
    matched, t = decode_values_into(data, size, checks, offsets, stamp_at, values, scratch)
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
