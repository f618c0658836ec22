"""``--into-graph``: a bag's messages handed to the nodes on a LocalBus, in bag order.

The nodes' periodic work is fired by bag time [s]: same bag, same result, as fast as the
CPU allows.  docs/design/replay.md.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

from terrain_som.ros import topics as contract
from terrain_som.ros.replay.selection import TopicPlan, TopicSelector, plan_topic
from terrain_som.ros.replay.stats import ReplayStats, warn_stderr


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


def _bag_bar(total_s: float, desc: str):
    """Return a progress bar on stderr that counts seconds of bag time."""
    from tqdm import tqdm

    return tqdm(
        total=round(total_s, 1),
        unit='s bag',
        desc=desc,
        dynamic_ncols=True,
        file=sys.stderr,
        mininterval=0.5,
        bar_format='{l_bar}{bar}| {n:.0f}/{total:.0f} s of bag time [{elapsed}]',
    )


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
        bar = _bag_bar(scan_topics(bag_path)[1], 'replay')

    def messages():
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
            yield plan.out, msg, m.stamp_ns * 1e-9

    _deliver(messages(), bus, stats, on_message, bar)
    return stats


def _deliver(messages, bus, stats: ReplayStats, on_message, bar) -> None:
    """Hand (topic, message, bag time [s]) to the nodes in order, firing their periodics.

    Messages of the bus's external topics that arrived meanwhile go first (``bus.drain``).
    """
    tick, dispatch, count = bus.tick, bus.dispatch, stats.count
    inbox, drain = bus.inbox, bus.drain
    shown = -math.inf
    t0 = time.perf_counter()
    try:
        for topic, msg, t in messages:
            if inbox:
                drain()
            tick(t)
            dispatch(topic, msg)
            count(topic, t)
            if on_message:
                on_message(topic, msg, t)
            if bar is not None and t >= shown + 1.0:  # the bar moves by bag seconds
                shown = t
                bar.update(round(stats.bag_time, 1) - bar.n)
        drain()
        bus.flush()
    finally:
        stats.wall_time = time.perf_counter() - t0
        if bar is not None:
            bar.n = round(stats.bag_time, 1)
            bar.close()


def replay_records_into_graph(
    records: Iterable[tuple[str, int, object]],
    bus,
    duration_s: float,
    on_message: Callable[[str, object, float], None] | None = None,
    progress: bool = False,
    stand_in=None,
) -> ReplayStats:
    """Deliver simulator records (topic, stamp ns, record) as :func:`replay_into_graph` would.

    The records of a bag being written (:class:`terrain_som.ros.simulate.YardStream`), in
    bag order: each becomes its ROS message (the one the bag's CDR decodes to) and is
    handed to the nodes with the same ticks, counts and ``on_message`` calls as a replay
    of the finished bag; ``duration_s`` [s] is the bar's total.  ``stand_in``: the
    :class:`terrain_som.ros.replay.split.StandIn` of a node run by the child, told each
    record's position; a record None (that node's own topic) is delivered as None.
    """
    from terrain_som.ros.sim_messages import to_message

    stats = ReplayStats()
    bar = None
    if progress:
        bar = _bag_bar(duration_s, 'simulate + replay')

    def messages():
        position = -1
        for position, (topic, ns, rec) in enumerate(records):
            if stand_in is not None:
                stand_in.position = position
            yield topic, None if rec is None else to_message(rec), ns * 1e-9
        if stand_in is not None:
            stand_in.position = position + 1  # the final flush

    _deliver(messages(), bus, stats, on_message, bar)
    if stand_in is not None:
        stand_in.check_done()
    return stats


def replay_bags_into_graph(
    bags: Iterable[str | Path],
    bus,
    on_message: Callable[[str, object, float], None] | None = None,
    progress: bool = False,
) -> ReplayStats:
    """Deliver several bags merged by stamp (robots recorded side by side) to ``bus``.

    Every message goes under the name its bag recorded (``/hexapod1/odom``: namespaced
    robots), with the ticks and counts of :func:`replay_into_graph`; equal stamps keep the
    order of ``bags``.  Raises bag.BagError on a bag that cannot be read.
    """
    import heapq

    from rclpy.serialization import deserialize_message

    from terrain_som.ros.bag import iter_bag, message_class

    bags = [str(b) for b in bags]
    classes: dict[str, type] = {}

    def declare(decl) -> None:
        classes.setdefault(decl.name, message_class(decl.msgtype))

    def one(i: int, path: str):
        for m in iter_bag(path, on_topic=declare):
            yield m.stamp_ns, i, m

    stats = ReplayStats()
    bar = None
    if progress:
        bar = _bag_bar(max(scan_topics(b)[1] for b in bags), f'replay of {len(bags)} bags')
    merged = heapq.merge(*(one(i, b) for i, b in enumerate(bags)), key=lambda e: e[:2])
    messages = (
        (m.topic, deserialize_message(bytes(m.rawdata), classes[m.topic]), ns * 1e-9)
        for ns, _, m in merged
    )
    _deliver(messages, bus, stats, on_message, bar)
    return stats


def replay_into_nodes(
    bag_path: str,
    topics: Iterable[str] | None,
    remap: dict[str, str],
    exclude: Iterable[str] | None,
    warn: Callable[[str], None],
    record: str | None = None,
) -> ReplayStats:
    """Run the five nodes on a LocalBus and replay ``bag_path`` into them (with a bar).

    ``record``: write the /terrain_som/* outputs to this new bag, stamped with the bag
    time of the message that caused them.  Waits for a refit due at the end.
    """
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.compose import destroy_nodes, node_classes

    bus = LocalBus()
    nodes = [cls(bus=bus) for cls in node_classes().values()]
    writer = None
    try:
        if record:
            from terrain_som.ros.bag import BagWriter

            writer = BagWriter(record).__enter__()
            clock = {'t': 0.0}
            for topic in contract.OUTPUT_TOPICS:
                latched = topic in contract.LATCHED_TOPICS
                name = contract.absolute(topic)
                writer.add_topic(
                    name, contract.TYPES[topic], qos='latched' if latched else 'reliable'
                )
                bus.subscribe(
                    name, lambda msg, name=name: writer.write(name, msg, int(clock['t'] * 1e9))
                )

            def track(topic, msg, t):
                clock['t'] = t

        stats = replay_into_graph(
            bag_path,
            bus,
            topics=topics,
            remap=remap,
            on_message=track if record else None,
            progress=True,
            exclude=exclude,
            warn=warn,
        )
        for node in nodes:
            # a refit due at the end must run, or the final model would depend on timing
            wait = getattr(getattr(node, 'learner', None), 'wait_for_refit', None)
            if wait:
                wait()
        return stats
    finally:
        if writer is not None:
            writer.__exit__(None, None, None)
        destroy_nodes(nodes)
