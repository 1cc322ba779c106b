// Start-up steps every stage nodelet shares: the node map and the validated parameters. A node map
// or a parameter that does not validate stops the nodelet (and, through required="true", the
// launch) with the file, line and reason, or the parameter's name and value.
#pragma once

#include <ros/ros.h>

#include <stdexcept>
#include <string>

#include "ground_node_localization/node_map.h"
#include "stage_params.h"

namespace ground_node_localization {

/// Loads the node map named by ~node_map; logs FATAL with the loader's message and throws when it
/// is missing or does not validate.
NodeMap loadNodeMapParam(const ros::NodeHandle& private_nh, const std::string& nodelet_name);

/// The site parameter file named by ~params_file (localization.launch sets it to params:=FILE):
/// its top-level keys and this nodelet's section (the last component of nodelet_name) checked
/// against pipelineParamSchema(). Logs FATAL with each FILE:LINE: reason and throws when it does
/// not validate; does nothing when ~params_file is not set (a launch of the user's own).
void checkParamsFileParam(const ros::NodeHandle& private_nh, const std::string& nodelet_name);

/// The .cfg defaults overridden by the parameter server (the params YAML), validated by the core
/// before a reconfigure server could clamp them silently; logs FATAL and throws when out of range
/// or when the parameter file itself does not validate (checkParamsFileParam).
/// Logs FATAL and throws when `invalid` (a core struct's validate()) is not empty: the start-up check
/// of a core struct beyond the one startupConfig checks (the tracker's, the fusion's, the grid's).
inline void requireValid(const std::string& invalid, const std::string& nodelet_name, const char* cfg_file) {
  if (invalid.empty()) return;
  ROS_FATAL("[%s] Parameter out of range: %s (see %s)", nodelet_name.c_str(), invalid.c_str(), cfg_file);
  throw std::runtime_error("invalid parameter: " + invalid);
}

template <class Config>
Config startupConfig(const ros::NodeHandle& private_nh, const std::string& nodelet_name, const char* cfg_file) {
  checkParamsFileParam(private_nh, nodelet_name);
  Config config = Config::__getDefault__();
  config.__fromServer__(private_nh);
  requireValid(toParams(config).validate(), nodelet_name, cfg_file);
  return config;
}

/// A reconfigure request checked by the core: false, with an error naming the bad value, when it is
/// out of range (the previous parameters stay in force).
template <class Params>
bool acceptReconfigure(const Params& params, const std::string& nodelet_name) {
  const std::string invalid = params.validate();
  if (invalid.empty()) return true;
  ROS_ERROR("[%s] Reconfigure refused: %s; keeping the previous parameters", nodelet_name.c_str(), invalid.c_str());
  return false;
}

}  // namespace ground_node_localization
