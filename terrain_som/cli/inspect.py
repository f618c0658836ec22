"""``terrain_som inspect``: what ros2cli would show, from rclpy's graph API.

Lists every topic with its types, publisher and subscriber counts and the rate measured
over ``--duration`` seconds, then summarises the latest model and costmap (both latched)
and the nodes' /diagnostics.
"""

from __future__ import annotations

import argparse

from terrain_som.ros.graph_report import report_graph


def main(argv: list[str] | None = None) -> int:
    """Print the graph, topic rates and summaries; exit 0."""
    parser = argparse.ArgumentParser(
        prog='terrain_som inspect', description=__doc__.split('\n')[0]
    )
    parser.add_argument(
        '--duration',
        type=float,
        default=3.0,
        help='seconds to listen for rates and latched messages',
    )
    args = parser.parse_args(argv)
    report_graph(args.duration)
    return 0
