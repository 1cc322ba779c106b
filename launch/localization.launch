<launch>
  <!-- The whole pipeline in one nodelet manager (shared/spec/interface.md, "Launch"):
       roslaunch ground_node_localization localization.launch node_map:=FILE
       Topics are relative to the namespace this runs in (one per worn device). -->
  <arg name="node_map"/>
  <arg name="camera" default="camera"/>            <!-- $(arg camera)/image_raw, $(arg camera)/camera_info -->
  <arg name="image_transport" default="raw"/>
  <arg name="manager" default=""/>                 <!-- empty: start a manager of our own -->
  <arg name="map_frame" default=""/>               <!-- empty: the node map's frame_id -->
  <arg name="odom_frame" default="odom"/>
  <arg name="base_frame" default="vest"/>
  <arg name="tf_mode" default="map_to_odom"/>      <!-- map_to_odom | map_to_base | none -->
  <arg name="tf_rate" default="30.0"/>             <!-- Hz, map -> odom re-broadcast (map_to_odom) -->
  <arg name="transform_tolerance" default="0.1"/>  <!-- s, map -> odom stamped ahead by this (amcl style) -->
  <arg name="start_node" default="-1"/>            <!-- >= 0: the first unread node seen before any fix is this one -->
  <arg name="start_yaw_deg" default="nan"/>        <!-- with start_node: the wearer's heading then (map frame), degrees -->
  <arg name="params" default="$(find ground_node_localization)/config/default_params.yaml"/>
  <arg name="markers" default="true"/>             <!-- the node map on ground_node/markers -->
  <arg name="respawn" default="false"/>            <!-- true: reload the nodelets when the manager restarts (bond) -->

  <arg name="own_manager" value="$(eval manager == '')"/>
  <arg name="manager_name" value="$(eval 'ground_node_manager' if manager == '' else manager)"/>

  <!-- Site tuning, keyed by nodelet name (node_detector, code_reader, pose_estimator). -->
  <rosparam command="load" file="$(arg params)"/>
  <!-- Each nodelet checks the file at start-up (unknown keys, types) and stops with FILE:LINE. -->
  <param name="node_detector/params_file" value="$(arg params)"/>
  <param name="code_reader/params_file" value="$(arg params)"/>
  <param name="pose_estimator/params_file" value="$(arg params)"/>
  <param name="node_map_publisher/params_file" value="$(arg params)"/>

  <include if="$(arg own_manager)" file="$(find ground_node_localization)/launch/manager.launch">
    <arg name="manager" value="$(arg manager_name)"/>
    <arg name="respawn" value="$(arg respawn)"/>
  </include>
  <include file="$(find ground_node_localization)/launch/include/node_detector.launch">
    <arg name="manager" value="$(arg manager_name)"/>
    <arg name="node_map" value="$(arg node_map)"/>
    <arg name="camera" value="$(arg camera)"/>
    <arg name="image_transport" value="$(arg image_transport)"/>
    <arg name="respawn" value="$(arg respawn)"/>
  </include>
  <include file="$(find ground_node_localization)/launch/include/code_reader.launch">
    <arg name="manager" value="$(arg manager_name)"/>
    <arg name="node_map" value="$(arg node_map)"/>
    <arg name="respawn" value="$(arg respawn)"/>
  </include>
  <include file="$(find ground_node_localization)/launch/include/pose_estimator.launch">
    <arg name="manager" value="$(arg manager_name)"/>
    <arg name="node_map" value="$(arg node_map)"/>
    <arg name="map_frame" value="$(arg map_frame)"/>
    <arg name="odom_frame" value="$(arg odom_frame)"/>
    <arg name="base_frame" value="$(arg base_frame)"/>
    <arg name="tf_mode" value="$(arg tf_mode)"/>
    <arg name="tf_rate" value="$(arg tf_rate)"/>
    <arg name="transform_tolerance" value="$(arg transform_tolerance)"/>
    <arg name="start_node" value="$(arg start_node)"/>
    <arg name="start_yaw_deg" value="$(arg start_yaw_deg)"/>
    <arg name="respawn" value="$(arg respawn)"/>
  </include>
  <include if="$(arg markers)" file="$(find ground_node_localization)/launch/include/node_map_publisher.launch">
    <arg name="manager" value="$(arg manager_name)"/>
    <arg name="node_map" value="$(arg node_map)"/>
    <arg name="map_frame" value="$(arg map_frame)"/>
    <arg name="respawn" value="$(arg respawn)"/>
  </include>
</launch>
