// The fleet nodelets' ~workers parameter: the expected workers' namespaces (= frame prefixes), as a
// YAML list ([worker_01, worker_02]) or one string separated by spaces or commas (what a launch
// file's <param value="$(arg workers)"/> gives).
#pragma once

#include <ros/ros.h>

#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace ground_node_localization {

/// Reads ~workers; logs FATAL naming the parameter and throws when it is missing, empty or not strings.
inline std::vector<std::string> workerListParam(const ros::NodeHandle& private_nh, const std::string& nodelet_name) {
  std::vector<std::string> workers;
  XmlRpc::XmlRpcValue value;
  bool ok = private_nh.getParam("workers", value);
  if (ok && value.getType() == XmlRpc::XmlRpcValue::TypeArray) {
    for (int i = 0; i < value.size() && ok; ++i) {
      ok = value[i].getType() == XmlRpc::XmlRpcValue::TypeString;
      if (ok) workers.push_back(static_cast<std::string>(value[i]));
    }
  } else if (ok && value.getType() == XmlRpc::XmlRpcValue::TypeString) {
    std::string text = static_cast<std::string>(value);
    for (char& c : text)
      if (c == ',') c = ' ';
    std::istringstream words(text);
    for (std::string w; words >> w;) workers.push_back(w);
  } else {
    ok = false;
  }
  if (!ok || workers.empty()) {
    ROS_FATAL("[%s] Parameter ~workers must list the expected workers' namespaces ([worker_01, worker_02] or "
              "\"worker_01 worker_02\"); it is %s",
              nodelet_name.c_str(), ok ? "empty" : "missing or not a list of strings");
    throw std::runtime_error("invalid ~workers");
  }
  return workers;
}

}  // namespace ground_node_localization
