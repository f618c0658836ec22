"""The feature node's cloud intake: CDR bytes, the worker thread, integrate_rate, loss WARN.

Callbacks are called directly (the order is the test's) except in the last test: a
camera driver in a child process on Fast DDS defaults, over DDS, raises the frame-loss
WARN on /diagnostics.
"""

from __future__ import annotations

import re
import subprocess
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import serialize_message
from rosgraph import RosGraph
from runproc import REPO

from terrain_som.core.features.cloud import to_array
from terrain_som.ros import topics
from terrain_som.ros.conversions import seconds_to_stamp
from terrain_som.ros.nodes.feature_node import FeatureNode
from terrain_som.ros.nodes.health import WARN
from terrain_som.ros.pointcloud import xyz_rgb_to_pointcloud2

pytestmark = pytest.mark.ros


def plane(t: float, colour=(0, 200, 0), frame='odom'):
    """A 0.4 m x 0.4 m plane at z = 0.05 m in the map frame (16 cells), stamped t [s]."""
    g = (np.arange(40) + 0.5) / 40 * 0.4 + 1.0
    x, y = np.meshgrid(g, g)
    xyz = np.stack([x, y, np.full_like(x, 0.05)], axis=-1).astype(np.float32)
    rgb = np.broadcast_to(np.array(colour, np.uint8), xyz.shape).copy()
    return xyz_rgb_to_pointcloud2(xyz, rgb, frame_id=frame, stamp=seconds_to_stamp(t))


def cells(node) -> np.ndarray:
    """The grid's cell features as a structured array; the grid is emptied."""
    arr = to_array(node.map.grid.descriptors(radius=0))
    node.map.grid.reset()
    return arr


def assert_same_cells(a: np.ndarray, b: np.ndarray) -> None:
    assert a.dtype == b.dtype and len(a) == len(b) == 16
    for name in a.dtype.names:
        assert np.array_equal(a[name], b[name], equal_nan=True), name


def test_bytes_and_messages_give_the_same_grid_and_bytes_go_through_the_worker():
    with RosGraph({FeatureNode: {}}) as g:
        node = g.node(FeatureNode)
        node.on_cloud(plane(10.0))  # a message: integrated before on_cloud returns
        assert node.counters['cloud.integrated'] == 1
        direct = cells(node)
        node.on_cloud(serialize_message(plane(10.1)))  # bytes given directly: the same
        assert node.counters['cloud.integrated'] == 2
        assert_same_cells(cells(node), direct)
        node.on_cloud_bytes(serialize_message(plane(10.2)))
        assert node.wait_integrated(20.0)
        assert node.counters['cloud.integrated'] == 3
        assert_same_cells(cells(node), direct)
        assert node.timing['integrate'][0] == 1  # timed in the worker


def test_a_busy_worker_keeps_the_newest_frame_and_counts_the_replaced_ones():
    with RosGraph({FeatureNode: {}}) as g:
        node = g.node(FeatureNode)
        gate = threading.Event()
        original = node.integrate

        def slow(msg, placement):
            gate.wait(20.0)
            original(msg, placement)

        node.integrate = slow
        for i in range(5):
            node.on_cloud_bytes(serialize_message(plane(20.0 + i)))
            if i == 0:  # the worker has taken the first one and waits on the gate
                g.wait_for(lambda: node.worker.pending == 1 and node.worker._busy, 10, 'busy')
        assert node.counters['cloud.superseded'] == 3  # 2 and 3 and 4 waited, 4 is kept
        gate.set()
        assert node.wait_integrated(20.0)
        assert node.counters['cloud.integrated'] == 2
        assert node.map.data_stamp.sec == 24  # the newest pending frame was integrated


def test_malformed_bytes_are_refused_before_the_worker_and_counted():
    with RosGraph({FeatureNode: {}}) as g:
        node = g.node(FeatureNode)
        good = serialize_message(plane(30.0))
        node.on_cloud_bytes(good[:100])  # cut inside the fields
        node.on_cloud_bytes(b'\x00\x07\x00\x00' + good[4:])  # XCDR2
        bad = plane(30.1)
        bad.point_step = 8  # too small for the fields
        node.on_cloud_bytes(serialize_message(bad))
        assert node.counters['cloud.malformed'] == 3
        assert node.worker.pending == 0 and node.counters['cloud.error'] == 0


def test_integrate_rate_drops_frames_by_stamp_before_reading_them():
    with RosGraph({FeatureNode: {'integrate_rate': 10.0}}) as g:
        node = g.node(FeatureNode)
        stamps = 40.0 + np.arange(90) / 30.0  # 3 s of a 30 Hz camera
        for t in stamps:
            node.on_cloud(serialize_message(plane(float(t))))
        c = node.counters
        assert c['cloud.integrated'] == 30 and c['cloud.rate_limited'] == 60
        assert node.effective('integrate_rate') == 10.0
        from rclpy.parameter import Parameter

        node.set_parameters([Parameter('integrate_rate', value=0.0)])
        for t in stamps + 10.0:
            node.on_cloud(serialize_message(plane(float(t))))
        assert c['cloud.integrated'] == 120 and c['cloud.rate_limited'] == 60


