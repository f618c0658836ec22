"""Reliability of the composed nodes: fuzzing through ROS, bad parameters, corrupted files.

The fuzz test publishes hypothesis-generated malformed messages (interleaved with valid
ones) on every topic the five nodes subscribe to, paced so that no subscription queue
overflows, and checks after every batch that each receiving callback got every message
and filed each one under exactly one outcome counter (``<input>.accepted`` or a reason).
Afterwards valid data must still give the right outputs.
"""

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import OccupancyGrid, Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.parameter import Parameter
from rosgraph import RosGraph
from runproc import run_to_exit
from sensor_msgs.msg import BatteryState, Imu, PointCloud2, PointField
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

from terrain_som.core.descriptor import (
    FEATURE_CLOUD_DTYPE,
    PROFILES,
    feature_cloud_dtype,
    get_profile,
)
from terrain_som.ros import topics
from terrain_som.ros.conversions import (
    array_to_multiarray,
    array_to_occupancy_grid,
    seconds_to_stamp,
)
from terrain_som.ros.nodes.costmap_node import CostmapNode
from terrain_som.ros.nodes.feature_node import FeatureNode
from terrain_som.ros.nodes.learner_node import LearnerNode
from terrain_som.ros.nodes.planner_node import PlannerNode
from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode
from terrain_som.ros.pointcloud import (
    array_to_pointcloud2,
    pointcloud2_to_array,
    xyz_rgb_to_pointcloud2,
)

pytestmark = pytest.mark.ros
REPO = Path(__file__).resolve().parent.parent

# ------------------------------------------------------------------ message strategies
NAN, INF = math.nan, math.inf
#: Float values that break naive code; the finite ones avoid the cells checked at the end.
BAD = [NAN, INF, -INF, 1e300, -1e300, 1e-300, 3e38, 0.0, -0.0, 1.0, -1.0, 0.5, 1.5, 7.0]
floats = st.one_of(st.sampled_from(BAD), st.floats(-30.0, 10.0, allow_nan=False))
stamps = st.one_of(
    st.sampled_from(
        [
            (0, 0),
            (2**31 - 1, 999_999_999),
            (-(2**31), 0),
            (-1, 5),
            (1, 2**32 - 1),
            (2**31 - 1, 2**32 - 1),
        ]
    ),
    st.tuples(st.integers(0, 2**31 - 1), st.integers(0, 2**32 - 1)),
)
frames = st.sampled_from(
    ['', 'odom', 'map', 'base_link', 'camera_color_optical_frame', 'x' * 300, 'odom/']
)


