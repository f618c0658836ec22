"""The packaged Fast DDS profile bounds what a reliable KEEP_ALL reader queues.

A reliable KEEP_ALL reader acknowledges a sample as soon as it is in its history, so a
writer blocks only when that history is full: with Fast DDS's default (5,000 samples) a
node that fell behind a fast replay worked on odometry 100 s old (docs/fast_replay.md).
Here a reader process with config/fastdds_large_data.xml never takes; the test's writer
(default profile: 5,000 samples of its own) publishes until the publish call fails.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from runproc import REPO

from terrain_som.ros import topics

pytestmark = pytest.mark.ros

#: The cap of the packaged profile (data_reader terrain_som_reader, max_samples).
READER_CAP = 1000
#: Fast DDS's default history limit, the writer's here.
WRITER_DEFAULT = 5000

READER = """
import sys, time
import rclpy
from std_msgs.msg import Int32
from terrain_som.ros import topics
rclpy.init()
node = rclpy.create_node('stalled_reader')
node.create_subscription(Int32, '/reader_queue_test', lambda m: None, topics.stream_qos())
print('READY', flush=True)
sys.stdin.readline()  # never spun: the samples stay in the reader's history
"""


def test_a_reader_with_the_packaged_profile_pushes_back_after_1000_samples():
    import rclpy
    from rclpy._rclpy_pybind11 import RCLError
    from std_msgs.msg import Int32

    profile = str(REPO / 'config' / 'fastdds_large_data.xml')
    env = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=profile)
    env.pop('FASTDDS_DEFAULT_PROFILES_FILE', None)
    reader = subprocess.Popen(
        [sys.executable, '-c', READER],
        cwd=REPO,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        assert reader.stdout.readline().strip() == 'READY'
        node = rclpy.create_node('queue_writer', context=context)
        pub = node.create_publisher(Int32, '/reader_queue_test', topics.stream_qos())
        for _ in range(600):  # matched within 30 s
            if pub.get_subscription_count() == 1:
                break
            time.sleep(0.05)
        assert pub.get_subscription_count() == 1
        published = 0
        try:
            while published < 3 * WRITER_DEFAULT:
                pub.publish(Int32(data=published))
                published += 1
        except RCLError:
            pass  # the writer's history is full of samples the reader did not accept
        # the writer's own history plus at most what the reader queued before refusing
        # more (acknowledgements still on their way can make it a little less); with
        # Fast DDS's default reader history it is 10,000
        assert WRITER_DEFAULT <= published <= WRITER_DEFAULT + READER_CAP, published
        print(f'[reader queue] the writer published {published} before blocking')
    finally:
        reader.stdin.close()
        reader.wait(30)
        rclpy.shutdown(context=context)
