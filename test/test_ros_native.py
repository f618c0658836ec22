"""The nodes as a robot integrator meets them, over real DDS.

- fed by publishers with sensor-data QoS (best effort) on every input, the five nodes
  subscribe best effort and produce gait costs, features and a costmap;
- ``terrain_som run --ros-args -r __ns:=/hexapod`` moves every project topic and node
  under /hexapod, and every node reports ``active`` through ``get_state``;
- lifecycle: with ``autostart`` false the nodes wait unconfigured until
  ``change_state``; deactivating the learner removes its subscriptions;
- learner services: ``set_learning(false)`` keeps the stored count while the robot walks
  on, ``true`` resumes; ``save``; ``reset`` starts empty and keeps the old state aside;
- parameters: ``describe_parameters`` shows the ranges; ``-p max_range:=3`` (an integer
  for a float) starts; every parameter is either applied at run time or read-only; an
  unknown name in a params file is reported;
- health: with the IMU silent for 45 s of sim time (use_sim_time, /clock), the
  proprioception node reports WARN naming the IMU on /diagnostics.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import pytest
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import OccupancyGrid
from rosgraph import RosGraph, feed_bag
from runproc import start_run, stop_run, wait_until
from sensor_msgs.msg import PointCloud2

from terrain_som.ros import topics
from terrain_som.ros.compose import NODE_NAMES
from terrain_som.ros.nodes.costmap_node import CostmapNode
from terrain_som.ros.nodes.feature_node import FeatureNode
from terrain_som.ros.nodes.learner_node import LearnerNode
from terrain_som.ros.nodes.planner_node import PlannerNode
from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode
from terrain_som.ros.params import SPECS, load_defaults

pytestmark = pytest.mark.ros
REPO = Path(__file__).resolve().parents[1]
CLASSES = {
    c.NODE_NAME: c
    for c in (FeatureNode, ProprioceptionNode, LearnerNode, CostmapNode, PlannerNode)
}
#: Bag topics of the driver streams and the node/counter that paces each.
DRIVERS = (topics.CAMERA_POINTS, topics.ODOM, topics.IMU, topics.BATTERY)


@pytest.fixture(scope='module')
def walk(tmp_path_factory):
    """75 s of the simulated yard (7 gait cycles) as a bag."""
    from terrain_som.ros.simulate import write_yard_bag

    bag = tmp_path_factory.mktemp('bags') / 'yard75'
    write_yard_bag(bag, seed=0, duration_s=75.0)
    return bag


def pacing(feature: FeatureNode, proprio: ProprioceptionNode) -> dict:
    return {
        topics.absolute(topics.CAMERA_POINTS): (feature, 'cloud.received'),
        topics.absolute(topics.ODOM): (proprio, 'odom.received'),
        topics.absolute(topics.IMU): (proprio, 'imu.received'),
        topics.absolute(topics.BATTERY): (proprio, 'battery.received'),
    }


def call(g: RosGraph, srv_type, name: str, request=None, timeout: float = 20.0):
    """Call service ``name`` from the probe node and return the response."""
    client = g.probe.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=timeout), f'{name} not offered'
        future = client.call_async(request if request is not None else srv_type.Request())
        g.wait_for(future.done, timeout, f'{name} to answer')
        return future.result()
    finally:
        g.probe.destroy_client(client)


def settle(g: RosGraph, value, quiet: float = 1.5, timeout: float = 60.0):
    """Wait until ``value()`` has not changed for ``quiet`` s; return it."""
    last, since = value(), time.monotonic()
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        time.sleep(0.1)
        now = value()
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet:
            return now
    raise AssertionError(f'value still changing after {timeout} s: {last}')


def test_sensor_data_publishers_drive_the_whole_graph(walk, tmp_path):
    """Best-effort drivers (qos_profile_sensor_data): costs, features and a costmap come."""
    from rclpy.qos import ReliabilityPolicy, qos_profile_sensor_data

    nodes = {
        FeatureNode: {'publish_rate': 5.0},
        ProprioceptionNode: {},
        LearnerNode: {'state_dir': str(tmp_path / 'state'), 'min_samples': 10, 'epochs': 30},
        CostmapNode: {'publish_rate': 5.0},
        PlannerNode: {},
    }
    with RosGraph(nodes) as g:
        feature, proprio, learner = (
            g.node(c) for c in (FeatureNode, ProprioceptionNode, LearnerNode)
        )
        costs = g.collect(Vector3Stamped, topics.GAIT_COSTS, topics.reliable_qos(100))
        feats = g.collect(PointCloud2, topics.FEATURES, topics.reliable_qos(5))
        costmaps = g.collect(OccupancyGrid, topics.COSTMAP, topics.latched_qos())
        for t in (topics.GAIT_COSTS, topics.FEATURES, topics.COSTMAP):
            g.wait_matched_publishers(t)
        order = pacing(feature, proprio)
        sent = feed_bag(g, walk, order, qos={t: qos_profile_sensor_data for t in order})
        # every driver subscription adapted to the best-effort publishers
        drivers = {g.probe.resolve_topic_name(t) for t in DRIVERS}
        subs = [
            (n.get_name(), s)
            for n in g.nodes
            for s in n._subs
            if n.resolve_topic_name(s.topic) in drivers
        ]
        assert (
            len(subs) == 8
        )  # cloud, odom x5 (feature, proprio, learner, costmap, planner), imu, battery
        for name, s in subs:
            assert s.handle is not None and s.reliable is False, (name, s.topic)
            assert s.handle.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        g.wait_for(lambda: len(costs) >= 5, 60, 'gait costs')
        g.wait_for(lambda: feats and feats[-1].width * feats[-1].height > 100, 30, 'features')
        g.wait_for(lambda: costmaps and any(v >= 0 for v in costmaps[-1].data), 120, 'a costmap')
        share = {t: order[t][0].counters[order[t][1]] / n for t, n in sent.items()}
        print(f'\n[ros_native] best effort: share received {share}')
        assert learner.learner.n_samples >= 10
        known = sum(v >= 0 for v in costmaps[-1].data)
        assert known > 100, known
        for c in costs:
            assert 5.0 < c.vector.x < 30.0 and c.vector.y > 0.0 and c.vector.z >= 0.0


def test_learner_services_pause_resume_save_and_reset(walk, tmp_path):
    """set_learning(false) freezes the trail while the robot walks on; save; reset."""
    from std_srvs.srv import SetBool, Trigger

    state = tmp_path / 'state'
    nodes = {
        FeatureNode: {'publish_rate': 5.0},
        ProprioceptionNode: {},
        LearnerNode: {'state_dir': str(state), 'min_samples': 10, 'epochs': 30},
    }
    with RosGraph(nodes) as g:
        feature, proprio, node = (g.node(c) for c in nodes)
        learner = node.learner
        costs = g.collect(Vector3Stamped, topics.GAIT_COSTS, topics.reliable_qos(100))
        g.wait_matched_publishers(topics.GAIT_COSTS)

        def walk_on(start, end):
            feed_bag(g, walk, pacing(feature, proprio), start_s=start, end_s=end)
            settle(g, lambda: (len(costs), node.counters['gait_costs.received']))
            assert node.counters['gait_costs.received'] == len(costs)

        walk_on(0.0, 32.0)
        learned = learner.n_samples
        assert learned > 0 and len(costs) >= 2

        r = call(g, SetBool, 'learner_node/set_learning', SetBool.Request(data=False))
        assert r.success and 'paused' in r.message
        before = len(costs)
        walk_on(32.0, 54.0)
        assert len(costs) - before >= 2  # the robot walked on: gait cycles kept coming
        assert node.counters['gait_costs.paused'] == len(costs) - before
        assert learner.n_samples == learned  # ... and none was stored

        r = call(g, SetBool, 'learner_node/set_learning', SetBool.Request(data=True))
        assert r.success and 'resumed' in r.message
        walk_on(54.0, 75.0)
        assert learner.n_samples > learned
        learned = learner.n_samples

        r = call(g, Trigger, 'learner_node/save')
        assert r.success, r.message
        assert str(state) in r.message and f'{learned} descriptors' in r.message
        trail = state / 'trail.bin'
        assert trail.is_file() and learner.state.model_path.is_file()
        size = trail.stat().st_size

        r = call(g, Trigger, 'learner_node/reset')
        assert r.success, r.message
        assert learner.n_samples == 0
        asides = list(state.glob('reset-*'))
        assert len(asides) == 1 and str(asides[0]) in r.message
        assert (asides[0] / 'trail.bin').stat().st_size == size  # nothing deleted
        assert (asides[0] / learner.state.model_path.name).is_file()
        assert trail.is_file() and trail.stat().st_size < size  # a new, empty trail


def test_nodes_wait_unconfigured_without_autostart_and_follow_change_state():
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from sensor_msgs.msg import Imu

    nodes = {cls: {'autostart': False} for cls in (FeatureNode, ProprioceptionNode, PlannerNode)}
    with RosGraph(nodes) as g:
        for n in g.nodes:
            r = call(g, GetState, f'{n.get_name()}/get_state')
            assert r.current_state.label == 'unconfigured', n.get_name()
            assert n.params == {} and n._subs == []  # nothing declared or set up yet
        proprio = g.node(ProprioceptionNode)
        for transition, label in (
            (Transition.TRANSITION_CONFIGURE, 'inactive'),
            (Transition.TRANSITION_ACTIVATE, 'active'),
        ):
            r = call(
                g,
                ChangeState,
                'proprioception_node/change_state',
                ChangeState.Request(transition=Transition(id=transition)),
            )
            assert r.success
            assert call(g, GetState, 'proprioception_node/get_state').current_state.label == label
            assert proprio.lifecycle_state == label  # kept by the node itself
        assert proprio.params['max_gap'] == 1.0
        # active: it subscribes once a driver publishes; deactivate removes the subscription
        pub = g.publisher(Imu, topics.IMU, topics.reliable_qos())
        assert pub.get_subscription_count() == 1
        r = call(
            g,
            ChangeState,
            'proprioception_node/change_state',
            ChangeState.Request(transition=Transition(id=Transition.TRANSITION_DEACTIVATE)),
        )
        assert r.success
        g.wait_for(lambda: pub.get_subscription_count() == 0, 10, 'the subscription to go')
        # the others are still waiting for a lifecycle manager
        assert g.node(FeatureNode).lifecycle_state == 'unconfigured'


# -- terrain_som run as a subprocess -------------------------------------------------------


@pytest.fixture
def probe_context():
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


def _spin_until(node, future, timeout: float = 20.0):
    import rclpy

    executor = rclpy.executors.SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        executor.spin_until_future_complete(future, timeout_sec=timeout)
    finally:
        executor.remove_node(node)
    assert future.done(), 'no answer'
    return future.result()


def _service(node, srv_type, name: str, request=None):
    client = node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=30.0), f'{name} not offered'
    try:
        return _spin_until(node, client.call_async(request or srv_type.Request()))
    finally:
        node.destroy_client(client)


def test_a_namespace_moves_every_topic_and_node_and_all_are_active(tmp_path, probe_context):
    """``run --ros-args -r __ns:=/hexapod``: the contract topics live under /hexapod."""
    import rclpy
    from lifecycle_msgs.srv import GetState
    from rcl_interfaces.srv import GetParameters

    from terrain_som.ros.bag import message_class

    # a params file written like config/terrain_som.yaml ('/**/<node>' sections) applies
    # under the namespace; a plain 'learner_node:' section would not (rcl matches /learner_node)
    own = tmp_path / 'robot.yaml'
    own.write_text('/**/learner_node:\n  ros__parameters:\n    rows: 7\n')
    proc = start_run(
        '--ros-args',
        '-r',
        '__ns:=/hexapod',
        '-p',
        f'state_dir:={tmp_path}',
        '--params-file',
        str(own),
    )
    probe = rclpy.create_node('ns_probe', namespace='/hexapod', context=probe_context)
    try:
        wait_until(
            lambda: (
                {(n, '/hexapod') for n in NODE_NAMES} <= set(probe.get_node_names_and_namespaces())
            ),
            30,
            'the five nodes in /hexapod',
            proc,
        )
        for name in NODE_NAMES:
            r = _service(probe, GetState, f'/hexapod/{name}/get_state')
            assert r.current_state.label == 'active', name
        r = _service(
            probe,
            GetParameters,
            '/hexapod/learner_node/get_parameters',
            GetParameters.Request(names=['rows', 'cols']),
        )
        defaults = load_defaults('learner_node')
        assert [v.integer_value for v in r.values] == [7, defaults['cols']]
        assert defaults['rows'] != 7
        # drivers in the namespace: relative names resolve to /hexapod/...
        drivers = [
            probe.create_publisher(message_class(topics.TYPES[t]), t, topics.reliable_qos())
            for t in topics.INPUT_TOPICS
        ]
        assert drivers[0].topic_name == '/hexapod/camera/points'
        wait_until(
            lambda: all(p.get_subscription_count() > 0 for p in drivers), 30, 'inputs', proc
        )
        wanted = {
            topics.absolute(t, '/hexapod'): topics.TYPES[t]
            for t in (*topics.INPUT_TOPICS, *topics.OUTPUT_TOPICS)
        }

        def graph():
            return dict(probe.get_topic_names_and_types())

        wait_until(lambda: set(wanted) <= set(graph()), 20, 'the contract topics', proc)
        g = graph()
        for t, ty in wanted.items():
            assert g[t] == [ty], t
        for t in (*topics.INPUT_TOPICS, *topics.OUTPUT_TOPICS):
            assert topics.absolute(t) not in g, f'{topics.absolute(t)} outside the namespace'
        assert topics.DIAGNOSTICS in g  # global, as monitors expect
        services = {n for n, _ in probe.get_service_names_and_types()}
        assert '/hexapod/learner_node/set_learning' in services
        assert '/hexapod/learner_node/reset' in services
    finally:
        probe.destroy_node()
    rc, _, err = stop_run(proc, timeout=20)
    assert rc == 0, err[-3000:]
    assert (tmp_path / 'trail.bin').is_file()  # -p state_dir reached the namespaced learner


def test_an_integer_for_a_float_parameter_starts_and_typos_are_reported(tmp_path, probe_context):
    """``-p feature_node:max_range:=3`` starts (3.0); a misspelt name in a params file is named."""
    import rclpy
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import DescribeParameters, GetParameters

    params = tmp_path / 'typo.yaml'
    params.write_text('feature_node:\n  ros__parameters:\n    max_rnage: 2.0\n')
    proc = start_run(
        '--nodes',
        'feature_node',
        '--ros-args',
        '-p',
        'feature_node:max_range:=3',
        '--params-file',
        str(params),
    )
    probe = rclpy.create_node('param_probe', context=probe_context)
    try:
        wait_until(
            lambda: ('feature_node', '/') in probe.get_node_names_and_namespaces(),
            30,
            'feature_node',
            proc,
        )
        r = _service(
            probe,
            GetParameters,
            '/feature_node/get_parameters',
            GetParameters.Request(names=['max_range']),
        )
        assert r.values[0].type == ParameterType.PARAMETER_DOUBLE
        assert r.values[0].double_value == 3.0
        r = _service(
            probe,
            DescribeParameters,
            '/feature_node/describe_parameters',
            DescribeParameters.Request(names=['max_range', 'min_points', 'resolution']),
        )
        by_name = {d.name: d for d in r.descriptors}
        fr = by_name['max_range'].floating_point_range[0]
        assert (fr.from_value, fr.to_value) == (0.0, 100.0)
        assert 'must be > 0' in by_name['max_range'].additional_constraints
        ir = by_name['min_points'].integer_range[0]
        assert (ir.from_value, ir.to_value, ir.step) == (3, 1000000, 1)
        assert by_name['resolution'].read_only and not by_name['max_range'].read_only
    finally:
        probe.destroy_node()
    rc, _, err = stop_run(proc, timeout=20)
    assert rc == 0, err[-3000:]
    assert 'unknown parameter(s) for feature_node, ignored: max_rnage' in err
    assert 'Traceback' not in err


# -- parameters, in process -----------------------------------------------------------------
def another_value(spec, current):
    """A valid value of ``spec`` different from ``current``."""
    if spec.type is bool:
        return not current
    if spec.type is str:
        if spec.choices:
            return next(c for c in spec.choices if c != current)
        return current + '_changed'
    lo = spec.low if spec.low is not None else current - 10
    hi = spec.high if spec.high is not None else current + 10
    if spec.type is int:
        return current + 1 if current + 1 <= hi else current - 1
    target = current * 1.25 if current else 0.5 * (lo + hi) or 1.0
    if not lo < target <= hi:
        target = 0.5 * (current + (hi if hi - current > current - lo else lo))
    return float(target)


def test_every_parameter_is_applied_at_run_time_or_read_only(tmp_path):
    """Walk every parameter of every node: read-only ones are refused, the others used."""
    from rclpy.parameter import Parameter

    nodes = {
        cls: ({'state_dir': str(tmp_path)} if cls is LearnerNode else {})
        for cls in CLASSES.values()
    }
    applied, refused = {}, {}
    with RosGraph(nodes) as g:
        for node in g.nodes:
            name = node.get_name()
            for spec in SPECS[name]:
                current = node.get_parameter(spec.name).value
                value = another_value(spec, current)
                if spec.name == 'cost_min':
                    value = current - 1.0  # stays below cost_max
                (result,) = node.set_parameters([Parameter(spec.name, value=value)])
                if spec.read_only:
                    assert not result.successful, (name, spec.name)
                    assert node.get_parameter(spec.name).value == current
                    assert node.effective(spec.name) == current
                    refused.setdefault(name, []).append(spec.name)
                    continue
                assert result.successful, (name, spec.name, value, result.reason)
                got = node.effective(spec.name)
                if spec.type is float:
                    assert math.isclose(got, value, rel_tol=1e-9), (name, spec.name, got, value)
                else:
                    assert got == value, (name, spec.name, got, value)
                applied.setdefault(name, []).append(spec.name)
            # out of range at run time: refused, nothing changes
            spec = next((s for s in SPECS[name] if not s.read_only and s.high is not None), None)
            if spec is not None:
                before = node.effective(spec.name)
                (result,) = node.set_parameters([Parameter(spec.name, value=spec.high * 2 + 1)])
                assert not result.successful and spec.name in result.reason
                assert node.effective(spec.name) == before
        # an integer for a float at run time is that float
        feature = g.node(FeatureNode)
        (result,) = feature.set_parameters([Parameter('max_range', value=2)])
        assert result.successful and feature.effective('max_range') == 2.0
        assert isinstance(feature.get_parameter('max_range').value, float)
    print(f'\n[ros_native] run-time: {applied}\n[ros_native] read-only: {refused}')
    # the parameters the issue found ignored at run time are now applied
    for name, params in {
        'feature_node': ('min_points', 'odom_buffer', 'camera_x', 'camera_yaw', 'max_range'),
        'proprioception_node': ('max_gap', 'min_distance', 'max_invalid_fraction'),
        'learner_node': ('k', 'footprint_radius', 'max_cells_per_cycle'),
    }.items():
        assert set(params) <= set(applied[name]), name
    assert {'epochs', 'min_samples', 'retrain_every', 'state_dir'} <= set(refused['learner_node'])


def test_camera_parameters_change_where_clouds_land():
    """camera_z at run time moves the placed cloud by the same height."""
    from terrain_som.core.features.placement import PlaceOutcome

    with RosGraph({FeatureNode: {}}) as g:
        node = g.node(FeatureNode)
        node.map.placer.add_odometry(10.0, (1.0, 2.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        before = node.map.placer.place(10.0, 'camera_optical_frame', None)
        from rclpy.parameter import Parameter

        node.set_parameters([Parameter('camera_z', value=0.75)])
        after = node.map.placer.place(10.0, 'camera_optical_frame', None)
    assert before.outcome is after.outcome is PlaceOutcome.PLACED
    assert after.transform[2, 3] - before.transform[2, 3] == pytest.approx(0.5)


# -- health ---------------------------------------------------------------------------------
def test_a_silent_imu_is_reported_on_diagnostics_by_name():
    """IMU silent for 45 s of sim time, battery and odometry going on: WARN naming imu."""
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import BatteryState, Imu

    from terrain_som.ros.nodes.health import OK, WARN

    with RosGraph({ProprioceptionNode: {'use_sim_time': True}}) as g:
        node = g.node(ProprioceptionNode)
        diags = g.collect(DiagnosticArray, topics.DIAGNOSTICS, topics.reliable_qos(100))
        clock = g.publisher(Clock, topics.CLOCK, topics.reliable_qos(100), wait=False)
        g.wait_for(lambda: clock.get_subscription_count() > 0, 20, '/clock to match')
        pubs = {
            t: g.publisher(cls, t, topics.reliable_qos(1000))
            for t, cls in (
                (topics.ODOM, Odometry),
                (topics.IMU, Imu),
                (topics.BATTERY, BatteryState),
            )
        }
        t0 = 1000.0

        def stamp(t):
            return Time(sec=int(t), nanosec=int(round((t % 1) * 1e9)))

        def step(t, imu: bool):
            clock.publish(Clock(clock=stamp(t)))
            odom = Odometry()
            odom.header.stamp = stamp(t)
            odom.pose.pose.position.x = 0.02 * (t - t0)
            odom.pose.pose.orientation.w = 1.0
            odom.twist.twist.linear.x = 0.02
            pubs[topics.ODOM].publish(odom)
            bat = BatteryState(voltage=12.0, current=1.0)
            bat.header.stamp = stamp(t)
            pubs[topics.BATTERY].publish(bat)
            if imu:
                m = Imu()
                m.header.stamp = stamp(t)
                m.orientation.w = 1.0
                pubs[topics.IMU].publish(m)

        def status():
            for msg in reversed(diags):
                for s in msg.status:
                    if s.name == 'terrain_som: proprioception_node':
                        return s
            return None

        def sim_stamped(after: float):
            # the node's latest status in a message stamped at or after ``after`` (sim s)
            for msg in reversed(diags):
                if msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 < after:
                    continue
                for s in msg.status:
                    if s.name == 'terrain_som: proprioception_node':
                        return s
            return None

        t = t0
        for _ in range(10 * 20):  # 10 s at 20 Hz, all streams
            t += 0.05
            step(t, imu=True)
            time.sleep(0.002)
        g.wait_for(lambda: node.counters['imu.accepted'] >= 150, 20, 'the IMU samples')
        g.wait_for(lambda: node._now() >= t - 0.1, 20, 'the node clock to reach /clock')
        # The diagnostics timer runs on sim time: its messages carry /clock stamps. How many
        # fire is not asserted: a timer that misses periods while the executor is starved (a
        # loaded machine) skips them, as rcl timers do.
        g.wait_for(lambda: sim_stamped(t0 + 5.0) is not None, 30, 'sim-time diagnostics')
        s = status()
        assert int.from_bytes(s.level, 'little') == OK, s.message
        for _ in range(45 * 20):  # 45 s: the IMU is silent, the rest goes on
            t += 0.05
            step(t, imu=False)
            time.sleep(0.002)
        t_silent = t
        g.wait_for(lambda: node._now() >= t - 0.1, 30, 'the node clock to reach /clock')
        g.wait_for(
            lambda: sim_stamped(t_silent - 1.0) is not None, 30, 'diagnostics of the silent IMU'
        )
        s = sim_stamped(t_silent - 1.0)
    level = int.from_bytes(s.level, 'little')
    values = {kv.key: kv.value for kv in s.values}
    assert level >= WARN, s.message
    assert 'imu silent for' in s.message and 'battery' not in s.message, s.message
    assert float(values['imu.age_s']) >= 40.0  # sim seconds, since the last IMU sample
    assert float(values['battery.age_s']) < 1.0 and float(values['odom.age_s']) < 1.0


# -- launch file ------------------------------------------------------------------------------
def test_launch_file_describes_the_suite_composed_or_as_five(monkeypatch):
    """The launch file through a seam (launch / launch_ros are not installed here)."""
    import ast
    import importlib.util
    import types

    path = REPO / 'launch' / 'terrain_som.launch.py'
    ast.parse(path.read_text())  # it compiles
    setup = ast.parse((REPO / 'setup.py').read_text())
    scripts = {
        ast.literal_eval(e).split('=')[0].strip()
        for node in ast.walk(setup)
        if isinstance(node, ast.List)
        for e in node.elts
        if isinstance(e, ast.Constant) and '= terrain_som' in str(e.value)
    }
    assert scripts == {*NODE_NAMES, 'terrain_som'}

    class Recorder:
        def __init__(self, *args, **kwargs):
            self.args, self.kwargs = args, kwargs

    class IfCondition(Recorder):
        pass

    class UnlessCondition(Recorder):
        pass

    fakes = {
        'launch': {'LaunchDescription': Recorder},
        'launch.actions': {'DeclareLaunchArgument': Recorder},
        'launch.conditions': {'IfCondition': IfCondition, 'UnlessCondition': UnlessCondition},
        'launch.substitutions': {'LaunchConfiguration': Recorder},
        'launch_ros.actions': {'Node': Recorder},
    }
    if importlib.util.find_spec('launch_ros') is None:
        for name, attrs in {'launch_ros': {}, **fakes}.items():
            monkeypatch.setitem(sys.modules, name, types.SimpleNamespace(**attrs))
        # the source tree stands in for the installed share/terrain_som (no ament index here)
        import ament_index_python.packages as packages

        monkeypatch.setattr(packages, 'get_package_share_directory', lambda name: str(REPO))
        seam = True
    else:  # a machine with ROS: the real classes
        seam = False
    spec = importlib.util.spec_from_file_location('terrain_som_launch', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    if not seam:
        assert description.entities
        return
    (actions,) = description.args
    declared = {a.args[0] for a in actions if a.args}
    assert declared == {'params_file', 'use_sim_time', 'namespace', 'composed', 'log_level'}
    nodes = [a for a in actions if 'executable' in a.kwargs]
    assert {n.kwargs['executable'] for n in nodes} <= scripts
    composed = [n for n in nodes if n.kwargs['executable'] == 'terrain_som']
    (one,) = composed
    assert one.kwargs['arguments'][0] == 'run' and 'name' not in one.kwargs
    assert isinstance(one.kwargs['condition'], IfCondition)
    five = [n for n in nodes if n is not one]
    assert [n.kwargs['name'] for n in five] == list(NODE_NAMES)
    for n in (one, *five):
        assert n.kwargs['condition'].args[0].args == ('composed',)
    assert all(isinstance(n.kwargs['condition'], UnlessCondition) for n in five)
    for n in nodes:
        assert n.kwargs['namespace'].args == ('namespace',)
        assert n.kwargs['package'] == 'terrain_som'
        params = n.kwargs['parameters']
        assert params[0].args == ('params_file',)
        assert params[1]['use_sim_time'].args == ('use_sim_time',)
        assert '--log-level' in n.kwargs['arguments']
    default = next(a for a in actions if a.args == ('params_file',)).kwargs['default_value']
    assert default.endswith(os.path.join('config', 'terrain_som.yaml'))
    assert Path(default).is_file()
