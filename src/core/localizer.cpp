#include "ground_node_localization/localizer.h"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

#include <opencv2/calib3d.hpp>

namespace ground_node_localization {

namespace {

double wrapAngle(double a) { return std::remainder(a, 2.0 * M_PI); }

Pose2D planar(const Pose& pose) { return Pose2D::fromPose(pose); }

// A 6 x 6 covariance (position, then small rotations) seen in a frame turned by `turn`.
cv::Matx66d turnedCovariance(const cv::Matx33d& turn, const cv::Matx66d& covariance) {
  cv::Matx66d rotate = cv::Matx66d::zeros();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) rotate(r, c) = rotate(r + 3, c + 3) = turn(r, c);
  return rotate * covariance * rotate.t();
}

// The odometry's roll and pitch of the base against gravity, a prior on each fix's
// (LocalizerParams::use_tilt_prior).
struct TiltPrior {
  bool valid = false;
  cv::Matx33d base_tilt = cv::Matx33d::eye();  // Pose::tilt() of base_in_odom: the odom frame is level
  double sigma_rad = 0.0;
  double max_sigmas = 0.0;
};

// `base` and its covariance (ROS order, rotation about the map's axes, left of the rotation) conditioned
// on the prior's tilt: a Kalman update by a measurement of the rotation about the map's x and y. A
// partial node's few cells, or a far node's, barely tell a tilt of the camera from a shift; the
// odometry's tilt takes that ambiguity out. The mount's error is already in `covariance` (it tilts the
// base derived from the camera), so the prior is the odometry's alone. Its share joins `recurring`: the
// odometry's tilt error changes slowly. False (nothing changed) when the two tilts disagree by more than
// max_sigmas of both (`disagrees` then says so), or the algebra fails.
bool conditionOnTilt(const TiltPrior& prior, Pose* base, cv::Matx66d* covariance, cv::Matx66d* recurring,
                     bool* disagrees) {
  *disagrees = false;
  const double yaw = std::atan2(base->rotation(1, 0), base->rotation(0, 0));
  const cv::Matx33d d = Pose::rotationZ(yaw).rotation * prior.base_tilt * base->rotation.t();
  const cv::Vec2d innovation(0.5 * (d(2, 1) - d(1, 2)), 0.5 * (d(0, 2) - d(2, 0)));
  const cv::Matx66d& p = *covariance;
  const double prior_var = prior.sigma_rad * prior.sigma_rad;
  const cv::Matx22d s(p(3, 3) + prior_var, p(3, 4), p(4, 3), p(4, 4) + prior_var);
  bool invertible = false;
  const cv::Matx22d s_inv = s.inv(cv::DECOMP_LU, &invertible);
  if (!invertible || !std::isfinite(innovation[0] + innovation[1])) return false;
  const double mahalanobis2 = (innovation.t() * s_inv * innovation)(0);
  if (!(mahalanobis2 <= prior.max_sigmas * prior.max_sigmas)) {
    *disagrees = std::isfinite(mahalanobis2);
    return false;
  }
  cv::Matx<double, 6, 2> p_h;  // P H^T: H picks the rotations about x and y
  for (int r = 0; r < 6; ++r) p_h(r, 0) = p(r, 3), p_h(r, 1) = p(r, 4);
  const cv::Matx<double, 6, 2> gain = p_h * s_inv;
  const cv::Vec6d step = gain * innovation;
  if (!std::isfinite(cv::norm(step))) return false;
  cv::Matx66d keep = cv::Matx66d::eye();  // I - K H
  for (int r = 0; r < 6; ++r) keep(r, 3) -= gain(r, 0), keep(r, 4) -= gain(r, 1);
  const cv::Matx66d prior_share = prior_var * gain * gain.t();
  // Joseph form: symmetric and positive semi-definite whatever the gain's rounding.
  const cv::Matx66d updated = keep * p * keep.t() + prior_share;
  const cv::Matx66d updated_recurring = keep * (*recurring) * keep.t() + prior_share;
  cv::Matx33d turn;
  cv::Rodrigues(cv::Vec3d(step[3], step[4], step[5]), turn);
  base->rotation = turn * base->rotation;
  base->translation += cv::Vec3d(step[0], step[1], step[2]);
  *covariance = 0.5 * (updated + updated.t());
  *recurring = 0.5 * (updated_recurring + updated_recurring.t());
  return true;
}

enum class TiltOutcome { kNotUsed, kUsed, kDisagrees };

// The candidates of `vision` in the map with candidate `first` first, and its covariance; conditioned
// on `tilt` when it is valid (`outcome`: whether it was, or disagreed).
WearerPose wearerWithFirst(const PoseResult& vision, int first, const GroundNode& node, double floor_height,
                           const Pose& camera_in_base, const SurveyUncertainty& survey,
                           const MountUncertainty& mount, const TiltPrior& tilt, TiltOutcome* outcome = nullptr) {
  const std::size_t n = vision.camera_in_node.size();
  std::vector<Pose> reordered;
  for (std::size_t k = 0; k < n; ++k) reordered.push_back(vision.camera_in_node[(first + k) % n]);
  // Candidate k is candidate 0 turned about the node's z axis: its covariance (node frame) turns alike.
  const cv::Matx33d turn = reordered[0].rotation * vision.camera_in_node[0].rotation.t();
  // A fix from several nodes holds every node's survey share already (the target's included).
  SurveyUncertainty node_survey = survey;
  if (vision.survey_in_covariance) node_survey.position_sigma_m = node_survey.yaw_sigma_rad = 0.0;
  const cv::Matx66d covariance = turnedCovariance(turn, vision.covariance);
  const cv::Matx66d calibration = turnedCovariance(turn, vision.calibration_covariance);
  WearerPose out = wearerPoseInMap(reordered, covariance, node, floor_height, camera_in_base, node_survey, calibration);
  const Pose camera_in_map = nodeInMap(node, floor_height) * reordered[0];
  addMountUncertainty(camera_in_map, camera_in_base, mount, &out.covariance);
  addMountUncertainty(camera_in_map, camera_in_base, mount, &out.recurring_covariance);
  TiltOutcome ignored;
  if (!outcome) outcome = &ignored;
  *outcome = TiltOutcome::kNotUsed;
  Pose base = out.base_in_map[0];
  if (!tilt.valid) return out;
  bool disagrees = false;
  if (!conditionOnTilt(tilt, &base, &out.covariance, &out.recurring_covariance, &disagrees)) {
    if (disagrees) *outcome = TiltOutcome::kDisagrees;
    return out;
  }
  // The other candidates are the corrected camera turned about the node's z, as before.
  const Pose node_pose = nodeInMap(node, floor_height);
  const Pose corrected_camera_in_node = node_pose.inverse() * base * camera_in_base;
  const Pose base_from_camera = camera_in_base.inverse();
  for (std::size_t k = 0; k < n; ++k)
    out.base_in_map[k] =
        node_pose * (reordered[k] * reordered[0].inverse()) * corrected_camera_in_node * base_from_camera;
  *outcome = TiltOutcome::kUsed;
  return out;
}

}  // namespace

