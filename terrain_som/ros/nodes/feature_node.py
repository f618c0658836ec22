"""feature_node: RGB-D clouds -> per-cell shape and CIELAB features in the map frame.

Subscribes /camera/points and /odom; places each cloud with the odometry pose at its stamp
and the base_link -> camera extrinsic (:class:`terrain_som.core.features.placement.CloudPlacer`),
keeps per-cell statistics in a grid that follows the robot and publishes
/terrain_som/features (one point per complete cell) at publish_rate.  Over DDS clouds are
serialized bytes integrated in a worker thread (newest frame only); on the in-process bus
they are integrated in the callback.  See docs/design/nodes.md.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2

from terrain_som.core.features.cloud import to_array
from terrain_som.core.features.feature_map import FeatureMap
from terrain_som.core.features.placement import CloudPlacer, Placement, PlaceOutcome
from terrain_som.core.frame_rate import FrameLossCheck, StampThrottle
from terrain_som.core.poses import pose_matrix_xyz_rpy
from terrain_som.ros import topics
from terrain_som.ros.conversions import ConversionError, stamp_to_seconds
from terrain_som.ros.nodes.base import TerrainSomNode, run_node
from terrain_som.ros.nodes.health import OK, WARN
from terrain_som.ros.params import grid_geometry, recentre_margin
from terrain_som.ros.pointcloud import (
    array_to_pointcloud2,
    check_cloud,
    cloud_xyz_rgb,
    serialized_cloud,
    serialized_cloud_header,
)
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

#: A frame-loss warning is kept this long [s, node clock] after the last cloud arrived.
LOSS_REPORT_S = 10.0
#: What the driver of a lossy cloud stream needs (docs/camera_transport.md: on one machine
#: FASTDDS_BUILTIN_TRANSPORTS=LARGE_DATA let as few frames through as the defaults).
LOSS_REMEDY = (
    "the publisher's transport drops frames; give the driver config/fastdds_large_data.xml "
    '(docs/camera_transport.md)'
)


@dataclass
class _Frame:
    """A checked cloud on its way to the grid; ``background``: integrate in the worker."""

    msg: Any
    background: bool


class NewestFrameWorker:
    """A thread that runs ``work(item)`` on the newest item submitted, one at a time.

    :meth:`submit` returns at once; an item still pending when a newer one comes is
    replaced and handed to ``superseded`` (to be counted).  ``work`` must not raise.
    """

    def __init__(self, work: Callable[[Any], None], superseded: Callable[[Any], None]) -> None:
        self.work, self.superseded = work, superseded
        self._cond = threading.Condition()
        self._pending: Any = None
        self._busy = False
        self._stop = False
        self._thread = threading.Thread(target=self._run, name='cloud_integration', daemon=True)
        self._thread.start()

    def submit(self, item: Any) -> None:
        with self._cond:
            old, self._pending = self._pending, item
            self._cond.notify_all()
        if old is not None:
            self.superseded(old)

    @property
    def pending(self) -> int:
        """Items submitted and not finished (0, 1 or 2)."""
        return int(self._pending is not None) + int(self._busy)

    def wait_idle(self, timeout: float) -> bool:
        """Wait until nothing is pending or running; False on timeout [s]."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._pending is None and not self._busy, timeout=timeout
            )

    def stop(self) -> None:
        """Finish the running item, drop a pending one, end the thread."""
        with self._cond:
            self._stop, self._pending = True, None
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending is not None or self._stop)
                if self._stop:
                    return
                item, self._pending, self._busy = self._pending, None, True
            try:
                self.work(item)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()


