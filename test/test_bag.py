"""Tests of the rosbag2 writer/reader layer (terrain_som.ros.bag)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('rclpy')

from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import Imu, PointCloud2  # noqa: E402

from terrain_som.ros.bag import (  # noqa: E402
    BagDamagedError,
    BagError,
    BagWriter,
    bag_info,
    canonical_cdr,
    deserialize,
    iter_bag,
    message_class,
)
from terrain_som.ros.bag.qos import writer_qos as _qos  # noqa: E402


def _imu(i: int) -> Imu:
    m = Imu()
    m.header.stamp.sec = 100 + i // 10
    m.header.stamp.nanosec = (i % 10) * 100_000_000
    m.header.frame_id = 'imu_link'
    m.orientation.w = 1.0
    m.angular_velocity.x = 0.001 * i
    return m


def _cloud(i: int, n: int) -> PointCloud2:
    m = PointCloud2()
    m.header.frame_id = 'cam'
    m.height, m.width, m.point_step = 1, n, 16
    m.row_step = 16 * n
    m.data = np.random.default_rng(i).integers(0, 255, 16 * n, dtype=np.uint8).tobytes()
    return m


def _write(
    path: Path, storage: str, n_imu: int = 50, n_cloud: int = 0, cloud_points: int = 1000
) -> list[tuple[str, int, bytes]]:
    written = []
    with BagWriter(path, storage) as bag:
        bag.add_topic('/imu/data', 'sensor_msgs/msg/Imu', qos='sensor')
        bag.add_topic('/model', 'std_msgs/msg/Float32MultiArray', qos='latched')
        if n_cloud:
            bag.add_topic('/camera/points', 'sensor_msgs/msg/PointCloud2', qos='sensor')
        for i in range(max(n_imu, n_cloud)):
            ns = 10**9 * 100 + i * 10**8
            if i < n_imu:
                msg = _imu(i)
                bag.write('/imu/data', msg, ns)
                written.append(
                    ('/imu/data', ns, canonical_cdr('sensor_msgs/msg/Imu', serialize_message(msg)))
                )
            if i < n_cloud:
                raw = serialize_message(_cloud(i, cloud_points))
                bag.write('/camera/points', raw, ns + 1)
                written.append(
                    ('/camera/points', ns + 1, canonical_cdr('sensor_msgs/msg/PointCloud2', raw))
                )
    return written


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_roundtrip(tmp_path, storage):
    bag = tmp_path / 'b'
    written = _write(bag, storage, n_imu=40, n_cloud=5)
    got = list(iter_bag(bag))
    assert [(m.topic, m.stamp_ns, m.rawdata) for m in got] == written
    imu = [deserialize(m.msgtype, m.rawdata) for m in got if m.topic == '/imu/data']
    assert [x.angular_velocity.x for x in imu] == pytest.approx([0.001 * i for i in range(40)])
    assert imu[7].header.frame_id == 'imu_link'
    info = bag_info(bag)
    assert info['storage'] == storage
    assert info['topics']['/imu/data']['count'] == 40
    assert info['topics']['/camera/points']['type'] == 'sensor_msgs/msg/PointCloud2'
    assert info['topics']['/model']['count'] == 0  # registered, no messages
    assert info['message_count'] == 45 and info['version'] == 9
    assert info['duration_s'] == pytest.approx(3.9 + 1e-9)
    meta = (bag / 'metadata.yaml').read_text()
    assert 'version: 9' in meta
    assert f'storage_identifier: {storage}' in meta


def test_qos_profiles_recorded(tmp_path):
    bag = tmp_path / 'b'
    _write(bag, 'mcap', n_imu=3)
    from rosbags.rosbag2 import Reader

    with Reader(bag) as r:
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in r.connections}
    assert qos['/imu/data'].reliability.name == 'BEST_EFFORT'
    assert qos['/imu/data'].durability.name == 'VOLATILE'
    assert qos['/model'].reliability.name == 'RELIABLE'
    assert qos['/model'].durability.name == 'TRANSIENT_LOCAL' and qos['/model'].depth == 1
    msgs = list(iter_bag(bag))
    assert 'best_effort' in msgs[0].qos


def test_remap_and_topic_filter(tmp_path):
    bag = tmp_path / 'b'
    _write(bag, 'mcap', n_imu=10, n_cloud=3)
    got = list(iter_bag(bag, topics=['/robot/imu'], remap={'/imu/data': '/robot/imu'}))
    assert len(got) == 10 and {m.topic for m in got} == {'/robot/imu'}
    assert list(iter_bag(bag, topics=['/imu/data'], remap={'/imu/data': '/x'})) == []


def test_writer_rejects_bad_use(tmp_path):
    bag = tmp_path / 'b'
    with pytest.raises(ValueError, match='storage'):
        BagWriter(bag, 'rosbag1')
    with BagWriter(bag) as w:
        with pytest.raises(ValueError, match='not added'):
            w.write('/nope', b'\x00\x01\x00\x00', 1)
        with pytest.raises(ValueError, match='unknown message type'):
            w.add_topic('/x', 'no_pkg/msg/Nothing')
        w.add_topic('/x', 'sensor_msgs/msg/Imu')
        with pytest.raises(ValueError, match='already registered'):
            w.add_topic('/x', 'sensor_msgs/msg/Imu')
    with pytest.raises(BagError, match='exists'):
        BagWriter(bag)


def test_missing_bag_and_bad_type(tmp_path):
    with pytest.raises(BagError, match='no such bag'):
        list(iter_bag(tmp_path / 'none'))
    with pytest.raises(ValueError, match='pkg/msg/Name'):
        message_class('Imu')
    with pytest.raises(ValueError, match='cannot import'):
        message_class('sensor_msgs/msg/NoSuchThing')


def test_truncated_mcap_yields_prefix_then_raises(tmp_path):
    bag = tmp_path / 'b'
    # ~16 kB clouds: several 1 MiB chunks.
    written = _write(bag, 'mcap', n_imu=0, n_cloud=300, cloud_points=1000)
    (mcap,) = bag.glob('*.mcap')
    size = mcap.stat().st_size
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(size * 0.6)])
    got = []
    with pytest.raises(BagError) as err:
        for m in iter_bag(bag):
            got.append(m)
    assert mcap.name in str(err.value) and 'offset' in str(err.value)
    assert 0 < len(got) < len(written)
    assert [(m.topic, m.stamp_ns, m.rawdata) for m in got] == written[: len(got)]
    # Everything in complete chunks before the cut is recovered (1 MiB chunks).
    assert len(got) * 16_000 > 0.6 * size - 2 * 2**20


def test_corrupted_mcap_chunk_raises(tmp_path):
    bag = tmp_path / 'b'
    written = _write(bag, 'mcap', n_imu=0, n_cloud=300, cloud_points=1000)
    (mcap,) = bag.glob('*.mcap')
    data = bytearray(mcap.read_bytes())
    # Find the second Chunk record (opcode 0x06) and trash the start of its zstd data.
    off, chunks = 8, []
    while off + 9 <= len(data):
        op, length = struct.unpack_from('<BQ', data, off)
        if op == 0x06:
            chunks.append(off)
        off += 9 + length
    assert len(chunks) >= 3
    comp_len = struct.unpack_from('<I', data, chunks[1] + 9 + 28)[0]
    start = chunks[1] + 9 + 28 + 4 + comp_len + 8
    data[start : start + 16] = bytes(16)
    mcap.write_bytes(bytes(data))
    got = []
    with pytest.raises(BagError, match=mcap.name):
        for m in iter_bag(bag):
            got.append(m)
    assert 0 < len(got) < len(written)
    assert [m.rawdata for m in got] == [w[2] for w in written[: len(got)]]


def test_corrupted_sqlite_yields_prefix_then_raises(tmp_path):
    bag = tmp_path / 'b'
    written = _write(bag, 'sqlite3', n_imu=0, n_cloud=300, cloud_points=1000)
    (db,) = bag.glob('*.db3')
    data = bytearray(db.read_bytes())
    page = 4096
    n_pages = len(data) // page
    # Trash a run of pages in the second half (B-tree pages and overflow chains).
    start = (n_pages // 2) * page
    data[start : start + 8 * page] = b'\xa5' * (8 * page)
    db.write_bytes(bytes(data))
    got = []
    with pytest.raises(BagError) as err:
        for m in iter_bag(bag):
            got.append(m)
    assert db.name in str(err.value) and 'message index' in str(err.value)
    assert 0 < len(got) < len(written)
    assert [m.stamp_ns for m in got] == [w[1] for w in written[: len(got)]]


def test_canonical_cdr_is_deterministic():
    a = serialize_message(_cloud(1, 10))
    assert canonical_cdr('sensor_msgs/msg/PointCloud2', a) == canonical_cdr(
        'sensor_msgs/msg/PointCloud2', serialize_message(_cloud(1, 10))
    )
    back = deserialize(
        'sensor_msgs/msg/PointCloud2', canonical_cdr('sensor_msgs/msg/PointCloud2', a)
    )
    assert bytes(back.data) == bytes(_cloud(1, 10).data)


# ------------------------------------------------ rosbags-written bags: v9, compression


def _rosbags_bag(
    path: Path, storage: str, mode: str, n: int = 5, fmt: str = 'cdr', topic: str = '/chatter'
) -> list[tuple[int, bytes]]:
    """A v9 bag of std_msgs/String written by rosbags' Writer (compression none|file|message)."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    String = ts.types['std_msgs/msg/String']
    w = Writer(path, version=9, storage_plugin=StoragePlugin[storage.upper()])
    w.set_compression(CompressionMode[mode.upper()], CompressionFormat.ZSTD)
    written = []
    with w:
        conn = w.add_connection(
            topic,
            'std_msgs/msg/String',
            typestore=ts,
            serialization_format=fmt,
            offered_qos_profiles=[_qos('latched')],
        )
        for i in range(n):
            raw = bytes(
                ts.serialize_cdr(
                    String(data=f'hello {i} ' + 'x' * (i % 50)), 'std_msgs/msg/String'
                )
            )
            w.write(conn, 1000 + 7 * i, raw)
            written.append((1000 + 7 * i, raw))
    return written


