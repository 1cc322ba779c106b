// fuzz_node_map: the node map loader (NodeMap::loadString, both the line scanner and the yaml-cpp
// path) on arbitrary text. It may refuse with NodeMapError and nothing else; what it accepts must
// be a valid map that survives toYaml() and a reload.
#include <cmath>

#include "fuzz_support.h"
#include "ground_node_localization/node_map.h"

namespace gnl_fuzz {

using ground_node_localization::GroundNode;
using ground_node_localization::NodeMap;
using ground_node_localization::NodeMapError;

int fuzzNodeMap(const uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  NodeMap map;
  try {
    map = NodeMap::loadString(text, "fuzz.yaml");
  } catch (const NodeMapError& e) {
    GNL_FUZZ_CHECK(e.file() == "fuzz.yaml", e.what());
    GNL_FUZZ_CHECK(e.line() >= 0, e.what());
    GNL_FUZZ_CHECK(!e.reason().empty(), e.what());
    return 0;
  }
  // Accepted: every documented property holds.
  GNL_FUZZ_CHECK(!map.frameId().empty(), "");
  GNL_FUZZ_CHECK(std::isfinite(map.floorHeight()), "");
  GNL_FUZZ_CHECK(map.model().validationError().empty(), map.model().validationError());
  GNL_FUZZ_CHECK(map.size() > 0, "a loaded map has a node");
  for (const GroundNode& n : map.nodes()) {
    GNL_FUZZ_CHECK(n.id >= 0 && n.id <= map.model().maxId(), std::to_string(n.id));
    GNL_FUZZ_CHECK(std::isfinite(n.x) && std::isfinite(n.y) && std::isfinite(n.yaw), std::to_string(n.id));
    const GroundNode* found = map.find(n.id);
    GNL_FUZZ_CHECK(found && found->id == n.id, std::to_string(n.id));
  }
  const GroundNode& first = map.nodes().front();
  const GroundNode* nearest = map.nearest(first.x, first.y);
  GNL_FUZZ_CHECK(nearest != nullptr, "");
  map.kNearest(first.x, first.y, 4);
  map.withinRadius(first.x, first.y, 2.0);
  // What the map writes (saveFile, the simulator's maps) it must read back.
  const std::string yaml = map.toYaml();
  NodeMap again;
  try {
    again = NodeMap::loadString(yaml, "again.yaml");
  } catch (const NodeMapError& e) {
    GNL_FUZZ_CHECK(false, std::string("toYaml() output does not reload: ") + e.what());
  }
  GNL_FUZZ_CHECK(again.size() == map.size(), "");
  GNL_FUZZ_CHECK(again.frameId() == map.frameId(), again.frameId() + " vs " + map.frameId());
  for (const GroundNode& n : map.nodes()) GNL_FUZZ_CHECK(again.find(n.id) != nullptr, std::to_string(n.id));
  return 0;
}

}  // namespace gnl_fuzz

GNL_FUZZ_ENTRY(fuzzNodeMap)
