"""Frames and TF in the nodes: where transforms come from and what the nodes do with them.

Three ways in, each tested here:

* the local bus (``replay --into-graph``): /tf_static as TransformRecord lists, dispatched
  directly and read from a real bag;
* tf2_ros through a seam: a fake ``tf2_ros`` module (Buffer, TransformListener,
  TransformException) put in ``sys.modules``; the node code and :class:`Tf2Source` are the
  real ones, only tf2's buffer is replaced (tf2_ros is not installed here);
* tf2_msgs subscriptions: the selection and the callbacks' wiring with a stub node here;
  over DDS in :func:`test_tf2_msgs_generated_tf_static_over_dds` when the rosidl
  generator can build a tf2_msgs package.

The expected placements come from scipy's rotations and hand-built matrices, and from a
node given the same extrinsic as parameters.
"""

from __future__ import annotations

import importlib.machinery
import math
import os
import shutil
import subprocess
import sys
import textwrap
import types
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from terrain_som.ros import topics

pytestmark = pytest.mark.ros

#: The camera extrinsic of config/terrain_som.yaml (base_link -> optical frame, looking
#: forward and 40 deg down), as the camera_* parameters give it.
CAMERA = {
    'camera_x': 0.12,
    'camera_y': 0.0,
    'camera_z': 0.25,
    'camera_roll': -2.2689280275926285,
    'camera_pitch': 0.0,
    'camera_yaw': -1.5707963267948966,
}
FEATURE_PARAMS = {'publish_rate': 20.0, 'min_points': 8, 'max_range': 3.0}
CLOUD_T = 100.0
ROBOT_AT = (2.5, 1.0)  # base_link in odom at CLOUD_T (odometry below), yaw 0


def extrinsic_tf(camera: dict) -> tuple[tuple, np.ndarray]:
    """(translation, quaternion) of camera_* values, through scipy (fixed-axis x, y, z)."""
    q = Rotation.from_euler(
        'xyz', [camera['camera_roll'], camera['camera_pitch'], camera['camera_yaw']]
    ).as_quat()
    return (camera['camera_x'], camera['camera_y'], camera['camera_z']), q


def matrix(translation, quaternion) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(quaternion, float)).as_matrix()
    T[:3, 3] = translation
    return T


def ground_cloud(frame='camera_optical', t=CLOUD_T, camera=CAMERA):
    """A 0.4 m x 0.4 m patch of ground (z = 0) 0.4..0.8 m ahead of the robot, 16 cells of
    100 points, seen from the camera of ``camera`` (points in its optical frame)."""
    from terrain_som.ros.conversions import seconds_to_stamp
    from terrain_som.ros.pointcloud import xyz_rgb_to_pointcloud2

    g = (np.arange(40) + 0.5) * 0.01  # 5 mm off every cell boundary
    x, y = np.meshgrid(ROBOT_AT[0] + 0.4 + g, ROBOT_AT[1] - 0.2 + g)
    ground = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    map_T_cam = matrix((*ROBOT_AT, 0.0), (0, 0, 0, 1)) @ matrix(*extrinsic_tf(camera))
    cam_T_map = np.linalg.inv(map_T_cam)
    xyz = (ground @ cam_T_map[:3, :3].T + cam_T_map[:3, 3]).astype(np.float32)
    rgb = np.broadcast_to(np.array([40, 160, 40], np.uint8), xyz.shape).copy()
    return xyz_rgb_to_pointcloud2(xyz, rgb, frame_id=frame, stamp=seconds_to_stamp(t))


def odometry_messages(t0=CLOUD_T - 1.0, n=21):
    """base_link moving along +x at 0.5 m/s, at ROBOT_AT when t = CLOUD_T."""
    from nav_msgs.msg import Odometry

    from terrain_som.ros.conversions import seconds_to_stamp

    out = []
    for k in range(n):
        t = t0 + 0.1 * k
        m = Odometry()
        m.header.stamp = seconds_to_stamp(t)
        m.pose.pose.position.x = ROBOT_AT[0] + 0.5 * (t - CLOUD_T)
        m.pose.pose.position.y = ROBOT_AT[1]
        m.pose.pose.orientation.w = 1.0
        out.append(m)
    return out


def static_record(parent, child, translation, quaternion, stamp_ns=0):
    from terrain_som.ros.bag import TransformRecord

    return TransformRecord(
        parent,
        child,
        stamp_ns,
        tuple(map(float, translation)),
        tuple(map(float, quaternion)),
        True,
    )


def features(arr_or_msg) -> np.ndarray:
    from terrain_som.ros.pointcloud import pointcloud2_to_array

    arr = pointcloud2_to_array(arr_or_msg).reshape(-1)
    return np.sort(arr, order=['x', 'y'])


