"""costmap_node: the SOM's predicted cost of every seen cell as a nav_msgs/OccupancyGrid.

Subscribes /terrain_som/features and /terrain_som/model; re-predicts at publish_rate when
either changed (the core: :func:`terrain_som.core.costmap.predict_cost_grid`) and publishes
/terrain_som/costmap (transient local, reliable, depth 1) with value =
round(100 (cost - cost_min) / (cost_max - cost_min)) clipped to 0..100, -1 unknown.
"""

from __future__ import annotations

import numpy as np
from nav_msgs.msg import OccupancyGrid
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32MultiArray

from terrain_som.core.costmap import CostScale, predict_cost_grid
from terrain_som.core.descriptor import DIM
from terrain_som.core.features import FeatureSet
from terrain_som.core.features.cloud import feature_image, from_array
from terrain_som.ros import topics
from terrain_som.ros.conversions import (
    ConversionError,
    array_to_occupancy_grid,
    multiarray_to_array,
)
from terrain_som.ros.nodes.base import OK, WARN, TerrainSomNode, run_node
from terrain_som.ros.params import grid_geometry
from terrain_som.ros.pointcloud import pointcloud2_to_array


class CostmapNode(TerrainSomNode):
    """Predicts the planning cost of the feature grid's cells with the latest model."""

    NODE_NAME = 'costmap_node'

    def setup(self) -> None:
        self.geometry = grid_geometry(self.params)
        self.features: FeatureSet | None = None
        self.prototypes: np.ndarray | None = None
        self._dirty = False
        self.last_grid = None
        self.pub = self.publisher(OccupancyGrid, topics.COSTMAP, topics.latched_qos())
        self.subscribe(PointCloud2, topics.FEATURES, self.on_features, topics.reliable_qos(5))
        self.subscribe(Float32MultiArray, topics.MODEL, self.on_model, topics.latched_qos())
        self.periodic(1.0 / self.params['publish_rate'], self.update, rate_param='publish_rate')
        self.watch_inputs('features', 'model')
        self.set_status(WARN, 'waiting for features and a model')

    def apply_parameters(self, changed: dict) -> None:
        self._dirty = True  # every prediction parameter is read at the next update

    def on_features(self, msg: PointCloud2) -> None:
        try:
            self.features = from_array(pointcloud2_to_array(msg), self.geometry)
        except (ConversionError, ValueError) as exc:
            self.warn_throttled('features.malformed', f'features cloud dropped: {exc}')
            return
        self.accept('features')
        self._dirty = True

    def on_model(self, msg: Float32MultiArray) -> None:
        try:
            arr = multiarray_to_array(msg)
        except (ConversionError, ValueError) as exc:
            self.warn_throttled('model.malformed', f'model dropped: {exc}')
            return
        if arr.ndim != 3 or arr.shape[2] != DIM or arr.size == 0 or not np.isfinite(arr).all():
            self.warn_throttled(
                'model.malformed',
                f'model dropped: expected finite (rows, cols, {DIM}), got shape {arr.shape}',
            )
            return
        self.prototypes = arr.reshape(-1, DIM).astype(np.float64)
        self.accept('model')
        self._dirty = True

    def update(self) -> None:
        if not self._dirty or self.features is None or self.prototypes is None:
            return
        self._dirty = False
        p = self.params
        scale = CostScale(p['cost_min'], p['cost_max'])
        grid = predict_cost_grid(
            feature_image(self.features, self.geometry),
            self.prototypes,
            k=min(p['k'], len(self.prototypes)),
            weights=(p['weight_c1'], p['weight_c2'], p['weight_c3']),
            novelty_threshold=p['novelty_threshold'] or None,
            novelty_policy=p['novelty_policy'],
            scale=scale,
        )
        self.last_grid = grid
        msg = array_to_occupancy_grid(
            grid.occupancy(scale),
            self.geometry.resolution,
            self.geometry.origin,
            frame_id=p['map_frame'],
            stamp=self.get_clock().now().to_msg(),
        )
        self.pub.publish(msg)
        self.counters['costmap.published'] += 1
        known = int(np.isfinite(grid.cost).sum())
        self.set_status(OK, f'{known} cells with a predicted cost')


def main(args: list[str] | None = None) -> int:
    """Run costmap_node alone (``ros2 run terrain_som costmap_node``)."""
    return run_node(CostmapNode, args)
