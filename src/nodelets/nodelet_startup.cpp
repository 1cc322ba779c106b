#include "nodelet_startup.h"

namespace ground_node_localization {

NodeMap loadNodeMapParam(const ros::NodeHandle& private_nh, const std::string& nodelet_name) {
  std::string path;
  if (!private_nh.getParam("node_map", path) || path.empty()) {
    ROS_FATAL("[%s] Parameter ~node_map is not set: give the node map YAML (node_map:=FILE)", nodelet_name.c_str());
    throw std::runtime_error("~node_map is not set");
  }
  try {
    return NodeMap::loadFile(path);
  } catch (const NodeMapError& e) {
    ROS_FATAL("[%s] Node map does not validate: %s", nodelet_name.c_str(), e.what());
    throw;
  }
}

void checkParamsFileParam(const ros::NodeHandle& private_nh, const std::string& nodelet_name) {
  std::string path;
  if (!private_nh.getParam("params_file", path) || path.empty()) return;
  const std::string section = nodelet_name.substr(nodelet_name.find_last_of('/') + 1);
  const std::vector<std::string> errors = checkParamFile(path, pipelineParamSchema(), {section});
  if (errors.empty()) return;
  std::string all;
  for (const std::string& e : errors) all += "\n  " + e;
  ROS_FATAL("[%s] Parameter file does not validate (nothing was started):%s", nodelet_name.c_str(), all.c_str());
  throw std::runtime_error("parameter file does not validate: " + errors.front());
}

}  // namespace ground_node_localization
