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

#include <algorithm>
#include <deque>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/node_map.h"
#include "ground_node_localization/node_tracker.h"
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
  double max_fix_sigma_m = 0.015;        ///< [0.001, 1] a pose whose position sigma (largest, xy) is larger is not
                                         ///< published; the fix still goes into the fusion, weighted. With odometry
                                         ///< the sigma is the fused pose's, without it the fix's (an inflated fix is
                                         ///< published: low_margin_policy)
  bool odometry_overrides_orientation = true;  ///< [bool] a clear prediction beats a corner orientation
  double keep_out_radius_m = 0.6;        ///< [0, 10] keep-out radius around the wearer before the sigma margin
  double keep_out_sigmas = 3.0;          ///< [1, 10] keep-out radius = keep_out_radius_m + this x sigma
  int keep_out_vertices = 24;            ///< [3, 360] vertices of the keep-out circle
  double speed_bound_m_s = 2.0;          ///< [0, 10] the keep-out sigma grows by this per second since the last
                                         ///< odometry (or, without odometry, since the last fix)
  double odometry_timeout_s = 0.2;       ///< [0.01, 10] odometry silent longer: keep-out empty, and the prediction
                                         ///< is invalid until a trusted fix restarts it
  double max_odometry_speed_m_s = 4.0;   ///< [0.5, 100] a faster odometry step is a reset (VO restart, relocation)
  double max_odometry_yaw_rate_rad_s = 10.0;  ///< [0.5, 100] (573 deg/s) likewise for the heading
  bool require_start_confirmation = true;  ///< [bool] a start from one decoded node stays unconfirmed (no keep-out,
                                           ///< no map -> odom) until a second node agrees; false trusts the first
                                           ///< decoded node at once (no protection from a planted sticker at the start)
  bool publish_unconfirmed_start = true;  ///< [bool] the poses of an unconfirmed start are published (LocalizerResult
                                          ///< trusted false): a wearer standing on one node has a pose; false: none
                                          ///< until the start is confirmed (reason start_unconfirmed)
  long long start_node_id = -1;          ///< -1: none; else the first unread node seen before any fix is this one
                                         ///< (an operator's word: it confirms the start)
  bool start_yaw_known = false;          ///< with a start node: the wearer's heading at start is known
  double start_yaw_rad = 0.0;            ///< that heading (map frame), chooses the candidate within 45 degrees
  bool use_tilt_prior = true;            ///< [bool] each fix is conditioned on the odometry's roll and pitch of the
                                         ///< base (gravity): a partial or far node's few cells barely tell a tilt
                                         ///< of the camera from a shift of it
  double odometry_tilt_sigma_rad = 0.003;  ///< [0, 0.2] uncertainty of that roll and pitch (node_detector's
                                         ///< tilt_sigma_rad says the same to the tracker); 0: no prior
  double tilt_prior_max_sigmas = 4.0;    ///< [1, 20] a fix whose tilt differs from the odometry's by more than this
                                         ///< many sigmas of both is refused (tilt_disagrees_with_odometry): a
                                         ///< planar flip of a few cells, a lattice a pitch off, or an odometry
                                         ///< frame that is not level (README: Known limits, the tilt gate)
  double height_filter_gain = 0.2;       ///< [0, 1] low-pass gain of the map -> odom height offset (map z of the
                                         ///< odom origin) per accepted fix; the first fix sets it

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
  bool relocated = false;              ///< the estimate moved to another explanation (unconfirmed until a third node)
  bool relocation_undone = false;      ///< a decoded node agreed with the estimate before the relocation: undone
  bool tilt_prior_used = false;        ///< the fix was conditioned on the odometry's tilt (use_tilt_prior)
  bool confirmed = false;              ///< this fix confirmed the start or a relocation
  bool trusted = true;                 ///< false: a pose of a start nothing confirmed yet (publish_unconfirmed_start):
                                       ///< published, but keep_out stays empty and no tf goes out
};

/// The keep-out zone of the planner (interface.md `ground_node/keep_out`, "The keep-out contract").
struct KeepOutCircle {
  bool valid = false;                  ///< false: publish an empty polygon
  std::string reason;                  ///< why not valid: "no_absolute_pose", "start_unconfirmed",
                                       ///< "relocation_unconfirmed", "decoded_disagreement", "odometry_jump", "odometry_silent",
                                       ///< "time_jumped_back", "fix_too_old", "too_uncertain"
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

  /// Every odometry sample as it arrives (each tf message): keeps the odometer's path length complete
  /// and checks the stream: a step faster than max_odometry_speed (a VO restart or relocation) or a
  /// silence longer than odometry_timeout invalidates the prediction until a trusted fix restarts it.
  void observeOdometry(double stamp_s, const Pose& base_in_odom);

  /// A known pose of the wearer (rviz's "2D Pose Estimate"); `covariance` x, y, yaw.
  void setInitialPose(double stamp_s, const Pose2D& base_in_map, const cv::Matx33d& covariance,
                      const Pose& base_in_odom);

  /// A frame stamped inside a silence of the odometry stream (observeOdometry's samples more than
  /// odometry_timeout apart) counts as one without odometry: tf could only interpolate across it.
  LocalizerResult process(const LocalizerFrame& frame);

