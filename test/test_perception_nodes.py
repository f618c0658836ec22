"""feature_node and proprioception_node over real DDS: outputs and survival of bad input."""

import math
import time

import numpy as np
import pytest
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rosgraph import RosGraph
from sensor_msgs.msg import BatteryState, Imu, PointCloud2, PointField

from terrain_som.core.descriptor import FEATURE_CLOUD_DTYPE, feature_cloud_dtype
from terrain_som.core.features import cloud as feature_cloud
from terrain_som.core.features import rgb_to_ab
from terrain_som.ros import topics
from terrain_som.ros.conversions import seconds_to_stamp
from terrain_som.ros.nodes.feature_node import FeatureNode
from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode
from terrain_som.ros.params import default_descriptor, grid_geometry
from terrain_som.ros.pointcloud import pointcloud2_to_array, xyz_rgb_to_pointcloud2

pytestmark = pytest.mark.ros


def plane_cloud(colour=(0, 200, 0), n_side=40, frame='odom', t=100.0):
    """A 0.4 m x 0.4 m horizontal plane at z = 0.05 m in the map frame (16 cells)."""
    g = (np.arange(n_side) + 0.5) / n_side * 0.4
    x, y = np.meshgrid(g + 1.0, g + 1.0)
    xyz = np.stack([x, y, np.full_like(x, 0.05)], axis=-1).astype(np.float32)
    rgb = np.broadcast_to(np.array(colour, np.uint8), xyz.shape).copy()
    return xyz_rgb_to_pointcloud2(xyz, rgb, frame_id=frame, stamp=seconds_to_stamp(t))


def malformed_clouds():
    good = plane_cloud()
    short = plane_cloud()
    short.data = bytes(good.data)[:-7]
    small_step = plane_cloud()
    small_step.point_step = 8
    no_xyz = plane_cloud()
    no_xyz.fields = [f for f in no_xyz.fields if f.name != 'z']
    empty = PointCloud2(
        height=1, width=0, point_step=16, row_step=0, fields=good.fields, header=good.header
    )
    nan = xyz_rgb_to_pointcloud2(
        np.full((10, 3), np.nan, np.float32),
        np.zeros((10, 3), np.uint8),
        frame_id='odom',
        stamp=seconds_to_stamp(100.0),
    )
    huge = xyz_rgb_to_pointcloud2(
        np.random.default_rng(0).uniform(-30, 30, (2_000_000, 3)).astype(np.float32),
        np.zeros((2_000_000, 3), np.uint8),
        frame_id='odom',
        stamp=seconds_to_stamp(100.0),
    )
    no_colour = plane_cloud()
    no_colour.fields = [f for f in no_colour.fields if f.name in ('x', 'y', 'z')]
    unplaced = plane_cloud(frame='camera_color_optical_frame')
    overlap = plane_cloud()
    overlap.fields = list(overlap.fields) + [PointField(name='q', offset=2, datatype=7, count=1)]
    return [short, small_step, no_xyz, empty, nan, huge, no_colour, unplaced, overlap]


