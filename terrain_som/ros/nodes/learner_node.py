"""learner_node: pairs gait-cycle costs with the features of the walked cells and learns the SOM.

Subscribes /terrain_som/features, /odom and /terrain_som/gait_costs; ordering, pairing,
learning and the durable state are the core's (:class:`terrain_som.core.learning.OnlineLearner`).
Publishes, transient local, /terrain_som/model, /terrain_som/model_info (JSON),
/terrain_som/umatrix (32FC1) and /terrain_som/umatrix_types (8UC1), rows x cols; every
stored sample on /terrain_som/samples, again from a seq on /terrain_som/samples_since
(the fleet, docs/design/fleet.md).  See docs/design/nodes.md and docs/design/learner.md.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import Float32MultiArray, String, UInt64
from std_srvs.srv import SetBool, Trigger

from terrain_som.core.features.cloud import from_array
from terrain_som.core.learning import CycleOutcome, OnlineLearner, PoseOutcome
from terrain_som.core.learning.pairing import MAX_POSITION_M
from terrain_som.core.learning.state import log_owner
from terrain_som.core.som.settings import SomSettings
from terrain_som.ros import topics
from terrain_som.ros.conversions import (
    ConversionError,
    array_to_image,
    array_to_multiarray,
    data_checksum,
    stamp_to_seconds,
)
from terrain_som.ros.nodes.base import TerrainSomNode, run_node
from terrain_som.ros.nodes.health import ERROR, OK
from terrain_som.ros.params import grid_geometry, recentre_margin
from terrain_som.ros.pointcloud import pointcloud2_to_array
from terrain_som.ros.samples import BATCH, MAX_BATCHES, encode_samples

#: Python loggers of the core whose records go to the node's ROS log (the trail reports
#: damage it repaired at start-up, the learner its refits).
CORE_LOGGERS = ('terrain_som.core.learning',)
#: Period of the ordering's arrival clock [s] (bounded waits of the pairing).
TICK_S = 0.5


#: Node parameter -> OnlineLearner.set_pairing keyword (changeable at run time).
PAIRING = {
    'footprint_radius': 'footprint_radius',
    'max_cells_per_cycle': 'max_cells_per_cycle',
    'pairing_wait': 'wait_s',
}


class RosLogHandler(logging.Handler):
    """Forward the core's Python logging records to the node's ROS logger.

    ``owner``: forward only records of that learner (and those of no learner), so that
    several learner nodes in one process each log their own.
    """

    def __init__(self, ros_logger, owner: str | None = None) -> None:
        super().__init__()
        self.ros_logger = ros_logger
        self.owner = owner

    def emit(self, record: logging.LogRecord) -> None:
        owner = getattr(record, 'owner', None)
        if owner is not None and self.owner is not None and owner != self.owner:
            return  # another learner's
        msg = self.format(record)
        if record.levelno >= logging.ERROR:
            self.ros_logger.error(msg)
        elif record.levelno >= logging.WARNING:
            self.ros_logger.warning(msg)
        else:
            self.ros_logger.info(msg)


def model_message(som) -> Float32MultiArray:
    """Prototypes of a SOM as the /terrain_som/model array (rows, cols, dim).

    In descriptor units: a scaled SOM's ``raw_prototypes`` (its scaler goes in model_info).
    """
    protos = som.raw_prototypes.reshape(som.rows, som.cols, -1)
    return array_to_multiarray(protos.astype('float32'), labels=list(topics.MODEL_DIM_LABELS))


def model_info_message(info: dict, model: Float32MultiArray, stamp: float) -> String:
    """Build the /terrain_som/model_info JSON of a model message.

    The core's description (:meth:`OnlineLearner.model_info`: version, samples, refit
    point, lattice, fields and units, last refit, terrain types) plus ``format``,
    ``layout`` (the model's dimension labels and sizes), ``checksum`` (CRC-32 of the
    model message's data bytes: a consumer checks that this describes the model it has)
    and ``stamp`` [s] (node clock).
    """
    doc = {
        'format': topics.MODEL_INFO_FORMAT,
        **info,
        'layout': [{'label': d.label, 'size': int(d.size)} for d in model.layout.dim],
        'checksum': data_checksum(model),
        'stamp': round(float(stamp), 6),
    }
    return String(data=json.dumps(doc, sort_keys=True))


class ModelOutputs:
    """A model's four latched outputs (a learner's or the fleet's, in the node's namespace).

    terrain_som/model, model_info, umatrix and umatrix_types, in the layouts a costmap node
    reads (:func:`model_message`, :func:`model_info_message`).
    """

    def __init__(self, node) -> None:
        self.node = node
        self.model = node.publisher(Float32MultiArray, topics.MODEL, topics.latched_qos())
        self.info = node.publisher(String, topics.MODEL_INFO, topics.latched_qos())
        self.umatrix = node.publisher(Image, topics.UMATRIX, topics.latched_qos())
        self.types = node.publisher(Image, topics.UMATRIX_TYPES, topics.latched_qos())

    def publish(self, som, info: dict) -> None:
        """Publish a fitted SOM and its model_info (``info``), stamped now, in map_frame."""
        msg = model_message(som)
        now = self.node.get_clock().now()
        self.model.publish(msg)
        self.info.publish(model_info_message(info, msg, now.nanoseconds * 1e-9))
        frame, stamp = self.node.params['map_frame'], now.to_msg()
        self.umatrix.publish(array_to_image(som.umatrix(), '32FC1', frame, stamp))
        types = info['terrain_types']
        if types is not None:
            labels = np.asarray(types['prototype_types']).reshape(som.rows, som.cols)
            self.types.publish(array_to_image(labels, '8UC1', frame, stamp))
        self.node.counters['model.published'] += 1


class LearnerNode(TerrainSomNode):
    """Online SOM learner with a durable trail and model under state_dir."""

    NODE_NAME = 'learner_node'

    def __init__(self, bus=None, refit_inline: bool = False, **kwargs) -> None:
        # refit_inline: refits in the callback that makes them due, not on a thread; for
        # several learners in one process, whose refit threads would fight for the GIL
        self.refit_inline = bool(refit_inline)
        super().__init__(bus, **kwargs)

    def setup(self) -> None:
        p = self.params
        self.geometry = grid_geometry(p)
        self._log_handler = RosLogHandler(self.get_logger(), log_owner(p['state_dir']))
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
            SomSettings.from_mapping(p),
            k=p['k'],
            footprint_radius=p['footprint_radius'],
            max_cells_per_cycle=p['max_cells_per_cycle'],
            geometry=self.geometry,
            pairing_wait=p['pairing_wait'],
            features_by_stamp=p['features_by_stamp'],
            profile=p['descriptor'],
            recentre_margin=recentre_margin(p),
            every_refit_point=self.bus is not None,  # in-process replay: same refits each run
            background=not self.refit_inline,
        )
        self._published_version = -1
        self.outputs = ModelOutputs(self)
        self.samples_pub = self.publisher(PointCloud2, topics.SAMPLES, topics.samples_qos())
        self._shared = self.learner.n_samples  # samples published (earlier: samples_since)
        self.subscribe(UInt64, topics.SAMPLES_SINCE, self.on_samples_since, topics.reliable_qos())
        self.subscribe(PointCloud2, topics.FEATURES, self.on_features, topics.reliable_qos(5))
        self.subscribe_odometry(topics.input_qos(p['input_reliability']))
        self.subscribe(Vector3Stamped, topics.GAIT_COSTS, self.on_gait_costs, topics.stream_qos())
        self.periodic(0.5, self.publish_model)
        self.periodic(TICK_S, self.tick, steady=True)  # arrival time: wall, not /clock
        self.service(SetBool, '~/set_learning', self.on_set_learning)
        self.service(Trigger, '~/save', self.on_save)
        self.service(Trigger, '~/reset', self.on_reset)
        self.watch_inputs('features', 'odom', 'gait_costs')

    def activated(self) -> None:
        self.publish_model()

    def teardown(self) -> None:
        """Pair and store what still waits, join the background refit, save the model."""
        self.stored(self.learner.flush_inputs(), publish=False)
        self.learner.close()
        for name in CORE_LOGGERS:
            logging.getLogger(name).removeHandler(self._log_handler)

    def apply_parameters(self, changed: dict) -> None:
        if 'k' in changed:
            self.learner.k = int(changed['k'])
        pairing = {PAIRING[n]: v for n, v in changed.items() if n in PAIRING}
        if pairing:
            self.learner.set_pairing(**pairing)

    def effective(self, name: str):
        if name == 'k':
            return self.learner.k
        if name in PAIRING:
            return self.learner.pairing_settings()[PAIRING[name]]
        return super().effective(name)

    # -- services ----------------------------------------------------------------------
    def on_set_learning(self, request: SetBool.Request, response: SetBool.Response):
        """``~/set_learning``: false pauses storing, true resumes (the core's rule).

        Once this has answered false nothing is stored until true
        (:meth:`OnlineLearner.set_learning`): gait cycles still waiting for their poses
        are discarded at the pause (``gait_costs.paused_waiting``), those received while
        paused on receipt (``gait_costs.paused``).
        """
        discarded = self.learner.set_learning(bool(request.data))
        self.counters['gait_costs.paused_waiting'] += discarded
        response.success = True
        response.message = (
            'learning '
            + ('resumed' if request.data else 'paused')
            + f'; {self.learner.n_samples} descriptors in the trail'
            + (f'; {discarded} gait cycles waiting for poses discarded' if discarded else '')
        )
        self._report_status()
        return response

    def on_save(self, request: Trigger.Request, response: Trigger.Response):
        """``~/save``: make the model durable now (the trail always is); say where."""
        if not self._answer(
            response,
            self.learner.save,
            'saving failed',
            lambda where: (
                f'saved {self.learner.n_samples} descriptors: trail and model in {where}'
            ),
        ):
            self.set_status(ERROR, response.message)
        return response

    def on_reset(self, request: Trigger.Request, response: Trigger.Response):
        """``~/reset``: move the state aside (timestamped, nothing deleted), start empty."""
        if self._answer(
            response,
            self.learner.reset,
            'reset failed',
            lambda aside: f'previous state moved to {aside}; learning starts empty',
        ):
            self._published_version = -1
            self._shared = 0  # the trail starts again at seq 0
            self.get_logger().info(response.message)
        return response

    @staticmethod
    def _answer(response, act, failed: str, done) -> bool:
        """Answer a Trigger with ``done(act())``, or ``'<failed>: <error>'`` on an OSError."""
        try:
            result = act()
        except OSError as exc:
            response.success, response.message = False, f'{failed}: {exc}'
            return False
        response.success, response.message = True, done(result)
        return True

    def on_features(self, msg: PointCloud2) -> None:
        try:
            arr = pointcloud2_to_array(msg)
            fs = from_array(arr, self.learner.geometry)  # the pairing grid follows the robot
        except (ConversionError, ValueError) as exc:
            self.warn_throttled('features.malformed', f'features cloud dropped: {exc}')
            return
        paired = self.learner.submit_features(fs, stamp_to_seconds(msg.header.stamp))
        self.accept('features')
        self.stored(paired)

    def on_odom(self, msg: Odometry) -> None:
        if not self.odometry_frames_ok(msg):
            return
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
        if paired.outcome == 'paused':
            self.counters['gait_costs.paused'] += 1  # set_learning(false): discarded
            return
        self.stored(paired)

    def tick(self) -> None:
        """Advance the pairing's arrival clock (cycles that waited too long are paired)."""
        self.stored(self.learner.tick(TICK_S))

    def stored(self, cycles, publish: bool = True) -> None:
        """Count and log the gait cycles the learner paired and stored; publish the model."""
        for c in cycles:
            if c.not_stored == 'paused':  # not expected: the pause discards waiting cycles
                self.counters['gait_costs.paused_waiting'] += 1
                continue
            if c.not_stored is not None:  # nothing acknowledged: the cycle is lost
                self.counters['gait_costs.store_failed'] += 1
                message = f'storing gait cycle descriptors failed: {c.not_stored}'
                self.set_status(ERROR, message)
                self.get_logger().error(message)
                continue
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
        if cycles and publish:
            self.share_samples()
            self.publish_model()

    # -- the fleet's samples -------------------------------------------------------------
    def share_samples(self) -> None:
        """Publish the samples stored since the last call on terrain_som/samples."""
        n = self.learner.n_samples
        if n > self._shared:
            first, self._shared = self._shared, n
            self._send_samples(first, n, 'samples.published')

    def on_samples_since(self, msg: UInt64) -> None:
        """``samples_since``: publish the stored samples from seq ``msg.data`` again.

        In batches of at most BATCH samples, MAX_BATCHES of them per request (the asker
        asks again from where it then is); a seq at or past the end gets the last sample,
        so that the asker learns it is up to date.
        """
        self.accept('samples_since')
        n = self.learner.n_samples
        if n == 0:
            return
        start = min(int(msg.data), n - 1)
        self._send_samples(start, min(n, start + BATCH * MAX_BATCHES), 'samples.resent')

    def _send_samples(self, start: int, stop: int, counter: str) -> None:
        stamp = self.get_clock().now().to_msg()
        profile = self.learner.profile
        for first in range(start, stop, BATCH):
            stamps, X = self.learner.trail(first, min(stop, first + BATCH))
            self.samples_pub.publish(encode_samples(profile, first, stamps, X, stamp))
            self.counters[counter] += len(stamps)

    def publish_model(self) -> None:
        som = self.learner.model
        if som is None or not som.is_fitted:
            return
        if self.learner.version == self._published_version:
            return
        self._published_version = self.learner.version
        self.outputs.publish(som, self.learner.model_info())
        self._report_status()

    def _report_status(self) -> None:
        if self.learner.save_error is not None:
            self.set_status(ERROR, f'saving the model failed: {self.learner.save_error}')
        else:
            self.set_status(
                OK,
                f'{self.learner.n_samples} samples learned'
                + ('' if self.learner.learning else ' (learning paused)'),
            )

    def diagnostic_values(self) -> dict:
        saved = self.learner.counters.get('last_save_time', math.nan)
        return {
            'learner.samples': self.learner.n_samples,
            'learner.learning': self.learner.learning,
            'learner.save_error': self.learner.save_error or '',
            'learner.last_save_age_s': f'{time.time() - saved:.3f}',
            **{f'learner.{k}': v for k, v in getattr(self.learner, 'counters', {}).items()},
        }


def main(args: list[str] | None = None) -> int:
    """Run learner_node alone (``ros2 run terrain_som learner_node``)."""
    return run_node(LearnerNode, args)
