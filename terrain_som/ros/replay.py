"""``terrain_som replay``: play a rosbag2 bag (MCAP or sqlite3) to the graph, with /clock.

Two ways to replay:

- over DDS (default): every message is published with its recorded QoS on its (possibly
  remapped) topic, /clock (rosgraph_msgs/Clock) follows bag time so nodes with
  ``use_sim_time`` follow it; ``--rate R`` scales time, ``--max-speed`` publishes as fast
  as the readers acknowledge: reliable QoS and ``wait_for_all_acked`` on every publisher
  after each batch of ``ack_every`` messages, so that no reader falls more than a batch
  behind.  Fast DDS acknowledges only on its writer heartbeat (3 s by default), so the
  command line gives the replay's writers a 1 ms heartbeat (an XML profile, unless
  ``FASTRTPS_DEFAULT_PROFILES_FILE`` is set already).  Acknowledged is not processed:
  a subscriber whose callbacks are slower than this (KEEP_LAST queues) still loses
  messages, so ``--max-speed`` is lossless only for bags short enough, or graphs fast
  enough; ``--into-graph`` is the lossless fast replay;
- ``--into-graph``: the five nodes run in this process on a :class:`LocalBus` and each
  message is handed straight to their callbacks in bag order, with their periodic work
  fired by bag time: deterministic (same bag, same result) and as fast as the CPU allows.

A truncated or corrupted bag ends with a clear error naming the file and where it broke,
after everything before the damage was played.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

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


def scan_topics(bag_path: str) -> tuple[dict[str, tuple[str, str]], float]:
    """Topics of a bag ({name: (type, recorded QoS)}) and its span [s], damage-tolerant.

    Unlike :func:`terrain_som.ros.bag.bag_info` this does not raise on a truncated or
    corrupted bag: it returns what was readable, so that a replay can still play the
    messages before the damage and then report it.
    """
    from terrain_som.ros.bag import BagError, iter_bag

    found: dict[str, tuple[str, str]] = {}
    first = last = None
    try:
        for m in iter_bag(bag_path):
            if m.topic not in found:
                found[m.topic] = (m.msgtype, m.qos)
            first = m.stamp_ns if first is None else min(first, m.stamp_ns)
            last = m.stamp_ns if last is None else max(last, m.stamp_ns)
    except BagError:
        pass
    return found, 0.0 if first is None else (last - first) * 1e-9


@dataclass
class ReplayStats:
    """What a replay did: messages per topic, bag span [s], wall time [s]."""

    messages: dict[str, int] = field(default_factory=dict)
    first_stamp: float | None = None
    last_stamp: float | None = None
    wall_time: float = 0.0
    error: str | None = None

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


def replay_into_graph(bag_path: str, bus, topics: Iterable[str] | None = None,
                      remap: dict[str, str] | None = None,
                      on_message: Callable[[str, object, float], None] | None = None,
                      progress: bool = False) -> ReplayStats:
    """Deliver a bag's messages to the nodes on ``bus`` in bag order, deterministically.

    ``on_message(topic, msg, t)`` is called after each delivery (t = bag time [s]).
    Raises bag.BagError after delivering everything before the damage of a broken bag.
    """
    from rclpy.serialization import deserialize_message

    from terrain_som.ros.bag import iter_bag

    wanted = set(topics) if topics else set(contract.INPUT_TOPICS)
    stats = ReplayStats()
    classes: dict[str, type] = {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=round(scan_topics(bag_path)[1], 1), unit='s bag',
                   desc='replay', dynamic_ncols=True, file=sys.stderr, mininterval=0.5,
                   bar_format='{l_bar}{bar}| {n:.0f}/{total:.0f} s of bag time [{elapsed}]')
    t0 = time.perf_counter()
    try:
        for m in iter_bag(bag_path, remap=remap):
            if m.topic not in wanted:
                continue
            cls = classes.get(m.msgtype) or classes.setdefault(m.msgtype,
                                                               message_class(m.msgtype))
            msg = deserialize_message(bytes(m.rawdata), cls)
            t = m.stamp_ns * 1e-9
            bus.tick(t)
            bus.dispatch(m.topic, msg)
            stats.count(m.topic, t)
            if on_message:
                on_message(m.topic, msg, t)
            if bar is not None:
                bar.update(round(stats.bag_time, 1) - bar.n)
        bus.flush()
    finally:
        stats.wall_time = time.perf_counter() - t0
        if bar is not None:
            bar.n = round(stats.bag_time, 1)
            bar.close()
    return stats


def _qos_for(recorded, max_speed: bool):
    """QoS to publish a recorded topic with: reliable, with the recorded durability.

    Always reliable, even when the recorder saw a best-effort publisher: a reliable
    publisher matches best-effort *and* reliable subscriptions (the nodes subscribe
    /odom, /imu/data and /battery_state reliably; a best-effort replay would reach none).
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    durability = DurabilityPolicy.VOLATILE
    if 'transient' in str(recorded or '').lower():
        durability = DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000 if max_speed else 100,
                      reliability=ReliabilityPolicy.RELIABLE, durability=durability)


