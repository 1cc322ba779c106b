// "FILE:LINE: reason" for the YAML files the core validates (node map, site parameters).
#pragma once

#include <yaml-cpp/yaml.h>

#include <sstream>
#include <string>

namespace ground_node_localization {

inline std::string formatError(const std::string& file, int line, const std::string& reason) {
  std::ostringstream out;
  out << file << ":" << line << ": " << reason;
  return out.str();
}

/// 1-based line of a parsed node.
inline int lineOf(const YAML::Node& node) { return node.Mark().line + 1; }

}  // namespace ground_node_localization
