"""DDS replay: a bag published with its recorded QoS, /clock from bag time, no loss.

Publishers are reliable and KEEP_ALL; the end waits for every reader to acknowledge
everything and names the topics it could not make sure of.  docs/design/replay.md.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Iterable

from terrain_som.ros import topics as contract
from terrain_som.ros.replay.selection import TopicSelector, plan_topic
from terrain_som.ros.replay.stats import ReplayStats, warn_stderr

_POLICIES = {
    'history': 'HistoryPolicy',
    'reliability': 'ReliabilityPolicy',
    'durability': 'DurabilityPolicy',
    'liveliness': 'LivelinessPolicy',
}


def publish_qos(recorded: list[dict] | None, max_speed: bool, override: dict | None = None):
    """QoS to publish a recorded topic with, then ``override`` (a normalized profile).

    By default reliable, with the recorded durability (transient local if a recorded
    publisher offered it): a reliable publisher matches best-effort *and* reliable
    subscriptions (the nodes subscribe /odom, /imu/data and /battery_state reliably; a
    best-effort replay would reach none).  KEEP_ALL: a volatile writer frees a sample
    once every reader acknowledged it, and never drops one that a reader still needs
    (KEEP_LAST 100 did: a reader that missed a sample for 100 newer ones lost it).
    ``max_speed`` is accepted for the callers and changes nothing.
    """
    import rclpy.qos as q
    from rclpy.duration import Duration

    durability = q.DurabilityPolicy.VOLATILE
    if any(p.get('durability') == 'transient_local' for p in recorded or ()):
        durability = q.DurabilityPolicy.TRANSIENT_LOCAL
    profile = q.QoSProfile(
        history=q.HistoryPolicy.KEEP_ALL,
        depth=0,
        reliability=q.ReliabilityPolicy.RELIABLE,
        durability=durability,
    )
    for key, value in (override or {}).items():
        if key in _POLICIES:
            policy = getattr(q, _POLICIES[key])
            if value.upper() not in policy.__members__:
                raise ValueError(f'QoS {key} {value!r} is not known to this rclpy')
            setattr(profile, key, policy[value.upper()])
        elif key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
            setattr(profile, key, Duration(seconds=value['sec'], nanoseconds=value['nsec']))
        else:
            setattr(profile, key, value)
    return profile


#: Seconds the end of a DDS replay waits for every reader to acknowledge everything.
ACK_TIMEOUT_S = 30.0
#: /clock messages per wall second of a DDS replay (``ros2 bag play --clock``'s default).
CLOCK_HZ = 40.0
#: Seconds a publish may wait for the readers to make room in a writer's history.
STALL_TIMEOUT_S = 60.0


class ReplayStalledError(RuntimeError):
    """The readers of a DDS replay took nothing for :data:`STALL_TIMEOUT_S`."""


def _publish(pub, data: bytes, stats: 'ReplayStats') -> None:
    """Publish ``data``; while the writer's history is full, wait for the readers.

    A KEEP_ALL writer holds every sample some reader has not acknowledged, up to Fast
    DDS's resource limit (5,000 samples): a reader that falls that far behind makes
    ``publish`` fail.  The replay then waits for acknowledgements and tries again (it
    falls behind its rate instead of losing the sample or dying); ``stats.stalls`` counts
    the waits.  Raises :class:`ReplayStalledError` after :data:`STALL_TIMEOUT_S` without room.
    """
    from rclpy.duration import Duration
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    deadline = time.monotonic() + STALL_TIMEOUT_S
    while True:
        try:
            pub.publish(data)
            return
        except _rclpy.RCLError:
            if time.monotonic() > deadline:
                raise ReplayStalledError(
                    f'{pub.topic_name}: the readers took nothing for {STALL_TIMEOUT_S:.0f} s'
                ) from None
            stats.stalls += 1
            pub.wait_for_all_acked(Duration(seconds=0.5))


def replay_dds(
    bag_path: str,
    rate: float = 1.0,
    max_speed: bool = False,
    topics: Iterable[str] | None = None,
    remap: dict[str, str] | None = None,
    publish_clock: bool = True,
    wait_subscribers: float = 10.0,
    node=None,
    ack_every: int = 20,
    exclude: Iterable[str] | None = None,
    qos_overrides: dict[str, dict] | None = None,
    warn: Callable[[str], None] | None = None,
    clock_hz: float = CLOCK_HZ,
) -> ReplayStats:
    """Publish a bag over DDS (rclpy must be initialised); docs/design/replay.md.

    Every readable topic gets a publisher (:func:`publish_qos`, then ``qos_overrides``
    {bag or remapped topic name: normalized profile}); skipped ones one ``warn(text)``.
    Waits up to ``wait_subscribers`` [s] for every publisher to match subscriptions, and
    for their number to settle, before the first message (discovery), and at the end up
    to :data:`ACK_TIMEOUT_S` for the readers to acknowledge what was published (also when
    the bag turns out damaged).  ``stats.not_delivered`` names the topics some reader may
    lack messages of (a reader that matched after the start, readers that did not
    acknowledge everything) with the reason; ``stats.no_reader`` the topics nobody read.
    With ``publish_clock``, /clock is published at most ``clock_hz`` times per wall second
    (0: before every message), each time just before a message and with its bag time, and
    once more at the end with the last message's time.
    """
    import rclpy
    from rosgraph_msgs.msg import Clock

    from terrain_som.ros.bag import bag_info, iter_bag
    from terrain_som.ros.conversions import seconds_to_stamp

    selector = TopicSelector(topics, exclude, remap)
    warn = warn or warn_stderr
    overrides = dict(qos_overrides or {})
    stats = ReplayStats()
    own_node = node is None
    node = node or rclpy.create_node('terrain_som_replay')
    pubs: dict[str, tuple[str, Any]] = {}  # bag topic -> (name played, publisher)
    try:
        info = bag_info(bag_path, tolerant=True)
        used_overrides = set()
        for name, t in info['topics'].items():
            plan = plan_topic(
                name,
                t['storage_type'] or t['type'] or '',
                selector,
                into_graph=False,
                publish_clock=publish_clock,
            )
            stats.plan(plan, warn)
            if plan.action != 'deliver':
                continue
            key = name if name in overrides else plan.out
            used_overrides.add(key)
            qos = publish_qos(t['offered_qos_profiles'], max_speed, overrides.get(key))
            pubs[name] = (plan.out, node.create_publisher(plan.cls, plan.out, qos))
        for key in sorted(set(overrides) - used_overrides):
            warn(f'QoS override for {key!r}: no topic of the bag is played under that name')
        clock_pub = node.create_publisher(Clock, contract.CLOCK, 10) if publish_clock else None
        _wait_for_readers([p for _, p in pubs.values()], wait_subscribers)
        readers = {out: p.get_subscription_count() for out, p in pubs.values()}
        stats.no_reader = sorted(out for out, n in readers.items() if not n)
        t_wall0 = time.perf_counter()
        bag_t0 = None
        clock_period = 1.0 / clock_hz if clock_hz > 0 else 0.0
        next_clock, last_clock = t_wall0, None
        try:
            for m in iter_bag(bag_path):
                out, pub = pubs.get(m.topic, (None, None))
                if pub is None:
                    continue
                t = m.stamp_ns * 1e-9
                if bag_t0 is None:
                    bag_t0 = t
                if not max_speed:
                    delay = (t - bag_t0) / rate - (time.perf_counter() - t_wall0)
                    if delay > 0:
                        time.sleep(delay)
                now = time.perf_counter()
                if clock_pub is not None and (clock_period == 0.0 or now >= next_clock):
                    # the newest message's bag time, just before it is published
                    clock_pub.publish(Clock(clock=seconds_to_stamp(t)))
                    last_clock = t
                    next_clock = max(next_clock + clock_period, now)
                _publish(pub, bytes(m.rawdata), stats)
                stats.count(out, t)
                if max_speed and sum(stats.messages.values()) % ack_every == 0:
                    for _, p in pubs.values():
                        p.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0))
        finally:
            if clock_pub is not None and stats.last_stamp is not None and node.context.ok():
                if last_clock != stats.last_stamp:  # /clock ends at the last message
                    clock_pub.publish(Clock(clock=seconds_to_stamp(stats.last_stamp)))
            # what was published (also before a damaged part of the bag) reaches the readers
            if node.context.ok():
                stats.not_delivered = _check_delivery(pubs.values(), readers, stats.messages)
            stats.wall_time = time.perf_counter() - t_wall0
    finally:
        if own_node:
            node.destroy_node()
    return stats


#: A publisher's reader count must hold still this long [s] before the first message:
#: nodes with adaptive QoS subscribe only after seeing a publisher (a poll every 0.5 s),
#: so the first reader of /odom can match well before the fifth.
SETTLE_S = 1.5


def _check_delivery(pubs, readers: dict[str, int], sent: dict[str, int]) -> dict[str, str]:
    """Wait up to ACK_TIMEOUT_S for all acknowledgements; {topic: why not all delivered}.

    ``pubs`` are (topic, publisher), ``readers`` their reader counts at the first message.
    """
    import rclpy

    out = {}
    deadline = time.monotonic() + ACK_TIMEOUT_S
    for topic, pub in pubs:
        if not sent.get(topic):
            continue
        left = max(deadline - time.monotonic(), 0.01)
        acked = pub.wait_for_all_acked(rclpy.duration.Duration(seconds=left))
        now = pub.get_subscription_count()
        if now > readers[topic]:
            out[topic] = (
                f'{now - readers[topic]} reader(s) matched after the replay started '
                '(they missed what came before)'
            )
        if not acked:
            out[topic] = (
                f'not every reader acknowledged every message within {ACK_TIMEOUT_S:.0f} s'
            )
    return out


def _wait_for_readers(pubs: list, timeout: float) -> None:
    """Wait (up to ``timeout`` [s]) until every publisher has readers and none are joining.

    Discovery takes a moment: without this the first messages go to nobody, or at full
    speed to only the readers that happened to match first.
    """
    deadline = time.monotonic() + timeout
    last, since = None, time.monotonic()
    while time.monotonic() < deadline:
        counts = [p.get_subscription_count() for p in pubs]
        if counts != last:
            last, since = counts, time.monotonic()
        elif all(counts) and time.monotonic() - since >= SETTLE_S:
            return
        time.sleep(0.05)
