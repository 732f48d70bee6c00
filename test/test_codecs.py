"""derg_msgs_py codecs: round trips, REP 105 frames, the fast CDR path against rclpy's."""

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from derg_msgs_py import body_frame, odom_topic, pv_topic
from derg_msgs_py.codecs import (
    DIAGNOSTIC_FIELDS,
    diagnostics_from_message,
    diagnostics_message,
    motors_message,
    neighbours_from_message,
    neighbours_message,
    neighbours_message_bytes,
    odometry_from_state,
    pose_from_reference,
    reference_from_pose,
    state_from_odometry,
)
from derg_msgs_py.fixed_layout import diagnostics_codec, odometry_codec, pose_codec
from derg_msgs_py.multiarray_cdr import multiarray_data
from derg_msgs_py.stream_codecs import (
    odometry_values,
    reference_from_pose_values,
    reference_values,
    state_from_odometry_values,
)
from derg_ros.core.model import rotation_matrix
from derg_ros.core.rotation import euler_from_quaternion, quaternion_from_euler

pytestmark = pytest.mark.unit
finite = st.floats(-5.0, 5.0)
angle = st.floats(-1.2, 1.2)


def test_topic_names():
    assert odom_topic(3) == '/cf3/odom' and pv_topic(0) == '/cf0/pv'
    assert body_frame(12) == 'cf12'
    with pytest.raises(ValueError):
        odom_topic(-1)


@settings(max_examples=50, deadline=None)
@given(st.lists(finite, min_size=3, max_size=3), angle, angle, st.floats(-3.1, 3.1),
       st.lists(finite, min_size=6, max_size=6), st.floats(0.0, 1e6))
def test_odometry_round_trip_typed_and_fast(p, roll, pitch, yaw, rates, t):
    x = np.array([*p, roll, pitch, yaw, *rates])
    msg = odometry_from_state(x, t, 'cf2')
    back, stamp = state_from_odometry(msg)
    np.testing.assert_allclose(back, x, atol=1e-9)
    assert stamp == pytest.approx(t, abs=1e-6)
    codec = odometry_codec('cf2')
    # fast encode -> rclpy deserialize, and rclpy serialize -> fast decode
    typed = deserialize_message(codec.encode(odometry_values(x), t), Odometry)
    np.testing.assert_allclose(state_from_odometry(typed)[0], x, atol=1e-9)
    values, stamp = codec.decode(serialize_message(msg))
    np.testing.assert_allclose(state_from_odometry_values(values), x, atol=1e-9)
    assert stamp == pytest.approx(t, abs=1e-6)