cv::Matx33d planarBlock(const cv::Matx66d& c) {
  const int idx[3] = {0, 1, 5};
  cv::Matx33d out;
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) out(r, k) = c(idx[r], idx[k]);
  return out;
}

// `c` with its planar block (x, y, yaw) replaced by `planar`, uncorrelated with the rest (z, roll,
// pitch): both blocks positive semi-definite, so the whole is.
cv::Matx66d withPlanarBlock(const cv::Matx66d& c, const cv::Matx33d& planar) {
  const int idx[3] = {0, 1, 5};
  cv::Matx66d out = c;
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 6; ++k) out(idx[r], k) = out(k, idx[r]) = 0.0;
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) out(idx[r], idx[k]) = planar(r, k);
  return out;
}

std::string LocalizerParams::validate() const {
  const std::string fusion_error = fusion.validate();
  if (!fusion_error.empty()) return fusion_error;
  std::ostringstream why;
  auto check = [&](const char* name, double value, double lo, double hi) {
    if (why.tellp() == 0 && !(value >= lo && value <= hi))
      why << name << " = " << value << ": must be in [" << lo << ", " << hi << "]";
  };
  check("disagreement_distance_m", disagreement_distance_m, 0.01, 5);
  check("keep_out_radius_m", keep_out_radius_m, 0, 10);
  check("max_fix_sigma_m", max_fix_sigma_m, 0.001, 1);
  check("keep_out_vertices", keep_out_vertices, 3, 360);
  check("speed_bound_m_s", speed_bound_m_s, 0, 10);
  check("keep_out_sigmas", keep_out_sigmas, 1, 10);
  check("odometry_timeout_s", odometry_timeout_s, 0.01, 10);
  check("max_odometry_speed_m_s", max_odometry_speed_m_s, 0.5, 100);
  check("max_odometry_yaw_rate_rad_s", max_odometry_yaw_rate_rad_s, 0.5, 100);
  check("height_filter_gain", height_filter_gain, 0, 1);
  check("odometry_tilt_sigma_rad", odometry_tilt_sigma_rad, 0, 0.2);
  check("tilt_prior_max_sigmas", tilt_prior_max_sigmas, 1, 20);
  check("survey position sigma", survey.position_sigma_m, 0, 0.5);
  check("survey yaw sigma", survey.yaw_sigma_rad, 0, 0.2);
  check("mount position sigma", mount.position_sigma_m, 0, 0.5);
  check("mount rotation sigma", mount.rotation_sigma_rad, 0, 0.2);
  if (why.tellp() == 0 && !std::isfinite(start_yaw_rad)) why << "start_yaw_rad = " << start_yaw_rad << ": not finite";
  return why.str();
}

void Odometer::add(double stamp_s, const Pose2D& base_in_odom) {
  if (!samples_.empty()) {
    const Sample& last = samples_.back();
    if (stamp_s <= last.stamp_s) return;
    total_m_ += std::hypot(base_in_odom.x - last.pose.x, base_in_odom.y - last.pose.y);
  }
  samples_.push_back({stamp_s, base_in_odom, total_m_});
  while (samples_.size() > 2 && samples_.front().stamp_s < stamp_s - 120.0) samples_.pop_front();
}

double Odometer::at(double stamp_s, const Pose2D& base_in_odom) const {
  if (samples_.empty()) return 0.0;
  // The latest sample not after stamp_s, then the straight step from it.
  auto it = std::upper_bound(samples_.begin(), samples_.end(), stamp_s,
                             [](double t, const Sample& s) { return t < s.stamp_s; });
  if (it == samples_.begin()) {
    const Sample& first = samples_.front();
    return std::max(0.0, first.path_m - std::hypot(base_in_odom.x - first.pose.x, base_in_odom.y - first.pose.y));
  }
  const Sample& s = *(it - 1);
  return s.path_m + std::hypot(base_in_odom.x - s.pose.x, base_in_odom.y - s.pose.y);
}

Localizer::Localizer(const NodeMap& map, const LocalizerParams& params)
    : map_(map), params_(params), fusion_(params.fusion), challenger_(params.fusion),
      before_relocation_(params.fusion) {
  const std::string error = params.validate();
  if (!error.empty()) throw std::invalid_argument(error);
  start_node_pending_ = params.start_node_id >= 0;
}

