"""Tests of ``terrain_som run``: the five nodes in one process, seen from another one.

The graph runs as a subprocess (this test's ROS domain, localhost discovery, learner
state in a tmp dir); the test looks at it through rclpy's graph API, feeds it one gait
cycle's worth of input, and stops it with SIGTERM.
"""

from __future__ import annotations

import signal
import time

import pytest
from runproc import run_output, run_to_exit, start_run, stop_run, wait_until

from terrain_som.ros import topics
from terrain_som.ros.compose import NODE_NAMES


@pytest.mark.ros
def test_run_graph_is_visible_and_stops_cleanly_on_sigterm(tmp_path) -> None:
    import rclpy
    from geometry_msgs.msg import Vector3Stamped

    from terrain_som.ros.conversions import seconds_to_stamp

    state = tmp_path / 'state'
    proc = start_run(state_dir=state)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('compose_probe', context=context)
    try:

        def names():
            return {n for n, _ in node.get_node_names_and_namespaces()}

        wait_until(
            lambda: set(NODE_NAMES) <= names() or proc.poll() is not None, 60, 'the five nodes'
        )
        assert proc.poll() is None, run_output(proc)[1][-2000:]
        assert set(NODE_NAMES) <= names()

        expected = {
            topics.absolute(t): topics.TYPES[t]
            for t in (*topics.INPUT_TOPICS, *topics.OUTPUT_TOPICS, topics.DIAGNOSTICS)
        }
        # the nodes subscribe to a driver topic once a publisher of it appears (and adapt
        # to its QoS, as rosbag2's recorder does): play the drivers
        from rclpy.qos import qos_profile_sensor_data

        from terrain_som.ros.bag import message_class

        drivers = [
            node.create_publisher(
                message_class(topics.TYPES[t]),
                t,
                qos_profile_sensor_data if t == topics.CAMERA_POINTS else topics.reliable_qos(),
            )
            for t in topics.INPUT_TOPICS
        ]
        wait_until(lambda: all(p.get_subscription_count() > 0 for p in drivers), 60, 'the inputs')
        # each subscriber appears on its own, once its node has seen the publisher (the
        # bounds are liveness bounds: a loaded machine compiling kernels takes tens of s)
        wait_until(lambda: node.count_subscribers(topics.ODOM) >= 2, 60, 'the odometry readers')

        def graph():
            return dict(node.get_topic_names_and_types())

        wait_until(lambda: all(t in graph() for t in expected), 60, 'the contract topics')
        g = graph()
        for t, ty in expected.items():
            assert g[t] == [ty], t
        assert node.count_publishers(topics.GAIT_COSTS) == 1
        # five nodes take odometry (the grids follow it) through two shared readers: every
        # sample (feature, proprioception, learner), the newest (costmap, planner)
        assert node.count_subscribers(topics.ODOM) == 2
        assert node.count_subscribers(topics.CAMERA_POINTS) == 1
        for t in topics.OUTPUT_TOPICS:
            assert node.count_publishers(t) == 1, t
        owners = {
            'proprioception_node': topics.GAIT_COSTS,
            'learner_node': topics.MODEL,
            'costmap_node': topics.COSTMAP,
            'planner_node': topics.PATH,
            'feature_node': topics.FEATURES,
        }

        def by_node():
            return {
                n: {t for t, _ in node.get_publisher_names_and_types_by_node(n, '/')}
                for n in NODE_NAMES
            }

        # the per-node view of the graph fills in after the per-topic counts (seen here:
        # only /proprioception_node/transition_event listed while the count was already 1)
        wait_until(
            lambda: all(topics.absolute(t) in by_node()[n] for n, t in owners.items()),
            60,
            'each output under its node',
        )

        # the learner stores what it gets: one gait cycle (no cell features: no descriptor)
        pub = node.create_publisher(Vector3Stamped, topics.GAIT_COSTS, topics.reliable_qos())
        wait_until(lambda: pub.get_subscription_count() >= 1, 60, 'the learner to match')
        m = Vector3Stamped()
        m.header.stamp = seconds_to_stamp(1.7e9)
        m.vector.x, m.vector.y, m.vector.z = 10.0, 0.02, 0.001
        pub.publish(m)
        pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0))
        time.sleep(0.5)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
    t0 = time.monotonic()
    rc, out, err = stop_run(proc)
    took = time.monotonic() - t0
    print(f'\n[compose] SIGTERM to exit: {took:.2f} s')
    assert rc == 0, err[-3000:]
    assert (state / 'trail.bin').is_file()
    assert 'Traceback' not in err
    assert 'gait cycle at t=1700000000.0 s' in err + out


