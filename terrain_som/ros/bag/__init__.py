"""rosbag2 writing (metadata version 9) and reading (versions 1-9), on ``rosbags`` and rclpy.

:class:`BagWriter` writes MCAP (zstd chunks) or sqlite3 with canonical CDR payloads and
the offered QoS (``sensor``, ``reliable``, ``latched``); :func:`iter_bag` streams
:class:`BagMessage` in file order from any bag, also a damaged one (then
:class:`BagDamagedError` names the file and where it broke); :func:`bag_info` counts what
the files hold; :func:`decode_tf_message` gives ROS-free :class:`TransformRecord`.
The formats and rules: docs/design/replay.md.
"""

from terrain_som.ros.bag import common
from terrain_som.ros.bag.common import *  # noqa: F403 (its __all__: the shared names)
from terrain_som.ros.bag.qos import QOS_KEYS, normalize_qos, parse_offered_qos, qos_summary
from terrain_som.ros.bag.reader import (
    TransformRecord,
    bag_info,
    decode_tf_message,
    deserialize,
    iter_bag,
    message_class,
)
from terrain_som.ros.bag.writer import BagWriter, canonical_cdr

__all__ = [
    *common.__all__,
    'QOS_KEYS',
    'BagWriter',
    'TransformRecord',
    'bag_info',
    'canonical_cdr',
    'decode_tf_message',
    'deserialize',
    'iter_bag',
    'message_class',
    'normalize_qos',
    'parse_offered_qos',
    'qos_summary',
]
