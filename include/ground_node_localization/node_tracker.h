// Predict-then-verify tracking (issue 13), ROS-free.
//
// After a trusted fix the package knows, from the odometry and the node map, which node should be in
// view, where, at what scale and rotation, and which way the image is smeared. PoseEstimator (the
// Localizer) publishes its state after every frame (TrackState); for the next frame NodeDetector
// carries that state forward with the odometry at the image stamp (predictNodes), projects the map's
// nodes near the camera's footprint into the image through the camera model and the mount, and
// verifies the one predicted node inside its window (verifyPredicted) instead of searching the whole
// frame with ORB. The window is the bounding box of the grid (the nine cells with half a cell around
// them) over the prediction's `window_sigmas` ellipsoid (x, y, yaw, height, tilt; linearised), plus a
// margin. A prediction is valid only while the
// Localizer trusts its estimate (no reset, no unconfirmed relocation, odometry fresh) and its window
// holds exactly one map node; otherwise the search detector runs.
//
// The verified grid names the predicted node only when its centre lies within `window_sigmas` of the
// predicted centre (the Localizer then names the node by projection as for any unread node, and
// decoded codes still override it under the usual guard).
#pragma once

#include <array>
#include <cmath>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/camera_model.h"
#include "ground_node_localization/grid_finder.h"
#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/node_map.h"
#include "ground_node_localization/odometry_fusion.h"
#include "ground_node_localization/pipeline_types.h"
#include "ground_node_localization/wearer_pose.h"

namespace ground_node_localization {

struct TrackerParams {
  bool enabled = true;               ///< [bool] predict-then-verify; false: every frame is searched
  double window_sigmas = 4.0;        ///< [1, 10] the window spans the sticker over this many sigmas of the
                                     ///< prediction; also the gate on the verified centre
  double window_margin_px = 4.0;     ///< [0, 200] added on every side of the window, raw pixels
  double max_window_fraction = 0.35; ///< [0.001, 1] a window larger than this fraction of the frame: no
                                     ///< prediction (the search costs less than a huge window)
  double exposure_s = 0.004;         ///< [0, 0.1] exposure time, for the expected motion-blur vector
  bool learn_exposure = true;        ///< [bool] once a smeared sticker was fitted, the exposure its smear
                                     ///< measured (TrackState::measured_exposure_s) replaces exposure_s
  double code_px_tolerance = 0.25;   ///< [0.05, 1] the grid search tries code sides within this fraction of
                                     ///< the predicted one
  bool search_on_miss = true;        ///< [bool] search the whole frame when verification finds no grid
  int min_cells = 5;                 ///< [4, 9] cells a verified grid needs (fewer than 9: a node cut by the
                                     ///< border or partly occluded, labelled by the prediction)
  double max_footprint_m = 6.0;      ///< [0.5, 50] nodes farther than this from the camera are not predicted
  double height_sigma_m = 0.005;     ///< [0, 1] uncertainty of the camera's height above the floor at the anchor
                                     ///< (the fix's and the VO's); the VO's scale error on a height change adds
  double tilt_sigma_rad = 0.003;     ///< [0, 0.2] uncertainty of the odometry's roll and pitch (gravity)
  int max_joint_nodes = 3;           ///< [1, 6] several nodes in view: this many (the target and the nearest
                                     ///< others) are verified and solved in one PnP; 1: the target only
  bool anchor_on_last_fix = true;    ///< [bool] predict the last fix's node from that fix's camera and the
                                     ///< odometry's motion since (TrackState::camera_anchor); false: every
                                     ///< node from the fused planar pose, the odometry's tilt and the height

