"""Where a node gets transforms from: tf2 on a robot, /tf messages, or a replayed bag.

:func:`tf_source` picks the bag's records under a local bus, else tf2_ros, else /tf
subscriptions (tf2_msgs), else None (static parameters).  Every source has
``lookup(target, source, stamp) -> (target_T_source 4x4 | None, why)`` and
``knows(frame)``.  See docs/design/nodes.md (transforms).
"""

from __future__ import annotations

import importlib.util
from typing import Any

import numpy as np

from terrain_som.core.poses import pose_matrix
from terrain_som.core.transforms import TransformTree
from terrain_som.ros import topics


def _importable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _yaml_frames(text: str) -> set[str]:
    """Frames of tf2's ``all_frames_as_yaml``: each child (``name:``) and its ``parent:``."""
    frames = set()
    for line in text.splitlines():
        if line.startswith('  parent:'):
            frames.add(line.split(':', 1)[1].strip().strip("'"))
        elif line and not line[0].isspace() and line.rstrip().endswith(':'):
            frames.add(line.rstrip()[:-1])
    return frames


class TreeSource:
    """A TransformTree filled from TFMessage messages (DDS) or TransformRecord lists (bus)."""

    kind = 'tf messages'

    def __init__(self) -> None:
        self.tree = TransformTree()
        self.counters = {'transforms': 0, 'invalid': 0}

    def add_message(self, msg: Any, static: bool) -> None:
        """Take a tf2_msgs/TFMessage."""
        for ts in msg.transforms:
            t, q = ts.transform.translation, ts.transform.rotation
            stamp = ts.header.stamp.sec + ts.header.stamp.nanosec * 1e-9
            self._add(
                ts.header.frame_id,
                ts.child_frame_id,
                stamp,
                (t.x, t.y, t.z),
                (q.x, q.y, q.z, q.w),
                static,
            )

    def add_records(self, records: list, static: bool | None = None) -> None:
        """Take TransformRecord objects (``replay --into-graph``)."""
        for r in records:
            self._add(
                r.parent,
                r.child,
                r.stamp_ns * 1e-9,
                r.translation,
                r.rotation,
                r.static if static is None else static,
            )

    def _add(self, parent, child, stamp, t, q, static) -> None:
        try:
            self.tree.set(parent.lstrip('/'), child.lstrip('/'), stamp, t, q, static)
            self.counters['transforms'] += 1
        except ValueError:
            self.counters['invalid'] += 1

    def knows(self, frame: str) -> bool:
        """Tell whether any transform names ``frame``."""
        return frame.lstrip('/') in self.tree.frames()

    def lookup(self, target: str, source: str, stamp: float) -> tuple[np.ndarray | None, str]:
        """``target_T_source`` at ``stamp`` [s], or (None, why)."""
        return self.tree.lookup(target.lstrip('/'), source.lstrip('/'), stamp)


class Tf2Source:
    """tf2_ros's Buffer and TransformListener (the robot's TF, as every ROS node sees it)."""

    kind = 'tf2_ros'

    def __init__(self, node) -> None:
        import tf2_ros

        self.tf2_ros = tf2_ros
        self.buffer = tf2_ros.Buffer()
        self.listener = tf2_ros.TransformListener(self.buffer, node, spin_thread=False)
        self.counters: dict[str, int] = {}

    def knows(self, frame: str) -> bool:
        """Tell whether the buffer has heard of ``frame`` (as a child or a parent).

        The exact name: not a substring of tf2's YAML listing ('camera' is not known
        because 'camera_link' is).
        """
        frame = frame.lstrip('/')
        exists = getattr(self.buffer, '_frameExists', None)  # tf2's BufferCore, exact
        try:
            if exists is not None:
                return bool(exists(frame))
            return frame in _yaml_frames(self.buffer.all_frames_as_yaml())
        except Exception:  # noqa: BLE001 - an older tf2_ros without the call
            return False

    def lookup(self, target: str, source: str, stamp: float) -> tuple[np.ndarray | None, str]:
        """``target_T_source`` at ``stamp`` [s] through tf2, or (None, tf2's message)."""
        from rclpy.time import Time

        target, source = target.lstrip('/'), source.lstrip('/')  # tf2 refuses a leading '/'
        try:
            ts = self.buffer.lookup_transform(target, source, Time(seconds=stamp))
        except self.tf2_ros.TransformException as exc:
            return None, str(exc)
        t, q = ts.transform.translation, ts.transform.rotation
        return pose_matrix((t.x, t.y, t.z), (q.x, q.y, q.z, q.w)), ''


def tf_source(node) -> Any:
    """Return the TF source of ``node`` (a TerrainSomNode; see the module doc), or None."""
    if node.bus is not None:
        source = TreeSource()
        source.kind = 'the bag (in process)'
        node.bus.subscribe(topics.TF, lambda recs: source.add_records(recs, False))
        node.bus.subscribe(topics.TF_STATIC, lambda recs: source.add_records(recs, True))
        return source
    if _importable('tf2_ros'):
        return Tf2Source(node)
    if _importable('tf2_msgs'):
        from tf2_msgs.msg import TFMessage

        source = TreeSource()
        node.create_subscription(
            TFMessage, topics.TF, lambda m: source.add_message(m, False), topics.reliable_qos(100)
        )
        node.create_subscription(
            TFMessage,
            topics.TF_STATIC,
            lambda m: source.add_message(m, True),
            topics.latched_qos(100),
        )
        return source
    return None
