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
  <!-- placeholder until the package has a public home (.invalid, as the maintainer address) -->
  <url type="website">https://ground-node-localization.invalid/</url>

  <buildtool_depend>catkin</buildtool_depend>

  <build_depend>message_generation</build_depend>
  <build_export_depend>message_runtime</build_export_depend>
  <exec_depend>message_runtime</exec_depend>

  <!-- C++: the nodelets, localize_bag and the tests -->
  <depend>roscpp</depend>
  <depend>roslib</depend>               <!-- ros/package.h: localize_bag finds the default params -->
  <depend>nodelet</depend>
  <depend>pluginlib</depend>
  <depend>message_filters</depend>
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>diagnostic_updater</depend>
  <depend>rosgraph_msgs</depend>        <!-- localize_bag publishes /clock -->
  <depend>tf2</depend>
  <depend>tf2_ros</depend>
  <depend>tf2_msgs</depend>
  <depend>cv_bridge</depend>
  <depend>image_transport</depend>
  <depend>dynamic_reconfigure</depend>
  <depend>rosbag</depend>
  <depend>xmlrpcpp</depend>             <!-- localize_bag: parameters from its YAML files -->
  <depend>boost</depend>
  <depend>libopencv-dev</depend>        <!-- also in the core's public headers -->
  <depend>yaml-cpp</depend>
  <depend>libdmtx-dev</depend>
  <!-- the default DataMatrix decoder (CodeReader decoder_backend zxing); optional at build time:
       -DGROUND_NODE_LOCALIZATION_WITH_ZXING=OFF builds without it (libdmtx only) -->
  <depend>libzxing-dev</depend>

  <!-- Python tools and the run-time programs the tools start -->
  <exec_depend>rospy</exec_depend>
  <exec_depend>rosmaster</exec_depend>  <!-- localize_bag starts a private master -->
  <exec_depend>rosbash</exec_depend>    <!-- demo_walk: rosrun -->
  <exec_depend>roslaunch</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>  <!-- evaluate's plots -->
  <exec_depend>rviz</exec_depend>

  <test_depend>rostest</test_depend>
  <test_depend>rosunit</test_depend>
  <test_depend>gtest</test_depend>
  <test_depend>rosgraph</test_depend>
  <test_depend>python3-yaml</test_depend>

  <export>
    <nodelet plugin="${prefix}/nodelet_plugins.xml"/>
  </export>
</package>
