"""The topic contract: default topic names and their message types (ROS-free).

Every topic the nodes use is *relative* (``camera/points``, ``odom``, ...), so a namespace
(``-r __ns:=/hexapod``) moves the whole suite; ``/clock``, ``/diagnostics``, ``/tf`` and
``/tf_static`` stay global.  :func:`absolute` gives the resolved name bags record.  All
names are defaults (remap with ``--ros-args -r``).  The point layout of
terrain_som/features is :data:`terrain_som.core.descriptor.FEATURE_CLOUD_DTYPE`, the
model layout :data:`MODEL_DIM_LABELS`; the QoS of each topic is in
:mod:`terrain_som.ros.topics` (it needs rclpy), which re-exports these names.
"""

from __future__ import annotations

# Inputs ---------------------------------------------------------------------------
CAMERA_POINTS = 'camera/points'  # sensor_msgs/PointCloud2, x y z + rgb|rgba, NaN invalid
ODOM = 'odom'  # nav_msgs/Odometry, base_link in odom
IMU = 'imu/data'  # sensor_msgs/Imu, orientation -> roll
BATTERY = 'battery_state'  # sensor_msgs/BatteryState, power = |V * I|
GOAL = 'goal_pose'  # geometry_msgs/PoseStamped

# Outputs --------------------------------------------------------------------------
FEATURES = 'terrain_som/features'  # sensor_msgs/PointCloud2, descriptor.FEATURE_CLOUD_DTYPE
GAIT_COSTS = 'terrain_som/gait_costs'  # geometry_msgs/Vector3Stamped: x=c1 W, y=c2 m/s, z=c3
MODEL = 'terrain_som/model'  # std_msgs/Float32MultiArray (rows, cols, dim)
MODEL_INFO = 'terrain_som/model_info'  # std_msgs/String, JSON description of MODEL
COSTMAP = 'terrain_som/costmap'  # nav_msgs/OccupancyGrid
TERRAIN_TYPES = 'terrain_som/terrain_types'  # nav_msgs/OccupancyGrid: type per cell, -1
TERRAIN_TYPES_LEGEND = 'terrain_som/terrain_types_legend'  # visualization_msgs/MarkerArray
UMATRIX = 'terrain_som/umatrix'  # sensor_msgs/Image 32FC1 (rows x cols)
UMATRIX_TYPES = 'terrain_som/umatrix_types'  # sensor_msgs/Image 8UC1: type per prototype
PATH = 'terrain_som/path'  # nav_msgs/Path
DIAGNOSTICS = '/diagnostics'  # diagnostic_msgs/DiagnosticArray
CLOCK = '/clock'  # rosgraph_msgs/Clock (replay)
TF = '/tf'  # tf2_msgs/TFMessage (replayed, never required)
TF_STATIC = '/tf_static'  # tf2_msgs/TFMessage, transient local

#: Nav2's costmap_filter_info_server announces /terrain_som/costmap as a filter mask on
#: this topic (config/nav2_global_keepout.yaml); published by Nav2, not by terrain_som.
NAV2_FILTER_INFO = '/terrain_som/costmap_filter_info'  # nav2_msgs/CostmapFilterInfo

#: Topics the five nodes subscribe to from outside (what a replay delivers).
INPUT_TOPICS: tuple[str, ...] = (CAMERA_POINTS, ODOM, IMU, BATTERY, GOAL)
#: Outputs published transient-local (latched) so late joiners get the last one.
LATCHED_TOPICS: tuple[str, ...] = (
    MODEL,
    MODEL_INFO,
    COSTMAP,
    TERRAIN_TYPES,
    TERRAIN_TYPES_LEGEND,
    UMATRIX,
    UMATRIX_TYPES,
    PATH,
)
#: Topics the nodes publish (what ``--record`` writes): the two streams, then the latched.
OUTPUT_TOPICS: tuple[str, ...] = (FEATURES, GAIT_COSTS, *LATCHED_TOPICS)

#: Message type of every topic of the contract, as ROS type strings.
TYPES: dict[str, str] = {
    CAMERA_POINTS: 'sensor_msgs/msg/PointCloud2',
    ODOM: 'nav_msgs/msg/Odometry',
    IMU: 'sensor_msgs/msg/Imu',
    BATTERY: 'sensor_msgs/msg/BatteryState',
    GOAL: 'geometry_msgs/msg/PoseStamped',
    FEATURES: 'sensor_msgs/msg/PointCloud2',
    GAIT_COSTS: 'geometry_msgs/msg/Vector3Stamped',
    MODEL: 'std_msgs/msg/Float32MultiArray',
    MODEL_INFO: 'std_msgs/msg/String',
    COSTMAP: 'nav_msgs/msg/OccupancyGrid',
    TERRAIN_TYPES: 'nav_msgs/msg/OccupancyGrid',
    TERRAIN_TYPES_LEGEND: 'visualization_msgs/msg/MarkerArray',
    UMATRIX: 'sensor_msgs/msg/Image',
    UMATRIX_TYPES: 'sensor_msgs/msg/Image',
    PATH: 'nav_msgs/msg/Path',
    DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
    CLOCK: 'rosgraph_msgs/msg/Clock',
    TF: 'tf2_msgs/msg/TFMessage',
    TF_STATIC: 'tf2_msgs/msg/TFMessage',
}


def absolute(name: str, namespace: str = '/') -> str:
    """Resolve a topic in ``namespace``: 'odom' -> '/odom' or '/hexapod/odom'.

    Absolute names are returned unchanged (they do not move with a namespace).
    """
    if name.startswith('/'):
        return name
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return f'{ns}/{name}'


# ... and by the names in the root namespace, as bags record them ('/odom').
TYPES.update({absolute(name): kind for name, kind in list(TYPES.items())})

#: Dimension labels of the terrain_som/model Float32MultiArray layout: lattice rows,
#: lattice columns, descriptor fields (their names are in terrain_som/model_info).
MODEL_DIM_LABELS: tuple[str, str, str] = ('rows', 'cols', 'dim')
#: Format tag of the /terrain_som/model_info JSON.
MODEL_INFO_FORMAT = 'terrain_som model info v1'
