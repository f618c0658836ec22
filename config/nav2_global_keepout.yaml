# Nav2 (Jazzy) global costmap with terrain_som's predicted costmap as a costmap filter
# mask (KeepoutFilter used as a weighted-areas layer), plus the costmap_filter_info_server
# that announces the mask and its lifecycle manager.  Merge the global_costmap section
# into your Nav2 params file and start the two extra nodes (nav2_map_server
# costmap_filter_info_server, nav2_lifecycle_manager lifecycle_manager) with this file.
# Tested here by parsing and by Nav2's value mapping (test/test_nav2.py); Nav2 itself is
# not installed on the development machine.  Source references: CostmapFilter::getMaskCost
# and KeepoutFilter::process (nav2_costmap_2d/plugins/costmap_filters/, jazzy 1.3.x),
# nav2_map_server/src/costmap_filter_info/costmap_filter_info_server.cpp.
#
# What the filter does:
#   - it never resizes the global costmap (a second StaticLayer would, wiping /map's layer);
#   - mask value v becomes round(2.54 v): walkable 0..99 -> 0..251, 100 -> LETHAL 254;
#     base and multiplier are not used by keepout and must stay 0 and 1;
#   - it merges by maximum: terrain can only raise a cell's cost; a master cell that is
#     NO_INFORMATION takes the terrain cost, even 0;
#   - unknown cells (-1) leave the master cell as it is (the /map and obstacle layers
#     decide there), as do cells outside the 40 m window;
#   - filters run after inflation, so terrain-lethal cells are not inflated;
#   - caveat (KeepoutFilter::updateBounds): when a new mask arrives the refreshed bounds
#     are those of the mask's size at the master's corner, so where the window moved,
#     old terrain costs stay until another layer (e.g. the obstacle layer around the
#     robot) refreshes those cells.  For a small area mapped once, a global costmap with
#     terrain_som's geometry avoids this.
global_costmap:
  global_costmap:
    ros__parameters:
      update_frequency: 1.0
      publish_frequency: 1.0
      global_frame: map
      robot_base_frame: base_link
      robot_radius: 0.3
      resolution: 0.1
      track_unknown_space: true
      plugins: ["static_layer", "obstacle_layer", "inflation_layer"]
      filters: ["terrain_filter"]
      static_layer:
        plugin: "nav2_costmap_2d::StaticLayer"
        map_subscribe_transient_local: true
      obstacle_layer:
        plugin: "nav2_costmap_2d::ObstacleLayer"
        enabled: true
        observation_sources: scan
        scan:
          topic: /scan
          data_type: "LaserScan"
          marking: true
          clearing: true
      inflation_layer:
        plugin: "nav2_costmap_2d::InflationLayer"
        cost_scaling_factor: 3.0
        inflation_radius: 0.7
      terrain_filter:
        plugin: "nav2_costmap_2d::KeepoutFilter"
        enabled: true
        filter_info_topic: "/terrain_som/costmap_filter_info"
        transform_tolerance: 0.3       # the mask is in odom, the costmap in map
        override_lethal_cost: false    # Jazzy >= 1.3.8
      always_send_full_costmap: true

terrain_costmap_filter_info_server:
  ros__parameters:
    type: 0                            # keepout / preferred lanes
    filter_info_topic: "/terrain_som/costmap_filter_info"
    mask_topic: "/terrain_som/costmap"
    base: 0.0
    multiplier: 1.0

lifecycle_manager_terrain_filters:
  ros__parameters:
    autostart: true
    node_names: ["terrain_costmap_filter_info_server"]
