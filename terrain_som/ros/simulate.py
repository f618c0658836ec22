"""Simulated walks (:mod:`terrain_som.sim`) written as rosbag2 bags of ROS messages.

/camera/points, /imu/data, /odom and /battery_state with the sensor-data QoS, and the
ground-truth sidecar ``ground_truth.json`` beside the bag; ``terrain_som simulate``.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from pathlib import Path

from terrain_som.ros import topics


def write_yard_bag(
    out: str | Path,
    seed: int = 0,
    storage: str = 'mcap',
    duration_s: float | None = None,
    progress: bool = False,
    camera=None,
    robot=None,
) -> dict:
    """Generate the yard scenario into the bag ``out``; return a summary dict.

    See :func:`write_scenario_bag` for the summary.
    """
    from terrain_som.sim.scenarios import generate_yard

    return write_scenario_bag(
        out, generate_yard(seed, duration_s, camera, robot), storage, progress
    )


def write_scenario_bag(
    out: str | Path, sim, storage: str = 'mcap', progress: bool = False
) -> dict:
    """Write the walk ``sim`` (yard, mats, ...) into the bag ``out``; return a summary dict.

    Summary keys: path, size_bytes, messages (per topic), cycles (per terrain),
    pure_cycles (per terrain), duration_s, seconds (wall time).
    """
    from terrain_som.ros.bag import BagWriter
    from terrain_som.ros.sim_messages import to_message
    from terrain_som.sim.scenarios import write_ground_truth

    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(sim.cycles), unit='cycle', desc=sim.scenario, file=sys.stderr)
        sim.on_cycle = lambda _k: bar.update(1)
    from rclpy.serialization import serialize_message

    with BagWriter(out, storage) as bag:
        for name in (topics.CAMERA_POINTS, topics.IMU, topics.ODOM, topics.BATTERY):
            bag.add_topic(topics.absolute(name), topics.TYPES[name], qos='sensor')
        for topic, ns, rec in sim:
            bag.write(topic, serialize_message(to_message(rec)), ns)
        counts = dict(bag.counts)
    if bar is not None:
        bar.close()
    write_ground_truth(out, sim.ground_truth())
    size = sum(f.stat().st_size for f in Path(out).rglob('*') if f.is_file())
    return {
        'path': str(out),
        'size_bytes': size,
        'messages': counts,
        'cycles': dict(Counter(c.terrain for c in sim.cycles)),
        'pure_cycles': dict(
            Counter(c.terrain for c in sim.cycles if max(c.fractions.values()) == 1.0)
        ),
        'duration_s': sim.duration_s,
        'seconds': time.perf_counter() - t0,
    }
