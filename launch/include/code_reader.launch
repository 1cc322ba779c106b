<launch>
  <!-- Loads CodeReader into an existing manager. required unless respawn (bond reload). -->
  <arg name="manager"/>
  <arg name="node_map"/>
  <arg name="respawn" default="false"/>
  <node pkg="nodelet" type="nodelet" name="code_reader" output="screen"
        args="load ground_node_localization/CodeReader $(arg manager)"
        respawn="$(arg respawn)" required="$(eval not respawn)">
    <param name="node_map" value="$(arg node_map)"/>
  </node>
</launch>
