<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>terrain_som</name>
  <version>0.1.0</version>
  <description>
    Online, unsupervised learning of the traversal cost of terrain for a hexapod walking
    robot with Self-Organizing Maps (Faigl and Pragr): shape and CIELAB appearance
    features from RGB-D point clouds, gait-cycle costs from power, velocity and roll,
    a SOM that predicts the cost of terrain only seen, a predicted-cost OccupancyGrid
    and the cost-optimal path around hard ground.
  </description>
  <maintainer email="terrain-som@example.org">terrain_som maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>sensor_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>std_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>rosgraph_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>rcl_interfaces</depend>
  <depend>lifecycle_msgs</depend>
  <depend>std_srvs</depend>
  <!-- TF: the feature node looks up the camera (and the IMU) frames through tf2 -->
  <depend>tf2_msgs</depend>
  <exec_depend>tf2_ros_py</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <depend>visualization_msgs</depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-skimage</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- imufusion (x-io Fusion AHRS, PyPI wheels only): pip key, like rosbags -->
  <exec_depend>python3-imufusion-pip</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-opencv</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