def _float_array(draw, n: int) -> np.ndarray:
    """n float64 values, half from BAD, half uniform in [-30, 10] (few hypothesis draws)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    pick = np.array(BAD)[rng.integers(0, len(BAD), n)]
    return np.where(rng.random(n) < 0.5, pick, rng.uniform(-30.0, 10.0, n))


def _bytes(draw, n: int) -> bytes:
    return np.random.default_rng(draw(st.integers(0, 2**32 - 1))).bytes(n)


def _header(draw, msg):
    msg.header.stamp.sec, msg.header.stamp.nanosec = draw(stamps)
    msg.header.frame_id = draw(frames)
    return msg


@st.composite
def bad_clouds(draw):
    """A PointCloud2 with a random layout, data length, values, stamp and frame."""
    kind = draw(st.sampled_from(['layout', 'layout', 'values', 'features', 'empty']))
    if kind == 'values':  # a well-formed xyz+rgb cloud full of absurd values
        n = draw(st.integers(1, 40))
        xyz = _float_array(draw, 3 * n).reshape(n, 3)
        with np.errstate(over='ignore'):
            xyz = xyz.astype(np.float32)
        rgb = np.full((n, 3), draw(st.integers(0, 255)), np.uint8)
        msg = xyz_rgb_to_pointcloud2(xyz, rgb)
    elif kind == 'features':  # the features layout with absurd values
        n = draw(st.integers(0, 30))
        dtype = feature_cloud_dtype(draw(st.sampled_from(sorted(PROFILES))))
        names = [f for f in dtype.names if f != 'count']
        arr = np.zeros(n, dtype)
        vals = _float_array(draw, len(names) * n)
        with np.errstate(over='ignore'):
            for j, name in enumerate(names):
                arr[name] = vals[j :: len(names)] if n else []
        arr['count'] = draw(st.integers(0, 2**32 - 1))
        msg = array_to_pointcloud2(arr)
    elif kind == 'empty':
        msg = PointCloud2(
            height=draw(st.integers(0, 3)),
            width=0,
            point_step=draw(st.integers(0, 32)),
            row_step=0,
        )
        msg.fields = [
            PointField(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate('xyz')
        ]
    else:  # random fields, steps, sizes and data length
        names = st.sampled_from(['x', 'y', 'z', 'rgb', 'rgba', 'intensity', '', 's1', 'count'])
        fields = draw(
            st.lists(
                st.builds(
                    PointField,
                    name=names,
                    offset=st.integers(0, 40) | st.just(2**32 - 1),
                    datatype=st.integers(0, 10) | st.just(255),
                    count=st.integers(0, 3) | st.just(2**32 - 1),
                ),
                max_size=8,
            )
        )
        msg = PointCloud2(
            fields=fields,
            height=draw(st.integers(0, 4)),
            width=draw(st.integers(0, 40)),
            point_step=draw(st.integers(0, 48)),
            is_bigendian=draw(st.booleans()),
            is_dense=draw(st.booleans()),
        )
        consistent = draw(st.booleans())
        msg.row_step = (
            msg.point_step * msg.width if consistent else draw(st.integers(0, 2**32 - 1))
        )
        size = msg.row_step * msg.height if consistent else draw(st.integers(0, 3000))
        msg.data = _bytes(draw, min(size, 4000))
    return _header(draw, msg)


@st.composite
def bad_odometry(draw):
    m = _header(draw, Odometry())
    p, q = m.pose.pose.position, m.pose.pose.orientation
    p.x, p.y, p.z = draw(floats), draw(floats), draw(floats)
    quat = draw(
        st.sampled_from(
            [(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (NAN,) * 4, (1e300, 0.0, 0.0, 1e300)]
        )
        | st.tuples(*[floats] * 4)
    )
    q.x, q.y, q.z, q.w = quat
    m.twist.twist.linear.x = draw(floats)
    return m


@st.composite
def bad_imu(draw):
    m = _header(draw, Imu())
    o = m.orientation
    o.x, o.y, o.z, o.w = draw(
        st.sampled_from([(0.0,) * 4, (INF, 0.0, 0.0, 1.0)]) | st.tuples(*[floats] * 4)
    )
    return m


@st.composite
def bad_battery(draw):
    m = _header(draw, BatteryState())
    m.voltage, m.current = draw(floats), draw(floats)
    return m


@st.composite
def bad_goals(draw):
    m = _header(draw, PoseStamped())
    m.pose.position.x, m.pose.position.y = draw(floats), draw(floats)
    if draw(st.booleans()):
        m.pose.position.x = draw(st.sampled_from([1e6, -1e6, 25.0, -25.0]))  # outside
    return m


@st.composite
def bad_gait_costs(draw):
    m = _header(draw, Vector3Stamped())
    m.vector.x, m.vector.y, m.vector.z = draw(floats), draw(floats), draw(floats)
    return m


@st.composite
def bad_models(draw):
    m = Float32MultiArray()
    m.layout.dim = draw(
        st.lists(
            st.builds(
                MultiArrayDimension,
                label=st.sampled_from(['rows', 'cols', 'dim', '']),
                size=st.integers(0, 12) | st.just(2**32 - 1),
                stride=st.integers(0, 1000),
            ),
            max_size=4,
        )
    )
    m.layout.data_offset = draw(st.integers(0, 50) | st.just(2**32 - 1))
    n = draw(st.integers(0, 1000))
    fill = draw(st.sampled_from([NAN, INF, 3e38, 0.0, 10.0]))
    m.data = (
        np.full(n, fill, np.float32).tobytes()
        if draw(st.booleans())
        else _float_array(draw, draw(st.integers(0, 64))).astype(np.float32).tobytes()
    )
    return m


@st.composite
def bad_costmaps(draw):
    m = _header(draw, OccupancyGrid())
    m.info.width, m.info.height = draw(st.integers(0, 30)), draw(st.integers(0, 30))
    m.info.resolution = draw(floats)
    o = m.info.origin
    o.position.x, o.position.y = draw(floats), draw(floats)
    o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w = draw(
        st.tuples(*[floats] * 4)
    )
    n = m.info.width * m.info.height if draw(st.booleans()) else draw(st.integers(0, 1000))
    m.data = _bytes(draw, n)
    return m


# ------------------------------------------------------------------ valid messages
def plane_cloud(x0=1.0, y0=1.0, colour=(0, 200, 0), t=100.0, n_side=40, frame='odom'):
    """A 0.4 m x 0.4 m plane at z = 0.05 m with corner (x0, y0) in the map frame."""
    g = (np.arange(n_side) + 0.5) / n_side * 0.4
    x, y = np.meshgrid(g + x0, g + y0)
    xyz = np.stack([x, y, np.full_like(x, 0.05)], axis=-1).astype(np.float32)
    rgb = np.broadcast_to(np.array(colour, np.uint8), xyz.shape).copy()
    return xyz_rgb_to_pointcloud2(xyz, rgb, frame_id=frame, stamp=seconds_to_stamp(t))


def odom_at(t, x, y=0.0, vx=0.0):
    m = Odometry()
    m.header.stamp = seconds_to_stamp(t)
    m.header.frame_id = 'odom'
    m.pose.pose.position.x, m.pose.pose.position.y = x, y
    m.pose.pose.orientation.w = 1.0
    m.twist.twist.linear.x = vx
    return m


def valid_messages(topic):
    """A strategy of valid messages for ``topic`` (interleaved with the fuzz)."""
    t = st.floats(100.0, 200.0)
    if topic == topics.CAMERA_POINTS:
        return st.builds(lambda t: plane_cloud(-10.0, -10.0, t=t), t)
    if topic == topics.ODOM:
        return st.builds(lambda t: odom_at(t, 0.5, 0.5), t)
    if topic == topics.IMU:
        return st.builds(
            lambda t: _stamped(Imu(), t, lambda m: setattr(m.orientation, 'w', 1.0)), t
        )
    if topic == topics.BATTERY:
        return st.builds(lambda t: _stamped(BatteryState(voltage=12.0, current=1.0), t), t)
    if topic == topics.GOAL:
        return st.builds(lambda x: _goal(x, 0.5), st.floats(0.0, 1.9))
    if topic == topics.FEATURES:
        return st.builds(lambda t: _features_msg(-10.0, -10.0), t)
    if topic == topics.GAIT_COSTS:
        return st.builds(lambda t: _stamped(Vector3Stamped(), t), t)
    if topic == topics.MODEL:
        return st.just(None).map(lambda _: _model_msg(12.0))
    return st.just(None).map(lambda _: _small_costmap())


def _stamped(m, t, more=None):
    m.header.stamp = seconds_to_stamp(t)
    if more:
        more(m)
    return m


def _goal(x, y, frame='odom'):
    g = PoseStamped()
    g.header.frame_id = frame
    g.pose.position.x, g.pose.position.y = x, y
    g.pose.orientation.w = 1.0
    return g


def _features_msg(x0, y0, n=4):
    """A features cloud of n x n cells from corner (x0, y0) with d_sa (0.1, 0.9, 0, 5, -5)."""
    c = (np.arange(n) + 0.5) * 0.1
    x, y = np.meshgrid(c + x0, c + y0)
    arr = np.zeros(n * n, FEATURE_CLOUD_DTYPE)
    arr['x'], arr['y'] = x.ravel(), y.ravel()
    arr['s1'], arr['s2'], arr['a1'], arr['a2'], arr['count'] = 0.1, 0.9, 5.0, -5.0, 100
    return array_to_pointcloud2(arr, frame_id='odom')


def _model_msg(c1, rows=3, cols=3):
    protos = np.zeros((rows, cols, 8), np.float32)
    protos[..., :5] = np.linspace(0, 1, rows * cols * 5).reshape(rows, cols, 5)
    protos[..., 5] = c1
    return array_to_multiarray(protos, labels=list(topics.MODEL_DIM_LABELS))


def _small_costmap(w=20, h=10):
    return array_to_occupancy_grid(np.zeros((h, w), np.int8), 0.1, (0.0, 0.0), frame_id='odom')


# ------------------------------------------------------------------ the graph under test
#: topic -> (message class, strategy, QoS of the probe publisher, messages between waits)
FUZZED = {
    topics.CAMERA_POINTS: (PointCloud2, bad_clouds(), topics.reliable_qos(10), 4),
    topics.ODOM: (Odometry, bad_odometry(), topics.reliable_qos(50), 8),
    topics.IMU: (Imu, bad_imu(), topics.reliable_qos(100), 40),
    topics.BATTERY: (BatteryState, bad_battery(), topics.reliable_qos(100), 40),
    topics.GAIT_COSTS: (Vector3Stamped, bad_gait_costs(), topics.reliable_qos(100), 40),
    topics.FEATURES: (PointCloud2, bad_clouds(), topics.reliable_qos(10), 4),
    topics.MODEL: (Float32MultiArray, bad_models(), topics.latched_qos(), 1),
    topics.COSTMAP: (OccupancyGrid, bad_costmaps(), topics.latched_qos(), 1),
    topics.GOAL: (PoseStamped, bad_goals(), topics.reliable_qos(10), 8),
}
#: topic -> receivers: (node class, counter prefix, outcome counters)
RECEIVERS = {
    topics.CAMERA_POINTS: [
        # 'superseded': a newer frame replaced it while the integration worker was busy
        (
            FeatureNode,
            'cloud',
            ('accepted', 'malformed', 'empty', 'unplaced', 'stale', 'superseded'),
        )
    ],
    topics.ODOM: [
        (FeatureNode, 'odom', ('accepted', 'invalid', 'frame')),
        (ProprioceptionNode, 'odom', ('accepted', 'invalid', 'late', 'frame')),
        (LearnerNode, 'odom', ('accepted', 'invalid', 'not_newer', 'frame')),
        (CostmapNode, 'odom', ('accepted', 'invalid', 'frame')),
        (PlannerNode, 'odom', ('accepted', 'invalid', 'frame')),
    ],
    topics.IMU: [(ProprioceptionNode, 'imu', ('accepted', 'invalid', 'late'))],
    topics.BATTERY: [(ProprioceptionNode, 'battery', ('accepted', 'invalid', 'late'))],
    topics.GAIT_COSTS: [(LearnerNode, 'gait_costs', ('accepted', 'invalid'))],
    topics.FEATURES: [
        (LearnerNode, 'features', ('accepted', 'malformed')),
        (CostmapNode, 'features', ('accepted', 'malformed')),
    ],
    topics.MODEL: [(CostmapNode, 'model', ('accepted', 'malformed'))],
    topics.COSTMAP: [(PlannerNode, 'costmap', ('accepted', 'malformed'))],
    topics.GOAL: [(PlannerNode, 'goal', ('accepted', 'frame', 'invalid'))],
}
#: topic -> the node that also publishes it and its counter
PRODUCERS = {
    topics.FEATURES: (FeatureNode, 'features.published'),
    topics.GAIT_COSTS: (ProprioceptionNode, 'gait_costs.published'),
    topics.MODEL: (LearnerNode, 'model.published'),
    topics.COSTMAP: (CostmapNode, 'costmap.published'),
}
NODES = (FeatureNode, ProprioceptionNode, LearnerNode, CostmapNode, PlannerNode)


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    state = tmp_path_factory.mktemp('learner_state')
    # clouds come in bursts of 4 that must all reach the callback (depth 1, the default,
    # keeps only the newest: DDS would drop the others before the node can count them)
    # The paper's profile: the hand-made valid messages below (features, 8-D model) are
    # in its layout; the fuzzed features use either profile's layout.
    paper = {'descriptor': 'paper'}
    params = {
        FeatureNode: {'publish_rate': 10.0, 'cloud_queue_depth': 10, **paper},
        # streams silent for 0.5 s (between the fuzz batches of other topics) are given up
        # for the open windows, so windows close and late samples are exercised too
        ProprioceptionNode: {'stream_timeout': 0.5},
        LearnerNode: {'state_dir': str(state), 'min_samples': 10**9, **paper},
        CostmapNode: {'publish_rate': 10.0, **paper},
        PlannerNode: {},
    }
    with RosGraph(params) as g:
        g.diag = g.collect(DiagnosticArray, topics.DIAGNOSTICS, topics.reliable_qos(100))
        g.path = g.collect(PathMsg, topics.PATH, topics.latched_qos())
        g.costmap = g.collect(OccupancyGrid, topics.COSTMAP, topics.latched_qos())
        g.features = g.collect(PointCloud2, topics.FEATURES, topics.reliable_qos(10))
        g.model = g.collect(Float32MultiArray, topics.MODEL, topics.latched_qos())
        g.pubs = {t: g.publisher(cls, t, qos) for t, (cls, _, qos, _) in FUZZED.items()}
        for t in (topics.PATH, topics.COSTMAP, topics.FEATURES, topics.MODEL):
            g.wait_matched_publishers(t)
        _late_odometry(g)
        yield g


def _late_odometry(g):
    """Make the proprioception node file one odometry sample as late, deterministically.

    Odometry alone from 50 to 70.5 s, then quiet: the IMU and battery, never heard, are
    silent after stream_timeout (0.5 s of arrival time), so the windows up to 70 s close;
    a sample stamped 69.8 s (within time_jump of the last) is then late.  (The fuzzing
    alone reaches this only when its batches happen to be slow enough.)
    """
    node = g.node(ProprioceptionNode)
    _publish_batch(g, topics.ODOM, [odom_at(50.0 + 0.5 * i, 0.5, 0.5) for i in range(42)])
    _wait(lambda: node.agg.open_window == (70.0, 80.0), 10, 'the windows to 70 s closed')
    _publish_batch(g, topics.ODOM, [odom_at(69.8, 0.5, 0.5)])
    assert node.counters['odom.late'] == 1


def _wait(predicate, timeout, what):
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f'timed out after {timeout} s waiting for {what}')
        time.sleep(0.001)


def _quiet(g):
    """Wait until no node has a pending publication on an internal topic."""
    feat, cost, learn = g.node(FeatureNode), g.node(CostmapNode), g.node(LearnerNode)

    def idle(node, name):
        return node.counters[f'{name}.received'] == node.timing.get(name, [0])[0]

    def quiet():
        model = learn.learner.model
        return (
            idle(feat, 'publish')
            and feat.wait_integrated(0.0)  # the cloud worker has nothing left
            and idle(cost, 'update')
            and idle(learn, 'publish_model')
            and idle(learn, 'gait_costs')
            and not feat._dirty
            and not (cost.map.dirty and cost.map.ready)
            and (
                learn.learner.version == learn._published_version
                or not getattr(model, 'is_fitted', False)
            )
        )

    _wait(quiet, 10, 'the nodes to settle')
    time.sleep(0.03)  # a publication decided just before the check reaches its readers


#: Consumers of the current pose take the newest odometry only (topics.pose_qos, keep last
#: 1): a burst reaches them as at least its last message, never more than was sent.
NEWEST_ONLY = {(CostmapNode, 'odom'), (PlannerNode, 'odom'), (FeatureNode, 'odom')}


def _enough(cls, name, got: int, sent: int) -> bool:
    return got >= min(sent, 1) if (cls, name) in NEWEST_ONLY else got >= sent


def _received(g, topic):
    out = [g.node(cls).counters[f'{name}.received'] for cls, name, _ in RECEIVERS[topic]]
    if topic in PRODUCERS:
        cls, key = PRODUCERS[topic]
        out.append(g.node(cls).counters[key])
    return out


def _publish_batch(g, topic, msgs):
    """Publish msgs paced to the queue depth; assert each receiver got and filed every one."""
    _quiet(g)
    before = _received(g, topic)
    chunk = FUZZED[topic][3]
    pub = g.pubs[topic]
    for i in range(0, len(msgs), chunk):
        for m in msgs[i : i + chunk]:
            pub.publish(m)
        sent = min(i + chunk, len(msgs))

        def caught_up(sent=sent):
            now = _received(g, topic)
            extra = now[-1] - before[-1] if topic in PRODUCERS else 0
            return all(
                _enough(cls, name, n - b, sent + extra)
                for (cls, name, _), n, b in zip(RECEIVERS[topic], now, before)
            )

        _wait(caught_up, 30, f'{topic} receivers to get {sent} messages')
    _wait(
        lambda: all(
            g.node(cls).timing.get(name, [0])[0] == g.node(cls).counters[f'{name}.received']
            for cls, name, _ in RECEIVERS[topic]
        ),
        30,
        'callbacks to end',
    )
    if topic == topics.CAMERA_POINTS:  # over DDS clouds are integrated in a worker thread
        assert g.node(FeatureNode).wait_integrated(30.0), 'the cloud worker to finish'
    now = _received(g, topic)
    extra = now[-1] - before[-1] if topic in PRODUCERS else 0
    for (cls, name, outcomes), n, b in zip(RECEIVERS[topic], now, before):
        if (cls, name) in NEWEST_ONLY:
            assert 1 <= n - b <= len(msgs) + extra, (cls.__name__, name)  # the newest, no extra
        else:
            assert n - b == len(msgs) + extra, (cls.__name__, name)  # nothing lost, no extra
        c = g.node(cls).counters
        assert c[f'{name}.error'] == 0, (cls.__name__, name, 'raised')
        filed = sum(c[f'{name}.{o}'] for o in outcomes)
        if cls is FeatureNode and name == 'cloud':  # held until odometry reaches them
            filed += g.node(FeatureNode).placer.held
        assert filed == c[f'{name}.received'], (cls.__name__, name, dict(c))


@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    database=None,
    phases=[Phase.generate],
    suppress_health_check=list(HealthCheck),
)
@given(data=st.data())
def _fuzz(graph, stats: dict, data) -> None:
    """One hypothesis example: a batch of fuzzed (and some valid) messages on every topic."""
    for topic, (_, strategy, _, _) in FUZZED.items():
        n = data.draw(st.integers(8, 16), label='batch')
        msgs = [
            data.draw(valid_messages(topic) if data.draw(st.integers(0, 4)) == 0 else strategy)
            for _ in range(n)
        ]
        _publish_batch(graph, topic, msgs)
        stats['published'] += len(msgs)
    stats['batches'] += 1


@pytest.fixture(scope='module')
def fuzzed(graph) -> dict:
    """The module's graph after 25 fuzz batches; what was sent (each test may run alone)."""
    stats = {'published': 0, 'batches': 0}
    _fuzz(graph, stats)
    # settled: every node has published diagnostics since (its timers ran, backlogs done)
    graph.diag.clear()
    names = {f'terrain_som: {cls.NODE_NAME}' for cls in NODES}
    _wait(lambda: names <= {s.name for m in list(graph.diag) for s in m.status}, 10, 'settling')
    return stats