@pytest.mark.parametrize('mode', ['none', 'file', 'message'])
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_v9_bags_in_every_compression(tmp_path, storage, mode):
    """Metadata v9 (QoS as strings) with zstd FILE / MESSAGE compression: plain CDR back."""
    bag = tmp_path / 'b'
    written = _rosbags_bag(bag, storage, mode, n=200)
    (file,) = [p for p in bag.iterdir() if p.name != 'metadata.yaml']
    assert file.name.endswith('.zstd') == (mode == 'file')
    got = [(m.stamp_ns, m.rawdata) for m in iter_bag(bag)]
    assert got == written
    info = bag_info(bag)
    assert info['version'] == 9 and info['storage'] == storage
    assert info['compression_mode'] == (None if mode == 'none' else mode)
    assert info['message_count'] == 200
    assert info['start_ns'] == 1000 and info['end_ns'] == 1000 + 7 * 199
    (qos,) = info['topics']['/chatter']['offered_qos_profiles']
    assert (qos['reliability'], qos['durability'], qos['history'], qos['depth']) == (
        'reliable',
        'transient_local',
        'keep_last',
        1,
    )
    # the storage file alone, without metadata.yaml (a MESSAGE-compressed payload is
    # recognised by the zstd frame magic)
    assert [(m.stamp_ns, m.rawdata) for m in iter_bag(file)] == written


