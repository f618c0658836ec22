"""Launch the terrain_som suite: ``ros2 launch terrain_som terrain_som.launch.py``.

Arguments:
- ``params_file``: a ROS 2 params file (default: the package's config/terrain_som.yaml);
- ``use_sim_time``: follow /clock (true when replaying a bag);
- ``namespace``: put every node and topic under it (e.g. ``hexapod``);
- ``composed``: true runs the five nodes in one process (``terrain_som run``), false as
  five processes (``feature_node``, ``proprioception_node``, ...);
- ``log_level``: debug, info, warn, error.

The nodes are lifecycle nodes that configure and activate themselves (parameter
``autostart``); with ``autostart: false`` in the params file, a lifecycle manager (e.g.
nav2_lifecycle_manager) drives them through ``<node>/change_state``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'terrain_som'
#: The five nodes as separate executables (console scripts of setup.py).
NODES = ('feature_node', 'proprioception_node', 'learner_node', 'costmap_node', 'planner_node')


def generate_launch_description() -> LaunchDescription:
    """Describe the suite, composed in one process or as five."""
    default_params = os.path.join(
        get_package_share_directory(PACKAGE), 'config', 'terrain_som.yaml'
    )
    params_file = LaunchConfiguration('params_file')
    use_sim_time = LaunchConfiguration('use_sim_time')
    namespace = LaunchConfiguration('namespace')
    composed = LaunchConfiguration('composed')
    log_level = LaunchConfiguration('log_level')
    common = dict(
        package=PACKAGE,
        namespace=namespace,
        output='screen',
        parameters=[params_file, {'use_sim_time': use_sim_time}],
        arguments=['--ros-args', '--log-level', log_level],
    )
    actions = [
        DeclareLaunchArgument(
            'params_file',
            default_value=default_params,
            description='ROS 2 params file of the five nodes',
        ),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false', description='follow /clock (replaying a bag)'
        ),
        DeclareLaunchArgument(
            'namespace', default_value='', description='namespace of every node and topic'
        ),
        DeclareLaunchArgument(
            'composed',
            default_value='true',
            description='true: one process (terrain_som run); false: five',
        ),
        DeclareLaunchArgument(
            'log_level', default_value='info', description='debug, info, warn or error'
        ),
        # no ``name``: launch_ros would pass ``-r __node:=...``, which renames every node of
        # the process; the five keep their own names
        Node(
            executable='terrain_som',
            condition=IfCondition(composed),
            **{**common, 'arguments': ['run', *common['arguments']]},
        ),
    ]
    actions += [
        Node(executable=name, name=name, condition=UnlessCondition(composed), **common)
        for name in NODES
    ]
    return LaunchDescription(actions)