def test_fuzzed_messages_on_every_topic_are_counted_and_survived(graph, fuzzed):
    assert fuzzed['batches'] == 25
    assert all(graph.node(cls).lifecycle_state == 'active' for cls in NODES)


def record_figure(name: str, value) -> None:
    """Add a figure to $TERRAIN_SOM_FIGURES (JSON) if set (for terrain_som.apps.reliability)."""
    import json
    import os

    path = os.environ.get('TERRAIN_SOM_FIGURES')
    if path:
        figures = json.loads(Path(path).read_text()) if Path(path).exists() else {}
        figures[name] = value
        Path(path).write_text(json.dumps(figures, indent=1))


def test_after_fuzzing_every_reason_was_exercised_and_no_node_stopped(graph, fuzzed):
    assert fuzzed['published'] >= 2000
    c = {cls: graph.node(cls).counters for cls in NODES}
    for key in (
        'cloud.malformed',
        'cloud.empty',
        'cloud.unplaced',
        'cloud.accepted',
        'odom.invalid',
        'odom.accepted',
    ):
        assert c[FeatureNode][key] > 0, key
    for key in ('battery.invalid', 'imu.invalid', 'odom.late', 'battery.accepted'):
        assert c[ProprioceptionNode][key] > 0, key
    for key in ('gait_costs.invalid', 'features.malformed', 'odom.not_newer', 'odom.time_reset'):
        assert c[LearnerNode][key] > 0, key
    assert c[CostmapNode]['model.malformed'] > 0 and c[CostmapNode]['model.accepted'] > 0
    for key in ('costmap.malformed', 'goal.frame', 'goal.invalid', 'goal.accepted'):
        assert c[PlannerNode][key] > 0, key
    for node in c.values():  # no callback let an exception escape
        assert not [k for k, v in node.items() if k.endswith('.error') and v], node
    assert graph._thread.is_alive()
    # every node still publishes diagnostics, with its counters and callback timings
    graph.diag.clear()
    names = {f'terrain_som: {cls.NODE_NAME}' for cls in NODES}
    _wait(
        lambda: names <= {s.name for m in list(graph.diag) for s in m.status},
        10,
        'diagnostics of all five nodes',
    )
    status = {
        s.name: {kv.key: kv.value for kv in s.values} for m in list(graph.diag) for s in m.status
    }
    expect = {
        'feature_node': (
            'cloud.received',
            'cloud.accepted',
            'cloud.malformed',
            'cloud.time_mean_ms',
            'cloud.time_max_ms',
            'cloud.age_s',
        ),
        'proprioception_node': (
            'battery.received',
            'imu.invalid',
            'odom.age_s',
            'aggregator.windows_dropped',
            'imu.time_max_ms',
        ),
        'learner_node': (
            'learner.samples',
            'learner.last_save_time',
            'learner.last_save_age_s',
            'gait_costs.received',
            'features.time_mean_ms',
        ),
        'costmap_node': (
            'features.age_s',
            'model.age_s',
            'model.malformed',
            'update.time_mean_ms',
        ),
        'planner_node': (
            'costmap.age_s',
            'odom.age_s',
            'goal.age_s',
            'goal.frame',
            'goal.time_max_ms',
        ),
    }
    for node, keys in expect.items():
        values = status[f'terrain_som: {node}']
        assert set(keys) <= set(values), (node, set(keys) - set(values))
    assert float(status['terrain_som: planner_node']['goal.age_s']) >= 0.0
    assert (
        int(status['terrain_som: feature_node']['cloud.received'])
        == c[FeatureNode]['cloud.received']
    )
    rejected = sum(
        v
        for node in c.values()
        for k, v in node.items()
        if k.rsplit('.', 1)[-1]
        in ('malformed', 'invalid', 'empty', 'unplaced', 'stale', 'late', 'frame', 'not_newer')
    )
    record_figure(
        'fuzz',
        {
            'messages': fuzzed['published'],
            'rejected': rejected,
            'topics': len(FUZZED),
            'errors': 0,
        },
    )


