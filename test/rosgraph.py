"""Test helper: terrain_som nodes and a probe node in one process, over real DDS.

Each graph has its own rclpy Context; an executor spins in a background thread.  Tests
wait for publishers and subscriptions to match before asserting (there is no
intra-process transport in rclpy).  The ROS domain is isolated by conftest.py.
"""

from __future__ import annotations

import threading
import time

import rclpy
from rclpy.parameter import Parameter

from terrain_som.ros.compose import executor_for
from terrain_som.ros.shared_input import SHARED_INPUTS


def overrides(values: dict) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


class RosGraph:
    """Start nodes (class -> parameter overrides) plus a 'probe' node for the test."""

    def __init__(self, nodes: dict, threads: int = 1) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.nodes = [
            cls(context=self.context, parameter_overrides=overrides(p)) for cls, p in nodes.items()
        ]
        self.probe = rclpy.create_node('probe', context=self.context)
        # One thread, as terrain_som compose runs by default: rclpy's MultiThreadedExecutor
        # holds the GIL long enough that the test's own publishing loop slowed 30-fold
        # (a 2 ms sleep took 60-90 ms), so a test paced by it took minutes on a loaded machine.
        self.executor = executor_for(threads, context=self.context)
        for n in [*self.nodes, self.probe]:
            self.executor.add_node(n)
        self.received: dict[str, list] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def node(self, cls):
        return next(n for n in self.nodes if isinstance(n, cls))

    def collect(self, msg_type, topic: str, qos) -> list:
        """Subscribe the probe to ``topic``; messages are appended to the returned list."""
        box = self.received.setdefault(topic, [])

        def cb(msg):
            with self._lock:
                box.append(msg)

        self.probe.create_subscription(msg_type, topic, cb, qos)
        return box

    def subscribers_of(self, topic: str) -> int:
        """How many DDS readers of ``topic`` the graph's nodes make (while active)."""
        name = self.probe.resolve_topic_name(topic)
        own = sum(
            1
            for n in self.nodes
            for s in getattr(n, '_subs', ())
            if n.resolve_topic_name(s.topic) == name and not s.shared
        )
        shared = any(
            s.shared
            for n in self.nodes
            for s in getattr(n, '_subs', ())
            if n.resolve_topic_name(s.topic) == name
        )
        return own + int(shared)  # the nodes that share a subscription share one reader

    def publisher(self, msg_type, topic: str, qos, wait: bool = True):
        """A probe publisher; waits until every node that subscribes to ``topic`` matched.

        The nodes subscribe to driver topics once they see a publisher (adapting to its
        QoS), so messages published before that would reach only some of them.
        """
        pub = self.probe.create_publisher(msg_type, topic, qos)
        if wait:
            n = max(1, self.subscribers_of(topic))
            self.wait_for(lambda: pub.get_subscription_count() >= n, 20.0, f'{topic} to match')
            # nodes that share a reader join it each on its own QoS poll
            name = self.probe.resolve_topic_name(topic)
            sharing = sum(
                1
                for nd in self.nodes
                for s in getattr(nd, '_subs', ())
                if nd.resolve_topic_name(s.topic) == name and s.shared
            )
            self.wait_for(
                lambda: SHARED_INPUTS.listeners(self.context, name) >= sharing,
                20.0,
                f'{sharing} node(s) to share {topic}',
            )
        return pub

    def wait_matched_publishers(self, topic: str, n: int = 1, timeout: float = 20.0) -> None:
        self.wait_for(
            lambda: self.probe.count_publishers(topic) >= n,
            timeout,
            f'{n} publisher(s) on {topic}',
        )

    @staticmethod
    def wait_for(predicate, timeout: float = 20.0, what: str = 'condition') -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return
            time.sleep(0.02)
        raise AssertionError(f'timed out after {timeout} s waiting for {what}')

    def _spin(self) -> None:
        # spin_once with a timeout and our own stop flag: Executor.shutdown() while spin()
        # is about to wait can leave the thread waiting forever on the destroyed guard
        # condition (seen here), and destroy_node() then hangs on the node it still holds.
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)
        self.executor.shutdown(timeout_sec=5.0)
        for n in self.nodes:
            close = getattr(n, 'close', None)
            if close:
                close()
            n.destroy_node()
        self.probe.destroy_node()
        rclpy.shutdown(context=self.context)

    def __enter__(self) -> 'RosGraph':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def feed_bag(g: RosGraph, bag, counters: dict, qos=None, start_s=None, end_s=None) -> dict:
    """Publish a bag's input messages in bag order, paced by the nodes' receive counters.

    ``counters`` maps topic -> (node, counter name); other topics are skipped.  ``qos``
    maps topic -> QoSProfile (default: reliable, depth 10 for the camera, 1000 otherwise).
    ``start_s`` / ``end_s`` [s] after the bag's first message select a time slice;
    ``g.feeders`` keeps the publishers, so later slices reuse them.  Reliable: each cloud,
    and every 1000th message of the other streams, waits until all sent have been taken.
    Best effort: losses are allowed and the waits (each cloud, every 100th message) only
    pace the feed.
    Return topic -> messages sent in this call.
    """
    from rclpy.qos import ReliabilityPolicy
    from rclpy.serialization import deserialize_message

    from terrain_som.ros import topics
    from terrain_som.ros.bag import iter_bag, message_class

    pubs = g.__dict__.setdefault('feeders', {})
    total = g.__dict__.setdefault('fed', {})  # sent per topic over every call
    sent: dict[str, int] = {}
    first = None
    camera = topics.absolute(topics.CAMERA_POINTS)
    for m in iter_bag(str(bag)):
        first = m.stamp_ns if first is None else first
        t = (m.stamp_ns - first) * 1e-9
        if m.topic not in counters or (start_s is not None and t < start_s):
            continue
        if end_s is not None and t >= end_s:
            break
        if m.topic not in pubs:
            q = (qos or {}).get(m.topic)
            if q is None:
                q = topics.reliable_qos(10 if m.topic == camera else 1000)
            pubs[m.topic] = g.publisher(message_class(m.msgtype), m.topic, q)
        pub = pubs[m.topic]
        pub.publish(deserialize_message(m.rawdata, message_class(m.msgtype)))
        sent[m.topic] = sent.get(m.topic, 0) + 1
        total[m.topic] = want = total.get(m.topic, 0) + 1
        node, key = counters[m.topic]
        lossless = pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
        every = 1 if m.topic == camera else (1000 if lossless else 100)
        if want % every:
            continue
        if lossless:
            g.wait_for(
                lambda n=node, k=key, w=want: n.counters[k] >= w, 30, f'{m.topic} to be taken'
            )
        else:
            end = time.monotonic() + (5.0 if m.topic == camera else 2.0)
            while node.counters[key] < want and time.monotonic() < end:
                time.sleep(0.005)
    return sent