  std::string validate() const;
};

/// What the Localizer knows after a frame, enough to predict the next (PoseEstimator publishes it).
struct TrackState {
  double stamp_s = 0.0;              ///< the frame it follows
  bool trusted = false;              ///< Localizer::trusted() and an anchor exists
  std::string reason;                ///< why not trusted ("" when trusted)
  double anchor_stamp_s = 0.0;       ///< the fix (or start pose) the prediction is carried from
  Pose2D anchor_base_in_map;
  cv::Matx33d anchor_covariance = cv::Matx33d::zeros();  ///< x, y, yaw
  Pose2D anchor_base_in_odom;
  double odom_origin_z_m = 0.0;      ///< map z of the odom origin (the base's height is its odom z plus this)
  double anchor_odom_z_m = 0.0;      ///< the base's odom z at the anchor (the height change since scales the
                                     ///< odometry's error)
  OdometryFusionParams fusion;       ///< the drift model the prediction grows with
  double measured_exposure_s = 0.0;  ///< the exposure the smeared-sticker fits measured (ExposureEstimator);
                                     ///< 0: none yet
  /// The estimate is a published start no second node has confirmed (Localizer, publish_unconfirmed_start):
  /// it is tracked, but a node its track names cannot confirm it, so the codes are matched even on
  /// tracked frames (CodeReader::read) until one does.
  bool start_unconfirmed = false;