def test_valid_data_after_fuzzing_gives_correct_outputs(graph, fuzzed):
    g = graph
    # feature node: a plane in a region no fuzzed value reaches (x, y in 12..12.4 m)
    _quiet(g)
    g.features.clear()
    # the robot at the plane first: fuzzed odometry may have left the rolling grid anywhere
    feat = g.node(FeatureNode)
    n_odom = feat.counters['odom.accepted']
    g.pubs[topics.ODOM].publish(odom_at(4999.0, 12.2, 12.2))
    _wait(lambda: feat.counters['odom.accepted'] > n_odom, 10, 'odometry at the plane')
    g.pubs[topics.CAMERA_POINTS].publish(plane_cloud(12.0, 12.0, t=5000.0))
    _wait(lambda: any(len(_cells_near(m, 12.0)) for m in list(g.features)), 20, 'features')
    arr = next(a for m in list(g.features) if len(a := _cells_near(m, 12.0)))
    assert len(arr) == 16 and np.all(arr['count'] == 100)
    np.testing.assert_allclose(arr['z'], 0.05, atol=1e-6)
    assert np.all(arr['s2'] > 0.9) and np.all(arr['s3'] < 1e-3)
    # proprioception + learner: a 31 s walk over fresh cells along y = 14.2 m at 0.02 m/s
    learner = g.node(LearnerNode)
    stored0 = learner.counters['descriptors.stored']
    _quiet(g)
    n_odom = learner.counters['odom.received']
    g.pubs[topics.ODOM].publish(odom_at(5999.0, 14.0, 14.2))  # a new time line begins
    _wait(lambda: learner.counters['odom.received'] > n_odom, 10, 'odometry')
    n_feat = learner.counters['features.accepted']
    g.pubs[topics.FEATURES].publish(_features_msg(14.0, 14.0))
    _wait(lambda: learner.counters['features.accepted'] > n_feat, 10, 'features')
    gait = g.collect(Vector3Stamped, topics.GAIT_COSTS, topics.reliable_qos(100))
    _walk(g, t0=6000.0, seconds=31.0, x0=14.0, y=14.2)
    _wait(lambda: len(gait) >= 2, 30, 'two gait cycles')
    np.testing.assert_allclose([m.vector.x for m in gait[:2]], 11.5, rtol=1e-5)
    np.testing.assert_allclose([m.vector.y for m in gait[:2]], 0.02, rtol=1e-5)
    _wait(lambda: learner.counters['descriptors.stored'] > stored0, 10, 'descriptors stored')
    _, T = learner.learner.trail()
    new = T[-(learner.counters['descriptors.stored'] - stored0) :]
    np.testing.assert_allclose(new[:, :5], [[0.1, 0.9, 0.0, 5.0, -5.0]] * len(new), atol=1e-6)
    np.testing.assert_allclose(new[:, 5], 11.5, rtol=1e-5)
    # costmap: a model whose prototypes all cost 12 W -> occupancy 50 (49.5) on the known
    # cells; the grid follows the robot (last odometry at (14.6, 14.2) m), so the cells are
    # placed near it and found through the message's origin
    _quiet(g)
    g.costmap.clear()
    g.pubs[topics.MODEL].publish(_model_msg(12.0))
    g.pubs[topics.FEATURES].publish(_features_msg(16.0, 12.0))
    _wait(lambda: any(_known(m) for m in list(g.costmap)), 20, 'costmap of 50s')
    grid = next(m for m in list(g.costmap) if _known(m))
    values = np.frombuffer(bytes(grid.data), np.int8).reshape(grid.info.height, -1)
    assert set(np.unique(values[values >= 0]).tolist()) == {50}
    assert (values >= 0).sum() == 16
    c0 = round((16.0 - grid.info.origin.position.x) / 0.1)
    r0 = round((12.0 - grid.info.origin.position.y) / 0.1)
    assert values[r0 : r0 + 4, c0 : c0 + 4].min() == 50  # cells of x 16..16.4, y 12..12.4 m
    # planner: a free 2 m x 1 m map, start (0.05, 0.55), goal (1.95, 0.55) in odom
    _quiet(g)
    g.path.clear()
    g.pubs[topics.COSTMAP].publish(_small_costmap())
    g.pubs[topics.ODOM].publish(odom_at(7000.0, 0.05, 0.55))
    g.pubs[topics.GOAL].publish(_goal(1.95, 0.55))
    _wait(lambda: any(len(p.poses) == 20 for p in list(g.path)), 20, 'a 20-cell path')
    path = next(p for p in list(g.path) if len(p.poses) == 20)
    xs = [ps.pose.position.x for ps in path.poses]
    np.testing.assert_allclose(xs, np.arange(20) * 0.1 + 0.05, atol=1e-6)
    np.testing.assert_allclose([ps.pose.position.y for ps in path.poses], 0.55, atol=1e-6)


