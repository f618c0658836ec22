# terrain_som parameters (standard ROS 2 params file; one section per node).
# Sections are '/**/<node>' so that they apply under any namespace (-r __ns:=/hexapod):
# rcl matches a plain 'feature_node:' only to the node /feature_node.
# Pass it with:  ros2 run terrain_som <node> --ros-args --params-file config/terrain_som.yaml
# Types and allowed ranges are declared in terrain_som/ros/params.py and checked at start;
# `ros2 param describe <node> <name>` shows them. Names here that no node has are reported.

# Shared by every node (each node declares only those it uses): the frame and geometry
# of the feature grid (the costmap has the same cells), the c1 scaling of the costmap and
# the gait-cycle length.
/**:
  ros__parameters:
    map_frame: odom          # frame of the feature grid, costmap and path
    resolution: 0.1          # grid cell size [m]
    grid_size_x: 40.0        # grid extent along map x [m]; points outside are refused
    grid_size_y: 40.0        # grid extent along map y [m]
    grid_origin_x: -20.0     # map x of the corner of cell (0, 0) at start [m]
    grid_origin_y: -20.0     # map y of the corner of cell (0, 0) at start [m]
    rolling_window: true     # the grid follows the robot, moving by whole cells
    recentre_margin: 10.0    # re-centre on the robot when it is this close to an edge [m]
    cost_min: 9.0            # planning cost mapped to OccupancyGrid value 0 [W]
    cost_max: 15.0           # planning cost mapped to OccupancyGrid value occupancy_max [W]
    occupancy_max: 99        # walkable cells get 0..99 (Nav2 reads <= 251 < INSCRIBED 253);
                             # 100 = impassable only; use 98 on Nav2 1.5.x (Rolling)
    window_length: 10.0      # one gait cycle [s]
    descriptor: extended     # descriptor profile of the feature, learner and costmap nodes:
                             # extended (d_sa + L*, roughness, inclination, every dimension
                             # scaled) or paper (d_sa, raw, as in the paper); README
    input_reliability: auto  # odometry/IMU/battery subscriptions: auto (reliable when every
                             # publisher offers it, else best effort), reliable, best_effort
    autostart: true          # configure and activate at start (false: lifecycle manager)
    base_frame: base_link    # the robot's body frame (child frame of the odometry)
    odom_frame: odom         # frame of the odometry poses (their header.frame_id)

/**/feature_node:
  ros__parameters:
    min_points: 8            # points a cell needs before its features are published
    support_radius: 0        # >0: a cell's features are those of the (2r+1)^2 cells around it
    max_range: 3.0           # points farther than this from the camera are ignored [m]
    min_range: 0.1           # points closer than this to the camera are invalid [m]
                             # (as are NaN points and exact (0, 0, 0), RealSense's "no depth")
    publish_rate: 1.0        # rate of /terrain_som/features [Hz]
    cloud_queue_depth: 4     # clouds waiting for the callback (the integration worker still
                             # takes the newest); 1 loses every cloud a newer one replaces
                             # before its turn (a quarter of them in a 15x replay)
    integrate_rate: 0.0      # most clouds integrated per second, by stamp [Hz]; 0 = as many
                             # as the node keeps up with (a busy node takes the newest)
    cloud_reliability: auto  # auto adapts to the camera driver (most offer best effort);
                             # reliable / best_effort force one
    odom_buffer: 30.0        # span of the odometry buffer used to place clouds [s]; it must
                             # span the lag of a cloud behind the newest odometry (up to
                             # 15 s of bag time in a 15x replay of a saturated process)
    # Static base_link -> camera optical frame extrinsic (REP-103 optical: z forward,
    # x right, y down); matches the simulator's hexapod (terrain_som/sim/camera.py).
    camera_x: 0.12           # [m]
    camera_y: 0.0            # [m]
    camera_z: 0.25           # [m]
    camera_roll: -2.2689280275926285   # [rad] (fixed-axis roll, pitch, yaw)
    camera_pitch: 0.0        # [rad]
    camera_yaw: -1.5707963267948966    # [rad]