@pytest.fixture
def context():
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.shutdown(context=ctx)


def make(cls, context, params=None, bus=None):
    from rosgraph import overrides

    return cls(bus=bus, context=context, parameter_overrides=overrides(params or {}))


def destroy(node) -> None:
    node.close()
    node.destroy_node()


def run_on_bus(context, params, tf_static=None, cloud=None):
    """One feature node on a LocalBus: /tf_static, odometry, one cloud -> its features."""
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.nodes.feature_node import FeatureNode

    bus, out = LocalBus(), []
    bus.subscribe(topics.FEATURES, out.append)
    node = make(FeatureNode, context, {**FEATURE_PARAMS, **params}, bus)
    try:
        if tf_static is not None:
            bus.dispatch(topics.TF_STATIC, tf_static)
        for m in odometry_messages():
            bus.dispatch(topics.ODOM, m)
        bus.dispatch(topics.CAMERA_POINTS, ground_cloud() if cloud is None else cloud)
        bus.flush()
        counters = dict(node.counters)
        source = node.tf
    finally:
        destroy(node)
    assert counters.get('cloud.integrated') == 1, counters
    return features(out[-1]), source


def assert_same_features(a, b) -> None:
    assert len(a) == len(b) == 16
    for name in a.dtype.names:
        np.testing.assert_allclose(a[name], b[name], atol=1e-6, err_msg=name)


# -- the local bus: /tf_static as TransformRecord lists ------------------------------------


def test_parameters_alone_put_the_ground_patch_where_it_is(context):
    f, source = run_on_bus(context, CAMERA)
    assert source.kind == 'the bag (in process)' and source.counters['transforms'] == 0
    # 4 x 4 cells of 0.1 m, 2.9..3.3 m by 0.8..1.2 m, on the ground, 100 points each
    np.testing.assert_allclose(np.unique(f['x']), [2.95, 3.05, 3.15, 3.25], atol=1e-6)
    np.testing.assert_allclose(np.unique(f['y']), [0.85, 0.95, 1.05, 1.15], atol=1e-6)
    np.testing.assert_allclose(f['z'], 0.0, atol=1e-5)
    assert np.all(f['count'] == 100)


def test_tf_static_with_the_parameters_extrinsic_places_the_cloud_the_same(context):
    by_params, _ = run_on_bus(context, CAMERA)
    record = static_record('base_link', 'camera_optical', *extrinsic_tf(CAMERA))
    by_tf, source = run_on_bus(
        context, {k: 0.0 for k in CAMERA}, tf_static=[record]
    )  # parameters all zero: only TF can place it right
    assert source.counters == {'transforms': 1, 'invalid': 0}
    assert_same_features(by_tf, by_params)


def test_tf_static_with_another_extrinsic_wins_over_the_parameters(context):
    # TF: the camera 0.2 m higher and 0.1 m to the left than the parameters say
    moved = {**CAMERA, 'camera_y': 0.1, 'camera_z': 0.45}
    record = static_record('base_link', 'camera_optical', *extrinsic_tf(moved))
    by_tf, _ = run_on_bus(context, CAMERA, tf_static=[record])
    # the points the parameters' camera saw on the ground are 0.2 m up, 0.1 m left
    np.testing.assert_allclose(np.unique(by_tf['y']), [0.95, 1.05, 1.15, 1.25], atol=1e-6)
    np.testing.assert_allclose(by_tf['z'], 0.2, atol=1e-5)
    # the same as a node whose parameters are TF's extrinsic
    by_params, _ = run_on_bus(context, moved)
    assert_same_features(by_tf, by_params)


def test_tf_static_chain_of_two_frames_and_a_leading_slash(context):
    """base_link -> camera_link -> camera_optical (a URDF's two joints), '/'-prefixed."""
    t, q = extrinsic_tf(CAMERA)
    link = matrix((0.1, 0.0, 0.2), Rotation.from_euler('y', 30, degrees=True).as_quat())
    link_T_optical = np.linalg.inv(link) @ matrix(t, q)
    q_lo = Rotation.from_matrix(link_T_optical[:3, :3]).as_quat()
    records = [
        static_record(
            '/base_link', 'camera_link', link[:3, 3], Rotation.from_matrix(link[:3, :3]).as_quat()
        ),
        static_record('camera_link', '/camera_optical', link_T_optical[:3, 3], q_lo),
    ]
    by_tf, _ = run_on_bus(context, {k: 0.0 for k in CAMERA}, tf_static=records)
    by_params, _ = run_on_bus(context, CAMERA)
    assert_same_features(by_tf, by_params)