def test_the_compiled_codec_writes_and_reads_exactly_what_rclpy_does(rng):
    """The fixed-layout codec's one compiled call each way, against rclpy's own serializer:
    every float bit for bit (NaN, infinities and signed zeros too), the stamp as
    builtin_interfaces/Time takes it (sec = floor(t), nanoseconds rounded half to even, at
    most 999,999,999; negative times too), and a message of another size or frame refused."""
    from derg_msgs_py.fixed_layout import ODOM_FIELDS, POSE_FIELDS
    cases = [(pose_codec(), PoseStamped, POSE_FIELDS), (odometry_codec('cf3'), Odometry,
                                                         ODOM_FIELDS)]
    specials = [np.nan, np.inf, -np.inf, 0.0, -0.0, 5e-324, 1.7976931348623157e308]
    for codec, msg_type, fields in cases:
        for trial in range(400):
            values = rng.normal(size=len(fields)) * 10.0 ** rng.integers(-6, 6)
            if trial % 10 == 0:
                values[rng.integers(len(fields))] = specials[trial // 10 % len(specials)]
            t = [rng.uniform(-2e9, 2.1e9), float(rng.integers(0, 2 ** 31 - 1)) + 0.5e-9,
                 12.9999999995, -0.25, 0.0][trial % 5]
            data = codec.encode(values, t)
            msg = deserialize_message(data, msg_type)
            for path, value in zip(fields, values):
                obj = msg
                for part in path.split('.'):
                    obj = getattr(obj, part)
                assert np.array_equal(np.float64(obj), value, equal_nan=True), path
                assert math.copysign(1.0, obj) == math.copysign(1.0, value), path
            sec = math.floor(t)
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (
                sec, min(round((t - sec) * 1e9), 999_999_999)), t
            got, stamp = codec.decode(serialize_message(msg))
            assert np.array_equal(got, values, equal_nan=True)
            assert stamp == msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            assert codec.decode(data + b'\0') == (None, None)
        other = msg_type()
        other.header.frame_id = 'elsewhere'
        assert codec.decode(serialize_message(other)) == (None, None)


def test_a_reference_and_an_odometry_in_one_compiled_call_each(rng):
    """encode_reference writes the bytes of codec.encode(reference_values(v), t), and
    decode_odometry gives state_from_odometry_values of the decoded values, bit for bit;
    a zero quaternion is refused naming it, another layout goes through rclpy."""
    from derg_msgs_py.stream_codecs import decode_odometry, encode_reference
    pose, odom = pose_codec(), odometry_codec('cf3')
    slow = pose_codec()
    slow.raw[:] = pose.raw                   # the same template bytes (CDR padding)
    for _ in range(500):
        v = np.array([*rng.normal(size=3) * 3, rng.uniform(-7.0, 7.0)])
        t = float(rng.uniform(0, 2e9))
        assert encode_reference(pose, v, t) == slow.encode(reference_values(v), t)
        x = np.array([*rng.normal(size=3), *rng.uniform(-1.2, 1.2, size=3),
                      *rng.normal(size=6)])
        data = odom.encode(odometry_values(x), t)
        got, stamp = decode_odometry(data, odom)
        values, want_stamp = odom.decode(data)
        assert np.array_equal(got, state_from_odometry_values(values)) and stamp == want_stamp
    bad = odometry_values(np.zeros(12))
    bad[3:7] = 0.0
    with pytest.raises(ValueError, match='quaternion'):
        decode_odometry(odom.encode(bad, 1.0), odom)
    other = odometry_from_state(np.zeros(12), 2.5, 'cf12')     # another frame: rclpy's path
    got, stamp = decode_odometry(serialize_message(other), odom)
    assert np.array_equal(got, np.zeros(12)) and stamp == pytest.approx(2.5)
    with pytest.raises(ValueError):
        encode_reference(pose, np.zeros(4), math.nan)


def test_batched_odometry_values_equal_the_typed_codec_row_by_row(rng):
    """sim_world encodes the whole swarm with one odometry_values call."""
    x = np.concatenate([rng.uniform(-5, 5, (16, 3)), rng.uniform(-1.4, 1.4, (16, 3)),
                        rng.normal(size=(16, 6))], axis=1)
    batched = odometry_values(x)
    codec = odometry_codec('cf2')
    for row, xi in zip(batched, x):
        msg = deserialize_message(codec.encode(row, 1.0), Odometry)
        np.testing.assert_allclose(state_from_odometry(msg)[0], xi, atol=1e-9)
        np.testing.assert_allclose(row, odometry_values(xi), atol=0.0)


def test_odometry_twist_is_in_the_body_frame():
    x = np.zeros(12)
    x[5] = math.pi / 2             # yawed 90 deg
    x[6] = 1.0                     # flying along world x
    msg = odometry_from_state(x, 0.0, 'cf1')
    assert msg.header.frame_id == 'world' and msg.child_frame_id == 'cf1'
    lin = msg.twist.twist.linear
    np.testing.assert_allclose([lin.x, lin.y, lin.z], [0.0, -1.0, 0.0], atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(angle, angle, st.floats(-3.1, 3.1))
def test_quaternion_matches_the_model_rotation(roll, pitch, yaw):
    qx, qy, qz, qw = quaternion_from_euler(roll, pitch, yaw)
    r = np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                  [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                  [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]])
    np.testing.assert_allclose(r, rotation_matrix(np.array([roll, pitch, yaw])), atol=1e-12)
    np.testing.assert_allclose(euler_from_quaternion(qx, qy, qz, qw), [roll, pitch, yaw],
                               atol=1e-9)


def test_pose_round_trip_and_refusals():
    v = np.array([1.0, -2.0, 0.5, 2.0])
    msg = pose_from_reference(v, 3.25)
    back, t = reference_from_pose(msg)
    np.testing.assert_allclose(back, v, atol=1e-12)
    assert t == pytest.approx(3.25)
    codec = pose_codec()
    values, t = codec.decode(codec.encode(reference_values(v), 3.25))
    np.testing.assert_allclose(reference_from_pose_values(values), v, atol=1e-12)
    other = pose_from_reference(v, 0.0, frame='map')
    assert codec.decode(serialize_message(other)) == (None, None)   # falls back to rclpy
    with pytest.raises(ValueError, match="frame_id 'map'"):
        reference_from_pose(other)
    bad = pose_from_reference(np.array([np.nan, 0.0, 1.0, 0.0]), 0.0)
    with pytest.raises(ValueError, match='not finite'):
        reference_from_pose(bad)
    with pytest.raises(ValueError, match='not finite'):             # fast path too
        reference_from_pose_values(codec.decode(serialize_message(bad))[0])
    zero = PoseStamped()
    zero.header.frame_id = 'world'
    zero.pose.orientation.w = 0.0
    with pytest.raises(ValueError, match='not a rotation'):
        reference_from_pose(zero)


def test_neighbour_container_round_trip_and_refusal():
    msg = neighbours_message(np.array([2, 7]), np.array([1.5, 1.49]),
                             np.array([[0.0, 1, 2], [3, 4, 5.0]]))
    assert [d.label for d in msg.layout.dim] == ['neighbour', 'field']
    ids, stamps, points = neighbours_from_message(
        deserialize_message(serialize_message(msg), type(msg)))
    assert ids.tolist() == [2, 7]
    np.testing.assert_allclose(stamps, [1.5, 1.49])
    np.testing.assert_allclose(points, [[0, 1, 2], [3, 4, 5]])
    msg.data = [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match='rows of'):
        neighbours_from_message(msg)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.text(alphabet='abcdefghij', max_size=9), max_size=3),
       st.lists(finite, max_size=40), st.integers(0, 7))
