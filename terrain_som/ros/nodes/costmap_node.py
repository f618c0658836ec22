"""costmap_node: the SOM's predicted cost and terrain type of every seen cell, as grids.

Subscribes /terrain_som/features, /terrain_som/model and /terrain_som/model_info (or the
fleet's: parameter model_topic) and /odom;
re-predicts at publish_rate when one changed (:class:`terrain_som.core.costmap_window.TerrainMap`)
and publishes, transient local, /terrain_som/costmap and /terrain_som/terrain_types
(nav_msgs/OccupancyGrid, the map frame) and /terrain_som/terrain_types_legend
(visualization_msgs/MarkerArray).  See docs/design/nodes.md.
"""

from __future__ import annotations

import json
import math

import numpy as np
from nav_msgs.msg import OccupancyGrid, Odometry
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32MultiArray, String
from visualization_msgs.msg import MarkerArray

from terrain_som.core.costmap import CostScale, PredictionSettings
from terrain_som.core.costmap_window import ModelOutcome, TerrainMap
from terrain_som.ros import topics
from terrain_som.ros.conversions import (
    ConversionError,
    array_to_occupancy_grid,
    data_checksum,
    multiarray_to_array,
)
from terrain_som.ros.markers import terrain_type_markers
from terrain_som.ros.nodes.base import TerrainSomNode, run_node
from terrain_som.ros.nodes.health import OK, WARN
from terrain_som.ros.params import grid_geometry, recentre_margin
from terrain_som.ros.pointcloud import pointcloud2_to_array


class CostmapNode(TerrainSomNode):
    """Predicts the planning cost and terrain type of the grid's cells with the latest model."""

    NODE_NAME = 'costmap_node'

    def setup(self) -> None:
        p = self.params
        self.map = TerrainMap(
            grid_geometry(p), recentre_margin(p), self._settings(), p['descriptor']
        )
        self.last_grid = None
        self.last_products = None
        self.pub = self.publisher(OccupancyGrid, topics.COSTMAP, topics.latched_qos())
        self.types_pub = self.publisher(OccupancyGrid, topics.TERRAIN_TYPES, topics.latched_qos())
        self.legend_pub = self.publisher(
            MarkerArray, topics.TERRAIN_TYPES_LEGEND, topics.latched_qos()
        )
        self.subscribe(PointCloud2, topics.FEATURES, self.on_features, topics.reliable_qos(5))
        model = p['model_topic']  # this robot's learner's or the fleet's (/fleet/...)
        self.subscribe(Float32MultiArray, model, self.on_model, topics.latched_qos())
        self.subscribe(String, model + '_info', self.on_model_info, topics.latched_qos())
        self.subscribe_odometry(topics.pose_qos(p['input_reliability']))
        self.periodic(1.0 / p['publish_rate'], self.update, rate_param='publish_rate')
        self.watch_inputs('features', 'model', 'odom')
        self.set_status(WARN, 'waiting for features and a model')

    def _settings(self) -> PredictionSettings:
        """Prediction settings of the parameters now (they may change at run time)."""
        p = self.params
        return PredictionSettings(
            k=p['k'],
            weights=(p['weight_c1'], p['weight_c2'], p['weight_c3']),
            novelty_threshold=p['novelty_threshold'] or None,
            novelty_policy=p['novelty_policy'],
            scale=CostScale(p['cost_min'], p['cost_max'], p['occupancy_max']),
            lethal_cost=p['lethal_cost'] or None,
            smoothing_radius=p['smoothing_radius'],
        )

    @property
    def geometry(self):
        """The grid now (it follows the robot)."""
        return self.map.geometry

    def on_features(self, msg: PointCloud2) -> None:
        try:
            self.map.observe_features(pointcloud2_to_array(msg))
        except (ConversionError, ValueError) as exc:
            self.warn_throttled('features.malformed', f'features cloud dropped: {exc}')
            return
        self.accept('features')

    def on_model(self, msg: Float32MultiArray) -> None:
        try:
            arr = multiarray_to_array(msg)
        except (ConversionError, ValueError) as exc:
            self.warn_throttled('model.malformed', f'model dropped: {exc}')
            return
        if self.map.observe_model(arr, data_checksum(msg)) is not ModelOutcome.ACCEPTED:
            self.warn_throttled(
                'model.malformed',
                f'model dropped: expected finite (rows, cols, {self.map.profile.dim}) '
                f'(descriptor {self.map.profile.name!r}), got shape {arr.shape}',
            )
            return
        self.accept('model')

    def on_model_info(self, msg: String) -> None:
        try:
            info = json.loads(msg.data)
        except ValueError as exc:
            self.warn_throttled('model_info.malformed', f'model_info dropped: {exc}')
            return
        outcome = self.map.observe_model_info(info if isinstance(info, dict) else {})
        if outcome is ModelOutcome.MALFORMED:
            self.warn_throttled(
                'model_info.malformed',
                'model_info without usable types'
                + (' or scaler' if self.map.profile.scaled else ''),
            )
            return
        if outcome is ModelOutcome.OTHER_MODEL:
            self.counters['model_info.other_model'] += 1  # its model comes next
        self.accept('model_info')

    def on_odom(self, msg: Odometry) -> None:
        if not self.odometry_frames_ok(msg):
            return
        pp = msg.pose.pose.position
        if not (math.isfinite(pp.x) and math.isfinite(pp.y)):
            self.warn_throttled('odom.invalid', 'odometry with NaN/inf position dropped')
            return
        if self.map.observe_pose(pp.x, pp.y):
            self.counters['grid.moves'] += 1
        self.accept('odom')

    def update(self) -> None:
        self.map.configure(self._settings())
        if not self.map.dirty:
            return
        products = self.map.update()
        if products is None:
            return
        self.last_products, self.last_grid = products, products.grid
        frame, stamp = self.params['map_frame'], self.get_clock().now().to_msg()
        geo = products.geometry
        self.pub.publish(
            array_to_occupancy_grid(products.occupancy, geo.resolution, geo.origin, frame, stamp)
        )
        self.counters['costmap.published'] += 1
        if products.types is not None:
            self.types_pub.publish(
                array_to_occupancy_grid(products.types, geo.resolution, geo.origin, frame, stamp)
            )
            if self.transport.has_readers(self.legend_pub):  # thousands of Points: lazily
                self.legend_pub.publish(
                    terrain_type_markers(products.types, geo, products.legend, frame, stamp)
                )
            self.counters['terrain_types.published'] += 1
        known = int(np.isfinite(products.grid.cost).sum())
        self.set_status(OK, f'{known} cells with a predicted cost')


def main(args: list[str] | None = None) -> int:
    """Run costmap_node alone (``ros2 run terrain_som costmap_node``)."""
    return run_node(CostmapNode, args)