def _cells_near(msg, x0):
    arr = pointcloud2_to_array(msg).reshape(-1)
    return arr[(arr['x'] > x0) & (arr['x'] < x0 + 0.4) & (arr['y'] > x0) & (arr['y'] < x0 + 0.4)]


def _known(msg):
    """True if the grid has 16 known cells, all at 50 (12 W on the 9..15 W scale)."""
    v = np.frombuffer(bytes(msg.data), np.int8)
    return int((v >= 0).sum()) == 16 and bool(np.all(v[v >= 0] == 50))


def _walk(g, t0, seconds, x0, y, speed=0.02, power=11.5):
    """Battery (10 Hz), odometry (50 Hz) and IMU (100 Hz) in stamp order, paced."""
    msgs = []
    for k in range(int(seconds * 10)):
        msgs.append(
            (
                t0 + k / 10,
                topics.BATTERY,
                _stamped(BatteryState(voltage=12.0, current=power / 12.0), t0 + k / 10),
            )
        )
    for k in range(int(seconds * 50)):
        t = t0 + k / 50
        msgs.append((t, topics.ODOM, odom_at(t, x0 + speed * (t - t0), y, speed)))
    for k in range(int(seconds * 100)):
        msgs.append(
            (
                t0 + k / 100,
                topics.IMU,
                _stamped(Imu(), t0 + k / 100, lambda m: setattr(m.orientation, 'w', 1.0)),
            )
        )
    msgs.sort(key=lambda m: m[0])
    prop = g.node(ProprioceptionNode)

    def handled():
        return sum(prop.counters[f'{k}.received'] for k in ('battery', 'odom', 'imu'))

    learner = g.node(LearnerNode)

    def odom_done():  # the planner takes the newest pose only: pace by a node taking all
        return learner.counters['odom.received']

    h0, o0, n_odom = handled(), odom_done(), 0
    for i, (_, topic, m) in enumerate(msgs):
        g.pubs[topic].publish(m)
        n_odom += topic == topics.ODOM
        if i % 8 == 7:
            _wait(
                lambda i=i, n=n_odom: handled() - h0 >= i + 1 and odom_done() - o0 >= n,
                30,
                'the walk to be handled',
            )


