"""CPU per callback of rclpy's executors: small messages into several subscriptions.

``terrain_som bench executors [--messages N]`` starts five plain nodes in this process,
with 1 or 5 subscriptions to one topic (nav_msgs/Odometry, reliable keep-all) spread
over them, or five sharing one reader (as the nodes take odometry), and a driver child
process that publishes N messages; it reports the CPU time [us] of this process
(executor, deserialisation, DDS threads) per node callback, for the single-threaded
and the events executor.  A figure, not a threshold.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from terrain_som.apps.bench import report

TOPIC = 'terrain_som_bench/odom'
NODES = 5


def _qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def publisher_main(readers: int, messages: int) -> int:
    """Child process: wait for ``readers``, publish ``messages`` Odometry, wait for acks."""
    import rclpy
    from nav_msgs.msg import Odometry

    rclpy.init()
    node = rclpy.create_node('bench_executors_driver')
    pub = node.create_publisher(Odometry, TOPIC, _qos())
    end = time.monotonic() + 30.0
    while pub.get_subscription_count() < readers and time.monotonic() < end:
        time.sleep(0.05)
    time.sleep(1.0)
    msg = Odometry()
    for i in range(messages):
        msg.header.stamp.sec = i
        pub.publish(msg)
        if i % 200 == 199:
            time.sleep(0.05)  # bursts of 200: the readers' queues stay small
    pub.wait_for_all_acked(rclpy.duration.Duration(seconds=60.0))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def measure(kind: str, subscriptions: int, messages: int, shared: bool = False) -> dict:
    """CPU [us] of this process per callback, with ``subscriptions`` over five nodes.

    ``shared``: the five nodes take the topic through one shared reader
    (:mod:`terrain_som.ros.shared_input`), as the composed nodes take odometry.
    """
    import rclpy
    from nav_msgs.msg import Odometry

    from terrain_som.ros.compose import executor_for

    context = rclpy.Context()
    rclpy.init(context=context)
    taken = [0]

    def callback(msg) -> None:
        taken[0] += 1

    nodes = [rclpy.create_node(f'bench_executors_{i}', context=context) for i in range(NODES)]
    keys = []
    if shared:
        from terrain_som.ros.shared_input import SHARED_INPUTS

        keys = [SHARED_INPUTS.join(n, Odometry, TOPIC, _qos(), callback) for n in nodes]
    else:
        for i in range(subscriptions):
            nodes[i % NODES].create_subscription(Odometry, TOPIC, callback, _qos())
    executor = executor_for(1, context=context, kind=kind)
    for n in nodes:
        executor.add_node(n)
    child = subprocess.Popen(
        [
            sys.executable,
            '-m',
            __name__,
            '--driver',
            str(1 if shared else subscriptions),
            str(messages),
        ],
        env=dict(os.environ),
    )
    want = subscriptions * messages
    cpu0 = None
    deadline = time.monotonic() + 120.0
    while taken[0] < want and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        if cpu0 is None and taken[0]:
            cpu0, n0 = time.process_time(), taken[0]
    cpu = time.process_time() - (cpu0 or time.process_time())
    child.wait(timeout=90)
    executor.shutdown(timeout_sec=5.0)
    for n, key in zip(nodes, keys):
        SHARED_INPUTS.leave(n, key, callback)
    for n in nodes:
        n.destroy_node()
    rclpy.shutdown(context=context)
    n = taken[0] - (n0 if cpu0 is not None else 0)
    return {
        'executor': kind,
        'subscriptions': f'{subscriptions} sharing 1 reader' if shared else str(subscriptions),
        'callbacks': taken[0],
        'expected': want,
        'cpu_us_per_callback': 1e6 * cpu / max(n, 1),
    }


def main(argv: list[str] | None = None) -> int:
    """``terrain_som bench executors [--messages N] [--json FILE]``."""
    parser = argparse.ArgumentParser(
        prog='terrain_som bench executors', description=__doc__.split('\n')[0]
    )
    parser.add_argument('--messages', type=int, default=4000, help='per run (default 4000)')
    parser.add_argument('--json', help='also write the figures to this JSON file')
    parser.add_argument('--driver', nargs=2, type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.driver:
        return publisher_main(*args.driver)
    if args.messages < 1:
        parser.error('--messages must be >= 1')
    from terrain_som.ros.compose import EXECUTORS

    rows = [
        measure(kind, subs, args.messages)
        for kind in EXECUTORS
        if kind != 'multi'
        for subs in (1, NODES)
    ]
    rows.append(measure('events', NODES, args.messages, shared=True))
    lines = [
        '| executor | node callbacks per message | callbacks | CPU per node callback |',
        '|---|---:|---:|---:|',
        *(
            f'| {r["executor"]} | {r["subscriptions"]} | {r["callbacks"]}/{r["expected"]} '
            f'| {r["cpu_us_per_callback"]:.0f} us |'
            for r in rows
        ),
    ]
    return report('\n'.join(lines), rows, args.json)


if __name__ == '__main__':
    sys.exit(main())
