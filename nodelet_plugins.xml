<library path="lib/libground_node_localization_nodelets">
  <class name="ground_node_localization/NodeMapPublisher"
         type="ground_node_localization::NodeMapPublisherNodelet"
         base_class_type="nodelet::Nodelet">
    <description>Publishes the node map as latched rviz markers (one SPHERE_LIST, a LINE_LIST of headings, id labels near the wearer).</description>
  </class>
  <class name="ground_node_localization/NodeDetector"
         type="ground_node_localization::NodeDetectorNodelet"
         base_class_type="nodelet::Nodelet">
    <description>Camera image + camera_info to the region of interest around a node and its focus measure (ORB matching, K-means, blur gate).</description>
  </class>
  <class name="ground_node_localization/CodeReader"
         type="ground_node_localization::CodeReaderNodelet"
         base_class_type="nodelet::Nodelet">
    <description>Finds the 3 x 3 grid in the region of interest, then reads and validates the DataMatrix payloads cell by cell (zxing-cpp, or libdmtx under a time budget).</description>
  </class>
  <class name="ground_node_localization/PoseEstimator"
         type="ground_node_localization::PoseEstimatorNodelet"
         base_class_type="nodelet::Nodelet">
    <description>3 x 3 grid, orientation, PnP, the four candidates and the wearer's pose in the map; tf.</description>
  </class>
  <class name="ground_node_localization/ImageAddressProbe"
         type="ground_node_localization::ImageAddressProbe"
         base_class_type="nodelet::Nodelet">
    <description>Diagnostic: load it into the pipeline's manager to check that NodeDetector and CodeReader see the camera driver's own image buffer (zero copy); publishes a latched verdict on zero_copy_result.</description>
  </class>
  <class name="ground_node_localization/TfDemultiplexer"
         type="ground_node_localization::TfDemultiplexerNodelet"
         base_class_type="nodelet::Nodelet">
    <description>Fleet: subscribes the shared /tf and /tf_static once and republishes each worker's transforms (by child frame prefix) on that worker's own &lt;worker&gt;/tf and &lt;worker&gt;/tf_static, so that no pipeline receives the other workers' tf traffic.</description>
  </class>
  <class name="ground_node_localization/KeepOutAggregator"
         type="ground_node_localization::KeepOutAggregatorNodelet"
         base_class_type="nodelet::Nodelet">
    <description>Planner side: every expected worker's keep-out zone in one KeepOutArray (VALID, EMPTY with the reason, or UNKNOWN when silent or never heard), and rviz markers coloured by state.</description>
  </class>
</library>
