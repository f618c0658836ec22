"""One DDS subscription per process for a stream that several nodes take (odometry).

The first node that asks hosts one rclpy subscription whose callback hands each message
to every node that asked, in order; nodes with another QoS or type get their own.  The
subscription moves to another node when its host is cleaned up.  All nodes of a process
must be in one executor.  See docs/design/nodes.md (shared inputs).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


def qos_key(qos: Any) -> tuple:
    """Return what makes two subscriptions interchangeable: reliability, history, depth..."""
    return (int(qos.reliability), int(qos.history), int(qos.depth), int(qos.durability))


@dataclass
class _Entry:
    msg_type: type
    topic: str  # resolved name
    qos: Any
    event_callbacks: Any
    host: Any = None  # the node whose rclpy subscription this is
    handle: Any = None
    listeners: list[tuple[Any, Callable]] = field(default_factory=list)

    def dispatch(self, msg: Any) -> None:
        for _, callback in tuple(self.listeners):
            callback(msg)  # a node's guarded callback: never raises


class SharedInputs:
    """The shared subscriptions of one process, keyed by context, topic, type and QoS."""

    def __init__(self) -> None:
        self._entries: dict[tuple, _Entry] = {}
        self._lock = threading.Lock()

    def join(
        self, node: Any, msg_type: type, topic: str, qos: Any, callback: Callable, events=None
    ) -> tuple:
        """Hand ``node``'s ``callback`` every message of ``topic``; return the key to leave."""
        name = node.resolve_topic_name(topic)
        key = (id(node.context), name, msg_type, qos_key(qos))
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                entry = _Entry(msg_type, name, qos, events)
                self._host(entry, node)
                self._entries[key] = entry
            entry.listeners.append((node, callback))
        return key

    def leave(self, node: Any, key: tuple, callback: Callable) -> None:
        """Stop handing ``callback`` messages; the subscription goes with its last listener."""
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                return
            entry.listeners = [
                (n, c) for n, c in entry.listeners if not (n is node and c is callback)
            ]
            if not entry.listeners:
                self._unhost(entry)
                del self._entries[key]

    def release(self, node: Any) -> None:
        """``node`` goes away: move the subscriptions it hosts to one of their listeners.

        Once the context is shut down (SIGTERM, Ctrl-C) nothing is moved: every node goes.
        """
        with self._lock:
            for key, entry in list(self._entries.items()):
                if entry.host is not node:
                    continue
                others = [n for n, _ in entry.listeners if n is not node]
                self._unhost(entry)
                if not others or not node.context.ok():
                    del self._entries[key]
                    continue
                self._host(entry, others[0])
                others[0].get_logger().info(
                    f'{entry.topic}: the shared subscription moved here from '
                    f'{node.get_name()} (samples published meanwhile may be missed)'
                )

    def subscription(self, key: tuple) -> Any:
        """Return the rclpy subscription of the shared input ``key`` now (or None)."""
        with self._lock:
            entry = self._entries.get(key)
            return None if entry is None else entry.handle

    def readers(self, context: Any, topic: str) -> int:
        """How many DDS readers of the resolved ``topic`` the shared inputs hold."""
        with self._lock:
            return sum(1 for k in self._entries if k[0] == id(context) and k[1] == topic)

    def hosts(self, context: Any, topic: str) -> list:
        """Return the nodes that host the shared readers of the resolved ``topic``."""
        with self._lock:
            return [
                e.host for k, e in self._entries.items() if k[0] == id(context) and k[1] == topic
            ]

    def listeners(self, context: Any, topic: str) -> int:
        """How many node callbacks take the resolved ``topic`` through the shared inputs."""
        with self._lock:
            return sum(
                len(e.listeners)
                for k, e in self._entries.items()
                if k[0] == id(context) and k[1] == topic
            )

    @staticmethod
    def _host(entry: _Entry, node: Any) -> None:
        entry.host = node
        entry.handle = node.create_subscription(
            entry.msg_type,
            entry.topic,
            entry.dispatch,
            entry.qos,
            event_callbacks=entry.event_callbacks,
        )

    @staticmethod
    def _unhost(entry: _Entry) -> None:
        if entry.handle is not None:
            try:
                entry.host.destroy_subscription(entry.handle)
            except Exception:  # noqa: BLE001 - the host's context may be gone already
                pass
        entry.host, entry.handle = None, None


#: The shared inputs of this process.
SHARED_INPUTS = SharedInputs()
