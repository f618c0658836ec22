"""ROS-free terrain world simulator: geometry, appearance, gait signals, RGB-D rendering.

Modules: ``world`` (terrain height fields, CIELAB appearance, the yard), ``robot``
(per-cycle cost model from Table 1 and instantaneous power/odometry/IMU signals),
``camera`` (ray-cast organized clouds, the camera extrinsic), ``records`` (message-like
records), ``scenarios`` (yard, mats, trails, zigzag + ground truth).  The records become ROS
messages and bags in :mod:`terrain_som.ros.sim_messages` and
:mod:`terrain_som.ros.simulate` (``terrain_som simulate``): nothing here imports ROS.
"""

#: Changes whenever generated data would change (the demo caches bags keyed by it).
SIM_VERSION = '1'
