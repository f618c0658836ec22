"""The ROS 2 layer: topics and QoS, message conversions, parameters, bags, the nodes.

The nodes in :mod:`terrain_som.ros.nodes` only convert messages, hold parameters and
call :mod:`terrain_som.core`; :mod:`.compose` runs them in one process, :mod:`.replay`
feeds them a bag (over DDS or in process through :mod:`.bus`).
"""
