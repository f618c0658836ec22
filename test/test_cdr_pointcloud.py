"""PointCloud2 read from its CDR bytes: the same as rclpy's and rosbags' deserializers.

Random headers, frame ids (any UTF-8, any length: every alignment of what follows),
fields and sizes serialized by rclpy's own serialize_message; the real driver layouts of
the fixtures README and the Kinect frame; truncated and foreign buffers are refused.
"""

from __future__ import annotations

import numpy as np
import pytest
from driver_clouds import LAYOUTS, driver_cloud, load_frame
from fixtures import MISSING
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import PointCloud2, PointField

from terrain_som.ros.cdr_pointcloud import CdrError, read_cloud, read_cloud_header
from terrain_som.ros.conversions import ConversionError
from terrain_som.ros.pointcloud import cloud_xyz_rgb, serialized_cloud

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
TYPE = 'sensor_msgs/msg/PointCloud2'

#: ROS strings are C strings: any UTF-8 without NUL.
ros_text = st.text(
    alphabet=st.characters(blacklist_characters='\x00', blacklist_categories=('Cs',)), max_size=40
)

fields_st = st.lists(
    st.builds(
        lambda name, offset, datatype, count: PointField(
            name=name, offset=offset, datatype=datatype, count=count
        ),
        st.text(
            alphabet=st.characters(blacklist_characters='\x00', blacklist_categories=('Cs',)),
            max_size=9,
        ),
        st.integers(0, 2**32 - 1),
        st.integers(0, 255),
        st.integers(0, 2**32 - 1),
    ),
    max_size=6,
)


@st.composite
def clouds(draw):
    m = PointCloud2()
    m.header.stamp.sec = draw(st.integers(-(2**31), 2**31 - 1))
    m.header.stamp.nanosec = draw(st.integers(0, 2**32 - 1))
    m.header.frame_id = draw(ros_text)
    m.height = draw(st.integers(0, 2**32 - 1))
    m.width = draw(st.integers(0, 2**32 - 1))
    m.fields = draw(fields_st)
    m.is_bigendian = draw(st.booleans())
    m.point_step = draw(st.integers(0, 2**32 - 1))
    m.row_step = draw(st.integers(0, 2**32 - 1))
    m.data = draw(st.binary(max_size=257))
    m.is_dense = draw(st.booleans())
    return m


def assert_same(got, msg) -> None:
    """Every field of a read cloud equals the message's (``msg``: rclpy or rosbags)."""
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (
        msg.header.stamp.sec,
        msg.header.stamp.nanosec,
    )
    assert got.header.frame_id == msg.header.frame_id
    for k in ('height', 'width', 'point_step', 'row_step'):
        assert getattr(got, k) == getattr(msg, k), k
    assert got.is_bigendian == bool(msg.is_bigendian)
    assert got.is_dense == bool(msg.is_dense)
    assert [(f.name, f.offset, f.datatype, f.count) for f in got.fields] == [
        (f.name, f.offset, f.datatype, f.count) for f in msg.fields
    ]
    assert bytes(got.data) == bytes(msg.data)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(clouds())
def test_every_field_is_read_as_rclpy_and_rosbags_deserialize_it(msg):
    raw = serialize_message(msg)
    got = read_cloud(raw)
    assert_same(got, msg)
    assert_same(got, deserialize_message(raw, PointCloud2))
    assert_same(got, TYPESTORE.deserialize_cdr(raw, TYPE))
    head = read_cloud_header(raw)
    assert head == got.header


@settings(max_examples=100, deadline=None)
@given(clouds(), st.data())
def test_a_truncated_buffer_is_refused_with_a_reason(msg, data):
    raw = serialize_message(msg)
    cut = data.draw(st.integers(0, len(raw) - 1))
    try:
        got = read_cloud(raw[:cut])
    except CdrError as exc:
        assert 'CDR buffer' in str(exc) or 'fields' in str(exc)
    else:  # only the end padding after is_dense (< 4 bytes) was cut
        assert cut > len(raw) - 4
        assert_same(got, msg)


def test_the_points_are_a_view_on_the_buffer_not_a_copy():
    msg = PointCloud2(height=1, width=4, point_step=4, row_step=16, data=bytes(range(16)))
    raw = serialize_message(msg)
    got = read_cloud(raw)
    assert not got.data.flags.owndata and not got.data.flags.writeable
    assert np.shares_memory(got.data, np.frombuffer(raw, np.uint8))
    assert got.data.ctypes.data % 4 == np.frombuffer(raw, np.uint8).ctypes.data % 4


@pytest.mark.parametrize(
    'raw, match',
    [
        (b'\x00\x01', 'shorter than its 4-byte header'),
        (b'\x00\x07\x00\x00' + bytes(64), 'not plain CDR'),
        (b'\x00\x01\x00\x00' + bytes(8) + b'\x05\x00\x00\x00abcde', 'NUL-terminated'),
        (
            b'\x00\x01\x00\x00'
            + bytes(8)
            + b'\x01\x00\x00\x00\x00'
            + bytes(11)
            + b'\xff\xff\xff\x00',
            'declares 16777215 fields',
        ),
    ],
    ids=['short', 'xcdr2', 'no NUL', 'too many fields'],
)
def test_foreign_or_broken_buffers_are_refused(raw, match):
    with pytest.raises(CdrError, match=match):
        read_cloud(raw)
    with pytest.raises(ConversionError, match='serialized PointCloud2 unreadable'):
        serialized_cloud(raw)


def test_a_big_endian_encapsulation_is_read_too():
    """CDR_BE (00 00) as rosbags serializes it: the same values."""
    msg = TYPESTORE.deserialize_cdr(
        serialize_message(
            PointCloud2(height=2, width=3, point_step=7, row_step=21, data=bytes(range(42)))
        ),
        TYPE,
    )
    raw = bytes(TYPESTORE.serialize_cdr(msg, TYPE, little_endian=False))
    assert raw[:2] == b'\x00\x00'
    assert_same(read_cloud(raw), msg)


@pytest.fixture(scope='module')
def kinect():
    frame = load_frame('kinect_frame_0')
    if frame is None:
        pytest.skip(MISSING)
    return frame


@pytest.mark.parametrize('layout', list(LAYOUTS))
def test_real_driver_layouts_of_the_kinect_frame_give_the_points_rclpy_gives(kinect, layout):
    xyz, words = kinect
    msg = driver_cloud(xyz, words, layout, 'camera_color_optical_frame', 1234.5678)
    raw = serialize_message(msg)
    got = serialized_cloud(raw)
    assert_same(got, msg)
    a_xyz, a_rgb = cloud_xyz_rgb(got)
    b_xyz, b_rgb = cloud_xyz_rgb(deserialize_message(raw, PointCloud2))
    assert np.array_equal(a_xyz, b_xyz, equal_nan=True)
    assert np.array_equal(a_rgb, b_rgb)
    assert a_xyz.shape[0] == msg.height * msg.width
