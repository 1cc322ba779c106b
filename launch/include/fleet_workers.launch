<launch>
  <!-- roslaunch has no loop: this file starts the first worker of $(arg workers) (worker.launch) and
       includes itself for the rest, so that fleet.launch takes the fleet as one argument. -->
  <arg name="workers" default=""/>  <!-- namespaces still to start, separated by spaces -->
  <arg name="node_map" default=""/>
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

  <arg name="first" value="$(eval (workers.split() + [''])[0])"/>
  <arg name="rest" value="$(eval ' '.join(workers.split()[1:]))"/>
  <include if="$(eval first != '')" file="$(dirname)/worker.launch">
    <arg name="worker" value="$(arg first)"/>
    <arg name="node_map" value="$(arg node_map)"/>
    <arg name="camera" value="$(arg camera)"/>
    <arg name="image_transport" value="$(arg image_transport)"/>
    <arg name="map_frame" value="$(arg map_frame)"/>
    <arg name="tf_mode" value="$(arg tf_mode)"/>
    <arg name="tf_rate" value="$(arg tf_rate)"/>
    <arg name="transform_tolerance" value="$(arg transform_tolerance)"/>
    <arg name="params" value="$(arg params)"/>
    <arg name="markers" value="$(arg markers)"/>
    <arg name="respawn" value="$(arg respawn)"/>
    <arg name="tf_demux" value="$(arg tf_demux)"/>
  </include>
  <include if="$(eval rest != '')" file="$(dirname)/fleet_workers.launch">
    <arg name="workers" value="$(arg rest)"/>
    <arg name="node_map" value="$(arg node_map)"/>
    <arg name="camera" value="$(arg camera)"/>
    <arg name="image_transport" value="$(arg image_transport)"/>
    <arg name="map_frame" value="$(arg map_frame)"/>
    <arg name="tf_mode" value="$(arg tf_mode)"/>
    <arg name="tf_rate" value="$(arg tf_rate)"/>
    <arg name="transform_tolerance" value="$(arg transform_tolerance)"/>
    <arg name="params" value="$(arg params)"/>
    <arg name="markers" value="$(arg markers)"/>
    <arg name="respawn" value="$(arg respawn)"/>
    <arg name="tf_demux" value="$(arg tf_demux)"/>
  </include>
</launch>
