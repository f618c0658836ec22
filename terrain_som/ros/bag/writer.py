"""Writing rosbag2 bags (metadata version 9): :class:`BagWriter` and :func:`canonical_cdr`.

rclpy's serializer leaves CDR alignment padding (after strings) uninitialised, so the
same message can give different bytes; the writer therefore canonicalises every payload
(:func:`canonical_cdr`: a ``rosbags`` deserialize/serialize round trip that zeroes the
padding) unless ``canonical=False``.  Same messages -> byte-identical payloads.  MCAP (the
Jazzy default) is written with zstd chunk compression (MCAP's own storage level
compression, read natively by ``ros2 bag play``); sqlite3 is uncompressed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from terrain_som.ros.bag.common import STORAGES, BagError, typestore
from terrain_som.ros.bag.qos import writer_qos


def canonical_cdr(msgtype: str, data: bytes) -> bytes:
    """Re-encode CDR bytes of ``msgtype`` with zeroed alignment padding (deterministic)."""
    ts = typestore()
    return bytes(ts.serialize_cdr(ts.deserialize_cdr(data, msgtype), msgtype))


class BagWriter:
    """Write a new rosbag2 directory ``path`` (must not exist); use as a context manager."""

    def __init__(
        self,
        path: str | Path,
        storage: str = 'mcap',
        compress: bool | None = None,
        canonical: bool = True,
    ) -> None:
        if storage not in STORAGES:
            raise ValueError(f'storage must be one of {STORAGES}, got {storage!r}')
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path}: exists already; a bag is only written to a new path')
        self.storage = storage
        self.compress = (storage == 'mcap') if compress is None else bool(compress)
        if self.compress and storage != 'mcap':
            raise ValueError('compression is only offered for MCAP (chunk compression)')
        self.canonical = bool(canonical)
        self._writer = None
        self._conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        """Open the bag."""
        from rosbags.rosbag2 import Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

        plugin = StoragePlugin.MCAP if self.storage == 'mcap' else StoragePlugin.SQLITE3
        self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        if self.compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        """Close the bag (writes metadata.yaml); on an exception the bag is still closed."""
        self.close()

    def close(self) -> None:
        """Close the bag; idempotent."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def add_topic(self, topic: str, msgtype: str, qos: str = 'sensor') -> None:
        """Register ``topic`` of ROS type ``msgtype`` ('pkg/msg/Name') with an offered QoS."""
        if self._writer is None:
            raise BagError(f'{self.path}: add_topic on a bag that is not open')
        if topic in self._conns:
            raise ValueError(f'topic {topic!r} is already registered')
        ts = typestore()
        if msgtype not in ts.types:
            raise ValueError(f'unknown message type {msgtype!r} (not in the Jazzy typestore)')
        msgdef, _ = ts.generate_msgdef(msgtype, ros_version=2)
        self._conns[topic] = self._writer.add_connection(
            topic,
            msgtype,
            msgdef=msgdef,
            rihs01=ts.hash_rihs01(msgtype),
            offered_qos_profiles=[writer_qos(qos)],
        )
        self.counts[topic] = 0

    def write(self, topic: str, msg_or_bytes: Any, stamp_ns: int) -> None:
        """Write one message (an rclpy message or CDR bytes) with the bag time ``stamp_ns``."""
        conn = self._conns.get(topic)
        if conn is None:
            raise ValueError(f'topic {topic!r} was not added (add_topic first)')
        if isinstance(msg_or_bytes, (bytes, bytearray, memoryview)):
            data = bytes(msg_or_bytes)
        else:
            from rclpy.serialization import serialize_message

            data = serialize_message(msg_or_bytes)
        if self.canonical:
            data = canonical_cdr(conn.msgtype, data)
        self._writer.write(conn, int(stamp_ns), data)
        self.counts[topic] += 1