def test_replay_into_graph_reads_tf_static_from_a_bag(context, tmp_path):
    """A bag with /tf_static (CDR TFMessage, no tf2_msgs needed), /odom and a cloud."""
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import StoragePlugin
    from rosbags.typesys import Stores, get_typestore

    from terrain_som.ros.bag.qos import writer_qos
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.nodes.feature_node import FeatureNode
    from terrain_som.ros.replay.in_process import replay_into_graph

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    moved = {**CAMERA, 'camera_z': 0.45}
    (tx, ty, tz), q = extrinsic_tf(moved)
    tf_msg = T['tf2_msgs/msg/TFMessage'](
        [
            T['geometry_msgs/msg/TransformStamped'](
                T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](0, 0), 'base_link'),
                'camera_optical',
                T['geometry_msgs/msg/Transform'](
                    T['geometry_msgs/msg/Vector3'](tx, ty, tz),
                    T['geometry_msgs/msg/Quaternion'](*map(float, q)),
                ),
            )
        ]
    )
    bag = tmp_path / 'tf_bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_tf = w.add_connection(
            '/tf_static',
            'tf2_msgs/msg/TFMessage',
            typestore=ts,
            offered_qos_profiles=[writer_qos('latched')],
        )
        c_odom = w.add_connection('/odom', 'nav_msgs/msg/Odometry', typestore=ts)
        c_cloud = w.add_connection('/camera/points', 'sensor_msgs/msg/PointCloud2', typestore=ts)
        w.write(c_tf, int(98e9), bytes(ts.serialize_cdr(tf_msg, 'tf2_msgs/msg/TFMessage')))
        for m in odometry_messages():
            stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            w.write(c_odom, stamp, serialize_message(m))
        w.write(c_cloud, int(101.5e9), serialize_message(ground_cloud()))
    bus, out = LocalBus(), []
    bus.subscribe(topics.FEATURES, out.append)
    node = make(FeatureNode, context, {**FEATURE_PARAMS, **CAMERA}, bus)
    try:
        stats = replay_into_graph(str(bag), bus, warn=lambda text: None)
        assert node.tf.counters == {'transforms': 1, 'invalid': 0}
        assert node.counters['cloud.integrated'] == 1
    finally:
        destroy(node)
    assert stats.messages == {'/tf_static': 1, '/odom': 21, '/camera/points': 1}
    f = features(out[-1])
    np.testing.assert_allclose(f['z'], 0.2, atol=1e-5)  # TF's camera is 0.2 m higher
    by_params, _ = run_on_bus(context, moved)
    assert_same_features(f, by_params)


# -- tf2_ros through a seam ------------------------------------------------------------------


class FakeTransformException(Exception):  # noqa: N818 - tf2_ros's name
    """tf2_ros.TransformException (LookupException, ExtrapolationException, ... derive)."""


class FakeBuffer:
    """tf2_ros.Buffer's surface that Tf2Source uses; transforms held as given, per pair."""

    def __init__(self, cache_time=None, node=None) -> None:
        self.pairs: dict[tuple[str, str], object] = {}
        self.parents: dict[str, str] = {}
        self.calls: list[tuple[str, str, int]] = []
        self.fail_with: str | None = None

    def set(self, parent, child, translation, quaternion) -> None:
        from geometry_msgs.msg import TransformStamped

        ts = TransformStamped()
        ts.header.frame_id, ts.child_frame_id = parent, child
        tr, r = ts.transform.translation, ts.transform.rotation
        tr.x, tr.y, tr.z = map(float, translation)
        r.x, r.y, r.z, r.w = map(float, quaternion)
        self.pairs[(parent, child)] = ts
        self.parents[child] = parent

    def lookup_transform(self, target_frame, source_frame, time, timeout=None):
        self.calls.append((target_frame, source_frame, time.nanoseconds))
        if self.fail_with is not None:
            raise FakeTransformException(self.fail_with)
        ts = self.pairs.get((target_frame, source_frame))
        if ts is None:
            raise FakeTransformException(
                f'Could not find a connection between {target_frame!r} and {source_frame!r}'
            )
        return ts

    def _frameExists(self, frame_id):  # noqa: N802 - tf2's name
        return frame_id in self.parents or frame_id in self.parents.values()

    def all_frames_as_yaml(self):
        """As tf2's BufferCore::allFramesAsYAML writes it."""
        return ''.join(
            f"{child}: \n  parent: '{parent}'\n  broadcaster: 'default_authority'\n"
            f'  rate: 10000.000\n  most_recent_transform: 0.000000\n'
            f'  oldest_transform: 0.000000\n  buffer_length: 0.000\n'
            for child, parent in self.parents.items()
        )


class YamlOnlyBuffer(FakeBuffer):
    """A tf2_ros whose Buffer has no _frameExists (Tf2Source falls back to the YAML)."""

    _frameExists = None  # noqa: N815 - tf2's name


