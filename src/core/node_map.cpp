#include "ground_node_localization/node_map.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstring>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <set>
#include <sstream>

#include "yaml_location.h"

namespace ground_node_localization {

namespace {

// Bounds of the coordinates: a site, not a continent (1000 km), and a yaw in radians. Beyond
// them a number is a typo or a unit error, double precision no longer resolves millimetres, and
// toYaml()'s fixed-point lines would not hold it.
constexpr double kMaxCoordinateM = 1e6;
constexpr double kMaxYawRad = 1e3;

// A tf frame id is a ROS name: printable ASCII. Control characters and other bytes (invalid
// UTF-8 from a broken editor, a stray NUL) would reach tf, rviz and every message header.
std::string frameIdError(const std::string& frame_id) {
  if (frame_id.empty()) return "frame_id must not be empty";
  for (unsigned char ch : frame_id)
    if (ch < 0x20 || ch > 0x7e)
      return "frame_id must be printable ASCII (a tf frame name such as 'map'), it holds byte " + std::to_string(ch);
  return "";
}

bool withinBound(double value, double bound) { return std::abs(value) <= bound; }

std::string boundText(double bound, const char* unit) {
  std::ostringstream out;
  out << "[-" << bound << ", " << bound << "] " << unit;
  return out.str();
}

// Reads the scalar `node` (named `what` in messages) as a finite double.
double finiteNumber(const YAML::Node& node, const std::string& what, const std::string& file) {
  if (!node.IsScalar())
    throw NodeMapError(file, lineOf(node), what + " must be a number");
  double value = 0.0;
  try {
    value = node.as<double>();
  } catch (const YAML::Exception&) {
    throw NodeMapError(file, lineOf(node), what + " must be a number, not '" + node.Scalar() + "'");
  }
  if (!std::isfinite(value))
    throw NodeMapError(file, lineOf(node), what + " must be finite, not '" + node.Scalar() + "'");
  return value;
}

// The same within [-bound, bound] (`unit` names the unit in the message).
double boundedNumber(const YAML::Node& node, const std::string& what, const std::string& file, double bound,
                     const char* unit) {
  const double value = finiteNumber(node, what, file);
  if (!withinBound(value, bound))
    throw NodeMapError(file, lineOf(node), what + " " + node.Scalar() + " is out of range " + boundText(bound, unit));
  return value;
}

// Reads the scalar `node` as a decimal integer in [min_value, max_value]; checked before any
// narrowing, so that a huge number is refused by name rather than wrapped around.
long long integerNumber(const YAML::Node& node, const std::string& what, const std::string& file,
                        long long min_value, long long max_value, const std::string& hint = "") {
  if (!node.IsScalar()) throw NodeMapError(file, lineOf(node), what + " must be an integer");
  const std::string& text = node.Scalar();
  long long value = 0;
  const char* begin = text.data();
  const char* end = begin + text.size();
  if (begin < end && *begin == '+') ++begin;  // from_chars takes '-' but not '+'
  const auto parsed = std::from_chars(begin, end, value, 10);
  const bool out_of_range = parsed.ec == std::errc::result_out_of_range;
  if (!out_of_range && (parsed.ec != std::errc() || parsed.ptr != end || begin == end))
    throw NodeMapError(file, lineOf(node), what + " must be an integer, not '" + text + "'");
  if (out_of_range || value < min_value || value > max_value)
    throw NodeMapError(file, lineOf(node), what + " " + text + " out of range " + std::to_string(min_value) + ".." +
                                               std::to_string(max_value) + hint);
  return value;
}

// Same, for the int fields of the node model.
int smallInteger(const YAML::Node& node, const std::string& what, const std::string& file, int min_value,
                 int max_value) {
  return static_cast<int>(integerNumber(node, what, file, min_value, max_value));
}

// Checks that every key of the map `node` is in `allowed` and none repeats.
void checkKeys(const YAML::Node& node, const std::set<std::string>& allowed, const std::string& where,
               const std::string& file) {
  std::set<std::string> seen;
  for (const auto& item : node) {
    if (!item.first.IsScalar()) throw NodeMapError(file, lineOf(item.first), "a key in " + where + " is not a string");
    const std::string key = item.first.Scalar();
    if (!allowed.count(key)) {
      std::string list;
      for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
      throw NodeMapError(file, lineOf(item.first), "unknown key '" + key + "' in " + where + " (allowed: " + list + ")");
    }
    if (!seen.insert(key).second)
      throw NodeMapError(file, lineOf(item.first), "key '" + key + "' given twice in " + where);
  }
}

NodeModel parseModel(const YAML::Node& node, const std::string& file) {
  if (!node.IsMap()) throw NodeMapError(file, lineOf(node), "node_model must be a mapping");
  checkKeys(node, {"sticker_size", "cell_pitch", "cell_size", "code_modules", "id_digits"}, "node_model", file);
  NodeModel model;
  if (node["sticker_size"]) model.sticker_size = finiteNumber(node["sticker_size"], "node_model.sticker_size", file);
  if (node["cell_pitch"]) model.cell_pitch = finiteNumber(node["cell_pitch"], "node_model.cell_pitch", file);
  if (node["cell_size"]) model.cell_size = finiteNumber(node["cell_size"], "node_model.cell_size", file);
  // The same bounds as NodeModel::validationError(), checked here on the wide value.
  if (node["code_modules"])
    model.code_modules = smallInteger(node["code_modules"], "node_model.code_modules", file, 10, 26);
  if (node["id_digits"]) model.id_digits = smallInteger(node["id_digits"], "node_model.id_digits", file, 1, 9);
  const std::string why = model.validationError();
  if (!why.empty()) throw NodeMapError(file, lineOf(node), "node_model: " + why);
  return model;
}

}  // namespace

NodeMapError::NodeMapError(const std::string& file, int line, const std::string& reason)
    : std::runtime_error(formatError(file, line, reason)), file_(file), line_(line), reason_(reason) {}

NodeMap::NodeMap(std::string frame_id, double floor_height, NodeModel model, std::vector<GroundNode> nodes,
                 const std::string& source)
    : frame_id_(std::move(frame_id)), floor_height_(floor_height), model_(model), nodes_(std::move(nodes)) {
  const std::string frame_error = frameIdError(frame_id_);
  if (!frame_error.empty()) throw NodeMapError(source, 0, frame_error);
  if (!std::isfinite(floor_height_) || !withinBound(floor_height_, kMaxCoordinateM))
    throw NodeMapError(source, 0, "floor_height must be finite, in " + boundText(kMaxCoordinateM, "m"));
  const std::string why = model_.validationError();
  if (!why.empty()) throw NodeMapError(source, 0, "node_model: " + why);
  for (std::size_t i = 0; i < nodes_.size(); ++i) {
    const GroundNode& n = nodes_[i];
    if (n.id < 0 || n.id > model_.maxId())
      throw NodeMapError(source, 0, "node " + std::to_string(i) + ": id " + std::to_string(n.id) + " out of range 0.." +
                                        std::to_string(model_.maxId()));
    if (!std::isfinite(n.x) || !std::isfinite(n.y) || !std::isfinite(n.yaw))
      throw NodeMapError(source, 0, "node " + std::to_string(n.id) + ": non-finite position or yaw");
    if (!withinBound(n.x, kMaxCoordinateM) || !withinBound(n.y, kMaxCoordinateM) || !withinBound(n.yaw, kMaxYawRad))
      throw NodeMapError(source, 0, "node " + std::to_string(n.id) + ": x, y must be in " +
                                        boundText(kMaxCoordinateM, "m") + ", yaw in " + boundText(kMaxYawRad, "rad"));
  }
  index(source);
}

void NodeMap::index(const std::string& source) {
  by_id_.clear();
  by_id_.reserve(nodes_.size());
  for (std::size_t i = 0; i < nodes_.size(); ++i)
    if (!by_id_.emplace(nodes_[i].id, i).second)
      throw NodeMapError(source, 0, "duplicate node id " + std::to_string(nodes_[i].id));
  indexPositions();
}

void NodeMap::indexPositions() {
  std::vector<SpatialIndex::Point> points;
  points.reserve(nodes_.size());
  for (const GroundNode& n : nodes_) points.push_back({n.x, n.y});
  spatial_ = SpatialIndex(points);
}

NodeMap NodeMap::loadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw NodeMapError(path, 0, "cannot open the node map file");
  std::stringstream text;
  text << in.rdbuf();
  return loadString(text.str(), path);
}