# ------------------------------------------------------------------ bad parameters
BAD_PARAMS = [
    (
        FeatureNode,
        {'resolution': -0.1},
        "'resolution' = -0.1 is outside the allowed range (0, 10]",
    ),
    (CostmapNode, {'cost_min': 15.0, 'cost_max': 9.0}, 'cost_min must be smaller than cost_max'),
    (PlannerNode, {'cost_min': 9.0, 'cost_max': 9.0}, 'cost_min must be smaller than cost_max'),
    (LearnerNode, {'rows': 0, 'cols': 0}, "'rows' = 0 is outside the allowed range [1, 1000]"),
    (
        ProprioceptionNode,
        {'window_length': 0.0},
        "'window_length' = 0.0 is outside the allowed range (0, 3600]",
    ),
    (
        CostmapNode,
        {'novelty_policy': 'maybe'},
        "'novelty_policy' = 'maybe' is not one of unknown, max",
    ),
    (FeatureNode, {'publish_rate': math.inf}, "'publish_rate' must be finite"),
]


@pytest.mark.parametrize(
    'cls, values, text', BAD_PARAMS, ids=[f'{c.NODE_NAME}-{"-".join(v)}' for c, v, _ in BAD_PARAMS]
)
def test_bad_parameters_are_refused_at_start(tmp_path, cls, values, text):
    from terrain_som.ros.params import ParameterValidationError

    if cls is LearnerNode:
        values = {**values, 'state_dir': str(tmp_path)}
    import rclpy
    from rosgraph import overrides

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(ParameterValidationError) as err:
            cls(context=context, parameter_overrides=overrides(values))
    finally:
        rclpy.shutdown(context=context)
    assert text in str(err.value)
    assert str(err.value).startswith(cls.NODE_NAME)


