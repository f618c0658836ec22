"""learner_node: pairs gait-cycle costs with the features of the walked cells and learns the SOM.

Subscribes /terrain_som/features (the latest features of every cell), /odom (the robot's
footprint position in the map frame) and /terrain_som/gait_costs.  The stamp order of
the three streams (:mod:`terrain_som.core.learning.ordering`: a gait cost waits for the
poses of its window, a features message is dated by its header stamp), the pairing, the
incremental and background learning and the durable state are the core's
(:class:`terrain_som.core.learning.OnlineLearner`): this node converts messages, ticks the
ordering's arrival clock (bounded waits, ``pairing_wait``) and publishes
/terrain_som/model (transient local) whenever the model changes.
"""

from __future__ import annotations

import logging
import math
import os
import time

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32MultiArray

from terrain_som.core.features.cloud import from_array
from terrain_som.core.learning import CycleOutcome, OnlineLearner, PoseOutcome
from terrain_som.core.learning.pairing import MAX_POSITION_M
from terrain_som.ros import topics
from terrain_som.ros.conversions import ConversionError, array_to_multiarray, stamp_to_seconds
from terrain_som.ros.nodes.base import TerrainSomNode, run_node
from terrain_som.ros.params import grid_geometry
from terrain_som.ros.pointcloud import pointcloud2_to_array

#: Python loggers of the core whose records go to the node's ROS log (the trail reports
#: damage it repaired at start-up, the learner its refits).
CORE_LOGGERS = ('terrain_som.core.learning',)
#: Period of the ordering's arrival clock [s] (bounded waits of the pairing).
TICK_S = 0.5


class _RosLogHandler(logging.Handler):
    """Forward the core's Python logging records to the node's ROS logger."""

    def __init__(self, ros_logger) -> None:
        super().__init__()
        self.ros_logger = ros_logger

    def emit(self, record: logging.LogRecord) -> None:
        msg = self.format(record)
        if record.levelno >= logging.ERROR:
            self.ros_logger.error(msg)
        elif record.levelno >= logging.WARNING:
            self.ros_logger.warning(msg)
        else:
            self.ros_logger.info(msg)


def model_message(som) -> Float32MultiArray:
    """Prototypes of a SOM as the /terrain_som/model array (rows, cols, dim)."""
    protos = som.prototypes.reshape(som.rows, som.cols, som.dim)
    return array_to_multiarray(protos.astype('float32'), labels=list(topics.MODEL_DIM_LABELS))


