"""Test-session set-up: an isolated ROS 2 graph for every test run.

Each run gets its own ROS_DOMAIN_ID (derived from the process id) and discovery limited
to localhost, so parallel runs and other ROS graphs on the machine never cross-talk.
This must happen before any test imports rclpy.
"""

import os
import tempfile

os.environ['ROS_DOMAIN_ID'] = str(10 + os.getpid() % 90)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='terrain_som_roslog_'))
os.environ.pop('ROS_LOCALHOST_ONLY', None)