namespace {

// Reads frame_id, floor_height and node_model of the top-level mapping `root` into `map`;
// "nodes" is checked by the caller.
void parseHeader(const YAML::Node& root, const std::string& file, std::string* frame_id, double* floor_height,
                 NodeModel* model) {
  checkKeys(root, {"frame_id", "floor_height", "node_model", "nodes"}, "the node map", file);
  const YAML::Node frame = root["frame_id"];
  if (!frame) throw NodeMapError(file, 1, "missing key 'frame_id' (the warehouse frame, e.g. 'map')");
  if (!frame.IsScalar() || frame.Scalar().empty())
    throw NodeMapError(file, lineOf(frame), "frame_id must be a non-empty string");
  const std::string frame_error = frameIdError(frame.Scalar());
  if (!frame_error.empty()) throw NodeMapError(file, lineOf(frame), frame_error);
  *frame_id = frame.Scalar();
  if (root["floor_height"])
    *floor_height = boundedNumber(root["floor_height"], "floor_height", file, kMaxCoordinateM, "m");
  if (root["node_model"]) *model = parseModel(root["node_model"], file);
}

bool isBlankOrComment(const char* begin, const char* end) {
  while (begin < end && (*begin == ' ' || *begin == '\t' || *begin == '\r')) ++begin;
  return begin == end || *begin == '#';
}

// Parses one flow-style node line "  - {id: 1, x: 0.5, y: 2, yaw: 0}  # comment" strictly.
// False on anything else; the caller then falls back to the full YAML parser, whose messages
// name the problem.
// A plain decimal number ([-]digits[.digits][e[+-]digits], no sign '+', no hex, inf or nan) in
// [begin, end). std::from_chars for double needs libstdc++ 11; before it (gcc 9, Noetic's platform)
// strtod reads the checked text. Under a locale whose decimal point is not '.' strtod stops early:
// false, and the caller takes the full YAML path.
bool parsePlainDouble(const char* begin, const char* end, double* out) {
#if defined(__cpp_lib_to_chars) && __cpp_lib_to_chars >= 201611L
  const auto r = std::from_chars(begin, end, *out);
  return r.ec == std::errc() && r.ptr == end;
#else
  const char* p = begin;
  if (p < end && *p == '-') ++p;
  const char* digits = p;
  while (p < end && *p >= '0' && *p <= '9') ++p;
  bool any = p > digits;
  if (p < end && *p == '.') {
    const char* fraction = ++p;
    while (p < end && *p >= '0' && *p <= '9') ++p;
    any = any || p > fraction;
  }
  if (!any) return false;
  if (p < end && (*p == 'e' || *p == 'E')) {
    ++p;
    if (p < end && (*p == '+' || *p == '-')) ++p;
    const char* exponent = p;
    while (p < end && *p >= '0' && *p <= '9') ++p;
    if (p == exponent) return false;
  }
  if (p != end || end - begin > 63) return false;
  char text[64];
  std::memcpy(text, begin, static_cast<std::size_t>(end - begin));
  text[end - begin] = '\0';
  char* parsed_end = nullptr;
  *out = std::strtod(text, &parsed_end);
  return parsed_end == text + (end - begin);
#endif
}

bool parseFlowNodeLine(const char* p, const char* end, GroundNode* node) {
  auto skipSpace = [&] {
    while (p < end && (*p == ' ' || *p == '\t')) ++p;
  };
  skipSpace();
  if (p >= end || *p++ != '-') return false;
  skipSpace();
  if (p >= end || *p++ != '{') return false;
  unsigned seen = 0;
  for (int field = 0; field < 4; ++field) {
    skipSpace();
    const char* key = p;
    while (p < end && *p >= 'a' && *p <= 'z') ++p;
    const std::size_t key_len = static_cast<std::size_t>(p - key);
    if (p >= end || *p++ != ':') return false;
    skipSpace();
    const char* value = p;
    while (p < end && *p != ',' && *p != '}' && *p != ' ' && *p != '\t') ++p;
    const char* value_end = p;
    if (value == value_end) return false;
    unsigned bit = 0;
    if (key_len == 2 && !std::strncmp(key, "id", 2)) {
      long long id = 0;
      const auto r = std::from_chars(value, value_end, id);
      if (r.ec != std::errc() || r.ptr != value_end) return false;
      node->id = id;
      bit = 1;
    } else {
      double number = 0.0;
      if (!parsePlainDouble(value, value_end, &number) || !std::isfinite(number)) return false;
      // Out of bounds: the full path names it.
      if (key_len == 1 && key[0] == 'x' && withinBound(number, kMaxCoordinateM)) node->x = number, bit = 2;
      else if (key_len == 1 && key[0] == 'y' && withinBound(number, kMaxCoordinateM)) node->y = number, bit = 4;
      else if (key_len == 3 && !std::strncmp(key, "yaw", 3) && withinBound(number, kMaxYawRad))
        node->yaw = number, bit = 8;
      else return false;
    }
    if (seen & bit) return false;
    seen |= bit;
    skipSpace();
    if (p < end && *p == ',') ++p;
  }
  skipSpace();
  if (p >= end || *p++ != '}' || seen != 15) return false;
  return isBlankOrComment(p, end);
}

}  // namespace

