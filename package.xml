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

  <!-- Exported: the messages, the generated dynamic_reconfigure configs and the core's headers
       (OpenCV) are what a downstream package builds against -->
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>dynamic_reconfigure</depend>
  <depend>libopencv-dev</depend>

  <!-- Private: the nodelets, localize_bag, the core's implementation -->
  <build_depend>roscpp</build_depend>                <exec_depend>roscpp</exec_depend>
  <build_depend>roslib</build_depend>                <exec_depend>roslib</exec_depend>  <!-- ros/package.h -->
  <build_depend>nodelet</build_depend>               <exec_depend>nodelet</exec_depend>
  <build_depend>pluginlib</build_depend>             <exec_depend>pluginlib</exec_depend>
  <build_depend>message_filters</build_depend>       <exec_depend>message_filters</exec_depend>
  <build_depend>nav_msgs</build_depend>              <exec_depend>nav_msgs</exec_depend>
  <build_depend>visualization_msgs</build_depend>    <exec_depend>visualization_msgs</exec_depend>
  <build_depend>diagnostic_msgs</build_depend>       <exec_depend>diagnostic_msgs</exec_depend>
  <build_depend>diagnostic_updater</build_depend>    <exec_depend>diagnostic_updater</exec_depend>
  <build_depend>rosgraph_msgs</build_depend>         <exec_depend>rosgraph_msgs</exec_depend>  <!-- /clock -->
  <build_depend>tf2</build_depend>                   <exec_depend>tf2</exec_depend>
  <build_depend>tf2_ros</build_depend>               <exec_depend>tf2_ros</exec_depend>
  <build_depend>tf2_msgs</build_depend>              <exec_depend>tf2_msgs</exec_depend>
  <build_depend>cv_bridge</build_depend>             <exec_depend>cv_bridge</exec_depend>
  <build_depend>image_transport</build_depend>       <exec_depend>image_transport</exec_depend>
  <build_depend>rosbag</build_depend>                <exec_depend>rosbag</exec_depend>
  <build_depend>xmlrpcpp</build_depend>              <exec_depend>xmlrpcpp</exec_depend>
  <build_depend>boost</build_depend>                 <exec_depend>boost</exec_depend>  <!-- thread, program_options (the tools' arguments) -->
  <build_depend>yaml-cpp</build_depend>              <exec_depend>yaml-cpp</exec_depend>
  <build_depend>libdmtx-dev</build_depend>           <exec_depend>libdmtx-dev</exec_depend>
  <!-- the default DataMatrix decoder (CodeReader decoder_backend zxing), zxing-cpp 1.4 to 2.x; optional
       at build time: without it (Noetic's Ubuntu 20.04 has none) the build uses libdmtx only -->
  <build_depend condition="$ROS_DISTRO != noetic">libzxing-dev</build_depend>
  <exec_depend condition="$ROS_DISTRO != noetic">libzxing-dev</exec_depend>
  <!-- the tools' JSON (detect_image, the summary JSON of localize_bag): header-only -->
  <build_depend>nlohmann-json-dev</build_depend>

  <!-- Python tools and the run-time programs the tools start -->
  <exec_depend>rospy</exec_depend>
  <exec_depend>rosmaster</exec_depend>  <!-- localize_bag starts a private master -->
  <exec_depend>rosbash</exec_depend>    <!-- demo_walk: rosrun -->
  <exec_depend>roslaunch</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>  <!-- evaluate's plots -->
  <exec_depend>rviz</exec_depend>

  <test_depend>rostest</test_depend>
  <test_depend>roslaunch</test_depend>  <!-- roslaunch_add_file_check -->
  <test_depend>rosunit</test_depend>
  <test_depend>gtest</test_depend>
  <test_depend>rosgraph</test_depend>
  <test_depend>python3-yaml</test_depend>
  <test_depend>python3-numpy</test_depend>   <!-- test/ros/test_compressed_bag.py -->
  <test_depend>python3-opencv</test_depend>  <!-- test/ros/test_compressed_bag.py -->

  <export>
    <nodelet plugin="${prefix}/nodelet_plugins.xml"/>
  </export>
</package>