def replay_dds(bag_path: str, rate: float = 1.0, max_speed: bool = False,
               topics: Iterable[str] | None = None, remap: dict[str, str] | None = None,
               publish_clock: bool = True, wait_subscribers: float = 10.0,
               node=None, ack_every: int = 20) -> ReplayStats:
    """Publish a bag over DDS (rclpy must be initialised). See the module docstring.

    Waits up to ``wait_subscribers`` [s] for every publisher to match a subscription
    before the first message (discovery), and at the end for the readers to acknowledge
    what was published (also when the bag turns out damaged).
    """
    import rclpy
    from rosgraph_msgs.msg import Clock

    from terrain_som.ros.bag import iter_bag
    from terrain_som.ros.conversions import seconds_to_stamp

    own_node = node is None
    node = node or rclpy.create_node('terrain_som_replay')
    wanted = set(topics) if topics else None
    pubs = {}
    for topic, (msgtype, qos) in scan_topics(bag_path)[0].items():
        out = (remap or {}).get(topic, topic)
        if wanted is not None and out not in wanted and topic not in wanted:
            continue
        pubs[out] = node.create_publisher(message_class(msgtype), out,
                                          _qos_for(qos, max_speed))
    clock_pub = node.create_publisher(Clock, contract.CLOCK, 10) if publish_clock else None
    # discovery takes a moment: without this the first messages go to nobody
    deadline = time.monotonic() + wait_subscribers
    while time.monotonic() < deadline and \
            not all(p.get_subscription_count() > 0 for p in pubs.values()):
        time.sleep(0.05)
    stats = ReplayStats()
    t_wall0 = time.perf_counter()
    bag_t0 = None
    try:
        for m in iter_bag(bag_path, remap=remap):
            pub = pubs.get(m.topic)
            if pub is None:
                continue
            t = m.stamp_ns * 1e-9
            if bag_t0 is None:
                bag_t0 = t
            if not max_speed:
                delay = (t - bag_t0) / rate - (time.perf_counter() - t_wall0)
                if delay > 0:
                    time.sleep(delay)
            if clock_pub is not None:
                clock_pub.publish(Clock(clock=seconds_to_stamp(t)))
            pub.publish(bytes(m.rawdata))
            stats.count(m.topic, t)
            if max_speed and sum(stats.messages.values()) % ack_every == 0:
                for p in pubs.values():
                    p.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0))
    finally:
        # what was published (also before a damaged part of the bag) reaches the readers
        if node.context.ok():
            for pub in pubs.values():
                pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0))
        stats.wall_time = time.perf_counter() - t_wall0
        if own_node:
            node.destroy_node()
    return stats


