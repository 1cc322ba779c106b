#include "ground_node_localization/sim/warehouse.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <stdexcept>
#include <string>
#include <unordered_set>

#include "ground_node_localization/sim/geometry.h"

namespace ground_node_localization {
namespace sim {

namespace {
constexpr double kMargin = 1.0;  // metres between the outer nodes and the walls
}

Warehouse::Warehouse(const WarehouseOptions& options, const NodeModel& model, std::uint64_t seed)
    : options_(options), model_(model), seed_(seed) {
  if (!(options.node_spacing_m > 0.2) || !(options.length_m > 2 * kMargin) || !(options.width_m > 2 * kMargin))
    throw std::invalid_argument("warehouse: spacing must be > 0.2 m and the size larger than 2 m each way");
  const int columns = 1 + static_cast<int>(std::floor((options.length_m - 2 * kMargin) / options.node_spacing_m));
  const int rows = 1 + static_cast<int>(std::floor((options.width_m - 2 * kMargin) / options.node_spacing_m));
  const long long count = static_cast<long long>(columns) * rows;
  if (count > (model.maxId() + 1) / 2)
    throw std::invalid_argument("warehouse: " + std::to_string(count) + " nodes do not fit the id range of " +
                                std::to_string(model.id_digits) + " digits");

  std::mt19937_64 rng(mixSeed(seed, 0x3a7e));
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  // Ids as AGV installations number them: unique, scattered, never 0..n-1 in grid order.
  std::unordered_set<long long> used;
  std::uniform_int_distribution<long long> id_draw(1, model.maxId());
  std::vector<GroundNode> nodes;
  nodes.reserve(count);
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < columns; ++c) {
      GroundNode n;
      do n.id = id_draw(rng);
      while (!used.insert(n.id).second);
      n.x = kMargin + c * options.node_spacing_m + options.placement_error_m * normal(rng);
      n.y = kMargin + r * options.node_spacing_m + options.placement_error_m * normal(rng);
      double yaw = (static_cast<int>(rng() % 4) - 1) * M_PI / 2;  // -90, 0, 90, 180 deg
      if (uniform(rng) < options.off_axis_fraction) yaw += (2 * uniform(rng) - 1) * options.off_axis_max_rad;
      n.yaw = std::remainder(yaw + options.heading_jitter_rad * normal(rng), 2 * M_PI);
      nodes.push_back(n);
      const bool aisle_column = options.aisle_every_columns > 0 && c % options.aisle_every_columns == 0;
      const bool aisle_row = options.aisle_every_rows > 0 && r % options.aisle_every_rows == 0;
      if (aisle_column || aisle_row) aisle_node_ids_.push_back(n.id);
    }
  }
  true_map_ = NodeMap("map", 0.0, model, nodes, "<simulated warehouse>");

  for (int c = 0; c < columns; c += std::max(1, options.aisle_every_columns))
    aisle_xs_.push_back(kMargin + c * options.node_spacing_m);
  for (int r = 0; r < rows; r += std::max(1, options.aisle_every_rows))
    aisle_ys_.push_back(kMargin + r * options.node_spacing_m);

  // Rack blocks fill the space between neighbouring aisles; lane lines run along their edges.
  if (options.racks) {
    const double hw = options.aisle_half_width_m;
    for (std::size_t i = 0; i + 1 < aisle_xs_.size(); ++i) {
      for (std::size_t j = 0; j + 1 < aisle_ys_.size(); ++j) {
        FloorRect rack{aisle_xs_[i] + hw, aisle_ys_[j] + hw, aisle_xs_[i + 1] - hw, aisle_ys_[j + 1] - hw};
        if (rack.x1 - rack.x0 < 0.5 || rack.y1 - rack.y0 < 0.5) continue;
        racks_.push_back(rack);
        const double off = 0.08;  // the line is painted just outside the rack footprint
        const double albedo = 0.62 + 0.15 * uniform(rng);
        lines_.push_back({rack.x0 - off, rack.y0 - off, rack.x1 + off, rack.y0 - off, 0.06, albedo});
        lines_.push_back({rack.x0 - off, rack.y1 + off, rack.x1 + off, rack.y1 + off, 0.06, albedo});
        lines_.push_back({rack.x0 - off, rack.y0 - off, rack.x0 - off, rack.y1 + off, 0.06, albedo});
        lines_.push_back({rack.x1 + off, rack.y0 - off, rack.x1 + off, rack.y1 + off, 0.06, albedo});
      }
    }
  }
}

