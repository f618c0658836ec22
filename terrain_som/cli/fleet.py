"""``terrain_som fleet --robots /hexapod1 /hexapod2 ...``: the fleet learner (issue 24).

Runs fleet_node (namespace /fleet): it learns one model from the samples every named
robot's learner stores and publishes /fleet/terrain_som/model and model_info, which a
robot's costmap node uses with ``model_topic:=/fleet/terrain_som/model``.  Parameters come
from config/terrain_som.yaml (``fleet_node``); ``--ros-args`` apply as usual.
docs/design/fleet.md.
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    """Run fleet_node until Ctrl-C / SIGTERM; exit code 0 on a clean stop, 2 if it cannot start."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = argv[argv.index('--ros-args') :] if '--ros-args' in argv else []
    own = argv[: len(argv) - len(ros_args)]
    parser = argparse.ArgumentParser(prog='terrain_som fleet', description=__doc__.split('\n')[0])
    parser.add_argument(
        '--robots',
        nargs='+',
        required=True,
        help='namespaces of the robots whose samples the fleet learns (/hexapod1 /hexapod2)',
    )
    parser.add_argument('--state-dir', help="the fleet's trail directory (default: the yaml's)")
    parser.add_argument(
        '--descriptor', help="descriptor profile (default: the yaml's); robots must agree"
    )
    args = parser.parse_args(own)

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter

    from terrain_som.ros.compose import executor_for, spin, use_fastdds_profile
    from terrain_som.ros.nodes.base import NodeStartError
    from terrain_som.ros.nodes.fleet_node import FleetNode
    from terrain_som.ros.params import ParameterValidationError

    use_fastdds_profile()
    over = [Parameter('robots', value=list(args.robots))]
    if args.state_dir:
        over.append(Parameter('state_dir', value=args.state_dir))
    if args.descriptor:
        over.append(Parameter('descriptor', value=args.descriptor))
    rclpy.init(args=['terrain_som', *ros_args])
    node = None
    try:
        try:
            node = FleetNode(parameter_overrides=over)
        except (ParameterValidationError, NodeStartError) as exc:
            rclpy.logging.get_logger('terrain_som').error(str(exc))
            return 2
        executor = executor_for(1)
        executor.add_node(node)
        node.get_logger().info(
            f'fleet of {", ".join(node.robots)}: {node.get_fully_qualified_name()} '
            f'({node.lifecycle_state})'
        )
        spin(executor, rclpy.get_default_context())
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