def main(argv: list[str] | None = None) -> int:
    """Command line of ``terrain_som replay``; ``--ros-args ...`` at the end go to rclpy.

    With ``--into-graph`` those set the in-process nodes' parameters, e.g.
    ``--ros-args -p learner_node:state_dir:=/tmp/state``.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    argv = argv[:len(argv) - len(ros_args)]
    parser = argparse.ArgumentParser(prog='terrain_som replay', description=__doc__.split('\n')[0])
    parser.add_argument('bag', help='bag directory (or .mcap / .db3 file)')
    speed = parser.add_mutually_exclusive_group()
    speed.add_argument('--rate', type=float, default=1.0, help='time scale (default 1.0)')
    speed.add_argument('--max-speed', action='store_true',
                       help='as fast as subscribers acknowledge, without losing messages')
    parser.add_argument('--topics', nargs='+', help='only these topics (after remapping)')
    parser.add_argument('--remap', nargs='+', default=[], metavar='FROM:=TO',
                        help='rename bag topics, e.g. /robot/points:=/camera/points')
    parser.add_argument('--loop', action='store_true', help='play again and again')
    parser.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    parser.add_argument('--into-graph', action='store_true',
                        help='run the five nodes here and feed them directly (deterministic)')
    parser.add_argument('--record', metavar='OUT',
                        help='with --into-graph: write the /terrain_som/* outputs to this bag')
    args = parser.parse_args(argv)
    if not args.rate > 0:
        parser.error('--rate must be > 0')
    try:
        remap = parse_remaps(args.remap)
    except ValueError as exc:
        parser.error(str(exc))

    import rclpy

    from terrain_som.ros.bag import BagError

    if args.max_speed and not args.into_graph:
        _fast_acknowledgements()
    rclpy.init(args=['terrain_som_replay', *ros_args])
    try:
        while True:
            if args.into_graph:
                stats = _run_into_graph(args, remap)
            else:
                stats = replay_dds(args.bag, rate=args.rate, max_speed=args.max_speed,
                                   topics=args.topics, remap=remap,
                                   publish_clock=not args.no_clock)
            total = sum(stats.messages.values())
            print(f'replayed {total} messages over {stats.bag_time:.1f} s of bag time in '
                  f'{stats.wall_time:.1f} s ({stats.bag_time / max(stats.wall_time, 1e-9):.1f}x)')
            if not args.loop:
                break
    except BagError as exc:
        print(f'terrain_som replay: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    finally:
        if rclpy.ok():
            rclpy.shutdown()
    return 0


_FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com"><profiles>
  <data_writer profile_name="terrain_som_replay_writer" is_default_profile="true">
    <times><heartbeatPeriod><sec>0</sec><nanosec>1000000</nanosec></heartbeatPeriod></times>
  </data_writer>
</profiles></dds>
"""


def _fast_acknowledgements() -> None:
    """Give this process's Fast DDS writers a 1 ms heartbeat (acks within ms, not 3 s)."""
    import os
    import tempfile
    if os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp' or \
            'FASTRTPS_DEFAULT_PROFILES_FILE' in os.environ or \
            'FASTDDS_DEFAULT_PROFILES_FILE' in os.environ:
        return
    fd, path = tempfile.mkstemp(prefix='terrain_som_replay_', suffix='.xml')
    with os.fdopen(fd, 'w') as f:
        f.write(_FASTDDS_PROFILE)
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = path


def _run_into_graph(args, remap) -> ReplayStats:
    from terrain_som.ros.compose import destroy_nodes, node_classes
    from terrain_som.ros.bus import LocalBus

    bus = LocalBus()
    nodes = [cls(bus=bus) for cls in node_classes().values()]
    writer = None
    try:
        if args.record:
            from terrain_som.ros.bag import BagWriter
            writer = BagWriter(args.record).__enter__()
            clock = {'t': 0.0}
            for topic in contract.OUTPUT_TOPICS:
                latched = topic in contract.LATCHED_TOPICS
                writer.add_topic(topic, contract.TYPES[topic],
                                 qos='latched' if latched else 'reliable')
                bus.subscribe(topic, lambda msg, topic=topic: writer.write(
                    topic, msg, int(clock['t'] * 1e9)))

            def track(topic, msg, t):
                clock['t'] = t
        stats = replay_into_graph(args.bag, bus, topics=args.topics, remap=remap,
                                  on_message=track if args.record else None, progress=True)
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