Warehouse::Warehouse(std::vector<GroundNode> true_nodes, const NodeModel& model, std::uint64_t seed,
                     const WarehouseOptions& options)
    : options_(options), model_(model), seed_(seed) {
  options_.racks = false;
  for (const GroundNode& n : true_nodes) aisle_node_ids_.push_back(n.id);
  true_map_ = NodeMap("map", 0.0, model, std::move(true_nodes), "<explicit nodes>");
}

NodeMap Warehouse::surveyedMap() const {
  std::mt19937_64 rng(mixSeed(seed_, 0x50e7));
  std::normal_distribution<double> normal(0.0, 1.0);
  std::vector<GroundNode> surveyed = true_map_.nodes();
  for (GroundNode& n : surveyed) {
    n.x += options_.survey_position_sigma_m * normal(rng);
    n.y += options_.survey_position_sigma_m * normal(rng);
    n.yaw = std::remainder(n.yaw + options_.survey_yaw_sigma_rad * normal(rng), 2 * M_PI);
  }
  return NodeMap("map", 0.0, model_, surveyed, "<surveyed map>");
}

double Warehouse::illumination(double x, double y) const {
  // Ceiling lights every 4 m along both axes: a soft +-12 % modulation.
  double light = 1.0 + 0.12 * std::cos(2 * M_PI * x / 4.0) * std::cos(2 * M_PI * y / 4.0 + 0.7);
  if (!options_.racks) return light;
  double shade = 1.0;
  for (const FloorRect& r : racks_) {
    const double dx = std::max({r.x0 - x, 0.0, x - r.x1});
    const double dy = std::max({r.y0 - y, 0.0, y - r.y1});
    const double distance = std::hypot(dx, dy);
    if (distance == 0.0) return light * 0.3;  // under a rack
    if (distance < 1.2) shade = std::min(shade, 1.0 - 0.5 * std::exp(-distance / 0.3));
  }
  return light * shade;
}

void Warehouse::plantMisread(long long true_id, long long shown_id) {
  if (true_map_.find(true_id) == nullptr || true_map_.find(shown_id) == nullptr)
    throw std::invalid_argument("plantMisread: node " + std::to_string(true_map_.find(true_id) ? shown_id : true_id) +
                                " is not in the map");
  if (true_id == shown_id) throw std::invalid_argument("plantMisread: node " + std::to_string(true_id) + " shows its own id");
  if (!planted_.emplace(true_id, shown_id).second)
    throw std::invalid_argument("plantMisread: node " + std::to_string(true_id) + " is planted already");
}

namespace {

using Point = std::array<double, 2>;

double cross(const Point& o, const Point& a, const Point& b) {
  return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
}

double pointSegmentDistance(const Point& p, const Point& a, const Point& b) {
  const double dx = b[0] - a[0], dy = b[1] - a[1], length2 = dx * dx + dy * dy;
  const double along = length2 > 0 ? ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / length2 : 0.0;
  const double t = std::min(1.0, std::max(0.0, along));
  return std::hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy);
}

bool segmentsCross(const Point& a, const Point& b, const Point& c, const Point& d) {
  const double d1 = cross(c, d, a), d2 = cross(c, d, b), d3 = cross(a, b, c), d4 = cross(a, b, d);
  return ((d1 > 0) != (d2 > 0)) && ((d3 > 0) != (d4 > 0)) && d1 != 0 && d2 != 0 && d3 != 0 && d4 != 0;
}

// Inside a convex polygon (either winding); a degenerate one (a segment) contains nothing.
bool insideConvex(const Point& p, const std::array<Point, 4>& poly) {
  bool positive = false, negative = false;
  for (int k = 0; k < 4; ++k) {
    const double c = cross(poly[k], poly[(k + 1) % 4], p);
    positive |= c > 0;
    negative |= c < 0;
    if (c == 0) return false;
  }
  return positive != negative;
}

}  // namespace

double FloorOccluder::signedDistance(double px, double py) const {
  const double c = std::cos(yaw), s = std::sin(yaw), dx = px - x, dy = py - y;
  const double qx = std::abs(c * dx + s * dy) - half_length_m, qy = std::abs(-s * dx + c * dy) - half_width_m;
  const double outside = std::hypot(std::max(qx, 0.0), std::max(qy, 0.0));
  return outside + std::min(std::max(qx, qy), 0.0) - corner_radius_m;
}