// Large maps are written one flow mapping per line (as toYaml does). yaml-cpp needs about 20 us
// per such node, too slow for 100,000 nodes, so that shape is read by a strict line scanner; the
// header still goes through yaml-cpp. Anything the scanner does not recognise, and every error,
// goes through the full YAML path so that messages stay exact.
std::optional<NodeMap> NodeMap::tryFastLoad(const std::string& text, const std::string& file) {
  const char* const begin = text.data();
  const char* const end = begin + text.size();
  const char* nodes_line = nullptr;
  for (const char* line = begin; line < end;) {
    const char* eol = static_cast<const char*>(std::memchr(line, '\n', static_cast<std::size_t>(end - line)));
    if (!eol) eol = end;
    if (eol - line >= 6 && !std::strncmp(line, "nodes:", 6) && isBlankOrComment(line + 6, eol)) {
      nodes_line = line;
      break;
    }
    line = eol + 1;
  }
  if (!nodes_line) return std::nullopt;

  NodeMap map;
  YAML::Node header;
  try {
    header = YAML::Load(std::string(begin, nodes_line));
  } catch (const YAML::Exception&) {
    return std::nullopt;
  }
  if (!header.IsMap()) return std::nullopt;
  parseHeader(header, file, &map.frame_id_, &map.floor_height_, &map.model_);

  const char* line = static_cast<const char*>(std::memchr(nodes_line, '\n', static_cast<std::size_t>(end - nodes_line)));
  if (!line) return std::nullopt;
  ++line;
  map.nodes_.reserve(static_cast<std::size_t>(std::count(line, end, '\n')) + 1);
  while (line < end) {
    const char* eol = static_cast<const char*>(std::memchr(line, '\n', static_cast<std::size_t>(end - line)));
    if (!eol) eol = end;
    if (!isBlankOrComment(line, eol)) {
      if (*line != ' ' && *line != '\t') return std::nullopt;  // another top-level key follows
      GroundNode node;
      if (!parseFlowNodeLine(line, eol, &node)) return std::nullopt;
      if (node.id < 0 || node.id > map.model_.maxId()) return std::nullopt;
      map.nodes_.push_back(node);
    }
    line = eol + 1;
  }
  if (map.nodes_.empty()) return std::nullopt;
  map.by_id_.reserve(map.nodes_.size());
  for (std::size_t i = 0; i < map.nodes_.size(); ++i)
    if (!map.by_id_.emplace(map.nodes_[i].id, i).second) return std::nullopt;  // duplicate: exact message below
  map.indexPositions();
  return map;
}