class FakeListener:
    made: list = []

    def __init__(self, buffer, node, *, spin_thread=False, qos=None, static_qos=None) -> None:
        FakeListener.made.append((buffer, node, spin_thread))


def fake_module(name: str, **attrs) -> types.ModuleType:
    mod = types.ModuleType(name)
    mod.__spec__ = importlib.machinery.ModuleSpec(name, loader=None)  # find_spec needs it
    for k, v in attrs.items():
        setattr(mod, k, v)
    return mod


@pytest.fixture
def fake_tf2_ros(monkeypatch):
    FakeListener.made = []
    mod = fake_module(
        'tf2_ros',
        Buffer=FakeBuffer,
        TransformListener=FakeListener,
        TransformException=FakeTransformException,
    )
    monkeypatch.setitem(sys.modules, 'tf2_ros', mod)
    return mod


def test_tf_source_picks_the_bus_then_tf2_ros_then_tf2_msgs_then_none(monkeypatch):
    """The selection, with a stub node: a bus always wins; tf2_ros; tf2_msgs; nothing."""
    from terrain_som.ros.tf import Tf2Source, TreeSource, tf_source

    subscribed = []

    def stub(bus=None):
        return SimpleNamespace(
            bus=bus, create_subscription=lambda *a: subscribed.append(a) or object()
        )

    monkeypatch.setitem(sys.modules, 'tf2_ros', None)  # neither importable, whatever is here
    monkeypatch.setitem(sys.modules, 'tf2_msgs', None)
    assert tf_source(stub()) is None

    class TFMessage:  # what tf2_msgs.msg.TFMessage is to tf_source: a type to subscribe with
        pass

    msg_pkg = fake_module('tf2_msgs.msg', TFMessage=TFMessage)
    monkeypatch.setitem(sys.modules, 'tf2_msgs', fake_module('tf2_msgs', msg=msg_pkg))
    monkeypatch.setitem(sys.modules, 'tf2_msgs.msg', msg_pkg)
    source = tf_source(stub())
    assert isinstance(source, TreeSource) and source.kind == 'tf messages'
    assert [(a[0], a[1]) for a in subscribed] == [
        (TFMessage, topics.TF),
        (TFMessage, topics.TF_STATIC),
    ]
    from rclpy.qos import DurabilityPolicy

    assert subscribed[0][3].durability == DurabilityPolicy.VOLATILE
    assert subscribed[1][3].durability == DurabilityPolicy.TRANSIENT_LOCAL  # latched
    # the callbacks fill the tree: /tf timed, /tf_static static
    on_tf, on_static = subscribed[0][2], subscribed[1][2]
    on_static(tf_message([('base_link', 'camera_link', 5, 0, (0.1, 0, 0.3))]))
    on_tf(tf_message([('odom', 'base_link', 100, 250_000_000, (2.0, 0, 0))]))
    assert source.tree.lookup('base_link', 'camera_link', -1e6)[0][0, 3] == pytest.approx(0.1)
    T, _ = source.tree.lookup('odom', 'camera_link', 100.25)
    np.testing.assert_allclose(T[:3, 3], [2.1, 0.0, 0.3], atol=1e-12)
    assert source.tree.lookup('odom', 'base_link', 101.0)[0] is None  # timed: not an hour on

    FakeListener.made = []
    fake = fake_module(
        'tf2_ros',
        Buffer=FakeBuffer,
        TransformListener=FakeListener,
        TransformException=FakeTransformException,
    )
    monkeypatch.setitem(sys.modules, 'tf2_ros', fake)
    node = stub()
    source = tf_source(node)
    assert isinstance(source, Tf2Source) and source.kind == 'tf2_ros'
    assert FakeListener.made == [(source.buffer, node, False)]
    # a bus wins over both: a replay's own /tf, not the robot's
    from terrain_som.ros.bus import LocalBus

    bus = LocalBus()
    source = tf_source(stub(bus))
    assert isinstance(source, TreeSource) and source.kind == 'the bag (in process)'
    assert set(bus.callbacks) == {topics.TF, topics.TF_STATIC}


def tf_message(transforms):
    """A TFMessage-like object of real geometry_msgs TransformStamped."""
    from geometry_msgs.msg import TransformStamped

    out = []
    for parent, child, sec, nanosec, t, *q in transforms:
        ts = TransformStamped()
        ts.header.frame_id, ts.child_frame_id = parent, child
        ts.header.stamp.sec, ts.header.stamp.nanosec = sec, nanosec
        v = ts.transform.translation
        v.x, v.y, v.z = map(float, t)
        r = ts.transform.rotation
        r.x, r.y, r.z, r.w = map(float, q[0] if q else (0.0, 0.0, 0.0, 1.0))
        out.append(ts)
    return SimpleNamespace(transforms=out)


