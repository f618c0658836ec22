"""In-process delivery of messages between nodes, for deterministic replay.

When nodes share a :class:`LocalBus`, a message published by one is handed synchronously
to the callbacks of the others that subscribe to the same topic (and still goes out over
DDS for inspection); their DDS subscriptions and timers are not created: the replay
driver delivers bag messages with :meth:`LocalBus.dispatch` and fires the periodic
callbacks by bag time with :meth:`LocalBus.tick`.  Result: the same output for the same
bag, at any speed.

Topics given as ``external`` come from another process (a fleet learner on another
computer): a node's subscription to one is a DDS subscription whose messages wait in the
bus's inbox until the replay hands them over between two bag messages (:meth:`drain`).
That part is not deterministic: it depends on when the other process answers.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any


def _resolved(topic: str) -> str:
    """Resolve in the root namespace (the bus's): a relative name 'odom' is '/odom'."""
    return topic if topic.startswith('/') else '/' + topic


class LocalBus:
    """Topic -> callbacks of the nodes in this process, and their periodic work by bag time.

    Topics are resolved names (a relative name is taken in the root namespace), the names a
    bag records.
    """

    def __init__(self, external: Iterable[str] = ()) -> None:
        self.callbacks: dict[str, list[Callable]] = {}
        #: resolved topics taken over DDS, not from the nodes on the bus
        self.external = frozenset(_resolved(t) for t in external)
        #: (callback, message) received over DDS on an external topic, not yet handed over
        self.inbox: deque = deque()
        self.periodic: list[list] = []  # [period s, callback, next due bag time]
        self.now: float | None = None  # bag time [s] of the last tick
        # bag times [s] between which no periodic is due (tick's shortcut)
        self._quiet_floor, self._quiet_until = math.inf, -math.inf

    def subscribe(self, topic: str, callback: Callable) -> None:
        self.callbacks.setdefault(_resolved(topic), []).append(callback)

    def unsubscribe(self, topic: str, callback: Callable) -> None:
        """Remove a callback given to :meth:`subscribe` (a node was deactivated)."""
        topic = _resolved(topic)
        self.callbacks[topic] = [c for c in self.callbacks.get(topic, []) if c is not callback]

    def dispatch(self, topic: str, msg: Any) -> None:
        for cb in self.callbacks.get(_resolved(topic), ()):
            cb(msg)

    def is_external(self, topic: str) -> bool:
        """Tell whether ``topic`` comes over DDS from another process (see ``external``)."""
        return _resolved(topic) in self.external

    def post(self, callback: Callable, msg: Any) -> None:
        """Queue ``msg`` for ``callback`` (any thread: a DDS callback of an external topic)."""
        self.inbox.append((callback, msg))

    def drain(self) -> int:
        """Hand the queued external messages to their callbacks, in arrival order; count them."""
        n = 0
        inbox = self.inbox
        while inbox:
            callback, msg = inbox.popleft()
            callback(msg)
            n += 1
        return n

    def add_periodic(self, period: float, callback: Callable) -> list:
        entry = [period, callback, None]
        self.periodic.append(entry)
        self._quiet_until = -math.inf
        return entry

    def remove_periodic(self, entry: list) -> None:
        """Remove an entry made by :meth:`add_periodic`."""
        self.periodic = [e for e in self.periodic if e is not entry]

    def set_period(self, entry: list, period: float) -> None:
        """Give an entry of :meth:`add_periodic` a new period [s] (from its next firing)."""
        entry[0] = period
        self._quiet_until = -math.inf

    def tick(self, now: float) -> None:
        """Fire every periodic callback that is due at bag time ``now`` [s].

        A callback fires when its time is due or the bag time jumped back (by more than
        two periods); between two such times a tick only compares two numbers.
        """
        self.now = now
        if self._quiet_floor <= now < self._quiet_until:
            return
        for entry in self.periodic:
            period, cb, due = entry
            if due is None or now >= due or now < due - 2 * period:
                entry[2] = now + period
                if due is not None:
                    cb()
        entries = self.periodic  # (a callback may have added or removed one)
        if any(e[2] is None for e in entries):
            self._quiet_until = -math.inf
        else:
            self._quiet_until = min((e[2] for e in entries), default=math.inf)
            self._quiet_floor = max((e[2] - 2 * e[0] for e in entries), default=-math.inf)

    def flush(self) -> None:
        """Fire every periodic callback once (end of a replay)."""
        for _, cb, _ in self.periodic:
            cb()


class BusPublisher:
    """A DDS publisher that also hands each message to the local bus."""

    def __init__(self, publisher, bus: LocalBus, topic: str) -> None:
        self.publisher, self.bus, self.topic = publisher, bus, topic

    def publish(self, msg: Any) -> None:
        self.publisher.publish(msg)
        if getattr(self.publisher, 'is_activated', True):  # lifecycle: only while active
            self.bus.dispatch(self.topic, msg)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.publisher, name)