void Localizer::setParams(const LocalizerParams& params) {
  const std::string error = params.validate();
  if (!error.empty()) throw std::invalid_argument(error);
  params_ = params;
  fusion_.setParams(params.fusion);
  challenger_.setParams(params.fusion);
  before_relocation_.setParams(params.fusion);
}

void Localizer::reset() {
  invalidate("no_absolute_pose");
  have_last_odometry_ = false;
  silences_.clear();
  trusted_bound_ = Bound();
  fix_without_odometry_ = Bound();
  pending_without_odometry_ = Bound();
  last_fix_stamp_s_ = -1.0;
  start_node_pending_ = params_.start_node_id >= 0;
}

void Localizer::invalidate(const std::string& reason) {
  fusion_.reset();
  challenger_.reset();
  challenger_nodes_.clear();
  before_relocation_.reset();
  relocation_nodes_.clear();
  odometer_.reset();
  have_height_offset_ = false;
  height_offset_m_ = 0.0;
  camera_anchor_ = CameraAnchor();
  start_node_id_ = -1;
  untrusted_reason_ = reason;
}

std::string Localizer::untrustedReason() const {
  if (!untrusted_reason_.empty()) return untrusted_reason_;
  return fusion_.initialised() ? "" : "no_absolute_pose";
}

void Localizer::observeOdometry(double stamp_s, const Pose& base_in_odom) {
  const Pose2D odom = planar(base_in_odom);
  if (!std::isfinite(stamp_s) || !std::isfinite(odom.x) || !std::isfinite(odom.y) || !std::isfinite(odom.yaw)) return;
  if (have_last_odometry_) {
    const double dt = stamp_s - last_odometry_stamp_s_;
    if (dt <= 0.0) {
      // Older samples (a frame's interpolated odometry) add nothing; time going back by more than a
      // stamp's jitter (a bag loop, a restarted VO clock) leaves nothing to carry the estimate forward.
      if (dt < -1.0) {
        invalidate("time_jumped_back");
        last_odometry_stamp_s_ = stamp_s;
        last_odometry_ = odom;
      }
      return;
    }
    // The step's speed over at least 50 ms, so that the jitter of closely spaced samples is no "jump".
    const double step_dt = std::max(dt, 0.05);
    const double step_m = std::hypot(odom.x - last_odometry_.x, odom.y - last_odometry_.y);
    const double turn_rad = std::fabs(wrapAngle(odom.yaw - last_odometry_.yaw));
    if (dt > params_.odometry_timeout_s) {
      silences_.emplace_back(last_odometry_stamp_s_, stamp_s);
      while (silences_.size() > kSilencesKept) silences_.pop_front();
      if (fusion_.initialised()) invalidate("odometry_silent");
    } else if (step_m / step_dt > params_.max_odometry_speed_m_s ||
               turn_rad / step_dt > params_.max_odometry_yaw_rate_rad_s) {
      if (fusion_.initialised()) invalidate("odometry_jump");
    }
  }
  have_last_odometry_ = true;
  last_odometry_stamp_s_ = stamp_s;
  last_odometry_ = odom;
  odometer_.add(stamp_s, odom);
}

void Localizer::setInitialPose(double stamp_s, const Pose2D& base_in_map, const cv::Matx33d& covariance,
                               const Pose& base_in_odom) {
  observeOdometry(stamp_s, base_in_odom);
  const Pose2D odom = planar(base_in_odom);
  fusion_.setPose(stamp_s, base_in_map, covariance, odom, odometer_.at(stamp_s, odom));
  challenger_.reset();
  challenger_nodes_.clear();
  before_relocation_.reset();
  relocation_nodes_.clear();
  start_node_pending_ = false;
  untrusted_reason_.clear();  // an operator's word: trusted
  trusted_bound_ = {true, stamp_s, base_in_map.x, base_in_map.y,
                    largestPositionSigma(covariance(0, 0), covariance(0, 1), covariance(1, 1))};
}

TrackState Localizer::trackState(double stamp_s) const {
  TrackState state;
  state.stamp_s = stamp_s;
  state.reason = untrustedReason();
  // An unconfirmed start is tracked like a trusted estimate (issue 13's validity rules: no reset, no
  // unconfirmed relocation, odometry fresh): its poses are published untrusted anyway, and a decoded
  // code still overrides the predicted node, so tracking names nothing the search would not.
  state.start_unconfirmed = unconfirmedStartPublished();
  if (state.start_unconfirmed) state.reason.clear();
  if (state.reason.empty() && !have_height_offset_) state.reason = "no_height";
  state.trusted = state.reason.empty();
  state.anchor_stamp_s = fusion_.lastFixStamp();
  state.anchor_base_in_map = fusion_.anchorPose();
  state.anchor_covariance = fusion_.anchorCovariance();
  state.anchor_base_in_odom = fusion_.anchorOdometry();
  state.odom_origin_z_m = height_offset_m_;
  state.anchor_odom_z_m = anchor_odom_z_m_;
  state.fusion = params_.fusion;
  // The fix's camera only while that fix is the fusion's anchor (a start pose or a later fix replaces it).
  state.camera_anchor = camera_anchor_.valid && camera_anchor_.stamp_s == state.anchor_stamp_s;
  if (state.camera_anchor) {
    state.camera_anchor_node_id = camera_anchor_.node_id;
    state.camera_anchor_stamp_s = camera_anchor_.stamp_s;
    state.camera_anchor_in_map = camera_anchor_.camera_in_map;
    state.camera_anchor_covariance = camera_anchor_.covariance;
    state.camera_anchor_base_in_odom = camera_anchor_.base_in_odom;
  }
  state.mount_position_sigma_m = params_.mount.position_sigma_m;
  state.mount_rotation_sigma_rad = params_.mount.rotation_sigma_rad;
  return state;
}

