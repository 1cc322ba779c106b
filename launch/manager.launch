<launch>
  <!-- A nodelet manager for the pipeline. Loaded by the other launch files when manager:= is
       empty; a site's stack may start its own and pass its name instead. -->
  <arg name="manager" default="ground_node_manager"/>
  <arg name="num_worker_threads" default="4"/>
  <arg name="respawn" default="false"/>
  <!-- GNL_LAUNCH_PREFIX: a sanitizer run preloads its runtime into Debian's (uninstrumented) manager. -->
  <node pkg="nodelet" type="nodelet" name="$(arg manager)" args="manager" output="screen" respawn="$(arg respawn)"
        launch-prefix="$(optenv GNL_LAUNCH_PREFIX)">
    <param name="num_worker_threads" value="$(arg num_worker_threads)"/>
  </node>
</launch>
