"""``terrain_som run``: all five nodes in one process, no launch file needed.

Parameters come from config/terrain_som.yaml (declared defaults); ``--ros-args
--params-file F``, ``-r from:=to`` remappings and ``-r __ns:=/robot`` apply as usual.  The
nodes configure and activate themselves unless ``--no-autostart`` (then a lifecycle
manager drives them through ``<node>/change_state``).  Unless the environment names a
Fast DDS profile already, the package's ``fastdds_large_data.xml`` is used (multi-megabyte
best-effort clouds on one machine).  Ctrl-C or SIGTERM shuts down cleanly: the learner
joins its background refit and saves its state.
"""

from __future__ import annotations

import argparse

from terrain_som.cli import split_ros_args
from terrain_som.ros.compose import (
    EXECUTORS,
    NODE_NAMES,
    create_nodes,
    destroy_nodes,
    executor_for,
    spin,
    use_fastdds_profile,
)


def main(argv: list[str] | None = None) -> int:
    """Run the composed graph until Ctrl-C / SIGTERM; exit code 0 on a clean stop."""
    own, ros_args = split_ros_args(argv)
    parser = argparse.ArgumentParser(prog='terrain_som run', description=__doc__.split('\n')[0])
    parser.add_argument(
        '--nodes',
        nargs='+',
        choices=NODE_NAMES,
        default=list(NODE_NAMES),
        help='run only these nodes (default: all five)',
    )
    parser.add_argument(
        '--threads',
        type=int,
        default=1,
        help='executor threads (1: the --executor, by default events; '
        'more: MultiThreadedExecutor)',
    )
    parser.add_argument(
        '--executor',
        choices=EXECUTORS,
        help='executor: events (rclpy EventsExecutor, the default), single '
        '(SingleThreadedExecutor) or multi (MultiThreadedExecutor, --threads; the default '
        'with --threads > 1)',
    )
    parser.add_argument(
        '--no-autostart',
        action='store_true',
        help='leave the nodes unconfigured, for a lifecycle manager (default: configure and '
        'activate them)',
    )
    args = parser.parse_args(own)
    if args.threads < 1:
        parser.error('--threads must be >= 1')
    profile = use_fastdds_profile()

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from terrain_som.ros.nodes.base import NodeStartError
    from terrain_som.ros.params import ParameterValidationError

    rclpy.init(args=['terrain_som', *ros_args])
    nodes = []
    try:
        try:
            nodes = create_nodes(args.nodes, autostart=not args.no_autostart)
        except (ParameterValidationError, NodeStartError) as exc:
            rclpy.logging.get_logger('terrain_som').error(str(exc))
            return 2
        executor = executor_for(args.threads, kind=args.executor)
        for n in nodes:
            executor.add_node(n)
        rclpy.logging.get_logger('terrain_som').info(
            'running '
            + ', '.join(f'{n.get_fully_qualified_name()} ({n.lifecycle_state})' for n in nodes)
            + f'; {type(executor).__name__}'
            + (f'; Fast DDS profile {profile}' if profile else '')
        )
        spin(executor, rclpy.get_default_context())
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        destroy_nodes(nodes)
        if rclpy.ok():
            rclpy.shutdown()
    return 0
