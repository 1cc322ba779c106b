<launch>
  <!-- The demo: a simulated walk (or bag:=FILE) through the pipeline with sim time, in rviz.
         roslaunch ground_node_localization demo.launch                  # renders a walk first
         roslaunch ground_node_localization demo.launch bag:=walk.bag    # node map: walk_nodes.yaml
       The render happens while the launch file is read (about 2 s per second of walk), so
       nothing starts before the bag and its node map exist. -->
  <arg name="bag" default=""/>
  <arg name="node_map" default=""/>                  <!-- empty: the bag's <name>_nodes.yaml -->
  <arg name="scenario" default="mixed"/>              <!-- for the rendered walk -->
  <arg name="seed" default="1"/>
  <arg name="duration" default="30"/>
  <arg name="work_dir" default="/tmp/ground_node_demo"/>
  <arg name="rviz" default="true"/>
  <arg name="rate" default="1.0"/>                    <!-- playback speed -->
  <arg name="summary" default="false"/>               <!-- print an accuracy summary at the end, then stop -->
  <arg name="tf_mode" default="map_to_odom"/>

  <arg name="rendered" value="$(eval bag == '')"/>
  <arg name="bag_path" value="$(eval work_dir + '/walk.bag' if bag == '' else bag)"/>
  <arg name="map_path" value="$(eval node_map if node_map != '' else bag_path[:-4] + '_nodes.yaml')"/>

  <param name="/use_sim_time" value="true"/>
  <param if="$(arg rendered)" name="ground_node_demo/bag"
         command="rosrun ground_node_localization demo_walk $(arg work_dir) $(arg scenario) $(arg seed) $(arg duration)"/>

  <include file="$(find ground_node_localization)/launch/localization.launch">
    <arg name="node_map" value="$(arg map_path)"/>
    <arg name="tf_mode" value="$(arg tf_mode)"/>
  </include>

  <node pkg="rosbag" type="play" name="player" output="screen"
        args="--clock --wait-for-subscribers --quiet -r $(arg rate) $(arg bag_path) --topics /camera/image_raw /camera/camera_info /tf /tf_static"/>

  <node if="$(arg summary)" pkg="ground_node_localization" type="run_summary" name="run_summary" output="screen"
        required="true">
    <param name="bag" value="$(arg bag_path)"/>
  </node>

  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz"
        args="-d $(find ground_node_localization)/launch/ground_node.rviz"/>
</launch>