def test_tree_source_counts_invalid_transforms_and_strips_slashes():
    from terrain_som.ros.tf import TreeSource

    source = TreeSource()
    source.add_message(
        tf_message(
            [
                ('/odom', '/base_link', 7, 500_000_000, (1.0, 2.0, 3.0)),
                ('base_link', 'bad', 7, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)),
                ('base_link', 'base_link', 7, 0, (0.0, 0.0, 0.0)),
            ]
        ),
        static=False,
    )
    assert source.counters == {'transforms': 1, 'invalid': 2}
    assert source.knows('/odom') and source.knows('base_link') and not source.knows('bad')
    T, why = source.lookup('/odom', 'base_link', 7.5)
    assert why == '' and list(T[:3, 3]) == [1.0, 2.0, 3.0]
    assert source.lookup('odom', 'base_link', 8.0)[0] is None  # 0.5 s after: beyond 0.1 s


@pytest.mark.parametrize('buffer_cls', [FakeBuffer, YamlOnlyBuffer])
def test_tf2_source_knows_frames_by_their_exact_name(fake_tf2_ros, monkeypatch, buffer_cls):
    from terrain_som.ros.tf import Tf2Source

    monkeypatch.setattr(fake_tf2_ros, 'Buffer', buffer_cls)
    source = Tf2Source(SimpleNamespace())
    source.buffer.set('base_link', 'camera_link', (0, 0, 0), (0, 0, 0, 1))
    assert source.knows('camera_link') and source.knows('/camera_link')
    assert source.knows('base_link')  # a parent only
    for other in ('camera', 'link', 'base', 'default_authority', 'parent', ''):
        assert not source.knows(other), other


def test_tf2_source_converts_stamps_and_transforms_and_reports_failures(fake_tf2_ros):
    from terrain_som.ros.tf import Tf2Source

    source = Tf2Source(SimpleNamespace())
    q = Rotation.from_euler('z', 90, degrees=True).as_quat()
    source.buffer.set('base_link', 'imu_link', (0.1, 0.2, 0.3), q)
    T, why = source.lookup('/base_link', 'imu_link', 1234.5)
    assert why == ''
    np.testing.assert_allclose(T, matrix((0.1, 0.2, 0.3), q), atol=1e-12)
    assert source.buffer.calls == [('base_link', 'imu_link', 1_234_500_000_000)]
    source.buffer.fail_with = 'Lookup would require extrapolation into the future'
    T, why = source.lookup('base_link', 'imu_link', 1234.5)
    assert T is None and why == 'Lookup would require extrapolation into the future'


def test_feature_node_places_clouds_through_tf2_ros(fake_tf2_ros, context):
    """The feature node over DDS (no bus) takes tf2_ros, asks it for map <- camera, then
    base_link <- camera, and places the cloud as TF says; a frame tf2 does not know
    falls back to the parameters; a failed lookup drops the cloud."""
    from terrain_som.core.features.cloud import to_array
    from terrain_som.ros.nodes.feature_node import FeatureNode
    from terrain_som.ros.tf import Tf2Source

    moved = {**CAMERA, 'camera_y': 0.1, 'camera_z': 0.45}
    expected, _ = run_on_bus(context, moved)
    by_params, _ = run_on_bus(context, CAMERA)
    node = make(FeatureNode, context, {**FEATURE_PARAMS, **CAMERA})
    try:
        assert isinstance(node.tf, Tf2Source) and node.map.placer.transforms is node.tf
        assert FakeListener.made == [(node.tf.buffer, node, False)]
        node.tf.buffer.set('base_link', 'camera_optical', *extrinsic_tf(moved))
        for m in odometry_messages():
            node.on_odom(m)

        def cells():
            arr = to_array(node.map.grid.descriptors(radius=0))
            node.map.grid.reset()
            return np.sort(arr, order=['x', 'y'])

        node.on_cloud(ground_cloud())
        assert node.tf.buffer.calls == [
            ('odom', 'camera_optical', 100_000_000_000),
            ('base_link', 'camera_optical', 100_000_000_000),
        ]
        assert_same_features(cells(), expected)
        # 'camera' is not 'camera_optical': tf2 does not know it, the parameters place it
        node.tf.buffer.calls.clear()
        node.on_cloud(ground_cloud(frame='camera'))
        assert node.tf.buffer.calls == []
        assert_same_features(cells(), by_params)
        # tf2 knows the frame but cannot give it now: dropped, and counted
        node.tf.buffer.fail_with = 'Lookup would require extrapolation into the past'
        node.on_cloud(ground_cloud())
        assert node.counters['cloud.unplaced'] == 1 and node.counters['cloud.integrated'] == 2
        assert len(node.map.grid.descriptors(radius=0)) == 0
    finally:
        destroy(node)


