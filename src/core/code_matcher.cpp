#include "ground_node_localization/code_matcher.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <stdexcept>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "ground_node_localization/datamatrix_encoder.h"

namespace ground_node_localization {

namespace {

constexpr int kSubsamples = 4;  // per pixel side: the pixel's area as 4 x 4 points
// Gaussian widths (working pixels) the solid cell's fit chooses from.
constexpr double kBlurSigmasPx[] = {0.35, 0.5, 0.7, 0.95, 1.3, 1.8, 2.5};
constexpr int kCells = 9;
// More candidates than kRankedFrom (a map over the default max_candidates, raised) are ranked first by
// soft decisions, and only the best kExactHypotheses (node, turn) are scored exactly. The ranking holds
// the right node at codes of 1.5 px per module and more; at about 1 px per module it does not (the
// modules' blur couples them), and the misfit test then refuses the frame.
constexpr std::size_t kRankedFrom = 3000;
constexpr std::size_t kExactHypotheses = 1024;

/// One cell's linear model under one hypothesis geometry: the blurred footprint of every module.
struct CellModel {
  bool usable = false;
  int pixels = 0;
  double sum_y = 0, sum_yy = 0;
  std::vector<double> gram;       // modules x modules, B_m . B_n
  std::vector<double> sum_b;      // modules: sum of B_m
  std::vector<double> dot_by;     // modules: B_m . y
};

/// The border every symbol shares (finder L, timing) on one cell model, in one turn: its sums, and
/// the Gram matrix times it.
struct FixedPart {
  double sx = 0, sxy = 0, sxx = 0;
  std::vector<double> g;

