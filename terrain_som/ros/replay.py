"""``terrain_som replay``: play a rosbag2 bag (MCAP or sqlite3) to the graph, with /clock.

Two ways to replay:

- over DDS (default): every message is published with its recorded QoS on its (possibly
  remapped) topic, /clock (rosgraph_msgs/Clock) follows bag time so nodes with
  ``use_sim_time`` follow it: ``--clock-hz`` times per wall second (40, as ``ros2 bag
  play --clock``), with the bag time of the newest message (one /clock per message at a
  fast rate was more callbacks than the nodes' /clock subscriptions could take:
  docs/fast_replay.md); ``--rate R`` scales time, ``--max-speed`` publishes as fast
  as the readers acknowledge: ``wait_for_all_acked`` on every publisher after each batch
  of ``ack_every`` messages, so that no reader falls more than a batch behind.  Every
  publisher is reliable and KEEP_ALL (:func:`publish_qos`): a sample a reader has not
  acknowledged is never dropped from the writer's history, so a reader that missed it
  (a node process stalled on a loaded machine, a full shared-memory queue) gets it
  repaired; with KEEP_LAST a burst of newer samples overwrote it first
  (docs/replay_lossless.md).  Fast DDS repairs and acknowledges on its writer heartbeat
  (3 s by default), so the command line gives the replay's writers a 1 ms heartbeat (an
  XML profile, unless ``FASTRTPS_DEFAULT_PROFILES_FILE`` is set already).  At the end the
  replay waits for every reader to acknowledge everything; the topics whose readers did
  not (or that had no reader, or got one after the start) are named in a warning and
  the exit status is 3.  Acknowledged is not processed: a subscriber with a KEEP_LAST
  queue and slower callbacks still drops what it has not taken (the nodes subscribe their
  streams KEEP_ALL); ``--into-graph`` is the deterministic fast replay;
- ``--into-graph``: the five nodes run in this process on a :class:`LocalBus` and each
  message is handed straight to their callbacks in bag order, with their periodic work
  fired by bag time: deterministic (same bag, same result) and as fast as the CPU allows.

Which topics play (as ``ros2 bag play``): every topic of the bag whose message type this
machine can import, filtered by ``--topics`` and ``--exclude`` and renamed by
``--remap``.  A topic whose type cannot be imported (a vendor's or test package that is
not installed here) is skipped with one warning naming the topic and the type; so are
service-event topics (service calls are not replayed) and, over DDS, a recorded /clock
(the replay publishes /clock itself).  /tf and /tf_static are read with rosbags' type
store: ``--into-graph`` hands the nodes lists of ROS-free
:class:`terrain_som.ros.bag.TransformRecord` on the bus topics '/tf' and '/tf_static'
(no tf2_msgs needed); over DDS they are published when tf2_msgs is importable, else
skipped with the one warning.  ``--into-graph`` delivers the nodes' input topics (and
/tf, /tf_static) unless ``--topics`` names others; the topics no node reads are listed
once at the end.  ``--qos-profile-overrides-path FILE`` takes ``ros2 bag play``'s YAML
(topic -> reliability, durability, history, depth, deadline, lifespan, liveliness,
liveliness_lease_duration) for the DDS publishers.

A truncated or corrupted bag ends with a clear error naming the file and where it broke,
after everything before the damage was played.
"""

from __future__ import annotations

import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from terrain_som.ros import topics as contract
from terrain_som.ros.bag import message_class


def parse_remaps(items: Iterable[str]) -> dict[str, str]:
    """``['FROM:=TO', ...]`` -> {FROM: TO}; raises ValueError on a malformed item."""
    out = {}
    for item in items or ():
        src, sep, dst = item.partition(':=')
        if not sep or not src or not dst:
            raise ValueError(f'--remap takes FROM:=TO, got {item!r}')
        out[src] = dst
    return out


_PLAIN_NAME = re.compile(r'^[A-Za-z0-9_/~]+$')


def compile_excludes(items: Iterable[str] | None) -> Callable[[str], bool]:
    """``--exclude`` items -> predicate(topic name) -> excluded.

    An item made of name characters only ('/tf', '/camera/points') excludes exactly that
    topic; any other item is a regular expression searched in the name, as
    ``ros2 bag play --exclude-regex`` does ('/camera/.*', 'image|points').  Raises
    ValueError naming an item that is not a valid expression.
    """
    names, patterns = set(), []
    for item in items or ():
        if _PLAIN_NAME.match(item):
            names.add(item)
            continue
        try:
            patterns.append(re.compile(item))
        except re.error as exc:
            raise ValueError(
                f'--exclude: {item!r} is not a valid regular expression ({exc})'
            ) from None
    return lambda name: name in names or any(p.search(name) for p in patterns)


