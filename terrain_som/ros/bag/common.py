"""What every part of the bag reader and writer shares: errors, names, the type store."""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass

#: What the package :mod:`terrain_som.ros.bag` exports of this module.
__all__ = [
    'CDR',
    'SERVICE_EVENT_SUFFIX',
    'STORAGES',
    'TF_TYPE',
    'ZSTD_MAGIC',
    'BagDamagedError',
    'BagError',
    'BagMessage',
    'TopicDeclaration',
    'is_service_event',
    'ros_type_name',
]

STORAGES = ('mcap', 'sqlite3')
MCAP_MAGIC = b'\x89MCAP0\r\n'
INFINITE_DURATION = (9223372036, 854775807)  # rclpy Duration.Infinite as (sec, nsec)


class BagError(RuntimeError):
    """A bag cannot be written or read (missing, truncated, corrupted, bad arguments)."""


_TYPESTORE = None


def typestore():
    """Return rosbags' Jazzy type store (loaded once): message definitions, CDR codecs."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


#: Storage file suffixes and the storage they hold; ``<file>.zstd`` is FILE compression.
STORAGE_SUFFIXES = {'.db3': 'sqlite3', '.mcap': 'mcap'}
#: The only serialization format this reader (and every ROS 2 middleware) writes.
CDR = 'cdr'
#: Newest rosbag2 metadata version this reader knows (Jazzy writes 9).
NEWEST_METADATA_VERSION = 9
#: A zstd frame starts with these bytes; a CDR payload starts 00 0x (encapsulation).
ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'
#: rosbag2 records service calls on '<service>/_service_event' topics.
SERVICE_EVENT_SUFFIX = '/_service_event'
TF_TYPE = 'tf2_msgs/msg/TFMessage'
PART_RE = re.compile(r'^(?P<stem>.+)_(?P<n>\d+)(?P<ext>\.(?:db3|mcap)(?:\.zstd)?)$')


class BagDamagedError(BagError):
    """A storage file is truncated or corrupted; raised after the messages before the damage."""


def zstd_module():
    """Return the zstd module rosbags itself uses: ``compression.zstd`` (3.14+), else backports."""
    if sys.version_info >= (3, 14):
        from compression import zstd
    else:
        from backports import zstd
    return zstd


def ros_type_name(msgtype: str) -> str:
    """'pkg/Name' (dashing, ROS 1 style) -> 'pkg/msg/Name'; other names unchanged."""
    parts = msgtype.split('/')
    return f'{parts[0]}/msg/{parts[1]}' if len(parts) == 2 and all(parts) else msgtype


def is_service_event(name: str, msgtype: str) -> bool:
    """Tell a rosbag2 service-event topic ('<service>/_service_event', 'pkg/srv/X_Event')."""
    return (
        len(name) > len(SERVICE_EVENT_SUFFIX)
        and name.endswith(SERVICE_EVENT_SUFFIX)
        and '/srv/' in msgtype
        and msgtype.endswith('_Event')
    )


@dataclass(frozen=True)
class BagMessage:
    """One stored message: topic (after remapping), type, bag time [ns], CDR bytes, QoS.

    ``qos`` is the offered QoS text as the storage file holds it (YAML, may be '').
    """

    topic: str
    msgtype: str
    stamp_ns: int
    rawdata: bytes
    qos: str


@dataclass(frozen=True)
class TopicDeclaration:
    """A topic as one storage file declares it (sqlite3 topics row, MCAP channel)."""

    name: str
    msgtype: str
    serialization_format: str
    qos: str