def test_feature_node_without_any_tf_uses_the_parameters(monkeypatch, context):
    from terrain_som.ros.nodes.feature_node import FeatureNode

    monkeypatch.setitem(sys.modules, 'tf2_ros', None)
    monkeypatch.setitem(sys.modules, 'tf2_msgs', None)
    node = make(FeatureNode, context, {**FEATURE_PARAMS, **CAMERA})
    try:
        assert node.tf is None and node.map.placer.transforms is None
        for m in odometry_messages():
            node.on_odom(m)
        placement = node.map.placer.place(CLOUD_T, 'camera_optical', None)
        assert placement.extrinsic == 'parameters'
    finally:
        destroy(node)


# -- proprioception: the IMU's orientation into base_frame ----------------------------------


def gait_streams(imu_frame: str, mount: Rotation, t0=1000.0, seconds=21.0, roll_amp=0.1):
    """Battery 10 Hz, odometry 50 Hz, IMU 100 Hz; the body rolls 0.1 rad at 1.3 Hz and
    the IMU, mounted as ``mount`` (base_link <- IMU), reports its own orientation."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import BatteryState, Imu

    from terrain_som.ros.conversions import seconds_to_stamp

    msgs = []
    for k in range(int(seconds * 10)):
        b = BatteryState(voltage=12.0, current=1.0)
        b.header.stamp = seconds_to_stamp(t0 + k / 10)
        msgs.append((t0 + k / 10, 'battery', b))
    for k in range(int(seconds * 50)):
        t = t0 + k / 50
        o = Odometry()
        o.header.stamp = seconds_to_stamp(t)
        o.pose.pose.position.x = 0.02 * (t - t0)
        o.pose.pose.orientation.w = 1.0
        o.twist.twist.linear.x = 0.02
        msgs.append((t, 'odom', o))
    for k in range(int(seconds * 100)):
        t = t0 + k / 100
        body = Rotation.from_euler('ZX', [0.3, roll_amp * math.sin(2 * math.pi * 1.3 * t)])
        i = Imu()
        i.header.stamp = seconds_to_stamp(t)
        i.header.frame_id = imu_frame
        o = i.orientation
        o.x, o.y, o.z, o.w = (body * mount).as_quat()
        msgs.append((t, 'imu', i))
    msgs.sort(key=lambda m: m[0])
    return msgs


def run_proprioception(context, monkeypatch, msgs, setup=None):
    from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode

    node = make(ProprioceptionNode, context)
    cycles = []
    monkeypatch.setattr(node, 'emit', cycles.extend)  # the cycles the node would publish
    try:
        if setup is not None:
            setup(node)
        handlers = {'battery': node.on_battery, 'odom': node.on_odom, 'imu': node.on_imu}
        for _, kind, m in msgs:
            handlers[kind](m)
        counters = dict(node.counters)
    finally:
        destroy(node)
    return [c.c3 for c in cycles], counters


MOUNT = Rotation.from_euler('zx', [90, 180], degrees=True)  # turned 90 deg, upside down


def test_proprioception_rotates_the_imu_into_base_link_through_tf2(
    fake_tf2_ros, context, monkeypatch
):
    # the reference: an IMU in base_link itself (no TF needed)
    reference, counters = run_proprioception(
        context, monkeypatch, gait_streams('base_link', Rotation.identity())
    )
    assert len(reference) == 2 and counters['imu.accepted'] == 2100
    np.testing.assert_allclose(reference, 0.005, rtol=0.05)  # var of a 0.1 rad sine

    def mounted(node):
        node.tf.buffer.set('base_link', 'imu_link', (0.0, 0.05, 0.1), MOUNT.as_quat())

    msgs = gait_streams('imu_link', MOUNT)
    c3, counters = run_proprioception(context, monkeypatch, msgs, mounted)
    np.testing.assert_allclose(c3, reference, rtol=1e-9)
    assert counters['imu.accepted'] == 2100 and 'imu.no_transform' not in counters

    # the same samples without the mounting: the roll is the upside-down IMU's (near pi,
    # wrapping), a variance that has nothing to do with the body's
    raw, _ = run_proprioception(context, monkeypatch, msgs)
    assert len(raw) == 2 and np.all(np.abs(np.array(raw) - 0.005) > 0.0025)


def test_proprioception_counts_imu_samples_it_cannot_rotate(fake_tf2_ros, context, monkeypatch):
    def failing(node):
        node.tf.buffer.set('base_link', 'imu_link', (0, 0, 0), MOUNT.as_quat())
        node.tf.buffer.fail_with = 'Lookup would require extrapolation into the future'

    msgs = gait_streams('imu_link', MOUNT, seconds=3.0)
    c3, counters = run_proprioception(context, monkeypatch, msgs, failing)
    assert counters['imu.no_transform'] == 300 and 'imu.accepted' not in counters
    assert c3 == []


# -- tf2_msgs over DDS (a generated tf2_msgs package) ---------------------------------------

TF_MSG = 'geometry_msgs/TransformStamped[] transforms\n'
PACKAGE_XML = """<?xml version="1.0"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.0.0</version>
  <description>TFMessage only, generated for terrain_som's tests</description>
  <maintainer email="test@example.com">test</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