def load_qos_overrides(path: str | Path) -> dict[str, dict]:
    """Read a ``ros2 bag play --qos-profile-overrides-path`` YAML file.

    The file maps topic names to (partial) QoS profiles: ``reliability`` (reliable,
    best_effort, ...), ``durability`` (volatile, transient_local), ``history``
    (keep_last, keep_all), ``depth``, ``deadline`` / ``lifespan`` /
    ``liveliness_lease_duration`` ({sec, nsec} or seconds), ``liveliness``,
    ``avoid_ros_namespace_conventions``; enums as names or rmw's integers.  Returns
    {topic: normalized profile}; raises ValueError naming the file, topic and key.
    """
    import yaml

    from terrain_som.ros.bag import normalize_qos

    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f'{path}: cannot read QoS overrides ({exc})') from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ValueError(f'{path}: QoS overrides must map topic names to QoS profiles')
    out = {}
    for topic, profile in doc.items():
        where = f'{path}, topic {topic!r}'
        qos = normalize_qos(profile or {}, where, strict=True)
        bad = [k for k, v in qos.items() if v == 'unknown']
        if bad:
            raise ValueError(f'{where}: {bad[0]} must not be unknown')
        out[str(topic)] = qos
    return out


@dataclass
class TopicPlan:
    """What a replay does with one bag topic: 'deliver', 'tf', 'skip', 'filtered', 'unused'."""

    name: str  # in the bag
    out: str  # after remapping
    msgtype: str
    action: str
    reason: str = ''
    cls: type | None = None


class TopicSelector:
    """``--topics``, ``--exclude`` and ``--remap``: which bag topics play, under which names.

    ``topics`` and ``exclude`` match a topic by its bag name or its remapped name.
    """

    def __init__(
        self,
        topics: Iterable[str] | None = None,
        exclude: Iterable[str] | None = None,
        remap: dict[str, str] | None = None,
    ) -> None:
        self.topics = set(topics) if topics else None
        self.excluded = compile_excludes(exclude)
        self.remap = dict(remap or {})

    def out(self, name: str) -> str:
        """Return the name a bag topic is played under."""
        return self.remap.get(name, name)

    def selected(self, name: str) -> bool:
        """Whether the bag topic ``name`` passes --topics and --exclude."""
        out = self.out(name)
        if self.topics is not None and name not in self.topics and out not in self.topics:
            return False
        return not (self.excluded(name) or self.excluded(out))


#: Bus topics --into-graph delivers without --topics: the nodes' inputs and tf.
GRAPH_TOPICS = frozenset(
    {*map(contract.absolute, contract.INPUT_TOPICS), contract.TF, contract.TF_STATIC}
)


def plan_topic(
    name: str, msgtype: str, selector: TopicSelector, into_graph: bool, publish_clock: bool = False
) -> TopicPlan:
    """Decide what a replay does with the bag topic ``name`` of type ``msgtype``.

    Skipped (``action='skip'``, with the reason for the one warning): service events,
    types this machine cannot import (except /tf and /tf_static into the graph, read
    with rosbags' type store) and, over DDS with ``publish_clock``, a recorded /clock.
    Into the graph, importable topics no node reads are 'unused'.
    """
    from terrain_som.ros.bag import TF_TYPE, is_service_event, ros_type_name

    out = selector.out(name)
    plan = TopicPlan(name, out, msgtype, 'deliver')
    if not selector.selected(name):
        plan.action = 'filtered'
        return plan
    deliverable = selector.topics is not None or out in GRAPH_TOPICS
    if is_service_event(name, msgtype):
        plan.action, plan.reason = 'skip', 'service events are not replayed'
        return plan
    if (
        into_graph
        and out in (contract.TF, contract.TF_STATIC)
        and ros_type_name(msgtype) == TF_TYPE
    ):
        plan.action = 'tf' if deliverable else 'unused'
        return plan
    try:
        plan.cls = message_class(msgtype)
    except ValueError as exc:
        plan.action = 'skip'
        plan.reason = f'{exc}; install the package that defines it to replay this topic'
        return plan
    if not into_graph and publish_clock and out == contract.CLOCK:
        plan.action = 'skip'
        plan.reason = (
            'the replay publishes /clock from bag time itself (--no-clock plays the recorded one)'
        )
    elif into_graph and not deliverable:
        plan.action = 'unused'
    return plan


def warn_stderr(text: str) -> None:
    """Print a replay warning on its own line on stderr."""
    print(f'terrain_som replay: warning: {text}', file=sys.stderr, flush=True)


def scan_topics(bag_path: str) -> tuple[dict[str, tuple[str, str]], float]:
    """Topics with messages ({name: (storage type, recorded QoS text)}) and the span [s].

    Damage-tolerant: on a truncated or corrupted bag it returns what was readable, so
    that a replay can still play the messages before the damage and then report it;
    a bag that cannot be opened at all gives ({}, 0.0).
    """
    from terrain_som.ros.bag import BagError, bag_info

    try:
        info = bag_info(bag_path, tolerant=True)
    except BagError:
        return {}, 0.0
    found = {
        name: (t['storage_type'], t['qos']) for name, t in info['topics'].items() if t['count'] > 0
    }
    return found, info['duration_s']


