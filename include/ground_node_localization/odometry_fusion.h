// Odometry fusion (the paper's "ALTERNATIVE IDENTIFICATION" and the end of "RESULTS"), ROS-free:
// the drifting visual odometry carries the last absolute fix forward, so that a node that cannot
// be read is named by back-projection, the right one of the four candidates is chosen, doubtful
// fixes are recognised, and the wearer has a pose with an honest uncertainty between fixes.
//
// Model. Each accepted fix anchors the wearer's planar pose (x, y, yaw in the map) together with
// the odometry's pose at the same stamp. Later, the odometry's motion since the anchor, composed
// onto the anchor, predicts the pose. Its covariance is the anchor's, carried through the
// composition, plus the odometry's drift: a heading random walk (variance q * dt, whose lever arm
// is the distance moved since the anchor) and a scale error proportional to the path length. A
// new fix is compared with the prediction (Mahalanobis distance, both covariances): consistent,
// it is fused with it (a Kalman update) and becomes the new anchor; too far,
// it is held back as doubtful, unless several held-back fixes agree with each other, which
// means that the prediction, not the fixes, went wrong (the fusion then restarts from them).
//
// The Kalman update treats successive fixes as independent, which their recurring errors (the
// node's survey, the mount's calibration: the same on every fix of that node) are not: its own
// covariance claims too much. The fusion therefore also carries the error covariance of what it
// estimates (anchorErrorCovariance): the independent part of the fixes, propagated and fused with
// the filter's own gains, plus the recurring part of the latest fix, which no averaging removes.
#pragma once

#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/node_map.h"
#include "ground_node_localization/pipeline_types.h"

namespace ground_node_localization {

/// A planar pose: position in metres, heading (of the body's +x) in radians.
struct Pose2D {
  double x = 0.0;
  double y = 0.0;
  double yaw = 0.0;

  static Pose2D fromPose(const Pose& pose);  ///< drops z, roll and pitch
  /// this (parent <- a) composed with b (a <- child).
  Pose2D compose(const Pose2D& b) const;
  Pose2D inverse() const;
};

struct OdometryFusionParams {
  double vo_scale_error = 0.02;              ///< [0, 0.5] odometry distance error, fraction of the path (1 sigma)
  double vo_heading_rw_deg_per_sqrt_s = 0.3; ///< [0, 10] odometry heading random walk (1 sigma)
  double max_fix_age_s = 20.0;               ///< [0, 3600] beyond: no identification by projection, no pose
  double projection_max_distance_m = 0.4;    ///< [0.01, 5] a projected node centre farther than this from every
                                             ///< map node names none
  double ambiguity_margin_m = 0.3;           ///< [0, 5] ambiguous when the second nearest node is not this much
                                             ///< farther than the nearest
  double gate_mahalanobis = 4.0;             ///< [1, 100] a fix farther than this (in sigmas, 3 dof) from the
                                             ///< prediction is doubtful
  int recovery_fixes = 3;                    ///< [2, 50] doubtful fixes that agree with each other restart the fusion
  int recovery_nodes = 2;                    ///< [1, 10] ... and they must be of this many different nodes (one
                                             ///< planted sticker seen many times never restarts it)
  double min_candidate_margin = 3.0;         ///< [0, 100] the chosen candidate must beat the next by this many
                                             ///< sigmas to count as chosen by odometry
  double max_position_sigma_m = 0.5;         ///< [0.01, 10] beyond this the pose is too uncertain to publish

  std::string validate() const;
};

/// Square root of the largest eigenvalue of the xy block of a covariance (x, y first): the
/// standard deviation along its worst axis, in the covariance's units (metres; pixels for an image point).
double largestPositionSigma(double xx, double xy, double yy);

/// What odometry predicts for the wearer at one stamp.
struct Prediction {
  bool valid = false;        ///< an anchor exists and is younger than max_fix_age_s
  Pose2D base_in_map;
  cv::Matx33d covariance = cv::Matx33d::zeros();  ///< x, y, yaw
  double fix_age_s = 0.0;    ///< time since the anchoring fix
  double position_sigma_m() const;  ///< square root of the largest eigenvalue of the xy block
};

/// The four candidates scored against the prediction.
struct CandidateChoice {
  int chosen = -1;                   ///< index into the candidates, -1 without a prediction
  double margin_sigmas = 0.0;        ///< Mahalanobis distance of the second best minus that of the best
  std::vector<double> distances;     ///< Mahalanobis distance (sigmas) of each candidate
  bool clear = false;                ///< margin_sigmas >= min_candidate_margin
};

/// A node named by back-projecting its centre with the predicted pose.
struct Identification {
  const GroundNode* node = nullptr;  ///< nullptr when none or ambiguous
  bool ambiguous = false;
  double distance_m = 0.0;           ///< floor distance from the projected centre to the node
  double runner_up_m = 0.0;          ///< the same for the second nearest node
  cv::Vec3d floor_point{0, 0, 0};    ///< the projected centre in the map
  std::string reason;                ///< why none: "no_prediction", "fix_too_old", "ray_misses_floor", "too_far",
                                     ///< "ambiguous"
};

enum class FixVerdict { kInitialised, kFused, kDoubtful, kRecovered };
const char* verdictName(FixVerdict verdict);

class OdometryFusion {
 public:
  explicit OdometryFusion(const OdometryFusionParams& params = OdometryFusionParams());

