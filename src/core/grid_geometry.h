// Lattice geometry shared by GridFinder and PoseEstimator (internal to the core, not installed).
#pragma once

#include <algorithm>
#include <array>
#include <cmath>

#include <opencv2/core.hpp>

namespace ground_node_localization {
namespace grid_geometry {

inline double cross2(const cv::Point2d& a, const cv::Point2d& b) { return a.x * b.y - a.y * b.x; }

// Lattice offsets (a, b) of a cell: position = centre + a * x_axis + b * y_axis (a = column - 1, b = 1 - row).
inline cv::Point cellOffset(int cell) { return {cell % 3 - 1, 1 - cell / 3}; }
inline int offsetCell(const cv::Point& ab) { return 3 * (1 - ab.y) + (ab.x + 1); }

// Offsets in the frame of labeling k (node axes turned by k * 90 degrees from the lattice's).
// Node +x of labeling k is the lattice's rot^k(+x), rot(x) = y, rot(y) = -x; a lattice offset
// (a, b) has, in labeling k, the offsets of the inverse turn.
inline cv::Point latticeToLabel(const cv::Point& ab, int k) {
  cv::Point p = ab;
  for (int i = 0; i < k; ++i) p = {p.y, -p.x};
  return p;
}
inline cv::Point labelToLattice(const cv::Point& ab, int k) {
  cv::Point p = ab;
  for (int i = 0; i < k; ++i) p = {-p.y, p.x};
  return p;
}

// The 3 x 3 lattice in "lattice order": index 3 * r + c, row r along -y, column c along +x, with the
// handedness of a camera above the floor (cross(x_axis, y_axis) < 0 in the y-down image).
using Lattice = std::array<cv::Point2d, 9>;

// Lattice axes (image vectors of one pitch along lattice +x and +y), least squares over the nine.
inline void latticeAxes(const Lattice& l, cv::Point2d* x_axis, cv::Point2d* y_axis) {
  cv::Point2d sx(0, 0), sy(0, 0);
  for (int r = 0; r < 3; ++r) sx += (l[3 * r + 2] - l[3 * r]) * 0.5;
  for (int c = 0; c < 3; ++c) sy += (l[c] - l[6 + c]) * 0.5;
  *x_axis = sx / 3.0;
  *y_axis = sy / 3.0;
}

// Pixels of `image` inside the parallelogram centre + a * x_axis + b * y_axis, |a|, |b| <= half.
template <typename Visitor>
void visitCell(const cv::Mat& image, const cv::Point2d& centre, const cv::Point2d& x_axis, const cv::Point2d& y_axis,
               double half, Visitor&& visit) {
  const double det = cross2(x_axis, y_axis);
  if (std::abs(det) < 1e-9) return;
  const double ex = half * (std::abs(x_axis.x) + std::abs(y_axis.x));
  const double ey = half * (std::abs(x_axis.y) + std::abs(y_axis.y));
  const int x0 = std::max(0, static_cast<int>(std::floor(centre.x - ex)));
  const int x1 = std::min(image.cols - 1, static_cast<int>(std::ceil(centre.x + ex)));
  const int y0 = std::max(0, static_cast<int>(std::floor(centre.y - ey)));
  const int y1 = std::min(image.rows - 1, static_cast<int>(std::ceil(centre.y + ey)));
  for (int y = y0; y <= y1; ++y) {
    const unsigned char* row = image.ptr<unsigned char>(y);
    for (int x = x0; x <= x1; ++x) {
      const cv::Point2d d(x - centre.x, y - centre.y);
      // Solve d = a * x_axis + b * y_axis.
      const double a = cross2(d, y_axis) / det;
      const double b = cross2(x_axis, d) / det;
      if (std::abs(a) <= half && std::abs(b) <= half) visit(x, y, row[x]);
    }
  }
}

}  // namespace grid_geometry
}  // namespace ground_node_localization
