"""ROS-free terrain world simulator: geometry, appearance, gait signals, RGB-D rendering.

Modules: ``world``, ``robot``, ``camera``, ``records``, ``long_walk`` and the package
``scenarios`` (yard, mats, trails, zigzag + ground truth).  The records become ROS
messages and bags in :mod:`terrain_som.ros.simulate`; nothing here imports ROS.
See docs/design/sim.md.
"""

#: Changes whenever generated data would change (the demo caches bags keyed by it).
SIM_VERSION = '1'
