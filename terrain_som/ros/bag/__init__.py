"""rosbag2 writing (metadata version 9) and reading (versions 1-9), on ``rosbags`` and rclpy.

Writing: :class:`BagWriter` serializes messages with rclpy's ``serialize_message`` (or
takes CDR bytes), registers each topic with its Jazzy message definition and RIHS01
hash from the ``rosbags`` typestore and records the *offered* QoS profile:

- ``sensor``   best effort, volatile, keep last 5 (sensor topics),
- ``reliable`` reliable, volatile, keep last 10,
- ``latched``  reliable, transient local, keep last 1.

rclpy's serializer leaves CDR alignment padding (after strings) uninitialised, so the
same message can give different bytes; the writer therefore canonicalises every payload
(:func:`canonical_cdr`: a ``rosbags`` deserialize/serialize round trip that zeroes the
padding) unless ``canonical=False``.  Same messages -> byte-identical payloads.

MCAP (the Jazzy default) is written with zstd chunk compression (MCAP's own storage
level compression, read natively by ``ros2 bag play``); sqlite3 is uncompressed.

Reading: :func:`iter_bag` streams :class:`BagMessage` (topic, msgtype, stamp_ns,
rawdata, qos) in file order from a bag directory (metadata versions 1-9; without
metadata.yaml, the storage files of one split bag) or one storage file: sqlite3 of every
schema generation and MCAP of any writer, with its own MCAP record scanner and plain
sqlite3 queries, so a bag that was cut short (recorder killed, disk full) or damaged
still yields every message before the damage; then :class:`BagDamagedError` names the
file and the byte offset (MCAP) or message index (sqlite3) where it broke.  zstd FILE
compression (``*.db3.zstd``, ``*.mcap.zstd``: decompressed to a temporary file) and
MESSAGE compression are undone with the zstd module rosbags uses (``backports.zstd``).
Only CDR is read: another serialization format is refused, naming it and the topic.

:func:`bag_info` counts what the files hold (``terrain_som bag info``);
:func:`deserialize` turns CDR bytes into the rclpy message of a type string;
:func:`decode_tf_message` turns a tf2_msgs/TFMessage into ROS-free
:class:`TransformRecord` (rosbags' type store knows the type, no tf2_msgs needed).
"""

from terrain_som.ros.bag.common import (
    CDR,
    SERVICE_EVENT_SUFFIX,
    STORAGES,
    TF_TYPE,
    ZSTD_MAGIC,
    BagDamagedError,
    BagError,
    BagMessage,
    TopicDeclaration,
    is_service_event,
    ros_type_name,
)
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
    'CDR',
    'QOS_KEYS',
    'SERVICE_EVENT_SUFFIX',
    'STORAGES',
    'TF_TYPE',
    'ZSTD_MAGIC',
    'BagDamagedError',
    'BagError',
    'BagMessage',
    'BagWriter',
    'TopicDeclaration',
    'TransformRecord',
    'bag_info',
    'canonical_cdr',
    'decode_tf_message',
    'deserialize',
    'is_service_event',
    'iter_bag',
    'message_class',
    'normalize_qos',
    'parse_offered_qos',
    'qos_summary',
    'ros_type_name',
]