bool FloorOccluder::covers(const std::array<Point, 4>& quad) const {
  // Exact: the quad meets the outline when its distance to the core rectangle is below the
  // rounding radius (zero when they overlap).
  const double c = std::cos(yaw), s = std::sin(yaw);
  std::array<Point, 4> core;
  const double signs[4][2] = {{-1, -1}, {1, -1}, {1, 1}, {-1, 1}};
  for (int k = 0; k < 4; ++k) {
    const double a = signs[k][0] * half_length_m, b = signs[k][1] * half_width_m;
    core[k] = {x + c * a - s * b, y + s * a + c * b};
  }
  for (int k = 0; k < 4; ++k) {
    if (signedDistance(quad[k][0], quad[k][1]) < 0 || insideConvex(core[k], quad)) return true;
    for (int j = 0; j < 4; ++j)
      if (segmentsCross(quad[k], quad[(k + 1) % 4], core[j], core[(j + 1) % 4])) return true;
  }
  if (!(corner_radius_m > 0)) return false;
  double distance = 1e30;
  for (int k = 0; k < 4; ++k) {
    for (int j = 0; j < 4; ++j) {
      distance = std::min(distance, pointSegmentDistance(quad[k], core[j], core[(j + 1) % 4]));
      distance = std::min(distance, pointSegmentDistance(core[k], quad[j], quad[(j + 1) % 4]));
    }
  }
  return distance < corner_radius_m;
}

std::vector<FloorOccluder> palletOccluders(const Warehouse& warehouse, long long clear_node_id) {
  std::mt19937_64 rng(mixSeed(warehouse.seed(), 0x9a11e7));
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const auto range = [&](double a, double b) { return a + (b - a) * u(rng); };
  std::vector<GroundNode> nodes = warehouse.aisleNodes();
  if (nodes.empty()) nodes = warehouse.trueMap().nodes();
  std::vector<FloorOccluder> out;
  for (const GroundNode& n : nodes) {
    const double pick = u(rng);
    if (pick >= 0.3) continue;
    const bool over = pick < 0.2;  // across the node; else beside it (the floor, not the node, hidden)
    FloorOccluder o;
    o.kind = FloorOccluder::Kind::kWood;
    o.texture_key = static_cast<std::uint32_t>(rng());
    o.albedo = range(0.14, 0.32);  // dark, weathered wood
    // Mostly square to the aisles (pushed along the racks), now and then askew.
    o.yaw = u(rng) < 0.7 ? static_cast<double>(rng() % 4) * M_PI / 2 + range(-0.06, 0.06) : range(-M_PI, M_PI);
    const double c = std::cos(o.yaw), s = std::sin(o.yaw);
    double along = 0, across = 0;  // centre from the node, in the occluder's axes
    if (u(rng) < 0.55) {
      // A loose plank whose long edge runs `edge` from the node centre (> 0: the centre is clear).
      o.half_length_m = 0.5 * range(0.8, 1.2);
      o.half_width_m = 0.5 * range(0.09, 0.15);
      const double edge = over ? range(-0.02, 0.045) : range(0.09, 0.5);
      along = range(-0.7, 0.7) * o.half_length_m;
      across = edge + o.half_width_m;
    } else {
      // A pallet (EUR, 1.2 x 0.8 m) whose corner lies at (ex, ey) from the node: it covers the
      // quadrant beyond, so a few of the cells.
      o.half_length_m = 0.6;
      o.half_width_m = 0.4;
      o.boards = true;
      const double ex = over ? range(-0.025, 0.04) : range(0.1, 0.5);
      const double ey = over ? range(-0.025, 0.04) : range(-0.4, 0.5);
      along = ex + o.half_length_m;
      across = ey + o.half_width_m;
    }
    o.x = n.x + c * along - s * across;
    o.y = n.y + s * along + c * across;
    out.push_back(o);
  }
  // Drawn for every node alike, then dropped: the others do not depend on which node stays clear.
  if (const GroundNode* clear = warehouse.trueMap().find(clear_node_id)) {
    const double reach = 0.5 * std::sqrt(2.0) * warehouse.model().sticker_size;
    out.erase(std::remove_if(out.begin(), out.end(),
                             [&](const FloorOccluder& o) { return o.signedDistance(clear->x, clear->y) < reach; }),
              out.end());
  }
  return out;
}

std::vector<GroundNode> Warehouse::aisleNodes() const {
  std::vector<GroundNode> out;
  for (long long id : aisle_node_ids_) out.push_back(*true_map_.find(id));
  return out;
}

}  // namespace sim
}  // namespace ground_node_localization
