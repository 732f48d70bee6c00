"""std_msgs/Float64MultiArray as serialized CDR bytes, read and written without message
objects where the layout allows: the labelled arrays of :mod:`derg_msgs_py.codecs`
(neighbour packets, diagnostics, clearances) on raw subscriptions, in the recorder's log
reader, and radio_bridge's packets."""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension


def labelled_array(data: np.ndarray, labels: Sequence[str]) -> Float64MultiArray:
    """A Float64MultiArray of ``data`` with one labelled dim per axis (row-major strides)."""
    msg = Float64MultiArray()
    size = int(np.prod(data.shape))
    stride = size
    for label, n in zip(labels, data.shape):
        msg.layout.dim.append(MultiArrayDimension(label=label, size=int(n), stride=int(stride)))
        stride = stride // max(int(n), 1)
    msg.data = np.ascontiguousarray(data, dtype=float).ravel()
    return msg


_PREFIXES: dict[tuple[tuple[int, ...], tuple[str, ...]], bytes] = {}
"""The serialized bytes before the data of a labelled array, by its shape and labels."""


def labelled_array_bytes(data: np.ndarray, labels: Sequence[str]) -> bytes:
    """:func:`labelled_array` of ``data``, serialized (what rclpy's serializer writes, byte
    for byte): the bytes before the data depend on the shape and labels only, so they are
    rclpy's for an array of zeros of that shape, taken once, and the float64s follow (the
    data comes last in CDR). A publisher sends them as they are."""
    key = (data.shape, tuple(labels))
    prefix = _PREFIXES.get(key)
    if prefix is None:
        zeros = serialize_message(labelled_array(np.zeros(data.shape), labels))
        prefix = _PREFIXES[key] = zeros[:len(zeros) - 8 * data.size]
    return prefix + np.ascontiguousarray(data, dtype='<f8').tobytes()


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
