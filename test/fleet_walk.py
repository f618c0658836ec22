"""Test helper: namespaced learner nodes walked by synthetic messages on a LocalBus.

A robot walks along x at 0.1 m/s over one features cloud of random cells (10 Hz poses,
one gait cycle per 10 s), so its learner pairs and stores about 20 descriptors a cycle
through its real callbacks.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter

from terrain_som.core.descriptor import feature_cloud_dtype
from terrain_som.ros import topics
from terrain_som.ros.conversions import seconds_to_stamp
from terrain_som.ros.pointcloud import array_to_pointcloud2
from terrain_som.ros.samples import decode_samples

#: A learner that never refits (the fleet's tests look at what it stores).
LEARNER = {'min_samples': 10**6}
#: A small fleet schedule: refits at 40, 80, ... samples.
FLEET = {'min_samples': 40, 'retrain_every': 40, 'epochs': 20, 'rows': 5, 'cols': 5}


def learner(bus, context, ns: str, state, **params):
    """A learner node in namespace ``ns`` on ``bus``, its state in ``state``."""
    from terrain_som.ros.nodes.learner_node import LearnerNode

    values = {**LEARNER, 'state_dir': str(state), **params}
    over = [Parameter(k, value=v) for k, v in values.items()]
    return LearnerNode(bus=bus, context=context, namespace=ns, parameter_overrides=over)


def fleet(bus, context, robots, state, **params):
    """A fleet node (namespace /fleet) of ``robots`` on ``bus``."""
    from terrain_som.ros.nodes.fleet_node import FleetNode

    values = {**FLEET, 'robots': list(robots), 'state_dir': str(state), **params}
    over = [Parameter(k, value=v) for k, v in values.items()]
    return FleetNode(bus=bus, context=context, parameter_overrides=over)


class Walk:
    """One robot's walk in namespace ``ns``: call :meth:`cycles` to walk on."""

    def __init__(self, bus, ns: str, profile: str, seed: int, y: float = 0.0) -> None:
        self.bus, self.ns, self.y = bus, ns, y
        self.rng = np.random.default_rng(seed)
        self.t0 = 1000.0 + seed
        self.k = 0  # poses sent
        dtype = feature_cloud_dtype(profile)
        xs = np.arange(-1.0, 30.0, 0.1) + 0.05
        ys = np.arange(y - 0.5, y + 0.5, 0.1) + 0.05
        X, Y = np.meshgrid(xs, ys)
        arr = np.zeros(X.size, dtype)
        arr['x'], arr['y'], arr['count'] = X.ravel(), Y.ravel(), 100
        for f in dtype.names:
            if f not in ('x', 'y', 'z', 'count'):
                arr[f] = self.rng.uniform(0.0, 1.0, X.size)
        self.cloud = array_to_pointcloud2(arr, 'odom', self.t0)
        self.sent_cloud = False

    def topic(self, name: str) -> str:
        return topics.absolute(name, self.ns)

    def cycles(self, n: int) -> None:
        """Walk ``n`` more gait cycles (poses to 0.1 s past the last one's end)."""
        bus = self.bus
        if not self.sent_cloud:
            bus.dispatch(self.topic(topics.FEATURES), self.cloud)
            self.sent_cloud = True
        end_k = self.k + 100 * n
        while self.k <= end_k:
            t = self.t0 + 0.1 * self.k
            odom = Odometry()
            odom.header.stamp = seconds_to_stamp(t)
            odom.header.frame_id, odom.child_frame_id = 'odom', 'base_link'
            odom.pose.pose.position.x, odom.pose.pose.position.y = 0.01 * self.k, self.y
            odom.pose.pose.orientation.w = 1.0
            bus.tick(t)
            bus.dispatch(self.topic(topics.ODOM), odom)
            if self.k % 100 == 1 and self.k > 1:  # the cycle that ended 0.1 s ago
                costs = Vector3Stamped()
                costs.header.stamp = seconds_to_stamp(t - 0.1)
                c = costs.vector
                c.x, c.y, c.z = 10.0 + 4.0 * self.rng.random(), 0.05, 1e-4 * self.rng.random()
                bus.dispatch(self.topic(topics.GAIT_COSTS), costs)
            self.k += 1


def batches(msgs) -> list:
    """Decode samples messages."""
    return [decode_samples(m) for m in msgs]


def joined(msgs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(seq, stamps, X) of the samples of ``msgs``, concatenated in order."""
    bs = batches(msgs)
    seq = np.concatenate([b.first_seq + np.arange(len(b.stamps)) for b in bs])
    return seq, np.concatenate([b.stamps for b in bs]), np.concatenate([b.X for b in bs])