def test_feature_node_survives_bad_clouds_and_publishes_valid_features():
    with RosGraph({FeatureNode: {'publish_rate': 20.0, 'min_points': 8}}) as g:
        node = g.node(FeatureNode)
        out = g.collect(PointCloud2, topics.FEATURES, topics.reliable_qos(5))
        g.wait_matched_publishers(topics.FEATURES)
        pub = g.publisher(PointCloud2, topics.CAMERA_POINTS, topics.reliable_qos(10))
        odom = g.publisher(Odometry, topics.ODOM, topics.reliable_qos(10))
        bad_odom = Odometry()
        bad_odom.pose.pose.position.x = math.nan
        odom.publish(bad_odom)
        for i, msg in enumerate(malformed_clouds()):  # one at a time: the queue is depth 5
            pub.publish(msg)
            g.wait_for(lambda i=i: node.counters['cloud.received'] >= i + 1, 60, f'cloud {i}')
        assert node.wait_integrated(30.0)  # the worker thread has finished the last one
        c = node.counters
        assert c['cloud.malformed'] >= 4  # short, small step, no z, overlap
        assert c['cloud.empty'] >= 2  # empty, all-NaN
        assert c['cloud.no_colour'] == 1
        assert c['cloud.unplaced'] == 1  # camera frame, no odometry yet
        assert c['odom.invalid'] == 1
        assert c.get('cloud.error', 0) == 0  # nothing escaped as an exception
        # the 2-million-point cloud over 60 m: the part outside the 40 m grid is refused
        gc = node.map.grid.counters
        assert gc['outside'] > 0 and gc['accepted'] > 0
        assert gc['outside'] == pytest.approx(2e6 * (1 - (40 / 60) ** 2), rel=0.01)
        node.map.grid.reset()
        time.sleep(0.5)  # let any publication of the old grid arrive first
        out.clear()
        pub.publish(plane_cloud(colour=(0, 200, 0)))
        g.wait_for(lambda: len(out) > 0, 20, 'features after valid cloud')
        arr = pointcloud2_to_array(out[-1]).reshape(-1)
        # the nodes' default profile's layout: the paper's fields by name, then its extras
        default = default_descriptor()
        assert arr.dtype.names == feature_cloud_dtype(default).names
        assert (
            arr.dtype.names[: len(FEATURE_CLOUD_DTYPE.names) - 1] == FEATURE_CLOUD_DTYPE.names[:-1]
        )
        assert len(arr) == 16  # 4 x 4 cells of 0.1 m, 100 points each
        assert np.all(arr['count'] == 100)
        np.testing.assert_allclose(arr['z'], 0.05, atol=1e-6)
        s2 = arr['s2']
        assert np.all(s2 > 0.9) and np.all(arr['s3'] < 1e-3)  # a plane
        if 'r1' in arr.dtype.names:  # extended: a smooth (m) and level (rad) plane
            assert np.all(arr['r1'] < 1e-3) and np.all(arr['n1'] < 1e-2)
        ab = rgb_to_ab(np.array([[0, 200, 0]], np.uint8))[0]
        np.testing.assert_allclose(arr['a1'], ab[0], atol=0.05)
        np.testing.assert_allclose(arr['a2'], ab[1], atol=0.05)
        geometry = grid_geometry(node.params)
        cells = feature_cloud.from_array(arr, geometry)
        assert {tuple(i) for i in cells.indices} == {
            (210 + r, 210 + q) for r in range(4) for q in range(4)
        }


def test_feature_node_places_camera_clouds_with_odometry():
    with RosGraph(
        {
            FeatureNode: {
                'publish_rate': 20.0,
                'camera_x': 0.0,
                'camera_y': 0.0,
                'camera_z': 0.0,
                'camera_roll': 0.0,
                'camera_pitch': 0.0,
                'camera_yaw': 0.0,
                'max_range': 10.0,
            }
        }
    ) as g:
        node = g.node(FeatureNode)
        out = g.collect(PointCloud2, topics.FEATURES, topics.reliable_qos(5))
        g.wait_matched_publishers(topics.FEATURES)
        odom = g.publisher(Odometry, topics.ODOM, topics.reliable_qos(50))
        pub = g.publisher(PointCloud2, topics.CAMERA_POINTS, topics.reliable_qos(10))
        for k in range(11):  # robot moving along x from 2 m to 3 m, t = 99..101 s
            m = Odometry()
            m.header.stamp = seconds_to_stamp(99.0 + 0.2 * k)
            m.pose.pose.position.x = 2.0 + 0.1 * k
            m.pose.pose.orientation.w = 1.0
            odom.publish(m)  # one at a time: the node keeps the newest pose (depth 1)
            g.wait_for(lambda n=k + 1: len(node.map.placer.poses) == n, 20, 'odometry buffered')
        cloud = plane_cloud(frame='base_link', t=100.0)  # plane at x in 1..1.4 of base_link
        pub.publish(cloud)
        g.wait_for(lambda: len(out) > 0, 20, 'features')
        arr = pointcloud2_to_array(out[-1]).reshape(-1)
        # base_link was at x = 2.5 m at t = 100 s: the plane lands at x in 3.5..3.9 m
        assert arr['x'].min() == pytest.approx(3.55, abs=1e-4)
        assert arr['x'].max() == pytest.approx(3.85, abs=1e-4)
        assert arr['y'].min() == pytest.approx(1.05, abs=1e-4)