  void set(const CellModel& cell, const std::vector<int>& fixed_dark, int count) {
    g.assign(static_cast<std::size_t>(count), 0.0);
    sx = sxy = sxx = 0.0;
    for (int i : fixed_dark) {
      sx += cell.sum_b[i];
      sxy += cell.dot_by[i];
      for (int j = 0; j < count; ++j) g[j] += cell.gram[static_cast<std::size_t>(i) * count + j];
    }
    for (int i : fixed_dark) sxx += g[i];
  }
};

struct Fit {
  double sse = 0.0;
  double explained = 0.0;
  double intercept = 0.0, slope = 0.0;  // grey = intercept + slope * dark share (slope < 0 when it fits)
};

Fit fitFromSums(const CellModel& cell, double sx, double sxy, double sxx) {
  const double n = cell.pixels;
  const double vyy = std::max(0.0, cell.sum_yy - cell.sum_y * cell.sum_y / n);
  const double vxx = sxx - sx * sx / n;
  const double vxy = sxy - sx * cell.sum_y / n;
  Fit fit;
  fit.sse = vyy;
  // Dark modules must come out darker than the paper: a positive slope explains nothing.
  if (vxx > 1e-12 && vxy < 0.0) {
    fit.sse = std::max(0.0, vyy - vxy * vxy / vxx);
    fit.slope = vxy / vxx;
    fit.intercept = (cell.sum_y - fit.slope * sx) / n;
  }
  fit.explained = vyy > 0 ? 1.0 - fit.sse / vyy : 0.0;
  return fit;
}

/// A symbol's fit from its interior dark modules (`interior_dark`, in the cell model's module
/// indices); the border's share is precomputed (FixedPart).
Fit fitInterior(const CellModel& cell, const FixedPart& fixed, const std::uint16_t* interior_dark, int dark_count,
                int count) {
  double sx = fixed.sx, sxy = fixed.sxy, sxx = fixed.sxx;
  for (int a = 0; a < dark_count; ++a) {
    const int i = interior_dark[a];
    sx += cell.sum_b[i];
    sxy += cell.dot_by[i];
    const double* row = &cell.gram[static_cast<std::size_t>(i) * count];
    double inner = 2.0 * fixed.g[i];
    for (int b = 0; b < dark_count; ++b) inner += row[interior_dark[b]];
    sxx += inner;
  }
  return fitFromSums(cell, sx, sxy, sxx);
}

Fit fitCell(const CellModel& cell, const std::vector<int>& dark, int count) {
  double sx = 0, sxy = 0, sxx = 0;
  for (std::size_t a = 0; a < dark.size(); ++a) {
    const int i = dark[a];
    sx += cell.sum_b[i];
    sxy += cell.dot_by[i];
    const double* row = &cell.gram[static_cast<std::size_t>(i) * count];
    double inner = 0.0;
    for (std::size_t b = 0; b < dark.size(); ++b) inner += row[dark[b]];
    sxx += inner;
  }
  return fitFromSums(cell, sx, sxy, sxx);
}

/// The sum of squared residuals left when `dark` is improved module by module (greedy flips of
/// the interior modules, the data region: the border is the finder pattern every symbol shares):
/// how much better than `dark` some other symbol would explain the cell.
double locallyBestSse(const CellModel& cell, const std::vector<int>& dark, int modules) {
  const int count = modules * modules;
  std::vector<char> on(static_cast<std::size_t>(count), 0);
  for (int i : dark) on[static_cast<std::size_t>(i)] = 1;
  std::vector<double> gb(static_cast<std::size_t>(count), 0.0);
  double sx = 0, sxy = 0, sxx = 0;
  for (int i : dark) {
    sx += cell.sum_b[i];
    sxy += cell.dot_by[i];
    for (int j = 0; j < count; ++j) gb[j] += cell.gram[static_cast<std::size_t>(i) * count + j];
  }
  for (int i : dark) sxx += gb[i];
  auto sse = [&](double x, double xy, double xx) { return fitFromSums(cell, x, xy, xx).sse; };
  double current = sse(sx, sxy, sxx);
  for (int iteration = 0; iteration < count; ++iteration) {
    int best_module = -1;
    double best = current;
    for (int r = 1; r < modules - 1; ++r)
      for (int c = 1; c < modules - 1; ++c) {
        const int i = r * modules + c;
        const double sign = on[i] ? -1.0 : 1.0;
        const double g_ii = cell.gram[static_cast<std::size_t>(i) * count + i];
        const double xx = sxx + sign * 2.0 * gb[i] + g_ii;
        const double candidate = sse(sx + sign * cell.sum_b[i], sxy + sign * cell.dot_by[i], xx);
        if (candidate < best - 1e-9) best = candidate, best_module = i;
      }
    if (best_module < 0) break;
    const int i = best_module;
    const double sign = on[i] ? -1.0 : 1.0;
    sxx += sign * 2.0 * gb[i] + cell.gram[static_cast<std::size_t>(i) * count + i];
    sx += sign * cell.sum_b[i];
    sxy += sign * cell.dot_by[i];
    for (int j = 0; j < count; ++j) gb[j] += sign * cell.gram[static_cast<std::size_t>(i) * count + j];
    on[i] = !on[i];
    current = best;
  }
  return current;
}

/// Footprints of the `modules` x `modules` modules of the square of side `side_m` centred at
/// (cx, cy) in the hypothesis plane, over the working image's pixels; `plane_from_work` maps a
/// working pixel to the plane. The footprint image of a module is blurred by `sigma` (0: none).
class CellFootprints {
 public:
  bool build(const cv::Mat& work, const cv::Matx33d& work_from_plane, const cv::Matx33d& plane_from_work, double cx,
             double cy, double side_m, int modules, double pad_px) {
    modules_ = modules;
    const double half = side_m / 2, module = side_m / modules;
    // The code and a quiet zone of one module around it.
    const double grow = half + module;
    double u0 = 1e18, v0 = 1e18, u1 = -1e18, v1 = -1e18;
    for (int k = 0; k < 4; ++k) {
      const cv::Vec3d p = work_from_plane * cv::Vec3d(cx + (k & 1 ? grow : -grow), cy + (k & 2 ? grow : -grow), 1.0);
      if (!(p[2] > 0)) return false;
      // A degenerate homography: nothing to model (and no int overflow below).
      if (!(std::abs(p[0] / p[2]) < 1e5 && std::abs(p[1] / p[2]) < 1e5)) return false;
      u0 = std::min(u0, p[0] / p[2]);
      u1 = std::max(u1, p[0] / p[2]);
      v0 = std::min(v0, p[1] / p[2]);
      v1 = std::max(v1, p[1] / p[2]);
    }
    const cv::Rect wanted(static_cast<int>(std::floor(u0 - pad_px)), static_cast<int>(std::floor(v0 - pad_px)),
                          static_cast<int>(std::ceil(u1 - u0 + 2 * pad_px)) + 1,
                          static_cast<int>(std::ceil(v1 - v0 + 2 * pad_px)) + 1);
    if (wanted.width <= 2 || wanted.height <= 2 || wanted.area() > 40000) return false;
    rect_ = wanted & cv::Rect(0, 0, work.cols, work.rows);
    // A cell more than a quarter outside the frame is left out.
    if (rect_.area() * 4 < wanted.area() * 3) return false;
    footprints_.assign(static_cast<std::size_t>(modules * modules), cv::Mat());
    const float weight = 1.0f / (kSubsamples * kSubsamples);
    for (int v = 0; v < rect_.height; ++v)
      for (int u = 0; u < rect_.width; ++u)
        for (int a = 0; a < kSubsamples; ++a)
          for (int b = 0; b < kSubsamples; ++b) {
            const double pu = rect_.x + u - 0.5 + (b + 0.5) / kSubsamples;
            const double pv = rect_.y + v - 0.5 + (a + 0.5) / kSubsamples;
            const cv::Vec3d q = plane_from_work * cv::Vec3d(pu, pv, 1.0);
            if (!(std::abs(q[2]) > 1e-12)) continue;
            const double col = (q[0] / q[2] - (cx - half)) / module;
            const double row = ((cy + half) - q[1] / q[2]) / module;
            if (!(col >= 0 && col < modules && row >= 0 && row < modules)) continue;
            const int index = static_cast<int>(row) * modules + static_cast<int>(col);
            cv::Mat& f = footprints_[static_cast<std::size_t>(index)];
            if (f.empty()) f = cv::Mat::zeros(rect_.size(), CV_32F);
            f.at<float>(v, u) += weight;
          }
    y_ = work(rect_);
    return true;
  }

