<library path="lib/libground_node_localization_nodelets">
  <class name="ground_node_localization/NodeMapPublisher"
         type="ground_node_localization::NodeMapPublisherNodelet"
         base_class_type="nodelet::Nodelet">
    <description>Publishes the node map as latched rviz markers (one SPHERE_LIST, a LINE_LIST of headings, id labels near the wearer).</description>
  </class>
</library>
