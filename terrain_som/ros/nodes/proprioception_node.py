"""proprioception_node: power, velocity and roll streams -> one cost triple per gait cycle.

Subscribes /battery_state (power = |voltage * current|), /odom (twist.linear.x, the
forward velocity in base_link, and the travelled distance) and /imu/data (roll from the
orientation quaternion); the windows are cut by header stamps in the core
(:class:`terrain_som.core.proprioception.GaitCycleAggregator`), so replay speed and arrival
order do not change the result.  Publishes /terrain_som/gait_costs (Vector3Stamped:
x = c1 [W], y = c2 [m/s], z = c3 [rad^2], stamp = end of the window).
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import BatteryState, Imu

from terrain_som.ros import topics
from terrain_som.ros.conversions import seconds_to_stamp, stamp_to_seconds
from terrain_som.ros.nodes.base import TerrainSomNode, run_node
from terrain_som.core.proprioception import GaitCycleAggregator, roll_from_quaternion


class ProprioceptionNode(TerrainSomNode):
    """Aggregates the proprioceptive streams into gait-cycle costs."""

    NODE_NAME = 'proprioception_node'

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        p = self.params
        self.agg = GaitCycleAggregator(
            window_length=p['window_length'], max_gap=p['max_gap'],
            min_distance=p['min_distance'], max_invalid_fraction=p['max_invalid_fraction'])
        self.pub = self.publisher(Vector3Stamped, topics.GAIT_COSTS,
                                         topics.reliable_qos(100))
        q = topics.stream_qos(p['input_reliability'])
        self.subscribe(BatteryState, topics.BATTERY, self.on_battery, q)
        self.subscribe(Odometry, topics.ODOM, self.on_odom, q)
        self.subscribe(Imu, topics.IMU, self.on_imu, q)
        self._drops_seen = 0

    def on_battery(self, msg: BatteryState) -> None:
        v, i = float(msg.voltage), float(msg.current)
        self.feed('battery', math.isfinite(v * i), self.agg.add_power,
                  stamp_to_seconds(msg.header.stamp), v, i)

    def on_odom(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        values = (float(p.x), float(p.y), float(msg.twist.twist.linear.x))
        self.feed('odom', all(map(math.isfinite, values)), self.agg.add_odometry,
                  stamp_to_seconds(msg.header.stamp), *values)

    def on_imu(self, msg: Imu) -> None:
        q = msg.orientation
        values = (float(q.x), float(q.y), float(q.z), float(q.w))
        valid = math.isfinite(float(roll_from_quaternion(*values)))
        self.feed('imu', valid, self.agg.add_imu, stamp_to_seconds(msg.header.stamp), *values)

    def feed(self, name: str, valid: bool, add, stamp: float, *values: float) -> None:
        """Hand one sample to the aggregator and count it exactly once.

        ``<name>.accepted`` (buffered, valid), ``<name>.invalid`` (buffered as an invalid
        sample: NaN/inf values or a zero quaternion; it counts against
        max_invalid_fraction) or ``<name>.late`` (older than the open window or from the
        old time line after a time jump: not used).
        """
        c = self.agg.counters
        before = c['late_samples'] + c['invalid_stamps']
        cycles = add(stamp, *values)
        if c['late_samples'] + c['invalid_stamps'] > before:
            self.counters[f'{name}.late'] += 1
        elif not valid:
            self.counters[f'{name}.invalid'] += 1
        else:
            self.accept(name)
        self.emit(cycles)

    def emit(self, cycles) -> None:
        for c in cycles:
            m = Vector3Stamped()
            m.header.stamp = seconds_to_stamp(c.end)
            m.header.frame_id = 'base_link'
            m.vector.x, m.vector.y, m.vector.z = float(c.c1), float(c.c2), float(c.c3)
            self.pub.publish(m)
            self.counters['gait_costs.published'] += 1
            self.set_status(DiagnosticStatus.OK,
                            f'last cycle c1={c.c1:.2f} W c2={c.c2:.4f} m/s c3={c.c3:.5f} rad^2')
        drops = sum(v for k, v in self.agg.counters.items() if k.startswith('dropped'))
        if drops > self._drops_seen:
            self._drops_seen = drops
            self.warn_throttled('window.dropped',
                                f'gait window dropped: {self.agg.last_drop_reason}')

    def diagnostic_values(self) -> dict:
        return {f'aggregator.{k}': v for k, v in self.agg.counters.items()}


def main(args: list[str] | None = None) -> int:
    """Run proprioception_node alone (``ros2 run terrain_som proprioception_node``)."""
    return run_node(ProprioceptionNode, args)