class FeatureNode(TerrainSomNode):
    """Integrates RGB-D clouds into the feature grid and publishes the cell features."""

    NODE_NAME = 'feature_node'

    def setup(self) -> None:
        p = self.params
        self.map_frame = p['map_frame']
        self.tf = tf_source(self)
        placer = CloudPlacer(
            self.map_frame,
            self._extrinsic(),
            p['odom_buffer'],
            base_frame=p['base_frame'],
            transforms=self.tf,
        )
        self.map = FeatureMap(grid_geometry(p), p['min_points'], placer, recentre_margin(p))
        self._extrinsic_used = None
        self.get_logger().info(
            f'camera extrinsic: from TF ({self.tf.kind}) where it knows the cloud frame, else '
            'the camera_* parameters'
            if self.tf is not None
            else 'camera extrinsic: the camera_* parameters (no TF here: neither tf2_ros nor '
            'tf2_msgs can be imported)'
        )
        self.throttle = StampThrottle(p['integrate_rate'])
        self.loss = FrameLossCheck()
        self._cloud_frames = 0  # raw frames received over DDS
        self._cloud_lost = 0  # frames DDS reported lost in transport
        self._lost_log: deque[tuple[float, int]] = deque(maxlen=1000)  # (node clock [s], n)
        self._arrivals: deque[float] = deque(maxlen=1000)  # node clock [s] of each cloud
        self._last_cloud_arrival: float | None = None  # node clock [s]
        self.pub = self.publisher(PointCloud2, topics.FEATURES, topics.reliable_qos(5))
        qos = topics.cloud_qos(p['cloud_queue_depth'], p['cloud_reliability'])
        if self.transport.serialized:  # DDS: serialized bytes, integrated in the worker
            self.worker = NewestFrameWorker(self._integrate_frame, self._superseded)
            self.subscribe(
                PointCloud2, topics.CAMERA_POINTS, self.on_cloud_bytes, qos, 'cloud', raw=True
            )
        else:  # the local bus hands message objects: integrated in the callback
            self.worker = None
            self.subscribe(PointCloud2, topics.CAMERA_POINTS, self.on_cloud, qos)
        # odometry: the newest, as the clouds are
        self.subscribe_odometry(topics.pose_qos(p['input_reliability']))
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

    def teardown(self) -> None:
        if self.worker is not None:
            self.worker.stop()

    def deactivated(self) -> None:
        self.loss.reset()
        self._last_cloud_arrival = None
        self._lost_log.clear()
        self._arrivals.clear()

    def apply_parameters(self, changed: dict) -> None:
        if 'min_points' in changed:
            self.map.min_points = int(changed['min_points'])
        if 'integrate_rate' in changed:
            self.throttle.rate = float(changed['integrate_rate'])
        if 'odom_buffer' in changed:
            self.map.placer.poses.span = float(changed['odom_buffer'])
        if any(name.startswith('camera_') for name in changed):
            self.map.placer.base_T_sensor = self._extrinsic()

    def effective(self, name: str):
        if name == 'min_points':
            return self.map.min_points
        if name == 'odom_buffer':
            return self.map.placer.poses.span
        if name == 'integrate_rate':
            return self.throttle.rate
        if name in CAMERA_PARAMETERS:
            return self._camera[name]
        return super().effective(name)

    def on_odom(self, msg: Odometry) -> None:
        if not self.odometry_frames_ok(msg):
            return
        pp, q = msg.pose.pose.position, msg.pose.pose.orientation
        accepted, ready = self.map.observe_odometry(
            stamp_to_seconds(msg.header.stamp), (pp.x, pp.y, pp.z), (q.x, q.y, q.z, q.w)
        )
        if not accepted:
            self.warn_throttled('odom.invalid', 'odometry with NaN/inf pose or zero quaternion')
            return
        self.accept('odom')
        for frame, placement in ready:
            self._hand_over(frame, placement)

    def on_cloud_bytes(self, data: bytes) -> None:
        """DDS callback (raw): a serialized cloud.

        Its place in the writer's stream is counted here: the frames received plus those
        DDS reports lost (``message_lost``). The EventsExecutor hands no sample info, so
        the writer's own sequence number is not at hand.
        """
        self._cloud_frames += 1
        self.take_cloud(data, self._cloud_frames + self._cloud_lost, background=True)

    def input_lost(self, name: str, count: int) -> None:
        if name == 'cloud':
            self._cloud_lost += count
            self._lost_log.append((self._now(), count))

    def on_cloud(self, msg: PointCloud2 | bytes) -> None:
        """Take a cloud (message or serialized bytes), integrated before this returns."""
        self.take_cloud(msg, None, background=False)

    def take_cloud(self, msg: Any, sequence: int | None, background: bool) -> None:
        """Note, throttle, check and place a cloud; integrate it now or in the worker.

        ``msg``: a PointCloud2 (or alike) or its serialized bytes; ``sequence``: its DDS
        publication sequence number (for the frame-loss check) or None.
        """
        serialized = isinstance(msg, (bytes, bytearray, memoryview))
        try:
            header = serialized_cloud_header(msg) if serialized else msg.header
        except ConversionError as exc:
            self.warn_throttled('cloud.malformed', f'malformed cloud dropped: {exc}')
            return
        t = stamp_to_seconds(header.stamp)
        self.loss.add(t, sequence)
        self._last_cloud_arrival = self._now()
        self._arrivals.append(self._last_cloud_arrival)
        if not self.throttle.accept(t):
            self.counters['cloud.rate_limited'] += 1  # integrate_rate: before reading points
            return
        try:
            if serialized:
                msg = serialized_cloud(msg)
            has_colour = check_cloud(msg)
        except ConversionError as exc:
            self.warn_throttled('cloud.malformed', f'malformed cloud dropped: {exc}')
            return
        if not has_colour:
            self.warn_throttled('cloud.no_colour', 'cloud without rgb/rgba: shape features only')
        if int(msg.height) * int(msg.width) == 0:
            self.warn_throttled('cloud.empty', 'cloud with no valid point in range')
            return
        frame = _Frame(msg, background and self.worker is not None)
        placement = self.map.place(t, header.frame_id, frame)
        if placement.stale is not None:
            self.warn_throttled('cloud.stale', 'cloud dropped: newer ones wait for odometry')
        if placement.outcome is not PlaceOutcome.WAITING:
            self._hand_over(frame, placement)

    def _hand_over(self, frame: _Frame, placement: Placement) -> None:
        """Refuse an unplaced cloud; integrate a placed one now or in the worker."""
        if placement.outcome is not PlaceOutcome.PLACED:
            why = {
                PlaceOutcome.NO_ODOMETRY: 'no odometry yet',
                PlaceOutcome.OUTSIDE_BUFFER: 'stamp outside odometry buffer',
            }.get(placement.outcome, f'no transform: {placement.extrinsic}')
            t = stamp_to_seconds(frame.msg.header.stamp)
            self.warn_throttled('cloud.unplaced', f'cloud at t={t:.3f} s dropped: {why}')
            return
        if frame.background:
            self.worker.submit((frame.msg, placement))
        else:
            self.integrate(frame.msg, placement)

    def _superseded(self, item: tuple) -> None:
        self.counters['cloud.superseded'] += 1  # a newer frame came before the worker was free

    def _integrate_frame(self, item: tuple) -> None:
        """Worker thread: integrate one cloud, timed as ``integrate``; never raises."""
        t0 = time.perf_counter()
        try:
            self.integrate(*item)
        except Exception as exc:  # noqa: BLE001 - a node never dies on a message
            self.warn_throttled(
                'cloud.error', f'cloud: dropped a message: {type(exc).__name__}: {exc}'
            )
        finally:
            dt = time.perf_counter() - t0
            st = self.timing.setdefault('integrate', [0, 0.0, 0.0])
            st[0] += 1
            st[1] += dt
            st[2] = max(st[2], dt)

    def wait_integrated(self, timeout: float = 10.0) -> bool:
        """Wait until the worker has integrated every cloud handed to it (tests)."""
        return self.worker is None or self.worker.wait_idle(timeout)

    def integrate(self, msg: Any, placement: Placement) -> None:
        """Gather and integrate one checked, placed cloud (every outcome is counted).

        One fused pass (FeatureGrid.integrate_cloud) filters invalid points (NaN, or exactly
        (0, 0, 0)) and points closer than min_range or beyond max_range from the camera,
        transforms into the map frame and accumulates shape and CIELAB statistics.  Any
        driver layout of :func:`~terrain_som.ros.pointcloud.cloud_xyz_rgb` is read.
        """
        try:
            xyz, rgb = cloud_xyz_rgb(msg)
        except ConversionError as exc:  # check_cloud refused these already
            self.warn_throttled('cloud.malformed', f'malformed cloud dropped: {exc}')
            return
        if placement.extrinsic != self._extrinsic_used:
            self._extrinsic_used = placement.extrinsic
            self.get_logger().info(
                f'clouds of {msg.header.frame_id!r} placed with the extrinsic from '
                f'{placement.extrinsic}'
            )
        accepted = self.map.integrate(
            xyz,
            rgb,
            placement,
            msg.header.frame_id == self.map_frame,
            self.params['max_range'],
            self.params['min_range'],
            stamp_to_seconds(msg.header.stamp),
            msg.header.stamp,
        )
        if accepted == 0:
            self.warn_throttled('cloud.empty', 'cloud with no valid point in range')
            return
        self.counters['cloud.integrated'] += 1
        self.accept('cloud')

    def publish(self) -> None:
        taken = self.map.take_features(self.params['support_radius'])
        if taken is None:
            return
        descriptors, stamp = taken
        arr = to_array(descriptors, self.params['descriptor'])
        self.pub.publish(array_to_pointcloud2(arr, frame_id=self.map_frame, stamp=stamp))
        self.counters['features.published'] += 1
        self.set_status(OK, f'{len(arr)} cells with features')

    def frame_loss(self) -> str | None:
        """Return a WARN text naming the cloud topic and both rates [Hz] while frames are lost.

        From the frames' stamps and numbers (:class:`FrameLossCheck`) while frames arrive;
        else, or with too few of them, from DDS's lost-sample reports over the last
        LOSS_REPORT_S: on Fast DDS defaults often no frame, or one in seconds, arrives.
        """
        arrived, now = self._last_cloud_arrival, self._now()
        if arrived is not None and now - arrived <= LOSS_REPORT_S:
            r = self.loss.losing()
            if r is not None:
                return (
                    f'{topics.CAMERA_POINTS}: {r.received:.1f} Hz received, '
                    f'stamps {r.stamps:.1f} Hz: ' + LOSS_REMEDY
                )
        since = now - LOSS_REPORT_S
        recent = [(t, n) for t, n in self._lost_log if since <= t <= now]
        arrivals = [t for t in self._arrivals if since <= t <= now]
        lost, received = sum(n for _, n in recent), len(arrivals)
        span = now - min([t for t, _ in recent[:1]] + arrivals[:1], default=now)
        if lost < self.loss.min_expected or span < self.loss.min_span:
            return None
        if received >= self.loss.min_share * (received + lost):
            return None
        return (
            f'{topics.CAMERA_POINTS}: {received / span:.1f} Hz received, '
            f'{lost / span:.1f} Hz lost in transport: ' + LOSS_REMEDY
        )

    def health(self) -> tuple[int, str]:
        level, message = super().health()
        if self.lifecycle_state == 'active':
            lost = self.frame_loss()
            if lost is not None:  # counted per diagnostics period, logged throttled
                self.warn_throttled('cloud.transport_loss', lost)
                return max(level, WARN), f'{lost} ({message})'
        return level, message

    def diagnostic_values(self) -> dict:
        values = {f'grid.{k}': v for k, v in getattr(self.map.grid, 'counters', {}).items()}
        r = self.loss.rates()
        if r is not None:
            values['cloud.received_hz'] = f'{r.received:.2f}'
            values['cloud.stamps_hz'] = f'{r.stamps:.2f}'
        if self.worker is not None:
            values['cloud.pending'] = self.worker.pending
        return values


def main(args: list[str] | None = None) -> int:
    """Run feature_node alone (``ros2 run terrain_som feature_node``)."""
    return run_node(FeatureNode, args)
