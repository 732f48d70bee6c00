"""Fast codecs for the 500 Hz streams (:class:`FixedLayoutCodec`).

The serialized CDR bytes of a message whose strings keep their length have every float at a
fixed offset. The codec finds those offsets once, from rclpy's own serializer, and then reads
and writes the floats with numpy (compiled), for publishing and subscribing with
``raw=True``. A message whose layout differs (another frame name, say) falls back to
rclpy's deserializer, so nothing is misread."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message

from derg_msgs_py import WORLD_FRAME
from derg_msgs_py.codecs import DIAGNOSTIC_FIELDS, diagnostics_message
from derg_ros.core.compiled import kernel, writable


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
def encode_values_into(buf: np.ndarray, offsets: np.ndarray, values: np.ndarray,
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
def decode_values_into(data: Any, size: int, checks: np.ndarray, offsets: np.ndarray,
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
        # what the compiled encode and decode read (encode_values_into, decode_values_into)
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
        call (:func:`encode_values_into`)."""
        if t is not None and not math.isfinite(t):
            raise ValueError(f'stamp {t} is not finite')
        encode_values_into(self.raw, self.offsets, writable(np.ascontiguousarray(
            values, dtype=np.float64)), self.stamp_at, math.nan if t is None else t,
            self.scratch)
        return bytes(self._buf)

    def decode(self, data: bytes) -> tuple[np.ndarray | None, float | None]:
        """(field values, stamp [s]) of a serialized message; (None, None) when its layout
        differs (the caller then deserializes it with rclpy). One compiled call
        (:func:`decode_values_into`)."""
        values = np.empty(len(self.offsets))
        matched, t = decode_values_into(data if isinstance(data, bytes) else bytes(data),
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
