// The simulated warehouse: true ground nodes on a grid, racks, aisles, painted lines, lighting,
// and the surveyed node map that the package is given instead of the truth (ROS-free).
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <map>
#include <vector>

#include "ground_node_localization/node_map.h"
#include "ground_node_localization/node_model.h"

namespace ground_node_localization {
namespace sim {

struct WarehouseOptions {
  double length_m = 24.0;                 ///< extent along map x
  double width_m = 18.0;                  ///< extent along map y
  double node_spacing_m = 1.2;            ///< grid pitch (the spec: at most about 1.5 m)
  double placement_error_m = 0.015;       ///< per-axis std of a true node from its grid point
  double off_axis_fraction = 0.12;        ///< share of nodes whose heading is not k * 90 deg
  double off_axis_max_rad = 0.35;         ///< largest deviation of those headings
  double heading_jitter_rad = 0.01;       ///< std of every heading around its nominal value
  int aisle_every_columns = 4;            ///< every n-th grid column is an aisle along y
  int aisle_every_rows = 5;               ///< every n-th grid row is a cross aisle along x
  double aisle_half_width_m = 0.8;        ///< free floor either side of an aisle's centre line
  bool racks = true;                      ///< rack blocks between aisles (dark floor, shadows)
  double survey_position_sigma_m = 0.002; ///< per-axis std of surveyed minus true position
  double survey_yaw_sigma_rad = 0.2 * M_PI / 180.0;  ///< std of surveyed minus true heading
};

/// Axis-aligned rectangle on the floor, metres in the map frame.
struct FloorRect {
  double x0 = 0, y0 = 0, x1 = 0, y1 = 0;
  bool contains(double x, double y) const { return x >= x0 && x <= x1 && y >= y0 && y <= y1; }
};

/// A painted floor line (lane marking), a straight segment of given width.
struct PaintedLine {
  double x0 = 0, y0 = 0, x1 = 0, y1 = 0;
  double width_m = 0.06;
  double albedo = 0.75;  ///< worn yellow paint, in the mono camera's band
};

/// Something lying over the floor that hides it from the camera (simulate --occluders): the
/// points within `corner_radius_m` of an oriented core rectangle, painted flat on the floor
/// plane. A shoe is a core segment rounded by half its width; a plank or pallet a sharp rectangle.
struct FloorOccluder {
  enum class Kind { kShoe, kWood };
  Kind kind = Kind::kWood;
  double x = 0, y = 0;         ///< centre, map frame
  double yaw = 0;              ///< heading of the long axis (the core's half_length_m)
  double half_length_m = 0;    ///< core rectangle, along the long axis
  double half_width_m = 0;     ///< core rectangle, across it
  double corner_radius_m = 0;  ///< rounding of the outline around the core
  double albedo = 0.2;
  bool boards = false;         ///< a pallet's top: deck boards with dark gaps between them
  std::uint32_t texture_key = 0;

  /// Signed distance from (px, py) (map frame) to the outline, metres: negative inside.
  double signedDistance(double px, double py) const;
  /// Whether any part of the convex quadrilateral (map frame, corners in order) lies inside.
  bool covers(const std::array<std::array<double, 2>, 4>& quad) const;
};

class Warehouse {
 public:
  /// A grid warehouse (nodes, racks, aisles, lines) generated from `seed`.
  Warehouse(const WarehouseOptions& options, const NodeModel& model, std::uint64_t seed);
  /// Explicit nodes on a plain floor without racks (stills and unit tests).
  Warehouse(std::vector<GroundNode> true_nodes, const NodeModel& model, std::uint64_t seed,
            const WarehouseOptions& options = WarehouseOptions());

  const NodeModel& model() const { return model_; }
  std::uint64_t seed() const { return seed_; }
  const WarehouseOptions& options() const { return options_; }
  /// The rendered truth.
  const NodeMap& trueMap() const { return true_map_; }
  /// The node map as surveyed: the truth plus survey error (options' sigmas, drawn from the seed).
  NodeMap surveyedMap() const;

  const std::vector<FloorRect>& racks() const { return racks_; }
  const std::vector<PaintedLine>& lines() const { return lines_; }
  /// x of the aisles that run along y, and y of the cross aisles that run along x (centre lines).
  const std::vector<double>& aisleXs() const { return aisle_xs_; }
  const std::vector<double>& aisleYs() const { return aisle_ys_; }
  /// Relative floor illumination at (x, y): ceiling lights, rack shadows (1 = nominal).
  double illumination(double x, double y) const;
  /// Nodes whose grid point lies on an aisle centre line (where a walk can start).
  std::vector<GroundNode> aisleNodes() const;

  /// Planted misread: the real sticker of node `true_id` (at its true place, listed in the map
  /// under `true_id`) is printed with the id `shown_id` of another node of the map in all its
  /// codes (well-formed payloads, correct cell indices). Throws std::invalid_argument when an
  /// id is not in the map, the two are equal or `true_id` is planted already.
  void plantMisread(long long true_id, long long shown_id);
  /// The id printed on the sticker of node `id`: `id` unless a misread is planted there.
  long long printedId(long long id) const {
    const auto found = planted_.find(id);
    return found == planted_.end() ? id : found->second;
  }
  /// true id -> shown id of every planted misread.
  const std::map<long long, long long>& plantedMisreads() const { return planted_; }

 private:
  WarehouseOptions options_;
  NodeModel model_;
  std::uint64_t seed_;
  NodeMap true_map_;
  std::vector<FloorRect> racks_;
  std::vector<PaintedLine> lines_;
  std::vector<double> aisle_xs_, aisle_ys_;
  std::vector<long long> aisle_node_ids_;
  std::map<long long, long long> planted_;
};

/// Pallets and loose planks lying on the floor (simulate --occluders), static in the map: a fifth
/// of the aisle nodes (all nodes when there are no aisles) have a plank edge or a pallet
/// corner across them, hiding a few of their cells, and some more lie near nodes without touching
/// them. None comes near the sticker of node `clear_node_id` (if in the map): the node a walk
/// starts over stays readable. A pure function of the warehouse's seed, from a random stream of
/// its own: the warehouse and every other draw stay as they were.
std::vector<FloorOccluder> palletOccluders(const Warehouse& warehouse, long long clear_node_id = -1);

}  // namespace sim
}  // namespace ground_node_localization