"""
CMAKE_LISTS = """cmake_minimum_required(VERSION 3.21)
project(tf2_msgs)
find_package(ament_cmake REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(rosidl_default_generators REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME} "msg/TFMessage.msg" DEPENDENCIES geometry_msgs)
ament_export_dependencies(rosidl_default_runtime)
ament_package()
# the message wheels' exported targets name their builder's Python headers: drop those
get_directory_property(imported IMPORTED_TARGETS)
foreach(target IN LISTS imported)
  get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
  if(dirs)
    list(FILTER dirs EXCLUDE REGEX "^/opt/python/")
    set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${dirs}")
  endif()
endforeach()
"""
#: What building tf2_msgs needs besides cmake and a C/C++ compiler (the test-only wheels of
#: requirements-ros.txt). The wheels' metadata leave out some CMake dependencies of
#: ament_cmake, ament_cmake_ros and rosidl_default_generators: those are listed too.
GENERATORS = (
    'ament_cmake',
    'ament_cmake_include_directories',
    'ament_cmake_ros',
    'ament_cmake_gmock',
    'ament_cmake_gtest',
    'ament_cmake_pytest',
    'rosidl_default_generators',
    'rosidl_core_generators',
    'python_cmake_module',
)


def ament_prefixes() -> list[str]:
    extra = os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
    return list(dict.fromkeys([sys.prefix, *[p for p in extra if p]]))


def missing_generators() -> list[str]:
    found = {
        name
        for prefix in ament_prefixes()
        for name in GENERATORS
        if (Path(prefix) / 'share' / name / 'cmake').is_dir()
    }
    missing = [n for n in GENERATORS if n not in found]
    missing += [t for t in ('cmake', 'cc', 'c++') if shutil.which(t) is None]
    try:
        import ament_package  # noqa: F401 - the CMake code runs it
    except ImportError:
        missing.append('ament_package')
    return missing


@pytest.fixture(scope='session')
def tf2_msgs_env(tmp_path_factory) -> dict:
    """Environment in which ``tf2_msgs`` (TFMessage only) imports: the real one if there
    is one, else one generated and built here, once per session, with the rosidl
    generators (about 20-30 s on 2 cores)."""
    import importlib.util
    import time

    env = dict(os.environ)
    if importlib.util.find_spec('tf2_msgs') is not None:
        return env  # a system ROS: the real package
    missing = missing_generators()
    if missing:
        pytest.skip(
            f'cannot generate tf2_msgs: {", ".join(missing)} not found (the rosidl generator '
            'and ament_cmake wheels of requirements-ros.txt, cmake and a C/C++ compiler)'
        )
    root = tmp_path_factory.mktemp('tf2_msgs')
    src, build, install = root / 'src', root / 'build', root / 'install'
    (src / 'msg').mkdir(parents=True)
    (src / 'msg' / 'TFMessage.msg').write_text(TF_MSG)
    (src / 'package.xml').write_text(PACKAGE_XML)
    (src / 'CMakeLists.txt').write_text(CMAKE_LISTS)
    prefixes = ament_prefixes()
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    env['CMAKE_PREFIX_PATH'] = os.pathsep.join(prefixes)
    env['PATH'] = os.pathsep.join([str(Path(sys.executable).parent), env.get('PATH', '')])
    t0 = time.perf_counter()
    for cmd in (
        [
            'cmake',
            '-S',
            str(src),
            '-B',
            str(build),
            f'-DCMAKE_INSTALL_PREFIX={install}',
            f'-DPython3_EXECUTABLE={sys.executable}',
            '-DBUILD_TESTING=OFF',
        ],
        ['cmake', '--build', str(build), '-j2'],
        ['cmake', '--install', str(build)],
    ):
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, (
            f'{" ".join(cmd)} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}'
        )
    print(f'\n[tf] tf2_msgs generated and built in {time.perf_counter() - t0:.0f} s')
    site = install / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}' / 'site-packages'
    env['PYTHONPATH'] = os.pathsep.join([str(site), env.get('PYTHONPATH', '')])
    env['LD_LIBRARY_PATH'] = os.pathsep.join(
        [str(install / 'lib'), env.get('LD_LIBRARY_PATH', '')]
    )
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(install), *prefixes])
    return env


DDS_SCRIPT = """
import json, sys, time
sys.modules['tf2_ros'] = None  # the tf2_msgs path even where tf2_ros exists
sys.path.insert(0, {test_dir!r})
import numpy as np
import rclpy
from geometry_msgs.msg import TransformStamped
from rclpy.executors import SingleThreadedExecutor
from tf2_msgs.msg import TFMessage