class LearnerNode(TerrainSomNode):
    """Online SOM learner with a durable trail and model under state_dir."""

    NODE_NAME = 'learner_node'

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        p = self.params
        self.geometry = grid_geometry(p)
        self._log_handler = _RosLogHandler(self.get_logger())
        for name in CORE_LOGGERS:
            logging.getLogger(name).addHandler(self._log_handler)
            logging.getLogger(name).setLevel(logging.INFO)
        state_dir = os.path.expanduser(p['state_dir'])
        self.get_logger().info(
            f'state directory: {state_dir} (first start compiles the '
            'SOM kernels with numba and caches them)'
        )
        self.learner = OnlineLearner(
            state_dir,
            rows=p['rows'],
            cols=p['cols'],
            k=p['k'],
            gain=p['gain'],
            learning_rate=p['learning_rate'],
            gain_decay=p['gain_decay'],
            epochs=p['epochs'],
            min_samples=p['min_samples'],
            retrain_every=p['retrain_every'],
            seed=p['seed'],
            footprint_radius=p['footprint_radius'],
            max_cells_per_cycle=p['max_cells_per_cycle'],
            geometry=self.geometry,
            pairing_wait=p['pairing_wait'],
        )
        self._published_version = -1
        self.pub = self.publisher(Float32MultiArray, topics.MODEL, topics.latched_qos())
        self.subscribe(PointCloud2, topics.FEATURES, self.on_features, topics.reliable_qos(5))
        self.subscribe(
            Odometry, topics.ODOM, self.on_odom, topics.stream_qos(p['input_reliability'])
        )
        self.subscribe(Vector3Stamped, topics.GAIT_COSTS, self.on_gait_costs, topics.stream_qos())
        self.periodic(0.5, self.publish_model)
        self.periodic(TICK_S, self.tick)
        self.publish_model()

    def on_features(self, msg: PointCloud2) -> None:
        try:
            arr = pointcloud2_to_array(msg)
            fs = from_array(arr, self.geometry)
        except (ConversionError, ValueError) as exc:
            self.warn_throttled('features.malformed', f'features cloud dropped: {exc}')
            return
        paired = self.learner.submit_features(fs, stamp_to_seconds(msg.header.stamp))
        self.accept('features')
        self.stored(paired)

    def on_odom(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        t = stamp_to_seconds(msg.header.stamp)
        paired = self.learner.submit_pose(t, float(p.x), float(p.y))
        outcome = paired.outcome
        if outcome is PoseOutcome.INVALID:
            self.warn_throttled(
                'odom.invalid',
                f'odometry with NaN/inf position or beyond {MAX_POSITION_M:g} m dropped',
            )
        elif outcome is PoseOutcome.NOT_NEWER:
            self.counters['odom.not_newer'] += 1  # stamp not after the last pose
        else:
            if outcome is PoseOutcome.TIME_RESET:
                self.warn_throttled(
                    'odom.time_reset',
                    f'odometry time jumped back to {t:.3f} s: pairing state reset',
                )
            self.accept('odom')
        self.stored(paired)

    def on_gait_costs(self, msg: Vector3Stamped) -> None:
        end = stamp_to_seconds(msg.header.stamp)
        c = msg.vector
        costs = (float(c.x), float(c.y), float(c.z))
        if not all(map(math.isfinite, costs)):
            self.warn_throttled('gait_costs.invalid', f'gait costs {costs} not finite: dropped')
            return
        paired = self.learner.submit_gait_cycle(end - self.params['window_length'], end, *costs)
        self.accept('gait_costs')
        self.stored(paired)

    def tick(self) -> None:
        """Advance the pairing's arrival clock (cycles that waited too long are paired)."""
        self.stored(self.learner.tick(TICK_S))

    def stored(self, cycles) -> None:
        """Count and log the gait cycles the learner paired and stored; publish the model."""
        for c in cycles:
            self.counters['descriptors.stored'] += len(c.X)
            self.counters[f'gait_costs.{c.outcome.value}'] += 1
            short = (
                ' (the poses stopped before its end)'
                if c.outcome is CycleOutcome.SHORT_OF_POSES
                else ''
            )
            self.get_logger().info(
                f'gait cycle at t={c.end:.1f} s: stored {len(c.X)} descriptors{short}, '
                f'{self.learner.n_samples} in the trail'
            )
        if cycles:
            self.publish_model()

    def publish_model(self) -> None:
        som = self.learner.model
        if som is None or not getattr(som, 'is_fitted', False):
            return
        if self.learner.version == self._published_version:
            return
        self._published_version = self.learner.version
        self.pub.publish(model_message(som))
        self.counters['model.published'] += 1
        self.set_status(DiagnosticStatus.OK, f'{self.learner.n_samples} samples learned')

    def diagnostic_values(self) -> dict:
        saved = self.learner.counters.get('last_save_time', math.nan)
        return {
            'learner.samples': self.learner.n_samples,
            'learner.last_save_age_s': f'{time.time() - saved:.3f}',
            **{f'learner.{k}': v for k, v in getattr(self.learner, 'counters', {}).items()},
        }

    def close(self) -> None:
        """Pair what still waits, join the background refit, save (called on shutdown)."""
        self.stored(self.learner.flush_inputs())
        self.learner.close()
        for name in CORE_LOGGERS:
            logging.getLogger(name).removeHandler(self._log_handler)


def main(args: list[str] | None = None) -> int:
    """Run learner_node alone (``ros2 run terrain_som learner_node``)."""
    return run_node(LearnerNode, args)
