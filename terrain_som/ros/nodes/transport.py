"""How a node's subscriptions, timers and publishers are wired: DDS or the in-process bus.

:func:`transport_for` chooses; both transports have the same small interface, so a node
never asks which one it runs on.  Periods are seconds (of bag time on the bus, of the node
or the steady clock over DDS).  See docs/design/nodes.md (transport).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Callable

from terrain_som.ros.bus import BusPublisher, LocalBus
from terrain_som.ros.nodes import qos as adaptive
from terrain_som.ros.shared_input import SHARED_INPUTS


@dataclass
class Subscription:
    """A subscription a node asked for; made on activation, removed on deactivation."""

    msg_type: type
    topic: str
    callback: Callable
    qos: Any  # a QoSProfile or a topics.AdaptiveQos
    name: str
    handle: Any = None  # the rclpy Subscription (DDS, a bus's external topic) or True (bus)
    reliable: bool | None = None  # adaptive: what the current subscription is
    raw: bool = False  # DDS: the callback gets the serialized CDR bytes
    shared: bool = False  # DDS: one subscription for the process (shared_input)
    shared_key: Any = None  # the shared subscription joined (handle: its rclpy one)


@dataclass
class Periodic:
    """Periodic work a node asked for; a timer while the node is active."""

    period: float
    callback: Callable
    rate_param: str | None
    handle: Any = None  # rclpy Timer or a LocalBus entry
    steady: bool = False  # DDS: on the steady clock, whatever use_sim_time says


class BusTransport:
    """The in-process bus: callbacks and periodic work driven by the replay."""

    #: Subscriptions hand message objects, never serialized bytes.
    serialized = False

    def __init__(self, node, bus: LocalBus) -> None:
        self.node, self.bus = node, bus

    def publisher(self, pub, topic: str) -> Any:
        """Wrap a lifecycle publisher of ``topic`` so that it also feeds the bus."""
        return BusPublisher(pub, self.bus, self.node.resolve_topic_name(topic))

    def start(self, subs: list[Subscription], periodics: list[Periodic]) -> None:
        for sub in subs:
            topic = self.node.resolve_topic_name(sub.topic)
            if self.bus.is_external(topic):
                sub.handle = self.bridge(sub)
            else:
                self.bus.subscribe(topic, sub.callback)
                sub.handle = True
        for per in periodics:
            per.handle = self.bus.add_periodic(per.period, per.callback)

    def bridge(self, sub: Subscription) -> Any:
        """Subscribe an external topic over DDS; its messages wait in the bus's inbox."""
        qos = sub.qos.reliable if adaptive.is_adaptive(sub.qos) else sub.qos
        post, callback = self.bus.post, sub.callback
        return self.node.create_subscription(
            sub.msg_type, sub.topic, lambda msg: post(callback, msg), qos
        )

    def stop(self, subs: list[Subscription], periodics: list[Periodic]) -> None:
        for sub in subs:
            if sub.handle is not None and sub.handle is not True:  # an external topic's
                self.node.destroy_subscription(sub.handle)
                sub.handle = None
            if sub.handle is not None:
                self.bus.unsubscribe(self.node.resolve_topic_name(sub.topic), sub.callback)
                sub.handle, sub.reliable = None, None
        for per in periodics:
            if per.handle is not None:
                self.bus.remove_periodic(per.handle)
                per.handle = None

    def rate(self, per: Periodic) -> float:
        """Rate [Hz] of a running periodic."""
        return 1.0 / per.handle[0]  # bus entry: [period, cb, due]

    def has_readers(self, pub) -> bool:
        """Tell whether a DDS reader or a callback on the bus takes ``pub``'s messages."""
        return pub.get_subscription_count() > 0 or bool(self.bus.callbacks.get(pub.topic))

    def now(self) -> float:
        """Return the replay's bag time [s] (its periodics' clock); the node's before."""
        now = self.bus.now
        return self.node.get_clock().now().nanoseconds * 1e-9 if now is None else now

    def retime(self, per: Periodic) -> None:
        """Give a running periodic its new ``per.period``."""
        if per.handle is not None:
            self.bus.set_period(per.handle, per.period)


