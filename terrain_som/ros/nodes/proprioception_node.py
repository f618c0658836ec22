"""proprioception_node: power, velocity and roll streams -> one cost triple per gait cycle.

Subscribes /battery_state, /odom and /imu/data; windows are cut by header stamps in the
core (:class:`terrain_som.core.proprioception.GaitCycleAggregator`), so replay speed does
not change the result.  Publishes /terrain_som/gait_costs (Vector3Stamped: x = c1 [W],
y = c2 [m/s], z = c3 [rad^2], stamp = end of the window).  See docs/design/nodes.md.
"""

from __future__ import annotations

from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import BatteryState, Imu

from terrain_som.core.attitude import AttitudeEstimator, estimates_attitude
from terrain_som.core.poses import body_orientation
from terrain_som.core.proprioception import GaitCycleAggregator, SampleOutcome
from terrain_som.ros import topics
from terrain_som.ros.conversions import seconds_to_stamp, stamp_to_seconds
from terrain_som.ros.nodes.base import TerrainSomNode, run_node
from terrain_som.ros.nodes.health import OK
from terrain_som.ros.tf import tf_source

#: Period of the aggregator's arrival clock [s] (silent-stream detection).
TICK_S = 0.5
#: Parameters given to the aggregator under their own names.
AGGREGATOR = ('window_length', 'max_gap', 'min_distance', 'max_invalid_fraction', 'stream_timeout')


class ProprioceptionNode(TerrainSomNode):
    """Aggregates the proprioceptive streams into gait-cycle costs."""

    NODE_NAME = 'proprioception_node'

    def setup(self) -> None:
        p = self.params
        self.agg = GaitCycleAggregator(**{k: p[k] for k in AGGREGATOR}, on_drop=self.on_drop)
        # one filter per IMU frame; it restarts on a gap the aggregator would drop anyway
        self.attitude = AttitudeEstimator(gain=p['attitude_gain'], max_dt=p['max_gap'])
        self.pub = self.publisher(Vector3Stamped, topics.GAIT_COSTS, topics.reliable_qos(100))
        q = topics.input_qos(p['input_reliability'])
        self.subscribe(BatteryState, topics.BATTERY, self.on_battery, q)
        self.subscribe_odometry(q)
        self.subscribe(Imu, topics.IMU, self.on_imu, q)
        self.periodic(TICK_S, self.tick, steady=True)  # arrival time: wall, not /clock
        self.watch_inputs('battery', 'odom', 'imu')
        self.tf = tf_source(self)

    #: Parameters applied to the aggregator at run time (its attribute of the same name).
    RUNTIME = ('max_gap', 'min_distance', 'max_invalid_fraction', 'stream_timeout')

    def apply_parameters(self, changed: dict) -> None:
        for name in self.RUNTIME:
            if name in changed:
                setattr(self.agg, name, float(changed[name]))
        if 'max_gap' in changed:
            self.attitude.max_dt = float(changed['max_gap'])

    def effective(self, name: str):
        return getattr(self.agg, name) if name in self.RUNTIME else super().effective(name)

    def on_battery(self, msg: BatteryState) -> None:
        self.feed(
            'battery',
            self.agg.add_power(
                stamp_to_seconds(msg.header.stamp), float(msg.voltage), float(msg.current)
            ),
        )

    def on_odom(self, msg: Odometry) -> None:
        if not self.odometry_frames_ok(msg):
            return
        p = msg.pose.pose.position
        self.feed(
            'odom',
            self.agg.add_odometry(
                stamp_to_seconds(msg.header.stamp),
                float(p.x),
                float(p.y),
                float(msg.twist.twist.linear.x),
            ),
        )

    def on_imu(self, msg: Imu) -> None:
        q = msg.orientation
        quat = (float(q.x), float(q.y), float(q.z), float(q.w))
        frame = msg.header.frame_id.lstrip('/')
        stamp = stamp_to_seconds(msg.header.stamp)
        estimate = estimates_attitude(
            self.params['imu_orientation'], float(msg.orientation_covariance[0]), quat
        )
        R = None
        if (
            frame
            and frame != self.params['base_frame']
            and self.tf is not None
            and self.tf.knows(frame)
        ):
            # the IMU is mounted in its own frame: roll is the body's, rotate into base_frame
            T, why = self.tf.lookup(self.params['base_frame'], frame, stamp)
            if T is None:
                self.warn_throttled('imu.no_transform', f'IMU sample dropped: {why}')
                return
            R = T[:3, :3]
        if estimate:
            # no orientation in the message: fuse gyro + accelerometer, rotated into the body
            w, a = msg.angular_velocity, msg.linear_acceleration
            quat = self.attitude.update(
                frame, stamp, (w.x, w.y, w.z), (a.x, a.y, a.z), R_body_sensor=R
            )
            self.counters['imu.estimated'] += 1
        elif R is not None:
            try:
                quat = tuple(body_orientation(quat, R))
            except ValueError:
                pass  # a zero or non-finite quaternion: the aggregator counts it invalid
        self.feed('imu', self.agg.add_imu(stamp, *quat))

    def tick(self) -> None:
        """Advance the aggregator's arrival clock; publish what closing silent streams gives."""
        self.emit(self.agg.tick(TICK_S))

    def feed(self, name: str, intake) -> None:
        """Count one sample by the aggregator's outcome and publish the cycles it completed.

        ``<name>.accepted`` (buffered, valid), ``<name>.invalid`` (buffered as an invalid
        sample: NaN/inf values or a zero quaternion; it counts against
        max_invalid_fraction) or ``<name>.late`` (older than the open window, from the old
        time line after a time jump, or with a non-finite stamp: not used).
        """
        if intake.outcome is SampleOutcome.ACCEPTED:
            self.accept(name)
        elif intake.outcome is SampleOutcome.INVALID:
            self.counters[f'{name}.invalid'] += 1
        else:
            self.counters[f'{name}.late'] += 1
        self.emit(intake)

    def emit(self, cycles) -> None:
        for c in cycles:
            m = Vector3Stamped()
            m.header.stamp = seconds_to_stamp(c.end)
            m.header.frame_id = self.params['base_frame']
            m.vector.x, m.vector.y, m.vector.z = float(c.c1), float(c.c2), float(c.c3)
            self.pub.publish(m)
            self.counters['gait_costs.published'] += 1
            self.set_status(
                OK,
                f'last cycle c1={c.c1:.2f} W c2={c.c2:.4f} m/s c3={c.c3:.5f} rad^2',
            )

    def on_drop(self, reason: str, message: str) -> None:
        """Warn (throttled) about a dropped window ('gap', 'silent', 'still', 'invalid')."""
        self.warn_throttled('window.dropped', f'gait window dropped: {reason}: {message}')

    def diagnostic_values(self) -> dict:
        values = {f'aggregator.{k}': v for k, v in self.agg.counters.items()}
        values['attitude.restarts'] = self.attitude.restarts
        return values


def main(args: list[str] | None = None) -> int:
    """Run proprioception_node alone (``ros2 run terrain_som proprioception_node``)."""
    return run_node(ProprioceptionNode, args)
