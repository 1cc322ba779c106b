<launch>
  <!-- Loads NodeDetector into an existing manager. required unless respawn (bond reload). -->
  <arg name="manager"/>
  <arg name="node_map"/>
  <arg name="camera" default="camera"/>
  <arg name="image_transport" default="raw"/>
  <arg name="respawn" default="false"/>
  <node pkg="nodelet" type="nodelet" name="node_detector" output="screen"
        args="load ground_node_localization/NodeDetector $(arg manager)"
        respawn="$(arg respawn)" required="$(eval not respawn)">
    <param name="node_map" value="$(arg node_map)"/>
    <param name="image_transport" value="$(arg image_transport)"/>
    <remap from="camera/image_raw" to="$(arg camera)/image_raw"/>
  </node>
</launch>