Prediction Localizer::predict(double stamp_s, const Pose& base_in_odom) const {
  const Pose2D odom = planar(base_in_odom);
  return fusion_.predict(stamp_s, odom, odometer_.at(stamp_s, odom));
}

bool Localizer::mapToOdom(Pose* map_to_odom) const {
  if (!trusted()) return false;
  const Pose2D c = fusion_.mapToOdom();
  if (!std::isfinite(c.x) || !std::isfinite(c.y) || !std::isfinite(c.yaw)) return false;  // never NaN on /tf
  *map_to_odom = Pose::rotationZ(c.yaw);
  map_to_odom->translation = {c.x, c.y, height_offset_m_};
  return true;
}

KeepOutCircle Localizer::circle(double x, double y, double sigma) const {
  KeepOutCircle out;
  out.valid = true;
  out.centre_x = x;
  out.centre_y = y;
  out.sigma_m = sigma;
  out.radius_m = params_.keep_out_radius_m + params_.keep_out_sigmas * sigma;
  for (int i = 0; i < params_.keep_out_vertices; ++i) {
    const double a = 2.0 * M_PI * i / params_.keep_out_vertices;
    out.polygon.emplace_back(x + out.radius_m * std::cos(a), y + out.radius_m * std::sin(a));
  }
  return out;
}

bool Localizer::consistent(const Bound& bound, double stamp_s, double x, double y, double sigma) const {
  if (!bound.valid || stamp_s - bound.stamp_s > params_.fusion.max_fix_age_s) return false;
  const double allowed = params_.keep_out_sigmas * (bound.grownSigma(stamp_s, params_.speed_bound_m_s) + sigma);
  return std::hypot(x - bound.x, y - bound.y) <= allowed;
}

KeepOutCircle Localizer::keepOut(double now_s, bool have_odometry, double odometry_stamp_s, const Pose& base_in_odom) {
  // Two bounds may hold the wearer: the odometry's prediction (while the estimate is trusted and the
  // odometry fresh), and the latest trusted fix made without odometry; the tighter one is the zone.
  std::string reason = untrustedReason();
  bool have = false;
  double x = 0, y = 0, sigma = 0;
  if (reason.empty()) {
    const double odometry_age_s = now_s - odometry_stamp_s;
    if (!have_odometry || odometry_age_s > params_.odometry_timeout_s) {
      reason = "odometry_silent";
    } else {
      // The bound's sigma is that of the estimate's actual error, not the Kalman filter's own.
      const Pose2D odom = planar(base_in_odom);
      const Prediction p = fusion_.predictError(odometry_stamp_s, odom, odometer_.at(odometry_stamp_s, odom));
      if (!p.valid) {
        reason = "fix_too_old";
      } else {
        have = true;
        x = p.base_in_map.x, y = p.base_in_map.y;
        // The zone is stamped now_s but centred at the odometry's stamp: the wearer may have walked
        // the difference either way (odometry newer than the clock's now happens under load).
        sigma = p.position_sigma_m() + params_.speed_bound_m_s * std::abs(odometry_age_s);
        if (!trusted_bound_.valid || odometry_stamp_s >= trusted_bound_.stamp_s)
          trusted_bound_ = {true, odometry_stamp_s, x, y, p.position_sigma_m()};
      }
    }
  }
  if (fix_without_odometry_.valid && now_s - fix_without_odometry_.stamp_s <= params_.fusion.max_fix_age_s) {
    const double fix_sigma = fix_without_odometry_.grownSigma(now_s, params_.speed_bound_m_s);
    if (!have || fix_sigma < sigma) {
      have = true;
      x = fix_without_odometry_.x, y = fix_without_odometry_.y, sigma = fix_sigma;
    }
  } else if (fix_without_odometry_.valid && !have && reason == "no_absolute_pose") {
    reason = "fix_too_old";
  }
  if (!have) {
    KeepOutCircle none;
    none.reason = reason;
    return none;
  }
  if (!(sigma <= params_.fusion.max_position_sigma_m)) {
    KeepOutCircle none;
    // A fix's bound grown past use while the odometry is silent: the silence is the cause to name.
    none.reason = reason == "odometry_silent" ? reason : "too_uncertain";
    none.sigma_m = sigma;
    return none;
  }
  return circle(x, y, sigma);
}

void Localizer::afterAcceptedFix(double stamp_s, const LocalizerResult& out, bool decoded, const Pose2D& fused,
                                 double sigma) {
  if (out.verdict == FixVerdict::kInitialised) {
    // A start from this fix alone: trusted only on an operator's word (start node) or when it lies
    // where a trusted bound (before an odometry reset, say) puts the wearer.
    if (out.projection_error_m < 0 || !params_.require_start_confirmation ||
        consistent(trusted_bound_, stamp_s, fused.x, fused.y, sigma)) {
      untrusted_reason_.clear();
    } else {
      untrusted_reason_ = "start_unconfirmed";
      start_node_id_ = out.node_id;
      // Published untrusted only when nothing trusted says otherwise (a start, not a jump away from a bound).
      start_publishable_ = !trusted_bound_.valid;
    }
  } else if (out.verdict == FixVerdict::kFused && decoded) {
    if (untrusted_reason_ == "decoded_disagreement") {
      untrusted_reason_.clear();  // a decoded node agrees with the estimate: the other one was the sticker's fault
    } else if (untrusted_reason_ == "start_unconfirmed" && out.node_id != start_node_id_) {
      untrusted_reason_.clear();  // a second decoded node agreed through the odometry
    } else if (untrusted_reason_ == "relocation_unconfirmed" &&
               std::find(relocation_nodes_.begin(), relocation_nodes_.end(), out.node_id) == relocation_nodes_.end()) {
      untrusted_reason_.clear();  // a third node agrees with the relocation
      before_relocation_.reset();
      relocation_nodes_.clear();
    }
  }
  if (untrusted_reason_.empty()) trusted_bound_ = {true, stamp_s, fused.x, fused.y, sigma, out.node_id};
}

