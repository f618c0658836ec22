"""Reading bags: :func:`iter_bag`, :func:`bag_info`, message classes and TF records."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from terrain_som.ros.bag.common import (
    TF_TYPE,
    ZSTD_MAGIC,
    BagDamagedError,
    BagError,
    BagMessage,
    TopicDeclaration,
    ros_type_name,
    typestore,
)
from terrain_som.ros.bag.layout import check_serialization, find_layout
from terrain_som.ros.bag.qos import parse_offered_qos
from terrain_som.ros.bag.storage import decompress_message, file_records


def iter_bag(
    path: str | Path,
    topics: Iterable[str] | None = None,
    remap: dict[str, str] | None = None,
    on_topic: Callable[[TopicDeclaration], None] | None = None,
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
    layout = find_layout(Path(path))
    if layout.metadata_file is not None:
        check_serialization(
            ((n, t['serialization_format']) for n, t in layout.meta_topics.items()),
            str(layout.metadata_file),
        )
    remap = dict(remap or {})
    wanted = None if topics is None else set(topics)
    sniff = layout.metadata_file is None
    message_mode = layout.compression_mode == 'message'
    for file in layout.files:

        def declare(decl: TopicDeclaration, file: Path = file) -> None:
            meta = layout.meta_topics.get(decl.name)
            if meta is None or meta['serialization_format'] is None:
                check_serialization([(decl.name, decl.serialization_format)], str(file))
            if on_topic is not None:
                on_topic(decl)

        for label, index, (topic, mtype, t, data, qos) in file_records(file, declare):
            name = remap.get(topic, topic)
            if wanted is not None and name not in wanted:
                continue
            if message_mode or (sniff and data[:4] == ZSTD_MAGIC):
                data = decompress_message(data, label, index, topic)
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
        msg = typestore().deserialize_cdr(bytes(rawdata), TF_TYPE)
    except Exception as exc:  # noqa: BLE001 - the deserializer raises several kinds
        raise ValueError(f'not a {TF_TYPE} CDR payload ({type(exc).__name__}: {exc})') from None
    out = []
    for tf in msg.transforms:
        st, tr, rot = tf.header.stamp, tf.transform.translation, tf.transform.rotation
        out.append(
            TransformRecord(
                tf.header.frame_id,
                tf.child_frame_id,
                int(st.sec) * 10**9 + int(st.nanosec),
                (float(tr.x), float(tr.y), float(tr.z)),
                (float(rot.x), float(rot.y), float(rot.z), float(rot.w)),
                bool(static),
            )
        )
    return out


_CLASSES: dict[str, type] = {}


def message_class(msgtype: str) -> type:
    """Import the rclpy message class of 'pkg/msg/Name' (or 'pkg/Name'), cached."""
    cls = _CLASSES.get(msgtype)
    if cls is None:
        parts = msgtype.split('/')
        if len(parts) == 2:  # ROS 1 style 'pkg/Name'
            parts = [parts[0], 'msg', parts[1]]
        if len(parts) != 3 or not all(parts):
            raise ValueError(f"message type must look like 'pkg/msg/Name', got {msgtype!r}")
        try:
            cls = getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])
        except (ImportError, AttributeError) as exc:
            raise ValueError(f'cannot import message type {msgtype!r}: {exc}') from None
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
    layout = find_layout(Path(path))
    declared: dict[str, TopicDeclaration] = {}
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    start = end = None
    damage = None

    def declare(decl: TopicDeclaration) -> None:
        declared.setdefault(decl.name, decl)

    try:
        for file in layout.files:
            for _, _, (topic, mtype, t, _, _) in file_records(file, declare):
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
        where = f'topic {name!r}'
        qos = parse_offered_qos(decl.qos, where) if decl else []
        entry = {
            'type': meta['type'] if meta else stype,
            'storage_type': stype,
            'count': counts.get(name, 0),
            'serialization_format': (meta and meta['serialization_format'])
            or (decl.serialization_format if decl else None),
            'qos': decl.qos if decl else '',
            'offered_qos_profiles': (meta and meta['offered_qos_profiles']) or qos,
            'metadata_count': meta['count'] if meta else None,
        }
        if meta and damage is None and meta['count'] != entry['count']:
            notes.append(
                f'{name}: metadata.yaml counts {meta["count"]} messages, the '
                f'storage files hold {entry["count"]}'
            )
        if meta and stype and ros_type_name(stype) != ros_type_name(meta['type']):
            notes.append(
                f'{name}: metadata.yaml says type {meta["type"]}, the storage file '
                f'says {stype} (read as {stype})'
            )
        topics[name] = entry
    try:
        check_serialization(
            ((n, t['serialization_format']) for n, t in topics.items()), str(layout.path)
        )
    except BagError as exc:
        notes.append(f'cannot be replayed: {exc}')
    return {
        'path': str(layout.path),
        'storage': layout.storage,
        'version': layout.version,
        'ros_distro': layout.ros_distro,
        'compression_mode': layout.compression_mode,
        'compression_format': layout.compression_format,
        'files': [
            str(f.relative_to(layout.path)) if f != layout.path else f.name for f in layout.files
        ],
        'size_bytes': sum(f.stat().st_size for f in layout.files),
        'topics': topics,
        'message_count': sum(counts.values()),
        'start_ns': start,
        'end_ns': end,
        'duration_s': 0.0 if start is None else (end - start) * 1e-9,
        'notes': notes,
        'damage': damage,
    }