def test_multiarray_data_reads_what_rclpy_serializes(labels, values, offset):
    """The agents' raw neighbour decoder against rclpy, for label lengths that hit every
    CDR padding case, empty data and a data_offset."""
    msg = Float64MultiArray()
    for k, label in enumerate(labels):
        msg.layout.dim.append(MultiArrayDimension(label=label, size=k + 1, stride=k + 2))
    msg.layout.data_offset = offset
    msg.data = [float(v) for v in values]
    raw = serialize_message(msg)
    np.testing.assert_array_equal(multiarray_data(raw), np.asarray(msg.data, dtype=float))


def test_neighbour_container_decodes_raw_and_refuses_garbage():
    msg = neighbours_message(np.array([2, 7]), np.array([1.5, 1.6]),
                             np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]))
    for a, b in zip(neighbours_from_message(serialize_message(msg)),
                    neighbours_from_message(msg)):
        np.testing.assert_array_equal(a, b)
    raw = serialize_message(msg)
    for bad in (raw[:-5], b'xx'):                   # truncated: refused, never misread
        with pytest.raises(ValueError, match='not a serialized Float64MultiArray'):
            multiarray_data(bad)


def test_neighbour_rows_with_velocities():
    """Rows of 8 fields (the second-order CBF's radio) round-trip typed and raw; the layout
    tells them from rows of 5, so 40 values are never misread; an agent that needs the
    velocities refuses rows without them, naming the bridge parameter."""
    points = np.array([[1.0, 2.0, 3.0, 0.1, -0.2, 0.3]] * 5)
    msg = neighbours_message(np.arange(5), np.full(5, 1.5), points)
    assert [d.size for d in msg.layout.dim] == [5, 8]
    for form in (msg, serialize_message(msg)):
        ids, stamps, got = neighbours_from_message(form, velocities=True)
        assert ids.tolist() == [0, 1, 2, 3, 4]
        np.testing.assert_array_equal(got, points)
        _, _, positions = neighbours_from_message(form)          # p only, of the same rows
        np.testing.assert_array_equal(positions, points[:, :3])
    plain = neighbours_message(np.arange(8), np.zeros(8), np.zeros((8, 3)))  # 40 values too
    for form in (plain, serialize_message(plain)):
        with pytest.raises(ValueError, match='velocities:=true'):
            neighbours_from_message(form, velocities=True)
        assert len(neighbours_from_message(form)[0]) == 8


def test_diagnostics_and_motors():
    values = {k: float(j) for j, k in enumerate(DIAGNOSTIC_FIELDS)}
    values['dsm_w'] = math.inf
    back = diagnostics_from_message(diagnostics_message(values))
    assert back == values
    # the fast codec writes exactly what the message serializes to
    raw = diagnostics_codec().encode(np.array(list(values.values())))
    assert raw == serialize_message(diagnostics_message(values))
    assert diagnostics_from_message(deserialize_message(raw, Float64MultiArray)) == values
    m = motors_message(np.arange(8.0).reshape(2, 4))
    assert [d.size for d in m.layout.dim] == [2, 4]


@pytest.mark.parametrize('width', [3, 6])
@pytest.mark.parametrize('count', [0, 1, 2, 5, 8])
def test_neighbour_packets_serialized_directly_are_rclpys_bytes(count, width):
    rng = np.random.default_rng(count + width)
    ids, stamps = rng.integers(1, 99, count), rng.uniform(0, 1e9, count)
    points = rng.normal(size=(count, width))
    data = neighbours_message_bytes(ids, stamps, points)
    assert data == serialize_message(neighbours_message(ids, stamps, points))
    got_ids, got_stamps, got_points = neighbours_from_message(data, velocities=width == 6)
    np.testing.assert_array_equal(got_ids, ids)
    np.testing.assert_array_equal(got_stamps, stamps)
    np.testing.assert_array_equal(got_points, points)
    assert neighbours_message_bytes(ids, stamps, points) == data    # the cached prefix
