// Verification under heavy motion blur (GridFinder::fitBlurred): when the exposure smears each cell
// over a pitch or more, the cells of a column run into one band and no lattice answers. The whole
// sticker still shows: its white square, the solid orientation cell and the codes' mean grey,
// smeared along the predicted travel. That picture, placed by the prediction, is aligned to the
// image (a translation search, then Gauss-Newton on a similarity correction and the three grey levels:
// black ink, white paper, floor), and the node's cells follow from the corrected placement.
#include <algorithm>
#include <cmath>
#include <sstream>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "ground_node_localization/grid_finder.h"

namespace ground_node_localization {

namespace {

constexpr double kMaxSmearPitches = 5.0;     // longer smears are not fitted
// The smear's length is searched over these factors of the predicted one: the predicted vector is the
// odometry's motion times exposure_s, which a camera's auto-exposure (or a default) can get wrong.
constexpr double kSmearFactors[] = {0.5, 0.75, 1.0, 1.5, 2.0, kBlurFitMaxSmearFactor};
constexpr double kMaxSmearFactor = kBlurFitMaxSmearFactor;
constexpr int kSmearFactorCount = sizeof(kSmearFactors) / sizeof(kSmearFactors[0]);
constexpr int kMaxWorkPixels = 250 * 250;    // the fit's region at work scale, at most
constexpr double kConvergedRawPx = 0.1;      // Gauss-Newton stops when a step moves the sticker less (raw pixels)

// The sticker's albedo at node-plane point (x, y) metres: 1 white paper, 0 the solid cell 0, 0.5 a
// code (a DataMatrix is about half dark modules), and whether the point is on the sticker at all.
struct Albedo {
  double value;
  bool on_sticker;
};

Albedo stickerAlbedo(const NodeModel& model, double x, double y) {
  const double half = 0.5 * model.sticker_size;
  if (!(std::abs(x) <= half && std::abs(y) <= half)) return {0.0, false};
  // The nearest cell centre ((c - 1) * pitch, (1 - r) * pitch) and whether the point is on its square.
  const double cx = std::round(x / model.cell_pitch), cy = std::round(y / model.cell_pitch);
  if (std::abs(cx) <= 1 && std::abs(cy) <= 1 && std::abs(x - cx * model.cell_pitch) <= 0.5 * model.cell_size &&
      std::abs(y - cy * model.cell_pitch) <= 0.5 * model.cell_size)
    return {cx == -1 && cy == 1 ? 0.0 : 0.5, true};  // cell 0 (top left, (-pitch, +pitch)) is solid
  return {1.0, true};
}

// A normalised line kernel of `length` pixels along `direction` (unit), anti-aliased by splatting.
cv::Mat lineKernel(double length, const cv::Point2d& direction) {
  const int half = static_cast<int>(std::ceil(0.5 * length)) + 1;
  cv::Mat kernel(2 * half + 1, 2 * half + 1, CV_32F, cv::Scalar(0));
  const int steps = std::max(2, static_cast<int>(std::ceil(4 * length)));
  for (int i = 0; i <= steps; ++i) {
    const double t = -0.5 * length + length * i / steps;
    const double x = half + t * direction.x, y = half + t * direction.y;
    const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
    const double fx = x - x0, fy = y - y0;
    kernel.at<float>(y0, x0) += static_cast<float>((1 - fx) * (1 - fy));
    kernel.at<float>(y0, x0 + 1) += static_cast<float>(fx * (1 - fy));
    kernel.at<float>(y0 + 1, x0) += static_cast<float>((1 - fx) * fy);
    kernel.at<float>(y0 + 1, x0 + 1) += static_cast<float>(fx * fy);
  }
  kernel /= cv::sum(kernel)[0];
  return kernel;
}

}  // namespace

namespace {

double predictedPitchPx(const GridPrediction& prediction) {
  return 0.5 * (cv::norm(prediction.cells_px[3] - prediction.cells_px[5]) +
                cv::norm(prediction.cells_px[1] - prediction.cells_px[7])) / 2.0;
}

// The peak of the correlation over the discrete smear factors, refined by the parabola through the best
// and its two neighbours (the factors are unevenly spaced); the best factor itself at either end.
double refinedSmearFactor(const double (&correlation)[kSmearFactorCount]) {
  int best = 0;
  for (int k = 1; k < kSmearFactorCount; ++k)
    if (correlation[k] > correlation[best]) best = k;
  if (best == 0 || best == kSmearFactorCount - 1) return kSmearFactors[best];
  const double x0 = kSmearFactors[best - 1], x1 = kSmearFactors[best], x2 = kSmearFactors[best + 1];
  const double y0 = correlation[best - 1], y1 = correlation[best], y2 = correlation[best + 1];
  const double d0 = (y1 - y0) / (x1 - x0), d1 = (y2 - y1) / (x2 - x1);
  const double curvature = (d1 - d0) / (x2 - x0);  // half the second derivative
  if (!(curvature < 0) || !std::isfinite(curvature)) return x1;
  const double vertex = 0.5 * (x0 + x1) - d0 / (2.0 * curvature);
  return std::min(std::max(vertex, x0), x2);
}

}  // namespace

bool GridFinder::blurCallsForModel(const GridPrediction& prediction, double smear_factor) const {
  if (params_.blur_fit_min_pitches <= 0) return false;
  const double min_pitches = params_.blur_fit_min_pitches;
  const double pitch_raw = predictedPitchPx(prediction);
  const double blur = cv::norm(prediction.blur_px);
  // Past a few pitches of smear (a sticker is 3.3 pitches wide) the picture is a grey streak: no fit.
  return std::isfinite(blur) && std::isfinite(pitch_raw) && pitch_raw > 0 && std::isfinite(smear_factor) &&
         smear_factor * blur >= min_pitches * pitch_raw && blur <= kMaxSmearPitches * pitch_raw;
}

bool GridFinder::fittedSmearCallsForModel(const GridPrediction& prediction, const NodeGrid& grid) const {
  return grid.found && grid.by_blur_model && grid.smear_factor > 0 && blurCallsForModel(prediction, grid.smear_factor);
}

NodeGrid GridFinder::fitBlurred(const cv::Mat& image, const GridPrediction& prediction) const {
  // OpenCV asserts on shapes a broken prediction could still reach: a refusal, never a throw.
  try {
    return fitBlurredUnchecked(image, prediction);
  } catch (const cv::Exception& e) {
    NodeGrid refused;
    refused.labelled = true;
    refused.cell_found.fill(false);
    refused.reason = FailureReason::kNoGrid;
    refused.detail = std::string("blur model: OpenCV refused the prediction (") + e.what() + ")";
    return refused;
  }
}

NodeGrid GridFinder::fitBlurredUnchecked(const cv::Mat& image, const GridPrediction& prediction) const {
  NodeGrid result;
  result.labelled = true;
  result.cell_found.fill(false);
  Stopwatch lap;
  auto fail = [&](FailureReason reason, const std::string& detail) {
    result.found = false;
    result.reason = reason;
    result.detail = "blur model: " + detail;
    result.times.push_back({"verify_blurred", lap.lapMs()});
    return result;
  };
  if (image.empty() || image.type() != CV_8UC1) return fail(FailureReason::kBadImage, "need mono8");
  if (!(prediction.code_px > 1.0) || !std::isfinite(prediction.code_px))
    return fail(FailureReason::kNoGrid, "no usable predicted code size");
  for (const auto& c : prediction.corners_px)
    if (!std::isfinite(c.x) || !std::isfinite(c.y)) return fail(FailureReason::kNoGrid, "predicted corners not finite");
  for (const auto& c : prediction.cells_px)
    if (!std::isfinite(c.x) || !std::isfinite(c.y)) return fail(FailureReason::kNoGrid, "predicted cells not finite");
  const double blur_raw = cv::norm(prediction.blur_px);
  if (!std::isfinite(blur_raw)) return fail(FailureReason::kNoGrid, "predicted blur not finite");

  // Work scale: a code of about work_code_px / 2 pixels is plenty for a picture without modules.
  const double scale = std::min(1.0, 0.5 * params_.work_code_px / prediction.code_px);
  const double blur_work = blur_raw * scale;
  const double pitch_raw = 0.25 * (cv::norm(prediction.cells_px[3] - prediction.cells_px[4]) +
                                   cv::norm(prediction.cells_px[5] - prediction.cells_px[4]) +
                                   cv::norm(prediction.cells_px[1] - prediction.cells_px[4]) +
                                   cv::norm(prediction.cells_px[7] - prediction.cells_px[4]));
  // The picture's footprint: the sticker, its smear, and half a pitch of floor around; in doubles and
  // clamped to just around the image before any cast (a prediction may lie anywhere).
  double lo_x = prediction.corners_px[0].x, hi_x = lo_x, lo_y = prediction.corners_px[0].y, hi_y = lo_y;
  for (const auto& c : prediction.corners_px)
    lo_x = std::min(lo_x, double(c.x)), hi_x = std::max(hi_x, double(c.x)), lo_y = std::min(lo_y, double(c.y)),
    hi_y = std::max(hi_y, double(c.y));
  const double pad = 0.5 * pitch_raw + 0.5 * kMaxSmearFactor * blur_raw + 1.0;
  auto clampX = [&](double x) { return std::min(std::max(x, -1.0), image.cols + 1.0); };
  auto clampY = [&](double y) { return std::min(std::max(y, -1.0), image.rows + 1.0); };
  const cv::Rect2d footprint_raw(cv::Point2d(clampX(lo_x - pad), clampY(lo_y - pad)),
                                 cv::Point2d(clampX(hi_x + pad), clampY(hi_y + pad)));
  const double radius_raw = std::min(std::max(1.0, prediction.search_radius_px), double(image.cols + image.rows));
  const cv::Point2d roi_tl(clampX(footprint_raw.x - radius_raw), clampY(footprint_raw.y - radius_raw));
  const cv::Point2d roi_br(clampX(footprint_raw.br().x + radius_raw), clampY(footprint_raw.br().y + radius_raw));
  const cv::Rect roi = clipToImage(cv::Rect(cv::Point(static_cast<int>(std::floor(roi_tl.x)), static_cast<int>(std::floor(roi_tl.y))),
                                            cv::Point(static_cast<int>(std::ceil(roi_br.x)) + 1, static_cast<int>(std::ceil(roi_br.y)) + 1)),
                                   image.size());
  if (roi.width < 16 || roi.height < 16) return fail(FailureReason::kNodeAtBorder, "the predicted sticker is outside the image");
  if (blur_raw > kMaxSmearPitches * pitch_raw || !(pitch_raw > 1.0) || !(blur_raw > 0.0))
    return fail(FailureReason::kNoGrid, "the predicted smear is too long to fit");
  if (static_cast<double>(roi.width) * roi.height * scale * scale > kMaxWorkPixels)
    return fail(FailureReason::kNoGrid, "the predicted window is too large for the fit");
  // The whole sticker in view: the picture's edges are what place it along the smear. The fit reads
  // only the image, so a sticker the border cuts is not fitted as one that ends there, but its placement
  // then rests on the sides in view: only with the side check (blur_fit_max_side_shift) on, which
  // refuses a placement one side holds against the rest.
  if (!(params_.blur_fit_max_side_shift > 0))
    for (const auto& c : prediction.corners_px)
      if (!(c.x >= 0 && c.y >= 0 && c.x <= image.cols - 1 && c.y <= image.rows - 1))
        return fail(FailureReason::kNodeAtBorder, "the predicted sticker is not wholly in view");
  if (std::abs(cv::contourArea(std::vector<cv::Point2f>(prediction.corners_px.begin(), prediction.corners_px.end()))) <
      4.0 * pitch_raw * pitch_raw)
    return fail(FailureReason::kNoGrid, "the predicted sticker is degenerate");
  const cv::Size work_size(static_cast<int>(std::lround(roi.width * scale)), static_cast<int>(std::lround(roi.height * scale)));
  if (work_size.width < 16 || work_size.height < 16)
    return fail(FailureReason::kNodeAtBorder, "too little of the predicted sticker is in view");
  cv::Mat small, work;
  cv::resize(image(roi), small, work_size, 0, 0, scale < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
  small.convertTo(work, CV_32F);
  // The resize's own scale per axis (the rounded size), so that the mapping is exact.
  const double scale_x = static_cast<double>(work_size.width) / roi.width;
  const double scale_y = static_cast<double>(work_size.height) / roi.height;
  auto toWork = [&](const cv::Point2d& raw) {
    return cv::Point2d((raw.x - roi.x + 0.5) * scale_x - 0.5, (raw.y - roi.y + 0.5) * scale_y - 0.5);
  };
  auto toRaw = [&](const cv::Point2d& w) {
    return cv::Point2d((w.x + 0.5) / scale_x - 0.5 + roi.x, (w.y + 0.5) / scale_y - 0.5 + roi.y);
  };

  // Node plane (metres) -> work pixels at the prediction, from the sticker's four corners (the lens'
  // distortion across one sticker is negligible next to the blur).
  const double h = 0.5 * model_.sticker_size;
  const std::vector<cv::Point2f> plane{{float(-h), float(-h)}, {float(h), float(-h)}, {float(h), float(h)}, {float(-h), float(h)}};
  std::vector<cv::Point2f> corners_work;
  for (const auto& c : prediction.corners_px) corners_work.push_back(cv::Point2f(toWork(cv::Point2d(c))));
  const cv::Matx33d plane_to_work(cv::getPerspectiveTransform(plane, corners_work));
  if (!(std::abs(cv::determinant(plane_to_work)) > 0) || !std::isfinite(cv::norm(plane_to_work)))
    return fail(FailureReason::kNoGrid, "the predicted sticker is degenerate");
  const cv::Point2d centre_work = toWork(cv::Point2d(prediction.cells_px[4]));

  const cv::Point2d direction = cv::Point2d(prediction.blur_px[0], prediction.blur_px[1]) / blur_raw;
  cv::Mat kernel;  // the smear in use (chosen among kSmearFactors below)
  // The blurred albedo (paper and cells, 0 off the sticker) and the blurred floor share (1 off it)
  // with the sticker placed by `correction` (work pixels, applied after plane_to_work); `sharp_only`:
  // without the smear. Only `region` is rendered (the rest is floor): the fit reads the pixels its
  // footprint covers, and the smear reaches only its kernel's half length beyond them.
  auto render = [&](const cv::Matx33d& correction, cv::Mat* albedo, cv::Mat* floor, bool sharp_only,
                    const cv::Rect& region) {
    const cv::Matx33d work_to_plane = (correction * plane_to_work).inv();
    albedo->create(work.size(), CV_32F);
    floor->create(work.size(), CV_32F);
    albedo->setTo(0.0f);
    floor->setTo(1.0f);
    for (int y = region.y; y < region.br().y; ++y) {
      float* a_row = albedo->ptr<float>(y);
      float* f_row = floor->ptr<float>(y);
      for (int x = region.x; x < region.br().x; ++x) {
        double a = 0.0, f = 0.0;
        for (int s = 0; s < 4; ++s) {  // 2 x 2 samples per pixel
          const cv::Vec3d p = work_to_plane * cv::Vec3d(x - 0.25 + 0.5 * (s % 2), y - 0.25 + 0.5 * (s / 2), 1.0);
          const Albedo albedo_here = stickerAlbedo(model_, p[0] / p[2], p[1] / p[2]);
          a += albedo_here.value;
          f += albedo_here.on_sticker ? 0.0 : 1.0;
        }
        a_row[x] = static_cast<float>(0.25 * a);
        f_row[x] = static_cast<float>(0.25 * f);
      }
    }
    if (!kernel.empty() && !sharp_only) {
      cv::Mat a = (*albedo)(region), f = (*floor)(region);
      cv::filter2D(a, a, CV_32F, kernel, cv::Point(-1, -1), 0, cv::BORDER_REPLICATE);
      cv::filter2D(f, f, CV_32F, kernel, cv::Point(-1, -1), 0, cv::BORDER_REPLICATE);
    }
  };

  // The footprint in work pixels, and the search's reach.
  const cv::Point2d fp_tl = toWork(footprint_raw.tl()), fp_br = toWork(footprint_raw.br());
  const cv::Rect work_rect(0, 0, work.cols, work.rows);
  const cv::Rect footprint_work =
      cv::Rect(cv::Point(static_cast<int>(std::floor(fp_tl.x)), static_cast<int>(std::floor(fp_tl.y))),
               cv::Point(static_cast<int>(std::ceil(fp_br.x)), static_cast<int>(std::ceil(fp_br.y)))) &
      work_rect;
  if (footprint_work.width < 8 || footprint_work.height < 8)
    return fail(FailureReason::kNodeAtBorder, "too little of the sticker is in view");

  // 1. Translation and the smear's length: the picture at the prediction (floor at 0.4 of the paper:
  // any value between ink and paper; the correlation is blind to gain and offset), smeared by each
  // length factor, correlated over the search disc; the best pair wins.
  cv::Mat albedo, floor, sharp_albedo, sharp_floor;
  render(cv::Matx33d::eye(), &sharp_albedo, &sharp_floor, true, cv::Rect(0, 0, work.cols, work.rows));
  const double radius_work = radius_raw * scale;
  double best = -2.0, best_factor = 1.0;
  double best_by_factor[kSmearFactorCount];
  cv::Point2d shift(0, 0);
  for (int f = 0; f < kSmearFactorCount; ++f) {
    const double factor = kSmearFactors[f];
    best_by_factor[f] = -2.0;
    const double length = factor * blur_work;
    cv::Mat smear = length >= 0.5 ? lineKernel(length, direction) : cv::Mat();
    cv::Mat picture;
    if (smear.empty()) {
      picture = sharp_albedo + 0.4 * sharp_floor;
    } else {
      cv::filter2D(sharp_albedo + 0.4 * sharp_floor, picture, CV_32F, smear, cv::Point(-1, -1), 0, cv::BORDER_REPLICATE);
    }
    const cv::Mat templ = picture(footprint_work).clone();
    cv::Mat correlation;
    cv::matchTemplate(work, templ, correlation, cv::TM_CCOEFF_NORMED);
    for (int y = 0; y < correlation.rows; ++y)
      for (int x = 0; x < correlation.cols; ++x) {
        const double dx = x - footprint_work.x, dy = y - footprint_work.y;
        if (dx * dx + dy * dy > radius_work * radius_work) continue;
        const float c = correlation.at<float>(y, x);
        if (std::isfinite(c) && c > best_by_factor[f]) best_by_factor[f] = c;
        if (std::isfinite(c) && c > best) best = c, shift = cv::Point2d(dx, dy), best_factor = factor, kernel = smear;
      }
  }
  if (best < -1.0) return fail(FailureReason::kNodeAtBorder, "the search disc leaves the image");

  // 2. Gauss-Newton: similarity correction (tx, ty, scale, turn about the current centre) and the
  // grey levels m = ink + paper_gain * albedo + floor_gain * floor.
  cv::Matx33d correction(1, 0, shift.x, 0, 1, shift.y, 0, 0, 1);
  double levels[3] = {0, 0, 0};  // ink, paper gain, floor gain
  bool levels_known = false;
  double r2 = 0.0;
  cv::Matx<double, 7, 7> normal;
  double sse = 0.0;
  const bool robust = params_.blur_fit_outlier_sigmas > 0;
  cv::Mat weight;  // robust: Tukey's weight of each pixel of last_box at the last iteration
  cv::Rect last_box;
  // How far the smear and the slope (Sobel) reach beyond the pixels the fit reads, work pixels.
  const int reach = 2 + (kernel.empty() ? 0 : std::max(kernel.cols, kernel.rows) / 2 + 1);
  const double footprint_half_diagonal_work = 0.5 * std::hypot(footprint_work.width, footprint_work.height);
  int iterations = 0;
  // The last iteration's state, which the side check (blur_fit_max_side_shift) reads after the loop.
  cv::Mat gx, gy, residual;
  cv::Vec<double, 7> gradient = cv::Vec<double, 7>::all(0.0);
  cv::Vec<double, 7> last_step = cv::Vec<double, 7>::all(0.0);
  cv::Point2d last_centre = centre_work;
  cv::Matx33d last_correction = correction;
  // d model / d parameter at work pixel (x, y), the picture centred at `c`: the warp moves the picture,
  // so its slope enters with a minus sign. Similarity only (scale a, turn b): the prediction's
  // perspective (the odometry's tilt) is kept, since the smear leaves the picture's shape along the
  // travel too soft to measure a tilt.
  auto jacobianAt = [&](int x, int y, const cv::Point2d& c) {
    const double ddx = gx.at<float>(y, x), ddy = gy.at<float>(y, x);
    const double u = x - c.x, v = y - c.y;
    return cv::Vec<double, 7>(-ddx, -ddy, -(ddx * u + ddy * v), ddx * v - ddy * u, 1.0, albedo.at<float>(y, x),
                              floor.at<float>(y, x));
  };
  for (int iteration = 0; iteration < params_.blur_fit_iterations; ++iteration) {
    ++iterations;
    // The pixels the picture covers now (its footprint moved with the correction).
    const cv::Rect box = (footprint_work + cv::Point(static_cast<int>(std::lround(correction(0, 2))),
                                                     static_cast<int>(std::lround(correction(1, 2))))) &
                         cv::Rect(1, 1, work.cols - 2, work.rows - 2);
    if (box.width < 8 || box.height < 8) return fail(FailureReason::kNodeAtBorder, "the fit left the image");
    const cv::Rect region = cv::Rect(box.x - reach, box.y - reach, box.width + 2 * reach, box.height + 2 * reach) &
                            cv::Rect(0, 0, work.cols, work.rows);
    render(correction, &albedo, &floor, false, region);
    if (!levels_known) {
      // The grey levels alone at the first placement (linear least squares).
      cv::Matx33d ata = cv::Matx33d::zeros();
      cv::Vec3d atb(0, 0, 0);
      for (int y = box.y; y < box.br().y; ++y)
        for (int x = box.x; x < box.br().x; ++x) {
          const cv::Vec3d a(1.0, albedo.at<float>(y, x), floor.at<float>(y, x));
          ata += a * a.t();
          atb += a * static_cast<double>(work.at<float>(y, x));
        }
      const cv::Vec3d l = ata.solve(atb, cv::DECOMP_SVD);
      levels[0] = l[0], levels[1] = l[1], levels[2] = l[2];
      levels_known = true;
    }
    cv::Mat model = levels[0] + levels[1] * albedo + levels[2] * floor;
    cv::Sobel(model, gx, CV_32F, 1, 0, 3, 1.0 / 8);
    cv::Sobel(model, gy, CV_32F, 0, 1, 3, 1.0 / 8);
    // Tukey's weights from the residuals at this placement: an occluder over part of the sticker (a
    // pallet's edge, a shoe) is no part of the picture, and least squares would bend the placement, the
    // smear and the grey levels to explain it.
    cv::subtract(work(box), model(box), residual, cv::noArray(), CV_32F);
    last_box = box;
    if (robust) {
      weight.create(box.size(), CV_32F);
      std::vector<float> magnitudes;
      magnitudes.reserve(residual.total());
      for (int y = 0; y < residual.rows; ++y)
        for (int x = 0; x < residual.cols; ++x) magnitudes.push_back(std::abs(residual.at<float>(y, x)));
      std::nth_element(magnitudes.begin(), magnitudes.begin() + magnitudes.size() / 2, magnitudes.end());
      // The robust sigma has a floor of one grey level: a noiseless render would weigh out every pixel.
      const double robust_sigma = std::max(1.0, 1.4826 * magnitudes[magnitudes.size() / 2]);
      const double inlier_limit = params_.blur_fit_outlier_sigmas * robust_sigma;
      for (int y = 0; y < residual.rows; ++y)
        for (int x = 0; x < residual.cols; ++x) {
          const double u = residual.at<float>(y, x) / inlier_limit;
          weight.at<float>(y, x) = std::abs(u) < 1.0 ? static_cast<float>((1 - u * u) * (1 - u * u)) : 0.0f;
        }
    }
    normal = cv::Matx<double, 7, 7>::zeros();
    gradient = cv::Vec<double, 7>::all(0.0);
    // The step is composed onto the correction about the current centre.
    const cv::Point2d c(centre_work.x + correction(0, 2), centre_work.y + correction(1, 2));
    sse = 0.0;
    double sum = 0.0, sum2 = 0.0, weight_sum = 0.0;
    for (int y = box.y; y < box.br().y; ++y)
      for (int x = box.x; x < box.br().x; ++x) {
        const double w = robust ? weight.at<float>(y - box.y, x - box.x) : 1.0;
        if (w <= 0) continue;
        const double i = work.at<float>(y, x);
        const double r = residual.at<float>(y - box.y, x - box.x);
        const cv::Vec<double, 7> j = jacobianAt(x, y, c);
        const cv::Vec<double, 7> weighted_j = w * j;
        normal += weighted_j * j.t();
        gradient += r * weighted_j;
        sse += w * r * r;
        sum += w * i, sum2 += w * i * i, weight_sum += w;
      }
    // R^2 of the inliers (of every pixel in least squares), weighted as the fit weighs them.
    const double sst = sum2 - sum * sum / std::max(1e-9, weight_sum);
    r2 = sst > 0 ? 1.0 - sse / sst : 0.0;
    cv::Matx<double, 7, 7> damped = normal;
    for (int k = 0; k < 7; ++k) damped(k, k) *= 1.0 + 1e-3;
    const cv::Vec<double, 7> step = damped.solve(gradient, cv::DECOMP_SVD);
    for (int k = 0; k < 7; ++k)
      if (!std::isfinite(step[k])) return fail(FailureReason::kNoGrid, "the fit diverged");
    last_step = step, last_centre = c, last_correction = correction;
    const cv::Matx33d to_c(1, 0, -c.x, 0, 1, -c.y, 0, 0, 1), from_c(1, 0, c.x, 0, 1, c.y, 0, 0, 1);
    const cv::Matx33d delta(1 + step[2], -step[3], step[0], step[3], 1 + step[2], step[1], 0, 0, 1);
    correction = from_c * delta * to_c * correction;
    levels[0] += step[4], levels[1] += step[5], levels[2] += step[6];
    // Converged when the step moves no point of the footprint by more than kConvergedRawPx: past that
    // the steps only wobble with the picture's sampling (2 x 2 per pixel), at r^2 unchanged.
    if (std::hypot(step[0], step[1]) + (std::abs(step[2]) + std::abs(step[3])) * footprint_half_diagonal_work <
        kConvergedRawPx * scale)
      break;
  }
  const cv::Point2d moved(correction(0, 2) - shift.x, correction(1, 2) - shift.y);
  const double linear_change = std::max({std::abs(correction(0, 0) - 1), std::abs(correction(0, 1)),
                                         std::abs(correction(1, 0)), std::abs(correction(1, 1) - 1)});
  std::ostringstream stats;
  stats << "R^2 " << r2 << ", correlation " << best << ", paper " << levels[1] << " over ink, floor " << levels[2]
        << ", shift " << std::hypot(correction(0, 2), correction(1, 2)) / scale << " px, smear " << best_factor * blur_raw
        << " px (" << best_factor << " x the predicted " << blur_raw << " px), "
        << iterations << " iterations, scale "
        << std::sqrt(std::abs(cv::determinant(correction.get_minor<2, 2>(0, 0)))) << ", moved "
        << std::hypot(moved.x, moved.y) / scale << " px";
  result.detail = stats.str();
  if (!(r2 >= params_.blur_fit_min_r2))
    return fail(FailureReason::kNoGrid, "the smeared sticker does not fit (" + stats.str() + ")");
  // Robust: the inliers' share of the smeared sticker's pixels (those mostly sticker, not floor); an
  // occluder may hide part of it, not most. The weights are those of the last iteration's placement (its
  // final step moved the sticker less than kConvergedRawPx, or the iterations ran out).
  auto inlierAt = [&](int x, int y) {
    return last_box.contains(cv::Point(x, y)) && weight.at<float>(y - last_box.y, x - last_box.x) > 0.0f;
  };
  if (robust) {
    int sticker_pixels = 0, sticker_inliers = 0;
    for (int y = last_box.y; y < last_box.br().y; ++y)
      for (int x = last_box.x; x < last_box.br().x; ++x)
        if (floor.at<float>(y, x) < 0.5f) ++sticker_pixels, sticker_inliers += inlierAt(x, y);
    const double inlier_share = sticker_pixels > 0 ? double(sticker_inliers) / sticker_pixels : 0.0;
    stats << ", inliers " << inlier_share << " of the sticker";
    result.detail = stats.str();
    if (!(inlier_share >= params_.blur_fit_min_inlier_share))
      return fail(FailureReason::kNoGrid, "too much of the smeared sticker is hidden (" + stats.str() + ")");
  }
  // Leave one side's band out: one Gauss-Newton step from the last placement with those pixels gone,
  // against the step taken with them. A fit whose placement that one side holds against the rest (an
  // occluder's edge over the sticker's end, taken for that end) moves its cells by a good part of a
  // pitch; a sticker the picture explains moves by its noise. Cells outside the image are not judged.
  if (params_.blur_fit_max_side_shift > 0) {
    // Each side's share of the last iteration's normal equations: its band of the sticker past the outer
    // codes (its margin, its edge, the floor beyond). Sides 0 - 3: +x, -x, +y, -y of the node plane; a
    // corner's pixel lies in two bands.
    const double band_start_m = model_.cell_pitch + 0.5 * model_.cell_size;
    const cv::Matx33d work_to_plane = (last_correction * plane_to_work).inv();
    cv::Matx<double, 7, 7> side_normal[4];
    cv::Vec<double, 7> side_gradient[4];
    for (int side = 0; side < 4; ++side)
      side_normal[side] = cv::Matx<double, 7, 7>::zeros(), side_gradient[side] = cv::Vec<double, 7>::all(0.0);
    for (int y = last_box.y; y < last_box.br().y; ++y)
      for (int x = last_box.x; x < last_box.br().x; ++x) {
        const double w = robust ? weight.at<float>(y - last_box.y, x - last_box.x) : 1.0;
        if (w <= 0) continue;
        const cv::Vec3d q = work_to_plane * cv::Vec3d(x, y, 1.0);
        const double px = q[0] / q[2], py = q[1] / q[2];
        const bool in_band[4] = {px > band_start_m, px < -band_start_m, py > band_start_m, py < -band_start_m};
        if (!(in_band[0] || in_band[1] || in_band[2] || in_band[3])) continue;
        const cv::Vec<double, 7> j = jacobianAt(x, y, last_centre), weighted_j = w * j;
        const cv::Matx<double, 7, 7> pixel_normal = weighted_j * j.t();
        const cv::Vec<double, 7> pixel_gradient = residual.at<float>(y - last_box.y, x - last_box.x) * weighted_j;
        for (int side = 0; side < 4; ++side)
          if (in_band[side]) side_normal[side] += pixel_normal, side_gradient[side] += pixel_gradient;
      }
    const char* side_names[4] = {"+x", "-x", "+y", "-y"};
    double worst_shift_pitches = 0.0;
    int worst_side = 0;
    for (int side = 0; side < 4; ++side) {
      cv::Matx<double, 7, 7> rest = normal - side_normal[side];
      for (int k = 0; k < 7; ++k) rest(k, k) *= 1.0 + 1e-3;
      const cv::Vec<double, 7> rest_step = rest.solve(gradient - side_gradient[side], cv::DECOMP_SVD);
      const cv::Vec<double, 7> d = rest_step - last_step;
      double shift_px = 0.0;
      for (int k = 0; k < 9; ++k) {
        const cv::Point2d w = toWork(cv::Point2d(prediction.cells_px[k]));
        const cv::Vec3d at = correction * cv::Vec3d(w.x, w.y, 1.0);
        const double u = at[0] - last_centre.x, v = at[1] - last_centre.y;
        const double mx = d[0] + d[2] * u - d[3] * v, my = d[1] + d[2] * v + d[3] * u;
        shift_px = std::max(shift_px, std::hypot(mx, my) / scale);
      }
      const double shift_pitches = std::isfinite(shift_px) ? shift_px / pitch_raw : 1e9;
      if (shift_pitches > worst_shift_pitches) worst_shift_pitches = shift_pitches, worst_side = side;
    }
    stats << ", side " << side_names[worst_side] << " holds the cells " << worst_shift_pitches << " pitch";
    result.detail = stats.str();
    if (!(worst_shift_pitches <= params_.blur_fit_max_side_shift))
      return fail(FailureReason::kNoGrid,
                  "one side of the smeared sticker disagrees with the rest (an occluder's edge?) (" + stats.str() + ")");
  }
  // White paper over the floor: the sticker, not a bright patch of floor or an occluder.
  if (!(levels[1] > 0 && levels[1] > levels[2] + 8.0))
    return fail(FailureReason::kNoGrid, "no white sticker at the prediction (" + stats.str() + ")");
  if (linear_change > 0.25 || std::hypot(moved.x, moved.y) > 0.5 * pitch_raw * scale + 2.0)
    return fail(FailureReason::kNoGrid, "the fit ran away from its start (" + stats.str() + ")");

  // The cells where the corrected placement puts them, those in view counted as found.
  const double margin = kCellInViewMarginCodes * prediction.code_px;
  int found = 0;
  for (int k = 0; k < 9; ++k) {
    const cv::Point2d w = toWork(cv::Point2d(prediction.cells_px[k]));
    const cv::Vec3d moved_cell = correction * cv::Vec3d(w.x, w.y, 1.0);
    const cv::Point2d raw = toRaw(cv::Point2d(moved_cell[0], moved_cell[1]));
    result.lattice_px[k] = cv::Point2f(raw);
    result.cell_found[k] = raw.x >= margin && raw.y >= margin && raw.x <= image.cols - 1 - margin &&
                           raw.y <= image.rows - 1 - margin;
    if (result.cell_found[k] && robust) {
      // A cell under an occluder is not found: half of the pixels of its square (a code side across,
      // at the fitted placement) must be inliers.
      const double half_side = 0.5 * prediction.code_px * scale;
      int pixels = 0, inliers = 0;
      for (int y = static_cast<int>(std::floor(moved_cell[1] - half_side));
           y <= static_cast<int>(std::ceil(moved_cell[1] + half_side)); ++y)
        for (int x = static_cast<int>(std::floor(moved_cell[0] - half_side));
             x <= static_cast<int>(std::ceil(moved_cell[0] + half_side)); ++x)
          if (x >= 0 && y >= 0 && x < work.cols && y < work.rows) ++pixels, inliers += inlierAt(x, y);
      result.cell_found[k] = pixels > 0 && 2 * inliers >= pixels;
    }
    found += result.cell_found[k];
    if (result.cell_found[k]) result.peaks_px.push_back(result.lattice_px[k]);
  }
  // The prediction puts the node within search_radius_px: a fit whose centre lies further away has been
  // led off by something else (an occluder's smeared edge taken for the sticker's end), not corrected.
  const double centre_moved_px = cv::norm(cv::Point2d(result.lattice_px[4]) - cv::Point2d(prediction.cells_px[4]));
  if (!(centre_moved_px <= radius_raw))
    return fail(FailureReason::kNoGrid, "the fit left the prediction's search radius (centre " +
                                            std::to_string(centre_moved_px) + " px away, radius " +
                                            std::to_string(radius_raw) + " px; " + stats.str() + ")");
  const int min_cells = std::max(4, std::min(9, prediction.min_cells));
  if (found < min_cells)
    return fail(FailureReason::kNodeAtBorder, std::to_string(found) + " cells in view, " + std::to_string(min_cells) + " needed");
  // The cells come from one picture, not nine measurements: their error is the placement's, which
  // grows with the smear (the picture's ends are soft along the travel).
  result.pixel_sigma_px = params_.blur_fit_sigma_px + params_.blur_fit_sigma_per_blur * best_factor * blur_raw;
  result.code_px = prediction.code_px;
  result.min_cells = min_cells;
  result.by_blur_model = true;
  result.smear_factor = refinedSmearFactor(best_by_factor);
  result.prior_node_in_camera = prediction.node_in_camera;
  result.prior_tilt_sigma_rad = prediction.tilt_sigma_rad;
  result.found = true;
  result.times.push_back({"verify_blurred", lap.lapMs()});
  return result;
}

}  // namespace ground_node_localization
