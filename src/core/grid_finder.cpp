#include "ground_node_localization/grid_finder.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <sstream>
#include <stdexcept>
#include <vector>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "grid_geometry.h"

namespace ground_node_localization {

using namespace grid_geometry;

namespace {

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


}  // namespace

std::string GridFinderParams::validate() const {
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
  check(oblique_stretch >= 1.0 && oblique_stretch <= 4.0, "oblique_stretch", oblique_stretch, "in [1, 4]");
  check(edge_weight >= 0.0 && edge_weight <= 2.0, "edge_weight", edge_weight, "in [0, 2]");
  check(margin_paper_ratio >= 0.0 && margin_paper_ratio <= 1.0, "margin_paper_ratio", margin_paper_ratio, "in [0, 1]");
  check(blur_fit_min_pitches >= 0.0 && blur_fit_min_pitches <= 10.0, "blur_fit_min_pitches", blur_fit_min_pitches,
        "in [0, 10]");
  check(verify_smear_share >= 0.0 && verify_smear_share <= 1.0, "verify_smear_share", verify_smear_share, "in [0, 1]");
  check(blur_fit_iterations >= 1 && blur_fit_iterations <= 50, "blur_fit_iterations", blur_fit_iterations, "in [1, 50]");
  check(blur_fit_min_r2 >= 0.0 && blur_fit_min_r2 <= 1.0, "blur_fit_min_r2", blur_fit_min_r2, "in [0, 1]");
  check(blur_fit_outlier_sigmas >= 0.0 && blur_fit_outlier_sigmas <= 20.0, "blur_fit_outlier_sigmas",
        blur_fit_outlier_sigmas, "in [0, 20]");
  check(blur_fit_min_inlier_share >= 0.0 && blur_fit_min_inlier_share <= 1.0, "blur_fit_min_inlier_share",
        blur_fit_min_inlier_share, "in [0, 1]");
  check(blur_fit_max_side_shift >= 0.0 && blur_fit_max_side_shift <= 2.0, "blur_fit_max_side_shift",
        blur_fit_max_side_shift, "in [0, 2]");
  check(solid_tiebreak_ratio >= 0.0 && solid_tiebreak_ratio <= 1.0, "solid_tiebreak_ratio", solid_tiebreak_ratio,
        "in [0, 1]");
  check(occluded_cell_asymmetry >= 0.0 && occluded_cell_asymmetry <= 1.0, "occluded_cell_asymmetry",
        occluded_cell_asymmetry, "in [0, 1]");
  check(blur_fit_sigma_px >= 0.1 && blur_fit_sigma_px <= 20.0, "blur_fit_sigma_px", blur_fit_sigma_px, "in [0.1, 20]");
  check(blur_fit_sigma_per_blur >= 0.0 && blur_fit_sigma_per_blur <= 1.0, "blur_fit_sigma_per_blur",
        blur_fit_sigma_per_blur, "in [0, 1]");
  return why.str();
}

GridFinder::GridFinder(const NodeModel& model, const GridFinderParams& params) : model_(model), params_(params) {
  const std::string error = params.validate();
  if (!error.empty()) throw std::invalid_argument("GridFinder: " + error);
}

void GridFinder::refineCentres(const cv::Mat& image, std::array<cv::Point2d, 9>* lattice_points) const {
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

// The cells' matched-filter response in `view` resized so that a code spans work_code_px: opened (the
// codes' light modules vanish, each cell one dark blob), rescaled to +0.5 (black) .. -0.5 (white),
// correlated with the double kernel, smeared along `blur_px` (raw pixels; zero: none) when the motion
// blur is known. False when the view is too small or flat.
bool GridFinder::cellResponse(const cv::Mat& view, double code_px, const cv::Vec2d& blur_px, cv::Mat* response,
                              double* scale_out) const {
  cv::Mat small, opened, normalized;
  const double scale = std::min(1.0, params_.work_code_px / code_px);
  *scale_out = scale;
  const double work_code = code_px * scale;
  cv::resize(view, small, cv::Size(), scale, scale, scale < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
  if (small.cols < 8 || small.rows < 8) return false;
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
  if (hi - lo < 8) return false;  // flat region: no contrast to find cells in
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
  if (!inner || !ring) return false;
  const double blur_work = cv::norm(blur_px) * scale;
  if (blur_work >= 1.5) {
    // The kernel smeared by the blur: a box along the travel, as the exposure smears a cell.
    const int length = static_cast<int>(std::ceil(blur_work));
    cv::Mat line(2 * length + 1, 2 * length + 1, CV_32F, cv::Scalar(0));
    const cv::Point2d dir = cv::Point2d(blur_px[0], blur_px[1]) * (1.0 / cv::norm(blur_px));
    const cv::Point2d mid(length, length);
    cv::line(line, cv::Point(mid - dir * (blur_work / 2)), cv::Point(mid + dir * (blur_work / 2)), cv::Scalar(1.0), 1,
             cv::LINE_8);
    line /= std::max(1e-9, cv::sum(line)[0]);
    // Padded first, so that no weight leaves it: the smeared kernel keeps its zero sum.
    cv::Mat padded, smeared;
    cv::copyMakeBorder(kernel, padded, length, length, length, length, cv::BORDER_CONSTANT, cv::Scalar(0));
    cv::filter2D(padded, smeared, CV_32F, line, cv::Point(-1, -1), 0, cv::BORDER_CONSTANT);
    kernel = smeared;
  }
  cv::filter2D(normalized, *response, CV_32F, kernel, cv::Point(-1, -1), 0, cv::BORDER_REPLICATE);
  return true;
}

NodeGrid GridFinder::find(const cv::Mat& image, const NodeRoi& roi, const CameraModel& camera) const {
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
  Lattice lattice;
  bool found = false;
  cv::Mat response;
  // A node seen at a slant (far, or the torso pitched forward while crouching) is foreshortened along
  // the image's vertical, the floor's depth direction for a down- and backward-looking camera: its
  // cells are flat ellipses and its lattice is squashed. When nothing is found upright, the region is
  // stretched vertically by oblique_stretch and searched once more, so that the cells are round
  // again (2.5 makes slants of 0.25 - 0.55, which the upright kernel misses, 0.6 - 1.4); the lattice
  // found is mapped back to raw pixels.
  cv::Mat stretched;
  const int passes = params_.oblique_stretch > 1.0 ? 2 : 1;
  for (int pass = 0; pass < passes && !found; ++pass) {
    const double stretch = pass == 0 ? 1.0 : params_.oblique_stretch;
    const cv::Mat* searched = &view;
    if (stretch > 1.0) {
      cv::resize(view, stretched, cv::Size(), 1.0, stretch, cv::INTER_LINEAR);
      searched = &stretched;
    }
    // The code's mean side grows by sqrt(stretch) in the stretched view (its width stays, its height grows).
    const double code_estimate_here = code_estimate * std::sqrt(stretch);
    // Hypotheses: the estimate first, then alternately smaller and larger by a factor 1.3 (one
    // hypothesis covers about +/-15 % of code size: the kernel and the lattice tolerance absorb it).
    // The stretched pass tries the three sizes nearest the estimate only: it runs on frames where
    // nothing was found, whose time is the tail of the frame time.
    const int hypothesis_count = pass == 0 ? params_.code_size_hypotheses : std::min(3, params_.code_size_hypotheses);
    std::vector<double> hypotheses;
    for (int i = 0; static_cast<int>(hypotheses.size()) < hypothesis_count && i < 16; ++i) {
      const int step = (i + 1) / 2;
      const double factor = std::pow(1.3, i % 2 ? -step : step);
      const double h = code_estimate_here * factor;
      if (h >= 0.8 * code_lo * std::sqrt(stretch) && h <= 1.2 * code_hi * std::sqrt(stretch)) hypotheses.push_back(h);
    }
    if (hypotheses.empty())
      hypotheses.push_back(std::sqrt(stretch) * std::min(code_hi, std::max(code_lo, code_estimate)));

    for (double code_px : hypotheses) {
      double scale = 1.0;
      if (!cellResponse(*searched, code_px, cv::Vec2d(0, 0), &response, &scale)) continue;
      const double work_code = code_px * scale;
      double max_response = 0;
      cv::minMaxLoc(response, nullptr, &max_response);
      if (max_response <= 0.2) continue;  // nothing resembles a dark cell in white surroundings
      const std::vector<Peak> peaks = findPeaks(response, params_.peak_threshold * max_response, params_.max_peaks);
      if (peaks.size() < 9) continue;
      auto to_raw = [&](const cv::Point2d& p) {
        return cv::Point2d((p.x + 0.5) / scale - 0.5 + rect.x, (p.y + 0.5) / (scale * stretch) - 0.5 + rect.y);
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
        result.code_px = code_px / std::sqrt(stretch);
        found = true;
        break;
      }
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

NodeGrid GridFinder::verify(const cv::Mat& image, const GridPrediction& prediction, const CameraModel& camera) const {
  NodeGrid result;
  result.labelled = true;
  result.cell_found.fill(false);
  Stopwatch lap;
  auto fail = [&](FailureReason reason, const std::string& detail) {
    result.found = false;
    result.reason = reason;
    result.detail = detail;
    result.times.push_back({"verify", lap.lapMs()});
    return result;
  };
  if (image.empty() || image.type() != CV_8UC1) return fail(FailureReason::kBadImage, "need mono8");
  if (!camera.valid()) return fail(FailureReason::kBadCalibration, "no valid camera model");
  if (!(prediction.code_px > 1.0) || !std::isfinite(prediction.code_px))
    return fail(FailureReason::kNoGrid, "no usable predicted code size");
  for (const auto& c : prediction.cells_px)
    if (!std::isfinite(c.x) || !std::isfinite(c.y)) return fail(FailureReason::kNoGrid, "predicted cells not finite");
  const cv::Rect rect = clipToImage(prediction.window, image.size());
  if (rect.width < 8 || rect.height < 8) return fail(FailureReason::kNodeAtBorder, "the predicted window is outside the image");

  // The predicted pitch (raw pixels) and the cells the image can show whole.
  std::array<cv::Point2d, 9> seed;
  for (int k = 0; k < 9; ++k) seed[k] = cv::Point2d(prediction.cells_px[k]);
  const double pitch_raw = 0.25 * (cv::norm(seed[3] - seed[4]) + cv::norm(seed[5] - seed[4]) + cv::norm(seed[1] - seed[4]) +
                                   cv::norm(seed[7] - seed[4]));
  const double margin = kCellInViewMarginCodes * prediction.code_px;
  auto inView = [&](const cv::Point2d& p, double m) {
    return p.x >= m && p.y >= m && p.x <= image.cols - 1 - m && p.y <= image.rows - 1 - m;
  };
  // Which cells the image shows depends on where the lattice lies: within the search's reach (up to a
  // pitch) of the border it may be a row more than at the predicted place (a node entering the view
  // after a gap, the prediction a row off at two sigmas). When too few cells are in view where predicted,
  // the search scores every cell it may show (off the window a cell answers nothing), and the cells in
  // view are those at the best shift. Not otherwise: a cut row scored beside the visible ones makes the
  // lattice a pitch inwards fit about as well (measured: partial fixes lost on the backward walk).
  const double reach = std::min(std::max(0.0, prediction.search_radius_px), pitch_raw);
  std::array<bool, 9> visible{}, scored{};
  int visible_count = 0, scored_count = 0;
  bool border_band = false;
  for (int k = 0; k < 9; ++k) {
    visible[k] = inView(seed[k], margin);
    scored[k] = inView(seed[k], margin - reach);
    border_band = border_band || scored[k] != inView(seed[k], margin + reach);
    visible_count += visible[k];
    scored_count += scored[k];
  }
  const int min_cells = std::max(4, std::min(9, prediction.min_cells));
  border_band = border_band && visible_count < min_cells;
  if (!border_band) scored = visible, scored_count = visible_count;
  if (scored_count < min_cells)
    return fail(FailureReason::kNodeAtBorder, std::to_string(visible_count) + " of the 9 cells are in view (" +
                                                  std::to_string(scored_count) + " within the search), " +
                                                  std::to_string(min_cells) + " needed");

  cv::Mat response;
  double scale = 1.0;
  if (!cellResponse(image(rect), prediction.code_px, prediction.blur_px * params_.verify_smear_share, &response, &scale))
    return fail(FailureReason::kNoGrid, "the predicted window is flat (no contrast)");
  std::array<cv::Point2d, 9> q;
  for (int k = 0; k < 9; ++k)
    q[k] = cv::Point2d((seed[k].x - rect.x + 0.5) * scale - 0.5, (seed[k].y - rect.y + 0.5) * scale - 0.5);
  auto toRaw = [&](double x, double y) {  // work pixels -> raw pixels
    return cv::Point2d((x + 0.5) / scale - 0.5 + rect.x, (y + 0.5) / scale - 0.5 + rect.y);
  };
  auto sample = [&](double x, double y) {
    const int ix = static_cast<int>(std::lround(x)), iy = static_cast<int>(std::lround(y));
    if (ix < 0 || iy < 0 || ix >= response.cols || iy >= response.rows) return 0.0f;
    return response.at<float>(iy, ix);
  };
  // The lattice shifted over the search disc: the shift whose visible cells answer most.
  const double pitch_work = pitch_raw * scale;
  const int radius = static_cast<int>(std::ceil(std::min(std::max(1.0, prediction.search_radius_px * scale),
                                                         static_cast<double>(std::max(response.cols, response.rows)))));
  struct Shift {
    int dx, dy;
    double score;
  };
  std::vector<Shift> shifts;
  shifts.reserve(static_cast<std::size_t>((2 * radius + 1) * (2 * radius + 1)));
  Shift best{0, 0, -1e9};
  // The white paper between neighbouring cells (their midpoints) answers negatively at the true place,
  // and positively where a shifted lattice puts a cell or the dark floor: it sharpens the score.
  std::vector<cv::Point2d> gaps;
  // The sticker's edge, past each outer visible cell: its white margin (midway between the cell's edge
  // and the sticker's), and one pitch out the floor past the edge, where no cell answers. A lattice one
  // pitch off puts the one on the floor and the other on real cells (or on an occluder's edge).
  const double margin_pitches =
      (0.5 * (model_.cell_pitch + 0.5 * model_.cell_size + 0.5 * model_.sticker_size) - model_.cell_pitch) /
      model_.cell_pitch;
  const bool has_margin = 0.5 * model_.sticker_size > model_.cell_pitch + 0.5 * model_.cell_size;
  std::vector<cv::Point2d> outside, margins;
  bool edge_tiebreak = false;  // see the rivals below
  auto buildPoints = [&](const std::array<bool, 9>& cells, int count) {
    gaps.clear(), outside.clear(), margins.clear();
    edge_tiebreak = params_.margin_paper_ratio > 0 && count < 9;
    for (int k = 0; k < 9; ++k) {
      const int r = k / 3, c = k % 3;
      if (c < 2 && cells[k] && cells[k + 1]) gaps.push_back(0.5 * (q[k] + q[k + 1]));
      if (r < 2 && cells[k] && cells[k + 3]) gaps.push_back(0.5 * (q[k] + q[k + 3]));
    }
    for (int k = 0; k < 9 && (params_.edge_weight > 0 || edge_tiebreak); ++k) {
      if (!cells[k]) continue;
      const int r = k / 3, c = k % 3;
      std::vector<cv::Point2d> outwards;  // one pitch outwards from cell k
      if (r == 0) outwards.push_back(q[k] - q[k + 3]);
      if (r == 2) outwards.push_back(q[k] - q[k - 3]);
      if (c == 0) outwards.push_back(q[k] - q[k + 1]);
      if (c == 2) outwards.push_back(q[k] - q[k - 1]);
      for (const cv::Point2d& out : outwards) {
        outside.push_back(q[k] + out);
        if (has_margin) margins.push_back(q[k] + margin_pitches * out);
      }
    }
  };
  buildPoints(scored, scored_count);
  auto cellScore = [&](int dx, int dy) {
    double score = 0.0;
    for (int k = 0; k < 9; ++k)
      if (scored[k]) score += sample(q[k].x + dx, q[k].y + dy);
    return score;
  };
  auto gapScore = [&](int dx, int dy) {
    double score = 0.0;
    for (const cv::Point2d& g : gaps) score -= sample(g.x + dx, g.y + dy);
    if (params_.edge_weight <= 0) return score;
    // The margin scores as a gap (white paper); past it only a cell-like answer counts against: the
    // floor's own texture answers either way.
    for (const cv::Point2d& m : margins) score -= params_.edge_weight * sample(m.x + dx, m.y + dy);
    for (const cv::Point2d& o : outside) score -= params_.edge_weight * std::max(0.0f, sample(o.x + dx, o.y + dy));
    return score;
  };
  for (int dy = -radius; dy <= radius; ++dy)
    for (int dx = -radius; dx <= radius; ++dx) {
      if (dx * dx + dy * dy > radius * radius) continue;
      shifts.push_back({dx, dy, cellScore(dx, dy) + gapScore(dx, dy)});
      if (shifts.back().score > best.score) best = shifts.back();
    }
  // The cells worth measuring where the lattice fits: a cell may lie a few pixels further in than the
  // shift says (the response of a cell at the border leans outwards), so the test is lenient here; a
  // measured cell counts only when its refined code lies whole in the image (below).
  const double candidate_margin = kCellCandidateMarginCodes * prediction.code_px;
  std::array<bool, 9> candidate{};
  auto countCandidates = [&](const Shift& at) {
    int count = 0;
    for (int k = 0; k < 9; ++k) {
      candidate[k] = inView(toRaw(q[k].x + at.dx, q[k].y + at.dy), candidate_margin);
      count += candidate[k];
    }
    return count;
  };
  if (border_band) {  // the cells in view where the search put the lattice
    visible_count = 0;
    for (int k = 0; k < 9; ++k) {
      visible[k] = inView(toRaw(q[k].x + best.dx, q[k].y + best.dy), margin);
      visible_count += visible[k];
    }
    const int candidate_count = countCandidates(best);
    if (candidate_count < min_cells)
      return fail(FailureReason::kNodeAtBorder, std::to_string(candidate_count) + " of the 9 cells are in view where "
                                                    "the lattice fits best, " + std::to_string(min_cells) + " needed");
    if (visible_count == 0) visible = candidate, visible_count = candidate_count;
    buildPoints(visible, visible_count);
  }
  auto cellResponses = [&](int dx, int dy) {
    std::vector<double> r;
    for (int k = 0; k < 9; ++k)
      if (visible[k]) r.push_back(sample(q[k].x + dx, q[k].y + dy));
    return r;
  };
  const std::vector<double> best_cells = cellResponses(best.dx, best.dy);
  const double mean_response = std::accumulate(best_cells.begin(), best_cells.end(), 0.0) / visible_count;
  if (mean_response < 0.1)
    return fail(FailureReason::kNoGrid, "no lattice of cells near the prediction (mean response " +
                                            std::to_string(mean_response) + ")");
  // A periodic grid also answers one pitch off (six of nine cells dark, three on white paper): every
  // shift half a pitch or more from the best must show fewer dark cells than the best does.
  std::vector<double> sorted = best_cells;
  std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
  const double dark = std::max(0.08, 0.4 * sorted[sorted.size() / 2]);  // a cell's response, dark enough
  auto darkCells = [&](const std::vector<double>& r) {
    return static_cast<int>(std::count_if(r.begin(), r.end(), [&](double v) { return v >= dark; }));
  };
  int best_dark = darkCells(best_cells);
  std::sort(shifts.begin(), shifts.end(), [](const Shift& a, const Shift& b) { return a.score > b.score; });
  // The prediction's own preference, in sigmas (work pixels).
  const double sigma_work = std::max(1.0, prediction.centre_sigma_px * scale);
  auto sigmasOf = [&](const Shift& sh) { return std::hypot(sh.dx, sh.dy) / sigma_work; };
  double best_sigmas = sigmasOf(best);
  // Shifts half a pitch or more from `of` that fit about as well (of the best 8 such by score; with
  // `skip_ruled_out`, those the prediction rules out do not count among the 8).
  auto rivalsOf = [&](const Shift& of, double of_sigmas, int of_dark, bool skip_ruled_out) {
    std::vector<Shift> out;
    int far_checked = 0;
    for (const Shift& sh : shifts) {
      if (std::hypot(sh.dx - of.dx, sh.dy - of.dy) < 0.5 * pitch_work) continue;
      if (sh.score < 0.6 * of.score) break;
      const bool ruled_out = sigmasOf(sh) > of_sigmas + 2.0;  // the prediction rules it out
      if (ruled_out && skip_ruled_out) continue;
      if (++far_checked > 8) break;
      if (ruled_out) continue;
      if ((darkCells(cellResponses(sh.dx, sh.dy)) >= of_dark && sh.score > 0.8 * of.score) || sh.score > 0.9 * of.score)
        out.push_back(sh);
    }
    return out;
  };
  std::vector<Shift> rivals = rivalsOf(best, best_sigmas, best_dark, false);
  // The prediction rules out the best itself when a rival lies more than 2 sigma nearer to it (as it rules
  // out a rival more than 2 sigma further): a lattice at the search disc's edge, on a smeared node under
  // an occluder, answered more than the true one near the prediction (the occluded mixed walk, 3.7 s).
  // The nearer rival is then the best, with its own rivals.
  const Shift* nearer = nullptr;
  for (const Shift& r : rivals)
    if (sigmasOf(r) < best_sigmas - 2.0 && (!nearer || r.score > nearer->score)) nearer = &r;
  if (nearer) {
    best = *nearer;
    best_sigmas = sigmasOf(best);
    best_dark = darkCells(cellResponses(best.dx, best.dy));
    rivals = rivalsOf(best, best_sigmas, best_dark, true);
  }
  // The raw image's mean grey in a box of half-size `box` around a raw point; -1 when less than about
  // half of it lies in the image.
  auto meanGrey = [&](const cv::Point2d& raw, int box) {
    const int x = static_cast<int>(std::lround(raw.x)), y = static_cast<int>(std::lround(raw.y));
    const cv::Rect r = cv::Rect(x - box, y - box, 2 * box + 1, 2 * box + 1) & cv::Rect(0, 0, image.cols, image.rows);
    return r.width > box && r.height > box ? cv::mean(image(r))[0] : -1.0;
  };
  if (!rivals.empty()) {
    // A node cut by the border shows a row or column fewer, and a lattice one pitch off fits about as
    // well: towards the border it takes the cut row's remains for cells, inwards the floor past the
    // sticker (darker than paper, it answers like a cell). The sticker's edge tells them apart: past the
    // true outer cells a white margin, then one pitch out no cell. Only a tiebreak: a lattice is taken
    // when it alone shows that edge; otherwise the frame gives no fix. Not on whole nodes: over an
    // occluder (a shoe, a pallet's edge) the true lattice's margin can be covered while a lattice a pitch
    // off shows paper (measured: 6-cell fixes 3 - 4 cm off on the fast walk with --occluders when this
    // ran on whole nodes too).
    int passing = -1;
    bool unique = edge_tiebreak;
    if (unique) {
      const int box = std::max(1, static_cast<int>(std::lround(0.1 * prediction.code_px)));
      auto grey = [&](const cv::Point2d& work, const Shift& at) {  // raw grey around a work point
        return meanGrey(toRaw(work.x + at.dx, work.y + at.dy), box);
      };
      std::vector<Shift> candidates{best};
      candidates.insert(candidates.end(), rivals.begin(), rivals.end());
      double paper = 0.0;  // the paper's grey: the brightest of the candidates' median gaps
      for (const Shift& c : candidates) {
        std::vector<double> g;
        for (const cv::Point2d& p : gaps)
          if (const double v = grey(p, c); v >= 0) g.push_back(v);
        if (g.empty()) continue;
        std::nth_element(g.begin(), g.begin() + g.size() / 2, g.end());
        paper = std::max(paper, g[g.size() / 2]);
      }
      unique = paper > 0;
      for (std::size_t i = 0; i < candidates.size() && unique; ++i) {
        double sum = 0.0;  // the margin's mean grey, a share of the paper's
        int n = 0;
        for (const cv::Point2d& m : margins)
          if (const double v = grey(m, candidates[i]); v >= 0) sum += std::min(1.0, v / paper), ++n;
        if (n < 2 || sum / n < params_.margin_paper_ratio) continue;
        // ... and one pitch past them no cell: a lattice a pitch towards the border has real cells there.
        if (std::any_of(outside.begin(), outside.end(), [&](const cv::Point2d& o) {
              return sample(o.x + candidates[i].dx, o.y + candidates[i].dy) >= dark;
            }))
          continue;
        if (passing < 0)
          passing = static_cast<int>(i);
        else if (std::hypot(candidates[i].dx - candidates[passing].dx, candidates[i].dy - candidates[passing].dy) >=
                 0.5 * pitch_work)
          unique = false;
      }
      if (passing >= 0 && unique) best = candidates[static_cast<std::size_t>(passing)];
    }
    // The solid cell 0, where the edge does not tell (a node under an occluder, a smeared one): the
    // lattice whose own cell 0 is clearly the darkest of its places that answer as cells is taken, if it
    // alone is (solid_tiebreak_ratio). A lattice a pitch off has the solid square on its cell 1, 3 or 4,
    // or outside it. The same darkness test refuses a verified lattice afterwards (PoseEstimator's
    // solid_cell_ratio); this one only picks among lattices that fit about equally.
    if ((passing < 0 || !unique) && params_.solid_tiebreak_ratio > 0) {
      std::vector<Shift> candidates{best};
      candidates.insert(candidates.end(), rivals.begin(), rivals.end());
      const int half = std::max(1, static_cast<int>(std::lround(0.3 * prediction.code_px)));
      // Each candidate's cell 0: in view, the darkness of its place (the paper's grey, the median at the
      // gaps, minus the place's mean grey), and whether it is clearly the darkest of the candidate's
      // places that answer as cells.
      struct CellZero {
        bool in_view = false, clearly_darkest = false;
        double darkness = 0.0;  // of its place, whether it answers as a cell or not
      };
      auto cellZero = [&](const Shift& at) {
        CellZero out;
        std::vector<double> paper;
        for (const cv::Point2d& g : gaps)
          if (const double v = meanGrey(toRaw(g.x + at.dx, g.y + at.dy), 1); v >= 0) paper.push_back(v);
        if (paper.size() < 2) return out;
        std::nth_element(paper.begin(), paper.begin() + paper.size() / 2, paper.end());
        const double white = paper[paper.size() / 2];
        int darkest = -1;
        double most = -1e9, next = -1e9;
        for (int k = 0; k < 9; ++k) {
          const cv::Point2d raw = toRaw(q[k].x + at.dx, q[k].y + at.dy);
          const double v = inView(raw, margin) ? meanGrey(raw, half) : -1.0;
          if (v < 0) continue;
          const double darkness = white - v;
          if (k == 0) out.in_view = true, out.darkness = darkness;
          // Only the places that answer like a cell compete: an occluder's flat face (a pallet over a row)
          // is as dark as ink but no cell.
          if (sample(q[k].x + at.dx, q[k].y + at.dy) < dark) continue;
          if (darkness > most) next = most, most = darkness, darkest = k;
          else if (darkness > next) next = darkness;
        }
        out.clearly_darkest = darkest == 0 && most > 0 && next < params_.solid_tiebreak_ratio * most;
        return out;
      };
      std::vector<CellZero> zeros;
      for (const Shift& c : candidates) zeros.push_back(cellZero(c));
      // Taken: the candidate whose cell 0 is clearly its darkest, when every candidate a pitch or more
      // from it has its own cell 0's place in view and clearly lighter (a code, paper or floor). Under an
      // occluder the true solid cell's place is dark without answering as a cell, and a lattice a pitch
      // off could take the occluder's edge for the solid cell (measured: fixes from 5 - 6 "cells" 4.6 -
      // 5.7 cm off on the occluded fast walk when the others' cell 0 had to answer as a cell to count).
      int solid_passing = -1;
      bool solid_unique = false;
      for (std::size_t i = 0; i < candidates.size() && solid_passing < 0; ++i) {
        if (!zeros[i].clearly_darkest) continue;
        solid_unique = true;
        for (std::size_t j = 0; j < candidates.size() && solid_unique; ++j) {
          if (std::hypot(candidates[j].dx - candidates[i].dx, candidates[j].dy - candidates[i].dy) < 0.5 * pitch_work)
            continue;
          solid_unique = zeros[j].in_view && zeros[j].darkness < params_.solid_tiebreak_ratio * zeros[i].darkness;
        }
        solid_passing = static_cast<int>(i);
      }
      if (solid_passing >= 0 && solid_unique) {
        best = candidates[static_cast<std::size_t>(solid_passing)];
        passing = solid_passing;
        unique = true;
      }
    }
    if (passing < 0 || !unique) {
      const Shift& sh = rivals.front();
      return fail(FailureReason::kNoGrid, "the lattice is ambiguous within the prediction's uncertainty (" +
                                              std::to_string(best_dark) + " dark cells at the best shift, as many " +
                                              std::to_string(static_cast<int>(std::lround(std::hypot(sh.dx - best.dx, sh.dy - best.dy) / scale))) +
                                              " px away; prediction sigma " +
                                              std::to_string(static_cast<int>(std::lround(prediction.centre_sigma_px))) +
                                              " px; neither the sticker's edge nor the solid cell tells them apart)");
    }
  }

  // The solid square on another cell of the chosen lattice: a lattice a pitch off whose rival, the true
  // one, did not fit about as well (a pallet's board over the row past the solid cell: the lattice a pitch
  // towards it takes the board's edge for cells, and the true one answers in six cells only). The place
  // of the chosen lattice that answers as a cell, is a clean square, with paper half a pitch from it in all
  // four directions, and is clearly the darkest of those (solid_tiebreak_ratio), is the solid cell; the
  // lattice moved to put cell 0 there is taken when the search reached it, the prediction does not rule it
  // out, it fits at least 0.6 as well and its own cell 0 passes the same test. An occluder over a code
  // runs on past it, so it moves nothing; PoseEstimator would refuse the lattice left a pitch off.
  if (params_.solid_tiebreak_ratio > 0) {
    const int half = std::max(1, static_cast<int>(std::lround(0.3 * prediction.code_px)));
    const int box = std::max(1, static_cast<int>(std::lround(0.1 * prediction.code_px)));
    const cv::Point2d half_x = 0.25 * (q[2] - q[0]), half_y = 0.25 * (q[6] - q[0]);  // half a pitch
    // The clean square among the places of the lattice at `at` that answer as cells, clearly the darkest
    // of the clean ones; -1 if none. A place whose darkness runs on past it is no square and does not
    // compete: an occluder's edge answering as a cell (a pallet's edge across the far row, as dark as the
    // solid square, kept the true lattice from being taken: the occluded fast walk of seed 2 at 12.14 s),
    // or the floor past the sticker.
    auto solidPlace = [&](const Shift& at) {
      auto rawAt = [&](const cv::Point2d& work) { return toRaw(work.x + at.dx, work.y + at.dy); };
      std::vector<double> paper;
      for (const cv::Point2d& g : gaps)
        if (const double v = meanGrey(rawAt(g), 1); v >= 0) paper.push_back(v);
      if (paper.size() < 2) return -1;
      std::nth_element(paper.begin(), paper.begin() + paper.size() / 2, paper.end());
      const double white = paper[paper.size() / 2];
      int darkest = -1;
      double most = -1e9, next = -1e9;
      for (int k = 0; k < 9; ++k) {
        const cv::Point2d raw = rawAt(q[k]);
        const double v = inView(raw, margin) ? meanGrey(raw, half) : -1.0;
        if (v < 0 || sample(q[k].x + at.dx, q[k].y + at.dy) < dark) continue;
        const double darkness = white - v;
        if (!(darkness > 0)) continue;
        bool clean = true;
        for (const cv::Point2d& step : {half_x, -half_x, half_y, -half_y}) {
          const double around = meanGrey(rawAt(q[k] + step), box);
          clean = clean && around >= 0 && white - around <= 0.5 * darkness;
        }
        if (!clean) continue;
        if (darkness > most) next = most, most = darkness, darkest = k;
        else if (darkness > next) next = darkness;
      }
      if (darkest < 0 || next >= params_.solid_tiebreak_ratio * most) return -1;
      return darkest;
    };
    const int solid = solidPlace(best);
    if (solid > 0) {
      Shift moved{best.dx + static_cast<int>(std::lround(q[solid].x - q[0].x)),
                  best.dy + static_cast<int>(std::lround(q[solid].y - q[0].y)), 0.0};
      if (moved.dx * moved.dx + moved.dy * moved.dy <= radius * radius && sigmasOf(moved) <= best_sigmas + 2.0) {
        moved.score = cellScore(moved.dx, moved.dy) + gapScore(moved.dx, moved.dy);
        if (moved.score >= 0.6 * best.score && solidPlace(moved) == 0) best = moved;
      }
    }
  }

  // Each cell: the strongest response near its shifted place (the best shift may have changed since).
  const int candidate_count = countCandidates(best);
  const int local = std::max(1, static_cast<int>(std::lround(0.2 * pitch_work)));
  std::array<double, 9> cell_response{};
  std::array<cv::Point2d, 9> lattice;
  std::vector<double> visible_responses;
  for (int k = 0; k < 9; ++k) {
    const cv::Point2d centre(q[k].x + best.dx, q[k].y + best.dy);
    cv::Point2d at = centre;
    double strongest = -1e9;
    if (candidate[k]) {
      for (int dy = -local; dy <= local; ++dy)
        for (int dx = -local; dx <= local; ++dx) {
          const double r = sample(centre.x + dx, centre.y + dy);
          if (r > strongest) {
            strongest = r;
            at = cv::Point2d(std::lround(centre.x) + dx, std::lround(centre.y) + dy);
          }
        }
      visible_responses.push_back(strongest);
    }
    cell_response[k] = strongest;
    lattice[k] = toRaw(at.x, at.y);
  }
  std::nth_element(visible_responses.begin(), visible_responses.begin() + visible_responses.size() / 2,
                   visible_responses.end());
  const double median = visible_responses[visible_responses.size() / 2];
  const double cell_threshold = std::max(0.15, 0.4 * median);
  const std::array<cv::Point2d, 9> before_refinement = lattice;
  refineCentres(image, &lattice);
  // A code the border cuts has its refined centre in the part left in view, less than half a code from
  // the border: its four corners, placed around the refined centre along the lattice, leave the image
  // (evaluate's truth counts a cell as visible by the same corners).
  cv::Point2d x_axis, y_axis;
  latticeAxes(lattice, &x_axis, &y_axis);
  const double code_per_pitch = model_.cell_size / model_.cell_pitch;
  const cv::Point2d half_diagonal_a = 0.5 * code_per_pitch * (x_axis + y_axis);
  const cv::Point2d half_diagonal_b = 0.5 * code_per_pitch * (x_axis - y_axis);
  auto codeInImage = [&](const cv::Point2d& centre) {
    for (const cv::Point2d& corner : {centre + half_diagonal_a, centre - half_diagonal_a, centre + half_diagonal_b,
                                      centre - half_diagonal_b})
      if (corner.x < -0.5 || corner.y < -0.5 || corner.x > image.cols - 0.5 || corner.y > image.rows - 0.5)
        return false;
    return true;
  };
  int found = 0;
  for (int k = 0; k < 9; ++k) {
    result.cell_found[k] = candidate[k] && cell_response[k] >= cell_threshold &&
                           cv::norm(lattice[k] - before_refinement[k]) <= 0.35 * pitch_raw && codeInImage(lattice[k]);
    if (!result.cell_found[k]) lattice[k] = before_refinement[k];  // predicted (shifted): not a measurement
    found += result.cell_found[k];
  }
  // A code partly under an occluder (a pallet's board, a shoe) answers from the part in view, and its
  // refined centre is pulled that way: a row of them shifted alike fits a tilted pose, fixes 4 - 7 cm off
  // with a 1.4 - 2 cm sigma (measured: the occluded fast walk of seed 2, as the partial bag). The occluder
  // runs on past the code on its side, so the paper to either side of the cell along a lattice axis differs;
  // blur, smear and vignetting darken both sides alike.
  if (params_.occluded_cell_asymmetry > 0) {
    // The paper at the edge of the cell's refinement window (refine_window), past the code: an occluder's
    // edge further out, in the gap, leaves the code and its refined centre alone. Nearer the code, blur
    // darkens the paper where the view foreshortens the pitch (measured: cells dropped on the standing
    // walk's border-cut nodes at a third of a pitch).
    const int box = std::max(1, static_cast<int>(std::lround(0.04 * std::min(cv::norm(x_axis), cv::norm(y_axis)))));
    const int half = std::max(1, static_cast<int>(std::lround(0.3 * prediction.code_px)));
    const double reach = std::max(0.33, 0.5 * params_.refine_window);  // pitches from the centre, past the code
    struct Sides {
      bool measured = false;   // both sides of an axis in the image
      double contrast = 0.0;   // the brightest side's grey minus the cell's
      double asymmetry = 0.0;  // the largest difference of two opposite sides
    };
    std::array<Sides, 9> sides{};
    std::vector<double> contrasts;
    for (int k = 0; k < 9; ++k) {
      if (!result.cell_found[k]) continue;
      const double cell = meanGrey(lattice[k], half);
      double brightest = -1.0;
      for (int along = 0; along < 2; ++along) {
        // Not along an axis where a neighbouring code is cut by the border: its remains lie on that side only.
        const int step = along == 0 ? 1 : 3;
        const bool has_before = along == 0 ? k % 3 > 0 : k >= 3, has_after = along == 0 ? k % 3 < 2 : k < 6;
        if ((has_before && !codeInImage(lattice[k - step])) || (has_after && !codeInImage(lattice[k + step]))) continue;
        const cv::Point2d& axis = along == 0 ? x_axis : y_axis;
        const double a = meanGrey(lattice[k] + reach * axis, box), b = meanGrey(lattice[k] - reach * axis, box);
        if (cell < 0 || a < 0 || b < 0) continue;  // a side out of the image: no comparison along this axis
        brightest = std::max({brightest, a, b});
        sides[k].asymmetry = std::max(sides[k].asymmetry, std::abs(a - b));
      }
      if (brightest >= 0) {
        sides[k] = {true, brightest - cell, sides[k].asymmetry};
        contrasts.push_back(brightest - cell);
      }
    }
    if (!contrasts.empty()) {
      std::nth_element(contrasts.begin(), contrasts.begin() + contrasts.size() / 2, contrasts.end());
      const double typical = contrasts[contrasts.size() / 2];
      for (int k = 0; k < 9 && typical > 0; ++k) {
        if (!result.cell_found[k] || !sides[k].measured) continue;
        // Touched: one side darker than the other by a share of the cell's own contrast, or no darker than
        // its sides (an occluder's face or edge answering where the code is covered).
        const bool touched = sides[k].asymmetry > params_.occluded_cell_asymmetry * sides[k].contrast ||
                             sides[k].contrast < params_.occluded_cell_asymmetry * typical;
        if (touched) result.cell_found[k] = false, lattice[k] = before_refinement[k], --found;
      }
    }
  }
  if (found < min_cells)
    return fail(candidate_count < 9 || visible_count < 9 ? FailureReason::kNodeAtBorder : FailureReason::kNoGrid,
                std::to_string(found) + " cells verified, " + std::to_string(min_cells) + " needed");
  for (int k = 0; k < 9; ++k) {
    result.lattice_px[k] = cv::Point2f(lattice[k]);
    if (result.cell_found[k]) result.peaks_px.push_back(result.lattice_px[k]);
  }
  result.code_px = prediction.code_px;
  result.min_cells = min_cells;
  result.pitch_off_outside_search = prediction.search_radius_px < 0.5 * pitch_raw;
  result.by_find_circles_grid = false;
  result.found = true;
  result.times.push_back({"verify", lap.lapMs()});
  return result;
}

}  // namespace ground_node_localization
