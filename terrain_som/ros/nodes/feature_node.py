"""feature_node: RGB-D clouds -> per-cell shape and CIELAB features in the map frame.

Subscribes /camera/points (cloud_reliability, keep last cloud_queue_depth, by default 1:
the newest frame, DDS replaces stale ones) and /odom; places each cloud with the core's
:class:`terrain_som.core.features.placement.CloudPlacer` (the odometry pose interpolated
at the cloud's stamp and the static base_link -> camera extrinsic, parameters camera_*,
or as it is when its frame_id equals map_frame); keeps the per-cell statistics in a
:class:`terrain_som.core.features.FeatureGrid` and publishes /terrain_som/features (one
point per complete cell, layout :data:`terrain_som.core.descriptor.FEATURE_CLOUD_DTYPE`)
at publish_rate, stamped with the newest cloud stamp it holds (its data time: the learner
applies a features message to the poses after that stamp).
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2

from terrain_som.core.features import FeatureGrid
from terrain_som.core.features.cloud import to_array
from terrain_som.core.features.placement import CloudPlacer, Placement, PlaceOutcome
from terrain_som.core.geometry import pose_matrix_xyz_rpy
from terrain_som.ros import topics
from terrain_som.ros.conversions import ConversionError, stamp_to_seconds
from terrain_som.ros.nodes.base import TerrainSomNode, run_node
from terrain_som.ros.params import grid_geometry
from terrain_som.ros.pointcloud import array_to_pointcloud2, cloud_xyz_rgb


class FeatureNode(TerrainSomNode):
    """Integrates RGB-D clouds into the feature grid and publishes the cell features."""

    NODE_NAME = 'feature_node'

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        p = self.params
        self.map_frame = p['map_frame']
        self.grid = FeatureGrid.from_geometry(grid_geometry(p), p['min_points'])
        self.placer = CloudPlacer(
            self.map_frame,
            pose_matrix_xyz_rpy(
                (p['camera_x'], p['camera_y'], p['camera_z']),
                (p['camera_roll'], p['camera_pitch'], p['camera_yaw']),
            ),
            p['odom_buffer'],
        )
        self._dirty = False
        self._data_stamp = None  # header stamp of the newest cloud integrated
        self.pub = self.publisher(PointCloud2, topics.FEATURES, topics.reliable_qos(5))
        self.subscribe(
            PointCloud2,
            topics.CAMERA_POINTS,
            self.on_cloud,
            topics.sensor_qos(p['cloud_queue_depth'], p['cloud_reliability']),
        )
        self.subscribe(
            Odometry, topics.ODOM, self.on_odom, topics.stream_qos(p['input_reliability'])
        )
        self.periodic(1.0 / p['publish_rate'], self.publish, rate_param='publish_rate')
        self.set_status(DiagnosticStatus.OK, 'waiting for clouds')

    def on_odom(self, msg: Odometry) -> None:
        pp, q = msg.pose.pose.position, msg.pose.pose.orientation
        accepted, ready = self.placer.add_odometry(
            stamp_to_seconds(msg.header.stamp), (pp.x, pp.y, pp.z), (q.x, q.y, q.z, q.w)
        )
        if not accepted:
            self.warn_throttled('odom.invalid', 'odometry with NaN/inf pose or zero quaternion')
            return
        self.accept('odom')
        for cloud, placement in ready:
            self.integrate(cloud, placement)

    def on_cloud(self, msg: PointCloud2) -> None:
        placement = self.placer.place(stamp_to_seconds(msg.header.stamp), msg.header.frame_id, msg)
        if placement.stale is not None:
            self.warn_throttled('cloud.stale', 'cloud dropped: newer ones wait for odometry')
        if placement.outcome is not PlaceOutcome.WAITING:
            self.integrate(msg, placement)

    def integrate(self, msg: PointCloud2, placement: Placement) -> None:
        """Convert and integrate one placed cloud (every outcome is counted).

        One fused pass (FeatureGrid.integrate_cloud) filters invalid points (NaN, or exactly
        (0, 0, 0)) and points closer than min_range or beyond max_range from the camera,
        transforms into the map frame and accumulates shape and CIELAB statistics.  Any
        driver layout of :func:`~terrain_som.ros.pointcloud.cloud_xyz_rgb` is read.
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
        if placement.outcome is not PlaceOutcome.PLACED:
            why = (
                'no odometry yet'
                if placement.outcome is PlaceOutcome.NO_ODOMETRY
                else 'stamp outside odometry buffer'
            )
            t = stamp_to_seconds(msg.header.stamp)
            self.warn_throttled('cloud.unplaced', f'cloud at t={t:.3f} s dropped: {why}')
            return
        in_map = msg.header.frame_id == self.map_frame
        accepted = self.grid.integrate_cloud(
            xyz,
            rgb,
            transform=placement.transform,
            max_range=math.inf if in_map else self.params['max_range'],
            min_range=0.0 if in_map else self.params['min_range'],
        )
        if accepted == 0:
            self.warn_throttled('cloud.empty', 'cloud with no valid point in range')
            return
        self.counters['cloud.integrated'] += 1
        self.accept('cloud')
        self._dirty = True
        t = stamp_to_seconds(msg.header.stamp)
        if self._data_stamp is None or t > stamp_to_seconds(self._data_stamp):
            self._data_stamp = msg.header.stamp

    def publish(self) -> None:
        if not self._dirty:
            return
        self._dirty = False
        arr = to_array(self.grid.descriptors(radius=self.params['support_radius']))
        self.pub.publish(
            array_to_pointcloud2(arr, frame_id=self.map_frame, stamp=self._data_stamp)
        )
        self.counters['features.published'] += 1
        self.set_status(DiagnosticStatus.OK, f'{len(arr)} cells with features')

    def diagnostic_values(self) -> dict:
        return {f'grid.{k}': v for k, v in getattr(self.grid, 'counters', {}).items()}


def main(args: list[str] | None = None) -> int:
    """Run feature_node alone (``ros2 run terrain_som feature_node``)."""
    return run_node(FeatureNode, args)
