"""The demo's first run: records streamed while the bag is written equal the bag's messages."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np


def same(a, b) -> bool:
    """Field-wise equality of two ROS messages (NaN equals NaN, floats exactly)."""
    if hasattr(a, 'get_fields_and_field_types'):
        return type(a) is type(b) and all(
            same(getattr(a, f), getattr(b, f)) for f in a.get_fields_and_field_types()
        )
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, (list, tuple)) and a and hasattr(a[0], 'get_fields_and_field_types'):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, (np.ndarray, list, tuple, bytes, bytearray)) or hasattr(a, 'tobytes'):
        x, y = np.asarray(a), np.asarray(b)
        return x.shape == y.shape and x.tobytes() == y.astype(x.dtype).tobytes()
    return a == b


def test_streamed_records_equal_the_bag_they_are_written_to(tmp_path) -> None:
    from rclpy.serialization import deserialize_message

    from terrain_som.ros import topics
    from terrain_som.ros.bag import iter_bag, message_class
    from terrain_som.ros.sim_messages import to_message
    from terrain_som.ros.simulate import YardStream

    sim_topics = (topics.CAMERA_POINTS, topics.IMU, topics.ODOM, topics.BATTERY)
    classes = {topics.absolute(t): message_class(topics.TYPES[t]) for t in sim_topics}
    stream = YardStream(tmp_path / 'yard', seed=0, duration_s=20.0)
    records = list(stream.records())
    summary = stream.finish()
    assert summary['messages'] == {
        t: sum(1 for r in records if r[0] == t) for t in summary['messages']
    }
    truth = json.loads((tmp_path / 'yard' / 'ground_truth.json').read_text())
    assert stream.truth == truth
    n = 0
    for (topic, ns, rec), m in itertools.zip_longest(records, iter_bag(tmp_path / 'yard')):
        assert (topic, ns) == (m.topic, m.stamp_ns)
        # the message the demo hands the nodes is the one a replay of the bag decodes
        assert same(to_message(rec), deserialize_message(bytes(m.rawdata), classes[topic]))
        n += 1
    assert n == len(records) > 1000


def test_directly_packed_cdr_equals_the_canonical_round_trip() -> None:
    from rclpy.serialization import serialize_message

    from terrain_som.ros import topics
    from terrain_som.ros.bag import canonical_cdr
    from terrain_som.ros.sim_messages import CDR_ENCODERS, to_message
    from terrain_som.sim.scenarios import generate_yard

    types = {topics.absolute(t): ty for t, ty in topics.TYPES.items()}
    checked = 0
    for topic, _, rec in generate_yard(0, 10.0):
        encode = CDR_ENCODERS.get(type(rec))
        if encode is not None:
            old = canonical_cdr(types[topic], serialize_message(to_message(rec)))
            assert encode(rec) == old, topic
            checked += 1
    assert checked > 1000