NodeMap NodeMap::loadString(const std::string& yaml_text, const std::string& file) {
  // Every yaml-cpp exception becomes a NodeMapError (the nodelets catch only that): the parser's
  // and any a conversion throws that the checks below do not foresee.
  try {
    return loadYaml(yaml_text, file);
  } catch (const YAML::Exception& e) {
    throw NodeMapError(file, e.mark.is_null() ? 0 : e.mark.line + 1, "malformed YAML: " + e.msg);
  }
}

NodeMap NodeMap::loadYaml(const std::string& yaml_text, const std::string& file) {
  if (std::optional<NodeMap> fast = tryFastLoad(yaml_text, file)) return std::move(*fast);

  YAML::Node root;
  try {
    root = YAML::Load(yaml_text);
  } catch (const YAML::ParserException& e) {
    throw NodeMapError(file, e.mark.line + 1, "malformed YAML: " + e.msg);
  }
  if (!root.IsMap())
    throw NodeMapError(file, root.IsNull() ? 1 : lineOf(root), "the node map must be a YAML mapping with frame_id and nodes");
  NodeMap map;
  parseHeader(root, file, &map.frame_id_, &map.floor_height_, &map.model_);

  const YAML::Node nodes = root["nodes"];
  if (!nodes) throw NodeMapError(file, 1, "missing key 'nodes' (the list of ground nodes)");
  if (!nodes.IsSequence()) throw NodeMapError(file, lineOf(nodes), "nodes must be a list of {id, x, y, yaw}");
  if (nodes.size() == 0) throw NodeMapError(file, lineOf(nodes), "nodes is empty: a node map needs at least one node");

  const std::set<std::string> node_keys = {"id", "x", "y", "yaw"};
  std::unordered_map<long long, int> line_of_id;
  line_of_id.reserve(nodes.size());
  map.nodes_.reserve(nodes.size());
  for (const auto& item : nodes) {
    const int line = lineOf(item);
    if (!item.IsMap()) throw NodeMapError(file, line, "a node must be a mapping {id, x, y, yaw}");
    checkKeys(item, node_keys, "a node", file);
    for (const char* key : {"id", "x", "y", "yaw"})
      if (!item[key]) throw NodeMapError(file, line, std::string("node is missing '") + key + "'");
    GroundNode n;
    n.id = integerNumber(item["id"], "id", file, 0, map.model_.maxId(),
                         " (id_digits = " + std::to_string(map.model_.id_digits) + ")");
    n.x = boundedNumber(item["x"], "x", file, kMaxCoordinateM, "m");
    n.y = boundedNumber(item["y"], "y", file, kMaxCoordinateM, "m");
    n.yaw = boundedNumber(item["yaw"], "yaw", file, kMaxYawRad, "rad");
    const auto inserted = line_of_id.emplace(n.id, line);
    if (!inserted.second)
      throw NodeMapError(file, line, "duplicate node id " + std::to_string(n.id) + " (first at line " +
                                         std::to_string(inserted.first->second) + ")");
    map.nodes_.push_back(n);
  }
  map.index(file);
  return map;
}

