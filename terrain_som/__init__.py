"""terrain_som: online SOM learning of hexapod traversal cost from RGB-D and proprioception.

The package is split into a ROS-free core (features, proprioception, som, terrain_types,
costmap, planner, sim, ...) that holds every decision, and thin rclpy nodes in
``terrain_som.ros.nodes`` that only convert messages, hold parameters and call the core.
"""

__version__ = '0.1.0'
