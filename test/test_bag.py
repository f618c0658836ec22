"""Tests of the rosbag2 writer/reader layer (terrain_som.ros.bag)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import Imu, PointCloud2  # noqa: E402

from terrain_som.ros.bag import (BagError, BagWriter, bag_info, canonical_cdr,  # noqa: E402
                             deserialize, iter_bag, message_class)


def _imu(i: int) -> Imu:
    m = Imu()
    m.header.stamp.sec = 100 + i // 10
    m.header.stamp.nanosec = (i % 10) * 100_000_000
    m.header.frame_id = "imu_link"
    m.orientation.w = 1.0
    m.angular_velocity.x = 0.001 * i
    return m


def _cloud(i: int, n: int) -> PointCloud2:
    m = PointCloud2()
    m.header.frame_id = "cam"
    m.height, m.width, m.point_step = 1, n, 16
    m.row_step = 16 * n
    m.data = np.random.default_rng(i).integers(0, 255, 16 * n, dtype=np.uint8).tobytes()
    return m


def _write(path: Path, storage: str, n_imu: int = 50, n_cloud: int = 0,
           cloud_points: int = 1000) -> list[tuple[str, int, bytes]]:
    written = []
    with BagWriter(path, storage) as bag:
        bag.add_topic("/imu/data", "sensor_msgs/msg/Imu", qos="sensor")
        bag.add_topic("/model", "std_msgs/msg/Float32MultiArray", qos="latched")
        if n_cloud:
            bag.add_topic("/camera/points", "sensor_msgs/msg/PointCloud2", qos="sensor")
        for i in range(max(n_imu, n_cloud)):
            ns = 10 ** 9 * 100 + i * 10 ** 8
            if i < n_imu:
                msg = _imu(i)
                bag.write("/imu/data", msg, ns)
                written.append(("/imu/data", ns, canonical_cdr("sensor_msgs/msg/Imu",
                                                               serialize_message(msg))))
            if i < n_cloud:
                raw = serialize_message(_cloud(i, cloud_points))
                bag.write("/camera/points", raw, ns + 1)
                written.append(("/camera/points", ns + 1,
                                canonical_cdr("sensor_msgs/msg/PointCloud2", raw)))
    return written


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_roundtrip(tmp_path, storage):
    bag = tmp_path / "b"
    written = _write(bag, storage, n_imu=40, n_cloud=5)
    got = list(iter_bag(bag))
    assert [(m.topic, m.stamp_ns, m.rawdata) for m in got] == written
    imu = [deserialize(m.msgtype, m.rawdata) for m in got if m.topic == "/imu/data"]
    assert [x.angular_velocity.x for x in imu] == pytest.approx([0.001 * i for i in range(40)])
    assert imu[7].header.frame_id == "imu_link"
    info = bag_info(bag)
    assert info["storage"] == storage
    assert info["topics"]["/imu/data"]["count"] == 40
    assert info["topics"]["/camera/points"]["type"] == "sensor_msgs/msg/PointCloud2"
    assert "/model" not in info["topics"]                 # registered, no messages
    assert info["duration_s"] == pytest.approx(3.9 + 1e-9)
    meta = (bag / "metadata.yaml").read_text()
    assert "version: 9" in meta
    assert f"storage_identifier: {storage}" in meta


def test_qos_profiles_recorded(tmp_path):
    bag = tmp_path / "b"
    _write(bag, "mcap", n_imu=3)
    from rosbags.rosbag2 import Reader
    with Reader(bag) as r:
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in r.connections}
    assert qos["/imu/data"].reliability.name == "BEST_EFFORT"
    assert qos["/imu/data"].durability.name == "VOLATILE"
    assert qos["/model"].reliability.name == "RELIABLE"
    assert qos["/model"].durability.name == "TRANSIENT_LOCAL" and qos["/model"].depth == 1
    msgs = list(iter_bag(bag))
    assert "best_effort" in msgs[0].qos


def test_remap_and_topic_filter(tmp_path):
    bag = tmp_path / "b"
    _write(bag, "mcap", n_imu=10, n_cloud=3)
    got = list(iter_bag(bag, topics=["/robot/imu"], remap={"/imu/data": "/robot/imu"}))
    assert len(got) == 10 and {m.topic for m in got} == {"/robot/imu"}
    assert list(iter_bag(bag, topics=["/imu/data"], remap={"/imu/data": "/x"})) == []


def test_writer_rejects_bad_use(tmp_path):
    bag = tmp_path / "b"
    with pytest.raises(ValueError, match="storage"):
        BagWriter(bag, "rosbag1")
    with BagWriter(bag) as w:
        with pytest.raises(ValueError, match="not added"):
            w.write("/nope", b"\x00\x01\x00\x00", 1)
        with pytest.raises(ValueError, match="unknown message type"):
            w.add_topic("/x", "no_pkg/msg/Nothing")
        w.add_topic("/x", "sensor_msgs/msg/Imu")
        with pytest.raises(ValueError, match="already registered"):
            w.add_topic("/x", "sensor_msgs/msg/Imu")
    with pytest.raises(BagError, match="exists"):
        BagWriter(bag)


def test_missing_bag_and_bad_type(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        list(iter_bag(tmp_path / "none"))
    with pytest.raises(ValueError, match="pkg/msg/Name"):
        message_class("Imu")
    with pytest.raises(ValueError, match="cannot import"):
        message_class("sensor_msgs/msg/NoSuchThing")


def test_truncated_mcap_yields_prefix_then_raises(tmp_path):
    bag = tmp_path / "b"
    # ~16 kB clouds: several 1 MiB chunks.
    written = _write(bag, "mcap", n_imu=0, n_cloud=300, cloud_points=1000)
    (mcap,) = bag.glob("*.mcap")
    size = mcap.stat().st_size
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(size * 0.6)])
    got = []
    with pytest.raises(BagError) as err:
        for m in iter_bag(bag):
            got.append(m)
    assert mcap.name in str(err.value) and "offset" in str(err.value)
    assert 0 < len(got) < len(written)
    assert [(m.topic, m.stamp_ns, m.rawdata) for m in got] == written[:len(got)]
    # Everything in complete chunks before the cut is recovered (1 MiB chunks).
    assert len(got) * 16_000 > 0.6 * size - 2 * 2 ** 20


def test_corrupted_mcap_chunk_raises(tmp_path):
    bag = tmp_path / "b"
    written = _write(bag, "mcap", n_imu=0, n_cloud=300, cloud_points=1000)
    (mcap,) = bag.glob("*.mcap")
    data = bytearray(mcap.read_bytes())
    # Find the second Chunk record (opcode 0x06) and trash the start of its zstd data.
    off, chunks = 8, []
    while off + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, off)
        if op == 0x06:
            chunks.append(off)
        off += 9 + length
    assert len(chunks) >= 3
    comp_len = struct.unpack_from("<I", data, chunks[1] + 9 + 28)[0]
    start = chunks[1] + 9 + 28 + 4 + comp_len + 8
    data[start:start + 16] = bytes(16)
    mcap.write_bytes(bytes(data))
    got = []
    with pytest.raises(BagError, match=mcap.name):
        for m in iter_bag(bag):
            got.append(m)
    assert 0 < len(got) < len(written)
    assert [m.rawdata for m in got] == [w[2] for w in written[:len(got)]]


def test_corrupted_sqlite_yields_prefix_then_raises(tmp_path):
    bag = tmp_path / "b"
    written = _write(bag, "sqlite3", n_imu=0, n_cloud=300, cloud_points=1000)
    (db,) = bag.glob("*.db3")
    data = bytearray(db.read_bytes())
    page = 4096
    n_pages = len(data) // page
    # Trash a run of pages in the second half (B-tree pages and overflow chains).
    start = (n_pages // 2) * page
    data[start:start + 8 * page] = b"\xa5" * (8 * page)
    db.write_bytes(bytes(data))
    got = []
    with pytest.raises(BagError) as err:
        for m in iter_bag(bag):
            got.append(m)
    assert db.name in str(err.value) and "message index" in str(err.value)
    assert 0 < len(got) < len(written)
    assert [m.stamp_ns for m in got] == [w[1] for w in written[:len(got)]]


def test_canonical_cdr_is_deterministic():
    a = serialize_message(_cloud(1, 10))
    assert canonical_cdr("sensor_msgs/msg/PointCloud2", a) == canonical_cdr(
        "sensor_msgs/msg/PointCloud2", serialize_message(_cloud(1, 10)))
    back = deserialize("sensor_msgs/msg/PointCloud2",
                       canonical_cdr("sensor_msgs/msg/PointCloud2", a))
    assert bytes(back.data) == bytes(_cloud(1, 10).data)