import test_tf as h
from terrain_som.core.features.cloud import to_array
from terrain_som.ros import topics
from terrain_som.ros.nodes.feature_node import FeatureNode

def stamped(parent, child, t, q, sec=0):
    ts = TransformStamped()
    ts.header.frame_id, ts.child_frame_id = parent, child
    ts.header.stamp.sec = sec
    v, r = ts.transform.translation, ts.transform.rotation
    v.x, v.y, v.z = map(float, t)
    r.x, r.y, r.z, r.w = map(float, q)
    return ts

rclpy.init()
probe = rclpy.create_node('tf_probe')
latched = probe.create_publisher(TFMessage, topics.TF_STATIC, topics.latched_qos(1))
moved = dict(h.CAMERA, camera_y=0.1, camera_z=0.45)
# published before the feature node exists: it gets it as a late joiner (transient local)
static = stamped('base_link', 'camera_optical', *h.extrinsic_tf(moved))
latched.publish(TFMessage(transforms=[static]))
node = h.make(FeatureNode, None, dict(h.FEATURE_PARAMS, **h.CAMERA))
ex = SingleThreadedExecutor()
ex.add_node(node)
ex.add_node(probe)

def spin_until(pred, what, timeout=20.0):
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise SystemExit('timed out waiting for ' + what)
        ex.spin_once(timeout_sec=0.05)

out = {{'kind': node.tf.kind, 'type': type(node.tf).__name__}}
spin_until(lambda: node.tf.counters['transforms'] >= 1, '/tf_static')
for m in h.odometry_messages():
    node.on_odom(m)

def place():
    node.on_cloud(h.ground_cloud())
    arr = to_array(node.map.grid.descriptors(radius=0))
    node.map.grid.reset()
    return {{k: np.unique(np.round(arr[k].astype(float), 4)).tolist() for k in 'xyz'}}

out['static'] = place()
# /tf: the robot's own odom -> base_link (x = 10 .. 12 m): the whole chain from TF
tf_pub = probe.create_publisher(TFMessage, topics.TF, topics.reliable_qos(100))
spin_until(lambda: tf_pub.get_subscription_count() >= 1, '/tf to match')
for sec, x in ((99, 10.0), (101, 12.0)):
    ts = stamped('odom', 'base_link', (x, 1.0, 0.0), (0, 0, 0, 1), sec)
    tf_pub.publish(TFMessage(transforms=[ts]))
spin_until(lambda: node.tf.counters['transforms'] >= 3, '/tf')
out['chain'] = place()
out['counters'] = dict(node.tf.counters)
out['integrated'] = node.counters['cloud.integrated']
node.close()
node.destroy_node()
probe.destroy_node()
rclpy.shutdown()
print('RESULT ' + json.dumps(out))
"""


@pytest.mark.slow
def test_tf2_msgs_generated_tf_static_over_dds(tf2_msgs_env):
    """A real TFMessage over DDS: tf_source takes the tf2_msgs subscriptions, /tf_static
    (latched, received as a late joiner) gives the camera extrinsic, /tf the robot's pose."""
    import json

    script = DDS_SCRIPT.format(test_dir=str(Path(__file__).parent))
    r = subprocess.run(
        [sys.executable, '-c', textwrap.dedent(script)],
        env=tf2_msgs_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = [x for x in r.stdout.splitlines() if x.startswith('RESULT ')]
    assert r.returncode == 0 and lines, f'{r.stdout[-3000:]}\n{r.stderr[-3000:]}'
    out = json.loads(lines[-1].removeprefix('RESULT '))
    assert (out['type'], out['kind']) == ('TreeSource', 'tf messages')
    assert out['counters'] == {'transforms': 3, 'invalid': 0}
    assert out['integrated'] == 2
    # /tf_static: TF's camera 0.1 m left of and 0.2 m higher than the parameters' (which
    # alone give y 0.85..1.15 and z 0, test_parameters_alone_...); odometry's pose
    assert out['static'] == {
        'x': [2.95, 3.05, 3.15, 3.25],
        'y': [0.95, 1.05, 1.15, 1.25],
        'z': [0.2],
    }
    # /tf as well: base_link at x = 11 m at t = 100 s (TF's, not the odometry's 2.5 m)
    assert out['chain'] == {
        'x': [11.45, 11.55, 11.65, 11.75],
        'y': [0.95, 1.05, 1.15, 1.25],
        'z': [0.2],
    }