  void reset();
  bool initialised() const { return have_anchor_; }
  /// A known start pose (rviz "2D Pose Estimate", a start node): anchors like an accepted fix.
  void setPose(double stamp_s, const Pose2D& base_in_map, const cv::Matx33d& covariance, const Pose2D& base_in_odom,
               double path_length_m = 0.0);

  /// The wearer's predicted pose at `stamp_s`, the odometry then reading `base_in_odom` and having
  /// travelled `path_length_m` in total (a monotonic odometer: the scale error grows with it).
  Prediction predict(double stamp_s, const Pose2D& base_in_odom, double path_length_m) const;
  /// The same prediction with the covariance of its actual error (anchorErrorCovariance, propagated):
  /// what a bound on the wearer (keep_out) must use. predict()'s is the filter's own, which claims too
  /// much after a run of fixes of one node (2 mm sigma against 13 mm of error on the binned camera).
  Prediction predictError(double stamp_s, const Pose2D& base_in_odom, double path_length_m) const;

  /// Names the node whose centre is seen along `ray_direction` (map frame) from `camera_origin`
  /// (map frame; from the predicted pose and the mount), on the floor z = floor_height.
  Identification identify(const cv::Vec3d& camera_origin, const cv::Vec3d& ray_direction, const NodeMap& map,
                          const Prediction& prediction) const;

  /// Scores candidate wearer poses (each with covariance `candidate_covariance`) against the prediction.
  CandidateChoice choose(const std::vector<Pose2D>& candidates, const cv::Matx33d& candidate_covariance,
                         const Prediction& prediction) const;

  /// A fix: fuses it, anchors on it, or holds it back as doubtful (see the file comment).
  /// `node_id`: the node of the fix (-1: unknown, counts as a node of its own).
  /// `recurring_covariance`: the part of `covariance` that recurs from fix to fix (survey, mount); it
  /// must be a summand of `covariance` (covariance - recurring_covariance positive semi-definite).
  FixVerdict addFix(double stamp_s, const Pose2D& base_in_map, const cv::Matx33d& covariance,
                    const Pose2D& base_in_odom, double path_length_m, long long node_id = -1,
                    const cv::Matx33d& recurring_covariance = cv::Matx33d::zeros());

  /// map -> odom implied by the anchor (planar); identity before the first fix.
  Pose2D mapToOdom() const;
  double lastFixStamp() const { return anchor_stamp_; }
  /// The anchor: the fused pose at the latest accepted fix (or start pose) and its covariance.
  const Pose2D& anchorPose() const { return anchor_base_in_map_; }
  const cv::Matx33d& anchorCovariance() const { return anchor_covariance_; }
  /// The covariance of the anchor's actual error (see the file comment): what a published pose at the
  /// anchor carries. Never smaller than the latest fix's recurring part.
  cv::Matx33d anchorErrorCovariance() const { return anchor_independent_covariance_ + anchor_recurring_covariance_; }
  /// The odometry's planar pose at the anchor.
  const Pose2D& anchorOdometry() const { return anchor_base_in_odom_; }
  const OdometryFusionParams& params() const { return params_; }
  void setParams(const OdometryFusionParams& params) { params_ = params; }

 private:
  struct Held {
    double stamp_s;
    Pose2D base_in_map;
    cv::Matx33d covariance;
    Pose2D base_in_odom;
    double path_length_m;
    long long node_id;
    cv::Matx33d recurring_covariance;
  };
  // `covariance`: the filter's; `independent` and `recurring`: the error's two parts (file comment).
  void anchor(double stamp_s, const Pose2D& base_in_map, const cv::Matx33d& covariance,
              const cv::Matx33d& independent, const cv::Matx33d& recurring, const Pose2D& base_in_odom,
              double path_length_m);
  bool heldAgree() const;

  OdometryFusionParams params_;
  bool have_anchor_ = false;
  double anchor_stamp_ = 0.0;
  Pose2D anchor_base_in_map_;
  cv::Matx33d anchor_covariance_ = cv::Matx33d::zeros();             // the filter's
  cv::Matx33d anchor_independent_covariance_ = cv::Matx33d::zeros();  // the error's fused independent part
  cv::Matx33d anchor_recurring_covariance_ = cv::Matx33d::zeros();    // the latest fix's recurring part
  Pose2D anchor_base_in_odom_;
  double anchor_path_m_ = 0.0;
  std::vector<Held> held_;  // doubtful fixes since the last accepted one
};

}  // namespace ground_node_localization
