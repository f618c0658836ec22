"""rosbag2 (metadata version 9) writing and reading, on ``rosbags`` and rclpy serialization.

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
rawdata, qos) in file order with its own MCAP record scanner and plain sqlite3 queries,
so a bag that was cut short (recorder killed, disk full) or damaged still yields every
message before the damage; then :class:`BagError` names the file and the byte offset
(MCAP) or message index (sqlite3) where it broke.  :func:`deserialize` turns CDR bytes
into the rclpy message class of a type string; :func:`bag_info` summarises a bag.
"""

from __future__ import annotations

import importlib
import io
import sqlite3
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

STORAGES = ("mcap", "sqlite3")
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_INFINITE = (9223372036, 854775807)   # rclpy Duration.Infinite as (sec, nsec)


class BagError(RuntimeError):
    """A bag cannot be written or read (missing, truncated, corrupted, bad arguments)."""


def _qos(kind: str):
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    inf = QosTime(*_INFINITE)
    table = {
        "sensor": (5, QosReliability.BEST_EFFORT, QosDurability.VOLATILE),
        "reliable": (10, QosReliability.RELIABLE, QosDurability.VOLATILE),
        "latched": (1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL),
    }
    if kind not in table:
        raise ValueError(f"qos must be one of {sorted(table)}, got {kind!r}")
    depth, rel, dur = table[kind]
    return Qos(QosHistory.KEEP_LAST, depth, rel, dur, inf, inf, QosLiveliness.AUTOMATIC,
               inf, False)


_TYPESTORE = None


def _typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def canonical_cdr(msgtype: str, data: bytes) -> bytes:
    """Re-encode CDR bytes of ``msgtype`` with zeroed alignment padding (deterministic)."""
    ts = _typestore()
    return bytes(ts.serialize_cdr(ts.deserialize_cdr(data, msgtype), msgtype))


class BagWriter:
    """Write a new rosbag2 directory ``path`` (must not exist); use as a context manager."""

    def __init__(self, path: str | Path, storage: str = "mcap",
                 compress: bool | None = None, canonical: bool = True) -> None:
        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {STORAGES}, got {storage!r}")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path}: exists already; a bag is only written to a new path")
        self.storage = storage
        self.compress = (storage == "mcap") if compress is None else bool(compress)
        if self.compress and storage != "mcap":
            raise ValueError("compression is only offered for MCAP (chunk compression)")
        self.canonical = bool(canonical)
        self._writer = None
        self._conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        """Open the bag."""
        from rosbags.rosbag2 import Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
        plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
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

    def add_topic(self, topic: str, msgtype: str, qos: str = "sensor") -> None:
        """Register ``topic`` of ROS type ``msgtype`` ('pkg/msg/Name') with an offered QoS."""
        if self._writer is None:
            raise BagError(f"{self.path}: add_topic on a bag that is not open")
        if topic in self._conns:
            raise ValueError(f"topic {topic!r} is already registered")
        ts = _typestore()
        if msgtype not in ts.types:
            raise ValueError(f"unknown message type {msgtype!r} (not in the Jazzy typestore)")
        msgdef, _ = ts.generate_msgdef(msgtype, ros_version=2)
        self._conns[topic] = self._writer.add_connection(
            topic, msgtype, msgdef=msgdef, rihs01=ts.hash_rihs01(msgtype),
            offered_qos_profiles=[_qos(qos)])
        self.counts[topic] = 0

    def write(self, topic: str, msg_or_bytes: Any, stamp_ns: int) -> None:
        """Write one message (an rclpy message or CDR bytes) with the bag time ``stamp_ns``."""
        conn = self._conns.get(topic)
        if conn is None:
            raise ValueError(f"topic {topic!r} was not added (add_topic first)")
        if isinstance(msg_or_bytes, (bytes, bytearray, memoryview)):
            data = bytes(msg_or_bytes)
        else:
            from rclpy.serialization import serialize_message
            data = serialize_message(msg_or_bytes)
        if self.canonical:
            data = canonical_cdr(conn.msgtype, data)
        self._writer.write(conn, int(stamp_ns), data)
        self.counts[topic] += 1


# --------------------------------------------------------------------------- reading

@dataclass(frozen=True)
class BagMessage:
    """One stored message: topic (after remapping), type, bag time [ns], CDR bytes, QoS."""

    topic: str
    msgtype: str
    stamp_ns: int
    rawdata: bytes
    qos: str


