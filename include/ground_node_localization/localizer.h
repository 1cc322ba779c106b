// The wearer's absolute pose from the vision fixes and the drifting odometry, ROS-free: what the
// PoseEstimator nodelet (and localize_bag) run after the vision pipeline, per frame.
//
// Per frame with a vision fix (PoseResult::fix) it
//  1. predicts the wearer's pose from the last accepted fix and the odometry since (OdometryFusion);
//  2. names the node: from the decoded codes, checked against the prediction (a decoded id that
//     disagrees is handled by `disagreement_policy` and counted), else by back-projecting the node
//     centre onto the floor with the predicted pose ("ALTERNATIVE IDENTIFICATION"), else from the
//     start node while nothing else is known;
//  3. chooses one of the four candidates: by the prediction when it is clear, else by the code or
//     corner orientation; a small margin is held back or inflates the covariance (`low_margin_policy`);
//  4. fuses the chosen candidate with the prediction (doubtful fixes are held back); the fused pose
//     is what gets published;
//  5. keeps map -> odom (planar correction plus the height offset) and the keep-out zone.
// Without odometry (have_odometry false) decoded and oriented nodes still give fixes.
#pragma once

#include <deque>
#include <memory>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/node_map.h"
#include "ground_node_localization/odometry_fusion.h"
#include "ground_node_localization/pose_estimator.h"
#include "ground_node_localization/wearer_pose.h"

namespace ground_node_localization {

/// What to do with a decoded node id that the odometry prediction contradicts.
enum class DisagreementPolicy {
  kTrustOdometry = 0,  ///< use the node the projection names (none: no pose); the decoded id counts as a misread
  kRefuse = 1,         ///< no pose from that frame
  kTrustDecoded = 2,   ///< use the decoded node anyway (the fusion may still hold the fix back)
};
/// What to do when the prediction cannot clearly choose among the candidates and the image did not orient.
enum class LowMarginPolicy {
  kHoldBack = 0,  ///< no pose
  kInflate = 1,   ///< publish the best candidate with a covariance that spans the likely alternatives
};

struct LocalizerParams {
  OdometryFusionParams fusion;
  SurveyUncertainty survey;
  MountUncertainty mount;
  DisagreementPolicy disagreement_policy = DisagreementPolicy::kTrustOdometry;
  double disagreement_distance_m = 0.4;  ///< [0.01, 5] a decoded node this far from the projected centre disagrees
  LowMarginPolicy low_margin_policy = LowMarginPolicy::kHoldBack;
  double max_fix_sigma_m = 0.015;        ///< [0.001, 1] a fix whose position sigma (largest, xy) is larger still
                                         ///< goes into the fusion, weighted, but is not published on its own
                                         ///< (except an inflated one: low_margin_policy)
  bool odometry_overrides_orientation = true;  ///< [bool] a clear prediction beats a corner orientation
  double keep_out_radius_m = 0.6;        ///< [0, 10] keep-out radius around the wearer before the 2 sigma margin
  int keep_out_vertices = 24;            ///< [3, 360] vertices of the keep-out circle
  double speed_bound_m_s = 2.0;          ///< [0, 10] without odometry, the keep-out sigma grows by this per second
  long long start_node_id = -1;          ///< -1: none; else the first unread node seen before any fix is this one
  bool start_yaw_known = false;          ///< with a start node: the wearer's heading at start is known
  double start_yaw_rad = 0.0;            ///< that heading (map frame), chooses the candidate within 45 degrees
  double height_filter_gain = 0.2;       ///< [0, 1] low-pass gain of the map -> odom height offset per fix

