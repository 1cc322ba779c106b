// Node map loader, validation and spatial queries (ROS-free, plain gtest).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <random>

#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/node_map.h"

using ground_node_localization::GroundNode;
using ground_node_localization::NodeMap;
using ground_node_localization::NodeMapError;
using ground_node_localization::NodeModel;
using ground_node_localization::SpatialIndex;

namespace {

const char* kValid =
    "frame_id: map\n"
    "floor_height: 0.25\n"
    "node_model:\n"
    "  sticker_size: 0.12\n"
    "  id_digits: 5\n"
    "nodes:\n"
    "  - {id: 101, x: 1.500, y: 3.000, yaw: 0.0}\n"
    "  - {id: 102, x: 3.000, y: 3.000, yaw: 1.5708}\n"
    "  - id: 7\n"
    "    x: -2\n"
    "    y: 0.5\n"
    "    yaw: -3.1\n";

// Expects loadString to throw with this line and a reason containing `reason_part`.
void expectRejected(const std::string& text, int line, const std::string& reason_part) {
  try {
    NodeMap::loadString(text, "test.yaml");
    FAIL() << "accepted:\n" << text;
  } catch (const NodeMapError& e) {
    EXPECT_EQ(e.file(), "test.yaml");
    EXPECT_EQ(e.line(), line) << e.what();
    EXPECT_NE(e.reason().find(reason_part), std::string::npos) << e.what();
    EXPECT_EQ(std::string(e.what()).rfind("test.yaml:" + std::to_string(line) + ": ", 0), 0u) << e.what();
  }
}

std::string withNodes(const std::string& node_lines) { return "frame_id: map\nnodes:\n" + node_lines; }

}  // namespace

TEST(NodeMapLoad, ValidFileGivesEveryField) {
  const NodeMap map = NodeMap::loadString(kValid, "test.yaml");
  EXPECT_EQ(map.frameId(), "map");
  EXPECT_DOUBLE_EQ(map.floorHeight(), 0.25);
  EXPECT_DOUBLE_EQ(map.model().sticker_size, 0.12);
  EXPECT_DOUBLE_EQ(map.model().cell_pitch, 0.030);  // default kept
  ASSERT_EQ(map.size(), 3u);
  const GroundNode* n = map.find(102);
  ASSERT_NE(n, nullptr);
  EXPECT_DOUBLE_EQ(n->x, 3.0);
  EXPECT_DOUBLE_EQ(n->yaw, 1.5708);
  EXPECT_EQ(map.find(7)->y, 0.5);
  EXPECT_EQ(map.find(103), nullptr);
}

TEST(NodeMapLoad, RoundTripThroughYaml) {
  const NodeMap map = NodeMap::loadString(kValid, "test.yaml");
  const NodeMap again = NodeMap::loadString(map.toYaml(), "again.yaml");
  ASSERT_EQ(again.size(), map.size());
  for (const GroundNode& n : map.nodes()) {
    const GroundNode* m = again.find(n.id);
    ASSERT_NE(m, nullptr);
    EXPECT_NEAR(m->x, n.x, 1e-4);
    EXPECT_NEAR(m->y, n.y, 1e-4);
    EXPECT_NEAR(m->yaw, n.yaw, 1e-6);
  }
  EXPECT_DOUBLE_EQ(again.model().sticker_size, 0.12);
  EXPECT_DOUBLE_EQ(again.floorHeight(), 0.25);
}

TEST(NodeMapReject, DuplicateIdNamesBothLines) {
  expectRejected(withNodes("  - {id: 5, x: 0, y: 0, yaw: 0}\n  - {id: 6, x: 1, y: 0, yaw: 0}\n"
                           "  - {id: 5, x: 2, y: 0, yaw: 0}\n"),
                 5, "duplicate node id 5 (first at line 3)");
}