std::string NodeMap::toYaml() const {
  std::ostringstream out;
  char line[160];
  // The frame id as a YAML scalar (quoted and escaped when it needs it: "x: y", "#1", ...), so that
  // every map that loaded writes a file that loads again.
  YAML::Emitter frame;
  frame << frame_id_;
  out << "frame_id: " << (frame.good() ? std::string(frame.c_str(), frame.size()) : frame_id_) << "\n";
  std::snprintf(line, sizeof(line), "floor_height: %.4f\n", floor_height_);
  out << line;
  std::snprintf(line, sizeof(line),
                "node_model:\n  sticker_size: %.6g\n  cell_pitch: %.6g\n  cell_size: %.6g\n  code_modules: %d\n"
                "  id_digits: %d\n",
                model_.sticker_size, model_.cell_pitch, model_.cell_size, model_.code_modules, model_.id_digits);
  out << line << "nodes:\n";
  for (const GroundNode& n : nodes_) {
    std::snprintf(line, sizeof(line), "  - {id: %lld, x: %.4f, y: %.4f, yaw: %.6f}\n", n.id, n.x, n.y, n.yaw);
    out << line;
  }
  return out.str();
}

void NodeMap::saveFile(const std::string& path) const {
  std::ofstream out(path);
  out << toYaml();
  if (!out) throw std::runtime_error("cannot write node map " + path);
}

const GroundNode* NodeMap::find(long long id) const {
  const auto it = by_id_.find(id);
  return it == by_id_.end() ? nullptr : &nodes_[it->second];
}

const GroundNode* NodeMap::nearest(double x, double y, double* distance) const {
  SpatialIndex::Neighbour n;
  if (!spatial_.nearest(x, y, &n)) return nullptr;
  if (distance) *distance = n.distance;
  return &nodes_[n.index];
}

std::vector<std::pair<const GroundNode*, double>> NodeMap::kNearest(double x, double y, std::size_t k) const {
  std::vector<std::pair<const GroundNode*, double>> result;
  for (const auto& n : spatial_.kNearest(x, y, k)) result.emplace_back(&nodes_[n.index], n.distance);
  return result;
}

std::vector<const GroundNode*> NodeMap::withinRadius(double x, double y, double radius) const {
  std::vector<const GroundNode*> result;
  for (const auto& n : spatial_.withinRadius(x, y, radius)) result.push_back(&nodes_[n.index]);
  return result;
}

}  // namespace ground_node_localization
