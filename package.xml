<?xml version="1.0"?>
<package format="3">
  <name>ground_node_localization</name>
  <version>0.1.0</version>
  <description>
    Absolute localization of a person wearing a down-looking camera, from the DataMatrix
    ground nodes that warehouse AGVs already localize on, fused with the vest's visual odometry.
    A ROS-free core library and thin nodelets in one manager.
  </description>
  <maintainer email="dev@ground-node-localization.invalid">ground_node_localization developers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>catkin</buildtool_depend>

  <build_depend>message_generation</build_depend>
  <build_export_depend>message_runtime</build_export_depend>
  <exec_depend>message_runtime</exec_depend>

  <depend>roscpp</depend>
  <depend>nodelet</depend>
  <depend>pluginlib</depend>
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>diagnostic_updater</depend>
  <depend>tf2</depend>
  <depend>tf2_ros</depend>
  <depend>tf2_msgs</depend>
  <depend>tf2_geometry_msgs</depend>
  <depend>cv_bridge</depend>
  <depend>image_transport</depend>
  <depend>image_geometry</depend>
  <depend>dynamic_reconfigure</depend>
  <depend>rosbag</depend>
  <depend>libopencv-dev</depend>
  <depend>yaml-cpp</depend>
  <depend>libdmtx-dev</depend>
  <!-- the default DataMatrix decoder (CodeReader decoder_backend); scripts/setup installs it -->
  <depend>libzxing-dev</depend>

  <exec_depend>rospy</exec_depend>
  <exec_depend>rviz</exec_depend>

  <test_depend>rostest</test_depend>
  <test_depend>rosunit</test_depend>
  <test_depend>gtest</test_depend>
  <test_depend>roslaunch</test_depend>

  <export>
    <nodelet plugin="${prefix}/nodelet_plugins.xml"/>
    <!-- test only (built with the tests): the zero-copy probe -->
    <nodelet plugin="${prefix}/test/test_nodelet_plugins.xml"/>
  </export>
</package>