def _storage_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f"{path}: no such bag")
    meta = path / "metadata.yaml"
    files: list[Path] = []
    if meta.exists():
        try:
            from ruamel.yaml import YAML
            info = YAML(typ="safe").load(meta.read_text())["rosbag2_bagfile_information"]
            files = [path / f for f in info.get("relative_file_paths", [])]
        except Exception as exc:  # noqa: BLE001 - any parse failure falls back to a glob
            files = []
            _ = exc
    if not files or not all(f.exists() for f in files):
        files = sorted(list(path.glob("*.mcap")) + list(path.glob("*.db3")))
    if not files:
        raise BagError(f"{path}: no .mcap or .db3 storage file")
    return files


def _u16(b: bytes, o: int) -> tuple[int, int]:
    return struct.unpack_from("<H", b, o)[0], o + 2


def _u32(b: bytes, o: int) -> tuple[int, int]:
    return struct.unpack_from("<I", b, o)[0], o + 4


def _str(b: bytes, o: int) -> tuple[str, int]:
    n, o = _u32(b, o)
    if o + n > len(b):
        raise struct.error("string runs past its record")
    return b[o:o + n].decode(), o + n


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        try:
            from compression import zstd
        except ImportError:
            from backports import zstd
        return zstd.decompress(data)
    if compression == "lz4":
        from lz4.frame import decompress
        return decompress(data)
    raise BagError(f"unsupported MCAP chunk compression {compression!r}")


class _McapScan:
    """Linear MCAP record scanner that keeps schemas and channels as it goes."""

    def __init__(self, file: Path) -> None:
        self.file = file
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str, str]] = {}   # id -> topic, type, qos
        self.count = 0

    def _fail(self, offset: int, why: str) -> BagError:
        return BagError(f"{self.file}: {why} at byte offset {offset} "
                        f"(after {self.count} messages)")

    def _records(self, stream, base: int, end: int | None) -> Iterator[tuple[int, int, bytes]]:
        while True:
            off = base + stream.tell()
            if end is not None and stream.tell() >= end:
                return
            head = stream.read(9)
            if not head:
                if end is None:
                    raise self._fail(off, "file ends without an MCAP footer (truncated)")
                return
            if len(head) < 9:
                raise self._fail(off, "truncated record header")
            op, length = struct.unpack("<BQ", head)
            body = stream.read(length)
            if len(body) < length:
                raise self._fail(off, f"truncated record (opcode 0x{op:02x}, "
                                      f"{len(body)} of {length} bytes)")
            yield off, op, body

    def _handle(self, off: int, op: int, body: bytes) -> Iterator[tuple[int, int, bytes]]:
        try:
            if op == 0x03:                                   # Schema
                sid, o = _u16(body, 0)
                name, o = _str(body, o)
                self.schemas[sid] = name
            elif op == 0x04:                                 # Channel
                cid, o = _u16(body, 0)
                sid, o = _u16(body, o)
                topic, o = _str(body, o)
                _, o = _str(body, o)
                mlen, o = _u32(body, o)
                meta, end = {}, o + mlen
                while o < end:
                    k, o = _str(body, o)
                    v, o = _str(body, o)
                    meta[k] = v
                self.channels[cid] = (topic, self.schemas.get(sid, ""),
                                      meta.get("offered_qos_profiles", ""))
            elif op == 0x05:                                 # Message
                cid, log_time = struct.unpack_from("<H4xQ", body, 0)
                if cid not in self.channels:
                    raise BagError(f"{self.file}: message on unknown channel {cid} at byte "
                                   f"offset {off} (after {self.count} messages)")
                yield cid, log_time, body[22:]
            elif op == 0x06:                                 # Chunk
                _, _, usize, crc = struct.unpack_from("<QQQI", body, 0)
                comp, o = _str(body, 28)
                rlen = struct.unpack_from("<Q", body, o)[0]
                data = body[o + 8:o + 8 + rlen]
                if len(data) != rlen:
                    raise self._fail(off, "truncated chunk")
                try:
                    raw = _decompress(data, comp, usize)
                except BagError:
                    raise
                except Exception as exc:
                    raise self._fail(off, f"corrupted chunk ({exc})") from None
                if len(raw) != usize or (crc and zlib.crc32(raw) != crc):
                    raise self._fail(off, "chunk CRC or size mismatch (corrupted)")
                sub = io.BytesIO(raw)
                for _soff, sop, sbody in self._records(sub, off, len(raw)):
                    yield from self._handle(off, sop, sbody)
        except struct.error as exc:
            raise self._fail(off, f"malformed record 0x{op:02x} ({exc})") from None

    def messages(self) -> Iterator[tuple[str, str, int, bytes, str]]:
        """Yield (topic, type, log_time, data, qos) until the footer; raise BagError on damage."""
        with self.file.open("rb") as f:
            if f.read(8) != _MCAP_MAGIC:
                raise BagError(f"{self.file}: not an MCAP file (bad magic)")
            for off, op, body in self._records(f, 0, None):
                if op == 0x02:                               # Footer
                    return
                for cid, t, data in self._handle(off, op, body):
                    topic, mtype, qos = self.channels[cid]
                    self.count += 1
                    yield topic, mtype, t, data, qos


