#include "ground_node_localization/node_detector.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <stdexcept>

#include <opencv2/imgproc.hpp>

#include "ground_node_localization/datamatrix_encoder.h"

namespace ground_node_localization {

namespace {

// One ECC 200 symbol of `payload`, one pixel per module, dark = 0, light = 255, upright (the finder L
// on the left and bottom).
cv::Mat encodeSymbol(const std::string& payload, int code_modules) {
  const std::vector<std::uint8_t> dark = encodeDataMatrix(payload, code_modules);
  cv::Mat symbol(code_modules, code_modules, CV_8U);
  for (int r = 0; r < code_modules; ++r)
    for (int c = 0; c < code_modules; ++c) symbol.at<std::uint8_t>(r, c) = dark[r * code_modules + c] ? 0 : 255;
  return symbol;
}

double sqr(double v) { return v * v; }

// Lloyd's K-means on 2-D points with k-means++ seeding from a local RNG seeded per call: the same
// points always give the same clusters (no shared RNG state).
void kmeans2d(const std::vector<cv::Point2f>& points, int k, int attempts, std::vector<int>* labels,
              std::vector<cv::Point2f>* centres) {
  const int n = static_cast<int>(points.size());
  double best_compactness = std::numeric_limits<double>::max();
  cv::RNG rng(0x9e3779b97f4a7c15ULL);
  for (int attempt = 0; attempt < attempts; ++attempt) {
    std::vector<cv::Point2f> c;
    c.push_back(points[rng.uniform(0, n)]);
    std::vector<double> d2(n);
    while (static_cast<int>(c.size()) < k) {
      double total = 0;
      for (int i = 0; i < n; ++i) {
        double m = std::numeric_limits<double>::max();
        for (const auto& cc : c) m = std::min(m, sqr(points[i].x - cc.x) + sqr(points[i].y - cc.y));
        d2[i] = m;
        total += m;
      }
      if (total <= 0) break;
      double pick = rng.uniform(0.0, total);
      int chosen = n - 1;
      for (int i = 0; i < n; ++i) {
        pick -= d2[i];
        if (pick <= 0) {
          chosen = i;
          break;
        }
      }
      c.push_back(points[chosen]);
    }
    std::vector<int> l(n, 0);
    for (int iteration = 0; iteration < 30; ++iteration) {
      bool changed = false;
      for (int i = 0; i < n; ++i) {
        int best = 0;
        double best_d = std::numeric_limits<double>::max();
        for (int j = 0; j < static_cast<int>(c.size()); ++j) {
          const double d = sqr(points[i].x - c[j].x) + sqr(points[i].y - c[j].y);
          if (d < best_d) {
            best_d = d;
            best = j;
          }
        }
        if (l[i] != best || iteration == 0) changed = changed || l[i] != best;
        l[i] = best;
      }
      std::vector<cv::Point2d> sum(c.size(), {0, 0});
      std::vector<int> count(c.size(), 0);
      for (int i = 0; i < n; ++i) {
        sum[l[i]] += cv::Point2d(points[i]);
        ++count[l[i]];
      }
      for (std::size_t j = 0; j < c.size(); ++j)
        if (count[j]) c[j] = cv::Point2f(static_cast<float>(sum[j].x / count[j]), static_cast<float>(sum[j].y / count[j]));
      if (!changed && iteration > 0) break;
    }
    double compactness = 0;
    for (int i = 0; i < n; ++i) compactness += sqr(points[i].x - c[l[i]].x) + sqr(points[i].y - c[l[i]].y);
    if (compactness < best_compactness) {
      best_compactness = compactness;
      *labels = l;
      *centres = c;
    }
  }
}

}  // namespace

std::string NodeDetectorParams::validate() const {
  std::ostringstream why;
  auto check = [&why](bool ok, const char* name, double value, const char* range) {
    if (!ok && why.tellp() == 0) why << name << " = " << value << ": must be " << range;
  };
  check(decimation >= 1 && decimation <= 8, "decimation", decimation, "in [1, 8]");
  check(orb_max_features >= 50 && orb_max_features <= 10000, "orb_max_features", orb_max_features, "in [50, 10000]");
  check(orb_fast_threshold >= 1 && orb_fast_threshold <= 100, "orb_fast_threshold", orb_fast_threshold, "in [1, 100]");
  check(orb_levels >= 1 && orb_levels <= 8, "orb_levels", orb_levels, "in [1, 8]");
  check(orb_scale_factor >= 1.05 && orb_scale_factor <= 2.0, "orb_scale_factor", orb_scale_factor, "in [1.05, 2]");
  check(max_match_distance >= 1 && max_match_distance <= 256, "max_match_distance", max_match_distance, "in [1, 256]");
  check(match_ratio >= 0 && match_ratio <= 1, "match_ratio", match_ratio, "in [0, 1]");
  check(reference_squeeze >= 0 && reference_squeeze < 1, "reference_squeeze", reference_squeeze, "in [0, 1)");
  check(max_clusters >= 1 && max_clusters <= 3, "max_clusters", max_clusters, "in [1, 3]");
  check(kmeans_attempts >= 1 && kmeans_attempts <= 10, "kmeans_attempts", kmeans_attempts, "in [1, 10]");
  check(cluster_merge_distance >= 0 && cluster_merge_distance <= 10, "cluster_merge_distance",
        cluster_merge_distance, "in [0, 10]");
  check(min_cluster_features >= 1 && min_cluster_features <= 1000, "min_cluster_features", min_cluster_features,
        "in [1, 1000]");
  check(min_node_distance_m >= 0.1 && min_node_distance_m <= 10, "min_node_distance_m", min_node_distance_m,
        "in [0.1, 10]");
  check(max_node_distance_m >= min_node_distance_m && max_node_distance_m <= 20, "max_node_distance_m",
        max_node_distance_m, "in [min_node_distance_m, 20]");
  check(roi_margin >= 1 && roi_margin <= 4, "roi_margin", roi_margin, "in [1, 4]");
  check(bright_square_min_contrast >= 0 && bright_square_min_contrast <= 1, "bright_square_min_contrast",
        bright_square_min_contrast, "in [0, 1]");
  check(blur_alpha >= 0 && blur_alpha <= 100, "blur_alpha", blur_alpha, "in [0, 100]");
  check(blur_gaussian_sigma_px >= 0 && blur_gaussian_sigma_px <= 5, "blur_gaussian_sigma_px", blur_gaussian_sigma_px,
        "in [0, 5]");
  return why.str();
}

cv::Mat NodeDetector::renderReferenceNode(const NodeModel& model, long long node_id, double module_px) {
  const double px_per_m = module_px / model.moduleSize();
  const int sticker_px = static_cast<int>(std::lround(model.sticker_size * px_per_m));
  const int border_px = std::max(8, sticker_px / 4);  // a surround, so that the sticker's edge is a feature too
  const int side = sticker_px + 2 * border_px;
  // Surround at mid-grey: the floor's brightness is unknown, only the contrast sign matters.
  cv::Mat image(side, side, CV_8U, cv::Scalar(110));
  image(cv::Rect(border_px, border_px, sticker_px, sticker_px)).setTo(235);
  const int code_px = static_cast<int>(std::lround(model.cell_size * px_per_m));
  const double centre = side / 2.0;
  for (int cell = 0; cell < 9; ++cell) {
    const auto xy = model.cellCentre(cell);
    // Node +y is up in a top view, image rows run down.
    const int x0 = static_cast<int>(std::lround(centre + xy[0] * px_per_m - code_px / 2.0));
    const int y0 = static_cast<int>(std::lround(centre - xy[1] * px_per_m - code_px / 2.0));
    const cv::Rect rect(x0, y0, code_px, code_px);
    if (cell == 0) {
      image(rect).setTo(20);
      continue;
    }
    cv::Mat symbol = encodeSymbol(model.payload(node_id, cell), model.code_modules);
    cv::Mat scaled;
    cv::resize(symbol, scaled, rect.size(), 0, 0, cv::INTER_AREA);
    scaled = scaled * (215.0 / 255.0) + 20;  // print contrast, not pure black and white
    scaled.copyTo(image(rect));
  }
  return image;
}

double NodeDetector::focusMeasure(const cv::Mat& region_mono8, double gaussian_sigma_px, double* mean_intensity) {
  if (region_mono8.empty()) {
    if (mean_intensity) *mean_intensity = 0;
    return 0;
  }
  cv::Mat smoothed;
  if (gaussian_sigma_px > 0) cv::GaussianBlur(region_mono8, smoothed, cv::Size(0, 0), gaussian_sigma_px);
  else smoothed = region_mono8;
  cv::Mat laplacian;
  cv::Laplacian(smoothed, laplacian, CV_16S, 1);
  cv::Scalar mean, stddev;
  cv::meanStdDev(laplacian, mean, stddev);
  if (mean_intensity) *mean_intensity = cv::mean(region_mono8)[0];
  return stddev[0] * stddev[0];
}

NodeDetector::NodeDetector(const NodeModel& model, const NodeDetectorParams& params, const cv::Mat& reference_mono8)
    : model_(model), params_(params) {
  const std::string error = params.validate();
  if (!error.empty()) throw std::invalid_argument("NodeDetector: " + error);
  orb_ = cv::ORB::create(params.orb_max_features, static_cast<float>(params.orb_scale_factor), params.orb_levels,
                         15, 0, 2, cv::ORB::HARRIS_SCORE, 31, params.orb_fast_threshold);
  user_reference_ = reference_mono8.clone();
}

void NodeDetector::buildReference(const CameraModel& camera) {
  // The reference's scale: the node at the geometric middle of the distance range, in the
  // decimated frame; ORB's reference pyramid spans the rest of the range.
  const double nominal_distance = std::sqrt(params_.min_node_distance_m * params_.max_node_distance_m);
  const double module_px = camera.fx() * model_.moduleSize() / nominal_distance / params_.decimation;
  cv::Mat reference;
  if (!user_reference_.empty()) {
    reference = user_reference_;
    if (reference.channels() != 1) cv::cvtColor(user_reference_, reference, cv::COLOR_BGR2GRAY);
  } else {
    // Render large and shrink with area averaging, like the camera integrates a pixel.
    const int oversample = 4;
    cv::Mat large = renderReferenceNode(model_, 12345 % (model_.maxId() + 1), module_px * oversample);
    cv::resize(large, reference, cv::Size(), 1.0 / oversample, 1.0 / oversample, cv::INTER_AREA);
  }
  const double range = params_.max_node_distance_m / params_.min_node_distance_m;
  const int levels = std::max(1, std::min(8, static_cast<int>(std::ceil(std::log(range) / std::log(1.3))) + 1));
  cv::Ptr<cv::ORB> reference_orb = cv::ORB::create(400, 1.3f, levels, 7, 0, 2, cv::ORB::HARRIS_SCORE, 31, 5);
  // Upscale the reference so that its pyramid starts at the nearest distance.
  const double up = std::sqrt(range);
  cv::Mat reference_large;
  cv::resize(reference, reference_large, cv::Size(), up, up, cv::INTER_LINEAR);
  reference_keypoints_.clear();
  reference_orb->detectAndCompute(reference_large, cv::noArray(), reference_keypoints_, reference_descriptors_);
  // Oblique views squeeze the node along one image axis; ORB is rotation- but not
  // affine-invariant, so a squeezed copy of the reference adds the features such views show.
  if (params_.reference_squeeze > 0 && params_.reference_squeeze < 1) {
    cv::Mat squeezed;
    cv::resize(reference_large, squeezed, cv::Size(), 1.0, params_.reference_squeeze, cv::INTER_AREA);
    std::vector<cv::KeyPoint> keypoints;
    cv::Mat descriptors;
    reference_orb->detectAndCompute(squeezed, cv::noArray(), keypoints, descriptors);
    if (!descriptors.empty()) {
      reference_keypoints_.insert(reference_keypoints_.end(), keypoints.begin(), keypoints.end());
      cv::vconcat(reference_descriptors_, descriptors, reference_descriptors_);
    }
  }
  reference_fx_ = camera.fx();
}

NodeDetectorResult NodeDetector::detect(const cv::Mat& image, const CameraModel& camera) {
  NodeDetectorResult result = detectWithOrb(image, camera);
  const bool no_node = result.reason == FailureReason::kNoFeatures || result.reason == FailureReason::kTooFewFeatures;
  if (no_node && params_.bright_square_fallback && result.frame_keypoints >= 0) brightSquareFallback(image, camera, &result);
  return result;
}

void NodeDetector::brightSquareFallback(const cv::Mat& image, const CameraModel& camera, NodeDetectorResult* result) {
  // Motion blur smears the corners ORB needs, not the sticker: a bright square (white paper)
  // on a darker floor. Box means on a coarse frame (integral image) at the sticker sizes the
  // camera geometry allows: inner square against the ring around it. The grid stage verifies.
  Stopwatch lap;
  const double sticker_far = camera.fx() * model_.sticker_size / params_.max_node_distance_m;
  const double sticker_near = camera.fx() * model_.sticker_size / params_.min_node_distance_m;
  // A power of two that keeps the farthest sticker >= 10 px (OpenCV's integer-factor area resize is fast).
  int factor = 1;
  while (factor * 2 <= sticker_far / 10.0 && factor < 32) factor *= 2;
  cv::Mat coarse, integral;
  cv::resize(image, coarse, cv::Size(image.cols / factor, image.rows / factor), 0, 0, cv::INTER_AREA);
  cv::integral(coarse, integral, CV_64F);
  auto box = [&](int x0, int y0, int x1, int y1) {  // sum over [x0, x1) x [y0, y1)
    return integral.at<double>(y1, x1) - integral.at<double>(y0, x1) - integral.at<double>(y1, x0) +
           integral.at<double>(y0, x0);
  };
  double best_contrast = 0, best_side = 0;
  cv::Point2d best_centre;
  for (double side = sticker_far / factor; side <= sticker_near / factor * 1.01; side *= std::sqrt(2.0)) {
    // A turned sticker covers at least the inscribed square of side / sqrt(2).
    const int inner = std::max(2, static_cast<int>(std::lround(side / std::sqrt(2.0))));
    const int outer = static_cast<int>(std::lround(side * 1.6));
    const int step = std::max(1, inner / 4);
    for (int y = outer / 2; y + (outer + 1) / 2 < coarse.rows; y += step) {
      for (int x = outer / 2; x + (outer + 1) / 2 < coarse.cols; x += step) {
        const int ix0 = x - inner / 2, iy0 = y - inner / 2, ox0 = x - outer / 2, oy0 = y - outer / 2;
        const double inner_sum = box(ix0, iy0, ix0 + inner, iy0 + inner);
        const double outer_sum = box(ox0, oy0, ox0 + outer, oy0 + outer);
        const double inner_mean = inner_sum / (inner * inner);
        const double ring_mean = (outer_sum - inner_sum) / (outer * outer - inner * inner);
        const double contrast = (inner_mean - ring_mean) / (inner_mean + ring_mean + 1.0);
        if (contrast > best_contrast) {
          best_contrast = contrast;
          best_side = side;
          best_centre = cv::Point2d((x + 0.5) * factor - 0.5, (y + 0.5) * factor - 0.5);
        }
      }
    }
  }
  result->times.push_back({"bright_square", lap.lapMs()});
  if (best_contrast < params_.bright_square_min_contrast) return;
  const double sticker_estimate = best_side * factor;
  NodeRoi roi = result->roi;  // keeps ORB's clusters for the annotation
  roi.centre = cv::Point2f(best_centre);
  roi.sticker_px = static_cast<float>(sticker_estimate);
  roi.min_code_px = static_cast<float>(camera.fx() * model_.cell_size / params_.max_node_distance_m);
  roi.max_code_px = static_cast<float>(camera.fx() * model_.cell_size / params_.min_node_distance_m);
  roi.feature_count = 0;
  const double side = params_.roi_margin * sticker_estimate;
  const cv::Rect unclipped(static_cast<int>(std::lround(best_centre.x - side / 2)),
                           static_cast<int>(std::lround(best_centre.y - side / 2)), static_cast<int>(std::lround(side)),
                           static_cast<int>(std::lround(side)));
  roi.rect = unclipped & cv::Rect(0, 0, image.cols, image.rows);
  roi.at_border = roi.rect != unclipped;
  if (roi.rect.area() == 0) return;
  const int focus_side = static_cast<int>(std::lround(sticker_estimate));
  const cv::Rect focus_rect = cv::Rect(static_cast<int>(std::lround(best_centre.x - focus_side / 2.0)),
                                       static_cast<int>(std::lround(best_centre.y - focus_side / 2.0)), focus_side,
                                       focus_side) &
                              roi.rect;
  double mean_intensity = 0;
  const double focus = focusMeasure(image(focus_rect.area() > 0 ? focus_rect : roi.rect),
                                    params_.blur_gaussian_sigma_px, &mean_intensity);
  // Only for blur: on a sharp square ORB would have found its corners, so the features' verdict
  // (min_cluster_features) stands.
  if (focus > params_.blur_alpha * mean_intensity) {
    result->times.push_back({"focus", lap.lapMs()});
    return;
  }
  roi.focus_measure = static_cast<float>(focus);
  roi.mean_intensity = static_cast<float>(mean_intensity);
  roi.sharp = false;
  result->roi = roi;
  result->found = true;
  result->reason = FailureReason::kNone;
  result->detail = "ORB: " + result->detail + "; a bright square of contrast " + std::to_string(best_contrast) +
                   " stands in (blur?)";
  result->times.push_back({"focus", lap.lapMs()});
}

NodeDetectorResult NodeDetector::detectWithOrb(const cv::Mat& image, const CameraModel& camera) {
  NodeDetectorResult result;
  Stopwatch lap;
  if (image.empty() || image.type() != CV_8UC1) {
    result.reason = FailureReason::kBadImage;
    result.detail = "need a non-empty mono8 image";
    return result;
  }
  if (!camera.valid()) {
    result.reason = FailureReason::kBadCalibration;
    result.detail = "no valid camera model";
    return result;
  }
  if (reference_fx_ != camera.fx()) buildReference(camera);
  if (reference_descriptors_.empty()) {
    result.reason = FailureReason::kNoFeatures;
    result.detail = "the reference node image has no ORB features";
    return result;
  }
  // --- decimate
  const int d = params_.decimation;
  const cv::Mat* orb_input = &image;
  if (d > 1) {
    cv::resize(image, decimated_, cv::Size(image.cols / d, image.rows / d), 0, 0, cv::INTER_AREA);
    orb_input = &decimated_;
  }
  result.times.push_back({"decimate", lap.lapMs()});
  // --- ORB
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;
  orb_->detectAndCompute(*orb_input, cv::noArray(), keypoints, descriptors);
  result.frame_keypoints = static_cast<int>(keypoints.size());
  result.times.push_back({"orb", lap.lapMs()});
  // --- match
  std::vector<cv::Point2f> matched;
  if (!keypoints.empty()) {
    if (params_.match_ratio > 0) {
      std::vector<std::vector<cv::DMatch>> knn;
      matcher_.knnMatch(descriptors, reference_descriptors_, knn, 2);
      for (const auto& m : knn) {
        if (m.empty() || m[0].distance > params_.max_match_distance) continue;
        if (m.size() > 1 && m[0].distance > params_.match_ratio * m[1].distance) continue;
        matched.push_back(keypoints[m[0].queryIdx].pt);
      }
    } else {
      std::vector<cv::DMatch> matches;
      matcher_.match(descriptors, reference_descriptors_, matches);
      for (const auto& m : matches)
        if (m.distance <= params_.max_match_distance) matched.push_back(keypoints[m.queryIdx].pt);
    }
  }
  // Keypoints back to raw pixels (pixel centres: x_raw = (x + 0.5) * d - 0.5).
  for (auto& p : matched) p = cv::Point2f((p.x + 0.5f) * d - 0.5f, (p.y + 0.5f) * d - 0.5f);
  result.matched_keypoints = static_cast<int>(matched.size());
  result.times.push_back({"match", lap.lapMs()});
  if (matched.empty()) {
    result.reason = FailureReason::kNoFeatures;
    result.detail = std::to_string(result.frame_keypoints) + " keypoints, none matches the reference";
    return result;
  }
  // --- cluster
  const int k = std::min<int>(params_.max_clusters, static_cast<int>(matched.size()));
  std::vector<int> labels;
  std::vector<cv::Point2f> centres;
  kmeans2d(matched, k, params_.kmeans_attempts, &labels, &centres);
  // Per-cluster statistics, then merge clusters closer than cluster_merge_distance RMS radii.
  std::vector<int> group(centres.size());
  for (std::size_t j = 0; j < group.size(); ++j) group[j] = static_cast<int>(j);
  auto statistics = [&](std::vector<FeatureCluster>* clusters) {
    clusters->assign(centres.size(), FeatureCluster());
    std::vector<cv::Point2d> sum(centres.size(), {0, 0});
    for (std::size_t i = 0; i < matched.size(); ++i) {
      sum[group[labels[i]]] += cv::Point2d(matched[i]);
      ++(*clusters)[group[labels[i]]].feature_count;
    }
    for (std::size_t j = 0; j < clusters->size(); ++j) {
      auto& c = (*clusters)[j];
      if (c.feature_count) c.centre = cv::Point2f(sum[j] * (1.0 / c.feature_count));
    }
    std::vector<double> r2(centres.size(), 0);
    for (std::size_t i = 0; i < matched.size(); ++i) {
      const auto& c = (*clusters)[group[labels[i]]];
      r2[group[labels[i]]] += sqr(matched[i].x - c.centre.x) + sqr(matched[i].y - c.centre.y);
    }
    for (std::size_t j = 0; j < clusters->size(); ++j) {
      auto& c = (*clusters)[j];
      if (c.feature_count) c.rms_radius_px = static_cast<float>(std::sqrt(r2[j] / c.feature_count));
    }
  };
  std::vector<FeatureCluster> clusters;
  for (bool merged = true; merged;) {
    merged = false;
    statistics(&clusters);
    for (std::size_t a = 0; a < clusters.size() && !merged; ++a) {
      for (std::size_t b = a + 1; b < clusters.size() && !merged; ++b) {
        if (!clusters[a].feature_count || !clusters[b].feature_count) continue;
        const double distance = cv::norm(clusters[a].centre - clusters[b].centre);
        const double limit = params_.cluster_merge_distance * std::max(clusters[a].rms_radius_px, clusters[b].rms_radius_px);
        if (distance < limit) {
          for (auto& g : group)
            if (g == static_cast<int>(b)) g = static_cast<int>(a);
          merged = true;
        }
      }
    }
  }
  std::vector<int> order;
  for (std::size_t j = 0; j < clusters.size(); ++j)
    if (clusters[j].feature_count) order.push_back(static_cast<int>(j));
  std::stable_sort(order.begin(), order.end(),
                   [&](int a, int b) { return clusters[a].feature_count > clusters[b].feature_count; });
  for (int j : order) result.roi.clusters.push_back(clusters[j]);
  if (params_.keep_keypoints) {
    result.keypoints_px = matched;
    std::vector<int> rank(clusters.size(), -1);
    for (std::size_t r = 0; r < order.size(); ++r) rank[order[r]] = static_cast<int>(r);
    for (std::size_t i = 0; i < matched.size(); ++i) result.keypoint_cluster.push_back(rank[group[labels[i]]]);
  }
  const FeatureCluster& best = result.roi.clusters.front();
  result.roi.centre = best.centre;
  result.roi.feature_count = best.feature_count;
  // Sizes from the camera geometry and the node model.
  const double sticker_far = camera.fx() * model_.sticker_size / params_.max_node_distance_m;
  const double sticker_near = camera.fx() * model_.sticker_size / params_.min_node_distance_m;
  result.roi.min_code_px = static_cast<float>(camera.fx() * model_.cell_size / params_.max_node_distance_m);
  result.roi.max_code_px = static_cast<float>(camera.fx() * model_.cell_size / params_.min_node_distance_m);
  // Features sit on the codes, which cover the central (2 * pitch + cell) square of the sticker;
  // a uniform square of side a has an RMS radius of a / sqrt(6).
  // The median distance from the centre (robust to the floor features a cluster picks up) of a
  // uniform square of side a is 0.3826 a.
  std::vector<float> distances;
  for (std::size_t i = 0; i < matched.size(); ++i)
    if (order.front() == group[labels[i]]) distances.push_back(static_cast<float>(cv::norm(matched[i] - best.centre)));
  std::nth_element(distances.begin(), distances.begin() + distances.size() / 2, distances.end());
  const double median_distance = distances.empty() ? 0.0 : distances[distances.size() / 2];
  const double features_to_sticker = model_.sticker_size / (0.3826 * (2 * model_.cell_pitch + model_.cell_size));
  const double sticker_estimate =
      std::max(sticker_far, std::min(sticker_near, median_distance * features_to_sticker));
  result.roi.sticker_px = static_cast<float>(sticker_estimate);
  const double side = params_.roi_margin * sticker_estimate;
  const cv::Rect unclipped(static_cast<int>(std::lround(best.centre.x - side / 2)),
                           static_cast<int>(std::lround(best.centre.y - side / 2)), static_cast<int>(std::lround(side)),
                           static_cast<int>(std::lround(side)));
  result.roi.rect = unclipped & cv::Rect(0, 0, image.cols, image.rows);
  result.roi.at_border = result.roi.rect != unclipped;
  result.times.push_back({"cluster", lap.lapMs()});
  if (best.feature_count < params_.min_cluster_features || result.roi.rect.area() == 0) {
    result.reason = FailureReason::kTooFewFeatures;
    result.detail = "biggest cluster has " + std::to_string(best.feature_count) + " features, need " +
                    std::to_string(params_.min_cluster_features);
    result.times.push_back({"focus", lap.lapMs()});
    return result;
  }
  // --- blur gate
  double mean_intensity = 0;
  // On the sticker-sized centre of the ROI: the floor around it carries texture and noise, not
  // the codes' module edges that blur destroys.
  const int focus_side = static_cast<int>(std::lround(sticker_estimate));
  const cv::Rect focus_rect = cv::Rect(static_cast<int>(std::lround(best.centre.x - focus_side / 2.0)),
                                       static_cast<int>(std::lround(best.centre.y - focus_side / 2.0)), focus_side,
                                       focus_side) &
                              result.roi.rect;
  const double focus = focusMeasure(image(focus_rect.area() > 0 ? focus_rect : result.roi.rect),
                                    params_.blur_gaussian_sigma_px, &mean_intensity);
  result.roi.focus_measure = static_cast<float>(focus);
  result.roi.mean_intensity = static_cast<float>(mean_intensity);
  result.roi.sharp = focus > params_.blur_alpha * mean_intensity;
  result.times.push_back({"focus", lap.lapMs()});
  result.found = true;
  return result;
}

}  // namespace ground_node_localization
