"""The ROS-free core of terrain_som: every decision, in numpy, numba and scikit-learn.

Data flow: ``features`` (RGB-D points -> per-cell d_sa) and ``proprioception`` (power,
velocity, roll -> gait-cycle costs) feed ``learning`` (pairing, the trail, the online
``som``), whose prototypes ``costmap`` uses to predict the cost of every seen cell;
``planner`` finds the path of least eq. (4) cost and ``terrain_types`` names the
clusters.  Shared facts live once: ``grid`` (cells), ``descriptor`` (fields),
``geometry`` (poses), ``terrains`` (Table 1), ``atomic`` (durable writes).  Nothing here
imports rclpy, a message package or rosbags (test/test_layout.py checks it).
"""