bool Localizer::insideOdometrySilence(double stamp_s) const {
  for (const auto& silence : silences_)
    if (stamp_s > silence.first && stamp_s < silence.second) return true;
  return false;
}

LocalizerResult Localizer::process(const LocalizerFrame& given) {
  LocalizerResult out;
  // A frame stamped inside a silence of the odometry stream can only have odometry that tf interpolated
  // across it (24 cm off after a 10 s freeze): the frame has no odometry.
  LocalizerFrame frame = given;
  const bool odometry_interpolated = frame.have_odometry && insideOdometrySilence(frame.stamp_s);
  if (odometry_interpolated) frame.have_odometry = false;
  const PoseResult& vision = *frame.vision;
  if (!vision.fix || vision.camera_in_node.size() != 4) {
    out.reason = "no_fix";
    return out;
  }
  const double floor_height = map_.floorHeight();
  const Pose2D odom = planar(frame.base_in_odom);
  double path_m = 0.0;
  Prediction prediction;
  if (frame.have_odometry && (!std::isfinite(odom.x) || !std::isfinite(odom.y) || !std::isfinite(odom.yaw))) {
    out.reason = "odometry_not_finite";
    return out;
  }
  if (frame.have_odometry) {
    observeOdometry(frame.stamp_s, frame.base_in_odom);
    path_m = odometer_.at(frame.stamp_s, odom);
    prediction = fusion_.predict(frame.stamp_s, odom, path_m);
  }
  TiltPrior tilt;
  if (frame.have_odometry && params_.use_tilt_prior && !vision.tilt_held) {
    tilt.base_tilt = frame.base_in_odom.tilt();
    tilt.sigma_rad = params_.odometry_tilt_sigma_rad;
    tilt.max_sigmas = params_.tilt_prior_max_sigmas;
    tilt.valid = std::isfinite(cv::sum(cv::Mat(tilt.base_tilt))[0]) && tilt.sigma_rad > 0;
  }

  // --- 2. the node
  Identification projected;
  bool projection_tried = false;
  if (prediction.valid) {
    // The camera as the prediction has it: heading from the fusion, tilt from the odometry (gravity),
    // height above the floor from this frame's PnP (the same for all four candidates).
    Pose base = Pose::rotationZ(prediction.base_in_map.yaw);
    base.rotation = base.rotation * frame.base_in_odom.tilt();
    base.translation = {prediction.base_in_map.x, prediction.base_in_map.y, 0.0};
    const Pose camera = base * frame.camera_in_base;
    const Pose& camera_in_node = vision.camera_in_node[0];
    const cv::Vec3d node_in_camera = -(camera_in_node.rotation.t() * camera_in_node.translation);
    cv::Vec3d origin = camera.translation;
    origin[2] = floor_height + camera_in_node.translation[2];
    projected = fusion_.identify(origin, camera.rotation * node_in_camera, map_, prediction);
    projection_tried = true;
    out.identification_detail = projected.reason;
  } else {
    out.identification_detail = fusion_.initialised() ? "fix_too_old" : "no_prediction";
    if (!frame.have_odometry) out.identification_detail = odometry_interpolated ? "odometry_silent" : "no_odometry";
  }

  const GroundNode* node = nullptr;
  const GroundNode* decoded = vision.node_id >= 0 ? map_.find(vision.node_id) : nullptr;
  long long single_code_id = -1;  // one accepted code: not enough to name a node alone
  if (!decoded && !vision.accepted_codes.empty()) single_code_id = vision.accepted_codes.front().node_id;
  const bool projection_usable = projection_tried && projected.reason != "too_uncertain" &&
                                 projected.reason != "ray_misses_floor";
  if (decoded) {
    const double apart = std::hypot(decoded->x - projected.floor_point[0], decoded->y - projected.floor_point[1]);
    if (projection_usable && apart > params_.disagreement_distance_m) {
      out.disagreement = true;
      switch (params_.disagreement_policy) {
        case DisagreementPolicy::kTrustOdometry:
          node = projected.node;
          break;
        case DisagreementPolicy::kRefuse:
          break;
        case DisagreementPolicy::kTrustDecoded:
          node = decoded;
          break;
      }
      if (node == decoded) {
        out.identified_by = NodeSource::kDecoded;
      } else if (node) {
        out.identified_by = NodeSource::kProjected;
        out.projection_error_m = projected.distance_m;
      }
    } else {
      node = decoded;
      out.identified_by = NodeSource::kDecoded;
    }
  } else if (projected.node) {
    node = projected.node;
    // One code confirmed by the projection names the node as decoded; one that contradicts it is a misread.
    if (single_code_id >= 0 && single_code_id == node->id) {
      out.identified_by = NodeSource::kDecoded;
    } else {
      out.identified_by = NodeSource::kProjected;
      out.projection_error_m = projected.distance_m;
      out.disagreement = single_code_id >= 0;
    }
  } else if (!fusion_.initialised() && start_node_pending_) {
    node = map_.find(params_.start_node_id);
    if (node) {
      out.identified_by = NodeSource::kProjected;
      out.projection_error_m = -1.0;
    }
  }

  // A decoded node the main estimate contradicts (position, orientation or the fusion's gate) feeds
  // the challenger, which tests the other explanation: that the main estimate is wrong. Decoded
  // fixes of two different nodes agreeing with each other win; the main fusion restarts from them.
  bool challenger_won = false;
  bool restarted = false;  // an unconfirmed start contradicted by a decoded node: start again from it
  auto takeDecoded = [&]() {  // the decoded node names this frame's node after all
    node = decoded;
    out.identified_by = NodeSource::kDecoded;
    out.projection_error_m = 0.0;
    out.reason.clear();
  };
  auto challenge = [&]() {
    if (!decoded || vision.oriented_by == OrientationSource::kAmbiguous || !frame.have_odometry) return;
    if (untrusted_reason_ == "start_unconfirmed") {
      // Two decoded nodes disagree and nothing confirmed the first: the newer one is as good a start.
      fusion_.reset();
      restarted = true;
      takeDecoded();
      return;
    }
    TiltOutcome decoded_tilt = TiltOutcome::kNotUsed;
    const WearerPose w = wearerWithFirst(vision, 0, *decoded, floor_height, frame.camera_in_base, params_.survey,
                                         params_.mount, tilt, &decoded_tilt);
    if (decoded_tilt == TiltOutcome::kDisagrees) return;  // a flipped fix: it neither challenges nor settles
    const Pose2D fix = planar(w.base_in_map[0]);
    const cv::Matx33d cov = planarBlock(w.covariance);
    if (untrusted_reason_ == "relocation_unconfirmed" && before_relocation_.initialised() &&
        std::find(relocation_nodes_.begin(), relocation_nodes_.end(), decoded->id) == relocation_nodes_.end()) {
      OdometryFusion before = before_relocation_;
      if (before.addFix(frame.stamp_s, fix, cov, odom, path_m, decoded->id) == FixVerdict::kFused) {
        // A node the relocation did not explain agrees with the estimate before it: the relocation
        // came from wrong stickers (two planted at a consistent offset). Undo it.
        fusion_ = before;
        before_relocation_.reset();
        relocation_nodes_.clear();
        untrusted_reason_.clear();
        challenger_.reset();
        challenger_nodes_.clear();
        challenger_won = true;  // the fix is fused already
        out.relocation_undone = true;
        takeDecoded();
        return;
      }
    }
    if (challenger_.addFix(frame.stamp_s, fix, cov, odom, path_m, decoded->id) == FixVerdict::kFused) {
      if (std::find(challenger_nodes_.begin(), challenger_nodes_.end(), decoded->id) == challenger_nodes_.end())
        challenger_nodes_.push_back(decoded->id);
    } else {  // the first, or one that disagrees with the challenger too: it starts over from this one
      challenger_.reset();
      challenger_.addFix(frame.stamp_s, fix, cov, odom, path_m, decoded->id);
      challenger_nodes_.assign(1, decoded->id);
    }
    if (static_cast<int>(challenger_nodes_.size()) >= std::max(2, params_.fusion.recovery_nodes)) {
      // A relocation: trusted only once a third node agrees (the zone is empty until then).
      if (untrusted_reason_.empty() || untrusted_reason_ == "decoded_disagreement") before_relocation_ = fusion_;
      for (long long id : challenger_nodes_)
        if (std::find(relocation_nodes_.begin(), relocation_nodes_.end(), id) == relocation_nodes_.end())
          relocation_nodes_.push_back(id);
      untrusted_reason_ = "relocation_unconfirmed";
      out.relocated = true;
      fusion_ = challenger_;
      challenger_.reset();
      challenger_nodes_.clear();
      challenger_won = true;
      takeDecoded();
    }
  };
  if (out.disagreement) challenge();
  // A node read (two agreeing codes) that the estimate contradicts, and the challenger did not settle:
  // either the sticker is wrong or the estimate is (an undetected odometry error of one node pitch looks
  // right to geometry alone). Until a decoded node agrees with one of the two, nothing is trusted: no
  // pose from this frame, an empty keep-out zone, no tracking.
  const bool decoded_disagreement = out.disagreement && decoded && !challenger_won && !restarted;
  if (decoded_disagreement && untrusted_reason_.empty()) untrusted_reason_ = "decoded_disagreement";

  if (!node) {
    out.reason = out.disagreement ? "decoded_disagrees_with_odometry" : "node_unknown";
    return out;
  }
  if (vision.joint_target_id >= 0 && node->id != vision.joint_target_id) {
    // A fix from several nodes is the camera's pose against the predicted target; named otherwise, the
    // other nodes' points were placed wrongly.
    out.reason = "joint_fix_names_another_node";
    return out;
  }
  out.node_id = node->id;

  // --- 3. the candidate
  TiltOutcome tilt_outcome = TiltOutcome::kNotUsed;
  const WearerPose as_seen = wearerWithFirst(vision, 0, *node, floor_height, frame.camera_in_base, params_.survey,
                                             params_.mount, tilt, &tilt_outcome);
  out.tilt_prior_used = tilt_outcome == TiltOutcome::kUsed;
  if (tilt_outcome == TiltOutcome::kDisagrees) {
    // The fix's tilt and the odometry's are far apart: a planar flip of a few cells (the other IPPE
    // solution), or an odometry frame that is not level. Either way the fix is not to be trusted.
    out.candidates = as_seen.base_in_map;
    out.reason = "tilt_disagrees_with_odometry";
    return out;
  }
  std::vector<Pose2D> candidates;
  for (const Pose& p : as_seen.base_in_map) candidates.push_back(planar(p));
  const bool image_oriented = vision.oriented_by != OrientationSource::kAmbiguous;
  const ChoiceSource image_choice = static_cast<ChoiceSource>(static_cast<int>(vision.oriented_by));
  int chosen = -1;
  bool inflate = false;
  CandidateChoice choice;
  if (prediction.valid) choice = fusion_.choose(candidates, planarBlock(as_seen.covariance), prediction);
  if (challenger_won || restarted) {
    chosen = 0;
    out.oriented_by = image_choice;
  } else if (choice.chosen >= 0) {
    out.candidate_margin = choice.margin_sigmas;
    if (choice.clear) {
      if (image_oriented && choice.chosen != 0) {
        out.orientation_conflict = true;
        // A decoded finder L is not wrong by 90 degrees; a clear prediction that says so is.
        if (vision.oriented_by == OrientationSource::kCode || !params_.odometry_overrides_orientation) {
          out.reason = "orientation_disagrees_with_odometry";
          challenge();
          if (challenger_won || restarted) chosen = 0, out.oriented_by = image_choice;
        } else {
          chosen = choice.chosen;
          out.oriented_by = ChoiceSource::kOdometry;
        }
      } else {
        chosen = choice.chosen;
        out.oriented_by = image_oriented ? image_choice : ChoiceSource::kOdometry;
      }
    } else if (image_oriented) {
      chosen = 0;
      out.oriented_by = image_choice;
    } else if (params_.low_margin_policy == LowMarginPolicy::kInflate) {
      chosen = choice.chosen;
      out.oriented_by = ChoiceSource::kOdometry;
      inflate = true;
    } else {
      out.reason = "candidate_margin_low";
    }
  } else {
    out.candidate_margin = vision.candidate_margin;
    if (image_oriented) {
      chosen = 0;
      out.oriented_by = image_choice;
    } else if (out.projection_error_m < 0 && params_.start_yaw_known) {
      for (int k = 0; k < 4; ++k)
        if (std::fabs(wrapAngle(candidates[k].yaw - params_.start_yaw_rad)) < M_PI / 4) chosen = k;
      if (chosen >= 0) out.oriented_by = ChoiceSource::kOdometry;
    }
    if (chosen < 0) out.reason = "orientation_ambiguous";
  }
  // The candidates go out even without a choice (the node is known), chosen first when there is one.
  const WearerPose wearer = chosen > 0 ? wearerWithFirst(vision, chosen, *node, floor_height, frame.camera_in_base,
                                                         params_.survey, params_.mount, tilt)
                                       : as_seen;
  out.candidates = wearer.base_in_map;
  if (chosen < 0) return out;
  out.base_in_map = wearer.base_in_map[0];
  out.covariance = wearer.covariance;
  if (inflate) {
    // The mixture's spread: each alternative weighted by its likelihood against the prediction.
    const double best = choice.distances[chosen];
    for (int k = 0; k < 4; ++k) {
      if (k == chosen) continue;
      const double w = std::exp(-0.5 * (choice.distances[k] * choice.distances[k] - best * best));
      const double d[6] = {candidates[k].x - candidates[chosen].x, candidates[k].y - candidates[chosen].y, 0, 0, 0,
                           wrapAngle(candidates[k].yaw - candidates[chosen].yaw)};
      for (int r = 0; r < 6; ++r)
        for (int c = 0; c < 6; ++c) out.covariance(r, c) += w * d[r] * d[c];
    }
  }

  // --- 4. fusion
  out.fix_sigma_m = largestPositionSigma(out.covariance(0, 0), out.covariance(0, 1), out.covariance(1, 1));
  // What can confirm a start or a relocation: a node read, by two agreeing codes, or by one code that
  // names the very node the projection found (a wrong start would have projected another one).
  const bool decoded_node = out.identified_by == NodeSource::kDecoded;
  if (frame.have_odometry) {
    const std::string trust_before = untrusted_reason_;
    if (challenger_won) {
      out.verdict = out.relocation_undone ? FixVerdict::kFused : FixVerdict::kRecovered;
    } else {
      const OdometryFusion before = fusion_;
      out.verdict = fusion_.addFix(frame.stamp_s, planar(out.base_in_map), planarBlock(out.covariance), odom, path_m,
                                   node->id, planarBlock(wearer.recurring_covariance));
      if (out.verdict == FixVerdict::kRecovered) {
        // Held-back fixes that agree with each other moved the estimate: a relocation, unconfirmed
        // until a decoded node agrees with it.
        if (untrusted_reason_.empty() || untrusted_reason_ == "decoded_disagreement") before_relocation_ = before;
        untrusted_reason_ = "relocation_unconfirmed";
        out.relocated = true;
      }
    }
    out.fused = true;
    if (out.verdict == FixVerdict::kDoubtful && out.identified_by == NodeSource::kDecoded) {
      challenge();
      if (challenger_won) out.verdict = out.relocation_undone ? FixVerdict::kFused : FixVerdict::kRecovered;
      if (restarted) out.verdict = fusion_.addFix(frame.stamp_s, planar(out.base_in_map), planarBlock(out.covariance),
                                                  odom, path_m, node->id, planarBlock(wearer.recurring_covariance));
    }
    if (out.verdict == FixVerdict::kDoubtful) {
      out.reason = "doubtful_fix";
      return out;
    }
    // map z of the odom origin: the fix's height minus the odometry's, low-passed (a VO's z origin is
    // its own; the tracker needs the camera's height above the floor).
    const double offset = out.base_in_map.translation[2] - frame.base_in_odom.translation[2];
    if (std::isfinite(offset)) {
      height_offset_m_ = have_height_offset_ ? height_offset_m_ + params_.height_filter_gain * (offset - height_offset_m_)
                                             : offset;
      have_height_offset_ = true;
      anchor_odom_z_m_ = frame.base_in_odom.translation[2];
    }
    // The fix's camera, for the next frame's prediction of this node (TrackState::camera_anchor). Not
    // after an inflated orientation: the chosen candidate may be a quarter turn off.
    camera_anchor_ = CameraAnchor();
    if (!inflate && fusion_.lastFixStamp() == frame.stamp_s) {
      const Pose& camera_in_node = vision.camera_in_node[static_cast<std::size_t>(chosen)];
      const Pose node_pose = nodeInMap(*node, floor_height);
      // The covariance is camera_in_node[0]'s, in the node frame; the chosen candidate's turns with it.
      const cv::Matx33d turn = node_pose.rotation * camera_in_node.rotation * vision.camera_in_node[0].rotation.t();
      cv::Matx66d independent = turnedCovariance(turn, vision.covariance - vision.calibration_covariance);
      independent = 0.5 * (independent + independent.t());
      camera_anchor_ = {true, frame.stamp_s, node->id, node_pose * camera_in_node, independent, frame.base_in_odom};
    }
    if (out.identified_by == NodeSource::kDecoded) {  // a decoded node the main estimate accepts
      challenger_.reset();
      challenger_nodes_.clear();
    }
    if (!out.relocated && !out.relocation_undone) {
      const cv::Matx33d anchor = fusion_.anchorCovariance();
      afterAcceptedFix(frame.stamp_s, out, decoded_node, fusion_.anchorPose(),
                       largestPositionSigma(anchor(0, 0), anchor(0, 1), anchor(1, 1)));
    }
    out.confirmed = !trust_before.empty() && untrusted_reason_.empty();
    if (out.projection_error_m < 0) start_node_pending_ = false;
    // The published pose is the fix fused with the prediction (x, y, heading; height and tilt from
    // the fix): steadier than the fix alone. Its planar covariance is the fused error's, not the
    // filter's: the Kalman update treats successive fixes as independent, but their survey and
    // mount errors recur (NEES 5 to 10 on the simulator's walks with the filter's), and not the
    // fix's own either, which ignores what fusing removed (NEES/2 about 0.4 standing on recordings).
    const Pose2D fused = fusion_.anchorPose();
    const cv::Matx33d tilt = out.base_in_map.tilt();
    out.base_in_map.rotation = Pose::rotationZ(fused.yaw).rotation * tilt;
    out.base_in_map.translation[0] = fused.x;
    out.base_in_map.translation[1] = fused.y;
    // An inflated fix keeps its own covariance and is published on purpose: the doubt it shows is the
    // point (low_margin_policy). Otherwise the published pose must be precise, not the fix alone: an
    // imprecise fix (a partial node's few cells) fused with a good prediction gives a good pose.
    if (!inflate) {
      out.covariance = withPlanarBlock(out.covariance, fusion_.anchorErrorCovariance());
      if (largestPositionSigma(out.covariance(0, 0), out.covariance(0, 1), out.covariance(1, 1)) >
          params_.max_fix_sigma_m)
        out.reason = "fix_imprecise";
    }
  } else {
    if (out.fix_sigma_m > params_.max_fix_sigma_m && !inflate) {
      out.reason = "fix_imprecise";
      return out;
    }
    // Without odometry a fix bounds the wearer on its own (growing at speed_bound), once trusted: it
    // lies where a trusted bound puts the wearer, it is the operator's start node, or a second decoded
    // node agrees with an unconfirmed one within the speed bound.
    const Pose2D fix = planar(out.base_in_map);
    const Bound bound{true, frame.stamp_s, fix.x, fix.y, out.fix_sigma_m, node->id};
    const bool start_node = out.projection_error_m < 0;
    bool trusted_fix = false;
    if (start_node || (decoded_node && !params_.require_start_confirmation) ||
        consistent(trusted_bound_, frame.stamp_s, fix.x, fix.y, out.fix_sigma_m)) {
      trusted_fix = decoded_node || start_node || out.identified_by == NodeSource::kDecoded;
    } else if (decoded_node && pending_without_odometry_.valid && pending_without_odometry_.node_id != node->id &&
               consistent(pending_without_odometry_, frame.stamp_s, fix.x, fix.y, out.fix_sigma_m)) {
      trusted_fix = true;
      out.confirmed = true;
    }
    if (start_node) start_node_pending_ = false;
    if (trusted_fix) {
      fix_without_odometry_ = bound;
      trusted_bound_ = bound;
      pending_without_odometry_ = Bound();
    } else {
      if (decoded_node) pending_without_odometry_ = bound;
      // A start (nothing trusted before) may be published untrusted; a decoded fix a trusted bound
      // contradicts may not: it is a planted sticker or a misread.
      const bool start = !trusted_bound_.valid && (decoded_node || out.identified_by == NodeSource::kDecoded);
      if (!(start && params_.publish_unconfirmed_start)) {
        out.reason = "start_unconfirmed";
        return out;
      }
      out.trusted = false;
    }
  }
  // A relocation nothing confirmed yet publishes no pose: a planted sticker would make it wrong. A start
  // does (publish_unconfirmed_start), untrusted: no keep-out and no tf until a second node confirms it.
  if (frame.have_odometry && out.reason.empty() && !untrusted_reason_.empty()) {
    if (unconfirmedStartPublished())
      out.trusted = false;
    else
      out.reason = untrusted_reason_;
  }
  if (out.reason.empty()) last_fix_stamp_s_ = frame.stamp_s;
  return out;
}

}  // namespace ground_node_localization
