<launch>
  <!-- The node map as latched rviz markers on ground_node/markers.
       roslaunch ground_node_localization node_map.launch node_map:=FILE -->
  <arg name="node_map"/>
  <arg name="manager" default=""/>       <!-- empty: start a manager of our own -->
  <arg name="map_frame" default=""/>     <!-- empty: the node map's frame_id -->
  <arg name="label_radius" default="6.0"/>
  <arg name="respawn" default="false"/>

  <arg name="own_manager" value="$(eval manager == '')"/>
  <arg name="manager_name" value="$(eval 'ground_node_manager' if manager == '' else manager)"/>
  <include if="$(arg own_manager)" file="$(find ground_node_localization)/launch/manager.launch">
    <arg name="manager" value="$(arg manager_name)"/>
  </include>
  <include file="$(find ground_node_localization)/launch/include/node_map_publisher.launch">
    <arg name="manager" value="$(arg manager_name)"/>
    <arg name="node_map" value="$(arg node_map)"/>
    <arg name="map_frame" value="$(arg map_frame)"/>
    <arg name="label_radius" value="$(arg label_radius)"/>
    <arg name="respawn" value="$(arg respawn)"/>
  </include>
</launch>
