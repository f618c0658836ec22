"""Attitude from gyro + accelerometer (terrain_som.core.attitude): frames, restarts, rotation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrain_som.core.attitude import (
    AttitudeEstimator,
    AttitudeFilter,
    estimates_attitude,
    has_orientation,
)
from terrain_som.core.poses import roll_from_quaternion, rpy_to_quaternion

G = 9.80665


def gravity(roll: float, pitch: float = 0.0) -> np.ndarray:
    """Specific force [m/s^2] an accelerometer at rest reads in a body at roll, pitch."""
    return G * np.array(
        [-math.sin(pitch), math.sin(roll) * math.cos(pitch), math.cos(roll) * math.cos(pitch)]
    )


def test_orientation_source_rules():
    ident, zero = (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0)
    assert has_orientation(0.01, ident) and not has_orientation(-1.0, ident)
    assert not has_orientation(0.0, zero)
    assert has_orientation(0.0, (math.nan, 0.0, 0.0, 1.0))  # a broken one: stays invalid
    assert estimates_attitude('auto', -1.0, ident) and estimates_attitude('auto', 0.0, zero)
    assert not estimates_attitude('auto', 0.0, ident)
    assert not estimates_attitude('message', -1.0, zero)
    assert estimates_attitude('estimate', 0.01, ident)
    with pytest.raises(ValueError, match='source'):
        estimates_attitude('magic', 0.0, ident)


@pytest.mark.parametrize('roll', [-0.3, 0.0, 0.12])
def test_static_tilt_is_the_gravity_roll(roll):
    f = AttitudeFilter()
    rolls = [
        roll_from_quaternion(*f.update(k * 0.0025, (0, 0, 0), gravity(roll, 0.05)))
        for k in range(2000)
    ]
    np.testing.assert_allclose(rolls, roll, atol=1e-6)


def test_gyro_rate_is_integrated_between_gravity_updates():
    """Rolling at 0.2 rad/s for 2 s with a consistent accelerometer: the roll follows."""
    f = AttitudeFilter()
    rate, dt = 0.2, 0.0025
    for k in range(801):
        q = f.update(k * dt, (rate, 0.0, 0.0), gravity(rate * k * dt))
    assert roll_from_quaternion(*q) == pytest.approx(0.4, abs=2e-3)
    # gyro alone (accelerometer of a level body) moves the roll towards the gyro's
    # after Fusion's 3 s start-up (gain ramped down from 10) a low gain trusts the gyro
    g = AttitudeFilter(gain=0.01)
    for k in range(1600):
        g.update(k * dt, (0, 0, 0), gravity(0.0))
    assert not g.starting
    for k in range(1600, 2001):
        q = g.update(k * dt, (0.2, 0.0, 0.0), gravity(0.0))
    assert 0.15 < roll_from_quaternion(*q) < 0.2


def test_restarts_on_backwards_stamps_and_gaps_and_bad_samples_leave_it():
    f = AttitudeFilter(max_dt=1.0)
    for k in range(100):
        f.update(10.0 + k * 0.01, (0, 0, 0), gravity(0.2))
    assert f.restarts == 0
    q = f.update(5.0, (0, 0, 0), gravity(-0.1))  # backwards: restart from this gravity
    assert f.restarts == 1 and roll_from_quaternion(*q) == pytest.approx(-0.1, abs=1e-6)
    q = f.update(6.5, (0, 0, 0), gravity(0.3))  # 1.5 s gap > max_dt
    assert f.restarts == 2 and roll_from_quaternion(*q) == pytest.approx(0.3, abs=1e-6)
    before = f.update(6.51, (0, 0, 0), gravity(0.3))
    for bad in [
        (math.nan, (0, 0, 0), gravity(0.3)),
        (6.52, (math.inf, 0, 0), gravity(0)),
        (6.52, (0, 0, 0), (0, 0, 0)),
    ]:
        assert all(math.isnan(v) for v in f.update(*bad))
    assert f.update(6.51, (0, 0, 0), gravity(0.3)) == before  # repeated stamp
    assert f.restarts == 2


def test_one_filter_per_frame_and_rotation_into_the_body():
    est = AttitudeEstimator()
    # an IMU mounted upside down and yawed 90 deg on a body rolled by 0.1 rad
    R_body_sensor = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ np.diag(
        [1.0, -1.0, -1.0]
    )
    f_body = gravity(0.1)
    w_body = np.array([0.0, 0.0, 0.0])
    for k in range(200):
        t = k * 0.01
        q_mount = est.update(
            'imu_link', t, R_body_sensor.T @ w_body, R_body_sensor.T @ f_body, R_body_sensor
        )
        q_base = est.update('base_link', t, w_body, gravity(-0.2))
    assert roll_from_quaternion(*q_mount) == pytest.approx(0.1, abs=1e-6)
    assert roll_from_quaternion(*q_base) == pytest.approx(-0.2, abs=1e-6)
    assert set(est.filters) == {'imu_link', 'base_link'} and est.restarts == 0
    # the same samples without the rotation: the sensor frame's attitude, not the body's
    raw = AttitudeEstimator().update('x', 0.0, w_body, R_body_sensor.T @ f_body)
    assert abs(roll_from_quaternion(*raw)) > 3.0


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match='gain'):
        AttitudeFilter(gain=0.0)
    with pytest.raises(ValueError, match='max_dt'):
        AttitudeEstimator(max_dt=-1.0)


def test_node_estimates_roll_of_a_raw_imu_in_its_own_frame():
    """A raw IMU (covariance -1) in a frame rotated on base_link, known from /tf_static:
    the node's c3 is the body's roll variance; 'message' keeps the identity: c3 = 0."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import BatteryState, Imu

    from terrain_som.core.poses import quaternion_to_matrix
    from terrain_som.ros import topics
    from terrain_som.ros.bag import TransformRecord
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.conversions import seconds_to_stamp
    from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode

    q_mount = rpy_to_quaternion(math.pi, 0.0, math.pi / 2)  # upside down, yawed
    R = quaternion_to_matrix(q_mount)
    results = {}
    for source in ('auto', 'message'):
        context = rclpy.Context()
        rclpy.init(context=context)
        bus = LocalBus()
        node = ProprioceptionNode(
            bus=bus,
            context=context,
            parameter_overrides=[Parameter('imu_orientation', value=source)],
        )
        out = []
        bus.subscribe(topics.GAIT_COSTS, out.append)
        try:
            tf = TransformRecord(
                'base_link', 'imu_link', 0, (0.0, 0.0, 0.0), tuple(map(float, q_mount)), True
            )
            msgs = []
            for k in range(0, 2501):
                t = 100.0 + k * 0.01
                roll = 0.05 * math.sin(2 * math.pi * 0.5 * t)
                rate = 0.05 * 2 * math.pi * 0.5 * math.cos(2 * math.pi * 0.5 * t)
                m = Imu()
                m.header.stamp, m.header.frame_id = seconds_to_stamp(t), 'imu_link'
                m.orientation_covariance[0] = -1.0
                w, a = R.T @ np.array([rate, 0, 0]), R.T @ gravity(roll)
                m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = map(float, w)
                m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = map(
                    float, a
                )
                msgs.append((t, topics.IMU, m))
                if k % 10 == 0:
                    o = Odometry()
                    o.header.stamp, o.header.frame_id = seconds_to_stamp(t), 'odom'
                    o.child_frame_id = 'base_link'
                    o.pose.pose.position.x, o.pose.pose.orientation.w = 0.1 * t, 1.0
                    o.twist.twist.linear.x = 0.1
                    b = BatteryState(voltage=24.0, current=2.0)
                    b.header.stamp = seconds_to_stamp(t)
                    msgs += [(t, topics.ODOM, o), (t, topics.BATTERY, b)]
            bus.tick(100.0)
            bus.dispatch(topics.TF_STATIC, [tf])
            for t, topic, m in msgs:
                bus.tick(t)
                bus.dispatch(topic, m)
            bus.flush()
            results[source] = [m.vector.z for m in out]
        finally:
            node.destroy_node()
            rclpy.shutdown(context=context)
    assert len(results['auto']) >= 2
    # a 0.05 rad sine over whole periods: variance 0.05^2 / 2
    np.testing.assert_allclose(results['auto'], 0.05**2 / 2, rtol=0.05)
    assert results['message'] and max(results['message']) < 1e-20  # a constant roll
