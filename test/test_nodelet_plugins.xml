<library path="lib/libground_node_localization_test_nodelets">
  <class name="ground_node_localization/ImageAddressProbe"
         type="ground_node_localization::ImageAddressProbe"
         base_class_type="nodelet::Nodelet">
    <description>Test only: checks that every pipeline stage sees the camera's own image buffer.</description>
  </class>
</library>
