"""The BorealTC fixture through the nodes: its bag and its gait costs (``terrain_som borealtc``).

The data and the per-terrain table are :mod:`terrain_som.eval.borealtc` (ROS-free); here
each run becomes Imu (no orientation, REP-145), Odometry and BatteryState messages in one
bag, replayed in process through the proprioception node.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terrain_som.eval.borealtc import (
    HUSKY_TRACK,
    NOMINAL_VOLTAGE,
    Run,
    load_runs,
    odometry_pose,
    stamp_ns,
)


def _time(ns: int):
    from builtin_interfaces.msg import Time

    return Time(sec=int(ns // 10**9), nanosec=int(ns % 10**9))


def messages(run: Run):
    """(bag time [ns], topic, message) of one run: Imu, Odometry, BatteryState."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import BatteryState, Imu

    from terrain_som.core.poses import quaternion_from_yaw
    from terrain_som.ros import topics

    out = []
    for ns, row in zip(stamp_ns(run.start + run.imu[:, 0]), run.imu):
        m = Imu()
        m.header.stamp, m.header.frame_id = _time(ns), 'base_link'
        m.orientation.w = 0.0  # no orientation (REP-145)
        m.orientation_covariance[0] = -1.0
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = map(float, row[1:4])
        a = m.linear_acceleration
        a.x, a.y, a.z = map(float, row[4:7])
        out.append((int(ns), topics.IMU, m))
    x, y, yaw, vx = odometry_pose(run.pro)
    for i, ns in enumerate(stamp_ns(run.start + run.pro[:, 0])):
        o = Odometry()
        o.header.stamp, o.header.frame_id, o.child_frame_id = _time(ns), 'odom', 'base_link'
        o.pose.pose.position.x, o.pose.pose.position.y = float(x[i]), float(y[i])
        q = o.pose.pose.orientation
        q.x, q.y, q.z, q.w = quaternion_from_yaw(float(yaw[i]))
        o.twist.twist.linear.x = float(vx[i])
        o.twist.twist.angular.z = float((run.pro[i, 4] - run.pro[i, 3]) / HUSKY_TRACK)
        b = BatteryState(voltage=NOMINAL_VOLTAGE, current=float(run.pro[i, 1] + run.pro[i, 2]))
        b.header.stamp = _time(ns)
        out += [(int(ns), topics.ODOM, o), (int(ns), topics.BATTERY, b)]
    return out


def write_borealtc_bag(root: str | Path, out: str | Path, storage: str = 'mcap') -> list[Run]:
    """Write every run under ``root`` into the new bag ``out``; return the runs."""
    from rclpy.serialization import serialize_message

    from terrain_som.ros import topics
    from terrain_som.ros.bag import BagWriter

    runs = load_runs(root)
    # canonical=False: 80k messages, byte-identical payloads are not needed to replay them
    with BagWriter(out, storage, canonical=False) as bag:
        for name in (topics.IMU, topics.ODOM, topics.BATTERY):
            bag.add_topic(topics.absolute(name), topics.TYPES[name], qos='sensor')
        for run in runs:
            for ns, name, msg in sorted(messages(run), key=lambda m: m[0]):
                bag.write(topics.absolute(name), serialize_message(msg), ns)
    return runs


def gait_costs(bag: str | Path, parameters: dict | None = None) -> tuple[np.ndarray, dict]:
    """Replay ``bag`` into a proprioception node; (n, 4) end [s], c1, c2, c3 and counters."""
    import rclpy
    from rclpy.parameter import Parameter

    from terrain_som.ros import topics
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode
    from terrain_som.ros.replay.in_process import replay_into_graph

    context = rclpy.Context()
    rclpy.init(context=context)
    bus = LocalBus()
    node = None
    try:
        overrides = [Parameter(k, value=v) for k, v in (parameters or {}).items()]
        node = ProprioceptionNode(bus=bus, context=context, parameter_overrides=overrides)
        costs = []
        bus.subscribe(topics.GAIT_COSTS, costs.append)
        replay_into_graph(str(bag), bus, warn=lambda _t: None)
        rows = [
            (
                m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                m.vector.x,
                m.vector.y,
                m.vector.z,
            )
            for m in costs
        ]
        counters = {**node.counters, **node.diagnostic_values()}
        return np.array(rows, dtype=np.float64).reshape(-1, 4), counters
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.shutdown(context=context)