TEST(NodeMapReject, IdOutOfRange) {
  expectRejected(withNodes("  - {id: 100000, x: 0, y: 0, yaw: 0}\n"), 3, "out of range 0..99999");
  expectRejected(withNodes("  - {id: -1, x: 0, y: 0, yaw: 0}\n"), 3, "out of range");
  // A smaller id_digits narrows the range.
  expectRejected("frame_id: map\nnode_model: {id_digits: 2}\nnodes:\n  - {id: 100, x: 0, y: 0, yaw: 0}\n", 4,
                 "out of range 0..99");
  expectRejected(withNodes("  - {id: 1.5, x: 0, y: 0, yaw: 0}\n"), 3, "id must be an integer");
}

TEST(NodeMapReject, MissingNumber) {
  expectRejected(withNodes("  - {id: 1, x: 0, y: 0, yaw: 0}\n  - {id: 2, x: 0, yaw: 0}\n"), 4, "missing 'y'");
  expectRejected(withNodes("  - {id: 1, x: , y: 0, yaw: 0}\n"), 3, "x must be a number");
  expectRejected(withNodes("  - {x: 1, y: 0, yaw: 0}\n"), 3, "missing 'id'");
}

TEST(NodeMapReject, NonFiniteNumber) {
  expectRejected(withNodes("  - {id: 1, x: .nan, y: 0, yaw: 0}\n"), 3, "x must be finite");
  expectRejected(withNodes("  - {id: 1, x: 0, y: -.inf, yaw: 0}\n"), 3, "y must be finite");
  expectRejected(withNodes("  - {id: 1, x: 0, y: 0, yaw: 1e999}\n"), 3, "yaw must be");
  expectRejected("frame_id: map\nfloor_height: .inf\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", 2,
                 "floor_height must be finite");
  expectRejected(withNodes("  - {id: 1, x: abc, y: 0, yaw: 0}\n"), 3, "x must be a number, not 'abc'");
}

TEST(NodeMapReject, UnknownKey) {
  expectRejected(withNodes("  - {id: 1, x: 0, y: 0, yaw: 0, z: 0}\n"), 3, "unknown key 'z' in a node");
  expectRejected("frame_id: map\nfloorheight: 0\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", 2,
                 "unknown key 'floorheight'");
  expectRejected("frame_id: map\nnode_model:\n  cell_pitch: 0.03\n  sticker: 0.1\nnodes: []\n", 4,
                 "unknown key 'sticker' in node_model");
  expectRejected(withNodes("  - {id: 1, x: 0, x: 1, y: 0, yaw: 0}\n"), 3, "key 'x' given twice");
}

TEST(NodeMapReject, MalformedFile) {
  expectRejected("frame_id: map\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0\n  - {id: 2}\n", 4, "malformed YAML");
  expectRejected("frame_id: map\nnodes:\n  - [1, 2, 3]\n", 3, "a node must be a mapping");
  expectRejected("frame_id: map\nnodes: 5\n", 2, "nodes must be a list");
  expectRejected("- 1\n- 2\n", 1, "must be a YAML mapping");
  expectRejected("", 1, "must be a YAML mapping");
  expectRejected("nodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", 1, "missing key 'frame_id'");
  expectRejected("frame_id: map\n", 1, "missing key 'nodes'");
  expectRejected("frame_id: map\nnodes: []\n", 2, "nodes is empty");
  expectRejected("frame_id: map\nnode_model: {cell_size: 0.04}\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", 2,
                 "cell_size must be smaller than cell_pitch");
}

TEST(NodeMapReject, UnreadableFile) {
  try {
    NodeMap::loadFile("/nonexistent/nodes.yaml");
    FAIL();
  } catch (const NodeMapError& e) {
    EXPECT_EQ(e.file(), "/nonexistent/nodes.yaml");
    EXPECT_NE(e.reason().find("cannot open"), std::string::npos);
  }
}