/**/proprioception_node:
  ros__parameters:
    max_gap: 1.0             # longest gap allowed in any stream inside a window [s]
    min_distance: 0.02       # windows travelling less than this are dropped [m]
    max_invalid_fraction: 0.05  # share of invalid samples tolerated in a window
    stream_timeout: 5.0      # a stream silent this long (arrival time) is given up for the
                             # windows the others passed: they drop as 'silent' [s]
    imu_orientation: auto    # roll from: auto (the Imu's orientation if it has one, else
                             # estimated from gyro + accelerometer), message, estimate
    attitude_gain: 0.5       # gain of that estimate's filter (docs/raw_imu.md)

/**/learner_node:
  ros__parameters:
    state_dir: ~/.ros/terrain_som   # trail and model are kept here
    rows: 10                 # SOM lattice rows
    cols: 10                 # SOM lattice columns
    k: 3                     # prototypes averaged for a prediction
    gain: 10.0               # initial neighbourhood gain G0
    learning_rate: 0.99      # mu
    gain_decay: 0.05         # alpha: G <- (1 - alpha) G after each epoch
    epochs: 300              # epochs of a full refit
    min_samples: 50          # descriptors needed before the first full refit
    retrain_every: 100       # new descriptors between full refits
    seed: 0                  # seed of every random choice of the learner
    footprint_radius: 0.15   # radius of the robot footprint swept in a gait cycle [m]
    max_cells_per_cycle: 20  # cap on descriptors formed from one gait cycle
    pairing_wait: 10.0       # gait costs wait for the poses of their window (and, with
                             # features_by_stamp, poses for the features stamped after
                             # them) at most this long (arrival time) [s]
    features_by_stamp: false # true: a features message applies to the poses stamped after
                             # it, whatever the delivery order; false: from its arrival on
                             # (on the yard the demo's path was better so; README)

/**/costmap_node:
  ros__parameters:
    k: 3                     # prototypes averaged for a prediction
    weight_c1: 1.0           # planning cost = w1*c1 + w2*c2 + w3*c3 (c1 in W)
    weight_c2: 0.0           # weight of c2 (m/s)
    weight_c3: 0.0           # weight of c3 (rad^2)
    novelty_threshold: 0.0   # d_sa distance to the nearest prototype beyond which a cell is novel; 0 = off
    novelty_policy: unknown  # novel cells become: unknown (-1), max (cost_max, walkable)
                             # or lethal (100, impassable)
    lethal_cost: 0.0         # planning cost [W] at or above which a cell is impassable (100); 0 = off
    smoothing_radius: 1      # a cell's costs: median over the predicted cells within this
                             # many cells (spatial consistency; 0 = off; README)
    publish_rate: 1.0        # costmap re-prediction rate when features change [Hz]
    model_topic: terrain_som/model  # the model predicted with (model_info: <this>_info):
                             # this robot's learner, or the fleet's: /fleet/terrain_som/model

/**/fleet_node:
  ros__parameters:
    robots: ['/hexapod1', '/hexapod2']  # namespaces of the robots the fleet learns from
                             # (terrain_som fleet --robots ...); others are ignored
    state_dir: ~/.ros/terrain_som_fleet  # the fleet's trail: one file per robot
    model_period: 10.0       # least time between two fleet model publications [s] (0: each
                             # change): with N robots a model per N gait cycles otherwise
    rows: 10                 # SOM lattice rows (as the learner's: the costmap reads either)
    cols: 10                 # SOM lattice columns
    gain: 10.0               # initial neighbourhood gain G0
    learning_rate: 0.99      # mu
    gain_decay: 0.05         # alpha
    epochs: 300              # epochs of a full refit
    min_samples: 50          # samples (of all robots) before the first full refit
    retrain_every: 100       # new samples between full refits
    seed: 0                  # seed of every random choice of the fleet learner

/**/planner_node:
  ros__parameters:
    unknown_policy: impassable   # unknown cells (-1): impassable or max (cost_max)