def test_clouds_ahead_of_odometry_wait_and_only_the_newest_are_kept():
    from terrain_som.core.features.placement import WAITING_CLOUDS

    with RosGraph({FeatureNode: {'publish_rate': 20.0, 'max_range': 10.0}}) as g:
        node = g.node(FeatureNode)

        def odom(t):
            m = Odometry()
            m.header.stamp = seconds_to_stamp(t)
            m.pose.pose.orientation.w = 1.0
            node.on_odom(m)  # callbacks called directly: the order is the test's

        odom(100.0)
        stamps = [100.1, 100.2, 100.3, 100.4]
        for t in stamps:
            node.on_cloud(plane_cloud(frame='base_link', t=t))
        assert WAITING_CLOUDS == 2
        assert node.map.placer.held_stamps == pytest.approx([100.3, 100.4])
        assert node.counters['cloud.stale'] == 2 and node.counters['cloud.integrated'] == 0
        odom(100.35)  # the older held cloud becomes placeable: integrated
        assert node.counters['cloud.integrated'] == 1
        assert node.map.placer.held_stamps == pytest.approx([100.4])
        odom(100.5)
        assert node.counters['cloud.integrated'] == 2 and not node.map.placer.held


def test_run_time_publish_rate_change_retimes_the_timer():
    from rclpy.parameter import Parameter

    with RosGraph({FeatureNode: {'publish_rate': 5.0}}) as g:
        node = g.node(FeatureNode)
        (timer,) = [p.handle for p in node._periodics if p.rate_param == 'publish_rate']
        assert timer.timer_period_ns == 200_000_000
        ok = node.set_parameters([Parameter('publish_rate', value=20.0)])[0]
        assert ok.successful and timer.timer_period_ns == 50_000_000
        bad = node.set_parameters([Parameter('publish_rate', value=-1.0)])[0]
        assert not bad.successful and 'publish_rate' in bad.reason
        assert timer.timer_period_ns == 50_000_000 and node.params['publish_rate'] == 20.0


def stream_messages(t0, seconds, power, speed, roll_amp, nan_every=0):
    """Battery (10 Hz), odometry (50 Hz) and IMU (100 Hz) messages in stamp order."""
    msgs = []
    for k in range(int(seconds * 10)):
        t = t0 + k / 10
        b = BatteryState(voltage=12.0, current=float(power / 12.0))
        if nan_every and k % nan_every == 3:
            b.current = math.nan
        b.header.stamp = seconds_to_stamp(t)
        msgs.append((t, topics.BATTERY, b))
    for k in range(int(seconds * 50)):
        t = t0 + k / 50
        o = Odometry()
        o.header.stamp = seconds_to_stamp(t)
        o.pose.pose.position.x = speed * (t - t0)
        o.pose.pose.orientation.w = 1.0
        o.twist.twist.linear.x = speed
        msgs.append((t, topics.ODOM, o))
    for k in range(int(seconds * 100)):
        t = t0 + k / 100
        r = roll_amp * math.sin(2 * math.pi * 1.3 * t)
        i = Imu()
        i.header.stamp = seconds_to_stamp(t)
        i.orientation.x, i.orientation.w = math.sin(r / 2), math.cos(r / 2)
        msgs.append((t, topics.IMU, i))
    msgs.sort(key=lambda m: m[0])
    return msgs