  /// The solid square's fit (every module dark) when blurred by `sigma`.
  Fit solidFit(double sigma) const {
    cv::Mat sum = cv::Mat::zeros(rect_.size(), CV_32F);
    for (const cv::Mat& f : footprints_)
      if (!f.empty()) sum += f;
    cv::Mat blurred;
    cv::GaussianBlur(sum, blurred, cv::Size(), sigma, sigma, cv::BORDER_CONSTANT);
    CellModel cell;
    cell.pixels = rect_.area();
    cell.gram.assign(1, 0.0);
    cell.sum_b.assign(1, cv::sum(blurred)[0]);
    cell.dot_by.assign(1, 0.0);
    for (int v = 0; v < rect_.height; ++v)
      for (int u = 0; u < rect_.width; ++u) {
        const double y = y_.at<float>(v, u), x = blurred.at<float>(v, u);
        cell.sum_y += y;
        cell.sum_yy += y * y;
        cell.gram[0] += x * x;
        cell.dot_by[0] += x * y;
      }
    return fitCell(cell, {0}, 1);
  }

  CellModel model(double sigma) const {
    const int count = modules_ * modules_;
    CellModel cell;
    cell.pixels = rect_.area();
    cell.gram.assign(static_cast<std::size_t>(count * count), 0.0);
    cell.sum_b.assign(static_cast<std::size_t>(count), 0.0);
    cell.dot_by.assign(static_cast<std::size_t>(count), 0.0);
    for (int v = 0; v < rect_.height; ++v)
      for (int u = 0; u < rect_.width; ++u) {
        const double y = y_.at<float>(v, u);
        cell.sum_y += y;
        cell.sum_yy += y * y;
      }
    // Each module's blurred footprint on its own support (its pixels grown by the kernel's reach),
    // so that the blur and the products run over a few dozen pixels, not the cell's window.
    const int reach = static_cast<int>(std::ceil(3 * sigma));
    std::vector<cv::Mat> blurred(static_cast<std::size_t>(count));
    std::vector<cv::Rect> support(static_cast<std::size_t>(count));
    const cv::Rect all(0, 0, rect_.width, rect_.height);
    for (int m = 0; m < count; ++m) {
      const cv::Mat& f = footprints_[static_cast<std::size_t>(m)];
      if (f.empty()) continue;
      const cv::Rect hit = cv::boundingRect(f > 0);
      support[m] = cv::Rect(hit.x - reach, hit.y - reach, hit.width + 2 * reach, hit.height + 2 * reach) & all;
      cv::Mat local = f(support[m]).clone();  // zero outside `hit`: blurring the copy is exact
      cv::GaussianBlur(local, blurred[m], cv::Size(2 * reach + 1, 2 * reach + 1), sigma, sigma, cv::BORDER_CONSTANT);
      cell.sum_b[m] = cv::sum(blurred[m])[0];
      cell.dot_by[m] = blurred[m].dot(y_(support[m]));
    }
    for (int m = 0; m < count; ++m) {
      if (blurred[m].empty()) continue;
      const cv::Rect& sm = support[m];
      for (int n = m; n < count; ++n) {
        if (blurred[n].empty()) continue;
        const cv::Rect& sn = support[n];
        const cv::Rect overlap = sm & sn;
        if (overlap.area() <= 0) continue;
        double g = 0.0;
        for (int v = overlap.y; v < overlap.y + overlap.height; ++v) {
          const float* a = blurred[m].ptr<float>(v - sm.y) + (overlap.x - sm.x);
          const float* b = blurred[n].ptr<float>(v - sn.y) + (overlap.x - sn.x);
          for (int u = 0; u < overlap.width; ++u) g += static_cast<double>(a[u]) * b[u];
        }
        cell.gram[static_cast<std::size_t>(m * count + n)] = g;
        cell.gram[static_cast<std::size_t>(n * count + m)] = g;
      }
    }
    cell.usable = true;
    return cell;
  }

