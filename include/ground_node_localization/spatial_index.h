// Static 2-D k-d tree over node positions: nearest, k-nearest and radius queries.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace ground_node_localization {

/// Immutable 2-D k-d tree. Built once in O(n log n); queries return indices into the point
/// array given at construction. Points are stored in tree order for cache locality, so a
/// nearest query on 100,000 points costs well under a microsecond.
class SpatialIndex {
 public:
  struct Point {
    double x;
    double y;
  };
  struct Neighbour {
    std::size_t index;    ///< index into the points given to the constructor
    double distance;      ///< Euclidean distance, same unit as the points
  };

  SpatialIndex() = default;
  explicit SpatialIndex(const std::vector<Point>& points);

  std::size_t size() const { return points_.size(); }
  bool empty() const { return points_.empty(); }

  /// The nearest point; false when the index is empty.
  bool nearest(double x, double y, Neighbour* out) const;
  /// Up to k nearest points, closest first.
  std::vector<Neighbour> kNearest(double x, double y, std::size_t k) const;
  /// Every point within `radius` (inclusive), closest first.
  std::vector<Neighbour> withinRadius(double x, double y, double radius) const;

 private:
  // Node of the implicit tree: points_[lo, hi) with the median at mid = (lo + hi) / 2 and the
  // split axis stored per median.
  void build(std::size_t lo, std::size_t hi, int depth);
  template <typename Visitor>
  void search(std::size_t lo, std::size_t hi, double x, double y, Visitor& visitor) const;

  std::vector<Point> points_;          // in tree order
  std::vector<std::size_t> original_;  // tree order -> constructor index
  std::vector<std::uint8_t> axis_;     // split axis of the median at each position
};

}  // namespace ground_node_localization