def test_truncated_file_compressed_mcap_yields_prefix_then_raises(tmp_path):
    """A cut .mcap.zstd: the messages of the complete chunks before the cut, then the error."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

    bag = tmp_path / 'b'
    w = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    w.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
    rng = np.random.default_rng(0)
    written = []
    from rosbags.typesys import Stores, get_typestore

    with w:
        conn = w.add_connection(
            '/camera/points',
            'sensor_msgs/msg/PointCloud2',
            typestore=get_typestore(Stores.ROS2_JAZZY),
        )
        for i in range(300):  # ~16 kB of incompressible data each: many 1 MiB chunks
            raw = canonical_cdr(
                'sensor_msgs/msg/PointCloud2',
                serialize_message(_cloud(int(rng.integers(1 << 30)), 1000)),
            )
            w.write(conn, 10 + i, raw)
            written.append(raw)
    (z,) = bag.glob('*.mcap.zstd')
    data = z.read_bytes()
    z.write_bytes(data[: len(data) * 6 // 10])
    got = []
    with pytest.raises(BagDamagedError) as err:
        for m in iter_bag(bag):
            got.append(m.rawdata)
    assert str(z) in str(err.value) and 'zstd' in str(err.value)
    assert 0 < len(got) < len(written) and got == written[: len(got)]


def test_non_cdr_serialization_is_refused_naming_format_and_topic(tmp_path):
    bag = tmp_path / 'b'
    _rosbags_bag(bag, 'mcap', 'none', fmt='ros1', topic='/legacy')
    with pytest.raises(BagError, match=r"'/legacy' has serialization format 'ros1'") as err:
        next(iter_bag(bag))
    assert 'metadata.yaml' in str(err.value)
    (mcap,) = bag.glob('*.mcap')
    with pytest.raises(BagError, match=r"'/legacy' has serialization format 'ros1'") as err:
        next(iter_bag(mcap))  # no metadata: the MCAP channel says so
    assert str(mcap) in str(err.value)
    info = bag_info(bag)  # info still shows it, with the reason
    assert info['topics']['/legacy']['serialization_format'] == 'ros1'
    assert info['message_count'] == 5
    assert any('cannot be replayed' in n and 'ros1' in n for n in info['notes'])


def test_folder_without_metadata(tmp_path):
    """Split parts <stem>_<N> are one bag, read in the order of N; other files are refused."""
    parts = tmp_path / 'parts'
    parts.mkdir()
    for i in range(11):  # _10 must come after _9, not after _1
        src = tmp_path / f'src{i}'
        with BagWriter(src, 'mcap') as w:
            w.add_topic('/imu/data', 'sensor_msgs/msg/Imu')
            w.write('/imu/data', _imu(i), 1000 + i)
        (f,) = src.glob('*.mcap')
        f.rename(parts / f'rec_{i}.mcap')
    assert [m.stamp_ns for m in iter_bag(parts)] == [1000 + i for i in range(11)]
    info = bag_info(parts)
    assert info['version'] is None and info['files'][-1] == 'rec_10.mcap'
    (parts / 'rec_3.mcap').rename(parts / 'other.mcap')
    with pytest.raises(BagError, match='not the parts') as err:
        next(iter_bag(parts))
    assert 'other.mcap' in str(err.value)
    assert len(list(iter_bag(parts / 'other.mcap'))) == 1
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(BagError, match='no metadata.yaml and no storage file'):
        next(iter_bag(empty))


def test_metadata_problems_are_named(tmp_path):
    bag = tmp_path / 'b'
    _rosbags_bag(bag, 'sqlite3', 'none')
    meta = bag / 'metadata.yaml'
    text = meta.read_text()
    meta.write_text(text.replace('version: 9', 'version: 10'))
    with pytest.raises(BagError, match='version 10 is newer than 9'):
        next(iter_bag(bag))
    meta.write_text(
        text.replace("compression_format: ''", 'compression_format: lz4').replace(
            "compression_mode: ''", 'compression_mode: FILE'
        )
    )
    with pytest.raises(BagError, match="compression_format 'lz4'"):
        next(iter_bag(bag))
    meta.write_text(text.replace('- b.db3', '- gone_0.db3'))
    with pytest.raises(BagError, match='not there: gone_0.db3'):
        next(iter_bag(bag))
    meta.write_text('just: text\n')
    with pytest.raises(BagError, match='not rosbag2 metadata'):
        next(iter_bag(bag))


def test_qos_in_every_spelling():
    """rosbag2's int enums (metadata v4-8), strings (v9) and override files agree."""
    from terrain_som.ros.bag import normalize_qos, parse_offered_qos

    v8 = (
        '- history: 1\n  depth: 5\n  reliability: 2\n  durability: 1\n  deadline:\n'
        '    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n'
        '  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n'
        '  avoid_ros_namespace_conventions: false'
    )
    v9 = [
        {
            'history': 'keep_last',
            'depth': 5,
            'reliability': 'best_effort',
            'durability': 'transient_local',
            'deadline': {'sec': 0, 'nsec': 0},
            'lifespan': {'sec': 2147483647, 'nsec': 4294967295},
            'liveliness': 'automatic',
            'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
            'avoid_ros_namespace_conventions': False,
        }
    ]
    assert parse_offered_qos(v8) == parse_offered_qos(v9) == v9
    assert parse_offered_qos('') == parse_offered_qos(None) == []
    assert parse_offered_qos('- history: 7\n  reliability: 9')[0] == {
        'history': 'unknown',
        'reliability': 'unknown',
    }
    assert normalize_qos({'reliability': 'BEST_EFFORT', 'deadline': 1.5}, strict=True) == {
        'reliability': 'best_effort',
        'deadline': {'sec': 1, 'nsec': 500_000_000},
    }
    for bad, what in [
        ({'reliability': 'sometimes'}, "reliability 'sometimes'"),
        ({'depht': 3}, "unknown QoS key 'depht'"),
        ({'depth': -1}, 'depth must be'),
        ({'deadline': 'soon'}, 'deadline must be'),
    ]:
        with pytest.raises(ValueError, match=what):
            normalize_qos(bad, "f.yaml, topic '/x'", strict=True)


