"""Adaptive QoS of driver subscriptions over DDS, and their QoS events.

An ``auto`` subscription (:class:`terrain_som.ros.topics.AdaptiveQos`) is made once a
publisher is seen, reliable when every publisher offers reliable, best effort otherwise,
and made again when the publishers change; polled every :data:`QOS_POLL_S` s of the steady
clock.  See docs/design/nodes.md (adaptive QoS).
"""

from __future__ import annotations

from typing import Any, Callable

from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import ReliabilityPolicy

from terrain_som.ros import topics

#: Seconds between two checks of the publishers' QoS of adaptive subscriptions.
QOS_POLL_S = 0.5


def steady_clock() -> Clock:
    """Return the steady clock: timers on it run at wall rate whatever ``use_sim_time`` says."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def offered_reliable(node, topic: str) -> bool | None:
    """Tell whether every publisher of ``topic`` offers reliable (None: no publisher)."""
    infos = node.get_publishers_info_by_topic(node.resolve_topic_name(topic))
    if not infos:
        return None
    return all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)


def is_adaptive(qos: Any) -> bool:
    """Whether ``qos`` is an ``auto`` profile (resolved against the publishers)."""
    return isinstance(qos, topics.AdaptiveQos)


def qos_events(node, topic: str, qos, name: str, logged: set[str]) -> Any:
    """Event callbacks of a subscription: count lost samples, log incompatible QoS once.

    ``node`` is a TerrainSomNode (its counters, ``input_lost`` and logger); ``logged``
    holds the topics whose incompatibility was logged already.
    """

    def lost(event) -> None:
        # DDS saw a gap in the writer's sequence numbers (best effort): never delivered
        n = int(event.total_count_change)
        if n > 0:
            node.counters[f'{name or topic}.lost'] += n
            node.input_lost(name or topic, n)

    def incompatible(event) -> None:
        node.counters[f'qos.incompatible.{topic}'] += 1
        if topic in logged:
            return
        logged.add(topic)
        offered = [
            f'{i.qos_profile.reliability.name.lower()}/{i.qos_profile.durability.name.lower()}'
            for i in node.get_publishers_info_by_topic(node.resolve_topic_name(topic))
        ]
        node.get_logger().warning(
            f'{topic}: incompatible QoS: this node requests '
            f'{qos.reliability.name.lower()}/{qos.durability.name.lower()}, the publishers '
            f'offer {", ".join(offered) or "?"} (set the reliability parameter to auto)'
        )

    return SubscriptionEventCallbacks(incompatible_qos=incompatible, message_lost=lost)


def adapt(node, subs: list, subscribe: Callable, unsubscribe: Callable) -> None:
    """Subscribe adaptive ``subs`` that got publishers; subscribe again on a change."""
    for sub in subs:
        if not is_adaptive(sub.qos):
            continue
        offered = offered_reliable(node, sub.topic)
        if offered is None or offered == sub.reliable:
            continue
        if sub.handle is not None:
            node.get_logger().info(
                f'{sub.topic}: publishers now offer '
                f'{"reliable" if offered else "best effort"}: subscribing again'
            )
            unsubscribe(sub)
        subscribe(sub)
        kind = 'reliable' if offered else 'best effort'
        node.counters[f'{sub.name}.qos_{kind.replace(" ", "_")}'] += 1