TEST(NodeMapReject, FileLoaderNamesThePath) {
  const std::string path = testing::TempDir() + "bad_nodes.yaml";
  {
    std::ofstream out(path);
    out << withNodes("  - {id: 1, x: 0, y: 0, yaw: 0}\n  - {id: 1, x: 0, y: 0, yaw: 0}\n");
  }
  try {
    NodeMap::loadFile(path);
    FAIL();
  } catch (const NodeMapError& e) {
    EXPECT_EQ(std::string(e.what()).rfind(path + ":4: duplicate node id 1", 0), 0u) << e.what();
  }
}

TEST(NodeMapReject, ConstructorValidatesLikeTheLoader) {
  EXPECT_THROW(NodeMap("map", 0, NodeModel(), {{1, 0, 0, 0}, {1, 1, 1, 0}}), NodeMapError);
  EXPECT_THROW(NodeMap("map", 0, NodeModel(), {{100000, 0, 0, 0}}), NodeMapError);
  EXPECT_THROW(NodeMap("map", 0, NodeModel(), {{1, NAN, 0, 0}}), NodeMapError);
  EXPECT_NO_THROW(NodeMap("map", 0, NodeModel(), {{1, 0, 0, 0}, {2, 1, 1, 0}}));
}

TEST(NodeModelTest, CellCentresAndPayloadFollowTheSpec) {
  const NodeModel model;
  EXPECT_DOUBLE_EQ(model.cellCentre(0)[0], -0.030);
  EXPECT_DOUBLE_EQ(model.cellCentre(0)[1], 0.030);
  EXPECT_DOUBLE_EQ(model.cellCentre(4)[0], 0.0);
  EXPECT_DOUBLE_EQ(model.cellCentre(8)[0], 0.030);
  EXPECT_DOUBLE_EQ(model.cellCentre(8)[1], -0.030);
  EXPECT_DOUBLE_EQ(model.cellCentre(5)[0], 0.030);
  EXPECT_DOUBLE_EQ(model.cellCentre(5)[1], 0.0);
  EXPECT_EQ(model.payload(42, 3), "000423");
  EXPECT_EQ(model.maxId(), 99999);
}

// --- Spatial queries against brute force on random maps ------------------------------------------

class SpatialQueries : public testing::TestWithParam<int> {};

TEST_P(SpatialQueries, MatchBruteForce) {
  std::mt19937 rng(GetParam());
  std::uniform_real_distribution<double> coord(-50.0, 150.0);
  const int n = 200 + GetParam() * 700;
  std::vector<GroundNode> nodes;
  for (int i = 0; i < n; ++i) nodes.push_back({i * 3 + 11, coord(rng), coord(rng) * 0.3, 0.0});
  // Some exact duplicates of position: the index must still return one of them.
  nodes[5].x = nodes[4].x, nodes[5].y = nodes[4].y;
  const NodeMap map("map", 0.0, NodeModel(), nodes);

  std::uniform_real_distribution<double> query(-70.0, 170.0);
  for (int q = 0; q < 500; ++q) {
    const double x = query(rng), y = query(rng) * 0.3;
    double best = 1e300;
    for (const GroundNode& g : nodes) best = std::min(best, std::hypot(g.x - x, g.y - y));
    double d = -1;
    const GroundNode* found = map.nearest(x, y, &d);
    ASSERT_NE(found, nullptr);
    EXPECT_DOUBLE_EQ(d, best);
    EXPECT_DOUBLE_EQ(std::hypot(found->x - x, found->y - y), best);

    const double radius = std::uniform_real_distribution<double>(0.0, 12.0)(rng);
    std::vector<long long> expected;
    for (const GroundNode& g : nodes)
      if (std::hypot(g.x - x, g.y - y) <= radius) expected.push_back(g.id);
    std::vector<long long> got;
    double last = -1;
    for (const GroundNode* g : map.withinRadius(x, y, radius)) {
      const double dist = std::hypot(g->x - x, g->y - y);
      EXPECT_GE(dist, last);  // closest first
      last = dist;
      got.push_back(g->id);
    }
    std::sort(expected.begin(), expected.end());
    std::sort(got.begin(), got.end());
    EXPECT_EQ(got, expected);

    const auto k3 = map.kNearest(x, y, 3);
    std::vector<double> all;
    for (const GroundNode& g : nodes) all.push_back(std::hypot(g.x - x, g.y - y));
    std::sort(all.begin(), all.end());
    ASSERT_EQ(k3.size(), 3u);
    for (int i = 0; i < 3; ++i) EXPECT_DOUBLE_EQ(k3[i].second, all[i]);
  }
}

