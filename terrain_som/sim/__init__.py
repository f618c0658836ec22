"""ROS-free terrain world simulator: geometry, appearance, gait signals, RGB-D rendering.

Modules: ``world`` (terrain height fields, CIELAB appearance, the yard), ``robot``
(per-cycle cost model from Table 1 and instantaneous power/odometry/IMU signals),
``camera`` (ray-cast organized clouds, the camera extrinsic), ``records`` (message-like
records), ``scenarios`` (yard, trails, zigzag + ground truth), ``ros_messages`` (the only
module that builds ROS messages) and ``cli`` (``terrain_som simulate``).
"""

#: Changes whenever generated data would change (the demo caches bags keyed by it).
SIM_VERSION = '1'
