"""Test helper: terrain_som nodes and a probe node in one process, over real DDS.

Each graph has its own rclpy Context; an executor spins in a background thread.  Tests
wait for publishers and subscriptions to match before asserting (there is no
intra-process transport in rclpy).  The ROS domain is isolated by conftest.py.
"""

from __future__ import annotations

import threading
import time

import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter


def overrides(values: dict) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


class RosGraph:
    """Start nodes (class -> parameter overrides) plus a 'probe' node for the test."""

    def __init__(self, nodes: dict, threads: int = 2) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.nodes = [
            cls(context=self.context, parameter_overrides=overrides(p)) for cls, p in nodes.items()
        ]
        self.probe = rclpy.create_node('probe', context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=threads, context=self.context)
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
        """How many of the graph's nodes subscribe to ``topic`` (while active)."""
        name = self.probe.resolve_topic_name(topic)
        return sum(
            1
            for n in self.nodes
            for s in getattr(n, '_subs', ())
            if n.resolve_topic_name(s.topic) == name
        )

    def publisher(self, msg_type, topic: str, qos, wait: bool = True):
        """A probe publisher; waits until every node that subscribes to ``topic`` matched.

        The nodes subscribe to driver topics once they see a publisher (adapting to its
        QoS), so messages published before that would reach only some of them.
        """
        pub = self.probe.create_publisher(msg_type, topic, qos)
        if wait:
            n = max(1, self.subscribers_of(topic))
            self.wait_for(lambda: pub.get_subscription_count() >= n, 20.0, f'{topic} to match')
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
