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

from __future__ import annotations

import importlib
import io
import re
import sqlite3
import struct
import sys
import tempfile
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any

import yaml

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

#: Storage file suffixes and the storage they hold; ``<file>.zstd`` is FILE compression.
STORAGE_SUFFIXES = {".db3": "sqlite3", ".mcap": "mcap"}
#: The only serialization format this reader (and every ROS 2 middleware) writes.
CDR = "cdr"
#: Newest rosbag2 metadata version this reader knows (Jazzy writes 9).
NEWEST_METADATA_VERSION = 9
#: A zstd frame starts with these bytes; a CDR payload starts 00 0x (encapsulation).
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
#: rosbag2 records service calls on '<service>/_service_event' topics.
SERVICE_EVENT_SUFFIX = "/_service_event"
TF_TYPE = "tf2_msgs/msg/TFMessage"
_PART = re.compile(r"^(?P<stem>.+)_(?P<n>\d+)(?P<ext>\.(?:db3|mcap)(?:\.zstd)?)$")


class BagDamagedError(BagError):
    """A storage file is truncated or corrupted; raised after the messages before the damage."""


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


def _zstd():
    """Return the zstd module rosbags itself uses: ``compression.zstd`` (3.14+), else backports."""
    if sys.version_info >= (3, 14):
        from compression import zstd
    else:
        from backports import zstd
    return zstd


