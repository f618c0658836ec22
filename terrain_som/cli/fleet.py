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

from terrain_som.cli import split_ros_args


def build_parser() -> argparse.ArgumentParser:
    """Return the options of ``terrain_som fleet`` (``--ros-args`` are split off before)."""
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
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run fleet_node until Ctrl-C / SIGTERM; exit code 0 on a clean stop, 2 if it cannot start."""
    own, ros_args = split_ros_args(argv)
    args = build_parser().parse_args(own)

    from rclpy.parameter import Parameter

    from terrain_som.ros.compose import use_fastdds_profile
    from terrain_som.ros.nodes.base import run_node
    from terrain_som.ros.nodes.fleet_node import FleetNode

    use_fastdds_profile()
    over = [Parameter('robots', value=list(args.robots))]
    if args.state_dir:
        over.append(Parameter('state_dir', value=args.state_dir))
    if args.descriptor:
        over.append(Parameter('descriptor', value=args.descriptor))

    def started(node) -> None:
        node.get_logger().info(
            f'fleet of {", ".join(node.robots)}: {node.get_fully_qualified_name()} '
            f'({node.lifecycle_state})'
        )

    return run_node(FleetNode, ['terrain_som', *ros_args], over, started)


if __name__ == '__main__':
    sys.exit(main())
