"""Tests of terrain_som.ros.conversions: ROS messages <-> numpy, checked against struct oracles."""

import math
import struct

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Quaternion
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import OccupancyGrid
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

from terrain_som.core.features.colour import pack_rgb, unpack_rgb
from terrain_som.ros import conversions as cv
from terrain_som.ros import pointcloud as pc
from terrain_som.ros.conversions import ConversionError

SETTINGS = settings(max_examples=60, deadline=None)

# datatype -> (struct code, size in bytes)
STRUCT = {
    PointField.INT8: ('b', 1),
    PointField.UINT8: ('B', 1),
    PointField.INT16: ('h', 2),
    PointField.UINT16: ('H', 2),
    PointField.INT32: ('i', 4),
    PointField.UINT32: ('I', 4),
    PointField.FLOAT32: ('f', 4),
    PointField.FLOAT64: ('d', 8),
}
NAMES = ['x', 'y', 'z', 'rgb', 'rgba', 'intensity', 'ring', 't', 'normal_x', 'label', 'c']


def roundtrip(msg):
    """What a subscriber receives: the message serialized and deserialized by rclpy."""
    return deserialize_message(serialize_message(msg), type(msg))


def same(a, b):
    """Python values equal, NaN equal to NaN."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@st.composite
def layouts(draw, required=()):
    """Random PointField layout: names, datatypes, counts, gaps, tail padding, field order."""
    extra = [n for n in NAMES if n not in required]
    names = list(required) + draw(st.lists(st.sampled_from(extra), max_size=4, unique=True))
    names = draw(st.permutations(names)) if names else names
    if not names:
        names = ['x']
    fields, offset = [], 0
    for name in names:
        offset += draw(st.integers(0, 5))
        dt = draw(st.sampled_from(sorted(STRUCT)))
        count = draw(st.sampled_from([1, 1, 1, 2, 3])) if name not in required else 1
        fields.append(PointField(name=name, offset=offset, datatype=dt, count=count))
        offset += STRUCT[dt][1] * count
    point_step = offset + draw(st.integers(0, 8))
    listed = draw(st.permutations(fields))  # fields need not be sorted by offset
    return list(listed), point_step, draw(st.booleans())


def make_cloud(fields, point_step, big, height, width, row_pad, seed):
    """PointCloud2 with random bytes everywhere (padding too)."""
    msg = PointCloud2()
    msg.height, msg.width = height, width
    msg.fields, msg.is_bigendian = fields, big
    msg.point_step, msg.row_step = point_step, width * point_step + row_pad
    msg.data = np.random.default_rng(seed).bytes(msg.row_step * height)
    return msg


def oracle(msg, field, i, j):
    """Value(s) of one field of point (row i, column j) decoded with struct."""
    code, size = STRUCT[field.datatype]
    pos = i * msg.row_step + j * msg.point_step + field.offset
    vals = struct.unpack_from(
        ('>' if msg.is_bigendian else '<') + code * field.count, bytes(msg.data), pos
    )
    return list(vals)


# --------------------------------------------------------------------------- PointCloud2


@SETTINGS
@given(
    layouts(),
    st.integers(0, 4),
    st.integers(0, 6),
    st.integers(0, 9),
    st.integers(0, 2**32 - 1),
    st.booleans(),
)
def test_pointcloud2_to_array_matches_struct_decoding(
    layout, height, width, row_pad, seed, through_rclpy
):
    fields, point_step, big = layout
    msg = make_cloud(fields, point_step, big, height, width, row_pad, seed)
    if through_rclpy:
        msg = roundtrip(msg)
    arr = pc.pointcloud2_to_array(msg)
    assert arr.shape == (height, width)
    assert arr.dtype.itemsize == point_step
    for f in fields:
        assert arr.dtype[f.name].shape == (() if f.count == 1 else (f.count,))
        for i in range(height):
            for j in range(width):
                got = np.atleast_1d(arr[f.name][i, j]).tolist()
                want = oracle(msg, f, i, j)
                assert all(same(a, b) for a, b in zip(got, want, strict=True)), (f.name, i, j)
    if height and width:  # a view, padding or not
        assert np.shares_memory(arr, np.frombuffer(msg.data, np.uint8))


@SETTINGS
@given(
    layouts(),
    st.integers(0, 12),
    st.booleans(),
    st.integers(0, 2**32 - 1),
    st.sampled_from([None, 12.25, Time(sec=7, nanosec=5)]),
)
def test_array_to_pointcloud2_roundtrip(layout, n, organized, seed, stamp):
    fields, point_step, big = layout
    dtype = pc.pointfield_dtype(fields, point_step, big)
    shape = (3, n) if organized else (n,)
    raw = np.random.default_rng(seed).bytes(dtype.itemsize * int(np.prod(shape)))
    arr = np.frombuffer(raw, dtype).reshape(shape)
    msg = roundtrip(pc.array_to_pointcloud2(arr, 'cam', stamp))
    assert (msg.height, msg.width) == ((3, n) if organized else (1, n))
    assert msg.point_step == point_step and msg.row_step == point_step * n
    assert msg.header.frame_id == 'cam'
    want_stamp = (
        0 if stamp is None else 7_000_000_005 if isinstance(stamp, Time) else 12_250_000_000
    )
    assert cv.stamp_to_ns(msg.header.stamp) == want_stamp
    offsets = [f.offset for f in msg.fields]
    assert offsets == sorted(offsets)
    byname = {f.name: f for f in fields}
    for f in msg.fields:
        g = byname[f.name]
        assert (f.offset, f.datatype, f.count) == (g.offset, g.datatype, g.count)
    multibyte = any(STRUCT[f.datatype][1] > 1 for f in fields)
    assert msg.is_bigendian == (big and multibyte)
    back = pc.pointcloud2_to_array(msg)
    assert back.reshape(-1).tobytes() == arr.reshape(-1).tobytes()


def test_array_to_pointcloud2_refuses_bad_arrays():
    with pytest.raises(ConversionError, match='structured'):
        pc.array_to_pointcloud2(np.zeros((4, 3), np.float32))
    with pytest.raises(ConversionError, match=r'shape \(2, 2, 2\)'):
        pc.array_to_pointcloud2(np.zeros((2, 2, 2), [('x', '<f4')]))
    with pytest.raises(ConversionError, match="'x' has type float16"):
        pc.array_to_pointcloud2(np.zeros(3, [('x', '<f2')]))
    with pytest.raises(ConversionError, match='mix byte orders'):
        pc.array_to_pointcloud2(np.zeros(3, [('x', '<f4'), ('y', '>f4')]))


@SETTINGS
@given(
    st.integers(0, 5),
    st.integers(0, 5),
    st.sampled_from([16, 20, 32]),
    st.booleans(),
    st.integers(0, 2**32 - 1),
    st.floats(0.0, 1.0),
    st.booleans(),
)
def test_xyz_rgb_cloud_nan_points_and_colours(h, w, point_step, rgba, seed, nan_rate, colour):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0.0, 3.0, (h, w, 3)).astype(np.float32)
    xyz[rng.random((h, w, 3)) < nan_rate] = np.nan
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    msg = roundtrip(
        pc.xyz_rgb_to_pointcloud2(xyz, rgb if colour else None, 'cam', 3.5, point_step, rgba)
    )
    assert (msg.height, msg.width, msg.point_step) == (h, w, point_step)
    assert msg.is_dense == bool(np.isfinite(xyz).all())
    unorganized = roundtrip(pc.xyz_rgb_to_pointcloud2(xyz.reshape(-1, 3), None))
    assert (unorganized.height, unorganized.width) == (1, h * w)
    assert unorganized.is_dense == msg.is_dense
    assert np.array_equal(pc.cloud_xyz_rgb(unorganized)[0], xyz.reshape(-1, 3), equal_nan=True)
    names = [f.name for f in msg.fields]
    if not colour:
        assert names == ['x', 'y', 'z']
        got_xyz, got_rgb = pc.cloud_xyz_rgb(msg)
        assert got_rgb is None
        assert np.array_equal(got_xyz, xyz.reshape(-1, 3), equal_nan=True)
        return
    assert names == ['x', 'y', 'z', 'rgba' if rgba else 'rgb']
    assert msg.fields[3].offset == (16 if point_step >= 20 else 12)
    assert msg.fields[3].datatype == (PointField.UINT32 if rgba else PointField.FLOAT32)
    got_xyz, got_rgb = pc.cloud_xyz_rgb(msg)
    assert got_xyz.dtype == np.float32 and got_xyz.flags.c_contiguous
    assert got_xyz.shape == (h * w, 3) and got_rgb.shape == (h * w, 3)
    assert np.array_equal(got_xyz, xyz.reshape(-1, 3), equal_nan=True)
    assert np.array_equal(got_rgb, rgb.reshape(-1, 3))
    # packed values are 0x00RRGGBB, checked on the raw bytes with struct
    raw = bytes(msg.data)
    for k in range(min(h * w, 5)):
        i, j = divmod(k, w)
        (v,) = struct.unpack_from(
            '<I', raw, i * msg.row_step + j * point_step + msg.fields[3].offset
        )
        r, g, b = (int(c) for c in rgb[i, j])
        assert v == (r << 16) | (g << 8) | b


@SETTINGS
@given(
    st.sampled_from([0, 0, 4, 8, 1, 2, 3, 5]),
    st.sampled_from([0, 0, 4, 1, 2, 3, 9]),
    st.booleans(),
    st.sampled_from(['rgb', 'rgba', None]),
    st.sampled_from([4, 4, 8, 20, 1, 2, 3]),
    st.sampled_from([0, 0, 4, 8, 1, 3]),
    st.integers(1, 4),
    st.integers(1, 5),
    st.integers(0, 2**32 - 1),
)
def test_cloud_xyz_rgb_standard_layouts(
    xyz_offset, colour_gap, big, colour, tail, row_pad, height, width, seed
):
    """x y z float32 at o, o+4, o+8 (fast path when aligned and little-endian) + colour."""
    fields = [
        PointField(name=n, offset=xyz_offset + 4 * k, datatype=PointField.FLOAT32, count=1)
        for k, n in enumerate('xyz')
    ]
    end = xyz_offset + 12
    if colour is not None:
        dt = PointField.FLOAT32 if colour == 'rgb' else PointField.UINT32
        fields.append(PointField(name=colour, offset=end + colour_gap, datatype=dt, count=1))
        end += colour_gap + 4
    msg = make_cloud(fields, end + tail, big, height, width, row_pad, seed)
    msg = roundtrip(msg)
    if big:  # refused by default: no driver publishes big-endian clouds
        with pytest.raises(ConversionError, match='big-endian'):
            pc.cloud_xyz_rgb(msg)
    xyz, rgb = pc.cloud_xyz_rgb(msg, allow_big_endian=True)
    order = '>' if big else '<'
    for k in range(height * width):
        i, j = divmod(k, width)
        want = [np.float32(v) for f in fields[:3] for v in oracle(msg, f, i, j)]
        assert np.array_equal(xyz[k], np.array(want, np.float32), equal_nan=True)
        if colour is None:
            continue
        pos = i * msg.row_step + j * msg.point_step + fields[3].offset
        (v,) = struct.unpack_from(order + 'I', bytes(msg.data), pos)
        assert rgb[k].tolist() == [(v >> 16) & 255, (v >> 8) & 255, v & 255]
    if colour is None:
        assert rgb is None


@SETTINGS
@given(
    layouts(required=('x', 'y', 'z')),
    st.integers(1, 3),
    st.integers(1, 5),
    st.integers(0, 6),
    st.integers(0, 2**32 - 1),
)
def test_cloud_xyz_rgb_any_field_types(layout, height, width, row_pad, seed):
    """x, y, z of any datatype are cast to float32; colour only from 4-byte rgb/rgba."""
    fields, point_step, big = layout
    msg = make_cloud(fields, point_step, big, height, width, row_pad, seed)
    byname = {f.name: f for f in fields}
    colour = next((byname[n] for n in ('rgb', 'rgba') if n in byname), None)
    if colour is not None and (STRUCT[colour.datatype][1] != 4 or colour.count != 1):
        with pytest.raises(ConversionError, match=f"'{colour.name}'"):
            pc.cloud_xyz_rgb(msg, allow_big_endian=True)
        return
    xyz, rgb = pc.cloud_xyz_rgb(msg, allow_big_endian=True)
    for k in range(height * width):
        i, j = divmod(k, width)
        with np.errstate(over='ignore'):  # float64 beyond float32 -> inf
            want = np.array([oracle(msg, byname[n], i, j)[0] for n in 'xyz']).astype(np.float32)
        assert np.array_equal(xyz[k], want, equal_nan=True)
    assert (rgb is None) == (colour is None)


def test_cloud_xyz_rgb_separate_uint8_channels_and_empty_cloud():
    dt = np.dtype(
        [('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('r', 'u1'), ('g', 'u1'), ('b', 'u1')]
    )
    arr = np.zeros(3, dt)
    arr['x'] = [1, 2, 3]
    arr['r'], arr['g'], arr['b'] = [10, 20, 30], [40, 50, 60], [70, 80, 90]
    xyz, rgb = pc.cloud_xyz_rgb(pc.array_to_pointcloud2(arr))
    assert xyz[:, 0].tolist() == [1.0, 2.0, 3.0]
    assert rgb.tolist() == [[10, 40, 70], [20, 50, 80], [30, 60, 90]]
    xyz, rgb = pc.cloud_xyz_rgb(
        pc.xyz_rgb_to_pointcloud2(np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    )
    assert xyz.shape == (0, 3) and rgb.shape == (0, 3)


@SETTINGS
@given(st.sampled_from('xyz'), st.integers(0, 2))
def test_cloud_xyz_rgb_refuses_missing_coordinate(missing, extra):
    names = [n for n in 'xyz' if n != missing] + ['intensity'] * min(extra, 1)
    fields = [
        PointField(name=n, offset=4 * k, datatype=PointField.FLOAT32, count=1)
        for k, n in enumerate(names)
    ]
    msg = make_cloud(fields, 4 * len(names), False, 2, 3, 0, 0)
    with pytest.raises(ConversionError, match=f"no '{missing}' field") as exc:
        pc.cloud_xyz_rgb(msg)
    for n in names:
        assert n in str(exc.value)


# --------------------------------------------------------------------------- refusals


@SETTINGS
@given(
    layouts(),
    st.integers(1, 4),
    st.integers(1, 5),
    st.integers(0, 5),
    st.integers(-20, 20).filter(lambda d: d != 0),
)
def test_refuses_data_length_mismatch(layout, height, width, row_pad, delta):
    fields, point_step, big = layout
    msg = make_cloud(fields, point_step, big, height, width, row_pad, 1)
    need = msg.row_step * height
    msg.data = bytes(max(0, need + delta))
    if len(msg.data) == need:
        return
    for fn in (pc.pointcloud2_to_array, pc.cloud_xyz_rgb):
        with pytest.raises(ConversionError) as exc:
            fn(msg)
        text = str(exc.value)
        assert f'{len(msg.data)} bytes' in text and f'= {need}' in text
        assert f'row_step {msg.row_step}' in text and f'height {height}' in text


@SETTINGS
@given(layouts(), st.integers(1, 5), st.integers(1, 40))
def test_refuses_row_step_below_width_times_point_step(layout, width, short):
    fields, point_step, big = layout
    msg = make_cloud(fields, point_step, big, 2, width, 0, 2)
    msg.row_step = max(0, width * point_step - short)
    msg.data = bytes(msg.row_step * 2)
    with pytest.raises(ConversionError) as exc:
        pc.pointcloud2_to_array(msg)
    assert f'row_step {msg.row_step} < width {width} * point_step {point_step}' in str(exc.value)


@SETTINGS
@given(layouts(), st.data())
def test_refuses_overlapping_fields(layout, data):
    fields, point_step, big = layout
    victim = data.draw(st.sampled_from(fields))
    size = STRUCT[victim.datatype][1] * victim.count
    dt = data.draw(st.sampled_from(sorted(STRUCT)))
    start = data.draw(
        st.integers(max(0, victim.offset - STRUCT[dt][1] + 1), victim.offset + size - 1)
    )
    intruder = PointField(name='intruder', offset=start, datatype=dt, count=1)
    step = max(point_step, start + STRUCT[dt][1])
    for fn in (
        lambda: pc.pointfield_dtype(fields + [intruder], step, big),
        lambda: pc.pointcloud2_to_array(make_cloud(fields + [intruder], step, big, 1, 2, 0, 3)),
    ):
        with pytest.raises(ConversionError) as exc:
            fn()
        text = str(exc.value)
        assert 'overlap' in text and "'intruder'" in text
    # the first-overlapping pair is named; with one intruder the other is a real field
    assert any(f"'{f.name}'" in text for f in fields)


@SETTINGS
@given(layouts(), st.integers(1, 8))
def test_refuses_point_step_too_small(layout, short):
    fields, point_step, big = layout
    end = max(f.offset + STRUCT[f.datatype][1] * f.count for f in fields)
    step = end - short
    assume(step > 0)  # point_step 0: test_refuses_bad_...
    msg = make_cloud(fields, step, big, 1, 3, 0, 4)
    with pytest.raises(ConversionError) as exc:
        pc.pointcloud2_to_array(msg)
    text = str(exc.value)
    assert f'beyond point_step {step}' in text and 'too small' in text


def test_refuses_bad_pointfields():
    f32 = PointField.FLOAT32
    with pytest.raises(ConversionError, match='datatype 9'):
        pc.pointfield_dtype([PointField(name='x', offset=0, datatype=9, count=1)], 8, False)
    with pytest.raises(ConversionError, match='count 0'):
        pc.pointfield_dtype([PointField(name='x', offset=0, datatype=f32, count=0)], 8, False)
    with pytest.raises(ConversionError, match=r"'x' appears more than once \(offsets 0 and 4"):
        pc.pointfield_dtype(
            [
                PointField(name='x', offset=0, datatype=f32, count=1),
                PointField(name='x', offset=4, datatype=f32, count=1),
            ],
            8,
            False,
        )
    with pytest.raises(ConversionError, match='empty name'):
        pc.pointfield_dtype([PointField(name='', offset=0, datatype=f32, count=1)], 8, False)
    msg = make_cloud([PointField(name='x', offset=0, datatype=f32, count=1)], 0, False, 1, 2, 0, 0)
    with pytest.raises(ConversionError, match='point_step 0'):
        pc.pointcloud2_to_array(msg)


def test_pointfield_dtype_counts_and_depth_image_proc_layout():
    fields = [
        PointField(name=n, offset=o, datatype=PointField.FLOAT32, count=1)
        for n, o in (('x', 0), ('y', 4), ('z', 8), ('rgb', 16))
    ]
    dt = pc.pointfield_dtype(fields, 32, False)
    assert dt.itemsize == 32 and [dt.fields[n][1] for n in 'xyz'] == [0, 4, 8]
    assert pc.make_xyz_rgb_dtype(32) == dt
    dt = pc.pointfield_dtype(
        [PointField(name='n', offset=2, datatype=PointField.INT16, count=3)], 9, True
    )
    assert dt['n'].shape == (3,) and dt['n'].base == np.dtype('>i2')
    with pytest.raises(ConversionError, match='point_step 12 is too small'):
        pc.make_xyz_rgb_dtype(12)


# --------------------------------------------------------------------------- colours


@SETTINGS
@given(
    st.lists(st.integers(0, 2**32 - 1), min_size=0, max_size=40),
    st.sampled_from(['<u4', '>u4', '<f4', '>f4', '<i4']),
)
def test_unpack_rgb_field_matches_bit_arithmetic(words, dtype):
    u = np.array(words, dtype='<u4')
    # reinterpret the same 32-bit words (NaN patterns included) in the requested type
    values = u.astype(dtype) if dtype[1] == 'u' else u.view('<' + dtype[1:]).astype(dtype)
    got = unpack_rgb(values)
    assert got.shape == (len(words), 3) and got.dtype == np.uint8
    assert got.tolist() == [[(w >> 16) & 255, (w >> 8) & 255, w & 255] for w in words]


@SETTINGS
@given(st.lists(st.tuples(*[st.integers(0, 255)] * 3), max_size=30), st.integers(0, 255))
def test_pack_unpack_rgb_roundtrip(colours, alpha):
    rgb = np.array(colours, np.uint8).reshape(-1, 3)
    packed = pack_rgb(rgb, alpha)
    assert packed.dtype == np.uint32
    assert (packed >> 24).tolist() == [alpha] * len(colours)
    assert unpack_rgb(packed).tolist() == rgb.tolist()
    assert unpack_rgb(packed.view(np.float32)).tolist() == rgb.tolist()


def test_colour_refusals():
    with pytest.raises(ValueError, match='float64'):
        unpack_rgb(np.zeros(3, np.float64))
    with pytest.raises(ValueError, match='0..255, got -1..300'):
        pack_rgb(np.array([[-1, 0, 300]]))
    with pytest.raises(ConversionError, match='0..255, got -1..300'):
        pc.xyz_rgb_to_pointcloud2(np.zeros((1, 3)), np.array([[-1, 0, 300]]))
    with pytest.raises(ConversionError, match=r'rgb shape \(2, 3\) does not match'):
        pc.xyz_rgb_to_pointcloud2(np.zeros((3, 3)), np.zeros((2, 3), np.uint8))


# --------------------------------------------------------------------------- OccupancyGrid


@SETTINGS
@given(
    st.integers(0, 30),
    st.integers(0, 30),
    st.integers(0, 2**32 - 1),
    st.floats(0.01, 2.0),
    st.floats(-100, 100),
    st.floats(-100, 100),
    st.floats(-math.pi, math.pi),
    st.sampled_from([np.int8, np.int16, np.int64]),
)
def test_occupancy_grid_roundtrip_and_indexing(h, w, seed, res, ox, oy, yaw, dtype):
    rng = np.random.default_rng(seed)
    grid = rng.integers(-1, 101, (h, w)).astype(dtype)
    msg = roundtrip(
        cv.array_to_occupancy_grid(grid, res, (ox, oy), 'map', 2.5, origin_z=0.5, origin_yaw=yaw)
    )
    assert (msg.info.width, msg.info.height) == (w, h)
    assert cv.stamp_to_ns(msg.header.stamp) == cv.stamp_to_ns(msg.info.map_load_time)
    back = cv.occupancy_grid_to_array(msg)
    assert back.dtype == np.int8 and back.shape == (h, w)
    assert np.array_equal(back, grid)
    data = bytes(msg.data)
    for _ in range(5 if h * w else 0):  # index x + y * width, row-major
        x, y = int(rng.integers(w)), int(rng.integers(h))
        assert struct.unpack_from('b', data, x + y * w)[0] == grid[y, x]
    info = cv.grid_info(msg)
    assert info.resolution == pytest.approx(res, rel=1e-6)  # float32 on the wire
    assert (info.width, info.height) == (w, h) and info['height'] == h
    assert (info.origin_x, info.origin_y, info.origin_z) == (ox, oy, 0.5)
    assert math.isclose(math.remainder(info.origin_yaw - yaw, 2 * math.pi), 0.0, abs_tol=1e-9)


def test_occupancy_grid_refusals():
    msg = cv.array_to_occupancy_grid(np.zeros((3, 4), np.int8), 0.1, (0.0, 0.0))
    msg.info.width = 5
    with pytest.raises(ConversionError, match=r'12 cells but width 5 \* height 3 = 15'):
        cv.occupancy_grid_to_array(msg)
    with pytest.raises(ConversionError, match='-1 or 0..100, got -1..101'):
        cv.array_to_occupancy_grid(np.array([[-1, 101]]), 0.1, (0.0, 0.0))
    with pytest.raises(ConversionError, match='integers'):
        cv.array_to_occupancy_grid(np.zeros((2, 2)), 0.1, (0.0, 0.0))
    with pytest.raises(ConversionError, match='2-D'):
        cv.array_to_occupancy_grid(np.zeros(4, np.int8), 0.1, (0.0, 0.0))
    with pytest.raises(ConversionError, match='resolution 0.0'):
        cv.array_to_occupancy_grid(np.zeros((2, 2), np.int8), 0.0, (0.0, 0.0))
    bad = OccupancyGrid()
    with pytest.raises(ConversionError, match='resolution 0.0'):
        cv.grid_info(bad)


# --------------------------------------------------------------------------- MultiArray


@SETTINGS
@given(st.lists(st.integers(0, 5), max_size=4), st.integers(0, 2**32 - 1))
def test_multiarray_roundtrip(shape, seed):
    arr = np.random.default_rng(seed).normal(size=shape).astype(np.float32)
    labels = [f'd{i}' for i in range(len(shape))]
    msg = roundtrip(cv.array_to_multiarray(arr, labels))
    dims = msg.layout.dim
    assert [d.label for d in dims] == labels and [d.size for d in dims] == shape
    assert [d.stride for d in dims] == [int(np.prod(shape[i:])) for i in range(len(shape))]
    back = cv.multiarray_to_array(msg)
    assert back.shape == (tuple(shape) if shape else (1,))  # 0-d: empty layout, 1 value
    assert np.array_equal(back, arr.reshape(back.shape))


@SETTINGS
@given(
    st.lists(st.tuples(st.integers(1, 4), st.integers(0, 3)), min_size=1, max_size=4),
    st.integers(0, 7),
    st.integers(0, 2**32 - 1),
)
def test_multiarray_padded_layout_and_offset(dims, offset, seed):
    """dim[i].stride spans one index of dim i-1; strides beyond the sizes are padding."""
    sizes = [s for s, _ in dims]
    padded = [s + p for s, p in dims]
    backing = np.random.default_rng(seed).normal(size=padded).astype(np.float32)
    msg = Float32MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=f'd{i}', size=s, stride=int(np.prod(padded[i:])))
        for i, s in enumerate(sizes)
    ]
    msg.layout.data_offset = offset
    msg.data = np.concatenate([np.full(offset, 99.0, np.float32), backing.ravel()]).tolist()
    msg = roundtrip(msg)
    got = cv.multiarray_to_array(msg)
    want = backing[tuple(slice(0, s) for s in sizes)]
    assert got.shape == tuple(sizes) and np.array_equal(got, want)
    assert np.shares_memory(got, np.frombuffer(msg.data, np.float32))
    # the ROS formula, element by element
    flat = np.asarray(msg.data)
    steps = [d.stride for d in msg.layout.dim[1:]] + [1]
    for idx in np.ndindex(*sizes):
        assert got[idx] == flat[offset + sum(i * s for i, s in zip(idx, steps))]


def test_multiarray_empty_layout_zero_strides_and_refusals():
    msg = Float32MultiArray(data=[1.0, 2.0, 3.0, 4.0])
    assert cv.multiarray_to_array(msg).tolist() == [1.0, 2.0, 3.0, 4.0]
    msg.layout.data_offset = 1
    assert cv.multiarray_to_array(msg).tolist() == [2.0, 3.0, 4.0]
    msg.layout.data_offset = 0
    msg.layout.dim = [MultiArrayDimension(size=2), MultiArrayDimension(size=2)]
    assert cv.multiarray_to_array(msg).tolist() == [[1.0, 2.0], [3.0, 4.0]]
    msg.layout.dim = [MultiArrayDimension(size=2, stride=6), MultiArrayDimension(size=3, stride=3)]
    with pytest.raises(ConversionError, match=r'needs 6 data elements .* data has 4'):
        cv.multiarray_to_array(msg)
    msg.layout.dim = [
        MultiArrayDimension(label='rows', size=2, stride=4),
        MultiArrayDimension(label='cols', size=3, stride=2),
    ]
    with pytest.raises(ConversionError, match=r"dim 1 \('cols'\) has stride 2 < size 3"):
        cv.multiarray_to_array(msg)
    msg.layout.dim = []
    msg.layout.data_offset = 9
    with pytest.raises(ConversionError, match='data_offset 9 is beyond the 4'):
        cv.multiarray_to_array(msg)
    with pytest.raises(ConversionError, match='2 labels for an array of 3 dimensions'):
        cv.array_to_multiarray(np.zeros((1, 2, 3)), ['a', 'b'])


# --------------------------------------------------------------------------- stamps, yaw


@SETTINGS
@given(st.floats(0.0, 2.0e9))
def test_seconds_to_stamp_roundtrip(t):
    stamp = cv.seconds_to_stamp(t)
    assert 0 <= stamp.nanosec < 1_000_000_000
    err = abs(cv.stamp_to_seconds(stamp) - t)
    assert err <= 0.5e-9 + 2 * np.spacing(t)
    assert cv.stamp_to_ns(stamp) == stamp.sec * 10**9 + stamp.nanosec


@SETTINGS
@given(st.integers(-(2**31) * 10**9, (2**31 - 1) * 10**9))
def test_ns_stamp_exact(ns):
    stamp = cv.ns_to_stamp(ns)
    assert cv.stamp_to_ns(stamp) == ns and 0 <= stamp.nanosec < 10**9


def test_stamp_edge_cases():
    s = cv.seconds_to_stamp(0.9999999999)  # rounds up: carry into sec
    assert (s.sec, s.nanosec) == (1, 0)
    s = cv.seconds_to_stamp(-1.25)
    assert (s.sec, s.nanosec) == (-2, 750_000_000)
    with pytest.raises(ConversionError, match='non-finite'):
        cv.seconds_to_stamp(float('nan'))
    with pytest.raises(ConversionError, match='int32'):
        cv.seconds_to_stamp(3.0e9)


@SETTINGS
@given(st.floats(-math.pi, math.pi), st.floats(0.01, 100.0))
def test_yaw_quaternion_roundtrip(yaw, scale):
    q = cv.yaw_to_quaternion(yaw)
    assert isinstance(q, Quaternion)
    assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, rel_tol=1e-12)
    back = cv.quaternion_to_yaw(q)
    assert math.isclose(math.remainder(back - yaw, 2 * math.pi), 0.0, abs_tol=1e-9)
    scaled = Quaternion(x=q.x * scale, y=q.y * scale, z=q.z * scale, w=q.w * scale)
    assert math.isclose(
        math.remainder(cv.quaternion_to_yaw(scaled) - yaw, 2 * math.pi), 0.0, abs_tol=1e-9
    )


def test_quaternion_to_yaw_of_tilted_orientation():
    # 90 deg about z then 30 deg roll about the body x: the heading stays 90 deg
    h, r = math.pi / 4, math.pi / 12
    qz = (0.0, 0.0, math.sin(h), math.cos(h))
    qx = (math.sin(r), 0.0, 0.0, math.cos(r))
    x1, y1, z1, w1 = qz
    x2, y2, z2, w2 = qx
    q = Quaternion(
        x=w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        y=w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        z=w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w=w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    )
    assert cv.quaternion_to_yaw(q) == pytest.approx(math.pi / 2, abs=1e-12)


# --------------------------------------------------------------------------- Image, checksum
@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 12),
    st.integers(1, 12),
    st.sampled_from(['32FC1', '8UC1', 'mono8']),
    st.integers(0, 7),
)
def test_image_round_trip_with_any_row_padding(h, w, encoding, pad):
    rng = np.random.default_rng(h * 100 + w)
    dt = cv.IMAGE_ENCODINGS[encoding]
    a = (rng.uniform(0, 200, (h, w))).astype(dt)
    msg = cv.array_to_image(a, encoding, 'odom', 1.5)
    assert (msg.height, msg.width, msg.step, msg.is_bigendian) == (h, w, w * dt.itemsize, 0)
    assert msg.header.frame_id == 'odom' and msg.header.stamp.sec == 1
    np.testing.assert_array_equal(cv.image_to_array(msg), a)
    # a publisher that pads its rows: same pixels
    padded = np.zeros((h, w * dt.itemsize + pad), np.uint8)
    padded[:, : w * dt.itemsize] = np.ascontiguousarray(a).view(np.uint8).reshape(h, -1)
    msg.step = w * dt.itemsize + pad
    msg.data = cv.to_byte_array(padded)
    np.testing.assert_array_equal(cv.image_to_array(msg), a)


def test_image_refuses_what_it_cannot_read():
    msg = cv.array_to_image(np.zeros((2, 3), np.float32), '32FC1')
    msg.step = 8  # < 3 * 4
    with pytest.raises(cv.ConversionError, match='step'):
        cv.image_to_array(msg)
    with pytest.raises(cv.ConversionError, match='encoding'):
        cv.array_to_image(np.zeros((2, 2)), 'rgb8')
    with pytest.raises(cv.ConversionError, match='2-D'):
        cv.array_to_image(np.zeros(4), '8UC1')


def test_data_checksum_is_crc32_of_the_data_bytes():
    import zlib

    a = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    msg = cv.array_to_multiarray(a, labels=['rows', 'cols', 'dim'])
    assert cv.data_checksum(msg) == zlib.crc32(a.astype('<f4').tobytes())
    b = a.copy()
    b[1, 2, 3] += 1e-3
    assert cv.data_checksum(cv.array_to_multiarray(b)) != cv.data_checksum(msg)