@pytest.mark.ros
def test_run_subset_and_sigint(tmp_path) -> None:
    """--nodes runs only those; Ctrl-C (SIGINT) also stops with exit code 0."""
    import rclpy

    proc = start_run(
        '--nodes', 'proprioception_node', 'learner_node', state_dir=tmp_path / 'state'
    )
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('compose_probe2', context=context)
    try:

        def names():
            return {n for n, _ in node.get_node_names_and_namespaces()}

        # the learner's name is in the graph before it has configured (opened its trail):
        # a SIGINT then would stop a start, not a running learner (seen on a loaded machine)
        trail = tmp_path / 'state' / 'trail.bin'
        wait_until(
            lambda: (
                ({'proprioception_node', 'learner_node'} <= names() and trail.is_file())
                or proc.poll() is not None
            ),
            60,
            'two nodes',
        )
        time.sleep(0.5)
        assert not {'feature_node', 'costmap_node', 'planner_node'} & names()
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
    rc, _, err = stop_run(proc, signal.SIGINT)
    assert rc == 0, err[-3000:]
    assert (tmp_path / 'state' / 'trail.bin').is_file()


def test_run_rejects_a_bad_parameter(tmp_path) -> None:
    proc = run_to_exit(
        '--ros-args', '-p', f'learner_node:state_dir:={tmp_path}', '-p', 'learner_node:rows:=0'
    )
    assert proc.returncode == 2
    assert 'rows' in proc.stderr


def test_run_refuses_a_state_directory_of_the_other_profile_clearly(tmp_path) -> None:
    """A state directory learned with one descriptor profile (here the paper's, 8 values per
    trail record) and a learner of the other: exit 2 with one message naming both profiles
    and the ways out, no traceback, and the trail untouched (nothing learned is lost)."""
    import numpy as np

    from terrain_som.core.descriptor import PROFILES
    from terrain_som.core.learning import OnlineLearner
    from terrain_som.ros.params import default_descriptor

    default = default_descriptor()
    other = next(p for p in PROFILES if p != default)
    state = tmp_path / 'state'
    with OnlineLearner(state, min_samples=10**9, background=False, profile=other) as learner:
        learner.add_descriptors(
            np.arange(5.0), np.random.default_rng(0).random((5, PROFILES[other].dim))
        )
    before = (state / 'trail.bin').read_bytes()
    proc = run_to_exit(
        '--nodes', 'learner_node', '--ros-args', '-p', f'learner_node:state_dir:={state}'
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert 'Traceback' not in proc.stderr
    assert f'learner_node did not start: TrailError: {state / "trail.bin"}' in proc.stderr
    assert f"(descriptor '{other}')" in proc.stderr and f"(descriptor '{default}')" in proc.stderr
    assert 'set the descriptor parameter' in proc.stderr
    assert (state / 'trail.bin').read_bytes() == before


def test_executor_choice_and_cloud_qos():
    import rclpy
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    from rclpy.qos import ReliabilityPolicy

    from terrain_som.ros.compose import executor_for

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        assert type(executor_for(1, context=ctx)).__name__ == 'EventsExecutor'
        assert type(executor_for(1, context=ctx, kind='single')) is SingleThreadedExecutor
        assert type(executor_for(3, context=ctx)) is MultiThreadedExecutor
        with pytest.raises(ValueError, match='threads'):
            executor_for(0, context=ctx)
        with pytest.raises(ValueError, match='executor must be one of'):
            executor_for(1, context=ctx, kind='fast')
    finally:
        rclpy.shutdown(context=ctx)
    newest = topics.sensor_qos(1)
    assert newest.depth == 1 and newest.reliability == ReliabilityPolicy.BEST_EFFORT
    assert topics.sensor_qos(2, 'reliable').reliability == ReliabilityPolicy.RELIABLE
    with pytest.raises(KeyError):
        topics.sensor_qos(1, 'sometimes')
