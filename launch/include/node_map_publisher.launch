<launch>
  <!-- Loads NodeMapPublisher into an existing manager. A node map that does not validate makes
       the load fail with the file, line and reason; required="true" then stops the launch.
       respawn:=true instead reloads the nodelet (with bond) when the manager restarts. -->
  <arg name="manager"/>
  <arg name="node_map"/>
  <arg name="map_frame" default=""/>
  <arg name="label_radius" default="6.0"/>
  <arg name="respawn" default="false"/>
  <node pkg="nodelet" type="nodelet" name="node_map_publisher" output="screen"
        args="load ground_node_localization/NodeMapPublisher $(arg manager)"
        respawn="$(arg respawn)" required="$(eval not respawn)">
    <param name="node_map" value="$(arg node_map)"/>
    <param name="map_frame" value="$(arg map_frame)"/>
    <param name="label_radius" value="$(arg label_radius)"/>
  </node>
</launch>