INSTANTIATE_TEST_SUITE_P(RandomMaps, SpatialQueries, testing::Values(1, 2, 3, 4));

TEST(SpatialIndexTest, EmptyAndSingle) {
  SpatialIndex empty;
  SpatialIndex::Neighbour n;
  EXPECT_FALSE(empty.nearest(0, 0, &n));
  EXPECT_TRUE(empty.withinRadius(0, 0, 10).empty());
  SpatialIndex one({{2.0, 3.0}});
  ASSERT_TRUE(one.nearest(0, 0, &n));
  EXPECT_EQ(n.index, 0u);
  EXPECT_DOUBLE_EQ(n.distance, std::hypot(2.0, 3.0));
  EXPECT_EQ(one.kNearest(0, 0, 5).size(), 1u);
}

// The line scanner for flow-style node lists and the full YAML parser must agree exactly.
TEST(NodeMapLoad, FlowLinesAndBlockStyleGiveTheSameMap) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> coord(-100.0, 100.0);
  std::string flow = "frame_id: warehouse\nfloor_height: -0.5\nnodes:\n";
  std::string block = "frame_id: warehouse\nfloor_height: -0.5\nnodes:\n";
  for (int i = 0; i < 300; ++i) {
    char line[200];
    const double x = coord(rng), y = coord(rng), yaw = coord(rng) / 30;
    std::snprintf(line, sizeof(line), "  - {yaw: %.9g,x: %.9g , id: %d, y: %.9g}   # node %d\n", yaw, x, i * 7 + 3, y, i);
    flow += line;
    std::snprintf(line, sizeof(line), "  - id: %d\n    x: %.9g\n    y: %.9g\n    yaw: %.9g\n", i * 7 + 3, x, y, yaw);
    block += line;
  }
  const NodeMap a = NodeMap::loadString(flow, "flow.yaml");
  const NodeMap b = NodeMap::loadString(block, "block.yaml");
  ASSERT_EQ(a.size(), 300u);
  ASSERT_EQ(b.size(), 300u);
  EXPECT_EQ(a.frameId(), "warehouse");
  EXPECT_DOUBLE_EQ(a.floorHeight(), -0.5);
  for (std::size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a.nodes()[i].id, b.nodes()[i].id);
    EXPECT_DOUBLE_EQ(a.nodes()[i].x, b.nodes()[i].x);
    EXPECT_DOUBLE_EQ(a.nodes()[i].y, b.nodes()[i].y);
    EXPECT_DOUBLE_EQ(a.nodes()[i].yaw, b.nodes()[i].yaw);
  }
}

// Lines the scanner does not take (quoted numbers, a later top-level key) still load through YAML,
// and errors on flow lines keep exact lines.
TEST(NodeMapLoad, UnusualFlowLinesFallBackToFullYaml) {
  const NodeMap quoted = NodeMap::loadString(withNodes("  - {id: 1, x: \"2.5\", y: 0, yaw: 0}\n"), "q.yaml");
  EXPECT_DOUBLE_EQ(quoted.find(1)->x, 2.5);
  const NodeMap later_key =
      NodeMap::loadString("nodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\nframe_id: odd_order\n", "later.yaml");
  EXPECT_EQ(later_key.frameId(), "odd_order");
  expectRejected(withNodes("  - {id: 1, x: 0, y: 0, yaw: 0}\n  - {id: 2, x: 0, y: 0, yaw: 0, extra: 1}\n"), 4,
                 "unknown key 'extra'");
  expectRejected(withNodes("  - {id: 1, x: 0, y: 0, yaw: 0}\n  - {id: 2, x: 0, y: 0}\n"), 4, "missing 'yaw'");
  expectRejected("frame_id: map\nnode_model: {sticker_size: -1}\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", 2,
                 "sticker_size must be > 0");
}

