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
#: The fleet (issue 24): each learner's stored samples, and the request to send them again.
SAMPLES = 'terrain_som/samples'  # sensor_msgs/PointCloud2, ros/samples.py: d + seq + stamp
SAMPLES_SINCE = 'terrain_som/samples_since'  # std_msgs/UInt64: resend samples from this seq
#: Namespace of the fleet learner: its model is /fleet/terrain_som/model (and model_info).
FLEET_NAMESPACE = '/fleet'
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
    SAMPLES: 'sensor_msgs/msg/PointCloud2',
    SAMPLES_SINCE: 'std_msgs/msg/UInt64',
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


def topics_markdown() -> str:
    """docs/topics.md: every contract topic with its type, publisher, subscribers and QoS.

    Who publishes and subscribes is the nodes' wiring (terrain_som/ros/nodes); the QoS
    column says what the contract fixes (latched outputs, adaptive driver inputs).
    """
    nodes = ('feature_node', 'proprioception_node', 'learner_node', 'costmap_node')
    roles = {  # topic: (publisher, subscribers)
        CAMERA_POINTS: ('the camera driver', 'feature_node'),
        ODOM: ('odometry', ', '.join((*nodes, 'planner_node'))),
        IMU: ('the IMU driver', 'proprioception_node'),
        BATTERY: ('the power board', 'proprioception_node'),
        GOAL: ('RViz "2D Goal Pose", your mission', 'planner_node'),
        FEATURES: ('feature_node', 'learner_node, costmap_node'),
        GAIT_COSTS: ('proprioception_node', 'learner_node'),
        MODEL: ('learner_node', 'costmap_node'),
        MODEL_INFO: ('learner_node', 'costmap_node'),
        COSTMAP: ('costmap_node', 'planner_node, Nav2, RViz'),
        TERRAIN_TYPES: ('costmap_node', 'RViz'),
        TERRAIN_TYPES_LEGEND: ('costmap_node', 'RViz'),
        UMATRIX: ('learner_node', 'RViz'),
        UMATRIX_TYPES: ('learner_node', 'RViz'),
        PATH: ('planner_node', 'Nav2, RViz'),
        SAMPLES: ('learner_node (each stored sample; again on samples_since)', 'fleet_node'),
        SAMPLES_SINCE: ('fleet_node (the first seq it lacks)', 'learner_node'),
        DIAGNOSTICS: ('every node, about 1 Hz', 'diagnostic tools'),
        CLOCK: ('terrain_som replay, ros2 bag play', 'every node with use_sim_time'),
        TF: ('robot_state_publisher, localisation', 'feature_node, proprioception_node'),
        TF_STATIC: ('robot_state_publisher', 'feature_node, proprioception_node'),
    }
    lines = [
        '# Topics',
        '',
        'Generated from `terrain_som/contract.py` by `contract.topics_markdown()`; do not',
        'edit by hand. Regenerate with',
        "`python -c 'from terrain_som.contract import topics_markdown as t; "
        'print(t(), end="")\' > docs/topics.md`.',
        '',
        'Names as they resolve in the root namespace; every name without a leading `/` in',
        'the contract is relative and moves with a namespace (`-r __ns:=/hexapod`). What each',
        'message carries, field by field: [robot integration](robot.md#the-topic-contract).',
        '',
        '| topic | type | publisher | subscribers | QoS |',
        '|---|---|---|---|---|',
    ]
    qos = {
        CAMERA_POINTS: 'adaptive (`cloud_reliability`), keep last `cloud_queue_depth`',
        ODOM: 'adaptive (`input_reliability`); keep last 1 where only the newest pose counts',
        IMU: 'adaptive (`input_reliability`)',
        BATTERY: 'adaptive (`input_reliability`)',
        CLOCK: "the publisher's",
        TF: "tf2's",
        TF_STATIC: "tf2's (transient local)",
        SAMPLES: 'reliable, keep last 100',
        SAMPLES_SINCE: 'reliable, keep last 10',
    }
    seen = set()
    for name in TYPES:  # a topic added to TYPES without a role here fails (KeyError)
        if absolute(name) in seen:
            continue
        seen.add(absolute(name))
        publisher, subscribers = roles[name]
        latched = 'transient local, reliable, depth 1' if name in LATCHED_TOPICS else None
        row = (TYPES[name].replace('/msg/', '/'), publisher, subscribers)
        lines.append(
            f'| `{absolute(name)}` | '
            + ' | '.join(row)
            + f' | {latched or qos.get(name, "reliable")} |'
        )
    lines += [
        '',
        f'Also announced, by Nav2 and not by terrain_som: `{NAV2_FILTER_INFO}`',
        '(nav2_msgs/CostmapFilterInfo, [Nav2](nav2.md)).',
        '',
        'The fleet learner (`terrain_som fleet`, [design](design/fleet.md)) runs in',
        f'`{FLEET_NAMESPACE}`: it takes `<robot>/{SAMPLES}` of each robot, asks',
        f'`<robot>/{SAMPLES_SINCE}`, and publishes `{absolute(MODEL, FLEET_NAMESPACE)}`,',
        f'`{absolute(MODEL_INFO, FLEET_NAMESPACE)}`, `{absolute(UMATRIX, FLEET_NAMESPACE)}` and',
        f'`{absolute(UMATRIX_TYPES, FLEET_NAMESPACE)}` as the learner does its own; a',
        'costmap node reads them with its `model_topic` parameter.',
        '',
    ]
    return '\n'.join(lines)
