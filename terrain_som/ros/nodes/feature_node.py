"""feature_node: RGB-D clouds -> per-cell shape and CIELAB features in the map frame.

Subscribes /camera/points (cloud_reliability, keep last cloud_queue_depth, by default 1:
the newest frame, DDS replaces stale ones) and /odom; places each cloud with the core's
:class:`terrain_som.core.features.placement.CloudPlacer` (the odometry pose interpolated
at the cloud's stamp and the static base_link -> camera extrinsic, parameters camera_*,
or as it is when its frame_id equals map_frame); keeps the per-cell statistics in a
:class:`terrain_som.core.features.FeatureGrid` that follows the robot's odometry
(:class:`terrain_som.core.grid.RollingWindow`, parameters rolling_window and
recentre_margin) and publishes /terrain_som/features (one
point per complete cell, layout :data:`terrain_som.core.descriptor.FEATURE_CLOUD_DTYPE`)
at publish_rate, stamped with the newest cloud stamp it holds (its data time: the learner
applies a features message to the poses after that stamp).
"""

from __future__ import annotations

import math

from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2

from terrain_som.core.features import FeatureGrid
from terrain_som.core.features.cloud import to_array
from terrain_som.core.features.placement import CloudPlacer, Placement, PlaceOutcome
from terrain_som.core.geometry import pose_matrix_xyz_rpy
from terrain_som.core.grid import RollingWindow
from terrain_som.ros import topics
from terrain_som.ros.conversions import ConversionError, stamp_to_seconds
from terrain_som.ros.nodes.base import OK, TerrainSomNode, run_node
from terrain_som.ros.params import grid_geometry, recentre_margin
from terrain_som.ros.pointcloud import array_to_pointcloud2, cloud_xyz_rgb
from terrain_som.ros.tf import tf_source

#: The static base_frame -> camera extrinsic (used when TF does not give it).
CAMERA_PARAMETERS = (
    'camera_x',
    'camera_y',
    'camera_z',
    'camera_roll',
    'camera_pitch',
    'camera_yaw',
)


class FeatureNode(TerrainSomNode):
    """Integrates RGB-D clouds into the feature grid and publishes the cell features."""

    NODE_NAME = 'feature_node'

    def setup(self) -> None:
        p = self.params
        self.map_frame = p['map_frame']
        self.grid = FeatureGrid.from_geometry(grid_geometry(p), p['min_points'])
        self.tf = tf_source(self)
        margin = recentre_margin(p)
        self.window = RollingWindow(self.grid.geometry, margin or 0.0, margin is not None)
        self.placer = CloudPlacer(
            self.map_frame,
            self._extrinsic(),
            p['odom_buffer'],
            base_frame=p['base_frame'],
            transforms=self.tf,
        )
        self._extrinsic_used = None
        self.get_logger().info(
            f'camera extrinsic: from TF ({self.tf.kind}) where it knows the cloud frame, else '
            'the camera_* parameters'
            if self.tf is not None
            else 'camera extrinsic: the camera_* parameters (no TF here: neither tf2_ros nor '
            'tf2_msgs can be imported)'
        )
        self._dirty = False
        self._data_stamp = None  # header stamp of the newest cloud integrated
        self.pub = self.publisher(PointCloud2, topics.FEATURES, topics.reliable_qos(5))
        self.subscribe(
            PointCloud2,
            topics.CAMERA_POINTS,
            self.on_cloud,
            topics.cloud_qos(p['cloud_queue_depth'], p['cloud_reliability']),
        )
        self.subscribe(
            Odometry, topics.ODOM, self.on_odom, topics.input_qos(p['input_reliability'])
        )
        self.periodic(1.0 / p['publish_rate'], self.publish, rate_param='publish_rate')
        self.watch_inputs('cloud', 'odom')

    def _extrinsic(self):
        """base_frame -> camera transform (4x4) of the camera_* parameters (noted as used)."""
        p = self.params
        self._camera = {k: p[k] for k in CAMERA_PARAMETERS}
        return pose_matrix_xyz_rpy(
            (p['camera_x'], p['camera_y'], p['camera_z']),
            (p['camera_roll'], p['camera_pitch'], p['camera_yaw']),
        )

    def apply_parameters(self, changed: dict) -> None:
        if 'min_points' in changed:
            self.grid.min_points = int(changed['min_points'])
        if 'odom_buffer' in changed:
            self.placer.poses.span = float(changed['odom_buffer'])
        if any(name.startswith('camera_') for name in changed):
            self.placer.base_T_sensor = self._extrinsic()

    def effective(self, name: str):
        if name == 'min_points':
            return self.grid.min_points
        if name == 'odom_buffer':
            return self.placer.poses.span
        if name in CAMERA_PARAMETERS:
            return self._camera[name]
        return super().effective(name)

    def on_odom(self, msg: Odometry) -> None:
        if not self.odometry_frames_ok(msg):
            return
        pp, q = msg.pose.pose.position, msg.pose.pose.orientation
        accepted, ready = self.placer.add_odometry(
            stamp_to_seconds(msg.header.stamp), (pp.x, pp.y, pp.z), (q.x, q.y, q.z, q.w)
        )
        if not accepted:
            self.warn_throttled('odom.invalid', 'odometry with NaN/inf pose or zero quaternion')
            return
        self.accept('odom')
        if self.window.update(pp.x, pp.y) is not None:
            self.grid.move_to(self.window.geometry)
            self._dirty = True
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
            why = {
                PlaceOutcome.NO_ODOMETRY: 'no odometry yet',
                PlaceOutcome.OUTSIDE_BUFFER: 'stamp outside odometry buffer',
            }.get(placement.outcome, f'no transform: {placement.extrinsic}')
            t = stamp_to_seconds(msg.header.stamp)
            self.warn_throttled('cloud.unplaced', f'cloud at t={t:.3f} s dropped: {why}')
            return
        if placement.extrinsic != self._extrinsic_used:
            self._extrinsic_used = placement.extrinsic
            self.get_logger().info(
                f'clouds of {msg.header.frame_id!r} placed with the extrinsic from '
                f'{placement.extrinsic}'
            )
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
        arr = to_array(
            self.grid.descriptors(radius=self.params['support_radius']), self.params['descriptor']
        )
        self.pub.publish(
            array_to_pointcloud2(arr, frame_id=self.map_frame, stamp=self._data_stamp)
        )
        self.counters['features.published'] += 1
        self.set_status(OK, f'{len(arr)} cells with features')

    def diagnostic_values(self) -> dict:
        return {f'grid.{k}': v for k, v in getattr(self.grid, 'counters', {}).items()}


def main(args: list[str] | None = None) -> int:
    """Run feature_node alone (``ros2 run terrain_som feature_node``)."""
    return run_node(FeatureNode, args)