def test_run_refuses_a_bad_parameter_with_a_clear_message(tmp_path):
    proc = run_to_exit('--nodes', 'costmap_node', '--ros-args', '-p', 'cost_min:=20.0')
    assert proc.returncode == 2
    assert (
        'cost_min = 20.0 and cost_max = 15.0: cost_min must be smaller than cost_max'
        in proc.stderr
    )
    proc = subprocess.run(
        [
            sys.executable,
            '-m',
            'terrain_som',
            'simulate',
            'yard',
            '--out',
            str(tmp_path / 'b'),
            '--storage',
            'zip',
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert proc.returncode == 2 and "--storage: invalid choice: 'zip'" in proc.stderr
    assert "'mcap', 'sqlite3'" in proc.stderr


def test_runtime_parameter_changes_are_validated(tmp_path):
    with RosGraph({CostmapNode: {}, LearnerNode: {'state_dir': str(tmp_path)}}) as g:
        node = g.node(CostmapNode)
        res = node.set_parameters([Parameter('cost_min', value=20.0)])[0]
        assert not res.successful
        assert 'cost_min = 20.0 and cost_max = 15.0' in res.reason
        res = node.set_parameters([Parameter('k', value=0)])[0]
        # rclpy checks the descriptor's range itself (and names it): 'Parameter k out of range.
        # Min: 1, Max: 100, value: 0'
        assert not res.successful and 'k' in res.reason and 'Min: 1, Max: 100' in res.reason
        res = node.set_parameters([Parameter('novelty_policy', value='sometimes')])[0]
        assert not res.successful and 'not one of unknown, max' in res.reason
        assert node.get_parameter('k').value == 3 and node.params['k'] == 3
        res = node.set_parameters([Parameter('cost_min', value=10.0), Parameter('k', value=5)])
        assert all(r.successful for r in res)
        assert node.get_parameter('k').value == 5
        assert node.params['k'] == 5 and node.params['cost_min'] == 10.0  # applied
        learner = g.node(LearnerNode)
        res = learner.set_parameters([Parameter('rows', value=20)])[0]
        assert not res.successful and 'read-only' in res.reason
        assert learner.params['rows'] == 10


# ------------------------------------------------------------------ corrupted files
def _default_profile():
    from terrain_som.ros.params import default_descriptor

    return get_profile(default_descriptor())


def _make_state(state: Path, n: int = 60) -> np.ndarray:
    """A state directory of the nodes' default profile with n random descriptors."""
    from terrain_som.core.learning import OnlineLearner

    prof = _default_profile()
    rng = np.random.default_rng(5)
    X = rng.normal(size=(n, prof.dim))
    with OnlineLearner(state, min_samples=10**9, background=False, profile=prof) as learner:
        learner.add_descriptors(np.arange(n, dtype=float), X)
    return X


def _flip(path: Path, where: float, bits: int = 0xFF) -> None:
    data = bytearray(path.read_bytes())
    data[int(len(data) * where)] ^= bits
    path.write_bytes(bytes(data))


@pytest.mark.parametrize('damage', ['truncated', 'bit-flipped'])
def test_learner_node_rebuilds_a_corrupted_model_and_says_which_file(tmp_path, capfd, damage):
    state = tmp_path / 'state'
    X = _make_state(state)
    model = state / 'model.npz'
    if damage == 'truncated':
        model.write_bytes(model.read_bytes()[: model.stat().st_size // 2])
    else:
        _flip(model, 0.5)
    with RosGraph({LearnerNode: {'state_dir': str(state), 'min_samples': 10**9}}) as g:
        node = g.node(LearnerNode)
        assert node.learner.n_samples == len(X)
        assert node.learner.counters['rebuilds'] == 1
        out = g.collect(Float32MultiArray, topics.MODEL, topics.latched_qos())
        # (the fuzzing graph of this module may still hold latched fuzzed models)
        dim = _default_profile().dim
        g.wait_for(lambda: any(len(m.data) == 10 * 10 * dim for m in out), 20, 'the rebuilt model')
    err = capfd.readouterr().err
    assert f'model file {model} does not load' in err
    assert list(state.glob('model.npz.corrupt-*'))
    from terrain_som.core.som.scaled import som_class_for

    som_class_for(_default_profile()).load(model)  # the rebuilt model was saved and loads


def test_learner_node_keeps_trail_records_before_the_damage(tmp_path, capfd):
    from terrain_som.core.learning.trail import HEADER_SIZE, record_dtype

    state = tmp_path / 'state'
    X = _make_state(state, 60)
    trail = state / 'trail.bin'
    data = bytearray(trail.read_bytes())
    size = record_dtype(_default_profile().dim).itemsize
    data[HEADER_SIZE + 41 * size + 20] ^= 0x10  # damage record 41
    trail.write_bytes(bytes(data))
    with RosGraph({LearnerNode: {'state_dir': str(state), 'min_samples': 10**9}}) as g:
        node = g.node(LearnerNode)
        assert node.learner.n_samples == 41
        _, T = node.learner.trail()
        np.testing.assert_array_equal(T, X[:41])
    err = capfd.readouterr().err
    assert f'trail {trail} was damaged' in err and 'kept 41 valid records' in err


def _small_bag(path: Path) -> Path:
    from rclpy.serialization import serialize_message

    from terrain_som.ros.bag import BagWriter

    with BagWriter(path, 'mcap') as bag:
        bag.add_topic(
            topics.absolute(topics.ODOM), topics.TYPES[topics.absolute(topics.ODOM)], qos='sensor'
        )
        for k in range(400):
            bag.write(
                topics.absolute(topics.ODOM),
                serialize_message(odom_at(100 + k / 50, k * 1e-3)),
                int((100 + k / 50) * 1e9),
            )
    return next(path.glob('*.mcap'))


@pytest.mark.parametrize('damage', ['truncated', 'bit-flipped'])
def test_replay_of_a_damaged_bag_fails_naming_the_file(tmp_path, damage):
    mcap = _small_bag(tmp_path / 'bag')
    if damage == 'truncated':
        mcap.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * 0.6)])
    else:
        _flip(mcap, 0.4)
    proc = subprocess.run(
        [
            sys.executable,
            '-m',
            'terrain_som',
            'replay',
            str(tmp_path / 'bag'),
            '--into-graph',
            '--ros-args',
            '-p',
            f'learner_node:state_dir:={tmp_path / "state"}',
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert f'terrain_som replay: {mcap}' in proc.stderr
    from terrain_som.ros.bag import BagError, iter_bag

    n = 0
    with pytest.raises(BagError):
        for _ in iter_bag(tmp_path / 'bag'):
            n += 1
    assert 0 < n <= 400  # what lies before the damage was still read