@dataclass
class ReplayStats:
    """What a replay did: messages per topic, bag span [s], wall time [s]."""

    messages: dict[str, int] = field(default_factory=dict)
    first_stamp: float | None = None
    last_stamp: float | None = None
    wall_time: float = 0.0
    error: str | None = None
    skipped: dict[str, str] = field(default_factory=dict)  # bag topic -> why
    unused: list[str] = field(default_factory=list)  # bag topics no node reads
    not_delivered: dict[str, str] = field(default_factory=dict)  # DDS: topic -> why
    no_reader: list[str] = field(default_factory=list)  # DDS: topics nobody subscribed to
    stalls: int = 0  # DDS: publishes that waited for the readers to make room

    def plan(self, plan: TopicPlan, warn: Callable[[str], None]) -> None:
        """Record a topic plan; one warning for each skipped topic."""
        if plan.action == 'skip' and plan.name not in self.skipped:
            self.skipped[plan.name] = plan.reason
            warn(f'skipping topic {plan.name!r} ({plan.msgtype}): {plan.reason}')
        elif plan.action == 'unused' and plan.name not in self.unused:
            self.unused.append(plan.name)

    @property
    def bag_time(self) -> float:
        if self.first_stamp is None:
            return 0.0
        return self.last_stamp - self.first_stamp

    def count(self, topic: str, stamp: float) -> None:
        self.messages[topic] = self.messages.get(topic, 0) + 1
        if self.first_stamp is None:
            self.first_stamp = stamp
        self.last_stamp = stamp


def replay_into_graph(
    bag_path: str,
    bus,
    topics: Iterable[str] | None = None,
    remap: dict[str, str] | None = None,
    on_message: Callable[[str, object, float], None] | None = None,
    progress: bool = False,
    exclude: Iterable[str] | None = None,
    warn: Callable[[str], None] | None = None,
) -> ReplayStats:
    """Deliver a bag's messages to the nodes on ``bus`` in bag order, deterministically.

    Delivers the nodes' input topics and /tf, /tf_static (as lists of
    :class:`terrain_som.ros.bag.TransformRecord`), or only ``topics`` (bag or remapped
    names); ``exclude`` as ``--exclude``.  Topics that cannot be read are skipped with one
    ``warn(text)`` each (default: a line on stderr), see :func:`plan_topic`.
    ``on_message(topic, msg, t)`` is called after each delivery (t = bag time [s]).
    Raises bag.BagError after delivering everything before the damage of a broken bag.
    """
    from rclpy.serialization import deserialize_message

    from terrain_som.ros.bag import BagError, decode_tf_message, iter_bag

    selector = TopicSelector(topics, exclude, remap)
    warn = warn or warn_stderr
    stats = ReplayStats()
    plans: dict[str, TopicPlan] = {}
    bar = None

    def say(text: str) -> None:  # a warning on its own line, not inside the bar
        if bar is not None:
            bar.clear()
        warn(text)
        if bar is not None:
            bar.refresh()

    def declare(decl) -> None:
        if decl.name not in plans:
            plans[decl.name] = plan_topic(decl.name, decl.msgtype, selector, into_graph=True)
            stats.plan(plans[decl.name], say)

    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=round(scan_topics(bag_path)[1], 1),
            unit='s bag',
            desc='replay',
            dynamic_ncols=True,
            file=sys.stderr,
            mininterval=0.5,
            bar_format='{l_bar}{bar}| {n:.0f}/{total:.0f} s of bag time [{elapsed}]',
        )
    t0 = time.perf_counter()
    try:
        for m in iter_bag(bag_path, on_topic=declare):
            plan = plans[m.topic]
            if plan.action == 'deliver':
                msg = deserialize_message(bytes(m.rawdata), plan.cls)
            elif plan.action == 'tf':
                try:
                    msg = decode_tf_message(m.rawdata, static=plan.out == contract.TF_STATIC)
                except ValueError as exc:
                    raise BagError(
                        f'{bag_path}: message on {m.topic!r} at {m.stamp_ns} ns: {exc}'
                    ) from None
            else:
                continue
            t = m.stamp_ns * 1e-9
            bus.tick(t)
            bus.dispatch(plan.out, msg)
            stats.count(plan.out, t)
            if on_message:
                on_message(plan.out, msg, t)
            if bar is not None:
                bar.update(round(stats.bag_time, 1) - bar.n)
        bus.flush()
    finally:
        stats.wall_time = time.perf_counter() - t0
        if bar is not None:
            bar.n = round(stats.bag_time, 1)
            bar.close()
    return stats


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
    """Publish a bag over DDS (rclpy must be initialised). See the module docstring.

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
