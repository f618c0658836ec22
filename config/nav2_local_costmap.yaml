# Nav2 (Jazzy) local costmap with terrain_som's predicted costmap as a StaticLayer.
# Merge this section into your Nav2 params file (it is the local_costmap of
# nav2_bringup/params/nav2_params.yaml with the terrain layer first).  Tested here by
# parsing and by Nav2's value mapping (test/test_nav2.py); Nav2 itself is not installed
# on the development machine.  Source references: StaticLayer::interpretValue and the
# rolling-window branch of StaticLayer::updateCosts (nav2_costmap_2d/plugins/static_layer.cpp,
# jazzy 1.3.x).
#
# What the terrain layer does:
#   - /terrain_som/costmap is a 40 m x 40 m grid at 0.1 m in odom that follows the robot
#     (terrain_som re-centres it by whole cells 10 m before an edge), so it always covers
#     this 6 m x 6 m window; in a rolling costmap the StaticLayer samples it cell by cell
#     through TF (identity here: same frame) and never resizes the master.
#   - walkable cells are published 0..99 and read as floor(254 v / 100) = 0..251, below
#     INSCRIBED (253); 100 (terrain_som's impassable: novelty_policy lethal or lethal_cost)
#     is LETHAL 254.  trinary_costmap must be false or every value below 100 would be FREE.
#   - unknown cells (-1, never seen by the camera) are FREE (0) with
#     track_unknown_space false, as below: the local costmap of nav2_bringup tracks no
#     unknown space and DWB refuses NO_INFORMATION cells.  With track_unknown_space true
#     they become NO_INFORMATION (255) and overwrite the window (the terrain layer is
#     first and sets every cell it covers).
#   - on Nav2 1.5.x (Rolling), inscribed_obstacle_cost_value (default 99) turns 99 into
#     INSCRIBED: set terrain_som's occupancy_max to 98 there.
local_costmap:
  local_costmap:
    ros__parameters:
      update_frequency: 5.0
      publish_frequency: 2.0
      global_frame: odom               # terrain_som's map_frame
      robot_base_frame: base_link
      rolling_window: true
      width: 6                         # int metres
      height: 6
      resolution: 0.1                  # terrain_som's resolution: one terrain cell per cell
      robot_radius: 0.3
      trinary_costmap: false           # graded costs (default true would read 0..99 as FREE)
      lethal_cost_threshold: 100       # 100 -> LETHAL 254; 0..99 -> 0..251
      track_unknown_space: false       # -1 (unseen terrain) -> FREE 0
      unknown_cost_value: 255          # int8 -1 read as uint8
      use_maximum: false
      transform_tolerance: 0.3
      plugins: ["terrain_layer", "voxel_layer", "inflation_layer"]
      terrain_layer:
        plugin: "nav2_costmap_2d::StaticLayer"
        enabled: true
        map_topic: "/terrain_som/costmap"
        map_subscribe_transient_local: true   # terrain_som publishes transient local
        subscribe_to_updates: false           # the origin moves: full grids only
        footprint_clearing_enabled: false
      voxel_layer:
        plugin: "nav2_costmap_2d::VoxelLayer"
        enabled: true
        publish_voxel_map: true
        origin_z: 0.0
        z_resolution: 0.05
        z_voxels: 16
        max_obstacle_height: 2.0
        mark_threshold: 0
        observation_sources: scan
        scan:
          topic: /scan
          max_obstacle_height: 2.0
          clearing: true
          marking: true
          data_type: "LaserScan"
          raytrace_max_range: 3.0
          obstacle_max_range: 2.5
      inflation_layer:
        plugin: "nav2_costmap_2d::InflationLayer"
        cost_scaling_factor: 3.0
        inflation_radius: 0.7
      always_send_full_costmap: true
