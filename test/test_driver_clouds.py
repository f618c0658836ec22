"""Real drivers' PointCloud2 layouts: the same frame gives the same cells and features.

``kinect_frame_0`` (PCL test data) re-packed as depth_image_proc / Azure Kinect, RealSense
(dense and ordered), ZED and PCL's XYZRGBA lay it out (test/driver_clouds.py); through
the conversions and the fused kernel, and through the feature node over DDS.  Also:
exact (0, 0, 0) and points closer than min_range are invalid, and the float ``rgb`` of
``office1`` (alpha 0) and the uint32 ``rgba`` of the Kinect frame (alpha 255) give the
same a*, b* for the same colours.
"""

from __future__ import annotations

import numpy as np
import pytest
from driver_clouds import LAYOUTS, driver_cloud, load_frame, pack
from fixtures import MISSING
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2

from terrain_som.core.features import FeatureGrid
from terrain_som.core.poses import pose_matrix_xyz_rpy
from terrain_som.ros.conversions import ConversionError
from terrain_som.ros.pointcloud import cloud_xyz_rgb

#: map_T_camera of the core tests: the default base_link -> optical extrinsic at (1, 2).
CAMERA = pose_matrix_xyz_rpy((1.12, 2.0, 0.25), (-2.2689280275926285, 0.0, -1.5707963267948966))


@pytest.fixture(scope='module')
def kinect():
    frame = load_frame('kinect_frame_0')
    if frame is None:
        pytest.skip(MISSING)
    return frame


def _received(msg: PointCloud2) -> PointCloud2:
    """The message as a subscriber gets it (serialized and deserialized by rclpy)."""
    return deserialize_message(serialize_message(msg), PointCloud2)


def _grid_of(msg: PointCloud2, min_range: float = 0.1) -> FeatureGrid:
    grid = FeatureGrid(min_points=8)
    xyz, rgb = cloud_xyz_rgb(msg)
    grid.integrate_cloud(xyz, rgb, transform=CAMERA, max_range=3.0, min_range=min_range)
    return grid