def ros_type_name(msgtype: str) -> str:
    """'pkg/Name' (dashing, ROS 1 style) -> 'pkg/msg/Name'; other names unchanged."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 and all(parts) else msgtype


def is_service_event(name: str, msgtype: str) -> bool:
    """Tell a rosbag2 service-event topic ('<service>/_service_event', 'pkg/srv/X_Event')."""
    return (len(name) > len(SERVICE_EVENT_SUFFIX) and name.endswith(SERVICE_EVENT_SUFFIX)
            and "/srv/" in msgtype and msgtype.endswith("_Event"))


# -- QoS: rosbag2 writes enums as ints (metadata v4-8, storage) or strings (v9)

_QOS_TIMES = ("deadline", "lifespan", "liveliness_lease_duration")
QOS_KEYS = ("history", "depth", "reliability", "durability", "deadline", "lifespan",
            "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions")


def _qos_enums() -> dict[str, type]:
    from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability
    return {"history": QosHistory, "reliability": QosReliability,
            "durability": QosDurability, "liveliness": QosLiveliness}


def normalize_qos(profile: dict, where: str = "QoS profile", strict: bool = False) -> dict:
    """Normalize one QoS profile: enums as lower-case names, depth int, times {sec, nsec}.

    Enum names are rclpy's in lower case ('reliable', 'keep_last', 'transient_local').
    Enums may be ints (rosbag2 metadata v4-8 and storage) or names in any case (v9,
    ``ros2 bag play`` override files).  ``strict`` (files written by people): an unknown
    key or value raises ValueError naming ``where``; otherwise (bags) unknown values
    become 'unknown' and unknown keys are dropped.  Missing keys stay missing.
    """
    if not isinstance(profile, dict):
        raise ValueError(f"{where}: a QoS profile must be a mapping, got {profile!r}")
    out: dict[str, Any] = {}
    enums = _qos_enums()
    for key, value in profile.items():
        if key in enums:
            cls = enums[key]
            try:
                member = cls(value) if isinstance(value, int) and not isinstance(value, bool) \
                    else cls.__members__[str(value).upper()]
                out[key] = member.name.lower()
            except (KeyError, ValueError):
                if strict:
                    names = ", ".join(m.lower() for m in cls.__members__)
                    raise ValueError(f"{where}: {key} {value!r} is not one of {names}") from None
                out[key] = "unknown"
        elif key == "depth":
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                if strict:
                    raise ValueError(f"{where}: depth must be an integer >= 0, got {value!r}")
                continue
            out[key] = value
        elif key in _QOS_TIMES:
            if isinstance(value, dict) and set(value) <= {"sec", "nsec"} and \
                    all(isinstance(v, int) and v >= 0 for v in value.values()):
                out[key] = {"sec": int(value.get("sec", 0)), "nsec": int(value.get("nsec", 0))}
            elif strict and isinstance(value, (int, float)) and not isinstance(value, bool) \
                    and value >= 0:
                sec = int(value)
                out[key] = {"sec": sec, "nsec": round((value - sec) * 1e9)}
            elif strict:
                raise ValueError(f"{where}: {key} must be {{sec: S, nsec: N}} or seconds, "
                                 f"got {value!r}")
        elif key == "avoid_ros_namespace_conventions":
            out[key] = bool(value)
        elif strict:
            raise ValueError(f"{where}: unknown QoS key {key!r} (known: {', '.join(QOS_KEYS)})")
    return out


def parse_offered_qos(value: Any, where: str = "offered_qos_profiles") -> list[dict]:
    """Parse ``offered_qos_profiles`` as a bag holds it (YAML string, list, '' or None).

    Returns a list of :func:`normalize_qos` profiles, one per recorded publisher.
    """
    if value in (None, ""):
        return []
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise BagError(f"{where}: offered_qos_profiles is not YAML ({exc})") from None
        if value in (None, ""):
            return []
    if isinstance(value, dict):
        value = [value]
    if not isinstance(value, list):
        raise BagError(f"{where}: offered_qos_profiles must be a list, got {value!r}")
    try:
        return [normalize_qos(p, where) for p in value]
    except ValueError as exc:
        raise BagError(str(exc)) from None


def _qos_time(t: dict | None) -> str:
    if not t or (t["sec"] == 0 and t["nsec"] == 0):
        return "default"
    if t["sec"] >= 2147483647:     # RMW_DURATION_INFINITE and the older DDS spellings
        return "infinite"
    return f"{t['sec'] + t['nsec'] * 1e-9:g} s"


def qos_summary(profile: dict) -> str:
    """One line for a normalized profile: 'reliable, volatile, keep_last 10, deadline ...'."""
    hist, depth = profile.get("history", "?"), profile.get("depth")
    if hist == "keep_last":
        hist = f"keep_last {depth}"
    elif hist != "keep_all":
        hist = f"history {hist}" + (f" (depth {depth})" if depth else "")
    return (f"{profile.get('reliability', '?')}, {profile.get('durability', '?')}, {hist}, "
            f"deadline {_qos_time(profile.get('deadline'))}, "
            f"lifespan {_qos_time(profile.get('lifespan'))}, "
            f"liveliness {profile.get('liveliness', '?')} "
            f"(lease {_qos_time(profile.get('liveliness_lease_duration'))})")


# -- where the storage files are

@dataclass
class _Layout:
    path: Path
    storage: str
    files: list[Path]
    metadata_file: Path | None = None
    version: int | None = None
    ros_distro: str | None = None
    compression_mode: str | None = None      # 'file' | 'message' | None
    compression_format: str | None = None
    meta_topics: dict[str, dict] = field(default_factory=dict)


def _storage_of(name: str) -> str | None:
    """'sqlite3' / 'mcap' for a storage file name (.db3, .mcap, .db3.zstd, .mcap.zstd)."""
    base = name[:-len(".zstd")] if name.endswith(".zstd") else name
    return STORAGE_SUFFIXES.get(PurePath(base).suffix)


def _split_parts(path: Path) -> list[Path]:
    """Storage files of a directory without metadata.yaml.

    One storage file is the bag.  Several are one split bag only if all are named
    ``<stem>_<N>.<ext>`` with the same stem and extension (what the recorder writes);
    they are read in the order of N.  Anything else (independent recordings side by
    side) is refused: which of them is "the bag" is not ours to guess.
    """
    files = sorted(p for p in path.iterdir() if p.is_file() and _storage_of(p.name))
    if not files:
        raise BagError(f"{path}: no metadata.yaml and no storage file "
                       f"(.mcap, .db3, or either with .zstd)")
    if len(files) == 1:
        return files
    parts = [_PART.match(p.name) for p in files]
    if all(parts) and len({(m["stem"], m["ext"]) for m in parts}) == 1:
        return sorted(files, key=lambda p: int(_PART.match(p.name)["n"]))
    raise BagError(f"{path}: no metadata.yaml, and its {len(files)} storage files "
                   f"({', '.join(p.name for p in files)}) are not the parts <name>_<N>.<ext> "
                   f"of one split bag; give one of the files as the bag")


def _layout(path: Path) -> _Layout:
    """Resolve a bag path: its storage files, metadata (if any) and compression."""
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    if path.is_file():
        storage = _storage_of(path.name)
        if storage is None:
            raise BagError(f"{path}: unknown storage file (expected .mcap or .db3, "
                           f"optionally .zstd-compressed)")
        return _Layout(path, storage, [path],
                       compression_mode="file" if path.name.endswith(".zstd") else None,
                       compression_format="zstd" if path.name.endswith(".zstd") else None)
    meta_file = path / "metadata.yaml"
    if not meta_file.is_file():
        files = _split_parts(path)
        zstd = any(f.name.endswith(".zstd") for f in files)
        return _Layout(path, _storage_of(files[0].name), files,
                       compression_mode="file" if zstd else None,
                       compression_format="zstd" if zstd else None)
    try:
        doc = yaml.safe_load(meta_file.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise BagError(f"{meta_file}: cannot read rosbag2 metadata ({exc})") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{meta_file}: not rosbag2 metadata (no rosbag2_bagfile_information)")
    try:
        version = int(info.get("version"))
    except (TypeError, ValueError):
        raise BagError(f"{meta_file}: no valid metadata version") from None
    if version > NEWEST_METADATA_VERSION:
        raise BagError(f"{meta_file}: metadata version {version} is newer than "
                       f"{NEWEST_METADATA_VERSION}, the newest this reader knows")
    storage = str(info.get("storage_identifier") or "")
    if storage not in STORAGES:
        raise BagError(f"{meta_file}: storage {storage!r} is not supported "
                       f"(only {', '.join(STORAGES)})")
    raw_mode = str(info.get("compression_mode") or "")
    mode = None if raw_mode.lower() in ("", "none") else raw_mode.lower()
    fmt = str(info.get("compression_format") or "").lower() or None
    if mode not in (None, "file", "message"):
        raise BagError(f"{meta_file}: compression_mode {raw_mode!r} is not supported "
                       f"(FILE or MESSAGE)")
    if mode and fmt != "zstd":
        raise BagError(f"{meta_file}: compression_format {fmt!r} is not supported (only zstd)")
    files, missing = [], []
    for rel in info.get("relative_file_paths") or []:
        direct, by_name = path / str(rel), path / PurePath(str(rel)).name
        # older recorders wrote a stale '<bag name>/' prefix: resolve by file name
        file = direct if direct.is_file() else by_name
        (files if file.is_file() else missing).append(file if file.is_file() else str(rel))
    if missing:
        raise BagError(f"{path}: metadata.yaml lists storage files that are not there: "
                       f"{', '.join(missing)}")
    topics: dict[str, dict] = {}
    for i, entry in enumerate(info.get("topics_with_message_count") or []):
        tm = (entry or {}).get("topic_metadata") or {}
        if not tm.get("name"):
            raise BagError(f"{meta_file}: topic entry {i} has no name")
        topics[str(tm["name"])] = {
            "type": str(tm.get("type") or ""),
            "serialization_format": str(tm.get("serialization_format") or "") or None,
            "offered_qos_profiles": parse_offered_qos(tm.get("offered_qos_profiles"),
                                                      f"{meta_file}, topic {tm['name']!r}"),
            "count": int(entry.get("message_count") or 0)}
    return _Layout(path, storage, files, meta_file, version,
                   str(info.get("ros_distro") or "") or None, mode, fmt if mode else None,
                   topics)


def _check_serialization(pairs: Iterable[tuple[str, str | None]], where: str) -> None:
    """Refuse any (topic, serialization format) but CDR, naming both and ``where``."""
    bad = [(t, f) for t, f in pairs if f is not None and f != CDR]
    if bad:
        which = "; ".join(f"topic {t!r} has serialization format {f!r}" for t, f in bad)
        raise BagError(f"{where}: {which}; only {CDR!r} can be read")


# -- the storage files (own MCAP scanner and sqlite3 queries: damage-tolerant)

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
        return _zstd().decompress(data)
    if compression == "lz4":
        from lz4.frame import decompress
        return decompress(data)
    raise BagError(f"unsupported MCAP chunk compression {compression!r}")


class _McapScan:
    """Linear MCAP record scanner that keeps schemas and channels as it goes.

    ``on_channel(TopicDeclaration)`` is called once per channel, before its messages.
    """

    def __init__(self, file: Path, label: str | None = None,
                 on_channel: Callable[[TopicDeclaration], None] | None = None) -> None:
        self.file = file
        self.label = label or str(file)
        self.on_channel = on_channel
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str, str]] = {}   # id -> topic, type, qos
        self.count = 0

    def _fail(self, offset: int, why: str) -> BagError:
        return BagDamagedError(f"{self.label}: {why} at byte offset {offset} "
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
                encoding, o = _str(body, o)
                mlen, o = _u32(body, o)
                meta, end = {}, o + mlen
                while o < end:
                    k, o = _str(body, o)
                    v, o = _str(body, o)
                    meta[k] = v
                if cid not in self.channels:                 # the summary repeats them
                    decl = TopicDeclaration(topic, self.schemas.get(sid, ""), encoding,
                                            meta.get("offered_qos_profiles", ""))
                    self.channels[cid] = (topic, decl.msgtype, decl.qos)
                    if self.on_channel is not None:
                        self.on_channel(decl)
            elif op == 0x05:                                 # Message
                cid, log_time = struct.unpack_from("<H4xQ", body, 0)
                if cid not in self.channels:
                    raise BagDamagedError(f"{self.label}: message on unknown channel {cid} at "
                                          f"byte offset {off} (after {self.count} messages)")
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
                raise BagDamagedError(f"{self.label}: not an MCAP file (bad magic) at byte "
                                      f"offset 0")
            for off, op, body in self._records(f, 0, None):
                if op == 0x02:                               # Footer
                    return
                for cid, t, data in self._handle(off, op, body):
                    topic, mtype, qos = self.channels[cid]
                    self.count += 1
                    yield topic, mtype, t, data, qos


def _sqlite_connect(file: Path, label: str) -> sqlite3.Connection:
    """Open read-only; a WAL bag whose -shm cannot be written is opened immutable."""
    last: Exception | None = None
    for query in ("mode=ro", "immutable=1"):
        con = None
        try:
            con = sqlite3.connect(f"{file.resolve().as_uri()}?{query}", uri=True)
            con.execute("SELECT count(*) FROM sqlite_master").fetchone()
            return con
        except sqlite3.OperationalError as exc:
            last = exc
        except sqlite3.DatabaseError as exc:
            raise BagDamagedError(f"{label}: corrupted sqlite3 storage at message index 0 "
                                  f"({exc})") from None
        if con is not None:
            con.close()
    raise BagError(f"{label}: cannot open sqlite3 storage ({last})")


def _sqlite_messages(file: Path, label: str | None = None,
                     on_topic: Callable[[TopicDeclaration], None] | None = None
                     ) -> Iterator[tuple[str, str, int, bytes, str]]:
    """Yield (topic, type, stamp, data, qos) in message id order; every schema generation."""
    label = label or str(file)
    count = 0
    con = _sqlite_connect(file, label)
    try:
        try:
            tables = {r[0] for r in con.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
            if not {"topics", "messages"} <= tables:
                raise BagError(f"{label}: not a rosbag2 sqlite3 storage "
                               f"(no topics and messages tables)")
            cols = {r[1] for r in con.execute("PRAGMA table_info(topics)")}
            fcol = "serialization_format" if "serialization_format" in cols else "NULL"
            qcol = "offered_qos_profiles" if "offered_qos_profiles" in cols else "''"
            topics = {r[0]: (r[1], r[2], r[3], r[4] or "") for r in con.execute(
                f"SELECT id, name, type, {fcol}, {qcol} FROM topics ORDER BY id")}
            if on_topic is not None:
                for name, mtype, fmt, qos in topics.values():
                    on_topic(TopicDeclaration(name, mtype, fmt or CDR, qos))
            cur = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
            for tid, ts, data in cur:
                if tid not in topics:
                    raise BagDamagedError(f"{label}: message index {count} refers to unknown "
                                          f"topic id {tid} (corrupted)")
                name, mtype, _, qos = topics[tid]
                yield name, mtype, int(ts), bytes(data), qos
                count += 1
        except sqlite3.DatabaseError as exc:
            raise BagDamagedError(f"{label}: corrupted sqlite3 storage at message index "
                                  f"{count} ({exc})") from None
    finally:
        con.close()


def _decompress_file(src: Path, dst: Path) -> str | None:
    """Stream-decompress the zstd file ``src`` (FILE compression) into ``dst``.

    Returns None, or what broke the stream (``dst`` then holds what came before it).
    """
    zstd = _zstd()
    try:
        with src.open("rb") as raw, zstd.open(raw, "rb") as inp, dst.open("wb") as out:
            while chunk := inp.read(1 << 20):
                out.write(chunk)
    except (zstd.ZstdError, EOFError, OSError) as exc:
        return f"{type(exc).__name__}: {exc}"
    return None


def _plain_records(file: Path, label: str, on_topic) -> Iterator[tuple]:
    storage = STORAGE_SUFFIXES.get(file.suffix)
    if storage == "mcap":
        return _McapScan(file, label, on_topic).messages()
    if storage == "sqlite3":
        return _sqlite_messages(file, label, on_topic)
    raise BagError(f"{label}: unknown storage (expected .mcap or .db3, optionally .zstd)")


def _file_records(file: Path, on_topic) -> Iterator[tuple[str, int, tuple]]:
    """(label, index in the file, (topic, type, stamp, data, qos)) of one storage file.

    A ``.zstd`` file is decompressed into a temporary directory first (disk use: its
    uncompressed size, freed after the file); a damaged zstd stream still gives the
    messages of the part before the damage, then BagDamagedError.
    """
    if not file.name.endswith(".zstd"):
        inner = _plain_records(file, str(file), on_topic)
        try:
            for i, rec in enumerate(inner):
                yield str(file), i, rec
        finally:
            inner.close()
        return
    with tempfile.TemporaryDirectory(prefix="terrain_som_bag_") as tmp:
        real = Path(tmp) / file.name[:-len(".zstd")]
        broken = _decompress_file(file, real)
        label = f"{file} (decompressed)"
        n = 0
        inner = _plain_records(real, label, on_topic)
        try:
            for rec in inner:
                yield label, n, rec
                n += 1
        except BagError as exc:           # what the partial file gives is the stream's fault
            if broken is None:
                raise
            raise BagDamagedError(f"{file}: damaged zstd stream ({broken}); {n} messages "
                                  f"read before the damage ({exc})") from None
        finally:
            inner.close()
        if broken is not None:
            raise BagDamagedError(f"{file}: damaged zstd stream ({broken}); {n} messages "
                                  f"read before the damage")


def _decompress_message(data: bytes, label: str, index: int, topic: str) -> bytes:
    try:
        return _zstd().decompress(data)
    except Exception as exc:  # noqa: BLE001 - zstd raises several kinds
        raise BagDamagedError(f"{label}: message index {index} on {topic!r} is not a valid "
                              f"zstd frame although the bag is MESSAGE-compressed "
                              f"({exc})") from None


def iter_bag(path: str | Path, topics: Iterable[str] | None = None,
             remap: dict[str, str] | None = None,
             on_topic: Callable[[TopicDeclaration], None] | None = None
             ) -> Iterator[BagMessage]:
    """Stream the messages of a bag in file order, payloads as plain CDR.

    ``path``: a bag directory (metadata.yaml and its storage files, or the storage files
    of one split bag), or one .mcap / .db3 file (also ``.zstd``-compressed).  Metadata
    versions 1-9, sqlite3 of every schema generation, MCAP of any writer; FILE and MESSAGE
    zstd compression are undone (without metadata.yaml a payload that is a zstd frame is
    decompressed).  ``remap`` renames topics (old -> new); ``topics`` keeps only these
    (remapped) names; ``on_topic`` is called with each topic a storage file declares
    (bag names), before any message of it.

    Raises :class:`BagError` before the first message for a bag it cannot read (a topic
    not in CDR, named with its format: metadata.yaml takes precedence over the storage;
    missing storage files; unknown storage or compression), and
    :class:`BagDamagedError` after yielding every message before a truncation or
    corruption, naming the file and the byte offset (MCAP) or message index (sqlite3).
    """
    layout = _layout(Path(path))
    if layout.metadata_file is not None:
        _check_serialization(((n, t["serialization_format"]) for n, t in
                              layout.meta_topics.items()), str(layout.metadata_file))
    remap = dict(remap or {})
    wanted = None if topics is None else set(topics)
    sniff = layout.metadata_file is None
    message_mode = layout.compression_mode == "message"
    for file in layout.files:
        def declare(decl: TopicDeclaration, file: Path = file) -> None:
            meta = layout.meta_topics.get(decl.name)
            if meta is None or meta["serialization_format"] is None:
                _check_serialization([(decl.name, decl.serialization_format)], str(file))
            if on_topic is not None:
                on_topic(decl)
        for label, index, (topic, mtype, t, data, qos) in _file_records(file, declare):
            name = remap.get(topic, topic)
            if wanted is not None and name not in wanted:
                continue
            if message_mode or (sniff and data[:4] == ZSTD_MAGIC):
                data = _decompress_message(data, label, index, topic)
            yield BagMessage(name, mtype, t, data, qos)


# -- tf2_msgs/TFMessage without tf2_msgs: rosbags' type store knows it

@dataclass(frozen=True)
class TransformRecord:
    """One transform of a /tf or /tf_static message, ROS-free.

    ``child`` frame in ``parent`` frame at ``stamp_ns`` [ns]: ``translation`` (x, y, z)
    [m] and ``rotation`` quaternion (x, y, z, w); ``static`` for /tf_static.
    """

    parent: str
    child: str
    stamp_ns: int
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    static: bool


def decode_tf_message(rawdata: bytes, static: bool = False) -> list[TransformRecord]:
    """CDR bytes of a tf2_msgs/msg/TFMessage -> its transforms (needs no tf2_msgs).

    Raises ValueError if the bytes are not a TFMessage.
    """
    try:
        msg = _typestore().deserialize_cdr(bytes(rawdata), TF_TYPE)
    except Exception as exc:  # noqa: BLE001 - the deserializer raises several kinds
        raise ValueError(f"not a {TF_TYPE} CDR payload ({type(exc).__name__}: {exc})") \
            from None
    out = []
    for tf in msg.transforms:
        st, tr, rot = tf.header.stamp, tf.transform.translation, tf.transform.rotation
        out.append(TransformRecord(
            tf.header.frame_id, tf.child_frame_id, int(st.sec) * 10**9 + int(st.nanosec),
            (float(tr.x), float(tr.y), float(tr.z)),
            (float(rot.x), float(rot.y), float(rot.z), float(rot.w)), bool(static)))
    return out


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


# -- summary (``terrain_som bag info``)

def bag_info(path: str | Path, tolerant: bool = False) -> dict:
    """Summarise a bag, counted from its storage files (not taken from metadata.yaml).

    Returns a dict: ``path``, ``storage``, ``version`` (metadata.yaml's, None without),
    ``ros_distro``, ``compression_mode`` ('file' / 'message' / None),
    ``compression_format``, ``files`` (names), ``size_bytes`` (storage files),
    ``message_count``, ``start_ns`` / ``end_ns`` (first / last message [ns], None if
    empty), ``duration_s`` [s], ``topics`` {name: {type, storage_type, count,
    serialization_format, qos (storage QoS text), offered_qos_profiles (normalized
    list), metadata_count}} in metadata order then storage order (topics without
    messages included), ``notes`` (where metadata and storage disagree, why the bag
    cannot be replayed) and ``damage`` (None, or the error a damaged file gave).

    Every message is scanned (payloads are not decompressed).  A damaged file raises
    :class:`BagDamagedError` unless ``tolerant`` (then counts cover what is readable
    and ``damage`` says where it broke); a bag that cannot be opened raises BagError.
    """
    layout = _layout(Path(path))
    declared: dict[str, TopicDeclaration] = {}
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    start = end = None
    damage = None

    def declare(decl: TopicDeclaration) -> None:
        declared.setdefault(decl.name, decl)

    try:
        for file in layout.files:
            for _, _, (topic, mtype, t, _, _) in _file_records(file, declare):
                counts[topic] = counts.get(topic, 0) + 1
                types.setdefault(topic, mtype)
                start = t if start is None else min(start, t)
                end = t if end is None else max(end, t)
    except BagDamagedError as exc:
        if not tolerant:
            raise
        damage = str(exc)
    notes: list[str] = []
    topics: dict[str, dict] = {}
    for name in [*layout.meta_topics, *(n for n in declared if n not in layout.meta_topics)]:
        meta = layout.meta_topics.get(name)
        decl = declared.get(name)
        stype = decl.msgtype if decl else types.get(name)
        where = f"topic {name!r}"
        qos = parse_offered_qos(decl.qos, where) if decl else []
        entry = {
            "type": meta["type"] if meta else stype,
            "storage_type": stype,
            "count": counts.get(name, 0),
            "serialization_format": (meta and meta["serialization_format"]) or
                                    (decl.serialization_format if decl else None),
            "qos": decl.qos if decl else "",
            "offered_qos_profiles": (meta and meta["offered_qos_profiles"]) or qos,
            "metadata_count": meta["count"] if meta else None,
        }
        if meta and damage is None and meta["count"] != entry["count"]:
            notes.append(f"{name}: metadata.yaml counts {meta['count']} messages, the "
                         f"storage files hold {entry['count']}")
        if meta and stype and ros_type_name(stype) != ros_type_name(meta["type"]):
            notes.append(f"{name}: metadata.yaml says type {meta['type']}, the storage file "
                         f"says {stype} (read as {stype})")
        topics[name] = entry
    try:
        _check_serialization(((n, t["serialization_format"]) for n, t in topics.items()),
                             str(layout.path))
    except BagError as exc:
        notes.append(f"cannot be replayed: {exc}")
    return {"path": str(layout.path), "storage": layout.storage, "version": layout.version,
            "ros_distro": layout.ros_distro, "compression_mode": layout.compression_mode,
            "compression_format": layout.compression_format,
            "files": [str(f.relative_to(layout.path)) if f != layout.path else f.name
                      for f in layout.files],
            "size_bytes": sum(f.stat().st_size for f in layout.files),
            "topics": topics, "message_count": sum(counts.values()),
            "start_ns": start, "end_ns": end,
            "duration_s": 0.0 if start is None else (end - start) * 1e-9,
            "notes": notes, "damage": damage}
