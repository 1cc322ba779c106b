<launch>
  <!-- One worker of a fleet (fleet.launch includes it once per worker): localization.launch in the
       namespace $(arg worker) with its frames prefixed ($(arg worker)/odom, $(arg worker)/vest; map
       shared) and its camera at $(arg worker)/$(arg camera)/image_raw.
       tf_demux:=true (fleet.launch's default): the pipeline's tf listener is remapped to the worker's
       own $(arg worker)/tf and $(arg worker)/tf_static, which the TfDemultiplexer fills with this
       worker's transforms only. The manager is started outside that remapping, so that what the
       pipeline broadcasts (map -> $(arg worker)/odom) still goes to the shared /tf for rviz and the
       planner: the remaps reach the nodelets through their loaders, the broadcaster uses the manager's
       own (unremapped) names. -->
  <arg name="worker"/>
  <arg name="node_map"/>
  <arg name="camera" default="camera"/>
  <arg name="image_transport" default="raw"/>
  <arg name="map_frame" default="map"/>
  <arg name="tf_mode" default="map_to_odom"/>
  <arg name="tf_rate" default="30.0"/>
  <arg name="transform_tolerance" default="0.1"/>
  <arg name="params" default="$(find ground_node_localization)/config/default_params.yaml"/>
  <arg name="markers" default="false"/>
  <arg name="respawn" default="false"/>
  <arg name="tf_demux" default="true"/>

  <group ns="$(arg worker)">
    <include file="$(find ground_node_localization)/launch/manager.launch">
      <arg name="manager" value="ground_node_manager"/>
      <arg name="respawn" value="$(arg respawn)"/>
    </include>
    <group>
      <remap if="$(arg tf_demux)" from="/tf" to="/$(arg worker)/tf"/>
      <remap if="$(arg tf_demux)" from="/tf_static" to="/$(arg worker)/tf_static"/>
      <include file="$(find ground_node_localization)/launch/localization.launch">
        <arg name="node_map" value="$(arg node_map)"/>
        <arg name="camera" value="$(arg camera)"/>
        <arg name="image_transport" value="$(arg image_transport)"/>
        <arg name="manager" value="ground_node_manager"/>
        <arg name="map_frame" value="$(arg map_frame)"/>
        <arg name="odom_frame" value="$(arg worker)/odom"/>
        <arg name="base_frame" value="$(arg worker)/vest"/>
        <arg name="tf_mode" value="$(arg tf_mode)"/>
        <arg name="tf_rate" value="$(arg tf_rate)"/>
        <arg name="transform_tolerance" value="$(arg transform_tolerance)"/>
        <arg name="params" value="$(arg params)"/>
        <arg name="markers" value="$(arg markers)"/>
        <arg name="respawn" value="$(arg respawn)"/>
      </include>
    </group>
  </group>
</launch>
