"""``terrain_som replay``'s command line: arguments, the Fast DDS writer profile, the run.

What a replay does (over DDS or into the nodes in this process) is in
:mod:`terrain_som.ros.replay`; this module parses the command line, gives the replay's
writers a 1 ms heartbeat (docs/replay_lossless.md) and runs one or the other.
"""

from __future__ import annotations

import argparse
import sys

from terrain_som.ros.replay.dds import CLOCK_HZ, ReplayStalledError, replay_dds
from terrain_som.ros.replay.fastdds_xml import fast_acknowledgements
from terrain_som.ros.replay.in_process import replay_into_nodes
from terrain_som.ros.replay.selection import compile_excludes, load_qos_overrides, parse_remaps
from terrain_som.ros.replay.stats import warn_stderr


def main(argv: list[str] | None = None) -> int:
    """Command line of ``terrain_som replay``; ``--ros-args ...`` at the end go to rclpy.

    With ``--into-graph`` those set the in-process nodes' parameters, e.g.
    ``--ros-args -p learner_node:state_dir:=/tmp/state``.  Exit status 0 (skipped topics
    only warn), 1 if the bag cannot be read or is damaged, 2 for a usage error, 3 if a
    DDS replay could not make sure that every reader got every message (warned per topic).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = argv[argv.index('--ros-args') :] if '--ros-args' in argv else []
    argv = argv[: len(argv) - len(ros_args)]
    parser = argparse.ArgumentParser(prog='terrain_som replay', description=__doc__.split('\n')[0])
    parser.add_argument('bag', help='bag directory (or one .mcap / .db3 file)')
    speed = parser.add_mutually_exclusive_group()
    speed.add_argument('--rate', type=float, default=1.0, help='time scale (default 1.0)')
    speed.add_argument(
        '--max-speed',
        action='store_true',
        help='as fast as subscribers acknowledge, without losing messages',
    )
    parser.add_argument(
        '--topics',
        nargs='+',
        action='extend',
        metavar='TOPIC',
        help='only these topics (bag or remapped names)',
    )
    parser.add_argument(
        '--exclude',
        '--exclude-regex',
        nargs='+',
        action='extend',
        default=[],
        metavar='TOPIC_OR_REGEX',
        help='leave these topics out: a plain name matches exactly, '
        'anything else is a regular expression searched in the name',
    )
    parser.add_argument(
        '--remap',
        '-m',
        nargs='+',
        action='extend',
        default=[],
        metavar='FROM:=TO',
        help='rename bag topics, e.g. /robot/points:=/camera/points '
        '(several after one --remap, or --remap repeated)',
    )
    parser.add_argument(
        '--qos-profile-overrides-path',
        metavar='FILE',
        help="QoS per topic for the DDS publishers, ros2 bag play's YAML",
    )
    parser.add_argument(
        '--wait-for-subscribers',
        type=float,
        default=10.0,
        metavar='S',
        help='DDS: wait up to S seconds for every topic to have subscribers, and for '
        'their number to settle, before the first message (default 10)',
    )
    parser.add_argument('--loop', action='store_true', help='play again and again')
    parser.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    parser.add_argument(
        '--clock-hz',
        type=float,
        default=CLOCK_HZ,
        metavar='HZ',
        help=f'DDS: /clock messages per wall second (default {CLOCK_HZ:g}, as ros2 bag play '
        '--clock); each carries the bag time of the newest message; 0: one before every '
        'message',
    )
    parser.add_argument(
        '--into-graph',
        action='store_true',
        help='run the five nodes here and feed them directly (deterministic)',
    )
    parser.add_argument(
        '--record',
        metavar='OUT',
        help='with --into-graph: write the /terrain_som/* outputs to this bag',
    )
    args = parser.parse_args(argv)
    if not args.rate > 0:
        parser.error('--rate must be > 0')
    if args.wait_for_subscribers < 0:
        parser.error('--wait-for-subscribers must be >= 0')
    if not args.clock_hz >= 0:
        parser.error('--clock-hz must be >= 0')
    try:
        remap = parse_remaps(args.remap)
        compile_excludes(args.exclude)
        overrides = (
            load_qos_overrides(args.qos_profile_overrides_path)
            if args.qos_profile_overrides_path
            else {}
        )
    except ValueError as exc:
        parser.error(str(exc))
    if overrides and args.into_graph:
        warn_stderr('--qos-profile-overrides-path is for DDS replay; no QoS with --into-graph')

    import rclpy

    from terrain_som.ros.bag import BagError

    if not args.into_graph:
        fast_acknowledgements()
    rclpy.init(args=['terrain_som_replay', *ros_args])
    warned: set[str] = set()

    def warn_once(text: str) -> None:  # --loop: the warnings of the first pass only
        if text not in warned:
            warned.add(text)
            warn_stderr(text)

    status = 0
    try:
        while True:
            if args.into_graph:
                stats = replay_into_nodes(
                    args.bag, args.topics, remap, args.exclude, warn_once, args.record
                )
            else:
                try:
                    stats = replay_dds(
                        args.bag,
                        rate=args.rate,
                        max_speed=args.max_speed,
                        topics=args.topics,
                        remap=remap,
                        publish_clock=not args.no_clock,
                        wait_subscribers=args.wait_for_subscribers,
                        exclude=args.exclude,
                        qos_overrides=overrides,
                        warn=warn_once,
                        clock_hz=args.clock_hz,
                    )
                except ValueError as exc:  # a QoS override this rclpy cannot take
                    print(f'terrain_som replay: {exc}', file=sys.stderr)
                    return 2
                except ReplayStalledError as exc:  # readers that stopped taking messages
                    print(f'terrain_som replay: {exc}', file=sys.stderr)
                    return 3
            total = sum(stats.messages.values())
            print(
                f'replayed {total} messages over {stats.bag_time:.1f} s of bag time in '
                f'{stats.wall_time:.1f} s ({stats.bag_time / max(stats.wall_time, 1e-9):.1f}x)'
            )
            if stats.stalls:
                warn_stderr(
                    f'the readers held the replay back {stats.stalls} time(s): their queues '
                    'were full, so it fell behind --rate (nothing was lost)'
                )
            for topic, why in stats.not_delivered.items():
                status = 3
                warn_stderr(f'{topic}: not every message may have reached every reader: {why}')
            if stats.no_reader and 'no_reader' not in warned:
                warned.add('no_reader')
                print(
                    f'terrain_som replay: note: {len(stats.no_reader)} topic(s) had no reader '
                    f'when the replay started: {", ".join(stats.no_reader)}',
                    file=sys.stderr,
                )
            if stats.unused and 'unused' not in warned:
                warned.add('unused')
                print(
                    f'terrain_som replay: note: no node reads {len(stats.unused)} topic(s) '
                    f'of the bag: {", ".join(stats.unused)} (remap them with --remap '
                    f"FROM:=TO if they are the nodes' inputs)",
                    file=sys.stderr,
                )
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
    return status