def test_lost_frames_raise_a_warn_naming_the_topic_and_both_rates():
    """Every 60th frame of a 30 Hz camera arrives (the measured loss on Fast DDS
    defaults): the node's health is WARN with 0.5 Hz received and stamps 30.0 Hz; the
    frames that do arrive are integrated; a lossless camera clears it."""
    with RosGraph({FeatureNode: {}}) as g:
        node = g.node(FeatureNode)
        for k in range(4):
            if k:
                node.input_lost('cloud', 59)  # DDS's message_lost event: 59 frames between
            node.on_cloud_bytes(serialize_message(plane(50.0 + 2.0 * k)))
            assert node.wait_integrated(20.0)  # frames 2 s apart: none waits for another
        level, message = node.health()
        assert level == WARN
        assert message.startswith(
            "camera/points: 0.5 Hz received, stamps 30.0 Hz: the publisher's transport drops "
            'frames; give the driver config/fastdds_large_data.xml (docs/camera_transport.md)'
        )
        assert node.counters['cloud.integrated'] == 4
        values = node.diagnostic_values()
        assert float(values['cloud.received_hz']) == pytest.approx(0.5)
        assert float(values['cloud.stamps_hz']) == pytest.approx(30.0)
        for i in range(1, 181):  # 6 s at 30 Hz, none lost
            node.on_cloud_bytes(serialize_message(plane(56.0 + i / 30)))
        node.wait_integrated(20.0)
        assert node.frame_loss() is None and 'camera/points' not in node.health()[1]


def test_dds_lost_sample_reports_warn_when_too_few_frames_arrive_to_count_stamps():
    """One frame in 2 s and DDS reporting 60 lost (Fast DDS defaults): WARN from the
    reports, with both rates; a node that sees no report does not warn."""
    with RosGraph({FeatureNode: {}}) as g:
        node = g.node(FeatureNode)
        node.on_cloud_bytes(serialize_message(plane(70.0)))
        assert node.wait_integrated(20.0)
        assert node.frame_loss() is None  # one frame, nothing reported lost
        for _ in range(6):
            node.input_lost('cloud', 10)  # DDS's message_lost event
            time.sleep(0.4)
        m = re.match(
            r'camera/points: ([0-9.]+) Hz received, ([0-9.]+) Hz lost in transport: ',
            node.frame_loss() or '',
        )
        assert m, node.frame_loss()
        received, lost = float(m.group(1)), float(m.group(2))
        assert 0 < received < lost and lost == pytest.approx(60 / 2.0, rel=0.3)
        assert node.counters['cloud.lost'] == 0  # input_lost is the hook; base counts events


def test_a_driver_on_fast_dds_defaults_gets_the_transport_warn_within_10_s():
    """A driver child process with no Fast DDS profile (defaults) publishing 640 x 480
    clouds at 30 Hz best effort: /diagnostics WARNs within 10 s of the first cloud sent
    (received, or reported lost by DDS: on defaults often none at all arrives)."""
    from terrain_som.apps.bench.camera_transport import driver_command, driver_environment

    with RosGraph({FeatureNode: {}}) as g:
        node = g.node(FeatureNode)
        diags = g.collect(DiagnosticArray, topics.DIAGNOSTICS, topics.reliable_qos(50))
        g.wait_matched_publishers(topics.DIAGNOSTICS)
        env = driver_environment('none')
        assert not {'FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'} & set(env)
        child = subprocess.Popen(
            driver_command(40.0), cwd=REPO, env=env, stdout=subprocess.DEVNULL
        )
        try:
            g.wait_for(
                lambda: node.counters['cloud.received'] + node.counters['cloud.lost'] > 0,
                60,
                'the first cloud',
            )
            first = time.monotonic()
            pattern = re.compile(
                r'camera/points: ([0-9.]+) Hz received, (?:stamps )?([0-9.]+) Hz'
                r"(?: lost in transport)?: the publisher's "
                r'transport drops frames; give the driver config/fastdds_large_data\.xml'
            )

            def warned():
                for msg in diags:
                    for s in msg.status:
                        if s.name.endswith('feature_node') and s.level == bytes([WARN]):
                            m = pattern.search(s.message)
                            if m:
                                return m
                return None

            g.wait_for(lambda: warned() is not None, 10.0, 'the transport WARN')
            assert time.monotonic() - first <= 10.0
            m = warned()
            received, stamps = float(m.group(1)), float(m.group(2))
            assert stamps == pytest.approx(30.0, rel=0.2)
            assert received < 0.75 * stamps
        finally:
            child.terminate()
            child.wait(timeout=20)
