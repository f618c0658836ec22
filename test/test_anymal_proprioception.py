"""Real proprioception through the proprioception node: ANYmal's measured body twist.

``wild_visual_navigation/current_robot_twist_short.csv`` (46 s at 400 Hz, the robot walks
backwards) is turned into nav_msgs/Odometry (twist as measured, pose integrated from it)
and sensor_msgs/Imu (orientation integrated from the angular rates); the CSV has no
power channel, so the BatteryState stream is made here: 48 V x 2 A at 10 Hz, or with the
current unknown (NaN, as the message defines it), or too sparse.  The node runs on a
LocalBus (messages handed over in stamp order, its periodic work by stamp time, as the
in-process replay does).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from fixtures import MISSING, fixture
from nav_msgs.msg import Odometry
from sensor_msgs.msg import BatteryState, Imu

from terrain_som.core.poses import rpy_to_quaternion
from terrain_som.ros import topics
from terrain_som.ros.conversions import stamp_to_seconds

pytestmark = pytest.mark.ros  # the node runs on rclpy (a LocalBus, no DDS traffic)

CSV = ('proprioception', 'wild_visual_navigation', 'current_robot_twist_short.csv')


@pytest.fixture(scope='module')
def robot(twist):
    """robot_messages(twist), made once."""
    return robot_messages(twist)


@pytest.fixture(scope='module')
def twist():
    """(sec, nsec) int64 stamps and (N, 6) float64 vx vy vz wx wy wz [m/s, rad/s]."""
    path = fixture(*CSV)
    if path is None:
        pytest.skip(MISSING)
    sec, nsec = np.loadtxt(path, delimiter=',', comments='#', usecols=(0, 1), dtype=np.int64).T
    values = np.loadtxt(path, delimiter=',', comments='#', usecols=range(2, 8))
    return sec, nsec, values


def _time(sec: int, nsec: int) -> Time:
    return Time(sec=int(sec), nanosec=int(nsec))


def robot_messages(twist) -> tuple[list, np.ndarray, np.ndarray]:
    """(stamp, topic, message) of Odometry and Imu per CSV row; stamps [s]; roll [rad].

    Pose: x, y and yaw integrated from vx, vy (base_link frame) and wz; roll and pitch
    integrated from wx, wy (small angles), the Imu orientation is (roll, pitch, yaw).
    """
    sec, nsec, v = twist
    stamps = np.array([stamp_to_seconds(_time(s, n)) for s, n in zip(sec, nsec)])
    dt = np.diff(stamps, prepend=stamps[0])
    roll, pitch, yaw = (np.cumsum(v[:, k] * dt) for k in (3, 4, 5))
    c, s = np.cos(yaw), np.sin(yaw)
    x = np.cumsum((c * v[:, 0] - s * v[:, 1]) * dt)
    y = np.cumsum((s * v[:, 0] + c * v[:, 1]) * dt)
    out = []
    for i in range(len(stamps)):
        stamp = _time(sec[i], nsec[i])
        q = rpy_to_quaternion(roll[i], pitch[i], yaw[i])
        o = Odometry()
        o.header.stamp, o.header.frame_id, o.child_frame_id = stamp, 'odom', 'base'
        o.pose.pose.position.x, o.pose.pose.position.y = float(x[i]), float(y[i])
        o.pose.pose.orientation.x, o.pose.pose.orientation.y = float(q[0]), float(q[1])
        o.pose.pose.orientation.z, o.pose.pose.orientation.w = float(q[2]), float(q[3])
        o.twist.twist.linear.x, o.twist.twist.linear.y = float(v[i, 0]), float(v[i, 1])
        imu = Imu()
        imu.header.stamp, imu.header.frame_id = stamp, 'imu_link'
        imu.orientation = o.pose.pose.orientation
        out += [(stamps[i], topics.ODOM, o), (stamps[i], topics.IMU, imu)]
    return out, stamps, roll


def battery_messages(t0: float, t1: float, rate: float, current: float) -> list:
    """BatteryState at ``rate`` [Hz] from t0 to t1 [s] (whole periods): 48 V, ``current`` [A]."""
    period = round(1e9 / rate)  # [ns]
    out = []
    for k in range(math.ceil(t0 * 1e9 / period), math.floor(t1 * 1e9 / period) + 1):
        m = BatteryState(voltage=48.0, current=float(current))
        m.header.stamp = _time(*divmod(k * period, 10**9))
        out.append((stamp_to_seconds(m.header.stamp), topics.BATTERY, m))
    return out


def run_node(messages: list) -> tuple[list, dict, list, dict]:
    """Hand ``messages`` (stamp, topic, msg) in stamp order to a ProprioceptionNode on a
    LocalBus, its periodic work fired by stamp time.

    Returns the gait costs (Vector3Stamped), the node's counters, the drop messages and
    the aggregator's counters.
    """
    import rclpy
    from rclpy.parameter import Parameter

    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode

    context = rclpy.Context()
    rclpy.init(context=context)
    bus = LocalBus()
    # ANYmal's body frame is 'base': the odometry's child frame (checked by the node)
    base = [Parameter('base_frame', value='base')]
    node = ProprioceptionNode(bus=bus, context=context, parameter_overrides=base)
    costs, drops = [], []
    warn = node.agg.on_drop  # the node's throttled warning
    node.agg.on_drop = lambda reason, message: (drops.append(message), warn(reason, message))
    bus.subscribe(topics.GAIT_COSTS, costs.append)
    try:
        for t, topic, msg in sorted(messages, key=lambda m: m[0]):
            bus.tick(t)
            bus.dispatch(topic, msg)
        bus.flush()
        return costs, dict(node.counters), drops, dict(node.agg.counters)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def test_anymal_twist_gives_c2_equal_to_the_csv_mean_forward_velocity(twist, robot):
    robot, stamps, roll = robot
    power = battery_messages(stamps[0], stamps[-1], 10.0, 2.0)
    costs, counters, drops, agg = run_node(robot + power)
    L = 10.0
    # windows aligned to multiples of 10 s: [..170, ..180) starts 8 s late (dropped for
    # the gap), [..220, ..230) never completes (no sample stamped at or after its end)
    ends = [stamp_to_seconds(m.header.stamp) for m in costs]
    first = math.floor(stamps[0] / L) * L
    assert ends == [first + 20.0, first + 30.0, first + 40.0, first + 50.0]
    vx = twist[2][:, 0]
    for m, end in zip(costs, ends):
        inside = (stamps >= end - L) & (stamps < end)
        assert inside.sum() == 4000  # 400 Hz
        assert m.vector.y == pytest.approx(np.mean(vx[inside]), rel=1e-12)  # c2 [m/s]
        assert m.vector.x == pytest.approx(96.0, rel=1e-12)  # c1 = 48 V x 2 A [W]
        assert m.vector.z == pytest.approx(np.var(roll[inside]), rel=1e-6)  # c3 [rad^2]
    c2 = [m.vector.y for m in costs]
    assert all(v < 0 for v in c2)  # it walks backwards
    assert c2 == pytest.approx([-0.58877, -0.25203, -0.06862, -0.05325], abs=5e-5)
    assert agg['dropped_gap'] == 1 and len(drops) == 1 and 'power gap 8.100 s' in drops[0]
    assert counters['odom.accepted'] == counters['imu.accepted'] == len(stamps)


def test_unknown_battery_current_drops_every_window_with_a_clear_reason(robot):
    """BatteryState.current NaN (not measured): no power is made up, every window drops."""
    robot, stamps, _ = robot
    power = battery_messages(stamps[0], stamps[-1], 10.0, math.nan)
    costs, counters, drops, agg = run_node(robot + power)
    assert costs == []
    assert counters['battery.invalid'] == len(power) and 'battery.accepted' not in counters
    assert agg['dropped_invalid'] == 5 and agg['windows_published'] == 0
    unknown = [d for d in drops if 'power samples unknown' in d and 'NaN' in d]
    assert len(unknown) == len(drops) == 5
    assert '19/19' in unknown[0] and all('100/100' in d for d in unknown[1:])


@pytest.mark.parametrize('rate', [0.5, 0.9])
def test_sparse_battery_drops_every_window_as_too_sparse(robot, rate):
    """A battery sampled sparser than max_gap (1 s): never an interpolated power."""
    robot, stamps, _ = robot
    power = battery_messages(stamps[0], stamps[-1], rate, 2.0)
    costs, counters, drops, agg = run_node(robot + power)
    assert costs == [] and agg['windows_published'] == 0
    assert len(drops) == 5 and 'power' in drops[0]  # the first window starts 8 s late
    for d in drops[1:]:
        assert f'power gap {1.0 / rate:.3f} s > max_gap 1.000 s' in d and 'too sparse' in d, d