  // The last fix's camera. The node that fix measured is predicted from it and the odometry's full 3-D
  // motion since, not from the fused planar pose: what the fix and the prediction share (that node's
  // survey, the mount, the calibration, the odometry's absolute tilt and height) then cancels, and the
  // window spans only the fix's own noise and the odometry's relative error (about 1 - 3 px a frame
  // later instead of 10 - 15 px). Set only when that fix is the fusion's anchor (camera_anchor_stamp_s
  // == anchor_stamp_s); every other node is predicted from the planar anchor.
  bool camera_anchor = false;
  long long camera_anchor_node_id = -1;
  double camera_anchor_stamp_s = 0.0;
  Pose camera_anchor_in_map;         ///< the fix's camera through the node's surveyed pose
  /// Independent part of the fix's covariance (the calibration's and survey's taken out, as they recur in
  /// the prediction alike), map frame: position (m), then small rotations (rad) about the map's axes.
  cv::Matx66d camera_anchor_covariance = cv::Matx66d::zeros();
  Pose camera_anchor_base_in_odom;   ///< the odometry's full pose at that fix
  double mount_position_sigma_m = MountUncertainty().position_sigma_m;  ///< the mount's uncertainty: the
  double mount_rotation_sigma_rad = MountUncertainty().rotation_sigma_rad;  ///< odometry's motion, carried into
                                                                            ///< the camera through the mount,
                                                                            ///< errs by it
};

/// One map node as the prediction expects it in the frame.
struct PredictedNode {
  long long node_id = -1;
  cv::Point2f centre_px;                     ///< raw pixels, node origin
  std::array<cv::Point2f, 4> corners_px{};   ///< sticker corners, raw pixels, node frame (-,-) (+,-) (+,+) (-,+)
  std::array<cv::Point2f, 9> cells_px{};     ///< cell centres, raw pixels, cell order 0..8
  cv::Matx33d homography = cv::Matx33d::eye();  ///< node plane (metres, z = 0) -> ideal (undistorted) pixels
  cv::Matx22d centre_covariance = cv::Matx22d::zeros();  ///< of centre_px, pixels^2
  cv::Rect window;                           ///< raw pixels, unclipped: where the grid's cells must be
  double code_px = 0.0;                      ///< expected mean code side, raw pixels
  cv::Vec2d blur_px{0.0, 0.0};               ///< expected travel of the centre during the exposure, pixels
  double distance_m = 0.0;                   ///< optical centre to the node origin
  bool whole_in_view = false;                ///< all four corners inside the image (at the mean)
  int cells_in_view = 0;                     ///< cells inside the image with 0.35 code to spare (at the mean)
  int cells_reachable = 0;                   ///< ... within the search's reach (its radius, at most a pitch) of
                                             ///< the mean: a node entering the view whose prediction is a row off
  bool unambiguous = false;                  ///< no other map node's centre inside the window
  bool from_last_fix = false;                ///< predicted from the last fix's camera (TrackState::camera_anchor)
  Pose node_in_camera;                       ///< from the planar pose's camera (optical frame; the odometry's tilt)
  double tilt_sigma_rad = 0.0;               ///< of that camera's roll and pitch against the floor: the
                                             ///< odometry's tilt and the mount's rotation
};

struct TrackPrediction {
  bool valid = false;                 ///< `target` names a node to verify
  std::string reason;                 ///< why not: "disabled", "untrusted: ...", "fix_too_old", "too_uncertain",
                                      ///< "no_node_in_view", "window_too_large", "ambiguous_window", "camera_not_looking_at_floor"
  Prediction wearer;                  ///< the planar prediction at the stamp
  std::vector<PredictedNode> nodes;   ///< nodes at least partly in view, nearest first
  int target = -1;                    ///< index into nodes: the nearest node wholly in view, else the nearest
                                      ///< with at least min_cells cells in view
  double window_fraction = 0.0;       ///< the target window's area over the frame's
  double exposure_s = 0.0;            ///< the exposure the blur vectors assume (blurExposureS)
  bool identity_unconfirmed = false;  ///< TrackState::start_unconfirmed
  const PredictedNode* targetNode() const { return target >= 0 ? &nodes[static_cast<std::size_t>(target)] : nullptr; }
};

/// The prediction for a frame at `stamp_s` whose odometry reads `base_in_odom` (3-D: the tilt and
/// height come from it). `base_in_odom_before`, when not null, is the odometry `before_dt_s` earlier:
/// the blur vector follows from the motion between the two.
TrackPrediction predictNodes(const TrackState& state, double stamp_s, const Pose& base_in_odom,
                             const Pose* base_in_odom_before, double before_dt_s, const Pose& camera_in_base,
                             const CameraModel& camera, const NodeMap& map, const TrackerParams& params);

/// The exposure a prediction's blur vectors assume: the measured one when learn_exposure and one was
/// measured, else exposure_s.
double blurExposureS(const TrackState& state, const TrackerParams& params);

/// Several nodes in view: the indices (into prediction.nodes) of the other nodes to verify beside the
/// target and solve with it, nearest first, at most max_joint_nodes - 1: each unambiguous, with at
/// least min_cells cells in view and a window within max_window_fraction. Empty without a valid
/// prediction.
std::vector<int> jointNodeIndices(const TrackPrediction& prediction, const cv::Size& image_size,
                                  const TrackerParams& params);

/// The region of interest a predicted node gives to the later stages (focus measured on the image).
NodeRoi roiFromPrediction(const cv::Mat& image, const PredictedNode& node, const NodeModel& model,
                          const NodeDetectorParams& detector, const TrackerParams& params);

/// What GridFinder::verify is seeded with for a predicted node.
GridPrediction gridPredictionOf(const PredictedNode& node, const TrackerParams& params);

/// Whether a verified grid is the predicted node: its centre cell within window_sigmas of the
/// predicted centre (Mahalanobis, with window_margin_px as a floor on the spread). `distance_sigmas`: how far.
bool gridMatchesPrediction(const NodeGrid& grid, const PredictedNode& node, const TrackerParams& params,
                           double* distance_sigmas = nullptr);

/// A tracked frame's grid for the predicted node `gate` (`prediction` = gridPredictionOf(gate)):
/// - the smeared-sticker fit first, when the predicted smear calls for it;
/// - the lattice (GridFinder::verify) when it does not or the fit fails;
/// - the fit once more when the lattice fails and a smear up to kBlurFitMaxSmearFactor times the
///   predicted would call for it (an exposure longer than assumed); counted only when its own fitted
///   smear calls for the model.
/// A grid counts only where the prediction puts the node (gridMatchesPrediction); otherwise found is
/// false with reason and detail (the distance from the prediction, when a grid was off it).
NodeGrid verifyPredictedNode(const GridFinder& finder, const cv::Mat& image, const GridPrediction& prediction,
                             const PredictedNode& gate, const TrackerParams& params, const CameraModel& camera);

}  // namespace ground_node_localization