 private:
  int modules_ = 0;
  cv::Rect rect_;
  cv::Mat y_;
  std::vector<cv::Mat> footprints_;
};

cv::Matx33d planeTurn(int turn) {
  // Node point -> lattice plane point: a turn of `turn` x 90 degrees about +z.
  const double c[4] = {1, 0, -1, 0}, s[4] = {0, 1, 0, -1};
  return cv::Matx33d(c[turn], -s[turn], 0, s[turn], c[turn], 0, 0, 0, 1);
}

}  // namespace

std::string CodeMatcherParams::validate() const {
  std::ostringstream why;
  auto check = [&why](bool ok, const char* name, double value, const char* range) {
    if (!ok && why.tellp() == 0) why << name << " = " << value << ": must be " << range;
  };
  check(min_log_likelihood_ratio >= 1 && min_log_likelihood_ratio <= 10000, "min_log_likelihood_ratio",
        min_log_likelihood_ratio, "in [1, 10000]");
  check(max_misfit_share >= 0 && max_misfit_share <= 1, "max_misfit_share", max_misfit_share, "in [0, 1]");
  check(near_radius_m > 0 && near_radius_m <= 1000, "near_radius_m", near_radius_m, "in (0, 1000]");
  check(max_candidates >= 1 && max_candidates <= 1000000, "max_candidates", max_candidates, "in [1, 1000000]");
  check(min_cell_explained >= 0 && min_cell_explained <= 1, "min_cell_explained", min_cell_explained, "in [0, 1]");
  check(max_module_px >= 0.5 && max_module_px <= 50, "max_module_px", max_module_px, "in [0.5, 50]");
  return why.str();
}

CodeMatcher::CodeMatcher(const NodeModel& model, const NodeMap* node_map, const CodeMatcherParams& params)
    : model_(model), node_map_(node_map), params_(params) {
  const std::string error = params.validate();
  if (!error.empty()) throw std::invalid_argument("CodeMatcher: " + error);
}

const CodeMatcher::Symbols& CodeMatcher::symbols(long long id) {
  auto it = symbols_.find(id);
  if (it != symbols_.end()) return it->second;
  const int modules = model_.code_modules;
  Symbols all;
  for (int k = 1; k <= 8; ++k) {
    auto& bits = all.bits[static_cast<std::size_t>(k - 1)];
    bits = encodeDataMatrix(model_.payload(id, k), modules);
    std::vector<int> border;
    for (int r = 0; r < modules; ++r)
      for (int c = 0; c < modules; ++c) {
        const int i = r * modules + c;
        if (!bits[static_cast<std::size_t>(i)]) continue;
        if (r == 0 || c == 0 || r == modules - 1 || c == modules - 1)
          border.push_back(i);
        else
          all.interior_dark[static_cast<std::size_t>(k - 1)].push_back(static_cast<std::uint16_t>(i));
      }
    // Every single-region ECC 200 symbol has the same border: the finder L and the timing pattern.
    if (border_dark_.empty()) border_dark_ = border;
    if (border != border_dark_)
      throw std::logic_error("CodeMatcher: symbols of " + std::to_string(modules) + " modules do not share their border");
  }
  return symbols_.emplace(id, std::move(all)).first->second;
}

const std::vector<std::uint8_t>& CodeMatcher::symbol(long long id, int cell) {
  return symbols(id).bits[static_cast<std::size_t>(cell - 1)];
}

CodeMatch CodeMatcher::match(const cv::Mat& image, const NodeGrid& grid, long long near_node_id) {
  CodeMatch result;
  if (!params_.enabled || !node_map_ || node_map_->size() == 0 || !grid.found || image.empty() ||
      image.type() != CV_8UC1) {
    result.detail = "not run";
    return result;
  }
  // The candidates: the whole map, or the nodes near a tracked node when the map is too large to score.
  std::vector<const GroundNode*> candidates;
  if (static_cast<int>(node_map_->size()) <= params_.max_candidates) {
    candidates.reserve(node_map_->size());
    for (const GroundNode& node : node_map_->nodes()) candidates.push_back(&node);
  } else if (const GroundNode* near = near_node_id >= 0 ? node_map_->find(near_node_id) : nullptr) {
    candidates = node_map_->withinRadius(near->x, near->y, params_.near_radius_m);
    if (static_cast<int>(candidates.size()) > params_.max_candidates) candidates.resize(params_.max_candidates);
  } else {
    result.detail = "map of " + std::to_string(node_map_->size()) + " nodes exceeds max_candidates";
    return result;
  }
  if (candidates.size() < 2) {
    result.detail = "fewer than 2 candidate nodes";
    return result;
  }
  // Node-plane (lattice order) -> raw pixels through the measured cell centres.
  std::vector<cv::Point2f> plane, pixels;
  for (int i = 0; i < kCells; ++i) {
    const cv::Point2f& p = grid.lattice_px[static_cast<std::size_t>(i)];
    if (!(std::abs(p.x) < 1e5 && std::abs(p.y) < 1e5)) {  // also NaN
      result.detail = "a cell centre is not finite or far outside the frame";
      return result;
    }
    if (!grid.cell_found[static_cast<std::size_t>(i)]) continue;
    const auto c = model_.cellCentre(i);
    plane.emplace_back(static_cast<float>(c[0]), static_cast<float>(c[1]));
    pixels.push_back(grid.lattice_px[static_cast<std::size_t>(i)]);
  }
  if (plane.size() < 6) {
    result.detail = "fewer than 6 cells";
    return result;
  }
  const cv::Mat h = cv::findHomography(plane, pixels, 0);
  if (h.empty()) {
    result.detail = "no homography";
    return result;
  }
  const cv::Matx33d raw_from_lattice(h);
  // Pixels per module: the lattice's mean neighbour spacing.
  double spacing = 0.0;
  int pairs = 0;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) {
      const auto& p = grid.lattice_px[static_cast<std::size_t>(3 * r + c)];
      if (c < 2) spacing += cv::norm(grid.lattice_px[static_cast<std::size_t>(3 * r + c + 1)] - p), ++pairs;
      if (r < 2) spacing += cv::norm(grid.lattice_px[static_cast<std::size_t>(3 * r + c + 3)] - p), ++pairs;
    }
  result.module_px = spacing / pairs * model_.moduleSize() / model_.cell_pitch;
  if (result.module_px > params_.max_module_px) {
    result.detail = "codes large enough to decode";
    return result;
  }
  result.attempted = true;
  // Work at about 1.5 pixels per module: larger codes are binned (exact pixel averages).
  const int bin = std::max(1, static_cast<int>(std::floor(result.module_px / 1.5)));
  cv::Mat work;
  cv::Matx33d work_from_raw = cv::Matx33d::eye();
  {
    cv::Rect region = cv::boundingRect(pixels);
    const int margin = static_cast<int>(std::ceil(spacing / pairs)) + 8;
    region = cv::Rect(region.x - margin, region.y - margin, region.width + 2 * margin, region.height + 2 * margin) &
             cv::Rect(0, 0, image.cols, image.rows);
    region.width -= region.width % bin;
    region.height -= region.height % bin;
    if (region.width < 2 * bin || region.height < 2 * bin) {
      result.detail = "region outside the frame";
      result.attempted = false;
      return result;
    }
    cv::Mat patch;
    image(region).convertTo(patch, CV_32F);
    if (bin > 1)
      cv::resize(patch, work, cv::Size(region.width / bin, region.height / bin), 0, 0, cv::INTER_AREA);
    else
      work = patch;
    // Working pixel centre (u', v') <-> raw ((u' + 0.5) * bin - 0.5 + x0, ...).
    const double s = 1.0 / bin;
    work_from_raw = cv::Matx33d(s, 0, (0.5 - region.x) * s - 0.5, 0, s, (0.5 - region.y) * s - 0.5, 0, 0, 1);
  }
  const int modules = model_.code_modules;
  // A labelled grid (verified against a prediction) is in the predicted node's cell order, which is
  // one of the four turns like any lattice: all four are scored, so that a match can contradict it.
  const int turns = 4;
  const double pad = 3.0 * kBlurSigmasPx[std::size(kBlurSigmasPx) - 1] * 0.5 + 2.0;
  // A turn of the node maps cells onto lattice positions and modules onto modules (the cells and
  // their module grids are symmetric under 90 degree turns), so the nine positions are modelled
  // once, in the lattice's own module order, and each (turn, cell) is a permutation of one of them.
  // pos[t][k]: the lattice position of node cell k in turn t; perm[t][i]: the lattice-order module
  // of node-order module i.
  std::array<std::array<int, kCells>, 4> pos{};
  std::vector<std::vector<std::uint16_t>> perm(4, std::vector<std::uint16_t>(static_cast<std::size_t>(modules * modules)));
  {
    const double half = model_.cell_size / 2, module = model_.moduleSize();
    for (int t = 0; t < 4; ++t) {
      const cv::Matx33d turn = planeTurn(t);
      for (int k = 0; k < kCells; ++k) {
        const auto c = model_.cellCentre(k);
        const cv::Vec3d q = turn * cv::Vec3d(c[0], c[1], 1.0);
        int nearest = 0;
        double best = 1e18;
        for (int p = 0; p < kCells; ++p) {
          const auto cp = model_.cellCentre(p);
          const double d = std::hypot(q[0] - cp[0], q[1] - cp[1]);
          if (d < best) best = d, nearest = p;
        }
        pos[t][k] = nearest;
      }
      for (int r = 0; r < modules; ++r)
        for (int c = 0; c < modules; ++c) {
          const cv::Vec3d d = turn * cv::Vec3d(-half + (c + 0.5) * module, half - (r + 0.5) * module, 0.0);
          const int c2 = std::clamp(static_cast<int>(std::floor((d[0] + half) / module)), 0, modules - 1);
          const int r2 = std::clamp(static_cast<int>(std::floor((half - d[1]) / module)), 0, modules - 1);
          perm[t][static_cast<std::size_t>(r * modules + c)] = static_cast<std::uint16_t>(r2 * modules + c2);
        }
    }
  }
  const cv::Matx33d work_from_lattice = work_from_raw * raw_from_lattice;
  const cv::Matx33d lattice_from_work = work_from_lattice.inv();
  std::array<CellFootprints, kCells> footprints;
  std::array<bool, kCells> in_view{};
  for (int p = 0; p < kCells; ++p) {
    const auto c = model_.cellCentre(p);
    in_view[p] = footprints[p].build(work, work_from_lattice, lattice_from_work, c[0], c[1], model_.cell_size, modules, pad);
  }
  // The blur: the width that fits the solid cell best, over the four corners it may be.
  std::array<double, 4> solid_sse{};
  std::array<bool, 4> turn_usable{};
  // (Judged by the share of its variance a corner's fit explains: the corners differ in size.)
  double sigma = kBlurSigmasPx[2], best_explained = -1.0;
  for (int t = 0; t < turns; ++t) {
    const int corner = pos[t][0];
    turn_usable[t] = in_view[corner];
    if (!turn_usable[t]) continue;  // the solid cell is out of view: this turn is not scored
    for (double candidate : kBlurSigmasPx) {
      const Fit fit = footprints[corner].solidFit(candidate);
      if (fit.explained > best_explained) best_explained = fit.explained, sigma = candidate;
    }
  }
  std::array<CellModel, kCells> models;
  for (int p = 0; p < kCells; ++p)
    if (in_view[p]) models[p] = footprints[p].model(sigma);
  symbols(candidates.front()->id);  // fills border_dark_
  std::array<std::array<FixedPart, 8>, 4> fixed;
  std::array<int, 4> pixels_of_turn{};
  std::array<int, 4> cells_of_turn{};
  std::vector<int> mapped;
  for (int t = 0; t < turns; ++t) {
    if (!turn_usable[t]) continue;
    solid_sse[t] = footprints[pos[t][0]].solidFit(sigma).sse;
    pixels_of_turn[t] = models[pos[t][0]].pixels;
    cells_of_turn[t] = 1;
    for (int k = 1; k <= 8; ++k) {
      const CellModel& cell = models[pos[t][k]];
      if (!cell.usable) continue;
      mapped.clear();
      for (int i : border_dark_) mapped.push_back(perm[t][static_cast<std::size_t>(i)]);
      fixed[t][k - 1].set(cell, mapped, modules * modules);
      pixels_of_turn[t] += cell.pixels;
      ++cells_of_turn[t];
    }
  }
  // Score every (node, turn), keeping the best two. A hypothesis stops as soon as its partial sum
  // (squared residuals only add up) reaches the second best so far, and turns are taken by their
  // solid cell's fit, best first, so the wrong corners are mostly passed over: exact, and 3 - 4
  // times faster than scoring everything.
  struct Hypothesis {
    long long id = -1;
    int turn = 0;
    double sse = std::numeric_limits<double>::infinity();
  };
  Hypothesis best, second;
  std::array<int, 4> turn_order{{0, 1, 2, 3}};
  std::sort(turn_order.begin(), turn_order.begin() + turns, [&](int a, int b) {
    if (turn_usable[a] != turn_usable[b]) return turn_usable[a];
    return solid_sse[a] < solid_sse[b];
  });
  const int count = modules * modules;
  std::vector<std::pair<const GroundNode*, int>> to_score;  // (node, turn), in the order scored
  if (candidates.size() <= kRankedFrom) {
    for (int o = 0; o < turns; ++o)
      if (turn_usable[turn_order[o]])
        for (const GroundNode* candidate : candidates) to_score.emplace_back(candidate, turn_order[o]);
  } else {
    // Soft decisions: each cell's interior modules deconvolved (regularised least squares, the border
    // known, the white level and contrast the solid cell's), then each candidate ranked by the
    // distance of its modules from them, each module weighted by its own information (the Gram
    // matrix's diagonal). Linear in the candidate's modules: a few dozen additions a cell.
    std::array<std::array<std::vector<double>, 8>, 4> weight;  // node module order; empty: no cell
    std::vector<int> interior;  // the modules inside the border (lattice order = node order as a set)
    for (int r = 1; r < modules - 1; ++r)
      for (int c = 1; c < modules - 1; ++c) interior.push_back(r * modules + c);
    for (int t = 0; t < turns; ++t) {
      if (!turn_usable[t]) continue;
      const Fit solid = footprints[pos[t][0]].solidFit(sigma);
      if (!(solid.slope < 0)) continue;  // the solid cell is not dark: nothing to rank this turn by
      const double white = solid.intercept, contrast = solid.slope;
      for (int k = 0; k < 8; ++k) {
        const CellModel& cell = models[pos[t][k + 1]];
        if (!cell.usable) continue;
        const int n = static_cast<int>(interior.size());
        cv::Mat normal(n, n, CV_64F), rhs(n, 1, CV_64F);
        double mean_diagonal = 0.0;
        for (int a = 0; a < n; ++a) mean_diagonal += cell.gram[static_cast<std::size_t>(interior[a]) * count + interior[a]];
        mean_diagonal /= n;
        const double lambda = 0.1 * contrast * contrast * std::max(mean_diagonal, 1e-9);
        for (int a = 0; a < n; ++a) {
          const int i = interior[a];
          for (int b = 0; b < n; ++b)
            normal.at<double>(a, b) = contrast * contrast * cell.gram[static_cast<std::size_t>(i) * count + interior[b]];
          normal.at<double>(a, a) += lambda;
          // A_I^T (y - white - contrast * A_B b_B), the border's share being FixedPart::g.
          const double residual = cell.dot_by[i] - white * cell.sum_b[i] - contrast * fixed[t][k].g[i];
          rhs.at<double>(a) = contrast * residual + 0.5 * lambda;
        }
        cv::Mat soft;
        if (!cv::solve(normal, rhs, soft, cv::DECOMP_CHOLESKY)) continue;
        std::vector<double> lattice_weight(static_cast<std::size_t>(count), 0.0);
        for (int a = 0; a < n; ++a) {
          const double information = normal.at<double>(a, a);
          lattice_weight[static_cast<std::size_t>(interior[a])] = information * (1.0 - 2.0 * soft.at<double>(a));
        }
        auto& w = weight[t][k];
        w.assign(static_cast<std::size_t>(count), 0.0);
        for (int i = 0; i < count; ++i) w[static_cast<std::size_t>(i)] = lattice_weight[perm[t][static_cast<std::size_t>(i)]];
      }
    }
    struct Ranked {
      double score;
      const GroundNode* node;
      int turn;
    };
    std::vector<Ranked> ranked;
    ranked.reserve(candidates.size() * 4);
    for (const GroundNode* candidate : candidates) {
      const Symbols& symbol_set = symbols(candidate->id);
      for (int t = 0; t < turns; ++t) {
        if (!turn_usable[t]) continue;
        double score = 0.0;  // the border is every candidate's: no share in the ranking
        for (int k = 0; k < 8; ++k) {
          if (weight[t][k].empty()) continue;
          const double* w = weight[t][k].data();
          for (std::uint16_t i : symbol_set.interior_dark[static_cast<std::size_t>(k)]) score += w[i];
        }
        ranked.push_back({score, candidate, t});
      }
    }
    const std::size_t keep = std::min(kExactHypotheses, ranked.size());
    std::partial_sort(ranked.begin(), ranked.begin() + keep, ranked.end(),
                      [](const Ranked& a, const Ranked& b) { return a.score < b.score; });
    for (std::size_t i = 0; i < keep; ++i) to_score.emplace_back(ranked[i].node, ranked[i].turn);
  }
  std::vector<std::uint16_t> dark;
  dark.reserve(static_cast<std::size_t>(count));
  {
    for (const auto& [candidate, t] : to_score) {
      if (solid_sse[t] >= second.sse) continue;
      const GroundNode& node = *candidate;
      const Symbols& symbol_set = symbols(node.id);
      double sse = solid_sse[t];
      for (int k = 0; k < 8 && sse < second.sse; ++k) {
        const CellModel& cell = models[pos[t][k + 1]];
        if (!cell.usable) continue;
        dark.clear();
        for (std::uint16_t i : symbol_set.interior_dark[static_cast<std::size_t>(k)]) dark.push_back(perm[t][i]);
        sse += fitInterior(cell, fixed[t][k], dark.data(), static_cast<int>(dark.size()), modules * modules).sse;
      }
      if (sse >= second.sse) continue;
      const Hypothesis h{node.id, t, sse};
      if (sse < best.sse) {
        second = best;
        best = h;
      } else {
        second = h;
      }
    }
  }
  result.candidates = static_cast<int>(candidates.size());
  if (best.id < 0 || second.id < 0) {
    result.detail = "too few hypotheses (cells out of view)";
    return result;
  }
  result.node_id = best.id;
  result.turn = best.turn;
  result.runner_up_id = second.id;
  result.runner_up_turn = second.turn;
  result.blur_sigma_px = sigma * bin;
  const int t = best.turn;
  const double dof = std::max(1, pixels_of_turn[t] - 2 * cells_of_turn[t]);
  const double noise_variance = std::max(best.sse / dof, 1e-6);
  result.log_likelihood_ratio = (second.sse - best.sse) / (2.0 * noise_variance);
  // The best node's symbols in the cell models' module order, per cell (empty: out of view).
  std::array<std::vector<int>, 8> best_dark;
  for (int k = 1; k <= 8; ++k) {
    if (!models[pos[t][k]].usable) continue;
    const auto& bits = symbol(best.id, k);
    for (int i = 0; i < modules * modules; ++i)
      if (bits[static_cast<std::size_t>(i)]) best_dark[k - 1].push_back(perm[t][static_cast<std::size_t>(i)]);
  }
  // Would another symbol than any map node's explain the cells better? (A sticker missing from the
  // map, or a misprint, matches the map node that shares most of its payload.) The interior is
  // searched in the cell model's order; the turn maps the border onto itself.
  double free_sse = solid_sse[t];
  for (int k = 1; k <= 8; ++k)
    if (models[pos[t][k]].usable) free_sse += locallyBestSse(models[pos[t][k]], best_dark[k - 1], modules);
  const double free_variance = std::max(free_sse / dof, 1e-6);
  result.misfit = (best.sse - free_sse) / (2.0 * free_variance);
  std::ostringstream detail;
  detail << "node " << best.id << " turn " << best.turn << " over " << second.id << " turn " << second.turn
         << ": log-likelihood ratio " << result.log_likelihood_ratio << ", misfit " << result.misfit << ", " << result.module_px
         << " px/module, blur " << result.blur_sigma_px << " px";
  result.detail = detail.str();
  if (result.log_likelihood_ratio < params_.min_log_likelihood_ratio) {
    result.detail += "; ratio below min_log_likelihood_ratio";
    return result;
  }
  if (result.misfit > params_.max_misfit_share * result.log_likelihood_ratio) {
    result.detail += "; a symbol outside the map fits better (max_misfit_share): a node missing from the map?";
    return result;
  }
  // The cells the best hypothesis explains are its matched codes.
  const cv::Matx33d raw_from_node = raw_from_lattice * planeTurn(t);
  for (int k = 1; k <= 8; ++k) {
    const CellModel& cell = models[pos[t][k]];
    if (!cell.usable) continue;
    const Fit fit = fitCell(cell, best_dark[k - 1], modules * modules);
    if (fit.explained < params_.min_cell_explained) continue;
    MatchedCode code;
    code.cell = k;
    code.explained = fit.explained;
    const auto c = model_.cellCentre(k);
    const double half = model_.cell_size / 2;
    // RawCode's order: the finder L's corner (-x, -y), its bottom arm's end (+x, -y), the opposite
    // corner, its left arm's end (-x, +y).
    const double corner_x[4] = {-half, half, half, -half}, corner_y[4] = {-half, -half, half, half};
    cv::Point2f sum(0, 0);
    for (int i = 0; i < 4; ++i) {
      const cv::Vec3d p = raw_from_node * cv::Vec3d(c[0] + corner_x[i], c[1] + corner_y[i], 1.0);
      code.corners[static_cast<std::size_t>(i)] =
          cv::Point2f(static_cast<float>(p[0] / p[2]), static_cast<float>(p[1] / p[2]));
      sum += code.corners[static_cast<std::size_t>(i)];
    }
    code.centre = sum * 0.25f;
    result.codes.push_back(code);
  }
  result.matched = result.codes.size() >= 2;
  if (!result.matched) result.detail += "; fewer than 2 cells explained";
  return result;
}

}  // namespace ground_node_localization