  bool initialised() const { return fusion_.initialised(); }
  /// Whether the estimate may be trusted: initialised, its start confirmed (a second decoded node agreed
  /// through the odometry, or initialpose / start node), no unconfirmed relocation, no odometry reset.
  bool trusted() const { return fusion_.initialised() && untrusted_reason_.empty(); }
  /// An unconfirmed start whose poses are published (publish_unconfirmed_start, and no trusted bound
  /// contradicted it); it is tracked too (trackState).
  bool unconfirmedStartPublished() const {
    return untrusted_reason_ == "start_unconfirmed" && params_.publish_unconfirmed_start && start_publishable_;
  }
  /// Why not trusted() ("" when it is): the KeepOutCircle reasons.
  std::string untrustedReason() const;
  /// The correction map -> odom (planar from the fusion, plus the height offset); false while the
  /// estimate is not trusted (no pose, a reset, an unconfirmed start or relocation).
  bool mapToOdom(Pose* map_to_odom) const;
  /// The keep-out zone at `now_s`, the time it describes. `have_odometry`: the latest odometry, stamped
  /// `odometry_stamp_s` (<= now_s), reads `base_in_odom`; sigma grows at speed_bound from that stamp to
  /// now_s, and past odometry_timeout the zone is empty unless a later trusted fix bounds the position.
  KeepOutCircle keepOut(double now_s, bool have_odometry, double odometry_stamp_s, const Pose& base_in_odom);
  /// What the next frame's prediction starts from (node_tracker.h), after the frame at `stamp_s`.
  TrackState trackState(double stamp_s) const;
  /// The predicted planar pose at `stamp_s` (odometry reading `base_in_odom`).
  Prediction predict(double stamp_s, const Pose& base_in_odom) const;
  double lastFixStamp() const { return last_fix_stamp_s_; }

 private:
  struct Chosen;
  // A bound on the wearer's floor position: within sigma_m (1 sigma) of (x, y) at stamp_s, growing at
  // speed_bound after it.
  struct Bound {
    bool valid = false;
    double stamp_s = 0.0, x = 0.0, y = 0.0, sigma_m = 0.0;
    long long node_id = -1;
    double grownSigma(double t, double speed) const { return sigma_m + speed * std::max(0.0, t - stamp_s); }
  };
  KeepOutCircle circle(double x, double y, double sigma) const;
  // Forgets the estimate (not the bounds): the odometry jumped, fell silent or went back in time.
  void invalidate(const std::string& reason);
  // Whether a fix at (x, y, sigma) lies within keep_out_sigmas of `bound` grown to `stamp_s`.
  bool consistent(const Bound& bound, double stamp_s, double x, double y, double sigma) const;
  // After a fix the main fusion accepted: confirms the start or a relocation when it can.
  void afterAcceptedFix(double stamp_s, const LocalizerResult& out, bool decoded, const Pose2D& fused, double sigma);

  const NodeMap& map_;
  LocalizerParams params_;
  OdometryFusion fusion_;
  // A second fusion fed only with decoded fixes that contradict the main one: when decoded fixes of
  // two different nodes agree with each other, the main fusion was wrong (a planted sticker at start,
  // say) and restarts from them. A single wrong sticker seen many times never gets there.
  OdometryFusion challenger_;
  std::vector<long long> challenger_nodes_;
  // A relocation (the challenger won, or held-back fixes restarted the fusion) is not trusted until a
  // decoded node other than the ones that caused it agrees with it; one that agrees with the estimate
  // before the relocation instead (two planted stickers at a consistent offset) undoes it.
  OdometryFusion before_relocation_;
  std::vector<long long> relocation_nodes_;
  // Why the estimate is not trusted ("" when it is, see trusted()).
  std::string untrusted_reason_ = "no_absolute_pose";
  long long start_node_id_ = -1;       // the decoded node an unconfirmed start rests on
  bool start_node_pending_ = false;    // params_.start_node_id names the next unread node (until a fix)
  Odometer odometer_;
  bool have_last_odometry_ = false;    // the odometry stream's latest sample
  // The latest silences of the odometry stream (last sample before, first after), stamps in seconds.
  static constexpr std::size_t kSilencesKept = 8;
  std::deque<std::pair<double, double>> silences_;
  bool insideOdometrySilence(double stamp_s) const;
  double last_odometry_stamp_s_ = 0.0;
  Pose2D last_odometry_;
  bool have_height_offset_ = false;
  double height_offset_m_ = 0.0;      // map z of the odom origin
  double anchor_odom_z_m_ = 0.0;      // the odometry's z at the latest fix that set it
  // The latest accepted fix's camera (TrackState::camera_anchor): its node, the camera in the map, the
  // independent part of its covariance (map frame) and the odometry's full pose then.
  struct CameraAnchor {
    bool valid = false;
    double stamp_s = 0.0;
    long long node_id = -1;
    Pose camera_in_map;
    cv::Matx66d covariance = cv::Matx66d::zeros();
    Pose base_in_odom;
  };
  CameraAnchor camera_anchor_;
  Bound trusted_bound_;                // the latest trusted position (a zone or a fix): confirms fixes
  Bound fix_without_odometry_;         // the latest trusted fix made without odometry: a zone of its own
  Bound pending_without_odometry_;     // an unconfirmed decoded fix without odometry
  bool start_publishable_ = false;  // the unconfirmed start contradicts no trusted bound (publish_unconfirmed_start)
  double last_fix_stamp_s_ = -1.0;
};

}  // namespace ground_node_localization
