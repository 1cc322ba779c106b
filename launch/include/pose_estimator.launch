<launch>
  <!-- Loads PoseEstimator into an existing manager. required unless respawn (bond reload). -->
  <arg name="manager"/>
  <arg name="node_map"/>
  <arg name="map_frame" default=""/>
  <arg name="odom_frame" default="odom"/>
  <arg name="base_frame" default="vest"/>
  <arg name="tf_mode" default="map_to_odom"/>
  <arg name="tf_rate" default="30.0"/>
  <arg name="transform_tolerance" default="0.1"/>
  <arg name="start_node" default="-1"/>
  <arg name="start_yaw_deg" default="nan"/>
  <arg name="respawn" default="false"/>
  <node pkg="nodelet" type="nodelet" name="pose_estimator" output="screen"
        args="load ground_node_localization/PoseEstimator $(arg manager)"
        respawn="$(arg respawn)" required="$(eval not respawn)">
    <param name="node_map" value="$(arg node_map)"/>
    <param name="map_frame" value="$(arg map_frame)"/>
    <param name="odom_frame" value="$(arg odom_frame)"/>
    <param name="base_frame" value="$(arg base_frame)"/>
    <param name="tf_mode" value="$(arg tf_mode)"/>
    <param name="tf_rate" value="$(arg tf_rate)"/>
    <param name="transform_tolerance" value="$(arg transform_tolerance)"/>
    <param name="start_node" value="$(arg start_node)"/>
    <param name="start_yaw_deg" value="$(arg start_yaw_deg)"/>
  </node>
</launch>