// --- Issue 11: a node model that cannot work, and numbers that do not fit, are refused at load time ---

// A payload that does not fit the declared symbol used to load and throw at the first frame (the
// reference node's encoder); now the loader names the line of node_model and the limit.
TEST(NodeMapReject, PayloadThatDoesNotFitTheSymbol) {
  expectRejected("frame_id: map\nnode_model:\n  id_digits: 6\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", 3,
                 "does not fit a 10 x 10 ECC 200 symbol (at most 6 digits)");
  expectRejected(
      "frame_id: map\nnode_model: {code_modules: 10, id_digits: 9}\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", 2,
      "10 digits");
  // The same digits fit a 12 x 12 symbol (10 digits).
  const NodeMap map = NodeMap::loadString(
      "frame_id: map\nnode_model: {code_modules: 12, id_digits: 9}\nnodes:\n  - {id: 123456789, x: 0, y: 0, yaw: 0}\n",
      "test.yaml");
  EXPECT_EQ(map.find(123456789)->id, 123456789);
  NodeModel model;
  model.id_digits = 6;
  EXPECT_THROW(NodeMap("map", 0, model, {{1, 0, 0, 0}}), NodeMapError);
}

// The capacity table (ISO/IEC 16022) against the encoder the detector renders its reference with:
// the model validates exactly when every payload of it can be encoded.
TEST(NodeModelTest, PayloadCapacityMatchesTheEncoder) {
  for (int modules = 10; modules <= 26; modules += 2) {
    for (int digits = 1; digits <= 9; ++digits) {
      NodeModel model;
      model.code_modules = modules;
      model.id_digits = digits;
      const bool valid = model.validationError().empty();
      bool encodes = true;
      try {
        ground_node_localization::NodeDetector::renderReferenceNode(model, model.maxId(), 1.0);
      } catch (const std::exception&) {
        encodes = false;
      }
      EXPECT_EQ(valid, encodes) << modules << " modules, " << digits << " digits: " << model.validationError();
    }
  }
  EXPECT_EQ(NodeModel::digitCapacity(10), 6);
  EXPECT_EQ(NodeModel::digitCapacity(12), 10);
  EXPECT_EQ(NodeModel::digitCapacity(26), 88);
  EXPECT_EQ(NodeModel::digitCapacity(11), 0);
  EXPECT_EQ(NodeModel::digitCapacity(28), 0);
}

// Integers are range-checked on their full value before narrowing: 4294967306 is 10 as an int32,
// and must not load as a 10 x 10 symbol.
TEST(NodeMapReject, IntegersAreCheckedBeforeNarrowing) {
  const auto with_model = [](const std::string& model) {
    return "frame_id: map\nnode_model: {" + model + "}\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n";
  };
  expectRejected(with_model("code_modules: 4294967306"), 2, "node_model.code_modules 4294967306 out of range 10..26");
  expectRejected(with_model("id_digits: 4294967301"), 2, "node_model.id_digits 4294967301 out of range 1..9");
  expectRejected(with_model("id_digits: 99999999999999999999999"), 2, "out of range 1..9");
  expectRejected(with_model("id_digits: -1"), 2, "out of range 1..9");
  expectRejected(with_model("code_modules: 1e1"), 2, "code_modules must be an integer");
  expectRejected(withNodes("  - {id: 18446744073709551617, x: 0, y: 0, yaw: 0}\n"), 3, "out of range 0..99999");
  expectRejected(withNodes("  - {id: 4294967297, x: 0, y: 0, yaw: 0}\n"), 3, "out of range 0..99999");
  expectRejected(withNodes("  - id: -9999999999999999999999\n    x: 0\n    y: 0\n    yaw: 0\n"), 3,
                 "out of range 0..99999");
}

