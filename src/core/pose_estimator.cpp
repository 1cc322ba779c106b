#include "ground_node_localization/pose_estimator.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

namespace ground_node_localization {

namespace {

constexpr double kPi = 3.14159265358979323846;

double cross2(const cv::Point2d& a, const cv::Point2d& b) { return a.x * b.y - a.y * b.x; }

// Lattice offsets (a, b) of a cell: position = centre + a * x_axis + b * y_axis (a = column - 1, b = 1 - row).
cv::Point cellOffset(int cell) { return {cell % 3 - 1, 1 - cell / 3}; }
int offsetCell(const cv::Point& ab) { return 3 * (1 - ab.y) + (ab.x + 1); }

// Offsets in the frame of labeling k (node axes turned by k * 90 degrees from the lattice's).
// Node +x of labeling k is the lattice's rot^k(+x), rot(x) = y, rot(y) = -x; a lattice offset
// (a, b) has, in labeling k, the offsets of the inverse turn.
cv::Point latticeToLabel(const cv::Point& ab, int k) {
  cv::Point p = ab;
  for (int i = 0; i < k; ++i) p = {p.y, -p.x};
  return p;
}
cv::Point labelToLattice(const cv::Point& ab, int k) {
  cv::Point p = ab;
  for (int i = 0; i < k; ++i) p = {-p.y, p.x};
  return p;
}

// Weighted centroids of the connected regions of `response` above `threshold`, strongest first.
struct Peak {
  cv::Point2d centre;
  double strength;
};

std::vector<Peak> findPeaks(const cv::Mat& response, double threshold, int max_peaks) {
  cv::Mat mask = response > threshold;
  cv::Mat labels;
  const int n = cv::connectedComponents(mask, labels, 8, CV_32S);
  std::vector<double> sw(n, 0), sx(n, 0), sy(n, 0), peak(n, 0);
  for (int y = 0; y < response.rows; ++y) {
    const float* r = response.ptr<float>(y);
    const int* l = labels.ptr<int>(y);
    for (int x = 0; x < response.cols; ++x) {
      if (!l[x]) continue;
      const double w = r[x] - threshold;
      sw[l[x]] += w;
      sx[l[x]] += w * x;
      sy[l[x]] += w * y;
      peak[l[x]] = std::max(peak[l[x]], static_cast<double>(r[x]));
    }
  }
  std::vector<Peak> peaks;
  for (int i = 1; i < n; ++i)
    if (sw[i] > 0) peaks.push_back({{sx[i] / sw[i], sy[i] / sw[i]}, peak[i]});
  std::sort(peaks.begin(), peaks.end(), [](const Peak& a, const Peak& b) { return a.strength > b.strength; });
  if (static_cast<int>(peaks.size()) > max_peaks) peaks.resize(max_peaks);
  return peaks;
}

// The 3 x 3 lattice in "lattice order": index 3 * r + c, row r along -y, column c along +x, with the
// handedness of a camera above the floor (cross(x_axis, y_axis) < 0 in the y-down image).
using Lattice = std::array<cv::Point2d, 9>;

// Puts any 3 x 3 row-major arrangement into the handed lattice order.
Lattice makeHanded(const std::vector<cv::Point2d>& grid) {
  Lattice l;
  for (int i = 0; i < 9; ++i) l[i] = grid[i];
  const cv::Point2d x_axis = l[5] - l[3];
  const cv::Point2d y_axis = l[1] - l[7];
  if (cross2(x_axis, y_axis) > 0) {  // mirrored: swap the columns
    for (int r = 0; r < 3; ++r) std::swap(l[3 * r], l[3 * r + 2]);
  }
  return l;
}

// Search the strongest peaks for nine that sit on a 3 x 3 lattice: a centre c and two lattice
// vectors u, v from c to two of its near neighbours predict the other seven.
bool latticeSearch(const std::vector<Peak>& peaks, double expected_pitch, double tolerance, Lattice* out) {
  const int n = static_cast<int>(peaks.size());
  if (n < 9) return false;
  double best_cost = std::numeric_limits<double>::max();
  int best_count = 0;
  Lattice best;
  for (int ci = 0; ci < n; ++ci) {
    const cv::Point2d c = peaks[ci].centre;
    // Near neighbours of the centre, in a plausible pitch range.
    std::vector<int> near;
    for (int j = 0; j < n; ++j) {
      if (j == ci) continue;
      const double d = cv::norm(peaks[j].centre - c);
      if (d > 0.45 * expected_pitch && d < 1.8 * expected_pitch) near.push_back(j);
    }
    for (std::size_t ai = 0; ai < near.size(); ++ai) {
      for (std::size_t bi = 0; bi < near.size(); ++bi) {
        if (ai == bi) continue;
        const cv::Point2d u = peaks[near[ai]].centre - c;
        const cv::Point2d v = peaks[near[bi]].centre - c;
        // Handed, and far from collinear: +x to +y turns clockwise in the y-down image.
        if (cross2(u, v) >= 0) continue;
        const double nu = cv::norm(u), nv = cv::norm(v);
        if (nu > 2.5 * nv || nv > 2.5 * nu) continue;
        if (std::abs(u.dot(v)) / (nu * nv) > 0.75) continue;
        const double tol = tolerance * std::min(nu, nv);
        Lattice l;
        int count = 0;
        double cost = 0;
        for (int cell = 0; cell < 9; ++cell) {
          const cv::Point ab = cellOffset(cell);
          const cv::Point2d predicted = c + ab.x * u + ab.y * v;
          double best_d = std::numeric_limits<double>::max();
          int best_j = -1;
          for (int j = 0; j < n; ++j) {
            const double d = cv::norm(peaks[j].centre - predicted);
            if (d < best_d) {
              best_d = d;
              best_j = j;
            }
          }
          if (best_d <= tol) {
            ++count;
            cost += best_d * best_d / (tol * tol);
            l[cell] = peaks[best_j].centre;
          }
        }
        if (count == 9 && (count > best_count || cost < best_cost)) {
          best_count = count;
          best_cost = cost;
          best = l;
        }
      }
    }
  }
  if (best_count < 9) return false;
  // Nine distinct peaks.
  for (int a = 0; a < 9; ++a)
    for (int b = a + 1; b < 9; ++b)
      if (cv::norm(best[a] - best[b]) < 1e-6) return false;
  *out = best;
  return true;
}

// Lattice axes (image vectors of one pitch along lattice +x and +y), least squares over the nine.
void latticeAxes(const Lattice& l, cv::Point2d* x_axis, cv::Point2d* y_axis) {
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

}  // namespace

const char* orientationName(OrientationSource source) {
  switch (source) {
    case OrientationSource::kCode: return "code";
    case OrientationSource::kCorner: return "corner";
    default: return "ambiguous";
  }
}

const char* identificationName(IdentificationSource source) {
  return source == IdentificationSource::kDecoded ? "decoded" : "none";
}

std::string PoseEstimatorParams::validate() const {
  std::ostringstream why;
  auto check = [&why](bool ok, const char* name, double value, const char* range) {
    if (!ok && why.tellp() == 0) why << name << " = " << value << ": must be " << range;
  };
  check(work_code_px >= 5 && work_code_px <= 40, "work_code_px", work_code_px, "in [5, 40]");
  check(opening_iterations >= 0 && opening_iterations <= 10, "opening_iterations", opening_iterations, "in [0, 10]");
  check(kernel_aspect >= 0.2 && kernel_aspect <= 1, "kernel_aspect", kernel_aspect, "in [0.2, 1]");
  check(kernel_ring_ratio >= 1.1 && kernel_ring_ratio <= 3, "kernel_ring_ratio", kernel_ring_ratio, "in [1.1, 3]");
  check(peak_threshold >= 0.05 && peak_threshold <= 0.95, "peak_threshold", peak_threshold, "in [0.05, 0.95]");
  check(max_peaks >= 9 && max_peaks <= 100, "max_peaks", max_peaks, "in [9, 100]");
  check(use_find_circles_grid || lattice_fallback, "lattice_fallback", lattice_fallback,
        "true when use_find_circles_grid is false");
  check(lattice_tolerance >= 0.05 && lattice_tolerance <= 0.5, "lattice_tolerance", lattice_tolerance, "in [0.05, 0.5]");
  check(code_size_hypotheses >= 1 && code_size_hypotheses <= 7, "code_size_hypotheses", code_size_hypotheses,
        "in [1, 7]");
  check(refine_window >= 0.3 && refine_window <= 1.0, "refine_window", refine_window, "in [0.3, 1]");
  check(min_codes_to_identify >= 1 && min_codes_to_identify <= 8, "min_codes_to_identify", min_codes_to_identify,
        "in [1, 8]");
  check(corner_std_ratio >= 0 && corner_std_ratio <= 1, "corner_std_ratio", corner_std_ratio, "in [0, 1]");
  check(corner_window >= 0.2 && corner_window <= 1, "corner_window", corner_window, "in [0.2, 1]");
  check(flip_error_ratio >= 1 && flip_error_ratio <= 100, "flip_error_ratio", flip_error_ratio, "in [1, 100]");
  check(cv::norm(floor_normal_in_camera) > 1e-6, "floor_normal_in_camera", cv::norm(floor_normal_in_camera),
        "a non-zero vector");
  check(normal_prior_min_difference_rad >= 0 && normal_prior_min_difference_rad <= 1.5,
        "normal_prior_min_difference_rad", normal_prior_min_difference_rad, "in [0, 1.5]");
  check(max_rms_px >= 0.1 && max_rms_px <= 20, "max_rms_px", max_rms_px, "in [0.1, 20]");
  check(min_depth_m >= 0 && min_depth_m <= 10, "min_depth_m", min_depth_m, "in [0, 10]");
  check(max_depth_m >= min_depth_m && max_depth_m <= 100, "max_depth_m", max_depth_m, "in [min_depth_m, 100]");
  check(min_pixel_sigma_px >= 0 && min_pixel_sigma_px <= 5, "min_pixel_sigma_px", min_pixel_sigma_px, "in [0, 5]");
  check(focal_length_sigma >= 0 && focal_length_sigma <= 0.1, "focal_length_sigma", focal_length_sigma, "in [0, 0.1]");
  check(principal_point_sigma_px >= 0 && principal_point_sigma_px <= 20, "principal_point_sigma_px",
        principal_point_sigma_px, "in [0, 20]");
  return why.str();
}

PoseEstimator::PoseEstimator(const NodeModel& model, const NodeMap* node_map, const PoseEstimatorParams& params)
    : model_(model), node_map_(node_map), params_(params) {
  const std::string error = params.validate();
  if (!error.empty()) throw std::invalid_argument("PoseEstimator: " + error);
}

void PoseEstimator::refineCentres(const cv::Mat& image, std::array<cv::Point2d, 9>* lattice_points) const {
  // Sub-pixel centres in the raw image. Each cell (a 15 mm dark square: solid, or a code whose
  // light modules must not bias it) is thresholded at mid-level inside a grid-aligned window,
  // closed (fills the timing pattern's light modules) and hole-filled: a solid square. Its centre
  // is the centroid of "darkness" with weight 1 inside and the grey level's coverage on a band
  // just outside: sub-pixel, and unbiased under symmetric (optics, motion) blur. (Grey weights
  // inside would miss the timing pattern's light modules and pull the centre towards the L.)
  auto& lattice = *lattice_points;
  const double pitch_per_code = model_.cell_pitch / model_.cell_size;
  cv::Point2d x_axis, y_axis;
  latticeAxes(lattice, &x_axis, &y_axis);
  const double half = params_.refine_window / 2.0;
  for (int iteration = 0; iteration < 2; ++iteration) {
    const double pitch_px = std::min(cv::norm(x_axis), cv::norm(y_axis));
    const double module_px = pitch_px / pitch_per_code / model_.code_modules;
    const int close_k = std::max(3, 2 * static_cast<int>(std::lround(0.75 * module_px)) + 1);
    const int open_k = std::max(3, 2 * static_cast<int>(std::lround(1.25 * module_px)) + 1);
    for (int cell = 0; cell < 9; ++cell) {
      const cv::Point2d centre = lattice[cell];
      const double ex = half * (std::abs(x_axis.x) + std::abs(y_axis.x)) + 3;
      const double ey = half * (std::abs(x_axis.y) + std::abs(y_axis.y)) + 3;
      const cv::Rect box = cv::Rect(static_cast<int>(std::floor(centre.x - ex)), static_cast<int>(std::floor(centre.y - ey)),
                                    static_cast<int>(std::ceil(2 * ex)) + 1, static_cast<int>(std::ceil(2 * ey)) + 1) &
                           cv::Rect(0, 0, image.cols, image.rows);
      if (box.width < 5 || box.height < 5) continue;
      // Opening (of the light paper) first: the timing pattern's isolated dark modules become a
      // continuous edge with a continuous blurred flank, like the finder L's.
      cv::Mat patch;
      cv::morphologyEx(image(box), patch, cv::MORPH_OPEN, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(open_k, open_k)));
      cv::Mat window(box.size(), CV_8U, cv::Scalar(0));
      int hist[256] = {0};
      int count = 0;
      visitCell(patch, centre - cv::Point2d(box.x, box.y), x_axis, y_axis, half, [&](int x, int y, unsigned char v) {
        window.at<unsigned char>(y, x) = 255;
        ++hist[v];
        ++count;
      });
      if (count < 16) continue;
      auto percentile = [&](double q) {
        int acc = 0;
        for (int v = 0; v < 256; ++v) {
          acc += hist[v];
          if (acc >= q * count) return v;
        }
        return 255;
      };
      const double black = percentile(0.05), white = percentile(0.95);
      if (white - black < 4) continue;
      const double mid = 0.5 * (black + white);
      cv::Mat dark = (patch < mid) & window;
      cv::morphologyEx(dark, dark, cv::MORPH_CLOSE,
                       cv::getStructuringElement(cv::MORPH_RECT, cv::Size(close_k, close_k)));
      dark &= window;
      // Fill holes: what the outside cannot reach is inside.
      cv::Mat padded;
      cv::copyMakeBorder(dark, padded, 1, 1, 1, 1, cv::BORDER_CONSTANT, cv::Scalar(0));
      cv::floodFill(padded, cv::Point(0, 0), cv::Scalar(128));
      cv::Mat filled = padded(cv::Rect(1, 1, dark.cols, dark.rows)) != 128;
      // The component nearest the window centre (a stray dark speck must not pull it).
      cv::Mat labels, stats, centroids;
      const int n = cv::connectedComponentsWithStats(filled, labels, stats, centroids, 8, CV_32S);
      int best = -1;
      double best_area = 0;
      for (int i = 1; i < n; ++i) {
        const double area = stats.at<int>(i, cv::CC_STAT_AREA);
        if (area > best_area) {
          best_area = area;
          best = i;
        }
      }
      if (best < 0) continue;
      // Weight 1 on the filled square (also on the light modules of the timing pattern, which are
      // part of the square), the grey level's coverage on a band outside it (the blurred edge).
      cv::Mat interior = labels == best;
      // Its convex hull: a corner module of the timing pattern is light (a notch no closing fills).
      {
        std::vector<std::vector<cv::Point>> contours;
        cv::findContours(interior.clone(), contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
        if (!contours.empty()) {
          std::vector<cv::Point> all, hull;
          for (const auto& c : contours) all.insert(all.end(), c.begin(), c.end());
          cv::convexHull(all, hull);
          cv::fillConvexPoly(interior, hull, cv::Scalar(255));
        }
      }
      cv::Mat outer;
      cv::dilate(interior, outer, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(5, 5)));
      outer &= window;
      double sw = 0, sx = 0, sy = 0;
      for (int y = 0; y < patch.rows; ++y) {
        const unsigned char* in = interior.ptr<unsigned char>(y);
        const unsigned char* out = outer.ptr<unsigned char>(y);
        const unsigned char* v = patch.ptr<unsigned char>(y);
        for (int x = 0; x < patch.cols; ++x) {
          double w = 0;
          if (in[x]) w = 1;
          else if (out[x]) w = std::min(1.0, std::max(0.0, (white - v[x]) / (white - black)));
          sw += w;
          sx += w * x;
          sy += w * y;
        }
      }
      if (sw > 0) lattice[cell] = cv::Point2d(sx / sw + box.x, sy / sw + box.y);
      if (iteration == 0 || sw <= 0 || !params_.refine_edges) continue;
      // Last pass: the cell's four edges, each at half of its own nearby darkness. A centroid is
      // pulled towards the finder L, because blur leaves the timing pattern's isolated modules
      // (even after the opening) less dark than the solid L; edges at their own half-maximum are not.
      const cv::Point2d here = lattice[cell] - cv::Point2d(box.x, box.y);
      const double det = cross2(x_axis, y_axis);
      const double pitch_axis[2] = {cv::norm(x_axis), cv::norm(y_axis)};
      const double cell_half = 0.5 * model_.cell_size / model_.cell_pitch;  // pitch units
      const double module = model_.moduleSize() / model_.cell_pitch;          // pitch units
      double shift[2] = {0, 0};
      bool ok = true;
      for (int axis = 0; axis < 2 && ok; ++axis) {
        // Mean darkness in bins of a quarter pixel along this axis, over the central half of the
        // cell across it.
        const double bin = 0.5 / pitch_axis[axis];
        const int bins = static_cast<int>(std::ceil(2 * half / bin)) + 1;
        std::vector<double> sum(bins, 0), count(bins, 0);
        for (int y = 0; y < patch.rows; ++y) {
          const unsigned char* v = patch.ptr<unsigned char>(y);
          const unsigned char* win = window.ptr<unsigned char>(y);
          for (int x = 0; x < patch.cols; ++x) {
            if (!win[x]) continue;
            const cv::Point2d d(x - here.x, y - here.y);
            const double a = cross2(d, y_axis) / det, b = cross2(x_axis, d) / det;
            const double along = axis == 0 ? a : b, across = axis == 0 ? b : a;
            if (std::abs(across) > 0.8 * cell_half) continue;
            // Linear splatting onto the two nearest bins: no empty bins when the grid is aligned
            // with the pixel rows.
            const double u = (along + half) / bin - 0.5;
            const int i = static_cast<int>(std::floor(u));
            const double f = u - i;
            const double darkness = std::min(1.0, std::max(0.0, (white - v[x]) / (white - black)));
            if (i >= 0 && i < bins) sum[i] += (1 - f) * darkness, count[i] += 1 - f;
            if (i + 1 >= 0 && i + 1 < bins) sum[i + 1] += f * darkness, count[i + 1] += f;
          }
        }
        auto profile = [&](int i) { return count[i] > 0.05 ? sum[i] / count[i] : -1.0; };
        auto position = [&](double i) { return (i + 0.5) * bin - half; };
        double edges[2];
        for (int side = 0; side < 2 && ok; ++side) {
          const int sign = side == 0 ? -1 : 1;
          // The darkest bin of the outermost module (the L, or the timing pattern, which can be
          // lighter than the data modules next to it), then outwards to half of it.
          const double edge_guess = sign * cell_half;
          int peak = -1;
          double peak_value = 0;
          for (int i = 0; i < bins; ++i) {
            const double p = position(i);
            const double inside = sign * (edge_guess - p);  // > 0 inside the cell
            if (inside < -0.3 * module || inside > 1.0 * module || profile(i) < 0) continue;
            if (profile(i) > peak_value) peak_value = profile(i), peak = i;
          }
          if (peak < 0 || peak_value < 0.15) {
            ok = false;
            break;
          }
          const double level = 0.5 * peak_value;
          int i = peak;
          while (i + sign >= 0 && i + sign < bins && (profile(i + sign) < 0 || profile(i + sign) > level)) i += sign;
          const int j = i + sign;
          if (j < 0 || j >= bins || profile(i) < 0 || profile(j) < 0) {
            ok = false;
            break;
          }
          const double fi = profile(i), fj = profile(j);
          const double t = fi != fj ? (fi - level) / (fi - fj) : 0.5;
          edges[side] = position(i) + sign * t * bin;
        }
        if (ok) shift[axis] = 0.5 * (edges[0] + edges[1]);
      }
      if (ok && std::abs(shift[0]) < 0.1 && std::abs(shift[1]) < 0.1)
        lattice[cell] += shift[0] * x_axis + shift[1] * y_axis;
    }
    latticeAxes(lattice, &x_axis, &y_axis);
  }
}

NodeGrid PoseEstimator::findGrid(const cv::Mat& image, const NodeRoi& roi, const CameraModel& camera) {
  NodeGrid result;
  Stopwatch lap;
  auto fail = [&](FailureReason reason, const std::string& detail, const char*) {
    result.found = false;
    result.reason = reason;
    result.detail = detail;
    result.times.push_back({"grid", lap.lapMs()});
    return result;
  };
  if (image.empty() || image.type() != CV_8UC1) return fail(FailureReason::kBadImage, "need mono8", "grid");
  if (!camera.valid()) return fail(FailureReason::kBadCalibration, "no valid camera model", "grid");
  const cv::Rect rect = clipToImage(roi.rect, image.size());
  if (rect.width < 8 || rect.height < 8) return fail(FailureReason::kNoGrid, "region of interest too small", "grid");
  const cv::Mat view = image(rect);

  // ---------------------------------------------------------------- grid
  const double pitch_per_code = model_.cell_pitch / model_.cell_size;
  double code_estimate = roi.sticker_px > 0 ? roi.sticker_px * model_.cell_size / model_.sticker_size
                                            : std::sqrt(std::max(1.0f, roi.min_code_px) * std::max(1.0f, roi.max_code_px));
  const double code_lo = roi.min_code_px > 0 ? roi.min_code_px : 0.5 * code_estimate;
  const double code_hi = roi.max_code_px > 0 ? roi.max_code_px : 2.0 * code_estimate;
  // Hypotheses: the estimate first, then alternately smaller and larger by a factor 1.3 (one
  // hypothesis covers about +/-15 % of code size: the kernel and the lattice tolerance absorb it).
  std::vector<double> hypotheses;
  for (int i = 0; static_cast<int>(hypotheses.size()) < params_.code_size_hypotheses && i < 16; ++i) {
    const int step = (i + 1) / 2;
    const double factor = std::pow(1.3, i % 2 ? -step : step);
    const double h = code_estimate * factor;
    if (h >= 0.8 * code_lo && h <= 1.2 * code_hi) hypotheses.push_back(h);
  }
  if (hypotheses.empty()) hypotheses.push_back(std::min(code_hi, std::max(code_lo, code_estimate)));

  Lattice lattice;
  bool found = false;
  cv::Mat small, opened, normalized, response;
  for (double code_px : hypotheses) {
    const double scale = std::min(1.0, params_.work_code_px / code_px);
    const double work_code = code_px * scale;
    cv::resize(view, small, cv::Size(), scale, scale, scale < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
    if (small.cols < 8 || small.rows < 8) continue;
    // Opening: the codes' light modules vanish, each cell becomes one dark blob.
    if (params_.opening_iterations > 0)
      cv::morphologyEx(small, opened, cv::MORPH_OPEN, cv::Mat(), cv::Point(-1, -1), params_.opening_iterations);
    else
      opened = small;
    // Rescale to +0.5 (black) .. -0.5 (white) between robust extremes (2nd and 98th percentile).
    int histogram[256] = {0};
    for (int y = 0; y < opened.rows; ++y) {
      const unsigned char* row = opened.ptr<unsigned char>(y);
      for (int x = 0; x < opened.cols; ++x) ++histogram[row[x]];
    }
    const int total = opened.rows * opened.cols;
    int lo = 0, hi = 255, acc = 0;
    for (int v = 0; v < 256; ++v) {
      acc += histogram[v];
      if (acc >= 0.02 * total) {
        lo = v;
        break;
      }
    }
    acc = 0;
    for (int v = 255; v >= 0; --v) {
      acc += histogram[v];
      if (acc >= 0.02 * total) {
        hi = v;
        break;
      }
    }
    if (hi - lo < 8) continue;  // flat region: no contrast to find cells in
    opened.convertTo(normalized, CV_32F, -1.0 / (hi - lo), static_cast<double>(hi) / (hi - lo) - 0.5);
    cv::min(normalized, 0.5, normalized);
    cv::max(normalized, -0.5, normalized);
    // Double kernel: dark ellipse (positive) in a white ring (negative), zero mean, so a flat area
    // answers 0 and a dark cell in white surroundings answers about 1.
    const double major = work_code;
    const double minor = params_.kernel_aspect * work_code;
    const int half = static_cast<int>(std::ceil(params_.kernel_ring_ratio * major / 2.0)) + 1;
    cv::Mat kernel(2 * half + 1, 2 * half + 1, CV_32F, cv::Scalar(0));
    int inner = 0, ring = 0;
    for (int pass = 0; pass < 2; ++pass) {
      for (int y = -half; y <= half; ++y) {
        for (int x = -half; x <= half; ++x) {
          const double r_inner = std::pow(x / (major / 2.0), 2) + std::pow(y / (minor / 2.0), 2);
          const double r_outer = std::pow(x / (params_.kernel_ring_ratio * major / 2.0), 2) +
                                 std::pow(y / (params_.kernel_ring_ratio * minor / 2.0), 2);
          const bool in_inner = r_inner <= 1.0;
          const bool in_ring = !in_inner && r_outer <= 1.0;
          if (pass == 0) {
            inner += in_inner;
            ring += in_ring;
          } else {
            kernel.at<float>(y + half, x + half) =
                in_inner ? static_cast<float>(1.0 / inner) : in_ring ? static_cast<float>(-1.0 / ring) : 0.0f;
          }
        }
      }
    }
    if (!inner || !ring) continue;
    cv::filter2D(normalized, response, CV_32F, kernel, cv::Point(-1, -1), 0, cv::BORDER_REPLICATE);
    double max_response = 0;
    cv::minMaxLoc(response, nullptr, &max_response);
    if (max_response <= 0.2) continue;  // nothing resembles a dark cell in white surroundings
    const std::vector<Peak> peaks = findPeaks(response, params_.peak_threshold * max_response, params_.max_peaks);
    if (peaks.size() < 9) continue;
    auto to_raw = [&](const cv::Point2d& p) {
      return cv::Point2d((p.x + 0.5) / scale - 0.5 + rect.x, (p.y + 0.5) / scale - 0.5 + rect.y);
    };
    result.peaks_px.clear();
    for (const auto& p : peaks) result.peaks_px.push_back(cv::Point2f(to_raw(p.centre)));
    const double expected_pitch = work_code * pitch_per_code;
    bool got = false;
    Lattice candidate;
    if (params_.use_find_circles_grid) {
      std::vector<cv::Point2f> centres;
      for (const auto& p : peaks) centres.push_back(cv::Point2f(p.centre));
      std::vector<cv::Point2f> grid;
      bool ok = false;
      try {
        ok = cv::findCirclesGrid(centres, cv::Size(3, 3), grid, cv::CALIB_CB_SYMMETRIC_GRID, cv::Ptr<cv::FeatureDetector>());
      } catch (const cv::Exception&) {
        ok = false;
      }
      if (ok && grid.size() == 9) {
        std::vector<cv::Point2d> g(grid.begin(), grid.end());
        candidate = makeHanded(g);
        // Accept only a lattice-like answer (findCirclesGrid can return a skewed set).
        cv::Point2d xa, ya;
        latticeAxes(candidate, &xa, &ya);
        double worst = 0;
        for (int cell = 0; cell < 9; ++cell) {
          const cv::Point ab = cellOffset(cell);
          worst = std::max(worst, cv::norm(candidate[cell] - (candidate[4] + ab.x * xa + ab.y * ya)));
        }
        got = worst <= params_.lattice_tolerance * std::min(cv::norm(xa), cv::norm(ya)) &&
              cv::norm(xa) > 0.4 * expected_pitch && cv::norm(xa) < 2.0 * expected_pitch;
        if (got) result.by_find_circles_grid = true;
      }
    }
    if (!got && params_.lattice_fallback) {
      got = latticeSearch(peaks, expected_pitch, params_.lattice_tolerance, &candidate);
      if (got) result.by_find_circles_grid = false;
    }
    if (got) {
      for (auto& p : candidate) p = to_raw(p);
      lattice = candidate;
      result.code_px = code_px;
      found = true;
      break;
    }
  }
  if (!found) {
    return fail(roi.at_border ? FailureReason::kNodeAtBorder : FailureReason::kNoGrid,
                roi.at_border ? "no 3 x 3 grid; the region of interest is cut by the image border"
                              : "no 3 x 3 grid of cells in the region of interest",
                "grid");
  }

  refineCentres(image, &lattice);
  // The whole grid must lie inside the image with a half-cell margin (else a cell is cut).
  {
    cv::Point2d x_axis, y_axis;
    latticeAxes(lattice, &x_axis, &y_axis);
    const double margin = 0.5 * std::max(cv::norm(x_axis), cv::norm(y_axis));
    for (const auto& p : lattice)
      if (p.x < margin || p.y < margin || p.x > image.cols - 1 - margin || p.y > image.rows - 1 - margin)
        return fail(FailureReason::kNodeAtBorder, "the grid touches the image border", "grid");
  }
  for (int cell = 0; cell < 9; ++cell) result.lattice_px[cell] = cv::Point2f(lattice[cell]);
  result.found = true;
  result.times.push_back({"grid", lap.lapMs()});
  return result;
}

PoseResult PoseEstimator::estimate(const cv::Mat& image, const NodeRoi& roi, const CameraModel& camera,
                                   const CodeReadResult* codes, const NodeGrid* given_grid) {
  PoseResult result;
  Stopwatch lap;
  auto fail = [&](FailureReason reason, const std::string& detail, const char* stage) {
    result.fix = false;
    result.reason = reason;
    result.detail = detail;
    result.times.push_back({stage, lap.lapMs()});
    if (codes && result.accepted_codes.empty() && result.refused_codes.empty()) {
      for (const auto& c : codes->codes) {
        if (c.accepted) result.accepted_codes.push_back(c);
        else result.refused_codes.push_back(c);
      }
    }
    return result;
  };
  NodeGrid own_grid;
  const NodeGrid* grid = given_grid;
  if (!grid) {
    own_grid = findGrid(image, roi, camera);
    grid = &own_grid;
    for (const auto& t : own_grid.times) result.times.push_back(t);
    lap.lapMs();
  }
  result.grid.peaks_px = grid->peaks_px;
  result.grid.by_find_circles_grid = grid->by_find_circles_grid;
  result.grid.code_px = grid->code_px;
  if (!grid->found) {
    result.reason = grid->reason;
    result.detail = grid->detail;
    if (codes)
      for (const auto& c : codes->codes) {
        if (c.accepted) result.accepted_codes.push_back(c);
        else result.refused_codes.push_back(c);
      }
    return result;
  }
  if (!camera.valid()) return fail(FailureReason::kBadCalibration, "no valid camera model", "orientation");
  Lattice lattice;
  for (int cell = 0; cell < 9; ++cell) lattice[cell] = cv::Point2d(grid->lattice_px[cell]);
  const double pitch_per_code = model_.cell_pitch / model_.cell_size;
  (void)pitch_per_code;

  // ---------------------------------------------------------------- orientation
  cv::Point2d x_axis, y_axis;
  latticeAxes(lattice, &x_axis, &y_axis);
  const cv::Point2d lattice_x[4] = {x_axis, y_axis, -x_axis, -y_axis};  // node +x of labeling k
  std::vector<DecodedCode> code_list;
  if (codes) code_list = codes->codes;
  std::map<int, int> code_votes;  // labeling k -> codes supporting it
  const double pitch_px = 0.5 * (cv::norm(x_axis) + cv::norm(y_axis));
  for (auto& code : code_list) {
    if (!code.accepted) continue;
    // The cell the code sits in.
    int nearest = -1;
    double nearest_d = std::numeric_limits<double>::max();
    for (int cell = 0; cell < 9; ++cell) {
      const double d = cv::norm(cv::Point2d(code.centre) - lattice[cell]);
      if (d < nearest_d) {
        nearest_d = d;
        nearest = cell;
      }
    }
    if (nearest_d > 0.35 * pitch_px) {
      code.accepted = false;
      code.refusal = "geometry";
      continue;
    }
    // The labeling its finder L gives: its +x (corner 0 -> 1) and +y (corner 0 -> 3) directions.
    const cv::Point2d code_x = cv::Point2d(code.corners[1] - code.corners[0]);
    const cv::Point2d code_y = cv::Point2d(code.corners[3] - code.corners[0]);
    int best_k = 0;
    double best_score = -10;
    for (int kk = 0; kk < 4; ++kk) {
      const cv::Point2d lx = lattice_x[kk];
      const cv::Point2d ly = lattice_x[(kk + 1) % 4];
      const double score = lx.dot(code_x) / (cv::norm(lx) * cv::norm(code_x) + 1e-12) +
                           ly.dot(code_y) / (cv::norm(ly) * cv::norm(code_y) + 1e-12);
      if (score > best_score) {
        best_score = score;
        best_k = kk;
      }
    }
    // Its cell under that labeling must be the one its payload names.
    const int cell_in_label = offsetCell(latticeToLabel(cellOffset(nearest), best_k));
    if (best_score < 1.2 || cell_in_label != code.cell) {
      code.accepted = false;
      code.refusal = "geometry";
      continue;
    }
    ++code_votes[best_k];
  }
  // Codes disagreeing on the turn are all refused (two readings that do not fit together).
  if (code_votes.size() > 1) {
    for (auto& code : code_list)
      if (code.accepted) {
        code.accepted = false;
        code.refusal = "geometry";
      }
    code_votes.clear();
  }
  long long node_id = CodeReader::resolveAgreement(&code_list);
  for (const auto& code : code_list)
    if (code.accepted) result.accepted_codes.push_back(code);
    else result.refused_codes.push_back(code);
  // A payload is evidence, not proof: libdmtx misreads small symbols into other well-formed ids,
  // which a dense map mostly contains. The id needs min_codes_to_identify agreeing codes; fewer
  // still orient the grid (a misread does not turn the finder L), the id then stays unknown.
  if (node_id >= 0 && static_cast<int>(result.accepted_codes.size()) < params_.min_codes_to_identify) node_id = -1;

  // Corner standard deviations (raw image, grid-aligned windows inside the cells).
  const int corner_cells[4] = {0, 2, 6, 8};  // lattice order
  std::array<double, 4> corner_std{};
  const double corner_half = 0.5 * params_.corner_window * model_.cell_size / model_.cell_pitch;
  for (int i = 0; i < 4; ++i) {
    double s = 0, s2 = 0;
    int n = 0;
    visitCell(image, lattice[corner_cells[i]], x_axis, y_axis, corner_half, [&](int, int, unsigned char v) {
      s += v;
      s2 += static_cast<double>(v) * v;
      ++n;
    });
    corner_std[i] = n > 1 ? std::sqrt(std::max(0.0, (s2 - s * s / n) / (n - 1))) : 0.0;
  }
  // The labeling that puts lattice corner i into cell 0.
  auto labelForCorner = [&](int i) {
    for (int kk = 0; kk < 4; ++kk)
      if (offsetCell(latticeToLabel(cellOffset(corner_cells[i]), kk)) == 0) return kk;
    return 0;
  };
  int order[4] = {0, 1, 2, 3};
  std::sort(order, order + 4, [&](int a, int b) { return corner_std[a] < corner_std[b]; });
  const double corner_ratio = corner_std[order[1]] > 0 ? corner_std[order[0]] / corner_std[order[1]] : 1.0;
  int chosen_k;
  if (!code_votes.empty()) {
    chosen_k = code_votes.begin()->first;
    result.oriented_by = OrientationSource::kCode;
    result.candidate_margin = static_cast<float>(code_votes.begin()->second + 1);
  } else {
    chosen_k = labelForCorner(order[0]);
    result.oriented_by = corner_ratio < params_.corner_std_ratio ? OrientationSource::kCorner
                                                                 : OrientationSource::kAmbiguous;
    result.candidate_margin = static_cast<float>(corner_ratio > 0 ? 1.0 / corner_ratio : 1.0);
  }
  if (node_id >= 0) {
    result.node_id = node_id;
    result.identified_by = IdentificationSource::kDecoded;
  }
  // Corner std-devs in the chosen cell order 0, 2, 6, 8.
  for (int i = 0; i < 4; ++i) {
    const int lattice_cell = offsetCell(labelToLattice(cellOffset(corner_cells[i]), chosen_k));
    for (int j = 0; j < 4; ++j)
      if (corner_cells[j] == lattice_cell) result.grid.corner_std[i] = static_cast<float>(corner_std[j]);
  }
  result.times.push_back({"orientation", lap.lapMs()});

  // ---------------------------------------------------------------- pose
  std::vector<cv::Point3d> object_points(9);
  std::vector<cv::Point2d> image_points(9);
  for (int cell = 0; cell < 9; ++cell) {  // lattice labeling
    const auto xy = model_.cellCentre(cell);
    object_points[cell] = cv::Point3d(xy[0], xy[1], 0.0);
    image_points[cell] = lattice[cell];
  }
  const std::vector<cv::Point2d> normalized_points = camera.undistortToNormalized(image_points);
  std::vector<cv::Mat> rvecs, tvecs;
  try {
    cv::solvePnPGeneric(object_points, normalized_points, cv::Matx33d::eye(), cv::noArray(), rvecs, tvecs, false,
                        cv::SOLVEPNP_IPPE);
  } catch (const cv::Exception& e) {
    return fail(FailureReason::kBadGeometry, std::string("PnP failed: ") + e.what(), "pnp");
  }
  struct Solution {
    cv::Vec3d rvec, tvec;
    double rms;
    bool plausible;
  };
  std::vector<Solution> solutions;
  const cv::Vec3d prior = cv::normalize(params_.floor_normal_in_camera);
  for (std::size_t i = 0; i < rvecs.size(); ++i) {
    Solution s;
    s.rvec = cv::Vec3d(rvecs[i]);
    s.tvec = cv::Vec3d(tvecs[i]);
    // Levenberg-Marquardt in raw pixels, through the distortion model.
    cv::solvePnPRefineLM(object_points, image_points, camera.cameraMatrix(), camera.distortion(), s.rvec, s.tvec);
    std::vector<cv::Point2d> projected;
    cv::projectPoints(object_points, s.rvec, s.tvec, camera.cameraMatrix(), camera.distortion(), projected);
    double sum = 0;
    for (int j = 0; j < 9; ++j) sum += std::pow(cv::norm(projected[j] - image_points[j]), 2);
    s.rms = std::sqrt(sum / 9);
    cv::Matx33d r;
    cv::Rodrigues(s.rvec, r);
    const cv::Vec3d normal(r(0, 2), r(1, 2), r(2, 2));
    // The node's face must look at the camera and lie in front of it.
    s.plausible = normal.dot(s.tvec) < 0 && s.tvec[2] > 0;
    solutions.push_back(s);
  }
  std::sort(solutions.begin(), solutions.end(), [](const Solution& a, const Solution& b) {
    if (a.plausible != b.plausible) return a.plausible;
    return a.rms < b.rms;
  });
  if (solutions.empty() || !solutions[0].plausible)
    return fail(FailureReason::kBadGeometry, "no PnP solution with the node in front of the camera", "pnp");
  std::size_t chosen = 0;
  if (solutions.size() > 1 && solutions[1].plausible) {
    const double ratio = solutions[1].rms / std::max(1e-9, solutions[0].rms);
    result.flip_error_ratio = static_cast<float>(ratio);
    if (ratio < params_.flip_error_ratio && params_.use_normal_prior) {
      auto prior_angle = [&](const Solution& s) {
        cv::Matx33d r;
        cv::Rodrigues(s.rvec, r);
        return std::acos(std::max(-1.0, std::min(1.0, cv::Vec3d(r(0, 2), r(1, 2), r(2, 2)).dot(prior))));
      };
      // The prior decides only when it tells the two apart (not, e.g., when the camera looks
      // straight down and both normals are equally far from it).
      const double a0 = prior_angle(solutions[0]), a1 = prior_angle(solutions[1]);
      if (a1 + params_.normal_prior_min_difference_rad < a0) chosen = 1;
    }
    if (chosen == 1) result.flip_error_ratio = static_cast<float>(1.0 / ratio);
  }
  const Solution& best = solutions[chosen];
  result.reprojection_error_px = static_cast<float>(best.rms);
  if (best.rms > params_.max_rms_px) {
    std::ostringstream why;
    why << "reprojection RMS " << best.rms << " px > max_rms_px " << params_.max_rms_px;
    return fail(FailureReason::kBadGeometry, why.str(), "pnp");
  }
  if (best.tvec[2] < params_.min_depth_m || cv::norm(best.tvec) > params_.max_depth_m) {
    std::ostringstream why;
    why << "node at " << cv::norm(best.tvec) << " m, outside [" << params_.min_depth_m << ", " << params_.max_depth_m
        << "] m";
    return fail(FailureReason::kBadGeometry, why.str(), "pnp");
  }
  // Covariance: Gauss-Newton (J^T J)^-1 sigma^2 from the residuals, plus the propagated
  // calibration uncertainty, in (rvec, tvec), then mapped to the camera's pose in the node frame.
  cv::Mat jacobian;
  std::vector<cv::Point2d> projected;
  cv::projectPoints(object_points, best.rvec, best.tvec, camera.cameraMatrix(), camera.distortion(), projected,
                    jacobian);
  // Columns: rvec(3), tvec(3), f(2), c(2), distortion.
  cv::Mat j_pose = jacobian.colRange(0, 6).clone();
  cv::Mat j_cal = jacobian.colRange(6, 10).clone();
  const double dof = 2.0 * 9 - 6;
  const double sigma2 = std::max(params_.min_pixel_sigma_px * params_.min_pixel_sigma_px,
                                 best.rms * best.rms * 9.0 / dof);
  cv::Mat jtj_inv = (j_pose.t() * j_pose).inv(cv::DECOMP_SVD);
  cv::Mat cov_params = sigma2 * jtj_inv;
  cv::Mat cal_cov = cv::Mat::zeros(4, 4, CV_64F);
  cal_cov.at<double>(0, 0) = std::pow(params_.focal_length_sigma * camera.fx(), 2);
  cal_cov.at<double>(1, 1) = std::pow(params_.focal_length_sigma * camera.fy(), 2);
  cal_cov.at<double>(2, 2) = cal_cov.at<double>(3, 3) = std::pow(params_.principal_point_sigma_px, 2);
  cv::Mat sensitivity = jtj_inv * j_pose.t() * j_cal;  // d(params) / d(calibration)
  cov_params += sensitivity * cal_cov * sensitivity.t();

  const Pose node_in_camera = Pose::fromRvecTvec(best.rvec, best.tvec);
  const Pose camera_in_lattice = node_in_camera.inverse();
  // Numerical Jacobian of (camera position, small rotation in the node frame) w.r.t. (rvec, tvec).
  cv::Mat j_out(6, 6, CV_64F);
  for (int p = 0; p < 6; ++p) {
    const double eps = 1e-6;
    cv::Vec3d rv = best.rvec, tv = best.tvec;
    if (p < 3) rv[p] += eps;
    else tv[p - 3] += eps;
    const Pose perturbed = Pose::fromRvecTvec(rv, tv).inverse();
    const cv::Vec3d dp = (perturbed.translation - camera_in_lattice.translation) / eps;
    // Small rotation from the skew-symmetric part (cv::Rodrigues returns 0 below 1e-5 rad).
    const cv::Matx33d delta = perturbed.rotation * camera_in_lattice.rotation.t();
    cv::Vec3d dr(0.5 * (delta(2, 1) - delta(1, 2)), 0.5 * (delta(0, 2) - delta(2, 0)), 0.5 * (delta(1, 0) - delta(0, 1)));
    dr /= eps;
    for (int q = 0; q < 3; ++q) {
      j_out.at<double>(q, p) = dp[q];
      j_out.at<double>(q + 3, p) = dr[q];
    }
  }
  cv::Mat cov_lattice = j_out * cov_params * j_out.t();
  // Into the chosen labeling's node frame (turned about z): rotate both the position and the
  // rotation blocks.
  const Pose turn = Pose::rotationZ(-chosen_k * kPi / 2.0);  // lattice frame -> chosen node frame
  cv::Mat rot6 = cv::Mat::zeros(6, 6, CV_64F);
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) rot6.at<double>(a, b) = rot6.at<double>(a + 3, b + 3) = turn.rotation(a, b);
  cv::Mat cov_node = rot6 * cov_lattice * rot6.t();
  for (int a = 0; a < 6; ++a)
    for (int b = 0; b < 6; ++b) result.covariance(a, b) = 0.5 * (cov_node.at<double>(a, b) + cov_node.at<double>(b, a));

  // The four candidates, chosen first: candidate i is labeling chosen_k + i.
  const GroundNode* node = node_id >= 0 && node_map_ ? node_map_->find(node_id) : nullptr;
  Pose map_from_node;
  if (node) {
    map_from_node = Pose::rotationZ(node->yaw);
    map_from_node.translation = cv::Vec3d(node->x, node->y, node_map_->floorHeight());
  }
  for (int i = 0; i < 4; ++i) {
    const int kk = (chosen_k + i) % 4;
    // Labeling kk's node frame has its +x along the lattice's rot^kk(+x): lattice = Rz(kk*90) * node.
    const Pose camera_in_node = Pose::rotationZ(-kk * kPi / 2.0) * camera_in_lattice;
    result.camera_in_node.push_back(camera_in_node);
    if (node) result.camera_in_map.push_back(map_from_node * camera_in_node);
  }
  for (int cell = 0; cell < 9; ++cell)
    result.image_points[cell] = cv::Point2f(lattice[offsetCell(labelToLattice(cellOffset(cell), chosen_k))]);
  result.fix = true;
  result.times.push_back({"pnp", lap.lapMs()});
  return result;
}

}  // namespace ground_node_localization