def _features(grid: FeatureGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    fs = grid.descriptors()
    return fs.indices, fs.d_sa, fs.count


def test_every_driver_layout_of_the_kinect_frame_gives_the_same_features(kinect):
    xyz, words = kinect
    n_bad = int((~np.isfinite(xyz).all(axis=-1)).sum())
    assert n_bad == 35625
    grids = {
        layout: _grid_of(_received(driver_cloud(xyz, words, layout, 'camera', 1.0)))
        for layout in LAYOUTS
    }
    ref = _features(grids['depth_image_proc'])
    assert len(ref[0]) > 150 and np.isfinite(ref[1]).all()  # coloured cells, all complete
    for layout, grid in grids.items():
        got = _features(grid)
        for a, b in zip(got, ref):
            assert np.array_equal(a, b), layout  # bit for bit: same points, same order
        c = grid.counters
        assert c['accepted'] == 640 * 480 - n_bad, layout
        invalid = LAYOUTS[layout][4]
        assert c['invalid'] == (n_bad if invalid == 'nan' else 0), layout
        assert c['zero'] == (n_bad if invalid == 'zero' else 0), layout  # no cell of zeros
        assert c['too_close'] == c['beyond_range'] == 0, layout
    # the packed words straight into the kernel (mode 1): the same as the gathered bytes
    for layout in ('zed', 'pcl_rgba'):
        arr = pack(xyz, words, layout).reshape(-1)
        grid = FeatureGrid(min_points=8)
        colour = arr[LAYOUTS[layout][2]]
        pts = np.stack([arr['x'], arr['y'], arr['z']], axis=1)
        grid.integrate_cloud(pts, colour, transform=CAMERA, max_range=3.0, min_range=0.1)
        for a, b in zip(_features(grid), ref):
            assert np.array_equal(a, b), layout


def test_zed_packed_float_is_not_a_number_and_reads_as_its_colour(kinect):
    xyz, words = kinect
    arr = pack(xyz, words, 'zed')
    # alpha 255 sets the sign and 7 exponent bits; R >= 128 sets the 8th: NaN (or -inf),
    # else a float below -1.7e38.  Only the bits mean something.
    red = (words >> 16) & 255
    assert (~np.isfinite(arr['rgb'][red >= 128])).all() and (red >= 128).sum() > 1000
    assert (arr['rgb'][red < 128] < -1.7e38).all()
    _, rgb = cloud_xyz_rgb(_received(driver_cloud(xyz, words, 'zed', 'camera', 1.0)))
    w = words.reshape(-1)
    want = np.stack([(w >> 16) & 255, (w >> 8) & 255, w & 255], axis=1).astype(np.uint8)
    assert np.array_equal(rgb, want)


def test_big_endian_cloud_is_refused_clearly(kinect):
    xyz, words = kinect
    msg = driver_cloud(xyz[:2, :2], words[:2, :2], 'depth_image_proc', 'camera', 1.0)
    msg.is_bigendian = True
    with pytest.raises(ConversionError, match='big-endian.*refused'):
        cloud_xyz_rgb(msg)


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 400),
    seed=st.integers(0, 2**32 - 1),
    min_range=st.floats(0.0, 0.5),
    zero_rate=st.floats(0.0, 0.5),
)
def test_zero_and_too_close_points_make_no_cell(n, seed, min_range, zero_rate):
    """Exact (0, 0, 0) is invalid, a point closer than min_range left out: the grid is that
    of the other points alone, and each is counted."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1.0, 1.0, (n, 3)).astype(np.float32)
    pts[rng.random(n) < zero_rate] = 0.0
    rgb = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    r2 = (pts.astype(np.float64) ** 2).sum(axis=1)  # as the kernel: x*x + y*y + z*z
    zero = (pts == 0).all(axis=1)
    close = ~zero & (r2 < min_range * min_range)
    keep = ~zero & ~close
    a, b = FeatureGrid(min_points=1), FeatureGrid(min_points=1)
    T = pose_matrix_xyz_rpy((0.3, -0.2, 0.4), (0.1, -0.2, 0.3))
    assert a.integrate_cloud(pts, rgb, transform=T, min_range=min_range) == int(keep.sum())
    b.integrate_cloud(pts[keep], rgb[keep], transform=T)
    assert a.counters['zero'] == int(zero.sum()) and a.counters['too_close'] == int(close.sum())
    np.testing.assert_array_equal(a.snapshot_stats().count, b.snapshot_stats().count)
    for x, y in zip(_features(a), _features(b)):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match='min_range'):
        a.integrate_cloud(pts, rgb, max_range=2.0, min_range=2.0)


def test_office1_float_rgb_and_kinect_rgba_give_the_same_ab_for_the_same_colours():
    """office1 packs float32 rgb with alpha 0, the Kinect frame uint32 rgba with alpha 255:
    for the 2192 colours both frames hold, the a*, b* of a cell are the same."""
    office, kinect = load_frame('office1'), load_frame('kinect_frame_0')
    if office is None or kinect is None:
        pytest.skip(MISSING)
    w_office, w_kinect = office[1].reshape(-1), kinect[1].reshape(-1)
    assert set(np.unique(w_office >> 24)) == {0} and set(np.unique(w_kinect >> 24)) == {255}
    common, i_office, i_kinect = np.intersect1d(
        w_office & 0xFFFFFF, w_kinect & 0xFFFFFF, return_indices=True
    )
    assert len(common) == 2192
    # one cell per colour, four points around the centre of cell (k // 50, k % 50)
    k = np.repeat(np.arange(len(common)), 4)
    dx, dy = (
        np.tile([-0.02, 0.02, 0.02, -0.02], len(common)),
        np.tile([-0.02, -0.02, 0.02, 0.02], len(common)),
    )
    dz = np.tile([0.0, 0.01, 0.0, 0.005], len(common))
    xyz = np.stack([0.1 * (k % 50) + 0.05 + dx, 0.1 * (k // 50) + 0.05 + dy, 1.0 + dz], axis=1)
    ab = []
    for words, idx, layout in (
        (w_office, i_office, 'depth_image_proc'),
        (w_kinect, i_kinect, 'pcl_rgba'),
    ):
        cloud = driver_cloud(xyz.astype(np.float32), np.repeat(words[idx], 4), layout, 'odom', 1.0)
        msg = _received(cloud)
        assert msg.fields[3].name == LAYOUTS[layout][2]
        grid = FeatureGrid(resolution=0.1, size=(5.0, 5.0), origin=(0.0, 0.0), min_points=4)
        grid.integrate_cloud(*cloud_xyz_rgb(msg))
        fs = grid.descriptors()
        order = np.lexsort((fs.indices[:, 1], fs.indices[:, 0]))
        ab.append(fs.d_sa[order, 3:5])
    assert ab[0].shape == (len(common), 2) and np.isfinite(ab[0]).all()
    np.testing.assert_array_equal(ab[0], ab[1])
    assert np.ptp(ab[0][:, 0]) > 20  # the colours differ: a real comparison


def _odom(t: float, x: float, y: float):
    from nav_msgs.msg import Odometry

    from terrain_som.ros.conversions import seconds_to_stamp

    m = Odometry()
    m.header.stamp = seconds_to_stamp(t)
    m.header.frame_id, m.child_frame_id = 'odom', 'base_link'
    m.pose.pose.position.x, m.pose.pose.position.y = x, y
    m.pose.pose.orientation.w = 1.0
    return m


@pytest.mark.ros
def test_feature_node_gives_the_same_features_for_every_driver_layout_over_dds(kinect):
    """Each layout of the Kinect frame, published to a fresh feature node over DDS (placed
    with odometry and the default extrinsic): identical /terrain_som/features; the ordered
    layout's zeros make no cell; a big-endian cloud is refused and counted as malformed."""
    from rosgraph import RosGraph

    from terrain_som.ros import topics
    from terrain_som.ros.nodes.feature_node import FeatureNode
    from terrain_som.ros.pointcloud import pointcloud2_to_array

    xyz, words = kinect
    n_bad = int((~np.isfinite(xyz).all(axis=-1)).sum())
    got = {}
    for layout in (*LAYOUTS, 'big_endian'):
        params = {'cloud_reliability': 'reliable', 'publish_rate': 20.0}
        with RosGraph({FeatureNode: params}) as g:
            node = g.node(FeatureNode)
            out = g.collect(PointCloud2, topics.FEATURES, topics.reliable_qos(5))
            g.wait_matched_publishers(topics.FEATURES)
            odom = g.publisher(odom_type(), topics.ODOM, topics.reliable_qos(10))
            points = g.publisher(PointCloud2, topics.CAMERA_POINTS, topics.reliable_qos(2))
            for k, t in enumerate((10.0, 10.2)):  # one at a time: it keeps the newest pose
                odom.publish(_odom(t, 1.0, 2.0))
                g.wait_for(lambda n=node, k=k: n.counters['odom.accepted'] == k + 1, 20, 'odom')
            msg = driver_cloud(
                xyz,
                words,
                'depth_image_proc' if layout == 'big_endian' else layout,
                'camera_optical',
                10.1,
            )
            msg.is_bigendian = layout == 'big_endian'
            points.publish(msg)
            if layout == 'big_endian':
                g.wait_for(lambda n=node: n.counters['cloud.malformed'] == 1, 20, 'the refusal')
                assert node.counters['cloud.integrated'] == 0
                assert node.map.grid.counters['frames'] == 0
                continue
            g.wait_for(lambda o=out: len(o) > 0, 20, f'features of the {layout} cloud')
            got[layout] = pointcloud2_to_array(out[0]).reshape(-1).copy()
            stamp = out[0].header.stamp
            assert (stamp.sec, stamp.nanosec) == (10, 100_000_000)  # the cloud's stamp
            c = node.map.grid.counters
            assert c['accepted'] == 640 * 480 - n_bad, layout
            assert c['zero'] == (n_bad if layout == 'realsense_ordered' else 0), layout
    ref = got['depth_image_proc']
    assert len(ref) > 150 and (ref['count'] >= 8).all()
    for layout, arr in got.items():
        assert arr.dtype == ref.dtype and np.array_equal(arr, ref), layout


def odom_type():
    from nav_msgs.msg import Odometry

    return Odometry
