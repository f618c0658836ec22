"""feature_node: RGB-D clouds -> per-cell shape and CIELAB features in the map frame.

Subscribes /camera/points (cloud_reliability, keep last cloud_queue_depth, by default 1:
the newest frame, DDS replaces stale ones) and /odom; places each cloud with the odometry
pose interpolated at the cloud's stamp and the static base_link -> camera extrinsic
(parameters camera_*), or as it is when its frame_id equals map_frame; keeps the per-cell
statistics in a :class:`terrain_som.core.features.cells.FeatureGrid` and publishes
/terrain_som/features (one point per complete cell, layout topics.FEATURE_CLOUD_DTYPE) at
publish_rate.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2

from terrain_som.core.features import cloud as feature_cloud
from terrain_som.ros import topics
from terrain_som.ros.conversions import ConversionError, array_to_pointcloud2, cloud_xyz_rgb, \
    stamp_to_seconds
from terrain_som.core.features.cells import FeatureGrid
from terrain_som.ros.nodes.base import TerrainSomNode, run_node
from terrain_som.core.geometry import PoseBuffer, pose_matrix_xyz_rpy


def feature_grid_from_params(p: dict) -> FeatureGrid:
    """Build the feature grid that the shared grid parameters describe."""
    return FeatureGrid(resolution=p['resolution'], size=(p['grid_size_x'], p['grid_size_y']),
                       origin=(p['grid_origin_x'], p['grid_origin_y']),
                       min_points=p.get('min_points', 8))


#: Clouds held while odometry catches up with their stamp.
WAITING_CLOUDS = 2


class FeatureNode(TerrainSomNode):
    """Integrates RGB-D clouds into the feature grid and publishes the cell features."""

    NODE_NAME = 'feature_node'

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        p = self.params
        self.map_frame = p['map_frame']
        self.grid = feature_grid_from_params(p)
        self.poses = PoseBuffer(p['odom_buffer'])
        self.T_base_cam = pose_matrix_xyz_rpy(
            (p['camera_x'], p['camera_y'], p['camera_z']),
            (p['camera_roll'], p['camera_pitch'], p['camera_yaw']))
        self._dirty = False
        self._waiting: deque = deque()   # (stamp, cloud) newer than the newest odometry
        self.pub = self.publisher(PointCloud2, topics.FEATURES, topics.reliable_qos(5))
        self.subscribe(PointCloud2, topics.CAMERA_POINTS, self.on_cloud,
                       topics.sensor_qos(p['cloud_queue_depth'], p['cloud_reliability']))
        self.subscribe(Odometry, topics.ODOM, self.on_odom,
                       topics.stream_qos(p['input_reliability']))
        self.periodic(1.0 / p['publish_rate'], self.publish, rate_param='publish_rate')
        self.set_status(DiagnosticStatus.OK, 'waiting for clouds')

    def on_odom(self, msg: Odometry) -> None:
        pp, q = msg.pose.pose.position, msg.pose.pose.orientation
        # Normalise here with an overflow-safe norm: PoseBuffer's norm overflows for huge
        # components (1e300) and would store a zero quaternion.
        n = math.hypot(q.x, q.y, q.z, q.w)
        quat = (q.x / n, q.y / n, q.z / n, q.w / n) if math.isfinite(n) and n > 1e-9 \
            else (0.0, 0.0, 0.0, 0.0)
        if not self.poses.add(stamp_to_seconds(msg.header.stamp), (pp.x, pp.y, pp.z), quat):
            self.warn_throttled('odom.invalid', 'odometry with NaN/inf pose or zero quaternion')
            return
        self.accept('odom')
        latest = self.poses.latest().stamp
        while self._waiting and self._waiting[0][0] <= latest:
            self.integrate(self._waiting.popleft()[1])

    def sensor_pose(self, msg: PointCloud2) -> np.ndarray | None:
        """map_T_sensor (4x4) of a cloud, or None (with a reason counted) if not placeable.

        Identity when the cloud's frame_id is map_frame; otherwise the odometry pose
        interpolated at the cloud's stamp composed with the camera extrinsic.
        """
        if msg.header.frame_id == self.map_frame:
            return np.eye(4)
        stamp = stamp_to_seconds(msg.header.stamp)
        pose = self.poses.at(stamp)
        if pose is None:
            why = 'no odometry yet' if not len(self.poses) else 'stamp outside odometry buffer'
            self.warn_throttled('cloud.unplaced', f'cloud at t={stamp:.3f} s dropped: {why}')
            return None
        return pose.matrix() @ self.T_base_cam

    def _waits_for_odometry(self, msg: PointCloud2) -> bool:
        """Hold a cloud newer than the newest odometry (as tf2's message filter would).

        Only the newest WAITING_CLOUDS are held (older ones are dropped as stale and
        counted); they are integrated as soon as odometry reaches their stamp.  Keeping
        the oldest and the newest instead was measured in two 10-minute soaks: the same
        throughput (8.2 vs 8.3 clouds/s) and a worse 95th-percentile latency (222 vs 88 ms).
        """
        latest = self.poses.latest()
        if msg.header.frame_id == self.map_frame or latest is None:
            return False
        stamp = stamp_to_seconds(msg.header.stamp)
        if not latest.stamp < stamp <= latest.stamp + self.params['odom_buffer']:
            return False
        if len(self._waiting) == WAITING_CLOUDS:
            self._waiting.popleft()
            self.warn_throttled('cloud.stale', 'cloud dropped: newer ones wait for odometry')
        self._waiting.append((stamp, msg))
        return True

    def on_cloud(self, msg: PointCloud2) -> None:
        if self._waits_for_odometry(msg):
            return
        self.integrate(msg)

    def integrate(self, msg: PointCloud2) -> None:
        """Convert, place and integrate one cloud (every outcome is counted).

        One fused pass (FeatureGrid.integrate_cloud) filters NaN points and points beyond
        max_range from the camera, transforms into the map frame and accumulates shape and
        CIELAB statistics.
        """
        try:
            xyz, rgb = cloud_xyz_rgb(msg)
        except ConversionError as exc:
            self.warn_throttled('cloud.malformed', f'malformed cloud dropped: {exc}')
            return
        if rgb is None:
            self.warn_throttled('cloud.no_colour', 'cloud without rgb/rgba: shape features only')
        if xyz.shape[0] == 0:
            self.warn_throttled('cloud.empty', 'cloud with no valid point in range')
            return
        T = self.sensor_pose(msg)
        if T is None:
            return
        in_map = msg.header.frame_id == self.map_frame
        accepted = self.grid.integrate_cloud(
            xyz, rgb, transform=T, max_range=math.inf if in_map else self.params['max_range'])
        if accepted == 0:
            self.warn_throttled('cloud.empty', 'cloud with no valid point in range')
            return
        self.counters['cloud.integrated'] += 1
        self.accept('cloud')
        self._dirty = True

    def publish(self) -> None:
        if not self._dirty:
            return
        self._dirty = False
        arr = feature_cloud.to_array(
            self.grid.descriptors(radius=self.params['support_radius']))
        self.pub.publish(array_to_pointcloud2(arr, frame_id=self.map_frame,
                                              stamp=self.get_clock().now().to_msg()))
        self.counters['features.published'] += 1
        self.set_status(DiagnosticStatus.OK, f'{len(arr)} cells with features')

    def diagnostic_values(self) -> dict:
        return {f'grid.{k}': v for k, v in getattr(self.grid, 'counters', {}).items()}


def main(args: list[str] | None = None) -> int:
    """Run feature_node alone (``ros2 run terrain_som feature_node``)."""
    return run_node(FeatureNode, args)