def test_proprioception_node_publishes_gait_costs_and_survives_bad_samples():
    with RosGraph({ProprioceptionNode: {}}) as g:
        node = g.node(ProprioceptionNode)
        out = g.collect(Vector3Stamped, topics.GAIT_COSTS, topics.reliable_qos(100))
        g.wait_matched_publishers(topics.GAIT_COSTS)
        pubs = {
            t: g.publisher(c, t, topics.reliable_qos(1000))
            for t, c in (
                (topics.BATTERY, BatteryState),
                (topics.ODOM, Odometry),
                (topics.IMU, Imu),
            )
        }
        msgs = stream_messages(1000.0, 21.0, power=11.5, speed=0.02, roll_amp=0.1)
        bad = Imu()  # zero quaternion: invalid sample
        bad_odom = Odometry()
        bad_odom.twist.twist.linear.x = math.inf

        def handled():
            return sum(node.counters[f'{k}.received'] for k in ('battery', 'odom', 'imu'))

        for i, (t, topic, m) in enumerate(msgs):
            pubs[topic].publish(m)
            if i == 100:
                bad.header.stamp = bad_odom.header.stamp = seconds_to_stamp(t)
                pubs[topics.IMU].publish(bad)
                pubs[topics.ODOM].publish(bad_odom)
            if i % 500 == 499:  # the streams are queued (KEEP_ALL): pace only loosely
                g.wait_for(lambda i=i: handled() >= i + 1, 30, 'node to catch up')
        g.wait_for(lambda: len(out) >= 2, 60, 'two gait cycles')
        assert node.agg.counters['dropped_invalid'] == 0  # 2 bad samples are tolerated
        assert node.counters.get('battery.error', 0) == 0
        c1 = [m.vector.x for m in out]
        np.testing.assert_allclose(c1, 11.5, rtol=1e-6)
        np.testing.assert_allclose([m.vector.y for m in out], 0.02, rtol=1e-6)
        # variance of a 0.1 rad sine sampled over whole periods-ish: about 0.1^2 / 2
        np.testing.assert_allclose([m.vector.z for m in out], 0.005, rtol=0.05)
        ends = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in out]
        assert ends[:2] == [1010.0, 1020.0]


@pytest.mark.parametrize('reliability,matches', [('best_effort', True), ('reliable', False)])
def test_input_reliability_matches_sensor_data_publishers(reliability, matches):
    """A best-effort (sensor-data QoS) IMU driver reaches the node only with best_effort."""
    with RosGraph({ProprioceptionNode: {'input_reliability': reliability}}) as g:
        pub = g.publisher(Imu, topics.IMU, topics.sensor_qos(), wait=False)
        if matches:
            g.wait_for(lambda: pub.get_subscription_count() == 1, 20, 'match')
            m = Imu()
            m.orientation.w = 1.0
            pub.publish(m)
            node = g.node(ProprioceptionNode)
            g.wait_for(lambda: node.counters['imu.received'] == 1, 20, 'imu received')
        else:
            time.sleep(2.0)  # discovery has long happened; the QoS are incompatible
            assert pub.get_subscription_count() == 0


@pytest.mark.parametrize('name', ['proprioception', 'learner'])
def test_arrival_clocks_tick_on_wall_time_under_use_sim_time(name, tmp_path):
    """The silent-stream and pairing waits count wall seconds, whatever /clock does.

    Under use_sim_time a timer of the node's clock runs at the replay's speed: in a 15x
    replay a 0.4 s hiccup of the IMU was 5.5 s of /clock and dropped three gait windows
    as "imu silent".  Here no /clock is published (the node's clock stays at 0), so the
    arrival clock advances only if its tick runs on the steady clock.
    """
    from terrain_som.ros.nodes.learner_node import LearnerNode

    cls, extra = {
        'proprioception': (ProprioceptionNode, {}),
        'learner': (LearnerNode, {'state_dir': str(tmp_path / 'state')}),
    }[name]
    with RosGraph({cls: {'use_sim_time': True, **extra}}) as g:
        node = g.node(cls)
        # TICK_S = 0.5 s of wall time: two ticks within a few seconds even on a busy
        # machine; on /clock's time, none ever
        g.wait_for(lambda: node.timing.get('tick', [0])[0] >= 2, 10, 'two arrival ticks')
        assert node.get_clock().now().nanoseconds == 0  # sim time stood still
