#include "ground_node_localization/spatial_index.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <queue>

namespace ground_node_localization {

SpatialIndex::SpatialIndex(const std::vector<Point>& points)
    : points_(points), original_(points.size()), axis_(points.size(), 0) {
  std::iota(original_.begin(), original_.end(), 0);
  build(0, points_.size(), 0);
}

void SpatialIndex::build(std::size_t lo, std::size_t hi, int depth) {
  if (hi - lo <= 1) return;
  // Split along the wider extent: robust for long, thin warehouses.
  double min_x = std::numeric_limits<double>::max(), max_x = -min_x;
  double min_y = min_x, max_y = -min_x;
  for (std::size_t i = lo; i < hi; ++i) {
    min_x = std::min(min_x, points_[i].x);
    max_x = std::max(max_x, points_[i].x);
    min_y = std::min(min_y, points_[i].y);
    max_y = std::max(max_y, points_[i].y);
  }
  const int axis = (max_x - min_x) >= (max_y - min_y) ? 0 : 1;
  const std::size_t mid = lo + (hi - lo) / 2;
  // Sort a permutation so that points_ and original_ move together.
  std::vector<std::size_t> order(hi - lo);
  std::iota(order.begin(), order.end(), lo);
  auto key = [&](std::size_t i) { return axis == 0 ? points_[i].x : points_[i].y; };
  std::nth_element(order.begin(), order.begin() + (mid - lo), order.end(),
                   [&](std::size_t a, std::size_t b) { return key(a) < key(b); });
  std::vector<Point> points(hi - lo);
  std::vector<std::size_t> original(hi - lo);
  for (std::size_t i = 0; i < order.size(); ++i) {
    points[i] = points_[order[i]];
    original[i] = original_[order[i]];
  }
  std::copy(points.begin(), points.end(), points_.begin() + lo);
  std::copy(original.begin(), original.end(), original_.begin() + lo);
  axis_[mid] = static_cast<std::uint8_t>(axis);
  build(lo, mid, depth + 1);
  build(mid + 1, hi, depth + 1);
}

// Visits subtrees nearest-first; the visitor's bound() prunes the far side.
template <typename Visitor>
void SpatialIndex::search(std::size_t lo, std::size_t hi, double x, double y, Visitor& visitor) const {
  if (lo >= hi) return;
  const std::size_t mid = lo + (hi - lo) / 2;
  const Point& p = points_[mid];
  const double dx = p.x - x, dy = p.y - y;
  visitor.offer(mid, dx * dx + dy * dy);
  if (hi - lo == 1) return;
  const double delta = axis_[mid] == 0 ? x - p.x : y - p.y;
  const bool left_first = delta < 0;
  if (left_first) search(lo, mid, x, y, visitor);
  else search(mid + 1, hi, x, y, visitor);
  if (delta * delta <= visitor.bound()) {
    if (left_first) search(mid + 1, hi, x, y, visitor);
    else search(lo, mid, x, y, visitor);
  }
}

namespace {
struct NearestVisitor {
  std::size_t best = std::numeric_limits<std::size_t>::max();
  double best_d2 = std::numeric_limits<double>::infinity();
  void offer(std::size_t i, double d2) {
    if (d2 < best_d2) {
      best_d2 = d2;
      best = i;
    }
  }
  double bound() const { return best_d2; }
};

struct KNearestVisitor {
  explicit KNearestVisitor(std::size_t k) : k(k) {}
  std::size_t k;
  std::priority_queue<std::pair<double, std::size_t>> heap;  // max-heap on squared distance
  void offer(std::size_t i, double d2) {
    if (heap.size() < k) heap.emplace(d2, i);
    else if (d2 < heap.top().first) {
      heap.pop();
      heap.emplace(d2, i);
    }
  }
  double bound() const {
    return heap.size() < k ? std::numeric_limits<double>::infinity() : heap.top().first;
  }
};

struct RadiusVisitor {
  double r2;
  std::vector<std::pair<double, std::size_t>> found;
  void offer(std::size_t i, double d2) {
    if (d2 <= r2) found.emplace_back(d2, i);
  }
  double bound() const { return r2; }
};
}  // namespace

bool SpatialIndex::nearest(double x, double y, Neighbour* out) const {
  if (points_.empty()) return false;
  NearestVisitor visitor;
  search(0, points_.size(), x, y, visitor);
  if (out) *out = {original_[visitor.best], std::sqrt(visitor.best_d2)};
  return true;
}

std::vector<SpatialIndex::Neighbour> SpatialIndex::kNearest(double x, double y, std::size_t k) const {
  std::vector<Neighbour> result;
  if (k == 0 || points_.empty()) return result;
  KNearestVisitor visitor(k);
  search(0, points_.size(), x, y, visitor);
  result.resize(visitor.heap.size());
  for (std::size_t i = result.size(); i-- > 0;) {
    const auto& top = visitor.heap.top();
    result[i] = {original_[top.second], std::sqrt(top.first)};
    visitor.heap.pop();
  }
  return result;
}

std::vector<SpatialIndex::Neighbour> SpatialIndex::withinRadius(double x, double y, double radius) const {
  std::vector<Neighbour> result;
  if (!(radius >= 0) || points_.empty()) return result;
  RadiusVisitor visitor{radius * radius, {}};
  search(0, points_.size(), x, y, visitor);
  std::sort(visitor.found.begin(), visitor.found.end());
  result.reserve(visitor.found.size());
  for (const auto& f : visitor.found) result.push_back({original_[f.second], std::sqrt(f.first)});
  return result;
}

}  // namespace ground_node_localization