def _sqlite_messages(file: Path) -> Iterator[tuple[str, str, int, bytes, str]]:
    count = 0
    try:
        con = sqlite3.connect(f"file:{file}?mode=ro", uri=True)
    except sqlite3.Error as exc:
        raise BagError(f"{file}: cannot open sqlite3 storage ({exc})") from None
    try:
        try:
            cols = {r[1] for r in con.execute("PRAGMA table_info(topics)")}
            qcol = "offered_qos_profiles" if "offered_qos_profiles" in cols else "''"
            topics = {r[0]: (r[1], r[2], r[3] or "") for r in con.execute(
                f"SELECT id, name, type, {qcol} FROM topics")}
            cur = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
            for tid, ts, data in cur:
                if tid not in topics:
                    raise BagError(f"{file}: message index {count} refers to unknown topic "
                                   f"id {tid} (corrupted)")
                name, mtype, qos = topics[tid]
                yield name, mtype, int(ts), bytes(data), qos
                count += 1
        except sqlite3.DatabaseError as exc:
            raise BagError(f"{file}: corrupted sqlite3 storage at message index {count} "
                           f"({exc})") from None
    finally:
        con.close()


def iter_bag(path: str | Path, topics: Iterable[str] | None = None,
             remap: dict[str, str] | None = None) -> Iterator[BagMessage]:
    """Stream the messages of a bag directory (or one .mcap/.db3 file) in file order.

    ``remap`` renames topics (old -> new); ``topics`` keeps only these (remapped) names.
    Raises :class:`BagError` after yielding every message before a truncation/corruption.
    """
    path = Path(path)
    remap = dict(remap or {})
    wanted = None if topics is None else set(topics)
    for file in _storage_files(path):
        if file.suffix == ".mcap":
            source = _McapScan(file).messages()
        elif file.suffix == ".db3":
            source = _sqlite_messages(file)
        else:
            raise BagError(f"{file}: unknown storage (expected .mcap or .db3)")
        for topic, mtype, t, data, qos in source:
            name = remap.get(topic, topic)
            if wanted is None or name in wanted:
                yield BagMessage(name, mtype, t, data, qos)


_CLASSES: dict[str, type] = {}


def message_class(msgtype: str) -> type:
    """Import the rclpy message class of 'pkg/msg/Name' (or 'pkg/Name'), cached."""
    cls = _CLASSES.get(msgtype)
    if cls is None:
        parts = msgtype.split("/")
        if len(parts) == 2:                       # ROS 1 style 'pkg/Name'
            parts = [parts[0], "msg", parts[1]]
        if len(parts) != 3 or not all(parts):
            raise ValueError(f"message type must look like 'pkg/msg/Name', got {msgtype!r}")
        try:
            cls = getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"cannot import message type {msgtype!r}: {exc}") from None
        _CLASSES[msgtype] = cls
    return cls


def deserialize(msgtype: str, rawdata: bytes) -> Any:
    """Deserialize CDR bytes into an rclpy message of type ``msgtype``."""
    from rclpy.serialization import deserialize_message
    return deserialize_message(bytes(rawdata), message_class(msgtype))


def bag_info(path: str | Path) -> dict:
    """Topics (type, count, qos), message count, start/end [ns], duration [s], size [bytes].

    Counts every message by scanning; raises :class:`BagError` on a damaged bag.
    """
    path = Path(path)
    files = _storage_files(path)
    topics: dict[str, dict] = {}
    start, end, n = None, None, 0
    for m in iter_bag(path):
        t = topics.setdefault(m.topic, {"type": m.msgtype, "count": 0, "qos": m.qos})
        t["count"] += 1
        n += 1
        start = m.stamp_ns if start is None else min(start, m.stamp_ns)
        end = m.stamp_ns if end is None else max(end, m.stamp_ns)
    storage = "mcap" if files[0].suffix == ".mcap" else "sqlite3"
    return {"path": str(path), "storage": storage, "topics": topics, "message_count": n,
            "start_ns": start, "end_ns": end,
            "duration_s": 0.0 if start is None else (end - start) * 1e-9,
            "size_bytes": sum(f.stat().st_size for f in files)}