TEST(NodeMapReject, ImplausibleStickerLengths) {
  expectRejected("frame_id: map\nnode_model: {sticker_size: 1e9}\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", 2,
                 "at most 1 m");
  expectRejected(
      "frame_id: map\nnode_model: {sticker_size: 0.9, cell_pitch: 0.2, cell_size: 0.001}\nnodes:\n"
      "  - {id: 1, x: 0, y: 0, yaw: 0}\n",
      2, "sticker_size / cell_size");
}

// Whatever yaml-cpp throws becomes a NodeMapError with a line (the nodelets catch only that).
TEST(NodeMapReject, EveryYamlErrorIsANodeMapError) {
  for (const std::string& text :
       {std::string("frame_id: map\nnodes: [") + std::string(200, '['), std::string("\t- x"), std::string("{a: *b}"),
        std::string("frame_id: !<!> map\nnodes: [{id: 1, x: 0, y: 0, yaw: 0}]\n"),
        std::string("frame_id: map\nnodes:\n  - {id: 1, x: [1], y: 0, yaw: 0}\n"), std::string("\xff\xfe\x00", 3)}) {
    try {
      NodeMap::loadString(text, "odd.yaml");
    } catch (const NodeMapError& e) {
      EXPECT_EQ(e.file(), "odd.yaml");
    } catch (const std::exception& e) {
      ADD_FAILURE() << "not a NodeMapError: " << e.what() << " for: " << text;
    }
  }
}

// fuzz_node_map's round-trip check: a frame id that needs quoting, and coordinates no site has,
// came out of toYaml() as lines that did not load again (or loaded as another frame).
TEST(NodeMapLoad, EveryLoadedMapWritesAFileThatLoadsAgain) {
  for (const char* frame : {"'x: y'", "'x #y'", "\"a\\\"b\"", "'#1'", "'[odd'", "' spaced '"}) {
    const std::string text = std::string("frame_id: ") + frame + "\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n";
    const NodeMap map = NodeMap::loadString(text, "t.yaml");
    const NodeMap again = NodeMap::loadString(map.toYaml(), "again.yaml");
    EXPECT_EQ(again.frameId(), map.frameId()) << frame;
  }
  EXPECT_EQ(NodeMap::loadString(kValid, "test.yaml").toYaml().rfind("frame_id: map\n", 0), 0u);  // plain stays plain
}

// fuzz_node_map: a frame id with bytes outside printable ASCII came back as another string (the
// YAML writer re-encodes them). A tf frame id is a ROS name: such bytes are refused.
TEST(NodeMapReject, FrameIdMustBePrintableAscii) {
  expectRejected("frame_id: map\xff\x03\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", 1,
                 "frame_id must be printable ASCII (a tf frame name such as 'map'), it holds byte 255");
  expectRejected("frame_id: \"a\\nb\"\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", 1, "holds byte 10");
  EXPECT_THROW(NodeMap("ma\tp", 0, NodeModel(), {{1, 0, 0, 0}}), NodeMapError);
}

TEST(NodeMapReject, CoordinatesBeyondASite) {
  expectRejected(withNodes("  - {id: 1, x: 1e300, y: 0, yaw: 0}\n"), 3, "x 1e300 is out of range [-1e+06, 1e+06] m");
  expectRejected(withNodes("  - id: 1\n    x: 0\n    y: -2e6\n    yaw: 0\n"), 5, "y -2e6 is out of range");
  expectRejected(withNodes("  - {id: 1, x: 0, y: 0, yaw: 1e9}\n"), 3, "yaw 1e9 is out of range [-1000, 1000] rad");
  expectRejected("frame_id: map\nfloor_height: 1e7\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", 2,
                 "floor_height 1e7 is out of range");
  EXPECT_THROW(NodeMap("map", 0, NodeModel(), {{1, 2e6, 0, 0}}), NodeMapError);
  EXPECT_NO_THROW(NodeMap::loadString(withNodes("  - {id: 1, x: -999999.5, y: 1e6, yaw: -1000}\n"), "test.yaml"));
}