def test_decode_tf_message():
    """TFMessage CDR -> TransformRecord, with rosbags' type store (no tf2_msgs needed)."""
    from rosbags.typesys import Stores, get_typestore

    from terrain_som.ros.bag import TransformRecord, decode_tf_message

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types

    def stamped(parent, child, sec, nsec, xyz, q):
        return T['geometry_msgs/msg/TransformStamped'](
            T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](sec, nsec), parent),
            child,
            T['geometry_msgs/msg/Transform'](
                T['geometry_msgs/msg/Vector3'](*xyz), T['geometry_msgs/msg/Quaternion'](*q)
            ),
        )

    msg = T['tf2_msgs/msg/TFMessage'](
        [
            stamped('odom', 'base_link', 12, 500, (1.0, -2.0, 0.25), (0.0, 0.0, 0.6, 0.8)),
            stamped('base_link', 'camera', 12, 501, (0.2, 0.0, 0.3), (0.5, -0.5, 0.5, -0.5)),
        ]
    )
    raw = bytes(ts.serialize_cdr(msg, 'tf2_msgs/msg/TFMessage'))
    assert decode_tf_message(raw, static=True) == [
        TransformRecord(
            'odom', 'base_link', 12_000_000_500, (1.0, -2.0, 0.25), (0.0, 0.0, 0.6, 0.8), True
        ),
        TransformRecord(
            'base_link', 'camera', 12_000_000_501, (0.2, 0.0, 0.3), (0.5, -0.5, 0.5, -0.5), True
        ),
    ]
    assert (
        decode_tf_message(
            bytes(ts.serialize_cdr(T['tf2_msgs/msg/TFMessage']([]), 'tf2_msgs/msg/TFMessage'))
        )
        == []
    )
    with pytest.raises(ValueError, match='not a tf2_msgs/msg/TFMessage'):
        decode_tf_message(b'\x00\x01\x00\x00\x05\x00\x00\x00')