class DdsTransport:
    """DDS: rclpy subscriptions (adaptive QoS, shared inputs) and timers."""

    #: ``raw`` subscriptions hand the serialized CDR bytes.
    serialized = True

    def __init__(self, node) -> None:
        self.node = node
        self.subs: list[Subscription] = []
        self.qos_timer = None
        # held while subscriptions are made or removed: the QoS timer may run in another
        # executor thread while a lifecycle transition removes them
        self.lock = threading.RLock()
        self.incompatible_logged: set[str] = set()

    def publisher(self, pub, topic: str) -> Any:
        return pub

    def start(self, subs: list[Subscription], periodics: list[Periodic]) -> None:
        with self.lock:
            self.subs = subs
            for sub in subs:
                self.subscribe(sub)
        node = self.node
        for per in periodics:
            clock = adaptive.steady_clock() if per.steady else None
            per.handle = node.create_timer(per.period, per.callback, clock=clock)
        if any(adaptive.is_adaptive(s.qos) for s in subs):
            # steady clock: under use_sim_time the graph must be watched before /clock runs
            self.qos_timer = node.create_timer(
                adaptive.QOS_POLL_S, self.poll_qos, clock=adaptive.steady_clock()
            )

    def stop(self, subs: list[Subscription], periodics: list[Periodic]) -> None:
        with self.lock:
            if self.qos_timer is not None:
                self.node.destroy_timer(self.qos_timer)
                self.qos_timer = None
            for sub in subs:
                self.unsubscribe(sub)
            for per in periodics:
                if per.handle is not None:
                    self.node.destroy_timer(per.handle)
                    per.handle = None

    def has_readers(self, pub) -> bool:
        """Tell whether a DDS reader takes ``pub``'s messages."""
        return pub.get_subscription_count() > 0

    def now(self) -> float:
        """Return the node's clock [s] (/clock under use_sim_time)."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def rate(self, per: Periodic) -> float:
        return 1e9 / per.handle.timer_period_ns

    def retime(self, per: Periodic) -> None:
        if per.handle is not None:
            per.handle.timer_period_ns = int(round(per.period * 1e9))

    def poll_qos(self) -> None:
        """Timer: follow the publishers' QoS of adaptive subscriptions."""
        with self.lock:
            if self.qos_timer is not None:  # None: deactivated meanwhile
                adaptive.adapt(self.node, self.subs, self.subscribe, self.unsubscribe)

    def subscribe(self, sub: Subscription) -> None:
        node, qos = self.node, sub.qos
        if adaptive.is_adaptive(qos):
            offered = adaptive.offered_reliable(node, sub.topic)
            if offered is None:
                return  # no publisher yet: subscribe once one appears (poll_qos)
            sub.reliable = offered
            qos = qos.reliable if offered else qos.best_effort
        events = adaptive.qos_events(node, sub.topic, qos, sub.name, self.incompatible_logged)
        if sub.shared:
            sub.shared_key = SHARED_INPUTS.join(
                node, sub.msg_type, sub.topic, qos, sub.callback, events
            )
            sub.handle = SHARED_INPUTS.subscription(sub.shared_key)
            return
        sub.handle = node.create_subscription(
            sub.msg_type, sub.topic, sub.callback, qos, event_callbacks=events, raw=sub.raw
        )

    def unsubscribe(self, sub: Subscription) -> None:
        if sub.handle is None:
            return
        if sub.shared:
            SHARED_INPUTS.leave(self.node, sub.shared_key, sub.callback)
            sub.shared_key = None
        else:
            self.node.destroy_subscription(sub.handle)
        sub.handle, sub.reliable = None, None


def transport_for(node, bus: LocalBus | None) -> BusTransport | DdsTransport:
    """Return the bus transport when ``bus`` is given, DDS otherwise."""
    return DdsTransport(node) if bus is None else BusTransport(node, bus)
