<launch>
  <!-- A fleet of worn devices in one ROS graph: one pipeline per worker, each in its own namespace with
       its frames prefixed, the tf demultiplexer, and the planner's KeepOutAggregator.
         roslaunch ground_node_localization fleet.launch node_map:=FILE count:=8        # worker_01 .. worker_08
         roslaunch ground_node_localization fleet.launch node_map:=FILE workers:="worker_07 worker_12"
       Worker W: camera $(arg W)/camera/image_raw and camera_info; odometry W/odom -> W/vest and the mount
       W/vest -> W/down_camera_optical on the shared /tf and /tf_static; outputs in W/ground_node/...,
       map -> W/odom on /tf. The planner reads keep_out_array (ground_node_localization/KeepOutArray).

       tf: every vest publishes on the one shared /tf (rviz and the planner see the whole fleet), and the
       TfDemultiplexer hands each pipeline only its own worker's transforms (on W/tf, W/tf_static): a tf2
       listener deserializes every message on its topic, so N pipelines on /tf would each pay for the
       whole fleet, N^2 in all (README "Fleet" has the measurement). tf_demux:=false puts every pipeline
       on the shared /tf instead (localization.launch's plain deployment). -->
  <arg name="node_map"/>
  <arg name="count" default="2"/>                  <!-- workers worker_01 .. worker_<count>, unless workers is given -->
  <arg name="workers" default=""/>                 <!-- the workers' namespaces, separated by spaces -->
  <arg name="camera" default="camera"/>
  <arg name="image_transport" default="raw"/>
  <arg name="map_frame" default="map"/>            <!-- shared by every worker; the aggregator refuses zones in another -->
  <arg name="tf_mode" default="map_to_odom"/>
  <arg name="tf_rate" default="30.0"/>
  <arg name="transform_tolerance" default="0.1"/>
  <arg name="params" default="$(find ground_node_localization)/config/default_params.yaml"/>
  <arg name="markers" default="false"/>            <!-- each pipeline's node map markers (the same map N times) -->
  <arg name="respawn" default="false"/>
  <arg name="tf_demux" default="true"/>
  <arg name="tf_workers" default=""/>              <!-- frame prefixes the demultiplexer routes; empty: the workers above
                                                        (list more when other machines run workers in this graph) -->
  <arg name="aggregator" default="true"/>
  <arg name="silent_periods" default="2.0"/>       <!-- the aggregator: UNKNOWN after this many tf periods of silence -->

  <arg name="worker_list" value="$(eval workers if workers.strip() else ' '.join(['worker_%02d' % (i + 1) for i in range(int(count))]))"/>

  <include file="$(find ground_node_localization)/launch/include/fleet_workers.launch">
    <arg name="workers" value="$(arg worker_list)"/>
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

  <!-- Standalone, not in a worker's manager: a worker's crash must not take the fleet's tf with it.
       GNL_LAUNCH_PREFIX: a sanitizer run preloads its runtime into Debian's (uninstrumented) nodelet. -->
  <node if="$(arg tf_demux)" pkg="nodelet" type="nodelet" name="tf_demultiplexer" output="screen"
        args="standalone ground_node_localization/TfDemultiplexer" required="true"
        launch-prefix="$(optenv GNL_LAUNCH_PREFIX)">
    <param name="workers" value="$(eval tf_workers if tf_workers.strip() else worker_list)"/>
  </node>
  <node if="$(arg aggregator)" pkg="nodelet" type="nodelet" name="keep_out_aggregator" output="screen"
        args="standalone ground_node_localization/KeepOutAggregator" required="true"
        launch-prefix="$(optenv GNL_LAUNCH_PREFIX)">
    <param name="workers" value="$(arg worker_list)"/>
    <param name="map_frame" value="$(arg map_frame)"/>
    <param name="tf_rate" value="$(arg tf_rate)"/>
    <param name="transform_tolerance" value="$(arg transform_tolerance)"/>
    <param name="silent_periods" value="$(arg silent_periods)"/>
  </node>
</launch>
