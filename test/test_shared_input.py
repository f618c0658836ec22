"""One odometry subscription per process: every node gets every sample, hosts move."""

import pytest
from nav_msgs.msg import Odometry
from rosgraph import RosGraph

from terrain_som.ros import topics
from terrain_som.ros.nodes.learner_node import LearnerNode
from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode
from terrain_som.ros.shared_input import SHARED_INPUTS

pytestmark = pytest.mark.ros


def _send(g: RosGraph, pub, n: int, start: int) -> None:
    for i in range(start, start + n):
        m = Odometry()
        m.header.stamp.sec = 100 + i
        m.header.frame_id, m.child_frame_id = 'odom', 'base_link'
        m.pose.pose.position.x = 0.01 * i
        m.pose.pose.orientation.w = 1.0
        pub.publish(m)


def test_nodes_share_one_odometry_reader_that_moves_when_its_host_goes(tmp_path):
    # two aggregators (every sample): the same QoS, so one reader
    with RosGraph({ProprioceptionNode: {}, LearnerNode: {'state_dir': str(tmp_path)}}) as g:
        proprio, learner = g.node(ProprioceptionNode), g.node(LearnerNode)
        pub = g.publisher(Odometry, topics.ODOM, topics.stream_qos())
        odom = g.probe.resolve_topic_name(topics.ODOM)
        assert pub.get_subscription_count() == 1  # two nodes, one DDS reader
        assert SHARED_INPUTS.readers(g.context, odom) == 1
        assert SHARED_INPUTS.listeners(g.context, odom) == 2

        def taken(node) -> int:
            return node.counters['odom.received']

        _send(g, pub, 50, 0)
        g.wait_for(lambda: taken(proprio) == 50 and taken(learner) == 50, 20, '50 each')

        # the first node to activate hosts the reader; deactivated, it hosts on for the other
        [host] = SHARED_INPUTS.hosts(g.context, odom)
        other = learner if host is proprio else proprio
        host.trigger_deactivate()
        assert host.lifecycle_state == 'inactive'
        _send(g, pub, 20, 50)
        g.wait_for(lambda: taken(other) == 70, 20, 'the other node to take 20 more')
        assert taken(host) == 50  # inactive: no input
        assert pub.get_subscription_count() == 1

        # cleaned up, the host hands the reader to the node still listening
        host.trigger_cleanup()
        assert host.lifecycle_state == 'unconfigured'
        assert SHARED_INPUTS.hosts(g.context, odom) == [other]
        g.wait_for(lambda: pub.get_subscription_count() == 1, 20, 'the moved reader to match')
        _send(g, pub, 20, 70)
        g.wait_for(lambda: taken(other) == 90, 20, 'the other node to take 20 more')

        # the last listener leaves: no reader
        other.trigger_deactivate()
        g.wait_for(lambda: pub.get_subscription_count() == 0, 20, 'the reader to go')
        assert SHARED_INPUTS.readers(g.context, odom) == 0