  std::string validate() const;
};

/// The x, y, yaw block of a ROS-order 6 x 6 pose covariance.
cv::Matx33d planarBlock(const cv::Matx66d& covariance);

/// How the node of a frame was named (NodeDetection's IDENTIFIED_* numbering).
enum class NodeSource { kNone = 0, kDecoded = 1, kProjected = 2 };
/// How the chosen candidate was chosen (NodeDetection's ORIENTED_* numbering).
enum class ChoiceSource { kAmbiguous = 0, kCode = 1, kCorner = 2, kOdometry = 3 };

struct LocalizerFrame {
  double stamp_s = 0.0;
  const PoseResult* vision = nullptr;  ///< must have fix == true
  Pose camera_in_base;                 ///< the mount
  bool have_odometry = false;
  Pose base_in_odom;                   ///< odometry at stamp_s
};

struct LocalizerResult {
  std::string reason;                  ///< empty: publish `base_in_map`; else why not ("orientation_ambiguous", ...)
  long long node_id = -1;
  NodeSource identified_by = NodeSource::kNone;
  ChoiceSource oriented_by = ChoiceSource::kAmbiguous;
  double projection_error_m = 0.0;     ///< PROJECTED: floor distance of the projected centre to the node; -1 start node
  double candidate_margin = 0.0;       ///< odometry: sigmas between best and second; image only: PoseResult's margin
  std::vector<Pose> candidates;        ///< base in map, chosen first; empty while the node is unknown
  Pose base_in_map;                    ///< the chosen candidate, fused with the prediction (with odometry)
  cv::Matx66d covariance = cv::Matx66d::zeros();  ///< of base_in_map, ROS order
  double fix_sigma_m = 0.0;            ///< position sigma of the fix (largest principal axis, xy)
  bool fused = false;                  ///< went into the fusion
  FixVerdict verdict = FixVerdict::kInitialised;
  bool disagreement = false;           ///< a decoded id contradicted the prediction
  bool orientation_conflict = false;   ///< the image's orientation contradicted a clear prediction
  std::string identification_detail;   ///< why projection named no node, when it was tried
};

/// The keep-out zone of the planner (interface.md `ground_node/keep_out`).
struct KeepOut {
  bool valid = false;                  ///< false: publish an empty polygon
  std::string reason;                  ///< why not valid: "no_absolute_pose", "fix_too_old", "too_uncertain"
  double centre_x = 0.0, centre_y = 0.0;
  double sigma_m = 0.0;
  double radius_m = 0.0;
  std::vector<cv::Point2d> polygon;    ///< map frame, counter-clockwise
};

/// A monotonic odometer: path length of the odometry's planar track (the scale error grows with it,
/// not with the displacement).
class Odometer {
 public:
  /// Adds a sample; older than the latest: ignored.
  void add(double stamp_s, const Pose2D& base_in_odom);
  /// Path length at `stamp_s`, where the odometry reads `base_in_odom`.
  double at(double stamp_s, const Pose2D& base_in_odom) const;
  void reset() { samples_.clear(); total_m_ = 0.0; }

 private:
  struct Sample {
    double stamp_s;
    Pose2D pose;
    double path_m;
  };
  std::deque<Sample> samples_;
  double total_m_ = 0.0;
};

class Localizer {
 public:
  /// `map` must outlive the localizer. Throws std::invalid_argument on bad params.
  Localizer(const NodeMap& map, const LocalizerParams& params);

  /// New parameters take effect on the next frame; the state is kept.
  void setParams(const LocalizerParams& params);
  const LocalizerParams& params() const { return params_; }

  /// Forgets every fix (time jumped back, a new start).
  void reset();

  /// Odometry seen outside frames (the tf timer): keeps the odometer's path length complete.
  void observeOdometry(double stamp_s, const Pose& base_in_odom);

  /// A known pose of the wearer (rviz's "2D Pose Estimate"); `covariance` x, y, yaw.
  void setInitialPose(double stamp_s, const Pose2D& base_in_map, const cv::Matx33d& covariance,
                      const Pose& base_in_odom);

  LocalizerResult process(const LocalizerFrame& frame);

  bool initialised() const { return fusion_.initialised(); }
  /// The correction map -> odom (planar from the fusion, plus the height offset); false before any pose.
  bool mapToOdom(Pose* map_to_odom) const;
  /// The keep-out zone at `stamp_s`; `have_odometry`: the odometry then reads `base_in_odom`.
  KeepOut keepOut(double stamp_s, bool have_odometry, const Pose& base_in_odom) const;
  /// The predicted planar pose at `stamp_s` (odometry reading `base_in_odom`).
  Prediction predict(double stamp_s, const Pose& base_in_odom) const;
  double lastFixStamp() const { return last_fix_stamp_s_; }

 private:
  struct Chosen;
  KeepOut circle(double x, double y, double sigma) const;

  const NodeMap& map_;
  LocalizerParams params_;
  OdometryFusion fusion_;
  // A second fusion fed only with decoded fixes that contradict the main one: when decoded fixes of
  // two different nodes agree with each other, the main fusion was wrong (a planted sticker at start,
  // say) and restarts from them. A single wrong sticker seen many times never gets there.
  OdometryFusion challenger_;
  std::vector<long long> challenger_nodes_;
  Odometer odometer_;
  bool have_height_offset_ = false;
  double height_offset_m_ = 0.0;      // map z of the odom origin
  bool have_pose_without_odometry_ = false;
  Pose2D last_pose_without_odometry_;  // map_to_base mode: the last fix, for the keep-out
  double last_sigma_without_odometry_ = 0.0;
  double last_fix_stamp_s_ = -1.0;
};

}  // namespace ground_node_localization
