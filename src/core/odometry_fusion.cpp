#include "ground_node_localization/odometry_fusion.h"

#include <algorithm>
#include <cmath>
#include <sstream>

namespace ground_node_localization {

namespace {

double wrapAngle(double a) { return std::remainder(a, 2.0 * M_PI); }

// The anchor carried to a later (or slightly earlier) stamp by the odometry's motion since it.
Prediction propagate(double anchor_stamp, const Pose2D& anchor_map, const cv::Matx33d& anchor_cov,
                     const Pose2D& anchor_odom, double anchor_path, double stamp, const Pose2D& odom, double path,
                     const OdometryFusionParams& p) {
  Prediction out;
  const Pose2D motion = anchor_odom.inverse().compose(odom);
  out.base_in_map = anchor_map.compose(motion);
  // Lever arm of a heading change at the anchor: perpendicular to the displacement.
  const double lx = -(out.base_in_map.y - anchor_map.y), ly = out.base_in_map.x - anchor_map.x;
  const cv::Matx33d j(1, 0, lx, 0, 1, ly, 0, 0, 1);
  cv::Matx33d cov = j * anchor_cov * j.t();
  // Heading random walk over the elapsed time; integrated along the way, its position effect is a
  // third of the full lever arm's (variance) and its correlation with heading a half.
  const double q = std::pow(p.vo_heading_rw_deg_per_sqrt_s * M_PI / 180.0, 2) * std::fabs(stamp - anchor_stamp);
  const cv::Matx33d drift(q * lx * lx / 3, q * lx * ly / 3, q * lx / 2,  //
                          q * lx * ly / 3, q * ly * ly / 3, q * ly / 2,  //
                          q * lx / 2, q * ly / 2, q);
  cov += drift;
  const double scale_sigma = p.vo_scale_error * std::max(0.0, path - anchor_path);
  cov(0, 0) += scale_sigma * scale_sigma;
  cov(1, 1) += scale_sigma * scale_sigma;
  out.covariance = cov;
  out.fix_age_s = stamp - anchor_stamp;
  out.valid = out.fix_age_s <= p.max_fix_age_s;
  return out;
}

double mahalanobis(const Pose2D& a, const Pose2D& b, const cv::Matx33d& covariance) {
  const cv::Vec3d r(a.x - b.x, a.y - b.y, wrapAngle(a.yaw - b.yaw));
  const cv::Matx33d inv = covariance.inv(cv::DECOMP_SVD);
  return std::sqrt(std::max(0.0, (r.t() * inv * r)(0)));
}

}  // namespace

Pose2D Pose2D::fromPose(const Pose& pose) {
  return {pose.translation[0], pose.translation[1], std::atan2(pose.rotation(1, 0), pose.rotation(0, 0))};
}

Pose2D Pose2D::compose(const Pose2D& b) const {
  const double c = std::cos(yaw), s = std::sin(yaw);
  return {x + c * b.x - s * b.y, y + s * b.x + c * b.y, wrapAngle(yaw + b.yaw)};
}

Pose2D Pose2D::inverse() const {
  const double c = std::cos(yaw), s = std::sin(yaw);
  return {-(c * x + s * y), -(-s * x + c * y), wrapAngle(-yaw)};
}

double largestPositionSigma(double xx, double xy, double yy) {
  const double largest = 0.5 * (xx + yy) + std::sqrt(0.25 * (xx - yy) * (xx - yy) + xy * xy);
  return std::sqrt(std::max(0.0, largest));
}

double Prediction::position_sigma_m() const {
  return largestPositionSigma(covariance(0, 0), covariance(0, 1), covariance(1, 1));
}

const char* verdictName(FixVerdict verdict) {
  switch (verdict) {
    case FixVerdict::kInitialised: return "initialised";
    case FixVerdict::kFused: return "fused";
    case FixVerdict::kDoubtful: return "doubtful";
    case FixVerdict::kRecovered: return "recovered";
  }
  return "unknown";
}

std::string OdometryFusionParams::validate() const {
  std::ostringstream why;
  auto check = [&](const char* name, double value, double lo, double hi) {
    if (why.tellp() == 0 && !(value >= lo && value <= hi)) why << name << " = " << value << ": must be in [" << lo << ", " << hi << "]";
  };
  check("vo_scale_error", vo_scale_error, 0, 0.5);
  check("vo_heading_rw_deg_per_sqrt_s", vo_heading_rw_deg_per_sqrt_s, 0, 10);
  check("max_fix_age_s", max_fix_age_s, 0, 3600);
  check("projection_max_distance_m", projection_max_distance_m, 0.01, 5);
  check("ambiguity_margin_m", ambiguity_margin_m, 0, 5);
  check("gate_mahalanobis", gate_mahalanobis, 1, 100);
  check("recovery_fixes", recovery_fixes, 2, 50);
  check("recovery_nodes", recovery_nodes, 1, 10);
  check("min_candidate_margin", min_candidate_margin, 0, 100);
  check("max_position_sigma_m", max_position_sigma_m, 0.01, 10);
  return why.str();
}

OdometryFusion::OdometryFusion(const OdometryFusionParams& params) : params_(params) {}

void OdometryFusion::reset() {
  have_anchor_ = false;
  held_.clear();
}

void OdometryFusion::anchor(double stamp_s, const Pose2D& base_in_map, const cv::Matx33d& covariance,
                            const cv::Matx33d& independent, const cv::Matx33d& recurring,
                            const Pose2D& base_in_odom, double path_length_m) {
  have_anchor_ = true;
  anchor_stamp_ = stamp_s;
  anchor_base_in_map_ = base_in_map;
  anchor_covariance_ = covariance;
  anchor_independent_covariance_ = independent;
  anchor_recurring_covariance_ = recurring;
  anchor_base_in_odom_ = base_in_odom;
  anchor_path_m_ = path_length_m;
  held_.clear();
}

void OdometryFusion::setPose(double stamp_s, const Pose2D& base_in_map, const cv::Matx33d& covariance,
                             const Pose2D& base_in_odom, double path_length_m) {
  anchor(stamp_s, base_in_map, covariance, covariance, cv::Matx33d::zeros(), base_in_odom, path_length_m);
}

Prediction OdometryFusion::predict(double stamp_s, const Pose2D& base_in_odom, double path_length_m) const {
  if (!have_anchor_) return Prediction();
  return propagate(anchor_stamp_, anchor_base_in_map_, anchor_covariance_, anchor_base_in_odom_, anchor_path_m_,
                   stamp_s, base_in_odom, path_length_m, params_);
}

Prediction OdometryFusion::predictError(double stamp_s, const Pose2D& base_in_odom, double path_length_m) const {
  if (!have_anchor_) return Prediction();
  return propagate(anchor_stamp_, anchor_base_in_map_, anchorErrorCovariance(), anchor_base_in_odom_, anchor_path_m_,
                   stamp_s, base_in_odom, path_length_m, params_);
}

Identification OdometryFusion::identify(const cv::Vec3d& camera_origin, const cv::Vec3d& ray_direction,
                                        const NodeMap& map, const Prediction& prediction) const {
  Identification out;
  if (!have_anchor_) {
    out.reason = "no_prediction";
    return out;
  }
  if (!prediction.valid) {
    out.reason = "fix_too_old";
    return out;
  }
  // The prediction must be good to well within the node spacing, or the nearest node is a guess.
  if (3.0 * prediction.position_sigma_m() > params_.projection_max_distance_m) {
    out.reason = "too_uncertain";
    return out;
  }
  const double dz = ray_direction[2];
  const double t = dz < 0 ? (map.floorHeight() - camera_origin[2]) / dz : -1.0;
  if (!(t > 0)) {
    out.reason = "ray_misses_floor";
    return out;
  }
  out.floor_point = camera_origin + t * ray_direction;
  const auto nearest = map.kNearest(out.floor_point[0], out.floor_point[1], 2);
  if (nearest.empty()) {
    out.reason = "too_far";
    return out;
  }
  out.distance_m = nearest[0].second;
  out.runner_up_m = nearest.size() > 1 ? nearest[1].second : 1e9;
  if (out.distance_m > params_.projection_max_distance_m) {
    out.reason = "too_far";
  } else if (out.runner_up_m - out.distance_m < params_.ambiguity_margin_m) {
    out.ambiguous = true;
    out.reason = "ambiguous";
  } else {
    out.node = nearest[0].first;
  }
  return out;
}

CandidateChoice OdometryFusion::choose(const std::vector<Pose2D>& candidates, const cv::Matx33d& candidate_covariance,
                                       const Prediction& prediction) const {
  CandidateChoice out;
  if (!prediction.valid || candidates.empty()) return out;
  const cv::Matx33d s = prediction.covariance + candidate_covariance;
  double best = 1e300, second = 1e300;
  for (std::size_t i = 0; i < candidates.size(); ++i) {
    const double d = mahalanobis(candidates[i], prediction.base_in_map, s);
    out.distances.push_back(d);
    if (d < best) {
      second = best;
      best = d;
      out.chosen = static_cast<int>(i);
    } else if (d < second) {
      second = d;
    }
  }
  out.margin_sigmas = candidates.size() > 1 ? second - best : 1e9;
  out.clear = out.margin_sigmas >= params_.min_candidate_margin;
  return out;
}

bool OdometryFusion::heldAgree() const {
  const int n = params_.recovery_fixes;
  if (static_cast<int>(held_.size()) < n) return false;
  const Held& last = held_.back();
  std::vector<long long> nodes;
  int unknown_nodes = 0;
  for (std::size_t i = held_.size() - n; i < held_.size(); ++i) {
    if (held_[i].node_id < 0) ++unknown_nodes;
    else if (std::find(nodes.begin(), nodes.end(), held_[i].node_id) == nodes.end()) nodes.push_back(held_[i].node_id);
  }
  if (static_cast<int>(nodes.size()) + unknown_nodes < params_.recovery_nodes) return false;
  for (std::size_t i = held_.size() - n; i + 1 < held_.size(); ++i) {
    const Held& h = held_[i];
    const Prediction carried = propagate(h.stamp_s, h.base_in_map, h.covariance, h.base_in_odom, h.path_length_m,
                                         last.stamp_s, last.base_in_odom, last.path_length_m, params_);
    if (mahalanobis(last.base_in_map, carried.base_in_map, carried.covariance + last.covariance) >
        params_.gate_mahalanobis)
      return false;
  }
  return true;
}

FixVerdict OdometryFusion::addFix(double stamp_s, const Pose2D& base_in_map, const cv::Matx33d& covariance,
                                  const Pose2D& base_in_odom, double path_length_m, long long node_id,
                                  const cv::Matx33d& recurring_covariance) {
  const cv::Matx33d independent = covariance - recurring_covariance;
  const Prediction prediction = predict(stamp_s, base_in_odom, path_length_m);
  if (!prediction.valid) {  // no anchor, or one too old to judge by
    anchor(stamp_s, base_in_map, covariance, independent, recurring_covariance, base_in_odom, path_length_m);
    return FixVerdict::kInitialised;
  }
  const cv::Matx33d s = prediction.covariance + covariance;
  if (mahalanobis(base_in_map, prediction.base_in_map, s) <= params_.gate_mahalanobis) {
    // Kalman update of the planar pose: the prediction is the prior, the fix the measurement.
    const cv::Matx33d gain = prediction.covariance * s.inv(cv::DECOMP_SVD);
    const cv::Vec3d r(base_in_map.x - prediction.base_in_map.x, base_in_map.y - prediction.base_in_map.y,
                      wrapAngle(base_in_map.yaw - prediction.base_in_map.yaw));
    const cv::Vec3d dx = gain * r;
    const Pose2D fused{prediction.base_in_map.x + dx[0], prediction.base_in_map.y + dx[1],
                       wrapAngle(prediction.base_in_map.yaw + dx[2])};
    cv::Matx33d fused_cov = (cv::Matx33d::eye() - gain) * prediction.covariance;
    fused_cov = 0.5 * (fused_cov + fused_cov.t());
    // The error's independent part through the same update (Joseph form: the gain is the filter's, not
    // the optimal one for this part); the recurring part is the new fix's, as averaging cannot remove it.
    const cv::Matx33d carried = propagate(anchor_stamp_, anchor_base_in_map_, anchor_independent_covariance_,
                                          anchor_base_in_odom_, anchor_path_m_, stamp_s, base_in_odom,
                                          path_length_m, params_)
                                    .covariance;
    const cv::Matx33d keep = cv::Matx33d::eye() - gain;
    cv::Matx33d fused_independent = keep * carried * keep.t() + gain * independent * gain.t();
    fused_independent = 0.5 * (fused_independent + fused_independent.t());
    anchor(stamp_s, fused, fused_cov, fused_independent, recurring_covariance, base_in_odom, path_length_m);
    return FixVerdict::kFused;
  }
  held_.push_back({stamp_s, base_in_map, covariance, base_in_odom, path_length_m, node_id, recurring_covariance});
  if (heldAgree()) {
    anchor(stamp_s, base_in_map, covariance, independent, recurring_covariance, base_in_odom, path_length_m);
    return FixVerdict::kRecovered;
  }
  if (static_cast<int>(held_.size()) > 4 * params_.recovery_fixes) held_.erase(held_.begin());
  return FixVerdict::kDoubtful;
}

Pose2D OdometryFusion::mapToOdom() const {
  if (!have_anchor_) return Pose2D();
  return anchor_base_in_map_.compose(anchor_base_in_odom_.inverse());
}

}  // namespace ground_node_localization
