// The node map (shared/spec/ground-node.md, "Node map file"): loading, validation, queries.
#pragma once

#include <cstddef>
#include <optional>
#include <stdexcept>
#include <string>
#include <unordered_map>
#include <vector>

#include "ground_node_localization/node_model.h"
#include "ground_node_localization/spatial_index.h"

namespace ground_node_localization {

/// One surveyed ground node: origin on the floor and heading of its +x axis.
struct GroundNode {
  long long id = 0;
  double x = 0.0;    ///< metres, in the map frame
  double y = 0.0;    ///< metres, in the map frame
  double yaw = 0.0;  ///< radians about +z, of the node's +x axis
};

/// A node map that does not validate. what() reads "FILE:LINE: REASON" (LINE is 1-based; 0
/// when the problem has no line, such as an unreadable file).
class NodeMapError : public std::runtime_error {
 public:
  NodeMapError(const std::string& file, int line, const std::string& reason);
  const std::string& file() const { return file_; }
  int line() const { return line_; }
  const std::string& reason() const { return reason_; }

 private:
  std::string file_;
  int line_;
  std::string reason_;
};

/// Validated, immutable node map with a spatial index. Never half-loaded: the loaders either
/// return a complete map or throw NodeMapError.
class NodeMap {
 public:
  NodeMap() = default;
  /// Builds a map from parts (the simulator's and the tests' way); validates like the loader
  /// and throws NodeMapError with `source` as the file name.
  NodeMap(std::string frame_id, double floor_height, NodeModel model, std::vector<GroundNode> nodes,
          const std::string& source = "<memory>");

  static NodeMap loadFile(const std::string& path);
  /// Parses YAML text; `source` names it in errors.
  static NodeMap loadString(const std::string& yaml_text, const std::string& source);

  /// YAML text in the format loadString reads (positions with 0.1 mm, yaw with 1e-6 rad).
  std::string toYaml() const;
  /// Writes toYaml() to `path`; throws std::runtime_error when the file cannot be written.
  void saveFile(const std::string& path) const;

  const std::string& frameId() const { return frame_id_; }
  double floorHeight() const { return floor_height_; }
  const NodeModel& model() const { return model_; }
  const std::vector<GroundNode>& nodes() const { return nodes_; }
  std::size_t size() const { return nodes_.size(); }

  /// The node with this id, or nullptr.
  const GroundNode* find(long long id) const;
  /// The node nearest to (x, y) in the map frame, or nullptr when the map is empty.
  const GroundNode* nearest(double x, double y, double* distance = nullptr) const;
  /// Up to k nearest nodes, closest first, with distances.
  std::vector<std::pair<const GroundNode*, double>> kNearest(double x, double y, std::size_t k) const;
  /// Nodes within `radius` metres of (x, y), closest first.
  std::vector<const GroundNode*> withinRadius(double x, double y, double radius) const;

 private:
  void index(const std::string& source);  // id table (rejects duplicates) and spatial index
  void indexPositions();
  static NodeMap loadYaml(const std::string& yaml_text, const std::string& file);  // loadString's body
  static std::optional<NodeMap> tryFastLoad(const std::string& text, const std::string& file);

  std::string frame_id_ = "map";
  double floor_height_ = 0.0;
  NodeModel model_;
  std::vector<GroundNode> nodes_;
  std::unordered_map<long long, std::size_t> by_id_;
  SpatialIndex spatial_;
};

}  // namespace ground_node_localization
