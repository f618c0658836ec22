"""QoS of the topic contract's topics; the names and types are :mod:`terrain_som.contract`.

The names are re-exported here so that node code reads ``topics.ODOM`` beside
``topics.pose_qos()``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from terrain_som.contract import (  # noqa: F401 - the contract, re-exported
    BATTERY,
    CAMERA_POINTS,
    CLOCK,
    COSTMAP,
    DIAGNOSTICS,
    FEATURES,
    FLEET_NAMESPACE,
    GAIT_COSTS,
    GOAL,
    IMU,
    INPUT_TOPICS,
    LATCHED_TOPICS,
    MODEL,
    MODEL_DIM_LABELS,
    MODEL_INFO,
    MODEL_INFO_FORMAT,
    NAV2_FILTER_INFO,
    ODOM,
    OUTPUT_TOPICS,
    PATH,
    SAMPLES,
    SAMPLES_SINCE,
    TERRAIN_TYPES,
    TERRAIN_TYPES_LEGEND,
    TF,
    TF_STATIC,
    TYPES,
    UMATRIX,
    UMATRIX_TYPES,
    absolute,
)


@dataclass(frozen=True)
class AdaptiveQos:
    """Subscribe with ``reliable`` when every publisher offers reliable, else ``best_effort``.

    rosbag2's recorder rule: a reliable request would not match a best-effort driver, a
    best-effort one would lose the guarantee a reliable replay gives.
    """

    reliable: Any
    best_effort: Any


def input_qos(reliability: str = 'auto'):
    """QoS of a driver stream (odometry, IMU, battery): auto (adaptive), reliable, best_effort.

    Reliable is KEEP_ALL (a replay at full speed queues, nothing is overwritten); best effort
    keeps the last 1000 samples (5 s of a 200 Hz IMU burst).
    """
    if reliability == 'auto':
        return AdaptiveQos(stream_qos('reliable'), stream_qos('best_effort'))
    return stream_qos(reliability)


def pose_qos(reliability: str = 'auto'):
    """QoS of odometry for a consumer of the robot's current pose (planner, costmap, features).

    Keep the newest sample only (depth 1): a node that falls behind (a fast replay, a
    CPU spike) takes the robot's latest pose instead of working through a backlog of
    old ones (with KEEP_ALL the planner planned from where the robot was minutes of bag
    time earlier: docs/fast_replay.md).  auto (adaptive), reliable or best_effort.
    """
    return cloud_qos(1, reliability)


def cloud_qos(depth: int = 1, reliability: str = 'auto'):
    """QoS of the camera cloud: keep the newest ``depth`` frames; auto, reliable or best_effort."""
    if reliability == 'auto':
        return AdaptiveQos(sensor_qos(depth, 'reliable'), sensor_qos(depth, 'best_effort'))
    return sensor_qos(depth, reliability)


def sensor_qos(depth: int = 5, reliability: str = 'best_effort'):
    """Sensor-data QoS: best effort, volatile, keep last ``depth`` (rclpy's preset: 5).

    A subscription with depth 1 always takes the newest sample: a slow callback never
    works through a backlog of stale frames (DDS replaces them, memory stays bounded).
    ``reliability='reliable'`` keeps the rest but only matches reliable publishers; over
    Fast DDS it avoids the fragment loss of multi-megabyte best-effort samples (measured
    here: 5-15 % of 640 x 480 clouds at 30 Hz reach even an idle best-effort reader).
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    rel = {'best_effort': ReliabilityPolicy.BEST_EFFORT, 'reliable': ReliabilityPolicy.RELIABLE}[
        reliability
    ]
    return QoSProfile(
        depth=int(depth),
        history=HistoryPolicy.KEEP_LAST,
        reliability=rel,
        durability=DurabilityPolicy.VOLATILE,
    )


def latched_qos(depth: int = 1):
    """Transient-local, reliable, depth 1: late joiners get the last model/costmap."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=depth,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def stream_qos(reliability: str = 'reliable'):
    """Subscriptions to streams whose every sample counts (odometry, IMU, battery, costs).

    'reliable' (default): reliable and KEEP_ALL: a reader that is momentarily slower than
    its publisher (a replay at full speed, a CPU spike) queues samples instead of
    overwriting them; with a reliable KEEP_LAST reader rclpy loses most of a fast stream.
    The queue is bounded by the DDS resource limits.  A reliable subscription does not
    match a best-effort publisher: for drivers that publish with sensor-data QoS use
    'best_effort' (parameter input_reliability), which matches both, KEEP_LAST 1000.
    """
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    if reliability == 'best_effort':
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT
        )
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def reliable_qos(depth: int = 10):
    """Reliable, volatile QoS for streams that must not lose messages."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


#: History of the samples topic: a reader that lags keeps up to this many batches queued.
SAMPLES_DEPTH = 100


def samples_qos():
    """QoS of terrain_som/samples: reliable, volatile, keep last :data:`SAMPLES_DEPTH`.

    Volatile: a peer that joins late or lost some asks ``samples_since`` (the learner's
    trail is the history), so no writer keeps a transient-local copy of every sample.
    """
    return reliable_qos(SAMPLES_DEPTH)
